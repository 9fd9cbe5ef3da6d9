"""Weights, the non-exposing fallback, the 2D mode, an analytic occluder scene, the smoke run."""

from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh
from conftest import box_room, cam_pose, mesh_part, one_material, paint_overlay

from datafactory.camera import Intrinsics, Pose
from datafactory.labels import LabelConfig, label_sample
from datafactory.labels.capture import label_capture
from datafactory.labels.weighting import deepest_pixel, goto_lookat, weights
from datafactory.manifest import LabelsSection, Manifest, load_manifest
from datafactory.render.base import PAINT_RGB
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.mesh import Pattern, SceneMesh
from datafactory.stages.backproject import backproject_depth
from datafactory.stages.candidates import candidate_pixels, candidate_poses
from datafactory.stages.capture import capture
from datafactory.stages.count import count_unseen


def test_weights_are_squared_shares():
    np.testing.assert_allclose(weights(np.array([1, 2, 0, 3])), [1 / 14, 4 / 14, 0, 9 / 14])
    np.testing.assert_array_equal(weights(np.zeros(9, np.int32)), np.zeros(9))
    assert weights(np.array([5, 5])).sum() == pytest.approx(1.0)


def test_goto_and_lookat_by_hand():
    counts = np.array([1, 2, 0, 3])
    pixels = np.array([[10, 10], [30, 10], [10, 30], [30, 30]], np.float32)
    centroids = np.array([[0, 0], [14, 7], [np.nan, np.nan], [28, 0]], np.float32)
    # 3 of 100 pixels = 3% >= 1.5%: exposing. w = (1, 4, 0, 9) / 14
    goto, lookat, non_exp = goto_lookat(
        counts, centroids, pixels, np.ones((10, 10), np.float32), (10, 10), 0.015
    )
    assert not non_exp
    np.testing.assert_allclose(
        goto, [(10 + 4 * 30 + 9 * 30) / 14, (10 + 4 * 10 + 9 * 30) / 14], rtol=1e-6
    )
    np.testing.assert_allclose(lookat, [(4 * 14 + 9 * 28) / 14, 4 * 7 / 14], rtol=1e-6)
    assert goto.dtype == lookat.dtype == np.float32


def test_non_exposing_falls_back_to_the_deepest_pixel():
    depth = np.full((100, 100), 2.0, np.float32)
    depth[7, 3] = 9.0
    counts = np.array([149, 0, 10, 0])  # best is 1.49% < 1.5%
    pixels = np.zeros((4, 2), np.float32)
    goto, lookat, non_exp = goto_lookat(
        counts, np.zeros((4, 2), np.float32), pixels, depth, (100, 100), 0.015
    )
    assert non_exp
    np.testing.assert_array_equal(goto, [3, 7])  # (x, y)
    np.testing.assert_array_equal(lookat, [3, 7])
    # exactly at the fraction exposes
    assert not goto_lookat(
        np.array([150, 0, 0, 0]), np.zeros((4, 2)), pixels, depth, (100, 100), 0.015
    )[2]
    # no hit is open space, deeper than any hit
    depth[50, 60] = 0.0
    np.testing.assert_array_equal(deepest_pixel(depth), [60, 50])


def test_facing_a_wall_is_non_exposing(tiny_intr: Intrinsics):
    r = RaycastRenderer(box_room((6.0, 4.0, 3.0)))
    pose = cam_pose([5.4, 2.0, 1.5])  # 0.6 m from the x = 6 wall, looking at it
    f = r.render(tiny_intr, pose)
    s = label_sample(r, tiny_intr, f.depth_m, pose, LabelConfig.of(Manifest()), reference=True)
    assert (
        not s.candidate_valid.any()
        and (s.unseen_count == 0).all()
        and np.isnan(s.unseen_centroid).all()
    )
    assert s.non_exposing
    np.testing.assert_array_equal(s.goto, deepest_pixel(f.depth_m))
    np.testing.assert_array_equal(s.lookat, s.goto)
    assert s.goto[0] in (0, tiny_intr.width - 1) and s.goto[1] in (
        0,
        tiny_intr.height - 1,
    )  # a corner


def _stub_scene() -> SceneMesh:
    """An 8 x 6 x 3 m room; a floor-to-ceiling wall stub at x = 3.4..3.6 from the
    left wall (y = 6) to y = 3.3, just left of the view of a camera at (1, 3, 1.5)
    looking along +x (image left is world +y)."""
    stub = trimesh.creation.box(bounds=[[3.4, 3.3, -0.1], [3.6, 6.1, 3.1]])
    mat = one_material((200, 200, 90), (150, 150, 60), Pattern.CHECKER)
    return SceneMesh.merge(
        [box_room((8.0, 6.0, 3.0)), mesh_part(stub, material=mat)], "stub", "procedural"
    )


