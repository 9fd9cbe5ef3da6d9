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
left out for that flight. Touching the mesh is tested by a ray cast along the move.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.render.base import Renderer
from datafactory.types import F32, F64, Bool


@dataclass(frozen=True)
class Command:
    """What a pilot does in one step.

    goto_px : (2,) float32 pixel (x right, y down) to fly ``step_m`` toward, or None (stay).
    lookat_px : (2,) float32 pixel to yaw toward (clamped to the FOV), or None: then
        ``yaw_rad`` (radians, positive = to the left, counter-clockwise seen from above)
        is turned as given (the baseline's discrete rotations).
    blocked : the pilot saw no valid move (its pixels are then its fallback).
    """

    goto_px: F32 | None
    lookat_px: F32 | None
    yaw_rad: float = 0.0
    blocked: bool = False
    """The pilot found no valid move here (what a flight does then: ``[flights] blocked``)."""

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
def object_boxes(vertices: F64, faces: np.ndarray) -> F64:
    """(B, 2, 3) float64 axis-aligned bounding boxes (min, max corners, metres) of the
    connected components of a mesh: triangles that share a vertex index belong together.

    Vertices are not welded by position: a procedural scene keeps each box, slab and
    cylinder it was built from as its own vertices, so walls that touch stay separate
    objects (welded, a room's walls would be one box the size of the room). An imported
    mesh is welded by its loader.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    n = len(v)
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
    k, label = connected_components(graph, directed=False)
    used = np.zeros(n, bool)
    used[f.ravel()] = True
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    np.minimum.at(lo, label[used], v[used])
    np.maximum.at(hi, label[used], v[used])
    keep = np.isfinite(lo).all(axis=1)
    return np.stack([lo[keep], hi[keep]], axis=1)


def boxes_containing(boxes: F64, point: F64) -> Bool:
    """(B,) bool: the boxes (B, 2, 3) that contain ``point`` (3,) (closed)."""
    p = np.asarray(point, np.float64)
    return np.all((boxes[:, 0] <= p) & (p <= boxes[:, 1]), axis=1)


def segment_crosses_boxes(p0: F64, p1: F64, boxes: F64) -> Bool:
    """(B,) bool: the segment p0 -> p1 meets the closed box (slab test)."""
    p0 = np.asarray(p0, np.float64)
    d = np.asarray(p1, np.float64) - p0
    lo, hi = boxes[:, 0] - p0, boxes[:, 1] - p0  # (B, 3), relative to p0
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = lo / d, hi / d
    moving = d != 0
    t_near = np.where(moving, np.minimum(ta, tb), np.where((lo <= 0) & (hi >= 0), -np.inf, np.inf))
    t_far = np.where(moving, np.maximum(ta, tb), np.where((lo <= 0) & (hi >= 0), np.inf, -np.inf))
    enter, leave = t_near.max(axis=1), t_far.min(axis=1)
    return (enter <= leave) & (leave >= 0.0) & (enter <= 1.0)


@dataclass(frozen=True)
class Collider:
    """The collision test of one flight.

    boxes : (B, 2, 3) float64 obstacle boxes (enclosures of the start left out, margin
    added); rule : ``"bbox"`` or ``"contact"`` (which one ends a flight).
    """

    renderer: Renderer
    boxes: F64
    rule: str

    @staticmethod
    def for_start(
        renderer: Renderer, boxes: F64, start: F64, rule: str, margin_m: float
    ) -> Collider:
        keep = boxes[~boxes_containing(boxes, start)].copy()
        keep[:, 0] -= margin_m
        keep[:, 1] += margin_m
        return Collider(renderer, keep, rule)

    def check(self, p0: F64, p1: F64) -> tuple[bool, bool]:
        """(the move crosses an obstacle's bounding box, the move touches the mesh)."""
        bbox = bool(segment_crosses_boxes(p0, p1, self.boxes).any()) if len(self.boxes) else False
        d = np.asarray(p1, np.float64) - np.asarray(p0, np.float64)
        length = float(np.linalg.norm(d))
        contact = False
        if length > 0:
            hits = self.renderer.cast(np.asarray(p0, np.float64)[None], (d / length)[None])
            contact = bool(hits.t_m[0] <= length)
        return bbox, contact

    def end_reason(self, bbox: bool, contact: bool) -> str | None:
        """Why the move ends the flight (``"bbox"`` or ``"contact"``), or None. A move
        through the mesh ends it under either rule: under ``bbox`` a wall of an enclosing
        room has no box that counts, and flying through it is never allowed."""
        if bbox and self.rule == "bbox":
            return "bbox"
        return "contact" if contact else None

    def ends_flight(self, bbox: bool, contact: bool) -> bool:
        return self.end_reason(bbox, contact) is not None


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
