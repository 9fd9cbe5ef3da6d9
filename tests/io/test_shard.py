from __future__ import annotations

import json

import numpy as np
import zarr

from datafactory.io.shard import (
    array_checksum,
    checksum_problems,
    read_manifest,
    shard_paths,
    write_shard,
)


def _arrays(rng):
    return {
        "rgb": rng.integers(0, 255, (3, 8, 6, 3), dtype=np.uint8),
        "depth": rng.random((3, 8, 6), dtype=np.float32),
        "pose": np.stack([np.eye(4)] * 3),
        "scene_id": np.zeros(3, np.int32),
        "intrinsics": np.eye(3),
    }


def test_write_shard_is_zarr_v3_with_manifest_last(tmp_path, rng):
    arrays = _arrays(rng)
    rec = write_shard(tmp_path, 3, arrays, {"manifest_hash": "abc", "samples": 3})
    zpath, mpath = shard_paths(tmp_path, 3)
    assert zpath.name == "shard-00003.zarr" and mpath.name == "shard-00003.manifest.json"
    g = zarr.open_group(str(zpath), mode="r")
    assert g.metadata.zarr_format == 3
    for k, v in arrays.items():
        assert np.array_equal(g[k][...], v) and g[k].dtype == v.dtype
        assert rec["arrays"][k] == {
            "shape": list(v.shape),
            "dtype": v.dtype.str,
            "checksum": array_checksum(v),
        }
    assert json.loads(mpath.read_text()) == rec == read_manifest(mpath)
    assert checksum_problems(zpath, rec) == []
    assert not [p for p in tmp_path.iterdir() if ".tmp-" in p.name]  # no leftovers


def test_checksum_ignores_codec_but_not_content(rng):
    a = rng.random((4, 4), dtype=np.float32)
    assert array_checksum(a) == array_checksum(np.array(a, order="F"))
    b = a.copy()
    b[0, 0] += 1
    assert array_checksum(a) != array_checksum(b)
    assert array_checksum(a) != array_checksum(a.astype(np.float64))


def test_rewrite_replaces_the_old_shard(tmp_path, rng):
    write_shard(tmp_path, 0, _arrays(rng), {"samples": 3})
    new = _arrays(rng)
    rec = write_shard(tmp_path, 0, new, {"samples": 3})
    zpath, _ = shard_paths(tmp_path, 0)
    assert checksum_problems(zpath, rec) == []
    assert np.array_equal(zarr.open_group(str(zpath), mode="r")["rgb"][...], new["rgb"])


def test_per_sample_arrays_are_one_file_each_and_read_one_sample(tmp_path, rng):
    """Zarr sharding: every per-sample array's chunks live in one file (one per array),
    and a reader still gets one sample's chunk, equal to what was written."""
    arrays = _arrays(rng)
    write_shard(tmp_path, 0, arrays, {"samples": 3})
    zpath, _ = shard_paths(tmp_path, 0)
    for name in ("rgb", "depth", "pose"):  # pose is (3, 4, 4): per sample too
        chunk_files = [
            p for p in (zpath / name).rglob("*") if p.is_file() and p.name != "zarr.json"
        ]
        assert len(chunk_files) == 1, (name, chunk_files)
    g = zarr.open_group(str(zpath), mode="r")
    assert g["rgb"].chunks == (1, 8, 6, 3) and g["rgb"].shards == (3, 8, 6, 3)
    np.testing.assert_array_equal(g["rgb"][1], arrays["rgb"][1])
    np.testing.assert_array_equal(g["depth"][...], arrays["depth"])
