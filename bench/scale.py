"""Scale-out on Dask: replay of many captures and a fuzz campaign at 1 and 2 workers of a
LocalCluster, the speedup and efficiency, and what starting the cluster costs.

    python bench/scale.py [--captures 20] [--mb 20] [--large-mb 100] [--fuzz-cases 2000] [--repeat 1]

Replay: --captures files of --mb MB of serial traffic each, made in a temp dir (deleted after)
from a pool of distinct exchanges larger than replay's cache (so it seldom helps: the figure is
near the all-distinct one). One task per capture. The merged 2-worker report is compared with
an in-process serial replay of the same files, byte for byte as JSON (replay reports carry no
wall-clock field). One large capture (--large-mb): replayed whole in-process, then as time
slices on 1 and 2 workers (captures/slices.py), its stitched report compared the same way.
Fuzz: a drive campaign with seeded faults against our reference board
(`serve drive --pty`, one per worker), the same seed and total cases on one board and sharded
over two; every cause the single campaign finds must be found sharded, and each sharded
finding must fail again alone on a fresh board.

Done means (issue 16): replay at 2 workers >= 1.6x faster than at 1 worker. The fuzz faults
are two that each answer some cases wrong, so a merge that lost a cause would show.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from traffic import distinct_exchanges, write_capture  # noqa: E402

from tetra_conformance.captures.cluster_replay import replay_on_cluster, replay_task  # noqa: E402
from tetra_conformance.conformance.cli.fuzz import _parts  # noqa: E402
from tetra_conformance.conformance.cli.fuzz_cluster import _Parts  # noqa: E402
from tetra_conformance.conformance.cluster import cluster_client  # noqa: E402
from tetra_conformance.fuzz.campaign import Campaign  # noqa: E402
from tetra_conformance.fuzz.cluster import fuzz_on_cluster, plan  # noqa: E402
from tetra_conformance.spec import default_profile  # noqa: E402

FAULTS = ("no-range-checks", "malformed-0x30")


def as_json(results):
    return json.dumps([r.to_json() if hasattr(r, "to_json") else list(r) for r in results])


def make_captures(folder, n, mb, profile):
    pairs = distinct_exchanges(120_000, seed=7, profile=profile)  # > replay's 65,536 clean pairs
    per_pair = sum(len(q) + len(a) for q, a in pairs) / len(pairs)
    first = os.path.join(folder, "capture-00.mcap")
    frames, nbytes = write_capture(first, pairs, profile=profile, frames=int(2 * mb * 1e6 / per_pair))
    paths = [first]
    for i in range(1, n):  # copies: the replay work is the same per file, the files distinct
        paths.append(shutil.copy(first, os.path.join(folder, f"capture-{i:02}.mcap")))
    return paths, nbytes * n, frames * n


def replay_runs(paths, profile, repeat):
    times, starts, merged = {}, {}, None
    for workers in (1, 2):
        runs = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            with cluster_client(workers) as client:
                client.submit(len, "warm", pure=False).result()  # the workers are up
                starts.setdefault(workers, []).append(time.perf_counter() - t0)
                t1 = time.perf_counter()
                results = replay_on_cluster(client, paths, profile)
                runs.append(time.perf_counter() - t1)
            if workers == 2:
                merged = results
        times[workers] = runs
    return times, starts, merged


def large_run(folder, mb, profile):
    """One capture of `mb` MB: whole in-process, then in time slices on 1 and 2 workers."""
    path = os.path.join(folder, "large.mcap")
    pairs = distinct_exchanges(120_000, seed=9, profile=profile)
    per_pair = sum(len(q) + len(a) for q, a in pairs) / len(pairs)
    frames, nbytes = write_capture(path, pairs, profile=profile, frames=int(2 * mb * 1e6 / per_pair))
    t0 = time.perf_counter()
    whole = replay_task(path, profile, None)
    t_whole = time.perf_counter() - t0
    slice_bytes = max(1 << 20, os.path.getsize(path) // 8)  # 8 slices: 4 per worker at 2
    out = {}
    for workers in (1, 2):
        with cluster_client(workers) as client:
            client.submit(len, "warm", pure=False).result()
            stats = {}
            t0 = time.perf_counter()
            got = replay_on_cluster(client, [path], profile, slice_bytes=slice_bytes, stats=stats)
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
    ap.add_argument("--captures", type=int, default=20)
    ap.add_argument("--mb", type=float, default=20.0)
    ap.add_argument("--fuzz-cases", type=int, default=2000)
    ap.add_argument("--large-mb", type=float, default=100.0)
    ap.add_argument("--no-replay", action="store_true")
    ap.add_argument("--no-large", action="store_true")
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--no-fuzz", action="store_true")
    args = ap.parse_args()
    profile = default_profile()
    print(f"machine: {os.cpu_count()} cores; load average {os.getloadavg()[0]:.2f} at the start")
    folder = tempfile.mkdtemp(prefix="tetra-scale-")
    try:
        if not args.no_replay:
            many_captures(folder, args, profile)
        if not args.no_large:
            nbytes, frames, t_whole, whole, out = large_run(folder, args.large_mb, profile)
            print(f"one large capture: {nbytes / 1e6:.0f} MB of serial traffic, {frames:,} frames, "
                  f"{len(whole.violations)} violation(s)")
            print(f"  whole, in-process:   {t_whole:6.1f} s  {nbytes / t_whole / 1e6:5.2f} MB/s")
            for w in (1, 2):
                t, got, stats = out[w]
                print(f"  {w} worker(s), {stats['slices']} slices: {t:6.1f} s  {nbytes / t / 1e6:5.2f} MB/s"
                      + (f"  (replayed whole again: {stats['whole_again']})" if stats["whole_again"] else ""))
            print(f"  speedup 2 vs 1 worker: {out[1][0] / out[2][0]:.2f}x; 2 workers vs whole in-process: "
                  f"{t_whole / out[2][0]:.2f}x")
            print(f"  stitched report == whole-file report, byte for byte as JSON: "
                  f"{as_json(out[2][1]) == as_json([whole])}")
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    if args.no_fuzz:
        return
    fuzz_report(args, profile)


def many_captures(folder, args, profile):
    t0 = time.perf_counter()
    paths, nbytes, frames = make_captures(folder, args.captures, args.mb, profile)
    print(f"replay: {len(paths)} captures, {nbytes / 1e6:.0f} MB of serial traffic, {frames:,} "
          f"frames (made in {time.perf_counter() - t0:.0f} s)")
    t0 = time.perf_counter()
    serial = [replay_task(p, profile, None) for p in paths]
    t_serial = time.perf_counter() - t0
    print(f"  in-process, serial:  {t_serial:6.1f} s  {nbytes / t_serial / 1e6:5.2f} MB/s")
    times, starts, merged = replay_runs(paths, profile, args.repeat)
    for w in (1, 2):
        best, worst = min(times[w]), max(times[w])
        print(f"  {w} worker(s):         {best:6.1f} s  {nbytes / best / 1e6:5.2f} MB/s"
              + (f"  (spread {best:.1f}-{worst:.1f} s over {len(times[w])} runs)" if len(times[w]) > 1 else "")
              + f"; starting the cluster took {min(starts[w]):.1f} s")
    speedup = min(times[1]) / min(times[2])
    print(f"  speedup 2 vs 1 worker: {speedup:.2f}x, efficiency {speedup / 2:.0%} "
          f"(aim >= 1.6x: {'met' if speedup >= 1.6 else 'NOT met'})")
    same = as_json(merged) == as_json(serial)
    print(f"  merged 2-worker report == serial report, byte for byte as JSON: {same}")


def fuzz_report(args, profile):
    out, replays = fuzz_runs(profile, args.fuzz_cases)
    t_single, single = out["single"]
    causes = {f.signature for f in single.findings}
    print(f"fuzz: drive, reference board(s) with faults {', '.join(FAULTS)}; {args.fuzz_cases} cases, seed 11")
    print(f"  one campaign, in-process: {t_single:6.1f} s, {len(single.findings)} cause(s)")
    for w in (1, 2):
        t, s = out[w]
        found = {f.signature for f in s.findings}
        print(f"  {w} worker(s), {w} board(s): {t:6.1f} s, {s.cases} cases, {len(s.findings)} cause(s); "
              f"every cause of the single campaign found: {causes <= found}")
    sp = out[1][0] / out[2][0]
    print(f"  speedup 2 vs 1 worker: {sp:.2f}x, efficiency {sp / 2:.0%}")
    ok = all(r for *_, r in replays)
    print(f"  each sharded finding fails again alone on a fresh board: {ok} "
          f"({', '.join(f'{r}@{c}:{x}' for r, c, x in replays)})")


if __name__ == "__main__":
    main()
