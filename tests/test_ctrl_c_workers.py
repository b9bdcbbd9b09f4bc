"""Ctrl-C on a command that runs workers: the terminal sends SIGINT to every process of the
foreground group, workers included. The command must end with exit 130, no worker's traceback,
no leaked semaphores and no process left behind. Whole processes, real signals.

The local pool (`replay --workers 2`) is in the default suite; Dask's local cluster (which takes
seconds to start) and bench/scale.py with TETRA_BENCH_LONG=1.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "captures" / "samples" / "drive-manual-examples.mcap"
LONG = os.environ.get("TETRA_BENCH_LONG", "") not in ("", "0")


def children(pid) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as f:
            return [int(x) for x in f.read().split()]
    except OSError:
        return []


def in_session(sid) -> list[str]:
    out = subprocess.run(["ps", "-o", "pid=,args=", "-s", str(sid)], capture_output=True, text=True)
    return out.stdout.splitlines()


def ctrl_c(argv, ready, timeout=120):
    """Start argv in a session of its own, wait until ready(pid) says its workers run, send
    SIGINT to the whole group as a terminal does -> (exit code, output, processes left)."""
    proc = subprocess.Popen(argv, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            start_new_session=True)
    try:
        end = time.monotonic() + timeout
        while not ready(proc.pid):
            assert proc.poll() is None, proc.stdout.read().decode(errors="replace")
            assert time.monotonic() < end, "the workers never started"
            time.sleep(0.1)
        time.sleep(0.5)
        os.killpg(proc.pid, signal.SIGINT)
        out, _ = proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    deadline = time.monotonic() + 10
    while in_session(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.2)
    return proc.returncode, out.decode(errors="replace"), in_session(proc.pid)


@pytest.mark.skipif(sys.platform != "linux", reason="reads /proc for the workers")
def test_ctrl_c_on_replay_with_a_local_pool_leaves_nothing():
    argv = [sys.executable, "-m", "tetra_conformance", "replay", *[str(SAMPLE)] * 400, "--workers", "2"]
    rc, out, left = ctrl_c(argv, lambda pid: len(children(pid)) >= 2)
    assert rc == 130, out[-2000:]
    assert "Traceback" not in out and "leaked" not in out, out[-2000:]
    assert left == [], left


@pytest.mark.skipif(not LONG, reason="Dask's cluster takes seconds to start: TETRA_BENCH_LONG=1")
def test_ctrl_c_on_bench_scale_fuzz_on_dask_leaves_nothing():
    argv = [sys.executable, "-u", str(ROOT / "bench" / "scale.py"), "--quick", "--no-process",
            "--no-tasks", "--no-large", "--fuzz-cases", "20"]
    # ready once Dask's workers (grandchildren: fork server and the processes it forks) run
    rc, out, left = ctrl_c(argv, lambda pid: len(in_session(pid)) >= 4)
    assert rc == 130, out[-2000:]
    assert "Traceback" not in out and "leaked" not in out, out[-2000:]
    assert "stopped (Ctrl-C)" in out
    assert left == [], left
