"""The Dask executor: one task per shard (or per call of a map), on a LocalCluster it
starts and stops itself, or on an existing cluster (``--scheduler``).

The only module of datafactory that imports dask, and only when it is used.
"""

from __future__ import annotations

import asyncio
import contextlib
import gc
import hashlib
import logging
import os
import queue
import threading
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

from datafactory.errors import DatafactoryError, ShardError
from datafactory.executor.base import AUDIT_CHUNK, Progress, ShardTask, cause, raise_failures

if TYPE_CHECKING:
    from datafactory.pipeline import RunPlan

log = logging.getLogger(__name__)

DASK_YAML = Path(__file__).parent.parent / "dask.yaml"
"""Dask config for hand-started workers (``DASK_CONFIG=<this file> dask worker ...``)."""

DASK_OVERRIDES = {
    # The nanny's MALLOC_TRIM_THRESHOLD_=65536 made numpy-heavy shards ~2.4x slower;
    # None removes the variable (see dask.yaml, which says the same for CLI workers).
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
}
LOCAL_MALLOC_OVERRIDES = {
    # A local cluster's workers keep freed memory for reuse: glibc's default hands arrays
    # over its (dynamic) threshold back to the system and maps them again, zeroed, ~560
    # page faults a sample of the bench workload (~1.4 ms of system time) against ~10 with
    # these (in one process, the same arrays; the peak RSS the same, 432 MiB). 32 MiB is
    # the largest threshold glibc would pick by itself.
    "distributed.nanny.pre-spawn-environ.MALLOC_MMAP_THRESHOLD_": 32 * 2**20,
    "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": 128 * 2**20,
}
NO_DASHBOARD_OVERRIDES = {
    # The statistical profiler (every 10 ms, on the worker's event loop, holding the GIL
    # while it walks the task's stack) feeds only the dashboard's profile page: without a
    # dashboard it cost ~1 ms of CPU a sample (25.6-26.2 against 26.7-27.1 ms on 2
    # workers, bench workload) and ~4% of a run's wall time.
    "distributed.worker.profile.enabled": False,
}

WORKER_EXIT_S = 60.0
"""How long a worker process of a local cluster may take to exit once the cluster stops
it, before its nanny kills it. A worker that has flown or rendered has imported ~2,300
modules (scipy, numba, open3d, trimesh, ...); the interpreter's teardown of them (its
garbage collector going over ~270,000 objects) cost ~0.5 s of CPU, and on a loaded
machine (load 10-17 on 2 cores) that ran past the nanny's own allowance (4 s, fixed in
``SpecCluster``), so the nanny killed workers that were only exiting. :func:`cluster_client`
also freezes the workers' heaps first (``gc.freeze``), which cuts that teardown to ~0.06 s."""

POLL_S = 0.05
"""How often the driver drains progress events while no shard ends."""

SHARD_RETRIES = 2
"""Extra tries for a shard whose task raised an unexpected error (a flaky disk, say).
Domain errors are not retried: they would fail the same way. A killed worker is
handled separately by Dask (``distributed.scheduler.allowed-failures``)."""


class DaskExecutor:
    """Maps tasks over the workers of ``client`` (left open: whoever made it closes it).

    Parameters
    ----------
    client : a ``distributed.Client``.
    render_threads : ray-cast threads of one task; each worker runs one task at a time
        on one core, so 1 unless the manifest's ``[render] threads`` says otherwise.
    retries : extra tries of a task that raised an unexpected error.
    """

    def __init__(self, client, render_threads: int = 1, retries: int = SHARD_RETRIES) -> None:
        self.client = client
        self.render_threads = render_threads
        self.retries = retries

    def map_shards(
        self,
        plan: RunPlan,
        shard_ids: Sequence[int],
        task: ShardTask,
        progress: Progress | None = None,
    ) -> list[dict]:
        if not shard_ids:
            return []
        # Workers elsewhere resolve a relative OUT against their own cwd.
        plan = replace(plan, run_dir=plan.run_dir.absolute())
        return _map_shards(self.client, plan, shard_ids, task, progress, self.retries)

    def map(
        self,
        fn: Callable,
        args: Sequence[tuple],
        weights: Sequence[int] | None = None,
        progress: Progress | None = None,
        name: str = "task",
    ) -> list:
        # One call's keys must not collide with another's on a shared cluster.
        return _map_ordered(
            self.client, fn, args, f"{name}-{uuid.uuid4().hex[:8]}", progress, weights, self.retries
        )

    def chunk(self, n_items: int) -> int:
        # A task is sent, scheduled and its result gathered: a few samples amortise that.
        return AUDIT_CHUNK


