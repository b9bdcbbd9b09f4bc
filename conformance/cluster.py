"""Where replay and fuzz campaigns scale out: a Dask cluster (a LocalCluster started here,
bound to 127.0.0.1, or an existing scheduler: the `[cluster]` extra), or for replay on this
machine alone a pool of worker processes (concurrent.futures), which starts in milliseconds
where a LocalCluster takes seconds. This module only opens and closes them."""
from __future__ import annotations

import contextlib
import logging
import multiprocessing
import os
import signal
import threading


class ClusterError(Exception):
    """The cluster could not be started or reached (exit 2), or lost work (a worker died)."""


@contextlib.contextmanager
def cluster_client(workers: int | None = None, scheduler: str | None = None, dashboard: bool = False):
    """A distributed.Client: to `scheduler` (tcp://HOST:8786) if given, else to a LocalCluster
    of `workers` processes, one thread each (the work is pure Python: threads share a GIL)."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:
        raise ClusterError("--workers/--scheduler need Dask distributed: "
                           "pip install 'tetra-conformance[cluster]'") from None
    cluster = None
    try:
        if scheduler:
            client = Client(scheduler, timeout="10s")
        else:
            import dask
            method = _quiet_fork_server()
            with _children_ignore_sigint(), \
                    dask.config.set({"distributed.worker.multiprocessing-method": method}):
                cluster = LocalCluster(n_workers=workers or 1, threads_per_worker=1, processes=True,
                                       host="127.0.0.1",
                                       dashboard_address="127.0.0.1:0" if dashboard else None,
                                       silence_logs=logging.CRITICAL)  # errors reach the client as exceptions
            client = Client(cluster)
    except BaseException as exc:   # a Ctrl-C held while it started is taken here: close it too
        if cluster is not None:
            cluster.close()
        if not isinstance(exc, (OSError, TimeoutError, ValueError)):
            raise
        where = f"scheduler {scheduler}" if scheduler else f"a local cluster of {workers} worker(s)"
        raise ClusterError(f"cannot start or reach {where}: {exc}") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


@contextlib.contextmanager
def _children_ignore_sigint():
    """Forked processes started inside never see Ctrl-C (the terminal sends it to every process
    of the foreground group; a worker killed by it prints a traceback and leaves its semaphores
    behind): SIGINT is blocked while they start, and a forked child keeps the mask it was born
    with. This process takes a Ctrl-C held meanwhile when the block ends, and closes the pool
    or cluster, which ends them cleanly. A spawned child (a fresh interpreter) starts with an
    empty mask: see _quiet_fork_server."""
    if not hasattr(signal, "pthread_sigmask"):
        yield
        return
    old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, old)


def _quiet_fork_server():
    """Dask's local workers are fresh interpreters; spawned from here they would take Ctrl-C.
    So they are forked by multiprocessing's fork server, started (once, in milliseconds) with
    SIGINT ignored: it keeps an ignored signal ignored through exec and gives the workers it
    forks the handlers it started with. -> the start method for Dask's config."""
    if "forkserver" not in multiprocessing.get_all_start_methods() \
            or threading.current_thread() is not threading.main_thread():
        return "spawn"
    from multiprocessing import forkserver

    import dask
    from distributed.utils import get_mp_context
    with dask.config.set({"distributed.worker.multiprocessing-method": "forkserver"}):
        get_mp_context()   # Dask's preload of the fork server (distributed and its packages)
    handler = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        forkserver.ensure_running()
    finally:
        signal.signal(signal.SIGINT, handler)
    return "forkserver"


def dashboard_line(client) -> str:
    try:
        import bokeh  # noqa: F401  (the dashboard is served only with bokeh installed)
    except ImportError:
        return "dashboard: needs bokeh (pip install 'tetra-conformance[cluster]')"
    return f"dashboard: {client.dashboard_link}"


def machine_workers() -> int:
    """The worker processes a local cluster gets by default: the cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


@contextlib.contextmanager
def local_pool(workers: int):
    """A concurrent.futures pool of `workers` processes on this machine. Forked where the
    platform forks (a worker starts with the grammar and everything else this process has
    loaded, at no cost); the workers ignore Ctrl-C, which this process takes: on it the pool's
    work is dropped and the workers ended, with no traceback from each and nothing left behind
    (no leaked semaphores, no orphans)."""
    from concurrent.futures import ProcessPoolExecutor

    method = "fork" if "fork" in multiprocessing.get_all_start_methods() else None
    ctx = multiprocessing.get_context(method)
    pool = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_worker_ends_quietly)
    started = []
    try:
        # every worker now, before any thread of ours runs (the progress bar's): a fork copies
        # only the thread that forks
        with _children_ignore_sigint():
            first = [pool.submit(os.getpid) for _ in range(workers)]
        started += [f.result() for f in first]
        yield pool
    except BaseException:
        # (shutdown(wait=False) forgets the pool's manager thread, so the shutdown(wait=True)
        # below no longer joins it: one still running at exit raced CPython's own wakeup of it,
        # which then wrote to a pipe the thread had just closed and printed an OSError)
        manager = getattr(pool, "_executor_manager_thread", None)
        pool.shutdown(wait=False, cancel_futures=True)
        for child in multiprocessing.active_children():   # the pool's workers: ours to end
            if child.pid in started or child.pid in _pool_pids(pool):
                child.terminate()
        if manager is not None:
            manager.join(timeout=10)   # it ends once its workers are gone
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)


def _worker_ends_quietly():
    """A forked worker has this process's SIGTERM handler (cli: raise as Ctrl-C does); the pool
    ends its workers with SIGTERM, which must end one without a traceback."""
    import signal
    signal.signal(signal.SIGTERM, signal.SIG_DFL)


def _pool_pids(pool) -> set:
    procs = getattr(pool, "_processes", None) or {}
    return set(procs)

