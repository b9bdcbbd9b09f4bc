"""The README runs as printed: every shell block is run, line by line, in a fresh copy of the
repository, each line's exit code held to what the README says (`(exit 1)` in its comment, else
0); Python blocks run from a folder outside the checkout, as an installed user runs them.

What a test must do differently from a user (no hardware here, a server left running) the
README says itself in `readme-test` comments (tests/readme_commands.py reads them). The default
mode shortens the few lines marked `quick` (long campaigns); README_TEST=full runs every line as
printed (by hand, before a release: it holds hour-long lines; .ci/run uses the default mode).
"""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from readme_commands import Command, commands, global_rules, read_blocks, sessions

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
FULL = os.environ.get("README_TEST") == "full"
BLOCKS = read_blocks(README)
SHELL = [b for b in BLOCKS if b.lang in ("sh", "bash")]
SESSIONS = sessions(BLOCKS)   # a block and the blocks that go on in its folder
PYTHON = [b for b in BLOCKS if b.lang == "python"]
GLOBAL_RULES = global_rules(README)
LINE_TIMEOUT = 600 if FULL else 300


def _copy_of_the_repository(dest: Path) -> Path:
    """What a fresh clone holds: the files git tracks (and the ones not yet added, so a change
    under test is seen), nothing built or recorded."""
    r = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-co", "--exclude-standard", "-z"],
                       capture_output=True, timeout=60)
    names = [n for n in r.stdout.decode().split("\0") if n] if r.returncode == 0 else None
    if not names:
        pytest.skip("not a git checkout: the README test copies what git tracks")
    for name in names:
        src = ROOT / name
        if src.is_file():
            (dest / name).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / name)
    return dest


def _saved_files_before(block, into: Path):
    for b in BLOCKS:
        if b.line_no >= block.line_no:
            break
        if b.save_as:
            (into / b.save_as).write_text("\n".join(b.lines) + "\n", encoding="utf-8")


def _env():
    env = dict(os.environ)
    env["PATH"] = os.path.dirname(sys.executable) + os.pathsep + env.get("PATH", "")
    env.pop("PYTHONPATH", None)
    env.setdefault("TETRA_DB", "")  # a results database, where the tool keeps one, stays in cwd
    env.pop("TETRA_DB") if env["TETRA_DB"] == "" else None
    return env


class _Boards:
    """The boards a block's lines name as {drive-pty}, {power-pty}, {tcp}: served here."""

    def __init__(self, state: Path):
        self.state, self.stops, self.names = state, [], {}

    def fill(self, text: str) -> str:
        for board in ("drive", "power"):
            key = "{%s-pty}" % board
            if key in text and key not in self.names:
                from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board
                server = start_pty_board(board, state_dir=self.state / board)
                self.stops.append(server.shutdown)
                self.names[key] = server.path
        if "{tcp}" in text and "{tcp}" not in self.names:
            from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
            from tetra_conformance.spec import default_profile
            _, (host, port), stop = start_tcp_thread(  # speaking what a user's default profile expects
                revision=default_profile().revision_for("tcp"), state_dir=str(self.state / "tcp"), quiet=True)
            self.stops.append(stop)
            self.names["{tcp}"] = f"{host}:{port}"
        for key, value in self.names.items():
            text = text.replace(key, value)
        return text

    def close(self):
        for stop in self.stops:
            stop()


