"""The options `replay` and `fuzz` share to run on a Dask cluster, and what `replay` does with
them (the work itself is in captures/cluster_replay.py and fuzz/cluster.py)."""
from __future__ import annotations

import glob
import os
from pathlib import Path

import click

from .common import CliError


class WorkerCount(click.ParamType):
    """N (at least 1), or `auto`: as many as this machine has cores for us."""
    name = "N|auto"

    def convert(self, value, param, ctx):
        if isinstance(value, int):
            return value
        if str(value).strip().lower() == "auto":
            from tetra_conformance.conformance.cluster import machine_workers
            return machine_workers()
        try:
            n = int(value)
        except ValueError:
            self.fail(f"{value!r} is neither a whole number nor 'auto'", param, ctx)
        if n < 1:
            self.fail(f"{n} is not at least 1", param, ctx)
        return n


def fuzz_cluster_options(f):
    return cluster_options(f, "Run on a local Dask cluster of N worker processes (bound to "
                              "127.0.0.1; auto: one per core).")


def cluster_options(f, local_help="Run on a local pool of N worker processes (auto: one per "
                                  "core); with --dashboard a local Dask cluster."):
    f = click.option("--dashboard", is_flag=True,
                     help="With --workers/--scheduler: run on Dask and print its dashboard's "
                          "address.")(f)
    f = click.option("--scheduler", metavar="tcp://HOST:8786",
                     help="Run on this existing Dask scheduler (its workers must see the same "
                          "files and have tetra-conformance installed).")(f)
    f = click.option("--workers", type=WorkerCount(), metavar="N|auto", help=local_help)(f)
    return f


def expand_captures(items) -> list[str]:
    """FILE, DIR (its *.mcap, sorted) or GLOB (what it matches, sorted), in the order given."""
    out = []
    for item in items:
        if os.path.isdir(item):
            found = sorted(str(p) for p in Path(item).glob("*.mcap"))
            if not found:
                raise CliError(f"{item}: a folder with no .mcap file in it")
            out += found
        elif glob.has_magic(item) and not os.path.exists(item):
            found = sorted(glob.glob(item))
            if not found:
                raise CliError(f"{item}: no file matches")
            out += found
        else:
            out.append(item)
    return out


def slice_option(f):
    return click.option("--slice-mb", type=click.FloatRange(min=0.01), default=64.0, show_default=True,
                        metavar="MB", help="With --workers/--scheduler: a capture over twice this "
                        "size is replayed as time slices of about this many MB, each a task (the "
                        "report is the whole file's).")(f)


def replay_on_cluster_for_cli(files, profile, revision, workers, scheduler, dashboard, timing=False,
                              slice_mb=64.0):
    """Replay every file on the cluster now (a rich bar of the bytes done), and return the
    per-file lookup the serial loop calls: a report, or CaptureError for an unreadable file.
    --workers alone: a local pool of processes; --scheduler or --dashboard: Dask."""
    from concurrent.futures.process import BrokenProcessPool

    from rich.console import Console

    from tetra_conformance.captures.reader import CaptureError
    from tetra_conformance.conformance.cluster import ClusterError

    err = Console(stderr=True)
    try:
        if scheduler or dashboard:
            results, stats = _on_dask(files, profile, revision, workers, scheduler, dashboard,
                                      timing, slice_mb, err)
        else:
            from tetra_conformance.conformance.cluster import local_pool
            with local_pool(workers) as pool:
                results, stats = _with_bar(pool, f"{workers} local worker(s)", files, profile,
                                           revision, timing, slice_mb, err)
    except ClusterError as exc:
        raise CliError(str(exc)) from None
    except BrokenProcessPool:
        raise CliError("a local worker process died running a replay (out of memory?)") from None
    if stats["sliced"]:
        err.print(f"{stats['sliced']} large capture(s) replayed as {stats['slices']} time slices",
                  highlight=False)
    for path, why in stats["whole_again"]:
        err.print(f"{path}: replayed whole, its slices could not be stitched ({why})", highlight=False,
                  soft_wrap=True)
    by_path = dict(zip(files, results))

    def one(path):
        r = by_path[path]
        if isinstance(r, tuple):
            raise CaptureError(r[1])
        return r
    return one


def _on_dask(files, profile, revision, workers, scheduler, dashboard, timing, slice_mb, err):
    try:
        from distributed import KilledWorker
    except ImportError:
        raise CliError("--scheduler/--dashboard need Dask distributed: "
                       "pip install 'tetra-conformance[cluster]'") from None
    from tetra_conformance.conformance.cluster import cluster_client, dashboard_line, machine_workers

    try:
        with cluster_client(workers or (None if scheduler else machine_workers()), scheduler,
                            dashboard) as client:
            if dashboard:
                err.print(dashboard_line(client), highlight=False)
            where = scheduler or f"{workers or machine_workers()} local Dask worker(s)"
            return _with_bar(client, where, files, profile, revision, timing, slice_mb, err)
    except KilledWorker as exc:
        raise CliError(f"the cluster lost a worker running a replay: {exc}") from None


def _with_bar(executor, where, files, profile, revision, timing, slice_mb, err):
    from rich.progress import BarColumn, DownloadColumn, Progress, TextColumn, TimeRemainingColumn

    from tetra_conformance.captures.cluster_replay import replay_on_cluster

    with Progress(TextColumn("replay on {task.fields[where]}"), BarColumn(), DownloadColumn(),
                  TimeRemainingColumn(), console=err, transient=True) as bar:
        task = bar.add_task("replay", total=None, where=where)
        stats: dict = {}
        results = replay_on_cluster(executor, files, profile, revision, timing,
                                    lambda got, total, _: bar.update(task, completed=got, total=total),
                                    int(slice_mb * 1e6), stats)
    return results, stats
