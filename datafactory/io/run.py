"""The one way to open a finished run: its dataset, manifest, camera and scene renderers.

Used by the audits' driver, the QA report and the per-stage inspection commands.
:func:`open_run_cached` opens a run once per process (an audit task on a worker).
"""

from __future__ import annotations

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.errors import ShardError
from datafactory.io.atomic import write_json, write_npz
from datafactory.io.dataset import Dataset, open_dataset
from datafactory.io.location import Location, as_location
from datafactory.manifest import Manifest, parse_manifest
from datafactory.render.base import Renderer
from datafactory.types import F32


class FinishedRun:
    """A finished run directory (has ``dataset.json``) opened for reading.

    ``render_threads``: ray-cast threads of the renderers it makes (0 = all cores).
    """

    def __init__(self, root: Location | str, render_threads: int = 0) -> None:
        from datafactory.pipeline import make_plan

        self.root = as_location(root)
        self.ds: Dataset = open_dataset(self.root)
        self.man: Manifest = parse_manifest(
            self.ds.manifest, f"{self.root / 'dataset.json'} [manifest]"
        )
        scenes = self.ds.index["scenes"]
        self.plan = make_plan(
            self.man, self.root, tuple(scenes[k] for k in sorted(scenes, key=int)), render_threads
        )
        self.intr: Intrinsics = self.plan.intrinsics

    def renderer(self, scene_id: int) -> Renderer:
        from datafactory.pipeline import renderer_for

        return renderer_for(self.plan, int(scene_id))

    def samples(self, n: int) -> list[int]:
        """The first ``n`` samples in dataset order (deterministic)."""
        return list(range(min(int(n), len(self.ds))))

    def sample(self, i: int) -> dict[str, np.ndarray]:
        """Sample ``i``'s arrays, or a clear error naming the valid range."""
        if not 0 <= i < len(self.ds):
            raise ShardError(f"--sample {i}: the run has samples 0..{len(self.ds) - 1}")
        return self.ds[i]

    def capture(self, i: int) -> tuple[int, F32, Pose]:
        """(scene id, (H, W) float32 depth, capture pose) of sample ``i``."""
        s = self.ds.get(i, ("scene_id", "depth", "pose"))
        return int(s["scene_id"]), np.asarray(s["depth"], np.float32), Pose(np.asarray(s["pose"]))

    def write_audit(self, name: str, arrays: dict[str, np.ndarray], summary: dict) -> None:
        """``audit/NAME.npz`` and ``audit/NAME.json``, each written atomically."""
        d = self.root / "audit"
        d.mkdir(parents=True, exist_ok=True)
        write_npz(d / f"{name}.npz", arrays)
        write_json(d / f"{name}.json", summary)


_OPEN: dict[tuple[str, str, int], FinishedRun] = {}


def open_run_cached(root: str, render_threads: int) -> FinishedRun:
    """The run opened once per process (keyed by its index file's mtime, so a run made
    again under the same path is opened again)."""
    index = as_location(root) / "dataset.json"
    # A run made again under the same path is opened again: its index is rewritten.
    key = (root, index.read_text(), render_threads)
    run = _OPEN.get(key)
    if run is None:
        _OPEN.clear()
        run = _OPEN[key] = FinishedRun(root, render_threads)
    return run
