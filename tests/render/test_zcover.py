"""Where paint wins without the paint's z-buffer (render/zcover.py) is the z-buffer's answer
bit for bit: ``cover(limit) == float32(draw) <= limit`` on every pixel asked."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.camera import Intrinsics, Pose, rotation_from_ypr
from datafactory.labels import LabelConfig
from datafactory.manifest import parse_manifest
from datafactory.render.base import Views, paint_wins
from datafactory.render.raster import RasterRenderer, _as_f32_f64
from datafactory.render.zbuffer import draw
from datafactory.render.zcover import cover
from datafactory.scenes.procedural import ProceduralConfig, generate_scene
from datafactory.stages.candidates import candidate_pixels, candidate_poses
from datafactory.stages.capture import capture
from datafactory.stages.paint import paint
from datafactory.stages.poses import sample_poses


def _both(verts, faces, views: Views, limit: np.ndarray, threads: int = 1):
    intr = views.intr
    args = (
        _as_f32_f64(verts),
        np.ascontiguousarray(faces, np.int64),
        _as_f32_f64(views.origins),
        np.ascontiguousarray(views.R, np.float64),
        _as_f32_f64(views.dirs),
        intr.width,
        intr.height,
        (intr.fx, intr.fy, intr.cx, intr.cy),
    )
    z, _ = draw(*args, threads)
    t = z.astype(np.float32)
    want = np.isfinite(t) & (t <= limit)  # as paint_wins reads the paint's z-buffer
    return cover(*args, limit, threads), want


@pytest.fixture(scope="module")
def painted_views():
    """A procedural scene's captures, their paint and their 3 x 3 candidate views."""
    rng = np.random.default_rng(np.random.SeedSequence(41))
    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    ras = RasterRenderer(scene, threads=1)
    intr = Intrinsics.from_fov(96, 72, 90.0)
    poses = sample_poses(ras, scene.bounds, parse_manifest({}).poses, 4, rng).poses
    cap = capture(ras, intr, poses)
    lab = LabelConfig.of(parse_manifest({})).labels
    out = []
    for i in range(len(poses)):
        pose = Pose(cap.pose[i])
        pm = paint(cap.depth_m[i], intr, pose, lab)
        cand = candidate_poses(pose, intr, candidate_pixels(intr, 3, 3), lab.step_m)
        views = Views(intr, pose.R, cand[:, :3, 3].copy())
        t = ras.cast_t_shared(views)
        out.append((pm, views, t))
    return ras, out


def test_the_cover_is_the_paint_z_buffers_answer_at_the_compositing_limit(painted_views):
    ras, views = painted_views
    some = 0
    for pm, v, t in views:
        hit = np.isfinite(t) & (t > 0)
        limit = np.where(hit, t + ras.paint_tol_m + ras.paint_tol_rel * t, -np.inf)
        got, want = _both(pm.vertices, pm.faces, v, limit.astype(np.float32))
        np.testing.assert_array_equal(got, want)
        some += int(got.sum())
        assert not got[~hit].any()  # a pixel not asked is never painted
    assert some > 0


@pytest.mark.parametrize("threads", [1, 2])
def test_the_cover_is_exact_at_any_limit(painted_views, threads):
    # limits drawn round the paint's own distances (so near ties), some never asked (-inf)
    ras, views = painted_views
    rng = np.random.default_rng(3)
    pm, v, _ = views[0]
    z, _ = draw(
        _as_f32_f64(pm.vertices),
        np.ascontiguousarray(pm.faces, np.int64),
        _as_f32_f64(v.origins),
        np.ascontiguousarray(v.R, np.float64),
        _as_f32_f64(v.dirs),
        v.intr.width,
        v.intr.height,
        (v.intr.fx, v.intr.fy, v.intr.cx, v.intr.cy),
        1,
    )
    tp = z.astype(np.float32)
    near = np.where(np.isfinite(tp), tp, np.float32(3.0))
    for scale in (0.0, 1e-7, 1e-3, 0.3):
        limit = (near * (1 + scale * rng.standard_normal(near.shape))).astype(np.float32)
        limit[rng.random(limit.shape) < 0.1] = -np.inf
        limit[rng.random(limit.shape) < 0.05] = np.inf
        got, want = _both(pm.vertices, pm.faces, v, limit, threads)
        np.testing.assert_array_equal(got, want)
    got, want = _both(pm.vertices, pm.faces, v, tp.copy(), threads)  # exact ties win
    np.testing.assert_array_equal(got, want)
    assert got.sum() == np.isfinite(tp).sum()


def test_the_cover_of_triangles_crossing_and_behind_the_camera_plane():
    verts = np.array(
        [[-50, -50, 0], [50, -50, 0], [0, 80, 0], [-1, -3, 0], [1, -3, 0], [0, -3, 2]],
        np.float64,
    )
    faces = np.array([[0, 1, 2], [3, 4, 5]], np.int64)
    intr = Intrinsics.from_fov(64, 48, 90.0)
    rot = rotation_from_ypr(0.3, -0.2, 0.0)
    views = Views(intr, rot, np.array([[0.1, 0.2, 1.5], [0.0, -2.0, 0.5]]))
    rng = np.random.default_rng(0)
    limit = (rng.random((2, intr.width * intr.height)) * 20.0).astype(np.float32)
    got, want = _both(verts, faces, views, limit)
    np.testing.assert_array_equal(got, want)
    assert 0 < got.sum() < got.size


def test_unpainted_is_the_scene_hits_where_paint_does_not_win(painted_views):
    # one pass per view: the limit taken in float32 inside the kernel, as numpy takes it
    ras, views = painted_views
    rng = np.random.default_rng(9)
    for pm, v, t in views:
        verts, faces = _as_f32_f64(pm.vertices), np.ascontiguousarray(pm.faces, np.int64)
        zbuf = np.where(np.isfinite(t), t.astype(np.float64), np.inf)
        zbuf *= 1 + 1e-7 * rng.standard_normal(zbuf.shape)  # float64 values between floats
        zbuf[:, :7] = [0.0, -1.0, np.inf, 1e-30, 3e38, 1e39, 5e-46]
        got = ras.make_overlay(pm.vertices, pm.faces).unpainted(
            v, _as_f32_f64(v.dirs), zbuf, ras.paint_tol_m, ras.paint_tol_rel, 1
        )
        with np.errstate(over="ignore"):
            t32 = zbuf.astype(np.float32)
        hit = np.isfinite(t32) & (t32 > 0)
        z, _ = draw(
            verts,
            faces,
            _as_f32_f64(v.origins),
            np.ascontiguousarray(v.R, np.float64),
            _as_f32_f64(v.dirs),
            v.intr.width,
            v.intr.height,
            (v.intr.fx, v.intr.fy, v.intr.cx, v.intr.cy),
            1,
        )
        want = hit & ~paint_wins(t32, z.astype(np.float32), ras.paint_tol_m, ras.paint_tol_rel)
        np.testing.assert_array_equal(got, want)
        assert want.any() and (hit & ~want).any()
