"""How a command moves the camera, and what counts as a collision.

Movement (the paper, "GoToNet -- Flight instructions framework"): the camera flies
``step_m`` along the Goto pixel's ray; it yaws toward the Lookat pixel's ray projected on
the horizontal plane, by the signed angle between that and the principal axis projected
the same way, clamped to half the horizontal field of view (the rotation "restricted to
the camera's FOV"). Rotation is about the world vertical only, so the pitch and roll of
the start pose are kept; in the 2D mode the start is level and the move is projected on
the horizontal plane, so the camera stays level at its start height.

Collisions (the paper, "Experimental settings"): at test time a flight ends when a move
*crosses an object's bounding box*, which is stricter than touching the mesh (the rule
the dataset was made with). A scene here is one triangle soup, so an *object* is a
connected component of its mesh (triangles sharing vertices): in a procedural scene
every box, slab and cylinder it was built from. A box that contains the start position
is an enclosure (the room of an imported single-mesh scene), not an obstacle, and is
left out for that flight. Touching the mesh is tested by a ray cast along the move. The
collision test lives in :mod:`datafactory.stages.obstacles` (the labels' ``move_rule =
"bbox"`` uses it too) and is re-exported here.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.stages.obstacles import (
    Collider,
    boxes_containing,
    object_boxes,
    segment_crosses_boxes,
)
from datafactory.types import F32, F64


@dataclass(frozen=True)
class Command:
    """What a pilot does in one step.

    goto_px : (2,) float32 pixel (x right, y down) to fly ``step_m`` toward, or None (stay).
    lookat_px : (2,) float32 pixel to yaw toward (clamped to the FOV), or None: then
        ``yaw_rad`` (radians, positive = to the left, counter-clockwise seen from above)
        is turned as given (the baseline's discrete rotations).
    blocked : the pilot saw no valid move (its pixels are then its fallback).
    depth_m : (H, W) float32, the depth the pilot read, when that is not the depth camera's
        (a ``model:`` pilot's prediction from the RGB): a blocked turn picks its side on it
        (:func:`~datafactory.flights.fly.blocked_rule`), so an RGB pilot's turns read the
        RGB alone. None: the observation's depth.
    """

    goto_px: F32 | None
    lookat_px: F32 | None
    yaw_rad: float = 0.0
    blocked: bool = False
    """The pilot found no valid move here (what a flight does then: ``[flights] blocked``)."""
    depth_m: F32 | None = None

    @staticmethod
    def pixels(goto: F32, lookat: F32) -> Command:
        return Command(np.asarray(goto, np.float32), np.asarray(lookat, np.float32))


def yaw_matrix(yaw_rad: float) -> F64:
    """(3, 3) rotation about world +z (z up) by ``yaw_rad``."""
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pixel_ray_world(pose: Pose, intr: Intrinsics, px: F32) -> F64:
    """(3,) float64 world unit ray of pixel ``px`` (x, y)."""
    ray = pixel_rays(intr, np.array([px[0]], np.float64), np.array([px[1]], np.float64))[0]
    return pose.R @ ray


def heading_yaw(direction: F64) -> float | None:
    """Yaw (radians, from world +x toward +y) of a direction projected on the horizontal
    plane; None when it is vertical."""
    if math.hypot(float(direction[0]), float(direction[1])) < 1e-9:
        return None
    return math.atan2(float(direction[1]), float(direction[0]))


def lookat_yaw(pose: Pose, intr: Intrinsics, lookat_px: F32, fov_deg: float) -> float:
    """The signed yaw (radians) from the principal axis to the Lookat ray, both projected
    on the horizontal plane, clamped to +-fov_deg / 2."""
    target = heading_yaw(pixel_ray_world(pose, intr, lookat_px))
    forward = heading_yaw(pose.R[:, 2])
    if target is None or forward is None:
        return 0.0
    delta = math.remainder(target - forward, 2 * math.pi)
    half = math.radians(fov_deg) / 2
    return max(-half, min(half, delta))


def move_direction(pose: Pose, intr: Intrinsics, goto_px: F32, level: bool) -> F64:
    """(3,) float64 unit world direction of the Goto ray; projected on the horizontal
    plane when ``level`` (the 2D mode). A vertical ray in the 2D mode gives zeros."""
    d = pixel_ray_world(pose, intr, goto_px)
    if level:
        d = np.array([d[0], d[1], 0.0])
        n = float(np.linalg.norm(d))
        return d / n if n > 1e-9 else np.zeros(3)
    return d


def next_pose(
    pose: Pose, cmd: Command, intr: Intrinsics, step_m: float, fov_deg: float, level: bool
) -> Pose:
    """The pose after ``cmd``: moved and yawed at once, both measured in the current frame."""
    T = pose.T_world_cam.copy()
    if cmd.goto_px is not None:
        T[:3, 3] = pose.t + step_m * move_direction(pose, intr, cmd.goto_px, level)
    yaw = (
        lookat_yaw(pose, intr, cmd.lookat_px, fov_deg)
        if cmd.lookat_px is not None
        else float(cmd.yaw_rad)
    )
    T[:3, :3] = yaw_matrix(yaw) @ pose.R
    return Pose(T)


# -- collisions ---------------------------------------------------------------------------
def _sweep_min_sq(depth_m: F32, intr: Intrinsics, direction_cam: F64, length_m: float) -> float:
    """The squared distance from the segment to the nearest point the depth shows ahead
    (:func:`sweep_clearance_m`), ``inf`` where it shows none."""
    d = np.asarray(depth_m, np.float64)
    hit = d > 0
    if not hit.any():
        return math.inf
    pts = pixel_rays(intr)[hit] * d[hit][:, None]  # (N, 3) camera-frame surface points
    u = np.asarray(direction_cam, np.float64)
    along = pts @ u
    ahead = along > 0
    if not ahead.any():
        return math.inf
    t = np.minimum(along[ahead], length_m)
    off = pts[ahead] - t[:, None] * u[None]
    return float(np.einsum("ij,ij->i", off, off).min())


def sweep_clearance_m(depth_m: F32, intr: Intrinsics, direction_cam: F64, length_m: float) -> float:
    """The distance from the segment of ``length_m`` along ``direction_cam`` (a unit vector
    in the camera frame) from the camera to the nearest surface point the depth image
    shows ahead of the start (positive along the move); ``inf`` where it shows none. A
    depth of 0 (no hit) is open space."""
    return math.sqrt(_sweep_min_sq(depth_m, intr, direction_cam, length_m))


def sweep_clear(
    depth_m: F32, intr: Intrinsics, direction_cam: F64, length_m: float, radius_m: float
) -> bool:
    """Whether a body of ``radius_m`` moved ``length_m`` along ``direction_cam`` (a unit
    vector in the camera frame) from the camera keeps clear of every surface point the
    depth image shows: no point ahead of the start lies within ``radius_m`` of the segment
    (:func:`sweep_clearance_m`). What the depth cannot show (behind a surface, inside a
    bounding box) it cannot clear either."""
    return _sweep_min_sq(depth_m, intr, direction_cam, length_m) >= radius_m * radius_m


def turn_toward_deeper_half(depth_m: F32, intr: Intrinsics, turn_deg: float) -> Command:
    """A blocked pilot's turn in place: ``turn_deg`` toward the half of the view (left or
    right of the principal point) whose mean depth is larger (no hit counts as 1 km; left
    on a tie); positive yaw turns left."""
    d = np.asarray(depth_m, np.float64)
    d = np.where(d > 0, d, 1000.0)
    split = int(np.clip(np.floor(intr.cx + 0.5), 1, d.shape[1] - 1))
    left, right = float(d[:, :split].mean()), float(d[:, split:].mean())
    sign = 1.0 if left >= right else -1.0
    return Command(None, None, sign * math.radians(turn_deg), blocked=True)


__all__ = [
    "Collider",
    "Command",
    "boxes_containing",
    "heading_yaw",
    "lookat_yaw",
    "move_direction",
    "next_pose",
    "object_boxes",
    "pixel_ray_world",
    "segment_crosses_boxes",
    "sweep_clearance_m",
    "turn_toward_deeper_half",
    "yaw_matrix",
]
