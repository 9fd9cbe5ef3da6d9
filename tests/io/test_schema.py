"""Self-describing shards: every array a run writes has dimension names, units and a meaning
from the one schema table; xarray reads a shard with them; the attributes change no byte of
any array."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import pytest
import zarr

from datafactory.errors import ShardError
from datafactory.io.schema import ARRAYS, SCHEMA, group_attrs, required
from datafactory.io.shard import shard_paths, write_shard
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset

TINY = {
    "run": {"name": "schema", "seed": 5, "shards": 1, "samples_per_shard": 2},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
    "audit": {"density_samples": 0},
}


@pytest.fixture(scope="module")
def shard(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("schema") / "run"
    run_dataset(parse_manifest(TINY), out, workers=0, progress_factory=QuietProgress)
    return shard_paths(out / "shards", 0)[0]


def test_the_table_names_each_axis_and_a_dimension_keeps_one_length():
    for a in ARRAYS:
        assert len(a.dims) == len(a.shape), a.name
        assert a.long_name and a.description, a.name
    length: dict[str, object] = {}
    for a in ARRAYS:
        for d, s in zip(a.dims, a.shape, strict=True):
            assert length.setdefault(d, s) == s, (a.name, d)  # xarray aligns by name
    assert (
        SCHEMA["depth"].units == "m"
        and "0 where the ray hits nothing" in SCHEMA["depth"].description
    )
    assert "T_world_cam" in (SCHEMA["pose"].frame or "")
    assert "integer" in SCHEMA["intrinsics"].description
    assert SCHEMA["blocked"].long_name == "no candidate move is valid"


def test_every_array_a_labelled_run_writes_carries_its_description(shard):
    g = zarr.open_group(str(shard), mode="r")
    names = set(g.array_keys())
    assert {a.name for a in required(labels=True)} <= names
    for name in names:
        sp, arr = SCHEMA[name], g[name]
        assert isinstance(arr, zarr.Array)
        assert arr.dtype == np.dtype(sp.dtype), name
        assert tuple(arr.metadata.dimension_names) == sp.dims, name
        assert dict(arr.attrs) == sp.attrs(), name
    cam = g.attrs["camera"]
    assert cam["model"] == "pinhole" and (cam["width"], cam["height"]) == (64, 48)
    assert cam["cx"] == 31.5 and cam["cy"] == 23.5  # pixel centres at integers
    assert np.allclose(np.asarray(g["intrinsics"][...])[0, 0], cam["fx"])
    assert g.attrs["labels"]["method"] == "paint" and g.attrs["labels"]["grid"] == [3, 3]


def test_xarray_opens_a_shard_with_named_dimensions_and_units(shard):
    xr = pytest.importorskip("xarray")
    ds = xr.open_zarr(shard, consolidated=False)
    assert ds["depth"].dims == ("sample", "y", "x")
    assert ds["rgb"].dims == ("sample", "y", "x", "channel")
    assert ds["goto"].dims == ("sample", "xy")
    assert ds.sizes["sample"] == 2 and ds.sizes["candidate"] == 9
    assert ds["depth"].attrs["units"] == "m" and ds["goto"].attrs["units"] == "pixel"
    assert "T_world_cam" in ds["pose"].attrs["frame"]
    assert ds.attrs["camera"]["model"] == "pinhole"
    g = zarr.open_group(str(shard), mode="r")
    # a miss stays 0 (no fill-value masking): the values are the stored ones
    np.testing.assert_array_equal(ds["depth"].values, g["depth"][...])


def _chunk_files(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file() and p.name != "zarr.json"
    }


def test_attributes_change_no_byte_of_any_array(tmp_path, rng):
    arrays = {
        "rgb": rng.integers(0, 255, (3, 8, 6, 3), dtype=np.uint8),
        "depth": rng.random((3, 8, 6), dtype=np.float32),
        "pose": np.stack([np.eye(4)] * 3),
        "scene_id": np.zeros(3, np.int32),
        "intrinsics": np.eye(3),
    }
    write_shard(tmp_path / "a", 0, arrays, {"samples": 3}, group_attrs(parse_manifest({})))
    # the same arrays as the writer before attributes stored them (no names, no attributes)
    from datafactory.io.shard import _chunks, _sharding

    plain = zarr.open_group(str(tmp_path / "b" / "shard-00000.zarr"), mode="w", zarr_format=3)
    for name, a in sorted(arrays.items()):
        c = _chunks(a)
        plain.create_array(name, data=a, chunks=c, shards=_sharding(a, c))
    got, want = (
        _chunk_files(tmp_path / "a" / "shard-00000.zarr"),
        _chunk_files(tmp_path / "b" / "shard-00000.zarr"),
    )
    assert got == want and len(got) >= 4  # scene_id, all zeros, is the fill value: no chunk


def test_an_array_the_table_does_not_describe_is_refused(tmp_path):
    with pytest.raises(ShardError, match=r"'mystery'.*io/schema\.py"):
        write_shard(tmp_path, 0, {"mystery": np.zeros(2)}, {"samples": 2})
    assert not (tmp_path / "shard-00000.manifest.json").exists()
