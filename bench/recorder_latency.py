"""What the recorder adds to a round trip: AA requests to a reference drive board, straight
to its pty and through `tetra-conform record drive --device <pty> --pty`.

    python bench/recorder_latency.py [--n 3000]

Aim (issue 7): no more than a millisecond of added delay.
"""
from __future__ import annotations

import argparse
import os
import signal
import statistics
import subprocess
import sys
import tempfile
import time

import serial

from tetra_conformance.spec import serial_grammar


def round_trips(path, n, req, want):
    port = serial.Serial(path, 115200, timeout=2)
    out = []
    for _ in range(n):
        t0 = time.perf_counter()
        port.write(req)
        got = port.read(want)
        out.append(time.perf_counter() - t0)
        assert len(got) == want, got
    port.close()
    out.sort()
    return out


def pct(xs, p):
    return xs[min(len(xs) - 1, int(p * len(xs)))] * 1e3


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=3000)
    args = ap.parse_args()
    g = serial_grammar()
    req = g.encode_request("AA")
    board = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", "drive", "--pty"],
                             stdout=subprocess.PIPE, stdin=subprocess.PIPE, text=True)
    tmp = tempfile.mkdtemp(prefix="tetra-bench-")
    try:
        path = board.stdout.readline().strip()
        direct = round_trips(path, args.n, req, 12)
        rec = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "record", "drive", "--device", path,
                                "--pty", "-o", os.path.join(tmp, "b.mcap")], stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        host = rec.stdout.readline().split(": ", 1)[1].strip()
        via = round_trips(host, args.n, req, 12)
        rec.send_signal(signal.SIGINT)
        rec.wait(10)
    finally:
        board.terminate()
    for label, xs in (("direct", direct), ("through the recorder", via)):
        print(f"{label:22}: median {pct(xs, 0.5):.3f} ms, p99 {pct(xs, 0.99):.3f} ms")
    added50 = pct(via, 0.5) - pct(direct, 0.5)
    added99 = pct(via, 0.99) - pct(direct, 0.99)
    print(f"added by the recorder : median {added50:.3f} ms, p99 {added99:.3f} ms (aim <= 1 ms) -> "
          f"{'met' if added99 <= 1.0 else 'NOT met at p99'}{'' if added50 <= 1.0 else ', NOT met at the median'}")


if __name__ == "__main__":
    main()
