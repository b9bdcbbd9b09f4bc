"""Run the CLI in-process on one hostile input and hold it to what a user is promised: exit 0, 1
or 2 (never 3), a one-line error, bounded time and memory, no traceback.

In-process (main(argv), not a subprocess) so thousands of inputs cost seconds. Time is bounded
by a watchdog (an interval timer in the main thread), not asserted as a speed: an input that
hangs is stopped and reported. Memory is the growth of the process's peak RSS during the call
(Linux: the peak is reset through /proc/self/clear_refs before each input).
"""
from __future__ import annotations

import contextlib
import io
import signal
import threading
import time
from dataclasses import dataclass

from tetra_conformance.conformance.cli import main

SECONDS = 10.0       # an input that runs longer is a hang
MEGABYTES = 200      # an input that takes more (peak RSS growth) is a memory blow-up
CLICK_USAGE = ("Usage:", "Try ", "Error:")


class Hang(BaseException):
    """Raised by the watchdog; a BaseException so the CLI's own `except Exception` lets it by."""


@dataclass
class Result:
    argv: list
    rc: int | str   # 'hang' when the watchdog stopped it
    out: str
    err: str
    seconds: float
    peak_mb: float | None   # None where the peak cannot be measured


def _status_kb(key):
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key):
                    return int(line.split()[1])
    except OSError:
        pass
    return None


def _reset_peak():
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
        return True
    except OSError:
        return False


def run_cli(argv, seconds=SECONDS) -> Result:
    argv = [str(a) for a in argv]
    out, err = io.StringIO(), io.StringIO()
    watchdog = threading.current_thread() is threading.main_thread()
    before = _status_kb("VmRSS:") if _reset_peak() else None
    if watchdog:
        def _fire(*_):
            raise Hang(f"{argv} ran past {seconds} s")
        old = signal.signal(signal.SIGALRM, _fire)
        signal.setitimer(signal.ITIMER_REAL, seconds)
    t0 = time.monotonic()
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            rc = main(argv)
    except Hang:
        rc = "hang"  # reported by assert_handled, so Hypothesis shrinks it like any failure
    finally:
        if watchdog:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
    took = time.monotonic() - t0
    peak = _status_kb("VmHWM:")
    peak_mb = (peak - before) / 1024 if before is not None and peak is not None else None
    return Result(argv, rc, out.getvalue(), err.getvalue(), took, peak_mb)


def error_lines(r: Result):
    return [ln for ln in r.err.splitlines() if ln.strip()]


def assert_handled(r: Result, megabytes=MEGABYTES):
    """Exit 0/1/2, no traceback or internal error, one line per error, memory bounded."""
    where = f"{r.argv}: rc {r.rc}, stderr {r.err[-600:]!r}"
    assert r.rc != "hang", f"{r.argv} ran past its time limit ({r.seconds:.1f} s)"
    assert r.rc in (0, 1, 2), where
    assert "Traceback" not in r.err and "Traceback" not in r.out, where
    assert "internal error" not in r.err, where
    lines = error_lines(r)
    if lines and lines[0].startswith("error:"):
        assert len(lines) == 1, f"more than one line for one error: {where}"
    elif any(ln.startswith(CLICK_USAGE) for ln in lines):
        assert sum(ln.startswith("Error:") for ln in lines) == 1, where
    if r.rc == 2:
        assert lines or r.out.strip(), f"exit 2 without saying why: {where}"
    if r.peak_mb is not None:
        assert r.peak_mb < megabytes, f"{r.argv} took {r.peak_mb:.0f} MB"
