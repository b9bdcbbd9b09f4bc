"""Replay throughput on a large capture: a saturated 115200-baud drive link, every read a piece.

    python bench/replay_throughput.py [--frames 1000000] [--keep FILE]

The capture is made by cycling the (request, answer) pairs a reference drive board gave to a
session of every command, laid out back to back at wire speed. Aim (issue 7): at least 8 MB/s
of serial traffic (a day of a saturated link, about 1 GB, in under two minutes).
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time

from tetra_conformance.captures.make_samples import every_command
from tetra_conformance.captures.replay import replay_file
from tetra_conformance.captures.writer import CaptureWriter
from tetra_conformance.conformance.reference_impl.serial_server import make_board
from tetra_conformance.spec import default_profile
from tetra_conformance.spec.framing import BYTE_TIME


def exchanges(profile):
    model = make_board("drive", profile=profile)
    pairs, now = [], 0.0
    for req in every_command("drive", profile):
        model.receive(req, now)
        now += 0.001
        pairs.append((req, model.poll(now)))
    return [(q, a) for q, a in pairs if a]


def make_capture(path, frames, profile):
    pairs = exchanges(profile)
    t = 1_700_000_000 * 10**9
    n = 0
    with CaptureWriter(path, board="drive", profile=profile.name, clock_ns=lambda: t) as w:
        while n < frames:
            for req, ans in pairs:
                w.add("drive", "host_to_board", req, t)
                t += int((len(req) * BYTE_TIME + 0.0002) * 1e9)
                t += int(len(ans) * BYTE_TIME * 1e9)
                w.add("drive", "board_to_host", ans, t)
                t += 100_000
                n += 2
        nbytes = w.bytes
    return n, nbytes


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1_000_000)
    ap.add_argument("--keep", help="write the capture here and keep it")
    args = ap.parse_args()
    profile = default_profile()
    path = args.keep or os.path.join(tempfile.mkdtemp(prefix="tetra-bench-"), "big.mcap")
    t0 = time.perf_counter()
    frames, nbytes = make_capture(path, args.frames, profile)
    made = time.perf_counter() - t0
    size = os.path.getsize(path)
    print(f"capture: {frames} frames, {nbytes / 1e6:.1f} MB of serial traffic, file {size / 1e6:.1f} MB "
          f"(written in {made:.1f} s)")
    t0 = time.perf_counter()
    rep = replay_file(path, profile)
    took = time.perf_counter() - t0
    assert not rep.violations and rep.stopped is None, rep.violations[:3]
    mbs = nbytes / took / 1e6
    print(f"replay: {took:.2f} s, {frames / took:,.0f} frames/s, {mbs:.2f} MB/s of serial traffic; "
          f"1 GB would take {1e9 / (nbytes / took) / 60:.1f} min (aim: 8 MB/s, under 2 min) -> "
          f"{'met' if mbs >= 8 else 'NOT met'}")
    # The fast path judges each distinct (request, answer) pair once; a capture of ever-new
    # exchanges gets the slow path, frame by frame: measure it too, on part of the frames.
    t0 = time.perf_counter()
    slow = replay_file(path, profile, fast=False)
    took_slow = time.perf_counter() - t0
    assert slow.by_rule == rep.by_rule
    print(f"replay without the fast path: {took_slow:.2f} s, {frames / took_slow:,.0f} frames/s, "
          f"{nbytes / took_slow / 1e6:.2f} MB/s (what a capture of all-different exchanges gets)")
    if not args.keep:
        os.remove(path)


if __name__ == "__main__":
    main()
