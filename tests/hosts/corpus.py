"""The corpus of host programs, and how to run one as an integrator does: under `tetra-conform
clientcheck BOARD -- HOST {port}`, or against `tetra-conform serve BOARD --strict --report`.
Used by tests/test_clientcheck_corpus.py and bench/clientcheck_corpus.py.

Correct hosts must get no violation; each buggy host breaks the rule named beside it."""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from host_session import c_host_args  # noqa: E402  (the hosts' own module, beside this one)

# style -> the boards it runs against
CORRECT = {
    "send_sleep_read": ("drive", "power"),
    "byte_by_byte": ("drive", "power"),
    "until_etx_then_lrc": ("drive", "power"),
    "read_timeout": ("drive", "power"),
    "reader_thread": ("drive", "power"),
    "write_flush_wait": ("drive", "power"),
    "termios_c": ("drive", "power"),
    "tcp_pieces": ("tcp",),
}
# host -> (board, the rule it breaks)
BUGGY = {
    "buggy_no_lrc": ("drive", "reply-left-unread"),
    "buggy_never_reads": ("drive", "reply-left-unread"),
    "buggy_bv_15_of_16": ("drive", "reply-left-unread"),
    "buggy_sends_early": ("drive", "one-request-at-a-time"),
    "buggy_one_byte_mask": ("power", "mask-encoding"),
    "buggy_cx_servo_on": ("drive", "servo-off-command-while-servo-on"),
}
# The same mistakes, made so fast the pty cannot show them reliably (the host takes what it
# left microseconds after sending its next request): measured, not promised.
RACY = {
    "buggy_no_lrc --at-once": ("drive", "reply-left-unread"),
    "buggy_bv_15_of_16 --at-once": ("drive", "reply-left-unread"),
}
# examples/vendor_host.py (written to show one finding) -> board: exactly the rules it must get
VENDOR_HOST = {"drive": ["servo-off-command-while-servo-on"], "power": []}
TOOL = [sys.executable, "-m", "tetra_conformance"]
RUN_TIMEOUT = 120  # s for one whole run (a wedged run fails, it does not hang the suite)


@dataclass
class Run:
    rc: int              # clientcheck's exit code, or the host's under serve
    report: dict
    output: str

    @property
    def rules(self) -> list[str]:
        return [v["rule"] for v in self.report.get("violations", [])]

    def unread_status(self) -> str | None:
        return next((c["status"] for c in self.report.get("checks", [])
                     if c["rule"] == "reply-left-unread"), None)


_C_HOST: list = []


def c_host() -> str | None:
    """termios_host.c built once with gcc (None where there is no compiler)."""
    if not _C_HOST:
        cc = shutil.which("gcc") or shutil.which("cc")
        if cc is None:
            _C_HOST.append(None)
        else:
            out = Path(tempfile.mkdtemp(prefix="tetra-c-host-")) / "termios_host"
            subprocess.run([cc, "-O2", "-Wall", "-o", str(out), str(HERE / "termios_host.c")],
                           check=True, capture_output=True, timeout=120)
            _C_HOST.append(str(out))
    return _C_HOST[0]


def host_argv(host: str, board: str) -> list[str]:
    """The host's command line, `{port}` where the port goes."""
    name, *extra = host.split()
    if name == "termios_c":
        return [c_host(), "{port}", *c_host_args(board)]
    if name == "vendor_host":
        return [sys.executable, str(HERE.parent.parent / "examples" / "vendor_host.py"), board, "{port}"]
    return [sys.executable, str(HERE / f"{name}.py"), board, "{port}", *extra]


def clientcheck(host: str, board: str, tmp: Path) -> Run:
    report = tmp / "report.json"
    r = subprocess.run([*TOOL, "clientcheck", board, "--report", str(report),
                        "--db", str(tmp / "results.sqlite"), "--",  # recorded as usual, not in the tree
                        *host_argv(host, board)], capture_output=True, text=True,
                       timeout=RUN_TIMEOUT, cwd=HERE)
    data = json.loads(report.read_text()) if report.exists() else {}
    return Run(r.returncode, data, r.stdout + r.stderr)


def serve_strict(host: str, board: str, tmp: Path) -> Run:
    """A board left running with `serve --strict --report`, the host run against it, then the
    board stopped (SIGTERM) and its report read. rc is the host's exit code."""
    report = tmp / "report.json"
    where = ["--port", "0"] if board == "tcp" else ["--pty"]
    serve = subprocess.Popen([*TOOL, "serve", board, *where, "--strict", "--report", str(report)],
                             stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                             stderr=subprocess.PIPE, text=True)
    try:
        line = serve.stdout.readline().strip()
        port = line.split()[-1]  # the pty's path, or "listening on HOST:PORT"
        argv = [a.replace("{port}", port) for a in host_argv(host, board)]
        h = subprocess.run(argv, capture_output=True, text=True, timeout=RUN_TIMEOUT, cwd=HERE)
    finally:
        serve.send_signal(signal.SIGTERM)
        try:
            _, err = serve.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            serve.kill()
            _, err = serve.communicate()
    data = json.loads(report.read_text()) if report.exists() else {}
    return Run(h.returncode, data, h.stdout + h.stderr + err)


BURNER = "tetra-burner"  # in a CPU-bound process's command line: how others on the machine count it


def burners_running() -> int:
    """CPU-bound processes on this machine that say they are (BURNER in their command line)."""
    n = 0
    for cmdline in Path("/proc").glob("[0-9]*/cmdline"):
        try:
            n += BURNER.encode() in cmdline.read_bytes()
        except OSError:  # gone meanwhile
            pass
    return n


@contextmanager
def cpu_load(n: int = 2, shared: bool = False):
    """n CPU-bound processes beside the runs (`python -c 'while 1: pass' tetra-burner`), stopped
    after. shared: count those already running on the machine (others' burners) and start only
    as many as make n, topping up every second while the runs go on (another's may stop)."""
    procs: list = []
    stop = threading.Event()

    def start(k):
        procs.extend(subprocess.Popen([sys.executable, "-c", "while 1: pass", BURNER])
                     for _ in range(k))

    def top_up():
        while not stop.wait(1.0):
            procs[:] = [p for p in procs if p.poll() is None]
            start(max(0, n - burners_running()))

    watcher = threading.Thread(target=top_up, daemon=True, name="cpu-load")
    if shared:
        start(max(0, n - burners_running()))
        watcher.start()
    else:
        start(n)
    try:
        yield procs
    finally:
        stop.set()
        if watcher.is_alive():
            watcher.join()  # it starts nothing once stopped
        for p in list(procs):
            p.kill()
        for p in list(procs):
            p.wait()


def runs_wanted() -> int:
    return int(os.environ.get("CLIENTCHECK_RUNS", "1"))
