"""Where a flight starts and where its target is: pure functions of (manifest, flight index).

Both come from ``rng_for(run seed, Stage.FLIGHTS, index, slot)``, so they do not depend on
the policy or the worker: every policy flies from the same starts toward the same targets,
and both modes from the same positions (the 2D mode levels the start's pitch and roll).

A start is a collision-free pose of the pose sampler (``[poses]``) whose height above the
floor below it lies in ``[flights] start_height_m``. Without that rule about a quarter of
the starts of the procedural scenes lay above their 2.1 m door lintels, where a level
flight can never leave its room.
"""

from __future__ import annotations

import numpy as np

from datafactory.camera import Pose
from datafactory.config import derive
from datafactory.errors import SceneError
from datafactory.flights.scene import per_scene
from datafactory.manifest import Manifest
from datafactory.render.base import Renderer
from datafactory.scenes.mesh import SceneMesh
from datafactory.seeding import Stage, rng_for
from datafactory.stages.poses import free_space_mask, sample_poses
from datafactory.types import F64

START_SLOT, TARGET_SLOT = 0, 1
"""``sample_id`` of the flight's start pose and target."""

FLOOR_SHARE = 0.1
"""A height is a floor level when upward-facing triangles there hold at least this share of
the scene's upward-facing area (a table top or a shelf holds far less)."""
FLOOR_BIN_M = 0.05
START_ROUNDS = 64
"""Batches of 16 free poses tried for a start before the scene is declared unusable."""


def floor_levels(vertices: F64, faces: np.ndarray) -> F64:
    """(L,) float64 ascending heights (metres) of a scene's floors: the ``FLOOR_BIN_M`` bins
    of upward-facing triangles (normal z > 0.9) that hold at least :data:`FLOOR_SHARE` of
    their total area, each at its area-weighted mean height."""
    v = np.asarray(vertices, np.float64)
    tri = v[np.asarray(faces, np.int64)]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(n, axis=1)
    up = (area2 > 0) & (n[:, 2] > 0.9 * np.where(area2 > 0, area2, 1.0))
    if not up.any():
        return np.array([float(v[:, 2].min())])
    z = tri[up, :, 2].mean(axis=1)
    a = area2[up]
    bins = np.floor(z / FLOOR_BIN_M).astype(np.int64)
    ids, inv = np.unique(bins, return_inverse=True)
    area = np.bincount(inv, weights=a)
    zsum = np.bincount(inv, weights=a * z)
    keep = area >= FLOOR_SHARE * area.sum()
    return np.sort(zsum[keep] / area[keep])


def scene_floors(scene: SceneMesh) -> F64:
    """:func:`floor_levels` of ``scene``, once per scene and process."""
    return per_scene(scene, ("floors",), lambda: floor_levels(scene.vertices, scene.faces))


def height_above_floor(floors: F64, z: float) -> float:
    """Height (metres) of ``z`` above the highest floor level at or below it (above the
    lowest level when none is below)."""
    below = floors[floors <= z]
    return float(z - (below.max() if below.size else floors.min()))


def start_pose(renderer: Renderer, man: Manifest, mode: str, index: int) -> Pose:
    """Flight ``index``'s start: the first collision-free enclosed pose of the pose sampler
    (``[poses]``, from ``(seed, FLIGHTS, index, 0)``) whose height above the floor lies in
    ``[flights] start_height_m``; level in the 2D mode (the same position and yaw in both
    modes).

    Raises
    ------
    SceneError
        No such pose in :data:`START_ROUNDS` batches.
    """
    cfg = man.poses
    if mode == "2d":  # the same draws, so the same positions and yaws as in 3D
        cfg = derive(cfg, pitch_deg=(0.0, 0.0), roll_deg=(0.0, 0.0))
    lo, hi = man.flights.start_height_m
    floors = scene_floors(renderer.scene)
    rng = rng_for(man.run.seed, Stage.FLIGHTS, index, START_SLOT)
    for _ in range(START_ROUNDS):
        poses = sample_poses(renderer, renderer.scene.bounds, cfg, 16, rng).poses
        for T in poses:
            if lo <= height_above_floor(floors, float(T[2, 3])) <= hi:
                return Pose(T)
    raise SceneError(
        f"flight {index}: no free start between {lo} and {hi} m above the floor in "
        f"{START_ROUNDS * 16} poses; widen [flights] start_height_m (floors at "
        f"{', '.join(f'{z:.2f}' for z in floors)} m)"
    )


def target_point(renderer: Renderer, man: Manifest, mode: str, start: F64, index: int) -> F64:
    """(3,) float64 a random point of free space (``[poses] clearance_m`` from every
    surface, enclosed); in the 2D mode at the start's height."""
    rng = rng_for(man.run.seed, Stage.FLIGHTS, index, TARGET_SLOT)
    c = man.poses.clearance_m
    lo, hi = renderer.scene.bounds[0] + c, renderer.scene.bounds[1] - c
    tried = 0
    while tried <= man.poses.max_attempts:
        pts = lo + rng.random((64, 3)) * (hi - lo)
        if mode == "2d":
            pts[:, 2] = start[2]
        _, free = free_space_mask(renderer, pts, c)
        ok = np.flatnonzero(free)
        if ok.size:
            return pts[ok[0]]
        tried += len(pts)
    raise SceneError(
        f"flight {index}: no free target point in {tried} draws ([poses] clearance_m = {c})"
    )
