"""How long `check` takes against a reference board paced at 115200 baud (`--line-rate`),
against what the run cannot save: the wire time of every byte it exchanged plus the waits the
protocol and its timing cases require (silences judged over the response timeout, a watchdog
left to expire, wheels left to turn).

    python bench/check_line_rate.py [--board drive] [--runs 3]

Aim (issue 5): run time <= 1.2 x (wire time + required waits).
"""
from __future__ import annotations

import argparse
import time

from tetra_conformance.conformance.runner import cases_for, open_target, run_cases
from tetra_conformance.spec import load_profile
from tetra_conformance.spec.framing import BYTE_TIME


def one_run(board):
    profile = load_profile(None)
    cases = cases_for(board, profile, profile.revision)
    with open_target(board, "reference", profile, profile.revision, line_rate=True) as (ctx, server):
        t0 = time.monotonic()
        results, _ = run_cases(ctx, cases, server, profile.revision)
        took = time.monotonic() - t0
        nbytes = ctx.link.bytes_sent + ctx.link.bytes_received
        waits = ctx.link.required_wait
    failed = [r.case.id for r in results if r.verdict == "fail"]
    return took, nbytes, waits, len(results), failed


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--board", default="drive", choices=["drive", "power"])
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    print(f"check {args.board} --line-rate, {args.runs} runs")
    ratios = []
    for i in range(args.runs):
        took, nbytes, waits, n, failed = one_run(args.board)
        wire = nbytes * BYTE_TIME
        floor = wire + waits
        ratios.append(took / floor)
        print(f"  run {i + 1}: {n} cases in {took:.3f} s; {nbytes} bytes = {wire:.3f} s of wire time, "
              f"required waits {waits:.3f} s; floor {floor:.3f} s; ratio {took / floor:.2f}"
              + (f"; FAILED {failed}" if failed else ""))
    worst = max(ratios)
    print(f"worst ratio {worst:.2f} (aim <= 1.20): {'met' if worst <= 1.2 else 'NOT met'}")


if __name__ == "__main__":
    main()
