"""Rich progress bars for long work (quiet when stderr is not a terminal and CI is set)."""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from datafactory.manifest import Manifest


class RunProgress:
    """Two bars: scenes prepared, then samples over all shards."""

    def __init__(self, man: Manifest) -> None:
        self.man = man
        self.console = Console(stderr=True)
        self._p = Progress(
            TextColumn("{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=self.console,
            transient=False,
        )
        n_scenes = man.scenes.n_scenes
        self._scenes = self._p.add_task("scenes", total=n_scenes)
        self._samples: TaskID | None = None

    def __enter__(self) -> RunProgress:
        self._p.__enter__()
        return self

    def __exit__(self, *exc: Any) -> None:
        self._p.__exit__(*exc)

    def scene_done(self, n: int) -> None:
        self._p.advance(self._scenes, n)

    def start_shards(self, total_samples: int, already: int) -> None:
        self._samples = self._p.add_task(
            f"samples ({self.man.run.shards} shards)", total=total_samples, completed=already
        )

    def samples_done(self, n: int) -> None:
        if self._samples is not None:
            self._p.advance(self._samples, n)

    def start_audits(self, total: int) -> None:
        self._audits = self._p.add_task("audits (density, visibility)", total=total)

    def audit_done(self, n: int) -> None:
        self._p.advance(self._audits, n)


class QuietProgress(RunProgress):
    """For tests and library use: counts, prints nothing."""

    def __init__(self, man: Manifest) -> None:
        self.man = man
        self.scenes = 0
        self.samples = 0

    def __enter__(self) -> QuietProgress:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def scene_done(self, n: int) -> None:
        self.scenes += n

    def start_shards(self, total_samples: int, already: int) -> None:
        self.samples = already

    def samples_done(self, n: int) -> None:
        self.samples += n

    def start_audits(self, total: int) -> None:
        self.audits = 0

    def audit_done(self, n: int) -> None:
        self.audits += n
