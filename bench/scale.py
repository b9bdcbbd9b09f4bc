"""Scale-out: replay of many captures and of one large one (time slices) at 1 and 2 workers,
and a fuzz campaign sharded on Dask; the speedups, and what each task costs beyond its work.

    python bench/scale.py [--rounds 3] [--large-mb 100] [--fuzz-cases 2000] [--no-process]
                          [--no-tasks] [--no-large] [--no-fuzz] [--inputs DIR] [--quick]

It says first how long it will take (from a quick calibration), and prints a line as each part
ends; Ctrl-C stops it cleanly (workers end with it, nothing is left behind). --quick (or
TETRA_BENCH_QUICK=1): 2 captures of 2,000 exchanges, one round, a 0.1 MB large capture, no fuzz
unless --fuzz-cases is given: it shows the bench runs and prints every figure line; its figures mean nothing.

WHOLE PROCESS (bench/whole_process.py: sides interleaved over --rounds rounds, median ratios,
load average printed): `tetra-conform replay` of issue 25's 8 captures (bench/inputs.py: 400 k
BE exchanges each, every request different, imported with `import hexlog`), in-process, with
`--workers 1` and with `--workers 2` (a local pool of worker processes). Aims (issue 25):
2 workers >= 1.6x 1 worker and >= 1.4x in-process.

IN-PROCESS (the cluster API, this process): the same captures on a local pool of 1 and 2
workers; per task: its start (the pool's), its latency beyond the work (a capture of a few
frames), its report's size pickled, and the client's merge time. One large capture
(--large-mb) replayed whole, then as time slices on 1 and 2 workers; its stitched report and
the merged report of the 8 are compared with in-process serial replays, byte for byte as JSON.
Fuzz: a drive campaign with seeded faults against our reference board (`serve drive --pty`,
one per worker) on a Dask LocalCluster, the same seed and total cases on one board and sharded
over two; every cause the single campaign finds must be found sharded, and each sharded
finding must fail again alone on a fresh board.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import inputs  # noqa: E402
from traffic import distinct_exchanges, write_capture  # noqa: E402
from whole_process import compare, report, tetra  # noqa: E402

from tetra_conformance.captures.cluster_replay import replay_on_cluster, replay_task  # noqa: E402
from tetra_conformance.conformance.cli.fuzz import _parts  # noqa: E402
from tetra_conformance.conformance.cli.fuzz_cluster import _Parts  # noqa: E402
from tetra_conformance.conformance.cluster import cluster_client, local_pool  # noqa: E402
from tetra_conformance.fuzz.campaign import Campaign  # noqa: E402
from tetra_conformance.fuzz.cluster import fuzz_on_cluster, plan  # noqa: E402
from tetra_conformance.spec import default_profile  # noqa: E402

FAULTS = ("no-range-checks", "malformed-0x30")


def as_json(results):
    return json.dumps([r.to_json() if hasattr(r, "to_json") else list(r) for r in results])


def say(text):
    print(text, flush=True)


def load():
    return f"load {os.getloadavg()[0]:.1f}"


def pool_runs(paths, profile):
    """The captures on a local pool of 1 and 2 workers, in this process: times, the pool's
    start, per-task costs (latency of a task of a few frames, pickled report bytes), merge."""
    out = {}
    tiny = os.path.join(os.path.dirname(inputs.__file__), "..", "captures", "samples",
                        "drive-manual-examples.mcap")
    for workers in (1, 2):
        t0 = time.perf_counter()
        with local_pool(workers) as pool:
            start = time.perf_counter() - t0
            lat = []
            for _ in range(5):
                t1 = time.perf_counter()
                pool.submit(replay_task, tiny, profile, None).result()
                lat.append(time.perf_counter() - t1)
            stats = {"measure": True}
            t1 = time.perf_counter()
            results = replay_on_cluster(pool, paths, profile, stats=stats)
            out[workers] = (time.perf_counter() - t1, start, statistics.median(lat), stats, results)
        say(f"  {workers} worker(s): {out[workers][0]:.1f} s ({load()})")
    return out


def large_run(folder, mb, profile):
    """One capture of `mb` MB: whole in-process, then in time slices on 1 and 2 workers."""
    path = os.path.join(folder, "large.mcap")
    pairs = distinct_exchanges(120_000 if mb >= 10 else 2000, seed=9, profile=profile)
    per_pair = sum(len(q) + len(a) for q, a in pairs) / len(pairs)
    frames, nbytes = write_capture(path, pairs, profile=profile, frames=int(2 * mb * 1e6 / per_pair))
    t0 = time.perf_counter()
    whole = replay_task(path, profile, None)
    t_whole = time.perf_counter() - t0
    slice_bytes = max(1 << 20, os.path.getsize(path) // 8)  # 8 slices: 4 per worker at 2
    out = {}
    for workers in (1, 2):
        with local_pool(workers) as pool:
            stats = {}
            t0 = time.perf_counter()
            got = replay_on_cluster(pool, [path], profile, slice_bytes=slice_bytes, stats=stats)
            out[workers] = (time.perf_counter() - t0, got, stats)
    return nbytes, frames, t_whole, whole, out


def fuzz_runs(profile, cases, seed=11):
    make = _Parts(_parts, "drive", profile, profile.revision, FAULTS, False, False, False)
    opener, oracle, gen, ends = make("reference")
    t0 = time.perf_counter()
    single = Campaign(board="drive", opener=opener, oracle=oracle, generator=gen, seed=seed,
                      cases=cases, max_findings=50, end_checks=ends).run()
    t_single = time.perf_counter() - t0
    out = {"single": (t_single, single)}
    for workers in (1, 2):
        shards = plan(cases, ["reference"], workers)
        with cluster_client(workers) as client:
            client.submit(len, "warm", pure=False).result()
            t0 = time.perf_counter()
            merged, where = fuzz_on_cluster(client, shards, make, seed, 50,
                                            {"board": "drive", "target": "reference"})
            out[workers] = (time.perf_counter() - t0, merged)
    # each sharded finding fails again alone, on a fresh board
    replays = []
    o2, or2, g2, _ = make("reference")
    c = Campaign(board="drive", opener=o2, oracle=or2, generator=g2)
    target = o2.open()
    try:
        for f in out[2][1].findings:
            if f.input.kind != "end-check":
                replays.append((f.rule, f.case, c.fails_with(f.rule, f.input)))
    finally:
        o2.close(target)
    return out, replays


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--rounds", type=int, default=3, help="whole-process rounds")
    ap.add_argument("--fuzz-cases", type=int, default=None, help="default 2000 (none in --quick)")
    ap.add_argument("--large-mb", type=float, default=100.0)
    ap.add_argument("--inputs", default=None, help="folder of bench/inputs.py's files")
    ap.add_argument("--no-process", action="store_true")
    ap.add_argument("--no-tasks", action="store_true")
    ap.add_argument("--no-large", action="store_true")
    ap.add_argument("--no-fuzz", action="store_true")
    ap.add_argument("--quick", action="store_true", help="tiny inputs, one round: the figure lines only")
    args = ap.parse_args()
    profile = default_profile()
    if inputs.quick_mode(args.quick):
        args.quick, args.rounds, args.large_mb = True, 1, 0.1
        if args.fuzz_cases is None:     # its shrinking alone takes ~10 s a cause
            args.no_fuzz = True
        say("QUICK MODE: tiny inputs, one round" + (", no fuzz (--fuzz-cases N for it)" if args.no_fuzz else "")
            + "; the figures below mean nothing")
    if args.fuzz_cases is None:
        args.fuzz_cases = 2000
    say(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at the start")
    folder = tempfile.mkdtemp(prefix="tetra-scale-")
    try:
        made = inputs.quick(log=say) if args.quick else inputs.make(args.inputs or inputs.DEFAULT_DIR, log=say)
        paths = made["captures"]
        estimate(args, paths, profile)
        if not args.no_process:
            whole_process(args, paths)
        if not args.no_tasks:
            tasks(paths, profile)
        if not args.no_large:
            large(args, folder, profile)
        if not args.no_fuzz:
            fuzz_report(args, profile)
    except KeyboardInterrupt:
        say("stopped (Ctrl-C): the workers ended with it")
        sys.exit(130)
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def estimate(args, paths, profile):
    """How long this run takes, from one capture replayed here now (the machine's speed and load
    as they are): whole-process rounds ~3.6 replays of all captures each, the task part ~2.5, the
    large capture three replays at ~0.28 of the captures' rate (every command, most judged one by
    one) and its writing (~3.5 times as long as replaying as much), fuzz ~50 s of shrinking
    (three campaigns) and ~8 s per 1000 cases (mostly waiting on ptys). Calibrated on the run of
    2026-12-19 (estimated 16 min, took 28: the large capture's writing was not counted)."""
    t0 = time.perf_counter()
    replay_task(paths[0], profile, None)
    one = time.perf_counter() - t0
    all_ = one * len(paths)
    mb_per_s = os.path.getsize(paths[0]) / 1e6 / one
    parts = {"whole process": 0 if args.no_process else (all_ * 3.6 + 6) * args.rounds + 2 * all_,
             "tasks": 0 if args.no_tasks else all_ * 2.5,
             "large capture": 0 if args.no_large else (3 / 0.28 + 3.5) * args.large_mb / mb_per_s + 5,
             "fuzz": 0 if args.no_fuzz else 50 + 8 * args.fuzz_cases / 1000}  # shrinking: ~50 s
    total = sum(parts.values())
    say(f"this run takes about {total / 60:.0f} min here now ("
        + ", ".join(f"{k} ~{v / 60:.1f} min" for k, v in parts.items() if v)
        + f"; one capture replays in {one:.1f} s); progress is printed as it goes")


def whole_process(args, paths):
    mb = sum(os.path.getsize(p) for p in paths) / 1e6
    say(f"WHOLE PROCESS: tetra-conform replay of {len(paths)} captures ({mb:.0f} MB of files, "
        f"{inputs.QUICK['exchanges'] if args.quick else 400_000:,} BE exchanges each, all different), "
        f"in-process / --workers 1 / --workers 2")
    res = compare({"in-process": tetra("replay", *paths), "--workers 1": tetra("replay", *paths, "--workers", 1),
                   "--workers 2": tetra("replay", *paths, "--workers", 2)}, args.rounds, progress=say,
                  warmup=not args.quick)
    report(res, "--workers 1", "--workers 2", "replay --workers 2 / --workers 1", aim=1.6)
    report(res, "in-process", "--workers 2", "replay --workers 2 / in-process", aim=1.4)


def tasks(paths, profile):
    say("IN-PROCESS: the cluster API on a local pool (captures/cluster_replay.py), per-task costs")
    t0 = time.perf_counter()
    serial = [replay_task(p, profile, None) for p in paths]
    t_serial = time.perf_counter() - t0
    say(f"  in-process, serial: {t_serial:.1f} s ({load()})")
    out = pool_runs(paths, profile)
    for w in (1, 2):
        t, start, lat, stats, _ = out[w]
        sizes = [b for _, b in stats["tasks"]]
        say(f"  {w} worker(s): {t:6.1f} s; the pool started in {start * 1e3:.0f} ms; a task of a few "
            f"frames comes back in {lat * 1e3:.1f} ms; reports {min(sizes):,}-{max(sizes):,} bytes "
            f"pickled; merged in {stats['merge_s'] * 1e3:.1f} ms")
    say(f"  IN-PROCESS speedup, the captures on the pool, 2 vs 1 worker: {out[1][0] / out[2][0]:.2f}x; "
        f"2 workers vs serial in-process: {t_serial / out[2][0]:.2f}x ({load()})")
    say(f"  merged 2-worker report == serial report, byte for byte as JSON: "
        f"{as_json(out[2][4]) == as_json(serial)}")


def large(args, folder, profile):
    nbytes, frames, t_whole, whole, out = large_run(folder, args.large_mb, profile)
    say(f"one large capture: {nbytes / 1e6:.0f} MB of serial traffic, {frames:,} frames, "
        f"{len(whole.violations)} violation(s)")
    say(f"  whole, in-process:   {t_whole:6.1f} s  {nbytes / t_whole / 1e6:5.2f} MB/s ({load()})")
    for w in (1, 2):
        t, got, stats = out[w]
        say(f"  {w} worker(s), {stats['slices']} slices: {t:6.1f} s  {nbytes / t / 1e6:5.2f} MB/s"
            + (f"  (replayed whole again: {stats['whole_again']})" if stats["whole_again"] else "")
            + f" ({load()})")
    say(f"  IN-PROCESS speedup, one capture in time slices, 2 vs 1 worker: {out[1][0] / out[2][0]:.2f}x; "
        f"2 workers vs whole in-process: {t_whole / out[2][0]:.2f}x ({load()})")
    say(f"  stitched report == whole-file report, byte for byte as JSON: "
        f"{as_json(out[2][1]) == as_json([whole])}")


def fuzz_report(args, profile):
    out, replays = fuzz_runs(profile, args.fuzz_cases)
    t_single, single = out["single"]
    causes = {f.signature for f in single.findings}
    say(f"fuzz (Dask LocalCluster): drive, reference board(s) with faults {', '.join(FAULTS)}; {args.fuzz_cases} cases, seed 11")
    say(f"  one campaign, in-process: {t_single:6.1f} s, {len(single.findings)} cause(s) ({load()})")
    for w in (1, 2):
        t, s = out[w]
        found = {f.signature for f in s.findings}
        say(f"  {w} worker(s), {w} board(s): {t:6.1f} s, {s.cases} cases, {len(s.findings)} cause(s); "
            f"every cause of the single campaign found: {causes <= found} ({load()})")
    sp = out[1][0] / out[2][0]
    say(f"  IN-PROCESS speedup, fuzz sharded, 2 vs 1 worker: {sp:.2f}x, efficiency {sp / 2:.0%} ({load()})")
    ok = all(r for *_, r in replays)
    say(f"  each sharded finding fails again alone on a fresh board: {ok} "
        f"({', '.join(f'{r}@{c}:{x}' for r, c, x in replays)})")


if __name__ == "__main__":
    main()
