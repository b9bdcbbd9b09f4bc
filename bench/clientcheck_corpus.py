"""clientcheck's false alarms and misses, measured as an integrator runs it: every host of the
corpus (tests/hosts/) run N times under `tetra-conform clientcheck` (or against `serve
--strict --report`), with two CPU-bound processes beside it.

    python bench/clientcheck_corpus.py [--runs 30] [--serve] [--load 2] [--shared-load]
                                       [--jobs 1] [--only STYLE ...] [--boards BOARD ...] [--quick]

Prints, per correct style and board, the runs with any violation (aim: 0 of N); per buggy
host, the runs that named the rule it breaks (aim: N of N); and for the racy variants (the
mistake made microseconds after the next request, which a pty cannot show reliably) how many
runs and how many of their requests were flagged; and how often examples/vendor_host.py got
exactly the one finding it was written to show. Every run is a fresh pair of processes:
no cache, no warm state carries from one run to the next. A flagged correct run, a host that
did not get its answers and a missed buggy run are printed whole: each violation with how it
was seen and the board's times, and what the host itself said it read. The load is printed
with the counts (the 1-minute load average at each run's end, and the CPU-bound processes).
--quick (or TETRA_BENCH_QUICK=1): one run of three hosts, no CPU-bound process: it shows the
bench runs, its counts mean nothing.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "tests" / "hosts"))

from corpus import (BUGGY, CORRECT, RACY, VENDOR_HOST, burners_running, c_host,  # noqa: E402
                    clientcheck, cpu_load, serve_strict)

QUICK_HOSTS = ["send_sleep_read", "tcp_pieces", "buggy_no_lrc"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--serve", action="store_true", help="against serve --strict --report")
    ap.add_argument("--load", type=int, default=2, help="CPU-bound processes beside the runs")
    ap.add_argument("--shared-load", action="store_true",
                    help="count CPU-bound processes already running on the machine (`tetra-burner` "
                         "in their command line) towards --load, and start only the rest")
    ap.add_argument("--jobs", type=int, default=1,
                    help="runs at once (each a whole clientcheck or serve + host; more load, "
                         "not less: the CPU-bound processes still run beside them)")
    ap.add_argument("--only", nargs="*", help="styles or hosts to run (default: all)")
    ap.add_argument("--boards", nargs="*", help="boards to run on (default: all)")
    ap.add_argument("--no-racy", action="store_true", help="leave out the racy variants")
    ap.add_argument("--quick", action="store_true", help="one run of three hosts, no load")
    args = ap.parse_args()
    if args.quick or os.environ.get("TETRA_BENCH_QUICK", "") not in ("", "0"):
        args.runs, args.load, args.only, args.boards = 1, 0, QUICK_HOSTS, ["drive", "tcp"]
        args.no_racy = True
        print("QUICK MODE: one run of three hosts, no CPU-bound process; the counts below mean "
              "nothing")
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(1))  # stop the CPU-bound processes too
    check = serve_strict if args.serve else clientcheck

    loads = []  # (1-minute load average, CPU-bound processes running) at each run's end

    def run(task):
        host, board = task
        with tempfile.TemporaryDirectory() as tmp:  # a fresh report per run
            r = check(host, board, Path(tmp))
        loads.append((os.getloadavg()[0], burners_running()))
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
    vendor = [(b, rules) for b, rules in VENDOR_HOST.items() if picked("vendor_host") and on(b)]
    tasks = [(h, b) for h, b in correct] + [(h, b) for h, b, _ in buggy + racy] + \
        [("vendor_host", b) for b, _ in vendor]
    print(f"{mode}, {args.runs} run(s) each, {args.load} CPU-bound process(es) beside them, "
          f"{args.jobs} run(s) at once; {len(tasks) * args.runs} runs", flush=True)
    start = time.monotonic()
    by_task = {t: [] for t in tasks}
    pool = ThreadPoolExecutor(args.jobs)
    try:
        with cpu_load(args.load, shared=args.shared_load):
            # round by round (run 1 of every host, then run 2, ...): a benchmark stopped early
            # still has as many runs of each host
            futures = {pool.submit(run, t): t for _ in range(args.runs) for t in tasks}
            for f in as_completed(futures):
                task, r = futures[f], f.result()
                by_task[task].append(r)
                if task in correct and (r.rules or r.rc != 0):  # said at once, shown whole below
                    print(f"\n{task[0]} {task[1]} run {len(by_task[task])}: rules {r.rules}, "
                          f"exit {r.rc}", flush=True)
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
        for r in rs:  # a false alarm or a host that failed is shown whole
            if r.rules or r.rc != 0:
                show(r)
    print("\nbuggy hosts: runs that named the rule broken (aim all)")
    missed = 0
    for host, board, rule in buggy:
        rs = by_task[(host, board)]
        hit = sum(rule in r.rules for r in rs)
        missed += len(rs) - hit
        print(f"  {host:20} {board:6} {hit:3} of {len(rs)}  {rule}")
        for r in rs:
            if rule not in r.rules:
                show(r)
    if racy:
        print("\nthe same mistakes made at once after sending (a pty cannot show these reliably)")
    for host, board, rule in racy:
        rs = by_task[(host, board)]
        runs_hit = sum(rule in r.rules for r in rs)
        requests_hit = sum(r.rules.count(rule) for r in rs)
        requests = sum(max(0, r.report.get("frames", 0) - 1) for r in rs)
        print(f"  {host:28} {board:6} runs {runs_hit:3} of {len(rs)}, requests "
              f"{requests_hit} of {requests} ({100 * requests_hit / max(1, requests):.0f}%)")
    if vendor:
        print("\nexamples/vendor_host.py: runs with exactly the finding it was written to show "
              "and every answer it expects (aim all)")
    vendor_off = 0
    for board, rules in vendor:
        rs = by_task[("vendor_host", board)]
        want_rc = 0 if args.serve else 1 if rules else 0  # under serve: the host's own exit
        good = [r.rules == rules and r.rc == want_rc and
                not any(line.startswith("FAIL ") for line in r.output.splitlines()) for r in rs]
        vendor_off += good.count(False)
        print(f"  vendor_host          {board:6} {sum(good):3} of {len(rs)}  {', '.join(rules) or 'no finding'}")
        for r, ok in zip(rs, good):
            if not ok:
                show(r)
                for line in [l for l in r.output.splitlines() if l.startswith("FAIL ")][:5]:
                    print(f"      {line[:300]}")
    print(f"\nfalse alarms {false_alarms}, missed buggy runs {missed}"
          + (f", vendor_host runs off its one finding {vendor_off}" if vendor else "") +
          f"; {done} runs in {took:.0f} s "
          f"({took / max(1, done):.1f} s a run, {args.jobs} at once)")
    if loads:
        avg = sorted(a for a, _ in loads)
        burn = [b for _, b in loads]
        print(f"load average {avg[0]:.1f} to {avg[-1]:.1f} (median {avg[len(avg) // 2]:.1f}), "
              f"{min(burn)} to {max(burn)} CPU-bound processes running, at the runs' ends")


def show(r):
    """One run whole: each violation with how it was observed and what the board's clock
    saw, what the host said (its `host:` lines: what it read, when), the last line."""
    for v in r.report.get("violations", []):
        print(f"      {v['rule']} {v['frame']} [{v['observed']['how']}] {v['detail']}")
        if v["observed"].get("seen"):
            print(f"        seen: {json.dumps(v['observed']['seen'])}")
    for c in r.report.get("checks", []):  # what the link could not show, or had no occasion to
        if c["status"] != "checked":
            print(f"      {c['rule']}: {c['status']}: {c['detail'][:300]}")
    lines = r.output.strip().splitlines()
    for line in [l for l in lines if l.startswith("host:")][:10]:
        print(f"      {line[:400]}")
    print(f"      exit {r.rc}; client {r.report.get('client', {}).get('exit')}; "
          f"{(lines or [''])[-1][:300]}")

if __name__ == "__main__":
    main()
