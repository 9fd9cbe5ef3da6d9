"""`datafactory verify`: a good run passes; a flipped byte, a missing array and a label that
disagrees with its counts are each caught, by shard name, with the exact complaint."""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import zarr
from tiny_runs import datafactory_cmd, quiet_env

from datafactory.io.shard import array_checksum
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset
from datafactory.verify import verify_dataset

TINY = {
    "run": {"name": "v", "seed": 5, "shards": 2, "samples_per_shard": 2},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
}


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("verify") / "run"
    run_dataset(parse_manifest(TINY), out, workers=0, progress_factory=QuietProgress)
    return out


@pytest.fixture
def run_copy(made: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "run"
    shutil.copytree(made, dst)
    return dst


def _verify_cli(out: Path) -> subprocess.CompletedProcess:
    return subprocess.run(
        datafactory_cmd("verify", str(out)),
        capture_output=True,
        text=True,
        env=quiet_env(),
        timeout=120,
    )


def _problems(out: Path) -> dict[str, list[str]]:
    return {r.name: r.problems for r in verify_dataset(out)}


def _manifest(out: Path, shard: int = 0) -> tuple[Path, dict]:
    p = out / "shards" / f"shard-{shard:05d}.manifest.json"
    return p, json.loads(p.read_text())


def test_a_good_run_verifies(made: Path):
    assert _problems(made) == {"shard-00000.zarr": [], "shard-00001.zarr": []}
    res = _verify_cli(made)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "2 of 2 shards good" in res.stdout


def test_flipped_byte_in_a_chunk(run_copy: Path):
    # rgb is sharded: one file holds every sample's chunk and, at its end, their index
    chunk = run_copy / "shards" / "shard-00000.zarr" / "rgb" / "c" / "0" / "0" / "0" / "0"
    data = bytearray(chunk.read_bytes())
    data[len(data) // 3] ^= 0xFF  # inside a sample's zstd frame
    chunk.write_bytes(bytes(data))
    got = _problems(run_copy)
    assert got["shard-00001.zarr"] == []
    # either the chunk's zstd frame no longer decodes, or it decodes to other bytes
    # (zstd frames carry no checksum) and the array's sha256 no longer matches
    [complaint] = got["shard-00000.zarr"]
    assert complaint.startswith("array 'rgb': ")
    assert ("a chunk cannot be read" in complaint) or ("checksum mismatch" in complaint), complaint
    res = _verify_cli(run_copy)
    assert res.returncode == 1
    assert res.stdout.splitlines()[:2] == ["shard-00000.zarr: BAD", f"  {complaint}"]
    assert "1 of 2 shards good" in res.stdout


def test_missing_array(run_copy: Path):
    shutil.rmtree(run_copy / "shards" / "shard-00001.zarr" / "depth")
    got = _problems(run_copy)
    assert got == {"shard-00000.zarr": [], "shard-00001.zarr": ["array 'depth' is missing"]}
    res = _verify_cli(run_copy)
    assert res.returncode == 1 and "shard-00001.zarr: BAD\n  array 'depth' is missing" in res.stdout


def test_label_that_disagrees_with_its_counts(run_copy: Path):
    zpath = run_copy / "shards" / "shard-00000.zarr"
    group = zarr.open_group(str(zpath), mode="r+")
    goto = np.asarray(group["goto"][...])
    stored = goto[1].copy()
    goto[1] = np.clip(goto[1] + np.float32(3.0), 0, [63, 47]).astype(np.float32)
    group["goto"][...] = goto
    mpath, rec = _manifest(run_copy)
    rec["arrays"]["goto"]["checksum"] = array_checksum(goto)  # only the consistency check can tell
    mpath.write_text(json.dumps(rec))
    d = float(np.hypot(*(goto[1].astype(np.float64) - stored)))
    assert _problems(run_copy) == {
        "shard-00000.zarr": [
            f"array 'goto': disagrees with the stored counts and centroids in 1 samples, first sample 1: "
            f"stored ({goto[1][0]:.3f}, {goto[1][1]:.3f}), counts give ({stored[0]:.3f}, {stored[1]:.3f}), "
            f"off by {d:.3g} px"
        ],
        "shard-00001.zarr": [],
    }
    assert _verify_cli(run_copy).returncode == 1


def test_schema_and_ranges(run_copy: Path):
    zpath = run_copy / "shards" / "shard-00001.zarr"
    group = zarr.open_group(str(zpath), mode="r+")
    pose = np.asarray(group["pose"][...])
    pose[0, :3, :3] *= 1.01
    group["pose"][...] = pose
    counts = np.asarray(group["unseen_count"][...])
    counts[1, 0] = 64 * 48 + 1
    group["unseen_count"][...] = counts
    mpath, rec = _manifest(run_copy, 1)
    for k, a in (("pose", pose), ("unseen_count", counts)):
        rec["arrays"][k]["checksum"] = array_checksum(a)
    mpath.write_text(json.dumps(rec))
    got = _problems(run_copy)["shard-00001.zarr"]
    assert any(
        p.startswith("array 'pose': rotation not orthonormal in 1 samples, first sample 0")
        for p in got
    )
    assert any(
        p.startswith("array 'unseen_count': outside [0, H*W = 3072] (1 entries, first at (1, 0))")
        for p in got
    )
