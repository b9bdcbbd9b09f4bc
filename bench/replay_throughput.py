"""Replay throughput: a saturated 115200-baud drive link, every read a piece, against the
plain-Python framing loop over the same serial bytes (bench/traffic.py), in this process; and
the command as a user runs it against the bare mcap reader, whole processes.

    python bench/replay_throughput.py [--frames 400000] [--repeat 3] [--rounds 5] [--keep FILE]
                                      [--no-process] [--quick]

--quick (or TETRA_BENCH_QUICK=1): 2,000 frames, one run of each, small inputs: it shows the
bench runs and prints every figure line, in seconds; its figures mean nothing.

Two captures:
- distinct: every exchange differs from every other (random speeds, sensor words, odometry,
  encoder counts); judged by the grammar's generated decoders. The honest figure.
- cycled: the (request, answer) pairs a reference drive board gave to a session of every
  command, repeated; replay judges each repeated pair once (its cache of clean exchanges).
  Printed beside the honest figure, never instead of it.

IN-PROCESS aims: distinct >= 0.4x the plain loop (issue 16); 8 MB/s on the cycled capture
(issue 7). Each figure is the best of --repeat runs, the plain loop and replay in turn (the
machine is shared); the spread and each round's ratio are printed.

WHOLE PROCESS (bench/whole_process.py: interleaved over --rounds rounds, median ratio, load
average printed): `tetra-conform replay FILE` against `python bench/mcap_read.py FILE` (the mcap
reader alone iterating the file's messages), as message bytes per second of the same file, on
one of issue 25's captures (bench/inputs.py: 400 k BE exchanges, every request different,
imported with `import hexlog`) and on the distinct capture above. Aim (issue 25): >= 0.3x.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from traffic import distinct_exchanges, plain_loop, write_capture  # noqa: E402

from tetra_conformance.captures.make_samples import every_command  # noqa: E402
from tetra_conformance.captures.replay import replay_file  # noqa: E402
from tetra_conformance.conformance.reference_impl.serial_server import make_board  # noqa: E402
from tetra_conformance.spec import default_profile  # noqa: E402


def reference_pairs(profile):
    model = make_board("drive", profile=profile)
    pairs, now = [], 0.0
    for req in every_command("drive", profile):
        model.receive(req, now)
        now += 0.001
        pairs.append((req, model.poll(now)))
    return [(q, a) for q, a in pairs if a]


def best(fn, repeat):
    runs = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        runs.append(time.perf_counter() - t0)
    return min(runs), max(runs), out


def interleaved(first, second, repeat):
    """Both timed in turn, `repeat` rounds: -> (best, worst, result) of each, and each round's
    ratio first/second of times."""
    a, b, rounds = [], [], []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out1 = first()
        t1 = time.perf_counter()
        out2 = second()
        t2 = time.perf_counter()
        a.append(t1 - t0)
        b.append(t2 - t1)
        rounds.append((t1 - t0) / (t2 - t1))
    return (min(a), max(a), out1), (min(b), max(b), out2), rounds


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=400_000)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", help="write the distinct capture here and keep it")
    ap.add_argument("--rounds", type=int, default=5, help="whole-process rounds")
    ap.add_argument("--no-process", action="store_true", help="skip the whole-process figures")
    ap.add_argument("--inputs", default=None, help="folder of bench/inputs.py's files")
    ap.add_argument("--quick", action="store_true", help="tiny inputs, one run: the figure lines only")
    args = ap.parse_args()
    import inputs
    if inputs.quick_mode(args.quick):
        args.quick, args.frames, args.repeat, args.rounds = True, inputs.QUICK["frames"], 1, 1
        print("QUICK MODE: tiny inputs, one run each; the figures below mean nothing")
    print(f"IN-PROCESS (this process; {os.cpu_count()} cores, load average "
          f"{os.getloadavg()[0]:.1f} at the start)")
    profile = default_profile()
    tmp = tempfile.mkdtemp(prefix="tetra-bench-")
    results = {}
    for label in ("distinct", "cycled"):
        if label == "distinct":
            pairs = distinct_exchanges(args.frames // 2, profile=profile)
            path = args.keep or os.path.join(tmp, "distinct.mcap")
        else:
            pairs = reference_pairs(profile)
            path = os.path.join(tmp, "cycled.mcap")
        frames, nbytes = write_capture(path, pairs, profile=profile, frames=args.frames)
        cycles = -(-frames // (2 * len(pairs)))
        wire = (pairs * cycles)[:frames // 2]
        print(f"{label} capture: {frames:,} frames, {len(pairs):,} distinct exchanges, "
              f"{nbytes / 1e6:.1f} MB of serial traffic, file {os.path.getsize(path) / 1e6:.1f} MB")
        # interleaved, so a burst of load from other processes hits both alike
        (lo, hi, _), (rlo, rhi, rep), rounds = interleaved(
            lambda: plain_loop(wire), lambda: replay_file(path, profile), args.repeat)
        print(f"  plain loop        {nbytes / lo / 1e6:6.2f} MB/s (spread {nbytes / hi / 1e6:.2f}-{nbytes / lo / 1e6:.2f})")
        plain = nbytes / lo
        lo, hi = rlo, rhi
        print(f"  ratio in each round (plain time / replay time): "
              f"{', '.join(f'{r:.2f}' for r in rounds)}; median {statistics.median(rounds):.2f}")
        assert not rep.violations and rep.stopped is None, rep.violations[:3]
        print(f"  replay            {nbytes / lo / 1e6:6.2f} MB/s (spread {nbytes / hi / 1e6:.2f}-{nbytes / lo / 1e6:.2f}), "
              f"{frames / lo:,.0f} frames/s; 1 GB would take {1e9 / (nbytes / lo) / 60:.1f} min")
        results[label] = (nbytes / lo) / plain
        results[f"{label} MB/s"] = nbytes / lo / 1e6
        if label == "distinct":
            lo, hi, slow = best(lambda: replay_file(path, profile, fast=False), 1)
            assert slow.by_rule == rep.by_rule
            print(f"  replay, every frame the slow way {nbytes / lo / 1e6:6.2f} MB/s "
                  f"({(nbytes / lo) / plain:.2f}x the plain loop)")
            distinct_path = path
        else:
            os.remove(path)
    r = results["distinct"]
    load = os.getloadavg()[0]
    print(f"IN-PROCESS ratio distinct replay / plain loop: {r:.2f}x  <- the honest figure "
          f"(aim >= 0.4: {'met' if r >= 0.4 else 'NOT met'}; {results['distinct MB/s']:.1f} MB/s; "
          f"load {load:.1f})")
    # repetition helps only if the cycled capture replays faster than the distinct one
    gain = results["cycled MB/s"] / results["distinct MB/s"]
    verdict = "helped" if gain > 1.1 else "hurt" if gain < 0.9 else "made no difference"
    print(f"IN-PROCESS ratio cycled replay / plain loop:   {results['cycled']:.2f}x  (repetition "
          f"{verdict}: {results['cycled MB/s']:.1f} MB/s, {gain:.2f}x the distinct capture's; "
          f"aim 8 MB/s; load {load:.1f})")
    if not args.no_process:
        whole_process(args, distinct_path)
    if not args.keep:
        os.remove(distinct_path)


def whole_process(args, distinct_path):
    import inputs
    from mcap_read import message_bytes
    from whole_process import compare, report, script, tetra

    made = inputs.quick() if args.quick else inputs.make(args.inputs or inputs.DEFAULT_DIR, log=print)
    for label, path in (("issue 25's capture: "
                         + ("2 k" if args.quick else "400 k") + " BE exchanges, all different (import hexlog)",
                         made["captures"][0]),
                        ("the distinct capture above (every command, all different)", distinct_path)
                        )[:1 if args.quick else 2]:
        mb = message_bytes(path) / 1e6
        print(f"WHOLE PROCESS ({os.cpu_count()} cores): {label}; {mb:.1f} MB of message data, "
              f"file {os.path.getsize(path) / 1e6:.1f} MB; no cache")
        res = compare({"mcap reader": script("mcap_read.py", path), "replay": tetra("replay", path)},
                      args.rounds, warmup=not args.quick)
        report(res, "mcap reader", "replay",
               "replay / the bare mcap reader (message bytes per second)", aim=0.3)
        walls = sorted(res["wall"]["replay"])
        print(f"    replay: {mb / walls[len(walls) // 2]:.1f} MB/s of message data, median "
              f"(load {os.getloadavg()[0]:.1f})")


if __name__ == "__main__":
    main()
