"""clientcheck's false alarms and misses, measured as an integrator runs it: every host of the
corpus (tests/hosts/) run N times under `tetra-conform clientcheck` (or against `serve
--strict --report`), with two CPU-bound processes beside it.

    python bench/clientcheck_corpus.py [--runs 30] [--serve] [--load 2] [--jobs 1] [--only STYLE ...]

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
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "hosts"))

from corpus import BUGGY, CORRECT, RACY, c_host, clientcheck, cpu_load, serve_strict  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--serve", action="store_true", help="against serve --strict --report")
    ap.add_argument("--load", type=int, default=2, help="CPU-bound processes beside the runs")
    ap.add_argument("--jobs", type=int, default=1,
                    help="runs at once (each a whole clientcheck or serve + host; more load, "
                         "not less: the CPU-bound processes still run beside them)")
    ap.add_argument("--only", nargs="*", help="styles or hosts to run (default: all)")
    ap.add_argument("--boards", nargs="*", help="boards to run on (default: all)")
    ap.add_argument("--no-racy", action="store_true", help="leave out the racy variants")
    args = ap.parse_args()
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # stop the CPU-bound processes too
    check = serve_strict if args.serve else clientcheck

    def run(task):
        host, board = task
        with tempfile.TemporaryDirectory() as tmp:  # a fresh report per run
            r = check(host, board, Path(tmp))
        print("." if r.rc in (0, 1) else "!", end="", file=sys.stderr, flush=True)  # progress
        return r

    mode = "serve --strict --report" if args.serve else "clientcheck"
    picked = lambda name: not args.only or name.split()[0] in args.only  # noqa: E731
    on = lambda board: not args.boards or board in args.boards  # noqa: E731
    if c_host() is None:
        print("no C compiler: the termios_c style is left out")
    correct = [(s, b) for s, boards in CORRECT.items() for b in boards
               if picked(s) and on(b) and not (s == "termios_c" and c_host() is None)]
    buggy = [(h, b, rule) for h, (b, rule) in BUGGY.items() if picked(h) and on(b)]
    racy = [] if args.no_racy else [(h, b, rule) for h, (b, rule) in RACY.items()
                                    if picked(h) and on(b)]
    tasks = [(h, b) for h, b in correct] + [(h, b) for h, b, _ in buggy + racy]
    print(f"{mode}, {args.runs} run(s) each, {args.load} CPU-bound process(es) beside them, "
          f"{args.jobs} run(s) at once; {len(tasks) * args.runs} runs", flush=True)
    start = time.monotonic()
    by_task = {t: [] for t in tasks}
    pool = ThreadPoolExecutor(args.jobs)
    try:
        with cpu_load(args.load):
            # round by round (run 1 of every host, then run 2, ...): a benchmark stopped early
            # still has as many runs of each host
            futures = {pool.submit(run, t): t for _ in range(args.runs) for t in tasks}
            for f in as_completed(futures):
                by_task[futures[f]].append(f.result())
    except (KeyboardInterrupt, SystemExit):
        print("\nstopped early: the counts below are of the runs done", flush=True)
    finally:  # the runs not started yet are dropped
        pool.shutdown(cancel_futures=True)
    took = time.monotonic() - start
    done = sum(len(rs) for rs in by_task.values())
    print("\n\ncorrect hosts: runs with any violation (aim 0)")
    false_alarms = 0
    for style, board in correct:
        rs = by_task[(style, board)]
        bad = sum(bool(r.rules) for r in rs)
        rc = sum(r.rc != 0 and not r.rules for r in rs)  # the host itself failed
        false_alarms += bad
        print(f"  {style:20} {board:6} {bad:3} of {len(rs)}"
              + (f"   ({rc} run(s) where the host did not get its answers)" if rc else ""))
        for r in rs:  # a false alarm is shown whole: each violation, how it was observed
            for v in r.report.get("violations", []):
                print(f"      {v['rule']} {v['frame']} [{v['observed']['how']}] {v['detail']}")
            if r.rules:
                print(f"      client: {r.report.get('client')}; {r.output.strip().splitlines()[-1][:200]}")
    print("\nbuggy hosts: runs that named the rule broken (aim all)")
    missed = 0
    for host, board, rule in buggy:
        rs = by_task[(host, board)]
        hit = sum(rule in r.rules for r in rs)
        missed += len(rs) - hit
        print(f"  {host:20} {board:6} {hit:3} of {len(rs)}  {rule}")
    if racy:
        print("\nthe same mistakes made at once after sending (a pty cannot show these reliably)")
    for host, board, rule in racy:
        rs = by_task[(host, board)]
        runs_hit = sum(rule in r.rules for r in rs)
        requests_hit = sum(r.rules.count(rule) for r in rs)
        requests = sum(max(0, r.report.get("frames", 0) - 1) for r in rs)
        print(f"  {host:28} {board:6} runs {runs_hit:3} of {len(rs)}, requests "
              f"{requests_hit} of {requests} ({100 * requests_hit / max(1, requests):.0f}%)")
    print(f"\nfalse alarms {false_alarms}, missed buggy runs {missed}; {done} runs in {took:.0f} s "
          f"({took / max(1, done):.1f} s a run, {args.jobs} at once)")

if __name__ == "__main__":
    main()
