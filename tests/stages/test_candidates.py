"""Candidate pixels, poses one step along their rays, and the collision check."""

from __future__ import annotations

import numpy as np
from conftest import cam_pose

from datafactory.camera import Intrinsics, project
from datafactory.manifest import LabelsSection
from datafactory.stages.candidates import candidate_pixels, candidate_poses, candidate_valid


def test_pixels_are_cell_centres_in_row_major_order(paper_intr: Intrinsics):
    px = candidate_pixels(paper_intr, 3, 3)
    assert px.shape == (9, 2) and px.dtype == np.float32
    c = (np.arange(3) + 0.5) * 224 / 3 - 0.5  # 36.83, 111.5, 186.17
    np.testing.assert_allclose(px[:3, 0], c, rtol=1e-6)  # first row: x left to right
    np.testing.assert_allclose(px[::3, 1], c, rtol=1e-6)  # then rows top to bottom
    np.testing.assert_allclose(px[4], [paper_intr.cx, paper_intr.cy])  # the centre cell's centre


def test_2d_mode_is_one_row_on_the_horizontal_centre_line(tiny_intr: Intrinsics):
    cfg = LabelsSection(mode="2d", kx=5, ky=3)
    assert cfg.grid == (5, 1)
    px = candidate_pixels(tiny_intr, *cfg.grid)
    assert px.shape == (5, 2)
    np.testing.assert_allclose(px[:, 1], tiny_intr.cy)
    np.testing.assert_allclose(np.diff(px[:, 0]), tiny_intr.width / 5, rtol=1e-6)
    assert LabelsSection(kx=3, ky=3).grid == (3, 3)


def test_poses_step_along_the_pixel_ray_keeping_orientation(tiny_intr: Intrinsics):
    pose = cam_pose([1.0, 2.0, 1.5], yaw=0.7, pitch=0.2, roll=-0.1)
    px = candidate_pixels(tiny_intr, 3, 3)
    poses = candidate_poses(pose, tiny_intr, px, 1.3)
    assert poses.shape == (9, 4, 4)
    np.testing.assert_allclose(poses[:, :3, :3], np.broadcast_to(pose.R, (9, 3, 3)))
    np.testing.assert_allclose(np.linalg.norm(poses[:, :3, 3] - pose.t, axis=1), 1.3)
    # the new optical centre projects back onto its candidate pixel, 1.3 m away
    uv, dist = project(poses[:, :3, 3], tiny_intr, pose)
    np.testing.assert_allclose(uv, px, atol=1e-4)
    np.testing.assert_allclose(dist, 1.3)


def test_valid_needs_step_plus_clearance_and_counts_misses_as_open(tiny_intr: Intrinsics):
    px = np.array([[0.4, 0.0], [10.5, 5.0], [20.0, 30.6], [63.0, 47.0]], np.float32)
    depth = np.full(tiny_intr.shape, 5.0, np.float32)
    depth[0, 0] = 1.29  # < 1.0 + 0.3: collides
    depth[5, 11] = 1.30  # rounded half up: (10.5, 5) -> column 11, exactly enough
    depth[31, 20] = 0.0  # no hit: open space
    depth[47, 63] = 0.5
    valid = candidate_valid(depth, px, 1.0, 0.3)
    assert valid.tolist() == [False, True, True, False]
