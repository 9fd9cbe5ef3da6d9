"""Collision points (`datafactory backproject`): every pixel's world point, unit ray times depth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.types import F32, F64, Bool


@dataclass(frozen=True)
class BackProjection:
    """points : (H, W, 3) float64 world coordinates, metres (the camera centre where not valid);
    valid : (H, W) bool, the pixel ray hit geometry (depth > 0 and finite)."""

    points: F64
    valid: Bool


def camera_rays(intr: Intrinsics) -> F64:
    """(H, W, 3) float64 unit pixel rays in the camera frame (camera.pixel_rays' cached,
    read-only table)."""
    return pixel_rays(intr)


def backproject_depth(depth_m: F32, intr: Intrinsics, pose: Pose) -> BackProjection:
    """World points of every pixel of a capture.

    Parameters
    ----------
    depth_m : (H, W) float32, metres along the pixel ray, 0 = no hit.
    intr, pose : the capture camera (``pose`` is T_world_cam).
    """
    depth = np.asarray(depth_m, dtype=np.float32)
    assert depth.shape == intr.shape, (depth.shape, intr.shape)
    valid = np.isfinite(depth) & (depth > 0)
    # camera.backproject with the rays cached: they cost more than the rest of it
    p_cam = camera_rays(intr) * np.where(valid, depth, 0.0)[..., None].astype(np.float64)
    points = p_cam @ pose.R.T + pose.t
    return BackProjection(points, valid)
