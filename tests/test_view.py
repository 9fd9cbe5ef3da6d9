"""`datafactory view`: one sample of a tiny finished run written to a rerun recording,
read back with rerun's own reader."""

from __future__ import annotations

import sys

import numpy as np
import pytest
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.io.dataset import open_dataset
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.run import run_dataset

rr = pytest.importorskip("rerun")

DATA = {
    "run": {"name": "view", "seed": 2, "shards": 1, "samples_per_shard": 2},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
    "audit": {"density_samples": 0},
}


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("view") / "out"
    run_dataset(parse_manifest(DATA), out, workers=0, progress_factory=QuietProgress)
    return out


def _invoke(*args):
    return CliRunner().invoke(app, [str(a) for a in args], env={"DISPLAY": None, "CI": "1"})


def _read(path) -> dict[str, dict[str, list]]:
    """Every entity of an .rrd and its components' values, by rerun's reader."""
    from rerun.chunk import RrdReader

    got: dict[str, dict[str, list]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        cols = got.setdefault(chunk.entity_path.lstrip("/"), {})
        for name in batch.schema.names:
            cols.setdefault(name, []).extend(batch.column(name).to_pylist())
    return got


def test_view_writes_a_recording_with_every_part_of_the_label(run_dir, tmp_path):
    from datafactory.viewer import ENTITIES

    out = tmp_path / "s1.rrd"
    res = _invoke("view", run_dir, "-s", 1, "--out", out)
    assert res.exit_code == 0, res.output
    assert str(out) in res.output and "9 candidate cameras" in res.output
    got = _read(out)
    missing = set(ENTITIES) - set(got)
    assert not missing, sorted(got)
    assert {f"world/candidates/k{k:02d}" for k in range(9)} <= set(got)

    sample = open_dataset(run_dir)[1]
    pose = sample["pose"]
    cam = got["world/camera"]
    np.testing.assert_allclose(cam["Transform3D:translation"][0][0], pose[:3, 3], atol=1e-5)
    assert cam["Pinhole:resolution"][0][0] == [64, 48]
    # a closed scene: every pixel has depth, so every pixel is a point
    assert len(got["world/depth_points"]["Points3D:positions"][0]) == 64 * 48
    assert len(got["world/paint"]["Mesh3D:triangle_indices"][0]) > 0
    for name in ("goto", "lookat"):
        arrows = got[f"world/{name}"]
        np.testing.assert_allclose(arrows["Arrows3D:origins"][0][0], pose[:3, 3], atol=1e-5)
        # the ray is as long as the depth at its pixel (a closed room: a hit, 0.1 to 20 m)
        length = np.linalg.norm(arrows["Arrows3D:vectors"][0][0])
        x, y = np.round(sample[name]).astype(int)
        assert length == pytest.approx(float(sample["depth"][y, x]), rel=1e-5)
    valid = sample["candidate_valid"]
    centres = np.array(got["world/candidates"]["Points3D:positions"][0])
    step = np.linalg.norm(centres - pose[:3, 3], axis=1)
    np.testing.assert_allclose(step, 1.0, atol=1e-5)  # [labels] step_m
    assert len(valid) == len(centres) == 9


def test_view_refuses_a_sample_out_of_range_in_one_line(run_dir, tmp_path):
    res = _invoke("view", run_dir, "-s", 5, "--out", tmp_path / "x.rrd")
    assert res.exit_code == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert lines == ["error: --sample 5: the run has samples 0..1"], res.stderr
    assert not (tmp_path / "x.rrd").exists()


def test_without_the_extra_view_names_the_install_in_one_line(run_dir, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "rerun", None)  # import rerun raises ImportError
    res = _invoke("view", run_dir, "-s", 0, "--out", tmp_path / "x.rrd")
    assert res.exit_code == 2
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "pip install 'datafactory[view]'" in lines[0], res.stderr
    assert "Traceback" not in res.output