def dask_render_threads(render_threads: int) -> int:
    """Ray-cast threads per task on a cluster: the manifest's value, 1 for its 0 ("all
    cores", which would oversubscribe a machine of single-threaded workers)."""
    return render_threads or 1


def distributed_available() -> bool:
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


@contextlib.contextmanager
def dask_executor(
    workers: int | None = None,
    scheduler: str | None = None,
    n_tasks: int | None = None,
    render_threads: int = 0,
    dashboard: bool = False,
) -> Iterator[DaskExecutor]:
    """A :class:`DaskExecutor` on the run's cluster (see :func:`cluster_client`), closed on exit.

    ``render_threads`` is the manifest's ``[render] threads`` (see :func:`dask_render_threads`).
    """
    with cluster_client(workers, scheduler, dashboard, n_tasks) as client:
        yield DaskExecutor(client, dask_render_threads(render_threads))


class _WorkerProgress:
    """The ``progress`` callback inside a Dask task: forwards sample counts to the driver.

    Sends the running total of this attempt, so a retried shard does not count twice.
    """

    def __init__(self, topic: str, shard_id: int) -> None:
        self.topic, self.shard_id, self.done = topic, shard_id, 0

    def __call__(self, n: int) -> None:
        from distributed import get_worker

        self.done += int(n)
        try:
            get_worker().log_event(self.topic, {"shard": self.shard_id, "done": self.done})
        except ValueError:  # not inside a worker (a test calling the task directly)
            pass


def shard_task(task: ShardTask, plan: RunPlan, shard_id: int, topic: str = "") -> dict:
    """One Dask task: ``task(plan, shard_id, progress)``; a domain error comes back as a
    record, not raised.

    Returning ``{"error": ...}`` keeps Dask from retrying a failure that is certain to
    repeat (a bad scene), and keeps worker logs quiet; the driver reports it once.
    """
    progress = _WorkerProgress(topic, shard_id) if topic else None
    try:
        return task(plan, shard_id, progress)
    except DatafactoryError as exc:
        return {"shard_id": shard_id, "error": cause(exc)}


def _import_distributed():
    try:
        import distributed
    except ImportError as exc:  # pragma: no cover - dask[distributed] is a dependency
        raise DatafactoryError(
            "dask.distributed is not installed: pip install 'dask[distributed]', "
            "or run in-process with --workers 0"
        ) from exc
    return distributed


