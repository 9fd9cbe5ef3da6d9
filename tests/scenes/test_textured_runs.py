"""A textured glTF interior and a textured OBJ interior, imported with their defaults, run
end to end: captures follow the textures within every surface, and the shards are the
same bit for bit in one process and on two Dask workers."""

from __future__ import annotations

import json

import numpy as np
from textured_scenes import surface_correlations, write_interior_glb, write_interior_obj

import datafactory
from datafactory.camera import Intrinsics, Pose
from datafactory.manifest import load_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset


def _checksums(out) -> dict:
    return {
        p.name: {k: v["checksum"] for k, v in json.loads(p.read_text())["arrays"].items()}
        for p in sorted((out / "shards").glob("*.manifest.json"))
    }


def test_textured_interiors_follow_their_textures_and_are_deterministic(tmp_path):
    write_interior_glb(tmp_path / "room.glb")
    (tmp_path / "obj").mkdir()
    write_interior_obj(tmp_path / "obj")
    m = tmp_path / "textured.toml"
    m.write_text(
        '[run]\nname = "textured"\nseed = 11\nshards = 2\nsamples_per_shard = 3\n'
        '[scenes]\nfiles = ["room.glb", "obj"]\n'  # a file and a directory
        "[camera]\nwidth = 96\nheight = 72\n[audit]\ndensity_samples = 0\n"
    )
    man = load_manifest(m)
    assert [p.rsplit("/", 1)[-1] for p in man.scenes.files] == ["room.glb", "room.obj"]
    sums = {}
    for workers in (0, 2):
        out = tmp_path / f"w{workers}"
        run_dataset(man, out, workers=workers, progress_factory=QuietProgress)
        sums[workers] = _checksums(out)
    assert len(sums[0]) == 2 and sums[0] == sums[2]

    ds = datafactory.open_dataset(tmp_path / "w0")
    intr = Intrinsics.from_fov(96, 72, 90.0)
    per_scene: dict[int, list[float]] = {0: [], 1: []}
    for i in range(len(ds)):
        s = ds[i]
        per_scene[int(s["scene_id"])] += surface_correlations(
            s["rgb"], s["depth"], Pose(s["pose"]), intr
        )
    for sid, corr in per_scene.items():
        assert len(corr) >= 3, (sid, corr)
        assert np.median(corr) >= 0.8, (sid, np.round(corr, 3))
    assert "goto" in ds.arrays
