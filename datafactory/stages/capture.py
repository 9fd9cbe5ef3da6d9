"""RGB-D capture (`datafactory capture`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.render.base import Renderer
from datafactory.types import F32, F64, U8


@dataclass(frozen=True)
class Capture:
    """rgb : (N, H, W, 3) uint8; depth_m : (N, H, W) float32 ray depth, 0 = no hit;
    pose : (N, 4, 4) float64 T_world_cam."""

    rgb: U8
    depth_m: F32
    pose: F64


def capture(renderer: Renderer, intr: Intrinsics, poses: F64) -> Capture:
    frames = [renderer.render(intr, Pose(T)) for T in poses]
    return Capture(
        np.stack([f.rgb for f in frames]),
        np.stack([f.depth_m for f in frames]),
        np.asarray(poses, dtype=np.float64),
    )
