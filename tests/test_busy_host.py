"""Verdicts that hold when the host stalls the harness: `check` and `fuzz` run as whole processes
against correct targets in processes of their own, while the harness is stopped again and again
(SIGSTOP, as a loaded or paused host stops it). Nothing fails and nothing is found on that
evidence; the seeded timing faults are still caught on the same stalling host."""
import contextlib
import json
import os
import signal
import subprocess
import sys
import threading

import pytest

from tetra_conformance.conformance.reference_impl.serial_server import start_pty_board
from tetra_conformance.conformance.reference_impl.tcp_server import start_tcp_thread
from tetra_conformance.spec import default_profile

pytestmark = pytest.mark.skipif(not hasattr(signal, "SIGSTOP"), reason="needs SIGSTOP")

STOP_S = 0.25   # longer than any limit judged (100 ms answers, 50 ms between pieces)
EVERY = 4       # every 4th answer the board writes, the harness is stopped as it comes


def tool(*args):
    return [sys.executable, "-m", "tetra_conformance", *map(str, args)]


class Stalls:
    """Stops the harness (`pid`) for `stop` s just before every `every`-th answer goes out: the
    answer is on time, the harness reads it late."""

    def __init__(self, every=EVERY, stop=STOP_S):
        self.every, self.stop = every, stop
        self.pid, self.stops, self.answers = None, 0, 0

    def observe(self, t, direction, data, peer=None):
        if direction != "tx" or self.pid is None:
            return
        self.answers += 1
        if self.answers % self.every:
            return
        with contextlib.suppress(ProcessLookupError):
            os.kill(self.pid, signal.SIGSTOP)
            self.stops += 1
            threading.Timer(self.stop, _cont, (self.pid,)).start()


@contextlib.contextmanager
def stalling_board(board="drive", faults=()):
    """Our board on a pty in this process, addressed by the tool as a device, stopping it as it
    answers. -> (pty path, Stalls)."""
    stalls = Stalls()
    server = start_pty_board(board, profile=default_profile(), faults=faults, observer=stalls.observe)
    try:
        yield server.path, stalls
    finally:
        server.shutdown()


def _cont(pid):
    with contextlib.suppress(ProcessLookupError):
        os.kill(pid, signal.SIGCONT)


def run_stalled(args, stalls):
    p = subprocess.Popen(tool(*args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stalls.pid = p.pid
    try:
        out, err = p.communicate(timeout=600)
    finally:
        stalls.pid = None
        _cont(p.pid)
    return subprocess.CompletedProcess(p.args, p.returncode, out, err)


CASES = ("--case", "DRV-AA", "--case", "DRV-FRM", "--case", "DRV-TIM", "--case", "DRV-GEN")


def test_check_against_a_correct_board_passes_while_the_harness_stalls(tmp_path):
    with stalling_board() as (pty, stalls):
        r = run_stalled(["check", "drive", "--target", pty, *CASES, "--json", tmp_path / "r.json"], stalls)
    assert stalls.stops >= 3, "the harness was not stopped: this proves nothing"
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    cases = json.loads((tmp_path / "r.json").read_text())["cases"]
    assert not [c for c in cases if c["verdict"] == "fail"]
    again = [c for c in cases if c.get("judged_again_host_stall_ms")]
    # the stalls hit some judgements (each says so); every frame records the stall beside it
    assert again and all("judged again: the host stalled" in c["detail"] or c["verdict"] == "skipped"
                         for c in again), [c["detail"] for c in again]
    assert all("host_stall_ms" in f for c in cases for f in c["frames"])


def test_a_late_board_still_fails_while_the_harness_stalls(tmp_path):
    with stalling_board(faults=("late-answer",)) as (pty, stalls):
        r = run_stalled(["check", "drive", "--target", pty, *CASES, "--json", tmp_path / "r.json"], stalls)
    assert r.returncode == 1, r.stdout[-3000:]
    cases = json.loads((tmp_path / "r.json").read_text())["cases"]
    late = [c for c in cases if c["verdict"] == "fail" and c["failure"]["rule"] == "late-answer"]
    assert len(late) >= 3, [c["detail"] for c in cases]


def test_fuzz_finds_nothing_on_a_correct_board_and_the_late_one_while_the_harness_stalls(tmp_path):
    with stalling_board() as (pty, stalls):
        r = run_stalled(["fuzz", "drive", "--target", pty, "--cases", 80, "--findings",
                         tmp_path / "f", "--json", tmp_path / "s.json"], stalls)
    assert stalls.stops >= 3
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    s = json.loads((tmp_path / "s.json").read_text())
    assert s["findings"] == [] and s["judged_again"], s
    with stalling_board(faults=("late-answer",)) as (pty, stalls):
        r = run_stalled(["fuzz", "drive", "--target", pty, "--cases", 40, "--max-findings", 1,
                         "--findings", tmp_path / "g", "--json", tmp_path / "t.json"], stalls)
    assert r.returncode == 1, r.stdout[-3000:]
    assert [f["rule"] for f in json.loads((tmp_path / "t.json").read_text())["findings"]] == ["late-answer"]


def test_check_tcp_passes_a_correct_module_and_still_fails_a_sleeping_accept_while_the_harness_stalls(tmp_path):
    """The connection churn (TCP-CON-001) was the false failure of a loaded machine."""
    for faults, want in (((), 0), (("accept-sleep",), 1)):
        server, (host, port), stop = start_tcp_thread(revision="2024-01-25", faults=list(faults),
                                                      state_dir=tmp_path, quiet=True)
        stalls = Stalls()
        server.observer = stalls.observe
        try:
            r = run_stalled(["check", "tcp", "--target", f"{host}:{port}", "--case", "TCP-CON-001",
                             "--case", "TCP-ANS-001", "--case", "TCP-STATUS-001",
                             "--json", tmp_path / "r.json"], stalls)
        finally:
            stop()
        assert stalls.stops >= 1 and r.returncode == want, (faults, r.stdout[-3000:])
        cases = {c["id"]: c for c in json.loads((tmp_path / "r.json").read_text())["cases"]}
        if faults:
            assert cases["TCP-CON-001"]["verdict"] == "fail" and "new connection" in cases["TCP-CON-001"]["detail"]
