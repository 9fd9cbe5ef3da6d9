"""``datafactory poses``: the poses a pilot flew become a poses file, and a run of the
flights' scenes labels exactly those poses (DAgger's data)."""

from __future__ import annotations

import json

import numpy as np
import pytest
import zarr
from tiny_flights import tiny
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.errors import OutDirError
from datafactory.flights.driver import run_flights
from datafactory.flights.flown import flown_poses
from datafactory.flights.fly import flight_path
from datafactory.manifest import load_manifest, parse_manifest
from datafactory.posefile import read_pose_file
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("flown")
    data = tiny(count=2, max_steps=4, policies=["forward", "random"], modes=["3d"])
    man = parse_manifest(data)
    run_flights(man, tmp / "fly", workers=0)
    return tmp, man, data


def test_the_file_holds_every_flown_pose_in_order(flown):
    tmp, man, _ = flown
    pf = flown_poses(tmp / "fly", policies=["forward"])
    per = pf.source["read"]
    want = []
    for i in range(2):
        with np.load(flight_path(tmp / "fly", "3d", "forward", i)) as z:
            want.append(z["poses"])
    np.testing.assert_array_equal(pf.pose, np.concatenate(want))
    assert (pf.scene_id == 0).all()  # one scene
    assert per["3d/forward"]["flights"] == 2 and per["3d/forward"]["poses"] == len(pf.pose)
    both = flown_poses(tmp / "fly")
    assert len(both.pose) > len(pf.pose)
    with pytest.raises(OutDirError, match="no finished flight of nbv"):
        flown_poses(tmp / "fly", policies=["nbv"])


def test_a_run_of_the_flights_scenes_labels_those_poses(flown):
    tmp, _, data = flown
    res = CliRunner().invoke(
        app, ["poses", str(tmp / "fly"), "--out", str(tmp / "p.npz"), "--policy", "forward"]
    )
    assert res.exit_code == 0, res.output
    assert "3d/forward: 2 flights" in res.output
    pf = read_pose_file(tmp / "p.npz")
    n = len(pf.pose)
    toml = tmp / "dagger.toml"
    toml.write_text(
        f"""
[run]
seed = {data["run"]["seed"]}
total_samples = {n}
samples_per_shard = {n}

[scenes]
count = 1

[scenes.procedural]
rooms_x = 1
rooms_y = 2

[camera]
width = 64
height = 48

[poses]
file = "p.npz"

[labels]
method = "geometric"

[audit]
density_samples = 0
"""
    )
    res = CliRunner().invoke(app, ["validate", str(toml)])
    assert res.exit_code == 0 and f"{n} poses in 1 scenes; the shards take {n}, none twice" in (
        res.output
    ), res.output
    man = load_manifest(toml)
    run_dataset(man, tmp / "data", workers=0, progress_factory=QuietProgress)
    g = zarr.open_group(str(tmp / "data" / "shards" / "shard-00000.zarr"), mode="r")
    np.testing.assert_array_equal(np.asarray(g["pose"][:]), pf.pose)
    assert "blocked" in g and g["goto"].shape == (n, 2)
    index = json.loads((tmp / "data" / "dataset.json").read_text())
    assert index["manifest"]["poses"]["file_sha256"] == man.poses.file_sha256
    page = (tmp / "data" / "report" / "index.html").read_text()
    assert "Poses read from the poses file <code>" in page and str(tmp / "p.npz") in page
    card = (tmp / "data" / "README.md").read_text()
    assert f"read from the poses file `p.npz` (sha256 {man.poses.file_sha256[:12]}" in card


def test_a_run_of_other_scenes_refuses_the_file(flown, tmp_path):
    tmp, _, data = flown
    CliRunner().invoke(app, ["poses", str(tmp / "fly"), "--out", str(tmp_path / "p.npz")])
    toml = tmp_path / "other.toml"
    toml.write_text(
        f"[run]\nseed = {data['run']['seed'] + 1}\n[scenes]\ncount = 1\n"
        '[scenes.procedural]\nrooms_x = 1\nrooms_y = 2\n[poses]\nfile = "p.npz"\n'
    )
    res = CliRunner().invoke(app, ["validate", str(toml)])
    assert res.exit_code == 2 and "other scenes than this manifest's" in res.output
    res = CliRunner().invoke(app, ["poses", str(tmp_path), "--out", str(tmp_path / "q.npz")])
    assert res.exit_code == 2 and "fly` output" in res.output
