from __future__ import annotations

import math

import numpy as np

from datafactory.camera import Intrinsics, Pose, backproject, pixel_rays, project, rotation_from_ypr


def test_paper_intrinsics_span_90_degrees(paper_intr: Intrinsics):
    assert math.isclose(paper_intr.fx, 112.0) and math.isclose(paper_intr.fy, 112.0)
    assert paper_intr.cx == paper_intr.cy == 111.5
    # The outer pixel *borders* (centres +- 0.5) sit at +-45 degrees.
    edge = (paper_intr.width - 0.5 - paper_intr.cx) / paper_intr.fx
    assert math.isclose(math.degrees(math.atan(edge)), 45.0)


def test_rays_are_unit_and_opencv(tiny_intr: Intrinsics):
    r = pixel_rays(tiny_intr)
    assert r.shape == (48, 64, 3)
    assert np.allclose(np.linalg.norm(r, axis=-1), 1.0)
    assert r[0, -1, 0] > 0 and r[0, -1, 1] < 0  # top right: x right, y up is negative
    assert np.all(r[..., 2] > 0)  # z forward


def test_unproject_then_project_gives_the_pixel_grid(tiny_intr: Intrinsics, rng):
    R = rotation_from_ypr(0.3, -0.2, 0.1)
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = [1.0, 2.0, 1.5]
    pose = Pose(T)
    depth = rng.uniform(0.5, 8.0, size=tiny_intr.shape).astype(np.float32)
    pts = backproject(depth, tiny_intr, pose)
    uv, dist = project(pts, tiny_intr, pose)
    v, u = np.mgrid[0:48, 0:64]
    assert np.allclose(uv[..., 0], u, atol=1e-6) and np.allclose(uv[..., 1], v, atol=1e-6)
    assert np.allclose(dist, depth, rtol=1e-6)


def test_rotation_is_proper_and_zero_angles_look_along_x():
    R = rotation_from_ypr(0.0, 0.0, 0.0)
    assert np.allclose(R @ [0, 0, 1], [1, 0, 0])  # forward
    assert np.allclose(R @ [0, 1, 0], [0, 0, -1])  # image down is world down
    for ypr in [(1.0, 0.3, -0.2), (-2.0, -0.5, 0.4)]:
        Rm = rotation_from_ypr(*ypr)
        assert np.allclose(Rm.T @ Rm, np.eye(3)) and math.isclose(np.linalg.det(Rm), 1.0)
    # positive pitch looks up
    assert (rotation_from_ypr(0.0, 0.3, 0.0) @ [0, 0, 1])[2] > 0
