"""The direct Zarr writer (io/zarrfiles.py) writes exactly zarr's files, byte for byte."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from datafactory.io import shard as shard_mod
from datafactory.io.schema import group_attrs
from datafactory.io.shard import checksum_problems, shard_paths, write_shard
from datafactory.manifest import parse_manifest


def _tree(root: Path) -> dict[str, bytes | None]:
    """Every file (its bytes) and directory (None) under ``root``."""
    return {
        str(p.relative_to(root)): (p.read_bytes() if p.is_file() else None)
        for p in sorted(root.rglob("*"))
    }


def _both(tmp_path: Path, monkeypatch, arrays: dict, attrs: dict | None = None):
    """(fast tree, zarr's tree, fast record) of one shard of ``arrays``."""
    rec = write_shard(tmp_path / "fast", 0, arrays, {"samples": 1}, attrs)
    with monkeypatch.context() as m:
        m.setattr(shard_mod, "_fast_plans", lambda layouts: None)
        ref = write_shard(tmp_path / "ref", 0, arrays, {"samples": 1}, attrs)
    assert rec == ref
    fast, want = (shard_paths(tmp_path / d, 0)[0] for d in ("fast", "ref"))
    assert checksum_problems(fast, rec) == []
    return _tree(fast), _tree(want), rec


def _sample_arrays(rng, n: int) -> dict[str, np.ndarray]:
    k = 9
    count = rng.integers(0, 500, (n, k)).astype(np.int32)
    count[0] = 0  # a whole sample at the fill value
    centroid = rng.random((n, k, 2), dtype=np.float32) * 60
    centroid[count == 0] = np.nan
    depth = rng.random((n, 12, 16), dtype=np.float32) * 4
    depth[:, :3] = 0.0  # no-hit rows
    if n > 2:
        depth[1] = 0.0  # one sample's chunk is the fill value: not stored
        depth[2] = -0.0  # -0.0 is not the fill value 0.0 (zarr compares bit patterns)
    rgb = rng.integers(0, 256, (n, 12, 16, 3), dtype=np.uint8)
    return {
        "rgb": rgb,
        "depth": depth,
        "pose": np.stack([np.eye(4)] * n),
        "scene_id": np.zeros(n, np.int32),  # the fill value: no chunk at all
        "intrinsics": np.array([[8.0, 0, 7.5], [0, 8.0, 5.5], [0, 0, 1]]),
        "goto": rng.random((n, 2), dtype=np.float32),
        "lookat": np.asfortranarray(rng.random((n, 2), dtype=np.float32)),
        "unseen_count": count,
        "unseen_centroid": centroid,
        "candidate_valid": rng.random((n, k)) > 0.3,
        "non_exposing": np.zeros(n, bool),
        "blocked": np.ones(n, bool),
        "candidate_pixels": rng.random((k, 2), dtype=np.float32)[:, ::-1],  # not contiguous
        "candidate_rgb": rng.integers(0, 2, (n, k, 12, 16, 3), dtype=np.uint8),
        "unseen_pixels": count * 2,
    }


@pytest.mark.parametrize("n", [1, 3, 8])
def test_every_file_equals_zarrs(tmp_path, monkeypatch, rng, n):
    attrs = group_attrs(parse_manifest({}))
    fast, want, _ = _both(tmp_path, monkeypatch, _sample_arrays(rng, n), attrs)
    assert list(fast) == list(want)
    for key in want:
        assert fast[key] == want[key], key
    assert "scene_id/c" not in want  # the fill value is not stored, by either writer
    if n > 2:  # a sharded array with a sample at the fill value, one at -0.0
        got = zarr.open_group(str(shard_paths(tmp_path / "fast", 0)[0]), mode="r")
        assert np.signbit(got["depth"][2]).all() and not np.signbit(got["depth"][1]).any()


def test_a_layout_it_does_not_write_goes_to_zarr(tmp_path, monkeypatch, rng):
    """An empty array (chunks of 1 along an axis of 0) is zarr's to write: the whole shard
    is then zarr's, and the same files either way."""
    arrays = _sample_arrays(rng, 3)
    arrays["unseen_count"] = np.zeros((3, 0), np.int32)
    assert (
        shard_mod._fast_plans({"unseen_count": (arrays["unseen_count"], (1, 1), None, None, {})})
        is None
    )
    fast, want, _ = _both(tmp_path, monkeypatch, arrays)
    assert fast == want
