"""clientcheck's false alarms and misses, measured as an integrator runs it: every host of the
corpus (tests/hosts/) run N times under `tetra-conform clientcheck` (or against `serve
--strict --report`), with two CPU-bound processes beside it.

    python bench/clientcheck_corpus.py [--runs 30] [--serve] [--load 2] [--only STYLE ...]

Prints, per correct style and board, the runs with any violation (aim: 0 of N); per buggy
host, the runs that named the rule it breaks (aim: N of N); and for the racy variants (the
mistake made microseconds after the next request, which a pty cannot show reliably) how many
runs and how many of their requests were flagged. Every run is a fresh pair of processes:
no cache, no warm state carries from one run to the next.
"""
from __future__ import annotations

import argparse
import signal
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "hosts"))

from corpus import BUGGY, CORRECT, RACY, c_host, clientcheck, cpu_load, serve_strict  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--serve", action="store_true", help="against serve --strict --report")
    ap.add_argument("--load", type=int, default=2, help="CPU-bound processes beside the runs")
    ap.add_argument("--only", nargs="*", help="styles or hosts to run (default: all)")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # stop the CPU-bound processes too
    def run(host, board, tmp):
        r = (serve_strict if args.serve else clientcheck)(host, board, tmp)
        print("." if r.rc in (0, 1) else "!", end="", file=sys.stderr, flush=True)  # progress
        return r
    mode = "serve --strict --report" if args.serve else "clientcheck"
    wanted = lambda name: not args.only or name.split()[0] in args.only  # noqa: E731
    if c_host() is None:
        print("no C compiler: the termios_c style is left out")
    print(f"{mode}, {args.runs} run(s) each, {args.load} CPU-bound process(es) beside them")
    start = time.monotonic()
    with cpu_load(args.load), tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        print("\ncorrect hosts: runs with any violation (aim 0)")
        false_alarms = 0
        for style, boards in CORRECT.items():
            if not wanted(style) or (style == "termios_c" and c_host() is None):
                continue
            for board in boards:
                bad, rc = 0, 0
                for _ in range(args.runs):
                    r = run(style, board, tmp)
                    bad += bool(r.rules)
                    rc += r.rc != 0 and not r.rules  # the host itself failed
                false_alarms += bad
                print(f"\r  {style:20} {board:6} {bad:3} of {args.runs}"
                      + (f"   ({rc} run(s) where the host did not get its answers)" if rc else ""))
        print("\nbuggy hosts: runs that named the rule broken (aim all)")
        missed = 0
        for host, (board, rule) in BUGGY.items():
            if not wanted(host):
                continue
            hit = sum(rule in run(host, board, tmp).rules for _ in range(args.runs))
            missed += args.runs - hit
            print(f"\r  {host:20} {board:6} {hit:3} of {args.runs}  {rule}")
        print("\nthe same mistakes made at once after sending (a pty cannot show these reliably)")
        for host, (board, rule) in RACY.items():
            if not wanted(host):
                continue
            runs_hit = requests_hit = requests = 0
            for _ in range(args.runs):
                r = run(host, board, tmp)
                n = r.rules.count(rule)
                runs_hit += n > 0
                requests_hit += n
                requests += max(0, r.report.get("frames", 0) - 1)
            print(f"\r  {host:28} {board:6} runs {runs_hit:3} of {args.runs}, requests "
                  f"{requests_hit} of {requests} ({100 * requests_hit / max(1, requests):.0f}%)")
    print(f"\nfalse alarms {false_alarms}, missed buggy runs {missed}; "
          f"{time.monotonic() - start:.0f} s")


if __name__ == "__main__":
    main()
