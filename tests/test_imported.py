"""The checked-in imported-scene manifest runs end to end: y-up centimetres become z-up metres."""

from __future__ import annotations

from pathlib import Path

import numpy as np

import datafactory
from datafactory.manifest import load_manifest
from datafactory.progress import QuietProgress
from datafactory.render.raycast import RaycastRenderer
from datafactory.run import run_dataset
from datafactory.scenes.mesh import SceneMesh

ROOT = Path(__file__).resolve().parent.parent


def test_imported_manifest_runs_and_poses_are_inside(tmp_path):
    man = load_manifest(ROOT / "manifests" / "imported.toml")
    man = man.model_copy(
        update={
            "run": man.run.model_copy(update={"shards": 1, "samples_per_shard": 3}),
            "camera": man.camera.model_copy(update={"width": 64, "height": 48}),
            "audit": man.audit.model_copy(update={"density_samples": 0}),
        }
    )
    out = tmp_path / "imp"
    run_dataset(man, out, workers=0, progress_factory=QuietProgress)
    ds = datafactory.open_dataset(out)
    scene = SceneMesh.load(ds.scene_path(0))
    assert scene.kind == "imported"
    np.testing.assert_allclose(scene.bounds, [[0, -4, 0], [9, 0, 2.7]], atol=1e-9)  # metres, z up
    r = RaycastRenderer(scene)
    pos = ds.array("pose")[:, :3, 3]
    assert np.all(r.distance(pos) >= man.poses.clearance_m)
    assert np.all((pos[:, 2] > 0) & (pos[:, 2] < 2.7))
    assert np.all(ds.array("depth") > 0)  # a closed apartment: every ray hits
    g = ds.array("goto")
    assert np.all((g >= 0) & (g <= [63, 47]))
