"""Executors map "make shard i" (or any module-level task) over shard ids; stages never import dask.

:class:`Executor` is the one interface; :func:`open_executor` is the one place that
picks an implementation and opens a cluster:

- ``local.LocalExecutor``: in this process, one task after another (``--workers 0``);
- ``dask.DaskExecutor``: one Dask task per shard or per call, on a LocalCluster the run
  starts and stops itself, or on an existing cluster (``--scheduler``).
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

from datafactory.executor.base import AUDIT_CHUNK, Executor, Progress, ShardTask

__all__ = ["AUDIT_CHUNK", "Executor", "Progress", "ShardTask", "open_executor"]


@contextlib.contextmanager
def open_executor(
    workers: int | None, scheduler: str | None, n_tasks: int, render_threads: int = 0
) -> Iterator[Executor]:
    """The executor of a run, its cluster (if any) stopped or disconnected on exit.

    Parameters
    ----------
    workers : worker processes of a local Dask cluster, None = one per core (no more
        than ``n_tasks``); 0 with no ``scheduler`` = in this process. None also runs
        in-process when dask.distributed is not installed.
    scheduler : address of an existing Dask scheduler (``tcp://HOST:8786``); its workers
        must see the run's OUT under the same path (a shared filesystem).
    n_tasks : the most tasks one map will have; 0 = nothing to map, so no cluster is
        started or reached.
    render_threads : the manifest's ``[render] threads`` (0 = all cores in-process, 1 per
        task on a cluster).
    """
    from datafactory.executor.local import LocalExecutor

    if (workers == 0 and scheduler is None) or n_tasks == 0:
        yield LocalExecutor(render_threads)
        return
    from datafactory.executor.dask import dask_executor, distributed_available

    if workers is None and scheduler is None and not distributed_available():
        yield LocalExecutor(render_threads)
        return
    with dask_executor(workers, scheduler, n_tasks, render_threads) as ex:
        yield ex
