"""Painting: triangles and culling by definition, splats, the self-view bound, no z-fighting."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import cam_pose, mesh_part, paint_overlay, room_with_box
from scipy.ndimage import binary_dilation, label

from datafactory.camera import Intrinsics, Pose, pixel_rays, project
from datafactory.manifest import LabelsSection, PosesSection
from datafactory.render.base import PAINT_RGB
from datafactory.render.raycast import RaycastRenderer
from datafactory.stages.backproject import backproject_depth
from datafactory.stages.count import count_unseen, delta_e
from datafactory.stages.paint import (
    SPLAT_MIN_COS,
    SPLAT_SHIFT,
    grid_triangles,
    paint,
    surface_normals,
    surface_normals_at,
)
from datafactory.stages.poses import sample_poses

CFG = LabelsSection()

# Self-view bound (see test_self_view_sees_only_culled_edges). Measured worst cases over
# 6 poses each in room_with_box and a 2x2 procedural scene: 0.033% of pixels at 64x48
# (1 of 3072) and 0.014% at 224x224, every unseen pixel but one within 2 px of the
# cull mask. The bound leaves ~6x headroom and sits far below the 1.5% at which a
# candidate counts as exposing.
SELF_VIEW_MAX_FRACTION = 0.002
SELF_VIEW_MAX_OUTSIDE_CULL_PX = 2
# At the exact capture pose every pixel ray passes through a mesh vertex, where the
# BVH's intersection test may miss. The image border's pixels are splats (a ray along
# the mesh's boundary edge used to miss half of them: 1.6% of a 224x224 image, 5% at
# 64x48) and splats are shifted off their diagonal, so what is left are isolated
# pixels where a ray runs through a vertex of the kept mesh. Measured worst cases over
# 6 poses each in room_with_box and a 2x2 procedural scene: 0.20% at 64x48, 0.33% at
# 224x224, none on the border. The bound leaves headroom and stays far below the 1.5%
# at which a candidate counts as exposing: the capture pose is non-exposing.
EXACT_SELF_VIEW_MAX_FRACTION = 0.005


def _plane(p0, u, v, half=50.0) -> trimesh.Trimesh:
    p0, u, v = (np.asarray(a, float) for a in (p0, u, v))
    quad = [
        p0 - half * u - half * v,
        p0 + half * u - half * v,
        p0 + half * u + half * v,
        p0 - half * u + half * v,
    ]
    return trimesh.Trimesh(quad, [[0, 2, 1], [0, 3, 2]])


def _capture(renderer, intr, pose):
    return renderer.render(intr, pose).depth_m


def test_grid_triangles_are_two_per_quad():
    tris = grid_triangles(3, 4)
    assert tris.shape == (2 * 2 * 3, 3)
    assert tris[0].tolist() == [0, 4, 1] and tris[1].tolist() == [1, 4, 5]
    # every triangle's pixels lie in one 2x2 quad
    r, c = np.divmod(tris, 4)
    assert np.all(r.max(1) - r.min(1) == 1) and np.all(c.max(1) - c.min(1) == 1)


def test_paint_matches_the_definition_on_a_real_capture(tiny_intr: Intrinsics):
    r = RaycastRenderer(room_with_box())
    pose = cam_pose([0.8, 1.6, 1.2], yaw=0.2)
    depth = _capture(r, tiny_intr, pose).copy()
    depth[10:14, 20:23] = 0.0  # a hole: no depth there
    pm = paint(depth, tiny_intr, pose, CFG)
    h, w = tiny_intr.shape
    valid = depth > 0
    # top cull_top_fraction of the gradient over valid pixels (ties can only add a few)
    assert CFG.cull_top_fraction <= pm.cull_mask.sum() / valid.sum() < CFG.cull_top_fraction + 0.01
    assert not pm.cull_mask[~valid].any()
    tris = grid_triangles(h, w)
    bad = (pm.cull_mask | ~valid).ravel()
    dropped = bad[tris].any(axis=1)
    np.testing.assert_array_equal(pm.faces[: pm.kept_triangles], tris[~dropped])
    assert pm.culled_triangles == dropped.sum() and pm.kept_triangles + pm.culled_triangles == len(
        tris
    )
    splat = np.zeros(h * w, bool)
    splat[tris[dropped].ravel()] = True
    border = np.zeros((h, w), bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    splat |= border.ravel()  # the image border's pixels are splats too
    splat &= valid.ravel()
    assert pm.splat_points == splat.sum()
    assert len(pm.faces) == pm.kept_triangles + 2 * pm.splat_points
    assert len(pm.vertices) == h * w + 4 * pm.splat_points
    # no kept triangle touches the hole, no splat sits in it
    hole = np.flatnonzero(~valid.ravel())
    assert not np.isin(pm.faces[: pm.kept_triangles], hole).any()


def test_surface_normals_at_some_pixels_are_the_full_maps_bit_for_bit(tiny_intr: Intrinsics):
    r = RaycastRenderer(room_with_box())
    pose = cam_pose([0.8, 1.6, 1.2], yaw=0.2)
    depth = _capture(r, tiny_intr, pose).copy()
    depth[10:14, 20:23] = 0.0  # a hole: NaN neighbours
    bp = backproject_depth(depth, tiny_intr, pose)
    full = surface_normals(bp.points, depth, bp.valid).reshape(-1, 3)
    every = np.arange(len(full))
    got = surface_normals_at(bp.points, depth, bp.valid, every)
    assert got.tobytes() == full.tobytes()  # NaNs included, bit for bit
    some = np.array([0, 5, tiny_intr.width - 1, len(full) - 1, 12 * tiny_intr.width + 21])
    assert surface_normals_at(bp.points, depth, bp.valid, some).tobytes() == full[some].tobytes()


def _splats_on_a_slanted_plane(tiny_intr: Intrinsics, cfg: LabelsSection):
    plane = _plane([5, 0, 0], [0, 1, 0], [0, 0, 1])
    r = RaycastRenderer(mesh_part(plane))
    pose = cam_pose([0.0, 0.0, 0.0], yaw=0.4, pitch=0.2)
    depth = _capture(r, tiny_intr, pose)
    pm = paint(depth, tiny_intr, pose, cfg)
    assert pm.splat_points > 0
    hw = tiny_intr.width * tiny_intr.height
    corners = pm.vertices[hw:].reshape(-1, 4, 3)
    centre = corners.mean(axis=1)
    # centres are back-projected pixel points (for surface splats, up to perspective)
    pts = backproject_depth(depth, tiny_intr, pose).points.reshape(-1, 3)
    idx = np.argmin(np.linalg.norm(pts[None] - centre[:, None], axis=-1), axis=1)
    if cfg.splat_orientation == "ray":  # the square sits SPLAT_SHIFT half-sizes off its point
        shift = centre - pts[idx]
        half = cfg.splat_radius_px * depth.ravel()[idx] / tiny_intr.fx
        np.testing.assert_allclose(np.linalg.norm(shift, axis=1), SPLAT_SHIFT * half, rtol=1e-6)
    ray = (pixel_rays(tiny_intr).reshape(-1, 3) @ pose.R.T)[idx]
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 3] - corners[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    return pose, depth, corners, centre, idx, ray, normal


def test_ray_splats_are_squares_on_the_point_facing_the_ray(tiny_intr: Intrinsics):
    cfg = LabelsSection(splat_orientation="ray")
    _, depth, corners, centre, idx, ray, normal = _splats_on_a_slanted_plane(tiny_intr, cfg)
    np.testing.assert_allclose(np.abs((normal * ray).sum(1)), 1.0, atol=1e-9)
    half = np.linalg.norm(corners[:, 0] - centre, axis=1) / np.sqrt(2)
    np.testing.assert_allclose(
        half, cfg.splat_radius_px * depth.ravel()[idx] / tiny_intr.fx, rtol=1e-6
    )


def test_surface_splats_lie_on_the_surface_and_keep_their_footprint(tiny_intr: Intrinsics):
    cfg = LabelsSection()
    assert cfg.splat_orientation == "surface"
    pose, _, corners, centre, idx, ray, normal = _splats_on_a_slanted_plane(tiny_intr, cfg)
    cos = np.abs(ray[:, 0])  # the plane's normal is x
    on = cos >= SPLAT_MIN_COS
    assert on.sum() > 50 and cos[on].min() < 0.2  # strongly slanted parts
    # on the plane x = 5 (to the float32 depth's precision), whatever the slant of the view ...
    np.testing.assert_allclose(corners[on][..., 0], 5.0, atol=2e-5)
    np.testing.assert_allclose(np.abs(normal[on, 0]), 1.0, atol=1e-5)
    # ... except at grazing angles, where they keep facing the ray
    if (~on).any():
        np.testing.assert_allclose(np.abs((normal[~on] * ray[~on]).sum(1)), 1.0, atol=1e-9)
    # ... and seen from the capture camera, they cover the pixels of the ray-facing square
    _, _, ray_corners, _, ray_idx, _, _ = _splats_on_a_slanted_plane(
        tiny_intr, LabelsSection(splat_orientation="ray")
    )
    assert np.array_equal(idx, ray_idx)
    uv, _ = project(corners.reshape(-1, 3), tiny_intr, pose)
    uv_ray, _ = project(ray_corners.reshape(-1, 3), tiny_intr, pose)
    np.testing.assert_allclose(uv, uv_ray, atol=1e-4)


def _self_view(renderer, intr, pose):
    depth = _capture(renderer, intr, pose)
    pm, ov = paint_overlay(renderer, depth, intr, pose, CFG)
    near_cull = binary_dilation(pm.cull_mask, iterations=2)
    exact = renderer.render(intr, pose, ov)
    u_exact = count_unseen(exact.rgb, exact.depth_m > 0, PAINT_RGB, CFG.delta_e_threshold)
    # 1 mm along the optical axis: no pixel ray runs exactly through a painted vertex any more
    nudged = renderer.render(intr, pose.translated_cam(np.array([0.0, 0.0, 1e-3])), ov)
    u = count_unseen(nudged.rgb, nudged.depth_m > 0, PAINT_RGB, CFG.delta_e_threshold)
    return u_exact, u, near_cull


@pytest.mark.parametrize("scene_kind", ["procedural", "room_with_box"])
def test_self_view_sees_only_culled_edges(scene_kind: str, tiny_intr: Intrinsics):
    if scene_kind == "procedural":
        from datafactory.scenes.procedural import ProceduralConfig, generate_scene

        scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), np.random.default_rng(5))
    else:
        scene = room_with_box()
    r = RaycastRenderer(scene)
    draws = sample_poses(r, scene.bounds, PosesSection(), 4, np.random.default_rng(0))
    border = np.zeros(tiny_intr.shape, bool)
    border[[0, -1], :] = border[:, [0, -1]] = True
    for T in draws.poses:
        u_exact, u, near_cull = _self_view(r, tiny_intr, Pose(T))
        n_px = tiny_intr.width * tiny_intr.height
        assert u.count / n_px <= SELF_VIEW_MAX_FRACTION, u.count
        assert (u.mask & ~near_cull).sum() <= SELF_VIEW_MAX_OUTSIDE_CULL_PX
        assert u_exact.count / n_px <= EXACT_SELF_VIEW_MAX_FRACTION, u_exact.count
        assert not (u_exact.mask & border).any()
        # what the exact pose misses off the border and the cull edges are specks of <= 2 px
        specks, n_specks = label(u_exact.mask & ~near_cull & ~border)
        assert n_specks == 0 or np.bincount(specks.ravel())[1:].max() <= 2


def test_self_view_bound_at_paper_resolution(paper_intr: Intrinsics):
    r = RaycastRenderer(room_with_box())
    u_exact, u, near_cull = _self_view(
        r, paper_intr, cam_pose([0.8, 1.4, 1.3], yaw=0.25, pitch=-0.1)
    )
    assert u_exact.count / (224 * 224) <= EXACT_SELF_VIEW_MAX_FRACTION
    assert u.count / (224 * 224) <= SELF_VIEW_MAX_FRACTION
    assert (u.mask & ~near_cull).sum() <= SELF_VIEW_MAX_OUTSIDE_CULL_PX


def _painted_interior(tol_m: float, tol_rel: float, tilt_rad: float):
    """Paint a plane from A, render it from B ~1 m away; the pixels of B that see the
    interior of A's painted region (2 px inside A's image, 3 px from culled pixels)."""
    intr = Intrinsics.from_fov(64, 48, 90.0)
    c, s = np.cos(tilt_rad), np.sin(tilt_rad)
    r = RaycastRenderer(
        mesh_part(_plane([5, 0, 0], [s, c, 0], [0, 0, 1])), paint_tol_m=tol_m, paint_tol_rel=tol_rel
    )
    a = cam_pose([0.0, 0.0, 0.0])
    pm, ov = paint_overlay(r, _capture(r, intr, a), intr, a, CFG)
    b = cam_pose([-0.6, 0.8, 0.0], yaw=-0.1)
    assert np.isclose(np.linalg.norm(b.t - a.t), 1.0)
    frame = r.render(intr, b, ov)
    uv, _ = project(backproject_depth(frame.depth_m, intr, b).points, intr, a)
    inside = (
        (uv[..., 0] >= 2)
        & (uv[..., 0] <= intr.width - 3)
        & (uv[..., 1] >= 2)
        & (uv[..., 1] <= intr.height - 3)
    )
    inside &= frame.depth_m > 0
    iu, iv = np.rint(uv[inside]).astype(int).T
    interior = inside.copy()
    interior[inside] = ~binary_dilation(pm.cull_mask, iterations=3)[iv, iu]
    assert interior.sum() > 1000
    return frame, interior


@pytest.mark.parametrize("tilt_rad", [0.0, 1.0])
def test_paint_does_not_z_fight_with_its_surface(tilt_rad: float):
    frame, interior = _painted_interior(CFG.paint_tolerance_m, CFG.paint_tolerance_rel, tilt_rad)
    assert frame.painted[interior].all()
    assert np.all(delta_e(frame.rgb[interior], PAINT_RGB) < CFG.delta_e_threshold)


@pytest.mark.filterwarnings("ignore:invalid value encountered in multiply")
def test_without_tolerance_paint_z_fights():
    # The control: the same scene with no depth tolerance loses paint to its own surface.
    frame, interior = _painted_interior(0.0, 0.0, 1.0)
    assert frame.painted[interior].mean() < 0.9
