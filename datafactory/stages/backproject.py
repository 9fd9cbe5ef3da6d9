"""Collision points (`datafactory backproject`): every pixel's world point, unit ray times depth."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose, backproject
from datafactory.types import F32, F64, Bool


@dataclass(frozen=True)
class BackProjection:
    """points : (H, W, 3) float64 world coordinates, metres (the camera centre where not valid);
    valid : (H, W) bool, the pixel ray hit geometry (depth > 0 and finite)."""

    points: F64
    valid: Bool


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
    points = backproject(np.where(valid, depth, 0.0).astype(np.float32), intr, pose)
    return BackProjection(points, valid)
