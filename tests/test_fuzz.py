"""Fuzz campaigns: clean reference targets give nothing, every fault gives a finding that
replays and was shrunk, same seed same inputs, the state machines, the shrinker, the harness
targets, and hardware safety (no motion, no writes unless allowed)."""
import contextlib
import io
import json
import os
import random
import subprocess
import sys
import types

import pytest
from hypothesis import HealthCheck, Phase, given, settings, strategies as st

from tetra_conformance.conformance.cli import main
from tetra_conformance.conformance.reference_impl.faults import FAULTS
from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board
from tetra_conformance.fuzz import machines
from tetra_conformance.fuzz.generate import SerialGenerator, TcpGenerator
from tetra_conformance.fuzz.inputs import FuzzInput
from tetra_conformance.fuzz.shrink import shrink
from tetra_conformance.spec import default_profile, serial_grammar
from tetra_conformance.spec.tcp_module import tcp_grammar

PROFILE = default_profile()


def cli(*args, **kw):
    return subprocess.run([sys.executable, "-m", "tetra_conformance", *map(str, args)],
                          capture_output=True, text=True, timeout=600, **kw)


def cli_here(*args):
    """The same command in this process: the fault matrix runs ~150 of them, and a fresh
    interpreter for each (imports, grammar generation) cost more than the campaigns."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main([str(a) for a in args])
    return types.SimpleNamespace(returncode=rc, stdout=out.getvalue(), stderr=err.getvalue())


@pytest.mark.parametrize("board", ["power", "drive", "tcp"])
def test_a_default_campaign_against_the_clean_reference_finds_nothing(board, tmp_path):
    r = cli("fuzz", board, "--findings", tmp_path / "f", "--json", tmp_path / "s.json")
    assert r.returncode == 0, r.stdout + r.stderr
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["cases"] == 2000 and s["findings"] == [] and "Traceback" not in r.stderr
    assert len(s["kinds"]) >= 10  # the mutations all ran
    # (a timing hiccup of a loaded machine that no replay shows again is written as unconfirmed-*)
    assert not (tmp_path / "f").exists() or not [p for p in (tmp_path / "f").iterdir()
                                                 if not p.name.startswith("unconfirmed-")]


# A fault both serial boards have is built once, in the board code they share: by default each
# such fault runs on one of them, in turn (both boards stay covered), and on the TCP module where
# it has one (its own code); TETRA_FUZZ_EVERY_BOARD=1 runs every fault on every board it has.
EVERY_BOARD = os.environ.get("TETRA_FUZZ_EVERY_BOARD") == "1"
SERIAL = ("power", "drive")
_SHARED = [f.name for f in FAULTS if all(b in f.boards for b in SERIAL)]
MATRIX = [(f.name, b) for f in FAULTS for b in f.boards
          if EVERY_BOARD or b not in SERIAL or f.name not in _SHARED
          or b == SERIAL[_SHARED.index(f.name) % 2]]
# A new connection that waits a second for its accept (the profile allows 1000 ms) comes out as
# a late answer, no answer, or a stopped target, or on time, by a few ms either way (the first
# input after connecting is timed from its write, the sleep from the connect): the replay need
# not show the same rule, nor any.
TIMING_AMBIGUOUS = {"accept-sleep"}
SHRINK_TRIES = 4   # that it shrinks, and that --shrink-tries holds, not how small it gets
# A finding replayed on the reference with another fault (the option, not the fault, is what is
# checked): once per board, on its first fault of the matrix (a process of 2-3 s each).
REPLAYED_ELSEWHERE = {next(m for m in MATRIX if m[1] == b) for b in ("power", "drive", "tcp")}


@pytest.mark.parametrize("fault,board", MATRIX, ids=[f"{f}-{b}" for f, b in MATRIX])
def test_every_fault_gives_a_finding_that_replays_and_was_shrunk(fault, board, tmp_path):
    out = tmp_path / "findings"
    # a smaller budget than the default: one finding is the point, and each costs shrinking (a
    # few tries show it shrinks; on a TCP link that drops answers each try waits out a second)
    r = cli_here("fuzz", board, "--fault", fault, "--cases", 400, "--max-findings", 1, "--findings", out,
                 "--shrink-tries", SHRINK_TRIES)
    assert r.returncode == 1, f"{fault} on {board}: nothing found\n{r.stdout}{r.stderr}"
    files = sorted(out.glob("*.json"))
    assert files
    data = json.loads(files[0].read_text())
    assert data["length"] <= data["original_length"] and data["faults"] == [fault]
    # it was shrunk (an end check's finding, or the connection churn's, has no bytes to cut:
    # a slow accept is found by either, whichever comes first), and --shrink-tries holds
    assert (data["input"]["kind"] in ("end-check", "connections") or data["shrink_tries"] > 0) \
        and data["shrink_tries"] <= SHRINK_TRIES
    assert data["expected"] is not None and data["input_hex"] is not None and data["seed"] == 0
    again = cli_here("fuzz", board, "--replay", files[0])
    if fault in TIMING_AMBIGUOUS:  # which timing rule a slow accept trips depends on the machine
        assert again.returncode in (0, 1) and again.stdout.startswith(("reproduced", "not ")), again.stdout
    else:
        assert again.returncode == 1 and again.stdout.startswith("reproduced: " + data["rule"]), again.stdout
    if (fault, board) in REPLAYED_ELSEWHERE:
        clean = cli_here("fuzz", board, "--replay", files[0], "--target", "reference", "--fault",
                         "stray-prefix" if fault != "stray-prefix" and board != "tcp" else fault)
        assert clean.returncode in (0, 1)  # another fault: reproduces or not, but says which
        assert clean.stdout.startswith(("reproduced", "not ")), clean.stdout


def test_same_seed_same_inputs_other_seed_others():
    g = serial_grammar("manual", PROFILE)

    def inputs(seed):
        gen, rnd = SerialGenerator(g, "drive", PROFILE), random.Random(seed)
        return [gen.case(rnd) for _ in range(300)]
    assert inputs(7) == inputs(7)
    assert inputs(7) != inputs(8)
    tg = TcpGenerator(tcp_grammar("2024-01-25"), PROFILE)
    a, b = random.Random(3), random.Random(3)
    assert [tg.case(a) for _ in range(100)] == [tg.case(b) for _ in range(100)]


@given(st.lists(st.binary(min_size=1, max_size=30), min_size=1, max_size=6), st.binary(min_size=1, max_size=3))
def test_shrinking_keeps_the_failure_and_never_grows(pieces, needle):
    data = b"".join(pieces)
    if needle not in data:
        pieces = pieces + [needle]
    inp = FuzzInput("x", tuple((p, 0.01) for p in pieces))
    fails = lambda x: needle in x.data  # noqa: E731
    small, tries = shrink(inp, fails)
    assert fails(small) and len(small) <= len(inp) and tries <= 150
    assert len(small) <= len(needle) + 2 * max(len(p) for p in pieces)


@pytest.mark.parametrize("machine", [machines.PowerMachine, machines.DriveMachine, machines.TcpMachine,
                                     machines.TcpServerMachine])
def test_the_state_machines_hold_on_the_clean_models(machine):
    t = machine.TestCase()
    # (the server machine starts a server per example: fewer of them)
    t.settings = settings(max_examples=8 if machine is machines.TcpServerMachine else 25,
                          stateful_step_count=25, deadline=None,
                          suppress_health_check=list(HealthCheck))
    t.runTest()


class FaultyPower(machines.PowerMachine):
    faults = ("lrc-wrong-bytes",)


class ForgetfulDrive(machines.DriveMachine):
    faults = ("no-range-checks",)


class SplittingServer(machines.TcpServerMachine):
    faults = ("one-read-one-request",)


@pytest.mark.parametrize("machine", [FaultyPower, ForgetfulDrive, SplittingServer])
def test_the_state_machines_catch_a_faulty_model(machine):
    t = machine.TestCase()
    # derandomized: the same sequences every run, so this shows the machine catching the fault
    # rather than a lucky draw; not shrunk: that it fails is what is shown (shrinking the
    # sequence took most of the time)
    t.settings = settings(max_examples=100, stateful_step_count=25, deadline=None, database=None,
                          derandomize=True, suppress_health_check=list(HealthCheck),
                          phases=[Phase.explicit, Phase.reuse, Phase.generate])
    with pytest.raises(Exception):
        t.runTest()


def _harness():
    import importlib.util
    from pathlib import Path
    path = Path(__file__).resolve().parents[1] / "fuzz" / "atheris_harness.py"
    spec = importlib.util.spec_from_file_location("atheris_harness", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


HARNESS = _harness()


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_the_harness_targets_raise_only_project_errors(data):
    for target in HARNESS.TARGETS.values():
        target(data)  # each swallows only the project's own errors: anything else fails here


def test_the_atheris_harness_runs_as_a_script():
    pytest.importorskip("atheris")
    # (each start instruments everything loaded: ~7 s; 500 runs show it runs, a campaign's
    # millions are the README's)
    for target in ("capture",):
        r = subprocess.run([sys.executable, "fuzz/atheris_harness.py", target, "-runs=500"],
                           capture_output=True, text=True, timeout=300,
                           cwd=str(__import__("pathlib").Path(__file__).resolve().parents[1]))
        assert r.returncode == 0, r.stderr[-2000:]
        assert "Done 500 runs" in r.stderr


MOTION = {c.code for c in serial_grammar().enabled("drive") if c.motion}
WRITES = {c.code for c in serial_grammar().enabled("drive") if c.persistent}


def test_on_hardware_a_campaign_sends_no_motion_or_writes_unless_allowed_and_stops_the_wheels(tmp_path):
    seen = []
    # a board we serve ourselves but address as a device: the campaign treats it as hardware
    server = start_pty_board("drive", profile=PROFILE, observer=lambda t, d, b: seen.append((d, b)))
    try:
        r = cli("fuzz", "drive", "--target", server.path, "--cases", 300, "--findings", tmp_path)
        assert r.returncode == 0, r.stdout + r.stderr
    finally:
        server.shutdown()
    g = serial_grammar()
    from tetra_conformance.spec import split_frames, Frame
    sent = b"".join(b for d, b in seen if d == "rx")
    frames = [e.raw for e in split_frames(sent, "request") if isinstance(e, Frame)]
    codes = []
    for raw in frames:
        d = g.decode(raw, "drive")
        if d.lrc_ok and not d.errors:
            codes.append((d.command, d.values))
    moving = [c for c in codes if c[0] in MOTION]
    assert moving == [("BE", (0, 0))], moving  # only the stop at the end
    assert not [c for c in codes if c[0] in WRITES]


def test_bad_fuzz_arguments_exit_2_with_a_message(tmp_path):
    bad = tmp_path / "x.json"
    bad.write_text("{}")
    for args, words in ((("fuzz", "drive", "--replay", bad), "not a finding file"),
                        (("fuzz", "drive", "--fault", "nope"), "nope"),
                        (("fuzz", "tcp", "--target", "127.0.0.1:1"), "cannot connect"),
                        (("fuzz", "drive", "--target", tmp_path / "no-such-port"), "cannot open")):
        r = cli(*args)
        assert r.returncode == 2 and words in r.stderr and "Traceback" not in r.stderr, (args, r.stderr)


def test_the_read_back_oracle_catches_a_board_that_forgets_what_it_was_told():
    from tetra_conformance.conformance.reference_impl.power_board import PowerBoard
    from tetra_conformance.fuzz.campaign import Campaign
    from tetra_conformance.fuzz.oracle import SerialOracle
    from tetra_conformance.fuzz.openers import ModelOpener
    from tetra_conformance.fuzz.targets import ModelTarget

    class Forgetful(PowerBoard):  # a seeded fault no `--fault` offers: PO answers OK, sets nothing
        def cmd_PO(self, f, now):
            return {}

    class Opener(ModelOpener):
        def __init__(self):
            self._make = lambda now: Forgetful(profile=PROFILE, now=now)

        def open(self):
            return ModelTarget(self._make)
        fresh = open

    g = serial_grammar("manual", PROFILE)
    s = Campaign(board="power", opener=Opener(), oracle=SerialOracle(g, "power", PROFILE),
                 generator=SerialGenerator(g, "power", PROFILE), seed=3, cases=2000).run()
    state = [f for f in s.findings if f.rule == "state"]
    assert state and "PI reads back" in state[0].detail, [f.detail for f in s.findings]


def test_on_a_real_tcp_module_a_campaign_changes_no_maps_or_modes_unless_allowed(tmp_path):
    from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
    from tetra_conformance.spec.tcp_module import tcp_grammar
    server, (host, port), stop = start_tcp_thread(revision="2024-01-25", state_dir=tmp_path, quiet=True)
    seen = []
    server.observer = lambda t, d, data, peer: seen.append(data) if d == "rx" else None
    try:
        r = cli("fuzz", "tcp", "--target", f"{host}:{port}", "--revision", "2024-01-25", "--cases", 300,
                "--findings", tmp_path / "f")
        assert r.returncode == 0, r.stdout + r.stderr
    finally:
        stop()
    g = tcp_grammar("2024-01-25")
    forbidden = {c.code for c in g.commands.values() if c.changes_state or c.motion}
    assert {"LDL", "MDL", "KILL", "MSV"} <= forbidden
    sent = [g.decode(m).command for m in g.split(b"".join(seen))]
    assert sent and not forbidden & set(sent), forbidden & set(sent)


def test_fuzz_names_a_bad_answer_with_the_rule_replay_gives_it(tmp_path):
    """One vocabulary: an answer with a wrong LRC is `bad-lrc` in a fuzz finding, as in replay
    (the faulty sample's answers) and clientcheck; not a fuzz-only `bad-answer`."""
    from tetra_conformance.captures.replay import replay_file
    from pathlib import Path
    r = cli_here("fuzz", "drive", "--target", "model", "--fault", "lrc-wrong-bytes", "--cases", 300,
                 "--max-findings", 1, "--findings", tmp_path / "f", "--json", tmp_path / "s.json")
    assert r.returncode == 1, r.stdout
    assert [f["rule"] for f in json.loads((tmp_path / "s.json").read_text())["findings"]] == ["bad-lrc"]
    sample = Path(__file__).resolve().parents[1] / "captures" / "samples" / "drive-faulty-late-lrc.mcap"
    assert "bad-lrc" in {str(v.rule) for v in replay_file(sample, PROFILE).violations}
