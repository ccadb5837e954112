"""Worker processes on this machine (a local Dask cluster, 127.0.0.1 only, one thread per process): the
pool a sweep's points run on, and :func:`map_in_processes` for a scene whose record gathers several
independent computations."""

from __future__ import annotations

import contextlib
import logging
import os
import time
from typing import Any, Sequence

log = logging.getLogger(__name__)

__all__ = ["map_in_processes", "local_cluster", "in_dask_worker", "quiet_dask"]


def in_dask_worker() -> bool:
    try:
        from distributed import get_worker

        get_worker()
    except (ImportError, ValueError):
        return False
    return True


def map_in_processes(fn, items: Sequence[Any], workers: int = 1, label: str = "point"):
    """Yield ``fn(item)`` for every item, in order, each computed by a worker process of a local Dask
    cluster (the sweep's: 127.0.0.1 only, one thread per process).

    For a scene whose record gathers several independent computations (the sizes of
    ``singularity_count_2d``): the scene's run stays in its process and writes the record, the points
    run in parallel. ``fn`` must be a module-level function of an importable module (it is pickled by
    reference) and ``items`` plain data; they run in this process, in order, when ``workers <= 1``, with a
    single item, or when this is itself a Dask worker (a sweep's point: its processes cannot start
    others). An exception raised by ``fn`` is raised here; the remaining items are cancelled.
    """
    items = list(items)
    if workers <= 1 or len(items) <= 1 or in_dask_worker():
        for item in items:
            yield fn(item)
        return
    from distributed import Client

    if not log.isEnabledFor(logging.DEBUG):
        logging.getLogger("distributed").setLevel(logging.WARNING)
    os.environ.setdefault("ENABLE_TAICHI_HEADER_PRINT", "False")
    cluster = local_cluster(min(workers, len(items)))
    client = Client(cluster)
    futures = []
    try:
        log.info("%d %ss on %d worker processes", len(items), label, min(workers, len(items)))
        tag = f"emtaichi-{label}-{os.getpid()}-{time.time_ns()}"
        futures = [client.submit(fn, item, key=f"{tag}-{i}", pure=False) for i, item in enumerate(items)]
        for fut in futures:
            yield fut.result()
    finally:
        with contextlib.suppress(Exception):
            client.cancel(futures)
        with contextlib.suppress(Exception):
            client.close()
        with contextlib.suppress(Exception):
            cluster.close()


def quiet_dask() -> None:
    """Run on a worker (``Client.run``) before an interrupted sweep stops it: its cancelled tasks'
    warnings are the interruption itself."""
    logging.getLogger("distributed").setLevel(logging.CRITICAL)


def local_cluster(workers: int):
    """Worker processes with one thread each; scheduler, workers and the scheduler's HTTP server (the
    dashboard, when bokeh is installed) listen on 127.0.0.1 only, on free ports."""
    import dask
    from distributed import LocalCluster

    # a point that kills its worker (a crash in native code) fails at once instead of being retried on
    # the next workers and killing them too (Dask's default allows 3 such deaths per task)
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            scheduler_port=0, dashboard_address="127.0.0.1:0",
                            silence_logs=logging.WARNING)