def default_workers() -> int:
    """One worker per core this process may use (cgroup/affinity aware where possible)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


@contextlib.contextmanager
def cluster_client(
    workers: int | None = None,
    scheduler: str | None = None,
    dashboard: bool = False,
    n_tasks: int | None = None,
) -> Iterator:
    """A ``distributed.Client`` of the run's cluster, closed (and a local cluster stopped) on exit.

    ``scheduler``: connect to that existing cluster (``workers`` is ignored). Otherwise a
    LocalCluster of ``workers`` single-threaded processes (None = one per core), no more
    than ``n_tasks`` when given.
    """
    distributed = _import_distributed()
    if scheduler:
        with (
            dask_logs(logging.getLogger().getEffectiveLevel()),
            _connect(distributed, scheduler) as c,
        ):
            _warn_malloc_trim(c)
            yield c
        return
    n = workers or default_workers()
    if n_tasks is not None:
        n = max(1, min(n, n_tasks))
    with (
        local_cluster(n, dashboard) as cluster,
        distributed.Client(cluster, set_as_default=False) as c,
    ):
        if dashboard:
            log.warning("dask dashboard: %s", c.dashboard_link)
        yield c
        # The workers exit next. Frozen, their heaps are left out of the garbage collector's
        # passes at interpreter teardown: ~0.06 s of CPU instead of ~0.5 s (see WORKER_EXIT_S).
        c.run(gc.freeze)


@contextlib.contextmanager
def local_cluster(n_workers: int, dashboard: bool = False) -> Iterator:
    """A LocalCluster of ``n_workers`` single-threaded worker processes, no dashboard.

    Its workers run with glibc thresholds that keep freed memory for reuse
    (``LOCAL_MALLOC_OVERRIDES``, instead of the nanny's MALLOC_TRIM_THRESHOLD_=65536, see
    ``DASK_OVERRIDES``), and without Dask's task profiler unless there is a dashboard to
    show it.
    Dask logs at the level of the root logger (:func:`dask_logs`). On a clean exit every
    worker process has ended, each given ``WORKER_EXIT_S`` to exit by itself.
    """
    distributed = _import_distributed()
    import dask

    spawn_env = {
        *dask.config.get("distributed.nanny.pre-spawn-environ"),
        *(k.rsplit(".", 1)[1] for k in LOCAL_MALLOC_OVERRIDES),
    }
    saved = {k: os.environ.get(k) for k in spawn_env}
    level = logging.getLogger().getEffectiveLevel()
    try:
        with dask_logs(level):
            # Each nanny reads its pre-spawn environment once, when it is made; a worker it
            # restarts gets the same.
            with dask.config.set(
                {
                    **DASK_OVERRIDES,
                    **LOCAL_MALLOC_OVERRIDES,
                    **({} if dashboard else NO_DASHBOARD_OVERRIDES),
                }
            ):
                # Without a dashboard the scheduler still serves health routes over HTTP, on
                # port 8787 unless told otherwise: a free loopback port, so nothing warns.
                http = {} if dashboard else {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
                cluster = distributed.LocalCluster(
                    n_workers=n_workers,
                    threads_per_worker=1,
                    processes=True,
                    dashboard_address=":8787" if dashboard else None,
                    silence_logs=level,
                    scheduler_kwargs=http,
                )
            with cluster:
                yield cluster
                # A clean end: no task runs, the workers only have to exit. After an error
                # or Ctrl-C the cluster's own close kills a worker still in a task after 4 s.
                cluster.sync(_stop_workers, cluster, WORKER_EXIT_S)
    finally:
        # The nanny exports its pre-spawn variables (OMP_NUM_THREADS=1, ...) into this
        # process too; give the driver its own environment back.
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextlib.contextmanager
def dask_logs(level: int) -> Iterator[None]:
    """Dask's messages in this process at ``level`` (the CLI's ``--log-level``), restored on exit.

    ``distributed`` sets its own logger to INFO when imported, and a root handler (the
    CLI's) then prints the scheduler's and nannies' addresses around the progress bars.
    """
    logger = logging.getLogger("distributed")
    old = logger.level
    logger.setLevel(level)
    try:
        yield
    finally:
        logger.setLevel(old)


async def _stop_workers(cluster, timeout_s: float) -> None:
    """Close every nanny of ``cluster``, each waiting ``timeout_s`` for its worker process
    to exit before it kills it (``SpecCluster.close`` would wait 4 s)."""
    # Nanny.close waits 0.8 x timeout for the process, then kills it and joins it.
    await asyncio.gather(*(w.close(timeout=timeout_s / 0.8) for w in cluster.workers.values()))


def _connect(distributed, address: str, timeout_s: float = 30.0, workers_timeout_s: float = 60.0):
    """A Client of the scheduler at ``address`` that has at least one worker, or a clear error."""
    try:
        client = distributed.Client(address, timeout=f"{timeout_s}s", set_as_default=False)
    except (OSError, TimeoutError, ValueError) as exc:
        raise DatafactoryError(
            f"cannot reach the Dask scheduler at {address!r} (--scheduler or "
            f"DASK_SCHEDULER_ADDRESS): {exc}"
        ) from None
    try:
        client.wait_for_workers(1, timeout=workers_timeout_s)
    except TimeoutError:
        client.close()
        raise DatafactoryError(
            f"the Dask scheduler at {address!r} has had no worker for "
            f"{workers_timeout_s:.0f} s; start some with `dask worker {address}`"
        ) from None
    return client


def _warn_malloc_trim(client) -> None:
    got = client.run(os.getenv, "MALLOC_TRIM_THRESHOLD_")
    slow = sorted(w for w, v in got.items() if v == "65536")
    if slow:
        log.warning(
            "%d worker(s) run with MALLOC_TRIM_THRESHOLD_=65536 (e.g. %s), which slows "
            "rendering; start them with DASK_CONFIG=%s",
            len(slow),
            slow[0],
            DASK_YAML,
        )


def _map_ordered(
    client,
    fn: Callable,
    args: Sequence[tuple],
    name: str,
    progress: Progress | None,
    weights: Sequence[int] | None,
    retries: int,
) -> list:
    """``[fn(*a) for a in args]`` as one Dask task each, results in the order of ``args``.

    ``progress(weights[i])`` is called in this thread as task ``i`` finishes. A task that
    fails (after ``retries`` on lost workers) fails the call once every other task has
    finished, naming each failed task and its cause (:class:`ShardError`). ``name``
    prefixes the task keys; it must be unique per dataset and job.
    """
    from distributed import as_completed

    futures = {
        client.submit(fn, *a, key=f"{name}-{i}", pure=False, retries=retries): i
        for i, a in enumerate(args)
    }
    results: list = [None] * len(args)
    failures: list[tuple[int, str]] = []
    for fut in as_completed(list(futures), loop=client.loop):
        i = futures[fut]
        if fut.status == "error":
            failures.append((i, cause(fut.exception())))
            log.error("%s task %d failed: %s", name, i, failures[-1][1])
        elif fut.status != "finished":
            failures.append((i, f"task {fut.status} on the Dask cluster"))
        else:
            results[i] = fut.result()
            fut.release()
            if progress:
                progress(weights[i] if weights is not None else 1)
    if failures:
        raise ShardError("; ".join(f"{name} task {i}: {c}" for i, c in sorted(failures)))
    return results


def _map_shards(
    client,
    plan: RunPlan,
    shard_ids: Sequence[int],
    task: ShardTask,
    progress: Progress | None,
    retries: int,
) -> list[dict]:
    from distributed import as_completed

    topic = f"datafactory-progress-{uuid.uuid4().hex[:12]}"
    events: queue.SimpleQueue = queue.SimpleQueue()
    counted: dict[int, int] = {}
    totals = {sid: plan.manifest.run.samples_in_shard(sid) for sid in shard_ids}

    def advance(sid: int, done: int) -> None:
        # Counts per shard only go up, and never past the shard's size: an event that
        # arrives after its shard finished, or a retry's restart, adds nothing.
        new = min(done, totals[sid])
        if new > counted.get(sid, 0):
            if progress:
                progress(new - counted.get(sid, 0))
            counted[sid] = new

    def drain() -> None:
        while True:
            try:
                msg = events.get_nowait()
            except queue.Empty:
                return
            advance(int(msg["shard"]), int(msg["done"]))

    if progress:
        client.subscribe_topic(topic, lambda ev: events.put(ev[1]))
    # Not scattered: the plan is small, and scattered data dies with its worker.
    # The key names the task and the dataset (manifest and OUT), so two runs sharing a
    # cluster never share a task, and a rerun after a killed driver joins a still-running one.
    key = hashlib.sha256(f"{plan.manifest_hash}|{plan.out}".encode()).hexdigest()[:8]
    futures = {
        client.submit(
            shard_task,
            task,
            plan,
            sid,
            topic if progress else "",
            key=f"{task.__name__}-{sid}-{key}",
            pure=False,
            retries=retries,
        ): sid
        for sid in shard_ids
    }
    records: list[dict] = []
    failures: list[tuple[int, BaseException | str]] = []
    ac = as_completed(list(futures), loop=client.loop)
    # Woken when a task ends rather than only every POLL_S: a 50 ms sleep cost a run of
    # ~1 s half of that on average after its last shard. Registered after as_completed's
    # own tracking, so that its queue holds a future by the time this wakes.
    ended = threading.Event()
    for fut in futures:
        fut.add_done_callback(lambda _: ended.set())
    try:
        while not ac.is_empty():
            ended.clear()  # before looking: a task that ends after this wakes the wait
            batch = ac.next_batch(block=False)
            if not batch:
                drain()
                ended.wait(POLL_S)
                continue
            for fut in batch:
                sid = futures[fut]
                if fut.status == "error":
                    exc = fut.exception()
                    tb = "".join(traceback.format_tb(fut.traceback())) if fut.traceback() else ""
                    failures.append((sid, cause(exc)))
                    # Unexpected: the remote traceback, once (Dask keeps only the last try's).
                    log.error("shard %d failed: %s\n%s", sid, cause(exc), tb.rstrip())
                    continue
                if fut.status == "lost":  # its worker died holding the result: the
                    ac.add(fut)  # scheduler computes it again; wait for that
                    continue
                if fut.status != "finished":  # cancelled: the scheduler restarted or went away
                    failures.append((sid, f"task {fut.status} on the Dask cluster"))
                    continue
                rec = fut.result()
                fut.release()
                if "error" in rec:  # a domain error: its message says it all, no traceback
                    failures.append((sid, rec["error"]))
                    log.error("shard %d failed: %s", sid, rec["error"])
                    continue
                drain()
                advance(sid, totals[sid])
                records.append(rec)
        drain()
    finally:
        if progress:
            client.unsubscribe_topic(topic)
        client.cancel(list(futures))
    if failures:
        raise_failures(failures)
    return records
