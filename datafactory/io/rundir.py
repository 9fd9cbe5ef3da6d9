"""The run directory: one object that knows OUT's layout, its index, its run state and its
shards, local or ``s3://`` (:mod:`datafactory.io.location`). Every reader and writer of a
run asks it, so the layout is said here once::

    OUT/run.json                 the run state: the manifest hash and the resolved manifest
    OUT/dataset.json             the index of a finished run (written last)
    OUT/scenes/scene-NNNNN.npz   the scenes (and their .ply)
    OUT/shards/shard-NNNNN.zarr  a shard's arrays (schema: datafactory.io.schema.ARRAYS)
    OUT/shards/shard-NNNNN.manifest.json   its record, the completion marker
    OUT/audit/NAME.{npz,json}    the audits
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import zarr

from datafactory.errors import ShardError
from datafactory.io.atomic import write_json, write_npz
from datafactory.io.location import Location, absolute, as_location
from datafactory.io.shard import open_group, read_manifest, shard_paths
from datafactory.manifest import Manifest, parse_manifest

INDEX = "dataset.json"
"""The index of a finished run: the resolved manifest, the scenes, the shards, the split."""
RUN_STATE = "run.json"
"""What marks OUT as datafactory's (a manifest hash and the resolved manifest)."""


@dataclass(frozen=True)
class RunDir:
    """A run directory (made or to be made) at ``root``; small and picklable."""

    root: Location

    @classmethod
    def at(cls, where: str | os.PathLike[str] | Location | RunDir) -> RunDir:
        return where if isinstance(where, RunDir) else cls(as_location(where))

    def absolute(self) -> RunDir:
        """The same directory named so that a worker elsewhere finds it."""
        return RunDir(absolute(self.root))

    def __str__(self) -> str:
        return str(self.root)

    # -- layout ------------------------------------------------------------------------
    @property
    def index_path(self) -> Location:
        return self.root / INDEX

    @property
    def state_path(self) -> Location:
        return self.root / RUN_STATE

    @property
    def shards_dir(self) -> Location:
        return self.root / "shards"

    @property
    def scenes_dir(self) -> Location:
        return self.root / "scenes"

    @property
    def audit_dir(self) -> Location:
        return self.root / "audit"

    def scene_path(self, scene_id: int) -> Location:
        return self.scenes_dir / f"scene-{scene_id:05d}.npz"

    def shard_paths(self, shard_id: int) -> tuple[Location, Location]:
        """(zarr group path, manifest json path) of shard ``shard_id``."""
        return shard_paths(self.shards_dir, shard_id)

    # -- the index ---------------------------------------------------------------------
    def is_finished(self) -> bool:
        return self.index_path.is_file()

    def read_index(self, hint: str = "make it with `datafactory run`") -> dict:
        """The index, or a one-line error when the run has not finished."""
        if not self.is_finished():
            raise ShardError(f"{self.root}: not a finished run (no {INDEX}); {hint}")
        return json.loads(self.index_path.read_text())

    def write_index(self, index: dict) -> Location:
        write_json(self.index_path, index)
        return self.index_path

    def manifest(self, index: dict | None = None) -> Manifest:
        """The finished run's manifest (from its index), validated."""
        index = self.read_index() if index is None else index
        return parse_manifest(index["manifest"], f"{self.index_path} [manifest]")

    @staticmethod
    def scene_files(index: dict) -> tuple[str, ...]:
        """The index's scene files (relative to the root), in scene id order."""
        scenes = index["scenes"]
        return tuple(scenes[k] for k in sorted(scenes, key=int))

    @staticmethod
    def index_entry(record: dict) -> dict:
        """The index's line for a shard of manifest record ``record``."""
        return {
            "shard_id": record["shard_id"],
            "path": f"shards/{record['path']}",
            "manifest": f"shards/{Path(record['path']).stem}.manifest.json",
            "samples": record["samples"],
        }

    def shard_groups(self, index: dict | None = None) -> list[zarr.Group]:
        """Every indexed shard's Zarr group, read-only, in index order."""
        index = self.read_index() if index is None else index
        return [open_group(self.root / s["path"]) for s in index["shards"]]

    # -- the run state -----------------------------------------------------------------
    def read_state(self) -> dict | None:
        """The run state, None when there is none (:class:`ShardError` when garbled)."""
        return read_manifest(self.state_path)

    def write_state(self, state: dict) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        write_json(self.state_path, state)

    def state_manifest(self, hint: str) -> Manifest:
        """The manifest the run state records (a run not yet finished has one too)."""
        state = self.read_state()
        if state is None:
            raise ShardError(f"{self.root}: no {RUN_STATE}; {hint}")
        return parse_manifest(state["manifest"], f"{self.state_path} [manifest]")

    def recorded_manifest(self) -> dict | None:
        """The resolved manifest as recorded (the index's, else the run state's), raw."""
        for path in (self.index_path, self.state_path):
            if path.is_file():
                return json.loads(path.read_text()).get("manifest")
        return None

    def is_ours(self) -> bool:
        """True when the run state is one datafactory wrote."""
        try:
            rec = json.loads(self.state_path.read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return False
        return (
            isinstance(rec, dict)
            and isinstance(rec.get("manifest_hash"), str)
            and "manifest" in rec
        )

    # -- audits ------------------------------------------------------------------------
    def write_audit(self, name: str, arrays: dict[str, np.ndarray], summary: dict) -> None:
        """``audit/NAME.npz`` and ``audit/NAME.json``, each written atomically."""
        self.audit_dir.mkdir(parents=True, exist_ok=True)
        write_npz(self.audit_dir / f"{name}.npz", arrays)
        write_json(self.audit_dir / f"{name}.json", summary)
