"""Audits on a tiny labelled run: the density table's arithmetic and the visibility audit."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import cam_pose, room_with_box

from datafactory.audits import AuditConfig
from datafactory.audits.density import PAPER_DENSITY, density_table
from datafactory.audits.visibility import visibility_sample, visibility_table
from datafactory.camera import Intrinsics, Pose
from datafactory.executor.local import LocalExecutor
from datafactory.labels.weighting import dense_label
from datafactory.manifest import parse_manifest
from datafactory.progress import QuietProgress
from datafactory.render.raycast import RaycastRenderer
from datafactory.run import run_audit, run_audits, run_dataset


def audit_density(root: Path) -> dict:
    return run_audit(root, "density", LocalExecutor(0))


def audit_visibility(root: Path) -> dict:
    return run_audit(root, "visibility", LocalExecutor(0))


TINY = {
    "run": {"name": "aud", "seed": 4, "shards": 2, "samples_per_shard": 2},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
    "audit": {"density_samples": 3},
}


@pytest.fixture(scope="module")
def made(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("audit") / "run"
    run_dataset(parse_manifest(TINY), out, workers=0, progress_factory=QuietProgress)
    return out


def test_dense_label_is_the_argmax_candidate():
    counts = np.array([5, 90, 90, 0])
    cent = np.array([[1, 1], [10, 20], [30, 40], [np.nan, np.nan]], np.float32)
    pix = np.array([[0, 0], [5, 5], [9, 9], [3, 3]], np.float32)
    depth = np.ones((10, 10), np.float32)
    g, m, ne = dense_label(counts, cent, pix, depth, (10, 10), 0.015)
    assert not ne and g.tolist() == [5, 5] and m.tolist() == [10, 20]  # first of the tie
    g, m, ne = dense_label(np.zeros(4), cent, pix, depth, (10, 10), 0.015)
    assert ne and g.tolist() == m.tolist() == [0, 0]  # deepest pixel (all equal: the first)


def test_density_audit(made: Path):
    s = audit_density(made)
    assert s["samples"] == 3 and s["dense_k"] == 9
    arr = np.load(made / "audit" / "density.npz")
    assert arr["dense_count"].shape == (3, 81)
    diag = np.hypot(64, 48)
    np.testing.assert_allclose(
        arr["goto_distance"], np.hypot(*(arr["sparse_goto"] - arr["dense_goto"]).T) / diag
    )
    keep = ~(arr["sparse_non_exposing"] | arr["dense_non_exposing"])
    assert s["samples_in_table"] == keep.sum()
    if keep.any():
        assert s["goto"]["mean"] == pytest.approx(arr["goto_distance"][keep].mean())
    # the sparse label is the stored (3x3 paint) label
    from datafactory import open_dataset

    np.testing.assert_allclose(arr["sparse_goto"], open_dataset(made).array("goto")[:3], atol=1e-4)
    assert json.loads((made / "audit" / "density.json").read_text()) == s
    table = density_table(s)
    assert f"{PAPER_DENSITY['goto'][0]} ± {PAPER_DENSITY['goto'][1]}" in table


def test_visibility_audit(made: Path):
    s = audit_visibility(made)
    arr = np.load(made / "audit" / "visibility.npz")
    assert s["samples"] == 3 and arr["iou"].shape == (3,)
    assert np.all((arr["iou"] >= 0) & (arr["iou"] <= 1))
    b, p, g = (arr[k].sum(1) for k in ("both_unseen", "paint_unseen", "geometric_unseen"))
    assert np.all(b <= np.minimum(p, g))
    assert set(s["disagreement"]) == {
        "culled_edge",
        "depth_edge",
        "frame_border",
        "grazing",
        "other",
    }
    assert "iou of unseen" in visibility_table(s)


def test_paint_and_geometry_agree_in_a_simple_room(tiny_intr: Intrinsics):
    r = RaycastRenderer(room_with_box())
    pose = cam_pose([0.8, 2.0, 1.2])
    man = parse_manifest({"camera": {"width": 64, "height": 48}, "poses": {"clearance_m": 0.2}})
    s = visibility_sample(r, tiny_intr, r.render_depth(tiny_intr, pose), pose, AuditConfig.of(man))
    iou = s["both"].sum() / (s["paint"].sum() + s["geometric"].sum() - s["both"].sum())
    # 0.78 here: the paint misses seen surface where the capture culled slanted (not
    # discontinuous) pixels and only ray-facing splats remain; that is where they disagree
    assert iou > 0.7
    dis = {c: sum(v) for c, v in s["disagree"].items()}
    assert max(dis, key=dis.get) == "culled_edge"
    gp, lp, _ = s["labels"]["paint"]
    gg, lg, _ = s["labels"]["geometric"]
    assert np.hypot(*(gp - gg)) < 3.0


def test_audits_on_a_cluster_equal_the_in_process_audits(made: Path):
    """Both audits as chunked Dask tasks (2 workers, one ray-cast thread each) write the
    same arrays and summaries as the in-process loop, rows in sample order; progress
    counts every sample once."""
    from datafactory.executor.dask import dask_executor

    local = run_audits(made, LocalExecutor(0))
    want = {k: dict(np.load(made / "audit" / f"{k}.npz")) for k in ("density", "visibility")}
    done: list[int] = []
    with dask_executor(workers=2) as executor:
        remote = run_audits(made, executor, progress=done.append)
    assert sum(done) == 2 * 3 and max(done) <= 2  # chunks of AUDIT_CHUNK samples
    assert remote == local
    for k, arrays in want.items():
        got = np.load(made / "audit" / f"{k}.npz")
        assert set(got.files) == set(arrays)
        for name, a in arrays.items():
            np.testing.assert_array_equal(got[name], a, err_msg=f"{k}.{name}")


def test_a_failing_audit_task_names_itself(made: Path, monkeypatch):
    from datafactory.errors import ShardError
    from datafactory.executor.dask import dask_executor

    with dask_executor(workers=1) as executor:
        mapper = executor.map
        with pytest.raises(ShardError, match=r"audit-density-\w+ task 1: .*no sample 99"):
            mapper(_fails_on_99, [(0,), (99,)], [1, 1], None, "audit-density")


def _fails_on_99(i: int) -> int:
    if i == 99:
        raise IndexError("no sample 99")
    return i


def test_audit_commands_print_their_tables(made: Path):
    from typer.testing import CliRunner

    from datafactory.cli import app

    runner = CliRunner()
    res = runner.invoke(app, ["audit", "density", str(made), "--workers", "0"])
    assert res.exit_code == 0, res.output
    assert f"{PAPER_DENSITY['goto'][0]} ± {PAPER_DENSITY['goto'][1]}" in res.output
    res = runner.invoke(app, ["audit", "visibility", str(made), "--workers", "1"])
    assert res.exit_code == 0, res.output
    assert "median IoU" in res.output and "3 samples" in res.output
    res = runner.invoke(app, ["audit", "density", str(made / "nope"), "--workers", "0"])
    assert res.exit_code == 2 and "nope" in res.output


def test_the_density_audit_labels_with_the_manifests_method(tmp_path: Path):
    """With ``method = "geometric"`` the audit's sparse label is the stored geometric label
    (not a paint one), and the summary says which method it used."""
    tiny = {**TINY, "labels": {"method": "geometric"}, "audit": {"density_samples": 2}}
    out = tmp_path / "geo"
    run_dataset(parse_manifest(tiny), out, workers=0, progress_factory=QuietProgress)
    s = json.loads((out / "audit" / "density.json").read_text())
    assert s["method"] == "geometric"
    from datafactory import open_dataset

    arr = np.load(out / "audit" / "density.npz")
    np.testing.assert_array_equal(arr["sparse_goto"], open_dataset(out).array("goto")[:2])


@pytest.mark.parametrize("method", ["paint", "geometric"])
@pytest.mark.parametrize("backend", ["raycast", "raster"])
def test_the_sparse_label_from_the_dense_candidates_is_the_3x3_labelling(method, backend):
    """The density audit takes the 3x3 label from the 9x9 candidates it shares with it (bit
    for bit the same pixels): equal to labelling the 3x3 grid on its own."""
    from datafactory.audits.density import density_sample, sparse_within_dense, with_grid
    from datafactory.labels import label_sample
    from datafactory.render import make_renderer
    from datafactory.scenes.procedural import ProceduralConfig, generate_scene
    from datafactory.stages.capture import capture
    from datafactory.stages.poses import sample_poses

    man = parse_manifest({"labels": {"method": method}})
    rng = np.random.default_rng(np.random.SeedSequence(31))
    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    r = make_renderer(backend, scene, threads=1)
    intr = Intrinsics.from_fov(64, 48, 90.0)
    cap = capture(r, intr, sample_poses(r, scene.bounds, man.poses, 4, rng).poses)
    cfg = AuditConfig.of(man)
    assert sparse_within_dense(intr, cfg.audit.dense_k) is not None  # the default 9x9 shares them
    exposing = 0
    for i in range(len(cap.pose)):
        row = density_sample(r, intr, cap.depth_m[i], Pose(cap.pose[i]), cfg)
        alone = label_sample(r, intr, cap.depth_m[i], cap.pose[i], with_grid(cfg.labels, 3))
        np.testing.assert_array_equal(row["sparse_goto"], alone.goto)
        np.testing.assert_array_equal(row["sparse_lookat"], alone.lookat)
        assert bool(row["sparse_non_exposing"]) == alone.non_exposing
        exposing += int(not alone.non_exposing)
    assert exposing >= 1  # a weighted label was compared, not only fallbacks
