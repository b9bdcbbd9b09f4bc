"""Replay many captures on a Dask cluster: one task per capture, reports merged in the order
the files were given, so the result is the serial replay's, whatever order the tasks end in.

Workers read the files themselves: on a cluster of several machines the paths must name the
same files on each (a shared filesystem); a local cluster sees what this process sees.
"""
from __future__ import annotations

import os

from .reader import CaptureError
from .replay import replay_file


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


def replay_on_cluster(client, paths, profile, revision=None, timing=False, progress=None) -> list:
    """Every capture replayed as its own task; -> results in the order of `paths`.
    `progress(done_bytes, total_bytes, path)` is called as each task ends."""
    from distributed import as_completed

    sizes = [_size(p) for p in paths]
    futures = {client.submit(replay_task, str(p), profile, revision, timing, pure=False,
                             key=f"replay-{i}-{os.path.basename(str(p))}"): i
               for i, p in enumerate(paths)}
    done, got = {}, 0
    for fut in as_completed(futures):
        i = futures[fut]
        done[i] = fut.result()   # a task's own exception (a bug) is raised here
        got += sizes[i]
        if progress:
            progress(got, sum(sizes), paths[i])
    return merge(paths, done)


def _size(path):
    try:
        return os.path.getsize(path)
    except OSError:
        return 0
