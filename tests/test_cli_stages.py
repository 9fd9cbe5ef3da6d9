"""The per-stage commands on one sample of a tiny finished run."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from typer.testing import CliRunner

import datafactory
from datafactory.cli import app
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset

DATA = {
    "run": {"name": "stages", "seed": 2, "shards": 1, "samples_per_shard": 2},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
    "audit": {"density_samples": 0},
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("stages") / "out"
    run_dataset(parse_manifest(DATA), out, workers=0, progress_factory=QuietProgress)
    return out


def _ok(args):
    res = CliRunner().invoke(app, [str(a) for a in args])
    assert res.exit_code == 0, res.output
    return res.output


def test_backproject_and_paint_write_meshes_a_person_can_open(run_dir, tmp_path):
    _ok(["backproject", run_dir, "-s", 1, "--out", tmp_path / "pts.ply"])
    cloud = trimesh.load(tmp_path / "pts.ply")
    assert len(cloud.vertices) == 64 * 48  # a closed scene: every pixel hits
    out = _ok(["paint", run_dir, "-s", 1, "--out", tmp_path / "paint.ply"])
    mesh = trimesh.load(tmp_path / "paint.ply", process=False)
    kept = int(out.split("triangles kept")[0].split(":")[-1])
    splats = int(out.split(" splats")[0].split(",")[-1])
    assert len(mesh.faces) == kept + 2 * splats


def test_candidates_and_count_agree_with_the_stored_labels(run_dir, tmp_path):
    out = _ok(["candidates", run_dir, "-s", 0])
    assert out.count("(") >= 9
    out = _ok(["count", run_dir, "-s", 0, "--out", tmp_path / "views"])
    assert "equal to the stored labels" in out
    assert out.count("candidate ") == 9


def test_sample_draws_the_same_poses_as_the_run(run_dir, tmp_path):
    man = tmp_path / "m.toml"
    man.write_text(
        '[run]\nname = "stages"\nseed = 2\nshards = 1\nsamples_per_shard = 2\n'
        "[scenes]\ncount = 1\n[scenes.procedural]\nrooms_x = 1\nrooms_y = 2\n"
        "[camera]\nwidth = 64\nheight = 48\n"
    )
    _ok(["sample", man, "--shard", 0, "--out", tmp_path / "poses.json"])
    rec = json.loads((tmp_path / "poses.json").read_text())
    np.testing.assert_array_equal(
        np.array(rec["T_world_cam"]), datafactory.open_dataset(run_dir).array("pose")
    )
    assert min(rec["clearance_m"]) >= 0.3


def test_a_sample_out_of_range_is_one_line_exit_2(run_dir):
    res = CliRunner().invoke(app, ["count", str(run_dir), "-s", "7"])
    assert res.exit_code == 2 and "the run has samples 0..1" in res.output