def test_moving_sideways_reveals_the_wall_behind_the_stub(paper_intr: Intrinsics):
    r = RaycastRenderer(_stub_scene())
    intr, pose = paper_intr, cam_pose([1.0, 3.0, 1.5])
    f = r.render(intr, pose)
    s = label_sample(r, intr, f.depth_m, pose, LabelConfig.of(Manifest()), reference=True)
    assert s.candidate_valid.all() and not s.non_exposing
    left, right = s.unseen_count[3], s.unseen_count[5]  # middle row
    assert right > 10 * left
    # The Goto pixel falls on the right, the side that reveals more; by symmetry it stays
    # on the middle row. The Lookat pixel looks back at what is revealed: behind the stub.
    assert s.goto[0] > intr.cx + 40 and abs(s.goto[1] - intr.cy) < 2
    assert s.lookat[0] < intr.cx

    # Analytic: back-wall points (x = 8) whose line of sight from the capture centre
    # crosses the stub's front plane x = 3.4 at y >= 3.3 were hidden; the right candidate
    # sees them and counts them unseen, the left one sees none.
    _, ov = paint_overlay(r, f.depth_m, intr, pose)
    cands = candidate_poses(pose, intr, candidate_pixels(intr, 3, 3), 1.0)
    for k, expect_revealed in ((5, True), (3, False)):
        cp = Pose(cands[k])
        g = r.render(intr, cp, ov)
        pts = backproject_depth(g.depth_m, intr, cp).points
        y_cross = 3.0 + (pts[..., 1] - 3.0) * (3.4 - 1.0) / (8.0 - 1.0)
        revealed = (np.abs(pts[..., 0] - 8.0) < 1e-3) & (y_cross >= 3.3)
        unseen = count_unseen(g.rgb, g.depth_m > 0, PAINT_RGB, 65.0).mask
        if expect_revealed:
            assert revealed.sum() > 1000
            assert (revealed & unseen).sum() >= 0.98 * revealed.sum()
        else:
            assert revealed.sum() == 0


def test_2d_mode_labels_lie_on_the_centre_row(tiny_intr: Intrinsics):
    r = RaycastRenderer(_stub_scene())
    pose = cam_pose([1.0, 3.0, 1.5])
    f = r.render(tiny_intr, pose)
    s = label_sample(
        r,
        tiny_intr,
        f.depth_m,
        pose,
        LabelConfig.of(Manifest(labels=LabelsSection(mode="2d", kx=3, ky=3))),
        reference=True,
    )
    assert s.unseen_count.shape == (3,) and not s.non_exposing
    assert s.goto[1] == pytest.approx(tiny_intr.cy) and s.goto[0] > tiny_intr.cx


def test_label_capture_arrays_and_stats(tiny_intr: Intrinsics):
    r = RaycastRenderer(_stub_scene())
    poses = np.stack(
        [
            cam_pose([1.0, 3.0, 1.5]).T_world_cam,
            cam_pose([7.4, 3.0, 1.5]).T_world_cam,
            cam_pose([2.0, 1.0, 1.2], yaw=0.5).T_world_cam,
        ]
    )
    cap = capture(r, tiny_intr, poses)
    man = Manifest(labels=LabelsSection(store_candidate_rgb=True))
    calls = []
    arrays, stats = label_capture(r, tiny_intr, cap, LabelConfig.of(man), progress=calls.append)
    assert calls == [1, 1, 1]
    shapes = {k: (v.shape, v.dtype.str) for k, v in arrays.items()}
    assert shapes == {
        "goto": ((3, 2), "<f4"),
        "lookat": ((3, 2), "<f4"),
        "unseen_count": ((3, 9), "<i4"),
        "unseen_centroid": ((3, 9, 2), "<f4"),
        "candidate_valid": ((3, 9), "|b1"),
        "non_exposing": ((3,), "|b1"),
        "blocked": ((3,), "|b1"),
        "candidate_pixels": ((9, 2), "<f4"),
        "candidate_rgb": ((3, 9, 48, 64, 3), "|u1"),
    }
    assert not arrays["candidate_valid"][1].any()  # facing the far wall from 0.6 m
    assert arrays["blocked"][1] and not arrays["blocked"][0]  # ... so blocked, and non-exposing
    np.testing.assert_array_equal(arrays["blocked"], ~arrays["candidate_valid"].any(axis=1))
    assert arrays["non_exposing"][arrays["blocked"]].all()
    assert stats["blocked_rate"] == pytest.approx(float(arrays["blocked"].mean()))
    np.testing.assert_array_equal(
        np.isnan(arrays["unseen_centroid"][..., 0]), arrays["unseen_count"] == 0
    )
    assert (arrays["unseen_count"][~arrays["candidate_valid"]] == 0).all()
    assert (arrays["candidate_rgb"][1] == 0).all() and arrays["candidate_rgb"][0].any()
    assert stats["non_exposing_rate"] == pytest.approx(1 / 3)
    for key in (
        "mean_kept_triangles",
        "mean_culled_triangles",
        "mean_splat_points",
        "goto_std_x_px",
        "goto_std_y_px",
        "goto_far_from_centre_fraction",
    ):
        assert isinstance(stats[key], float)
    assert stats["goto_std_x_px"] == pytest.approx(float(arrays["goto"][:, 0].std()))
    # no candidate images unless asked for
    assert "candidate_rgb" not in label_capture(r, tiny_intr, cap, LabelConfig.of(Manifest()))[0]


