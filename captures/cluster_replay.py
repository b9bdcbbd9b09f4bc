"""Replay many captures on a cluster: one task per capture, or per time slice of a large one
(captures/slices.py, stitched back into the capture's report); reports merged in the order the
files were given, so the result is the serial replay's, whatever order the tasks end in.

A task is a path and a range of the file's chunks (a SlicePlan's), never the bytes: workers
read the files themselves. On a cluster of several machines the paths must name the same
files on each (a shared filesystem); a local pool sees what this process sees. The cluster is
anything with concurrent.futures' submit (a local process pool, or a Dask client's executor).
"""
from __future__ import annotations

import os

from .reader import CaptureError
from .replay import replay_file
from .slices import SLICE_BYTES, NotStitched, SliceResult, plan_slices, replay_slice, stitch


def replay_task(path, profile, revision, timing=False):
    """One capture on a worker -> its ReplayReport, or (path, error text) if it cannot be read."""
    try:
        return replay_file(path, profile, revision, timing=timing)
    except CaptureError as exc:
        return (str(path), str(exc))


def merge(paths, done: dict) -> list:
    """The results in the order of `paths`, from {index: result} in any order of completion."""
    missing = [p for i, p in enumerate(paths) if i not in done]
    if missing:
        raise ValueError(f"no result for {', '.join(map(str, missing))}")
    return [done[i] for i in range(len(paths))]


def slice_task(plan, k, profile, revision, timing=False):
    """One time slice on a worker -> its SliceResult."""
    try:
        return replay_slice(plan, k, profile, revision, timing)
    except CaptureError as exc:  # a link the metadata cannot make: the whole-file task says so
        return SliceResult(k, {}, problem=str(exc))


def replay_on_cluster(executor, paths, profile, revision=None, timing=False, progress=None,
                      slice_bytes=SLICE_BYTES, stats: dict | None = None) -> list:
    """Every capture replayed as its own task, or one per slice when over twice `slice_bytes`;
    -> results in the order of `paths`. `executor`: a concurrent.futures executor (or a Dask
    Client). `progress(done_bytes, total_bytes, path)` is called as each task ends. A capture
    whose slices cannot be stitched is replayed again whole; `stats` (a dict) is told how many
    captures went in how many slices, which went whole again, and per task what it cost
    (`tasks`: seconds from submit to result, pickled result bytes; `merge_s`)."""
    import pickle
    import time
    from concurrent.futures import FIRST_COMPLETED, wait

    if hasattr(executor, "get_executor"):   # a Dask Client
        executor = executor.get_executor(pure=False)
    sizes = [_size(p) for p in paths]
    total = sum(sizes)
    futures, plans, slices_done = {}, {}, {}
    stats = {} if stats is None else stats
    stats.update(sliced=0, slices=0, whole_again=[], tasks=[], merge_s=0.0)
    measure = stats.get("measure", False)

    def submit(key, fn, *args):
        fut = executor.submit(fn, *args)
        futures[fut] = (key, time.perf_counter())

    def whole(i):
        submit((i, None), replay_task, str(paths[i]), profile, revision, timing)

    for i, p in enumerate(paths):
        plan = plan_slices(str(p), slice_bytes) if sizes[i] > 2 * slice_bytes else None
        if plan is None:
            whole(i)
            continue
        plans[i], slices_done[i] = plan, {}
        for k in range(plan.slices):
            submit((i, k), slice_task, plan, k, profile, revision, timing)
    done, got = {}, {}   # got: bytes replayed so far, per capture
    while futures:
        finished, _ = wait(list(futures), return_when=FIRST_COMPLETED)
        for fut in finished:
            (i, k), sent = futures.pop(fut)
            result = fut.result()   # a task's own exception (a bug) is raised here
            if measure:
                stats["tasks"].append((time.perf_counter() - sent, len(pickle.dumps(result))))
            t0 = time.perf_counter()
            if k is None:
                done[i], got[i] = result, sizes[i]
            else:
                slices_done[i][k] = result
                got[i] = sum(plans[i].slice_bytes(j) for j in slices_done[i])
                if len(slices_done[i]) == plans[i].slices:
                    try:
                        done[i] = stitch(plans[i], list(slices_done[i].values()), timing=timing)
                        stats["sliced"] += 1
                        stats["slices"] += plans[i].slices
                    except NotStitched as exc:
                        stats["whole_again"].append((str(paths[i]), str(exc)))
                        got[i] = 0
                        whole(i)
            stats["merge_s"] += time.perf_counter() - t0
            if progress:
                progress(sum(got.values()), total, paths[i])
    return merge(paths, done)


def _size(path):
    try:
        return os.path.getsize(path)
    except OSError:
        return 0
