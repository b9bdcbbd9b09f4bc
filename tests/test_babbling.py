"""A target that never stops sending (a babbling board) ends `check`, `fuzz` and `record` by
themselves, each saying "the target sends without being asked (N bytes in T s)": a failed
case, a finding, a recorder warning. The babbler is a real pty streaming random bytes."""
from __future__ import annotations

import os
import random
import signal
import subprocess
import sys
import time
import tty

import pytest

from tetra_conformance.transport import Babbling, SerialStream

SAYS = "the target sends without being asked"


class Babbler:
    """A pty whose far end sends seeded random bytes, about line rate, until stopped. The
    sender is a process of its own (forked): a thread would stall with the test's process (its
    GIL, its garbage collector) and a 50 ms pause reads as the quiet that ends a drain."""

    def __init__(self, seed=7):
        self.master, slave = os.openpty()
        tty.setraw(slave)
        self.path = os.ttyname(slave)
        self._slave = slave          # held open: bytes wait in the pty while no one reads
        os.set_blocking(self.master, False)
        rnd = random.Random(seed)
        self.pid = os.fork()
        if self.pid == 0:  # the sender: nothing of pytest's runs here, it only writes
            try:
                while True:
                    time.sleep(0.002)
                    try:
                        os.write(self.master, bytes(rnd.getrandbits(8) for _ in range(24)))
                    except (BlockingIOError, OSError):
                        pass  # the pty is full: nobody reads; keep trying
            finally:
                os._exit(0)

    def close(self):
        os.kill(self.pid, signal.SIGKILL)
        os.waitpid(self.pid, 0)
        for fd in (self.master, self._slave):
            os.close(fd)


@pytest.fixture
def babbler():
    b = Babbler()
    yield b
    b.close()


def cli(*args, timeout=90):
    return subprocess.run([sys.executable, "-m", "tetra_conformance", *map(str, args)],
                          capture_output=True, text=True, timeout=timeout)


def test_a_drain_is_bounded_by_bytes_and_time(babbler):
    s = SerialStream(babbler.path)
    try:
        t0 = time.monotonic()
        with pytest.raises(Babbling) as exc:
            # a long quiet window: on a loaded machine the sender may not run for 50 ms, and a
            # drain rightly ends on that much silence (opening the port flushed what waited)
            s.drain(quiet=0.4)
        assert time.monotonic() - t0 < 2 and SAYS in str(exc.value)
    finally:
        s.close()


def test_check_ends_on_a_babbling_board_with_a_failed_case(babbler, tmp_path):
    out = tmp_path / "r.json"
    r = cli("check", "drive", "--target", babbler.path, "--json", out)
    assert r.returncode == 1, (r.stdout[-800:], r.stderr[-800:])
    assert SAYS in r.stdout and "Traceback" not in r.stderr


def test_fuzz_ends_on_a_babbling_board_with_a_finding(babbler, tmp_path):
    r = cli("fuzz", "drive", "--target", babbler.path, "--cases", 50, "--findings", tmp_path)
    assert r.returncode == 1, (r.stdout[-800:], r.stderr[-800:])
    assert "babbling" in r.stdout and SAYS in r.stdout and "Traceback" not in r.stderr


def test_record_says_so_and_stops_cleanly(babbler, tmp_path):
    out = tmp_path / "b.mcap"
    proc = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "record", "drive", "--device",
                             babbler.path, "-o", str(out)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().startswith("host port:")
        deadline = time.monotonic() + 20
        line = ""
        while SAYS not in line and time.monotonic() < deadline:
            line = proc.stderr.readline()
        assert SAYS in line, line
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
    assert out.stat().st_size > 0
