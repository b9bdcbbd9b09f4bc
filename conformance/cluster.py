"""The Dask cluster replay and fuzz campaigns scale out on: a LocalCluster started here (the
embedded default, bound to 127.0.0.1) or an existing scheduler. Dask distributed is the engine
(the `[cluster]` extra); this module only opens and closes it."""
from __future__ import annotations

import contextlib
import logging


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
            cluster = LocalCluster(n_workers=workers or 1, threads_per_worker=1, processes=True,
                                   host="127.0.0.1",
                                   dashboard_address="127.0.0.1:0" if dashboard else None,
                                   silence_logs=logging.CRITICAL)  # errors reach the client as exceptions
            client = Client(cluster)
    except (OSError, TimeoutError, ValueError) as exc:
        if cluster is not None:
            cluster.close()
        where = f"scheduler {scheduler}" if scheduler else f"a local cluster of {workers} worker(s)"
        raise ClusterError(f"cannot start or reach {where}: {exc}") from None
    try:
        yield client
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def dashboard_line(client) -> str:
    try:
        import bokeh  # noqa: F401  (the dashboard is served only with bokeh installed)
    except ImportError:
        return "dashboard: needs bokeh (pip install 'tetra-conformance[cluster]')"
    return f"dashboard: {client.dashboard_link}"
