"""Candidate poses (`datafactory candidates`): K = kx x ky pixels, one step along each pixel ray."""

from __future__ import annotations

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.manifest import LabelsSection
from datafactory.types import F32, F64, Bool


def candidate_pixels(intr: Intrinsics, kx: int, ky: int) -> F32:
    """(K, 2) float32 pixel coordinates (x, y) spread uniformly: the centres of a kx x ky grid of cells.

    x_i = (i + 0.5) W / kx - 0.5 and y_j = (j + 0.5) H / ky - 0.5 (pixel centres at
    integers), so ky = 1 gives the horizontal line through the image centre, y = cy
    (the paper's 2D mode). Order is row-major: k = j * kx + i (top row first, left to right).
    """
    x = (np.arange(kx) + 0.5) * intr.width / kx - 0.5
    y = (np.arange(ky) + 0.5) * intr.height / ky - 0.5
    yy, xx = np.meshgrid(y, x, indexing="ij")
    return np.stack([xx.ravel(), yy.ravel()], axis=1).astype(np.float32)


def candidate_poses(pose: Pose, intr: Intrinsics, pixels: F32, step_m: float) -> F64:
    """(K, 4, 4) float64 T_world_cam: moved ``step_m`` metres along each pixel's unit ray
    from the optical centre, orientation unchanged."""
    px = np.asarray(pixels, dtype=np.float64)
    rays_cam = pixel_rays(intr, px[:, 0], px[:, 1])
    out = np.repeat(pose.T_world_cam[None], len(px), axis=0)
    out[:, :3, 3] = pose.t + step_m * rays_cam @ pose.R.T
    return out


def candidate_pixel_index(pixels: F32, shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(rows, cols) int arrays: each candidate pixel rounded half up, clipped to the image."""
    h, w = shape
    px = np.asarray(pixels, dtype=np.float64)
    cols = np.clip(np.floor(px[:, 0] + 0.5).astype(np.int64), 0, w - 1)
    rows = np.clip(np.floor(px[:, 1] + 0.5).astype(np.int64), 0, h - 1)
    return rows, cols


def candidate_valid(depth_m: F32, pixels: F32, step_m: float, clearance_m: float) -> Bool:
    """(K,) bool: the move is collision-free.

    A candidate collides when the capture depth at its (rounded) pixel is less than
    ``step_m + clearance_m``. Depth 0 (no hit) is open space, infinitely far: valid.
    """
    rows, cols = candidate_pixel_index(pixels, np.shape(depth_m))
    d = np.asarray(depth_m)[rows, cols]
    return (d <= 0) | (d >= step_m + clearance_m)


def plan_candidates(
    depth_m: F32, intr: Intrinsics, pose: Pose, labels: LabelsSection, clearance_m: float
) -> tuple[F32, Bool, F64]:
    """The K candidates of one capture: ``[labels]`` grid and step, ``[poses] clearance_m``.

    Returns
    -------
    pixels : (K, 2) float32 (x, y); valid : (K,) bool; poses : (K, 4, 4) float64 T_world_cam.
    """
    pixels = candidate_pixels(intr, *labels.grid)
    valid = candidate_valid(depth_m, pixels, labels.step_m, clearance_m)
    return pixels, valid, candidate_poses(pose, intr, pixels, labels.step_m)