def _run(cmd: Command, cwd: Path, text: str):
    if cmd.background:
        return _run_in_background(text, cwd)
    try:
        r = subprocess.run(["bash", "-c", text], cwd=cwd, env=_env(), capture_output=True, text=True,
                           timeout=LINE_TIMEOUT, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        pytest.fail(f"README line {cmd.line_no}: {cmd.printed}\n  ran past {LINE_TIMEOUT} s")
    return r.returncode, r.stdout, r.stderr


def _run_in_background(text, cwd):
    """A server: it must say it is up (its first line) and end with exit 0 on Ctrl-C."""
    p = subprocess.Popen(["bash", "-c", f"exec {text}"], cwd=cwd, env=_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, stdin=subprocess.PIPE, text=True,
                         start_new_session=True)
    try:
        said = _until_quiet(p.stdout, first_within=60, quiet_for=1.0)
        p.send_signal(signal.SIGINT)
        out, _ = p.communicate(timeout=30)
        return p.returncode, said + out, ""
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()


def _until_quiet(stream, first_within, quiet_for):
    """What a server says as it starts: its first line (within `first_within` s), then lines
    until it has been quiet for `quiet_for` s (it is up: a user would now use it)."""
    import selectors
    sel = selectors.DefaultSelector()
    sel.register(stream, selectors.EVENT_READ)
    out, deadline = "", time.monotonic() + first_within
    while time.monotonic() < deadline:
        if not sel.select(timeout=quiet_for if out else deadline - time.monotonic()):
            break  # quiet (or never spoke: the exit code will say)
        line = stream.readline()
        if not line:
            break
        out += line
        deadline = time.monotonic() + first_within
    sel.close()
    return out


@pytest.mark.parametrize("session", SESSIONS, ids=[s[0].name for s in SESSIONS])
def test_every_command_of_the_block_runs_as_printed(session, tmp_path):
    block = session[0]
    work = _copy_of_the_repository(tmp_path / "clone")
    _saved_files_before(session[-1], work)
    boards = _Boards(tmp_path / "boards")
    if block.script:
        try:
            return _run_as_one_script(block, work, boards)
        finally:
            boards.close()
    ran, skipped = 0, []
    try:
        for cmd, why in (c for b in session for c in commands(b, FULL)):
            if cmd is None:
                skipped.append(why)
                continue
            rc, out, err = _run(cmd, work, boards.fill(cmd.text))
            said = f"README line {cmd.line_no}: {cmd.printed}\n  ran: {cmd.text}\n  exit {rc}\n" \
                   f"{(out + err)[-3000:]}"
            assert "Traceback (most recent call last)" not in out + err, said
            assert rc == cmd.exit_code, said
            ran += 1
    finally:
        boards.close()
    assert ran or skipped


def _run_as_one_script(block, work, boards):
    """The block as one terminal session: each line, then its exit code checked; jobs started
    with `&` are ended when the script ends."""
    lines = ["trap 'kill $(jobs -p) 2>/dev/null' EXIT"]
    for cmd, _ in commands(block, FULL):
        if cmd is None:
            continue
        text = boards.fill(cmd.text)
        lines.append(text)
        if not text.rstrip().endswith("&"):
            lines.append(f'rc=$?; if [ $rc -ne {cmd.exit_code} ]; then echo "README line {cmd.line_no}: '
                         f'exit $rc, expected {cmd.exit_code}: {cmd.printed!r}" >&2; exit 100; fi')
    try:
        r = subprocess.run(["bash", "-c", "\n".join(lines)], cwd=work, env=_env(), capture_output=True,
                           text=True, timeout=LINE_TIMEOUT, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        pytest.fail(f"README block at line {block.line_no} ran past {LINE_TIMEOUT} s")
    said = f"README block at line {block.line_no}:\n{(r.stdout + r.stderr)[-3000:]}"
    assert "Traceback (most recent call last)" not in r.stdout + r.stderr, said
    assert r.returncode == 0, said


@pytest.mark.parametrize("block", PYTHON, ids=[b.name for b in PYTHON])
def test_python_snippets_run_from_outside_the_checkout(block, tmp_path):
    """An installed user has no checkout on sys.path: the snippet's imports must still work.
    A snippet that defines tests runs under pytest."""
    snippet = tmp_path / "test_snippet.py"
    snippet.write_text("\n".join(block.lines) + "\n", encoding="utf-8")
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", str(snippet)],
                       cwd=tmp_path, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode in (0, 5), r.stdout[-3000:] + r.stderr[-2000:]  # 5: the snippet holds no test


def test_the_directives_name_lines_that_exist():
    """A directive of a block that matches none of its lines is stale: the README changed
    under it (a global one need not match every block)."""
    stale = []
    for b in BLOCKS:
        used: set = set()
        commands(b, True, used), commands(b, False, used)
        stale += [f"{b.name}: {rule.kind} {rule.text!r}" for i, rule in enumerate(b.rules)
                  if rule not in GLOBAL_RULES and i not in used]
    assert not stale, stale


def test_a_directive_without_a_reason_is_refused(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("<!-- readme-test:\nskip /dev/ttyUSB0\n-->\n```sh\nls /dev/ttyUSB0\n```\n")
    with pytest.raises(ValueError, match="says no reason"):
        read_blocks(readme)


def test_the_exit_code_a_line_promises_is_read_from_its_comment(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text("```sh\nfalse   # fails (exit 1)\ntrue [--json]\n```\n")
    (fails, _), (passes, _) = commands(read_blocks(readme)[0], full=False)
    assert (fails.exit_code, fails.text) == (1, "false") and (passes.exit_code, passes.text) == (0, "true")


def test_a_text_ending_in_dollar_changes_only_the_line_that_ends_with_it(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text('<!-- readme-test:\nquick "fuzz drive$" => "fuzz drive --cases 9": shorter\n-->\n'
                      "```sh\ntetra-conform fuzz drive     # 2000 inputs\ntetra-conform fuzz drive --seed 1\n```\n")
    block = read_blocks(readme)[0]
    assert [c.text for c, _ in commands(block, full=False)] == \
        ["tetra-conform fuzz drive --cases 9", "tetra-conform fuzz drive --seed 1"]
    assert [c.text for c, _ in commands(block, full=True)] == \
        ["tetra-conform fuzz drive", "tetra-conform fuzz drive --seed 1"]
