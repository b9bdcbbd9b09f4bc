"""Round-trip latency of `tetra-conform serve drive --pty` (no --line-rate), as a host sees it:
pyserial on the pty, one AA request at a time.

    python bench/serial_latency.py [--n 5000]

Aim (issue 3): a valid frame answered within 1 ms at the 99th percentile.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time

import serial

from tetra_conformance.spec import serial_grammar


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=5000)
    ap.add_argument("--command", default="AA")
    args = ap.parse_args()
    g = serial_grammar()
    req = g.encode_request(args.command)
    p = subprocess.Popen([sys.executable, "-m", "tetra_conformance", "serve", "drive", "--pty"],
                         stdout=subprocess.PIPE, stdin=subprocess.DEVNULL, text=True)
    try:
        port = serial.Serial(p.stdout.readline().strip(), 115200, timeout=1)
        size = len(g.encode_reply(g.lookup(args.command), g.decode(req).fields or
                                  {"left_status": 0x2C, "left_error": 0x32, "right_status": 0x2C,
                                   "right_error": 0x32, "bumpers_8_5": 0, "bumpers_4_1": 0,
                                   "estop": 0, "direction": 0}))
        lat = []
        for _ in range(200):  # warm-up
            port.write(req)
            port.read(size)
        for _ in range(args.n):
            t0 = time.perf_counter()
            port.write(req)
            got = port.read(size)
            lat.append(time.perf_counter() - t0)
            assert len(got) == size
        lat.sort()
        q = lambda f: lat[min(len(lat) - 1, int(f * len(lat)))] * 1e6  # noqa: E731
        print(f"{args.n} round trips of {args.command} over a pty: "
              f"median {q(0.5):.0f} us, p90 {q(0.9):.0f} us, p99 {q(0.99):.0f} us, "
              f"max {lat[-1] * 1e6:.0f} us, mean {statistics.mean(lat) * 1e6:.0f} us")
        print(f"p99 / 1 ms aim: {q(0.99) / 1000:.2f}")
    finally:
        p.terminate()
        p.wait(5)


if __name__ == "__main__":
    main()
