"""What every executor shares: the :class:`Executor` protocol and how failures are reported.

Below both implementations (``local``, ``dask``) and the package's ``open_executor``,
so none of them imports another.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Protocol

from datafactory.errors import ShardError

if TYPE_CHECKING:
    from datafactory.pipeline import RunPlan

Progress = Callable[[int], None]
"""Called with the number of samples (or weight units) just finished."""

ShardTask = Callable[["RunPlan", int, "Progress | None"], dict]
"""``task(plan, shard_id, progress) -> record``: a module-level function such as
``pipeline.make_shard`` or ``pipeline.relabel_shard`` (Dask pickles it by name)."""

AUDIT_CHUNK = 2
"""Samples per audit task on a cluster: one density sample is ~1.5 s of one core."""


class Executor(Protocol):
    """Runs the work of a run: shard tasks, and ordered maps of small functions.

    ``render_threads`` is how many ray-cast threads one task should use (0 = all cores):
    what ``RunPlan.render_threads`` is set to before the plan is mapped.
    """

    render_threads: int

    def map_shards(
        self,
        plan: RunPlan,
        shard_ids: Sequence[int],
        task: ShardTask,
        progress: Progress | None = None,
    ) -> list[dict]:
        """``task(plan, shard_id, progress)`` for every shard id; the records of those that finished.

        ``progress(n)`` is called in this thread with samples finished; a shard's count
        only goes up and a retried shard is not counted twice. A shard that fails does
        not stop the others.

        Raises
        ------
        ShardError
            Once every other shard has finished, naming each failed shard and its cause.
        """
        ...

    def map(
        self,
        fn: Callable,
        args: Sequence[tuple],
        weights: Sequence[int] | None = None,
        progress: Progress | None = None,
        name: str = "task",
    ) -> list:
        """``[fn(*a) for a in args]``, in the order of ``args``.

        ``progress(weights[i])`` (1 without ``weights``) is called in this thread as
        call ``i`` finishes; ``name`` names the tasks in logs and errors.
        """
        ...

    def chunk(self, n_items: int) -> int:
        """How many of ``n_items`` independent samples one task should get (audits)."""
        ...


def raise_failures(failures: Sequence[tuple[int, BaseException | str]]) -> None:
    """Raise one :class:`ShardError` naming each ``(shard id, cause)``, in shard order."""
    lines = [f"shard {sid}: {cause(exc)}" for sid, exc in sorted(failures, key=lambda f: f[0])]
    raise ShardError(f"{len(failures)} shard(s) failed:\n" + "\n".join(lines))


def cause(exc: BaseException | str) -> str:
    """``"TypeName: message"`` of an exception (a string is already one)."""
    return exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
