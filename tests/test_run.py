"""End to end, in-process: determinism, the index and the reader."""

from __future__ import annotations

import json

import numpy as np
import pytest
import zarr

import datafactory
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset

SMALL = {
    "run": {"name": "t", "seed": 11, "shards": 3, "samples_per_shard": 3},
    "scenes": {"count": 2, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
    "labels": {"enabled": False},
}


def _run(tmp_path, name, data=SMALL):
    man = parse_manifest(data)
    out = tmp_path / name
    res = run_dataset(man, out, workers=0, progress_factory=QuietProgress)
    return man, out, res


def _checksums(out):
    return {
        p.name: {k: v["checksum"] for k, v in json.loads(p.read_text())["arrays"].items()}
        for p in sorted((out / "shards").glob("*.manifest.json"))
    }


def test_same_manifest_same_arrays_and_shards_differ(tmp_path):
    _, a, res = _run(tmp_path, "a")
    _, b, _ = _run(tmp_path, "b")
    assert res["made"] == 3 and res["samples"] == 9
    assert _checksums(a) == _checksums(b)
    ga, gb = (zarr.open_group(str(o / "shards" / "shard-00001.zarr"), mode="r") for o in (a, b))
    for k in ("rgb", "depth", "pose"):
        assert np.array_equal(ga[k][...], gb[k][...])
    # different shard ids give different samples, even on the same scene (shards 0 and 2)
    g0, g2 = (zarr.open_group(str(a / "shards" / f"shard-0000{i}.zarr"), mode="r") for i in (0, 2))
    assert g0["scene_id"][0] == g2["scene_id"][0]
    assert not np.allclose(g0["pose"][...], g2["pose"][...])
    # and a different seed gives a different dataset
    other = json.loads(json.dumps(SMALL))
    other["run"]["seed"] = 12
    _, c, _ = _run(tmp_path, "c", other)
    assert _checksums(c) != _checksums(a)


def test_index_reader_and_shard_manifest(tmp_path):
    man, out, _ = _run(tmp_path, "d")
    index = json.loads((out / "dataset.json").read_text())
    assert index["manifest"] == man.resolved() and index["samples"] == 9
    assert set(index["scenes"]) == {"0", "1"}
    for path in index["scenes"].values():
        assert (out / path).is_file() and path.startswith("scenes/")
    rec = json.loads((out / "shards" / "shard-00000.manifest.json").read_text())
    assert rec["manifest_hash"] == man.hash() and rec["seed"]["run_seed"] == 11
    assert rec["code_version"].startswith(datafactory.__version__)
    assert {"rgb", "depth", "pose", "scene_id", "intrinsics"} <= set(rec["arrays"])
    assert rec["arrays"]["rgb"] == {**rec["arrays"]["rgb"], "shape": [3, 48, 64, 3], "dtype": "|u1"}
    assert "poses_rejected" in rec["counts"] and rec["timings"]["capture_s"] > 0

    ds = datafactory.open_dataset(out)
    assert len(ds) == 9
    s = ds[4]
    assert s["rgb"].shape == (48, 64, 3) and s["depth"].dtype == np.float32
    assert np.array_equal(ds.array("depth")[4], s["depth"])
    assert ds.intrinsics.shape == (3, 3) and np.isclose(ds.intrinsics[0, 0], 32.0)
    assert ds.scene_path(int(s["scene_id"])).is_file()
    # a sequence: slices are lazy views, negative indices count from the end
    part = ds[2:8:2]
    assert len(part) == 3 and np.array_equal(part[1]["depth"], s["depth"])
    assert [int(x["scene_id"]) for x in part] == [int(ds[i]["scene_id"]) for i in (2, 4, 6)]
    assert len(part[1:]) == 2 and np.array_equal(ds[-1]["rgb"], ds[8]["rgb"])
    assert "9 samples" in repr(ds) and "64x48 px" in repr(ds) and "rgb" in repr(ds)
    with pytest.raises(IndexError):
        ds[9]


def test_reader_with_labels_keeps_shard_level_arrays_apart(tmp_path):
    data = json.loads(json.dumps(SMALL))
    data["run"].update(shards=1, samples_per_shard=2)
    data["labels"] = {"enabled": True}
    data["audit"] = {"density_samples": 0}
    _, out, res = _run(tmp_path, "e", data)
    ds = datafactory.open_dataset(out)
    assert "candidate_pixels" not in ds.arrays and {"goto", "lookat", "unseen_count"} <= set(
        ds.arrays
    )
    s = ds[1]  # fewer samples (2) than candidates (9): per-sample arrays only
    assert s["goto"].shape == (2,) and s["unseen_count"].shape == (9,)
    assert ds.shard_array("candidate_pixels").shape == (9, 2)
    assert res["report"] is not None and (out / "report" / "index.html").is_file()
