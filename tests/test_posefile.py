"""``[poses] file``: a run labels the poses a file gives (DAgger's states), in the
documented order, refuses a file of other scenes, and its hash follows the file."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import numpy as np
import pytest
import zarr

from datafactory.camera import rotation_from_ypr
from datafactory.errors import ManifestError
from datafactory.io.atomic import write_npz
from datafactory.manifest import load_manifest, parse_manifest
from datafactory.pipeline import spawn_keys
from datafactory.posefile import PoseFile, read_pose_file, scenes_key
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset

RUN = """
[run]
name = "posefile"
seed = 21
shards = 4
samples_per_shard = 3

[scenes]
count = 2

[scenes.procedural]
rooms_x = 1
rooms_y = 2

[camera]
width = 32
height = 24

[labels]
enabled = false

[audit]
density_samples = 0
"""


def _poses(n: int, x0: float) -> np.ndarray:
    """n poses 0.25 m apart along x from (x0, 1.5, 1.2), each yawed a little more."""
    out = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        out[i, :3, :3] = rotation_from_ypr(0.3 * i, 0.05, 0.0)
        out[i, :3, 3] = (x0 + 0.25 * i, 1.5, 1.2)
    return out


def _file(tmp_path: Path, seed: int = 21, name: str = "poses.npz") -> tuple[Path, PoseFile]:
    man = parse_manifest(
        {"run": {"seed": seed}, "scenes": {"count": 2, "procedural": {"rooms_x": 1, "rooms_y": 2}}}
    )
    # scene 0 gets 5 poses, scene 1 gets 2, interleaved in the file
    a, b = _poses(5, 1.0), _poses(2, 1.1)
    pose = np.concatenate([a[:2], b[:1], a[2:], b[1:]])
    sid = np.array([0, 0, 1, 0, 0, 0, 1])
    pf = PoseFile(pose, sid, scenes_key(man.run.seed, man.scenes.model_dump(mode="json")), {"t": 1})
    path = tmp_path / name
    write_npz(path, pf.arrays())
    return path, pf


def _manifest(tmp_path: Path, extra: str = "") -> Path:
    p = tmp_path / "run.toml"
    p.write_text(RUN + '\n[poses]\nfile = "poses.npz"\n' + extra)
    return p


def test_a_run_takes_each_scenes_poses_in_file_order_and_wraps(tmp_path):
    path, pf = _file(tmp_path)
    man = load_manifest(_manifest(tmp_path))
    assert man.poses.file == str(path.resolve()) and man.poses.file_sha256 is not None
    run_dataset(man, tmp_path / "out", workers=0, progress_factory=QuietProgress)
    got = {}
    for sid in range(4):  # shard i shows scene i % 2
        g = zarr.open_group(str(tmp_path / "out" / "shards" / f"shard-{sid:05d}.zarr"), mode="r")
        got[sid] = np.asarray(g["pose"][:])
    a = pf.pose[pf.scene_id == 0]
    b = pf.pose[pf.scene_id == 1]
    np.testing.assert_array_equal(got[0], a[[0, 1, 2]])
    np.testing.assert_array_equal(got[2], a[[3, 4, 0]])  # the scene's poses run out: wrap
    np.testing.assert_array_equal(got[1], b[[0, 1, 0]])
    np.testing.assert_array_equal(got[3], b[[1, 0, 1]])
    rec = json.loads((tmp_path / "out" / "shards" / "shard-00000.manifest.json").read_text())
    assert "poses" not in rec["seed"]["spawn_keys"]  # nothing was drawn


def test_the_hash_follows_the_file_and_a_pin_must_match(tmp_path):
    _file(tmp_path)
    plain = parse_manifest(tomllib.loads(RUN))
    man = load_manifest(_manifest(tmp_path))
    assert man.hash() != plain.hash()
    _, pf = _file(tmp_path)
    write_npz(tmp_path / "poses.npz", {**pf.arrays(), "source": np.array('{"t": 2}')})
    again = load_manifest(_manifest(tmp_path))
    assert again.hash() != man.hash()  # another file, another dataset
    pinned = _manifest(tmp_path, f'file_sha256 = "{man.poses.file_sha256}"\n')
    with pytest.raises(ManifestError, match="the file changed"):
        load_manifest(pinned)
    assert set(spawn_keys(man, 0, 0)) == {"scene"}


def test_a_file_of_other_scenes_is_refused(tmp_path):
    _file(tmp_path, seed=22)
    with pytest.raises(ManifestError, match="other scenes than this manifest's"):
        load_manifest(_manifest(tmp_path))


@pytest.mark.parametrize(
    "arrays, match",
    [
        ({"pose": np.eye(4)[None]}, "no scene_id, scenes_key"),
        (
            {
                "pose": np.eye(4)[None] * 2,
                "scene_id": np.zeros(1, int),
                "scenes_key": np.array("k"),
            },
            "pose 0 is not a rigid transform",
        ),
        (
            {
                "pose": np.full((1, 4, 4), np.nan),
                "scene_id": np.zeros(1, int),
                "scenes_key": np.array("k"),
            },
            "pose 0 is not finite",
        ),
        (
            {"pose": np.eye(4)[None], "scene_id": np.zeros(2, int), "scenes_key": np.array("k")},
            r"'scene_id' must be \(1,\) integers",
        ),
    ],
)
def test_a_bad_poses_file_gets_one_line(tmp_path, arrays, match):
    write_npz(tmp_path / "bad.npz", arrays)
    with pytest.raises(ManifestError, match=match):
        read_pose_file(tmp_path / "bad.npz")


def test_a_missing_file_and_a_scene_without_poses(tmp_path):
    with pytest.raises(ManifestError, match="no such file"):
        load_manifest(_manifest(tmp_path))
    man0 = parse_manifest(tomllib.loads(RUN))
    pf = PoseFile(
        _poses(2, 1.0),
        np.zeros(2, np.int64),
        scenes_key(21, man0.scenes.model_dump(mode="json")),
        {},
    )
    write_npz(tmp_path / "poses.npz", pf.arrays())
    man = load_manifest(_manifest(tmp_path))
    with pytest.raises(ManifestError, match=r"no pose in scene\(s\) 1, which shards show"):
        run_dataset(man, tmp_path / "out", workers=0, progress_factory=QuietProgress)


def test_the_dagger_manifests_name_the_flights_scenes():
    """manifests/dagger-data.toml labels the poses manifests/dagger-fly.toml flies: the same
    scenes key, every scene shown, and the training configs read both runs."""
    root = Path(__file__).resolve().parents[1] / "manifests"
    fly = load_manifest(root / "dagger-fly.toml")
    data = load_manifest(root / "dagger-data.toml", check_files=False)
    key = scenes_key
    assert key(fly.run.seed, fly.scenes.model_dump(mode="json")) == key(
        data.run.seed, data.scenes.model_dump(mode="json")
    )
    assert data.poses.file == str((root.parent / "out" / "dagger-poses.npz").resolve())
    assert {i % data.scenes.count for i in range(data.run.shards)} == set(range(50))
    for name in ("dagger-depth", "dagger-pixel"):
        t = load_manifest(root / f"{name}.toml", check_files=False).train
        assert t.extra_runs == ["../out/dagger-data"]


def test_sample_shows_the_poses_a_shard_takes_from_the_file(tmp_path):
    from typer.testing import CliRunner

    from datafactory.cli import app

    _, pf = _file(tmp_path)
    res = CliRunner().invoke(app, ["sample", str(_manifest(tmp_path)), "--shard", "2"])
    assert res.exit_code == 0, res.output
    rec = json.loads(res.output)
    a = pf.pose[pf.scene_id == 0]
    np.testing.assert_array_equal(np.array(rec["T_world_cam"]), a[[3, 4, 0]])
    assert rec["rejected"] == {"clearance": 0, "outside_or_inside_solid": 0}