def _smoke(shards: int, samples: int, **labels):
    man = load_manifest("manifests/smoke.toml")
    return man.model_copy(
        update={
            "run": man.run.model_copy(update={"shards": shards, "samples_per_shard": samples}),
            "labels": man.labels.model_copy(update=labels),
        }
    )


def test_labels_vary_on_the_smoke_run(tmp_path):
    import zarr

    from datafactory.progress import QuietProgress
    from datafactory.run import run_dataset

    man = _smoke(2, 4)
    run_dataset(man, tmp_path, workers=0, progress_factory=QuietProgress)
    gotos, recs = [], []
    for sid in range(2):
        rec = json.loads((tmp_path / "shards" / f"shard-{sid:05d}.manifest.json").read_text())
        g = zarr.open_group(str(tmp_path / "shards" / f"shard-{sid:05d}.zarr"), mode="r")
        goto = np.asarray(g["goto"][...])
        assert rec["counts"]["goto_std_x_px"] == pytest.approx(float(goto[:, 0].std()))
        assert 0 <= rec["counts"]["goto_far_from_centre_fraction"] <= 1
        assert np.asarray(g["unseen_count"][...]).sum() > 0
        gotos.append(goto)
        recs.append(rec)
    goto = np.concatenate(gotos)
    centre = np.array([111.5, 111.5])
    # spread over the image, not stuck at its centre
    assert goto[:, 0].std() > 10 and goto[:, 1].std() > 10
    assert np.mean(np.linalg.norm(goto - centre, axis=1) > 20) >= 0.5
    assert len({tuple(np.round(p, 1)) for p in goto}) == len(goto)
    assert max(r["counts"]["goto_std_x_px"] for r in recs) > 10


def test_label_command_relabels_captured_shards(tmp_path):
    import zarr
    from typer.testing import CliRunner

    from datafactory.cli import app
    from datafactory.progress import QuietProgress
    from datafactory.run import run_dataset

    man = _smoke(1, 3)
    man = man.model_copy(
        update={"camera": man.camera.model_copy(update={"width": 64, "height": 48})}
    )
    captured = man.model_copy(update={"labels": man.labels.model_copy(update={"enabled": False})})
    run_dataset(captured, tmp_path / "cap", workers=0, progress_factory=QuietProgress)
    assert "goto" not in zarr.open_group(str(tmp_path / "cap/shards/shard-00000.zarr"), mode="r")
    res = CliRunner().invoke(app, ["label", str(tmp_path / "cap")])
    assert res.exit_code == 0, res.output
    assert "labelled 3 samples in 1 shards" in res.output

    run_dataset(man, tmp_path / "full", workers=0, progress_factory=QuietProgress)
    a = zarr.open_group(str(tmp_path / "cap/shards/shard-00000.zarr"), mode="r")
    b = zarr.open_group(str(tmp_path / "full/shards/shard-00000.zarr"), mode="r")
    assert set(a.array_keys()) == set(b.array_keys())
    for k in b.array_keys():  # the same poses, so the same labels as a labelled run
        np.testing.assert_array_equal(a[k][...], b[k][...], err_msg=k)
    rec = json.loads((tmp_path / "cap/shards/shard-00000.manifest.json").read_text())
    assert rec["stages"] == ["capture", "label"] and "goto_std_x_px" in rec["counts"]
    from datafactory.pipeline import make_plan, shard_is_complete

    scenes = json.loads((tmp_path / "cap/dataset.json").read_text())["scenes"]
    assert shard_is_complete(make_plan(captured, tmp_path / "cap", tuple(scenes.values())), 0)

    bad = CliRunner().invoke(app, ["label", str(tmp_path / "nowhere")])
    assert bad.exit_code == 2 and "no run.json" in bad.output
