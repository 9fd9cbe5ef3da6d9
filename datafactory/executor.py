"""Executors only map "make shard i" over shard ids; stages never import dask."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from datafactory.errors import ShardError
from datafactory.pipeline import Progress, RunPlan, make_shard

ShardDone = Callable[[dict], None]


def run_in_process(plan: RunPlan, shard_ids: Sequence[int], progress: Progress | None = None,
                   on_done: ShardDone | None = None) -> list[dict]:
    """Make shards one after another in this process (``--workers 0``, for debugging).

    A shard that fails does not stop the others; the failures are raised together
    at the end, each with its shard id and cause.
    """
    records, failures = [], []
    for sid in shard_ids:
        try:
            rec = make_shard(plan, sid, progress)
        except Exception as exc:  # noqa: BLE001 - reported with the shard id below
            failures.append((sid, exc))
            continue
        records.append(rec)
        if on_done:
            on_done(rec)
    if failures:
        raise_failures(failures)
    return records


def raise_failures(failures: list[tuple[int, BaseException]]) -> None:
    lines = [f"shard {sid}: {type(exc).__name__}: {exc}" for sid, exc in failures]
    raise ShardError(f"{len(failures)} shard(s) failed:\n" + "\n".join(lines))
