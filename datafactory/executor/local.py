"""The in-process executor (``--workers 0``): one shard after another, for debugging."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING

from datafactory.executor.base import Progress, ShardTask, raise_failures

if TYPE_CHECKING:
    from datafactory.pipeline import RunPlan


class LocalExecutor:
    """Runs every task in this process, in order.

    Parameters
    ----------
    render_threads : ray-cast threads of a task (the manifest's ``[render] threads``),
        0 = all cores: nothing else runs beside it.
    """

    def __init__(self, render_threads: int = 0) -> None:
        self.render_threads = render_threads

    def map_shards(
        self,
        plan: RunPlan,
        shard_ids: Sequence[int],
        task: ShardTask,
        progress: Progress | None = None,
    ) -> list[dict]:
        records, failures = [], []
        for sid in shard_ids:
            try:
                records.append(task(plan, sid, progress))
            except Exception as exc:  # noqa: BLE001 - reported with the shard id below
                failures.append((sid, exc))
        if failures:
            raise_failures(failures)
        return records

    def map(
        self,
        fn: Callable,
        args: Sequence[tuple],
        weights: Sequence[int] | None = None,
        progress: Progress | None = None,
        name: str = "task",
    ) -> list:
        results = []
        for i, a in enumerate(args):
            results.append(fn(*a))
            if progress:
                progress(weights[i] if weights is not None else 1)
        return results

    def chunk(self, n_items: int) -> int:
        # One sample per call: the progress bar moves sample by sample.
        return 1
