"""Collision-free camera poses in the free space of a scene (`datafactory sample`)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from datafactory.camera import rotation_from_ypr
from datafactory.errors import SceneError
from datafactory.manifest import PosesSection
from datafactory.render.base import Renderer
from datafactory.types import F64


def sphere_directions(n: int = 32) -> F64:
    """(n, 3) float64 near-uniform unit vectors (Fibonacci sphere), deterministic."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    r = np.sqrt(1.0 - z * z)
    phi = math.pi * (3.0 - math.sqrt(5.0)) * i
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


@dataclass(frozen=True)
class PoseDraws:
    """poses : (N, 4, 4) float64 T_world_cam; rejection counts by reason."""

    poses: F64
    rejected_clearance: int
    rejected_outside: int

    @property
    def rejected(self) -> dict[str, int]:
        return {
            "clearance": self.rejected_clearance,
            "outside_or_inside_solid": self.rejected_outside,
        }


def body_clear(renderer: Renderer, points: F64, radius_m: float) -> np.ndarray:
    """(N,) bool: a sphere body of ``radius_m`` centred at each point (N, 3) touches no
    surface (the distance to the mesh is at least the radius). The pose sampler keeps
    poses this clear of ``[poses] free_m``; a pybullet flight's start passes it with
    ``[flights] drone_radius_m``."""
    return renderer.distance(np.asarray(points, dtype=np.float64)) >= radius_m


def free_space_mask(
    renderer: Renderer,
    points: F64,
    clearance_m: float,
    dirs: F64 | None = None,
    front_fraction: float = 0.9,
) -> tuple[np.ndarray, np.ndarray]:
    """Which points are valid camera positions.

    A point is free when (1) its distance to every surface is at least
    ``clearance_m`` and (2) it is enclosed: a ray in every direction hits, and the
    surfaces hit face the point (normals point into free space, so a point inside
    furniture or inside a wall sees back faces, and a point outside the shell sees
    the sky in some direction).

    Returns
    -------
    clear : (N,) bool, condition (1); free : (N,) bool, (1) and (2).
    """
    dirs = sphere_directions() if dirs is None else dirs
    points = np.asarray(points, dtype=np.float64)
    clear = body_clear(renderer, points, clearance_m)
    free = clear.copy()
    idx = np.flatnonzero(clear)
    if len(idx):
        n_d = len(dirs)
        o = np.repeat(points[idx], n_d, axis=0)
        d = np.tile(dirs, (len(idx), 1))
        hits = renderer.cast(o, d)
        hit = np.isfinite(hits.t_m).reshape(len(idx), n_d)
        facing = (np.einsum("ij,ij->i", hits.normal.astype(np.float64), d) < 0).reshape(
            len(idx), n_d
        )
        enclosed = hit.all(axis=1) & (facing.mean(axis=1) >= front_fraction)
        free[idx] = enclosed
    return clear, free


CHECK_CHUNK = 16
"""Points a batch's free-space test takes at a time: the draws are the batch's, made at
once, and each point's test is its own, so testing 16 at a time until ``n`` are accepted
gives the same poses and counts while a flight's start (which wants one) tests a few
instead of all 128 (the reset of a Gymnasium flight)."""


def sample_poses(
    renderer: Renderer,
    bounds: F64,
    cfg: PosesSection,
    n: int,
    rng: np.random.Generator,
    batch: int = 128,
) -> PoseDraws:
    """Draw ``n`` poses: uniform position in ``bounds``, rejected until free (at least
    ``cfg.free_m``, the clearance or the body's radius, from every surface); random yaw,
    pitch and roll uniform within the manifest's bounds."""
    free_m = cfg.free_m
    lo = np.asarray(bounds[0], dtype=np.float64) + free_m
    hi = np.asarray(bounds[1], dtype=np.float64) - free_m
    if np.any(hi <= lo):
        raise SceneError(f"scene bounds {bounds.tolist()} leave no room for clearance {free_m} m")
    accepted: list[F64] = []
    rej_clear = rej_out = 0
    while len(accepted) < n:
        if rej_clear + rej_out > cfg.max_attempts:
            raise SceneError(
                f"only {len(accepted)} of {n} poses found after {rej_clear + rej_out} rejected draws "
                f"(clearance {rej_clear}, outside or inside solids {rej_out}); is the scene closed, "
                f"and is [poses].clearance_m = {cfg.clearance_m} smaller than its rooms?"
            )
        pts = lo + rng.random((batch, 3)) * (hi - lo)
        ang = rng.random((batch, 3))
        for k in range(batch):
            if len(accepted) == n:
                break
            if k % CHECK_CHUNK == 0:  # a point's test is its own: test the batch as needed
                clear, free = free_space_mask(renderer, pts[k : k + CHECK_CHUNK], free_m)
            j = k % CHECK_CHUNK
            if not clear[j]:
                rej_clear += 1
                continue
            if not free[j]:
                rej_out += 1
                continue
            yaw = 2 * math.pi * ang[k, 0]
            pitch = math.radians(
                cfg.pitch_deg[0] + (cfg.pitch_deg[1] - cfg.pitch_deg[0]) * ang[k, 1]
            )
            roll = math.radians(cfg.roll_deg[0] + (cfg.roll_deg[1] - cfg.roll_deg[0]) * ang[k, 2])
            T = np.eye(4)
            T[:3, :3] = rotation_from_ypr(yaw, pitch, roll)
            T[:3, 3] = pts[k]
            accepted.append(T)
    return PoseDraws(np.stack(accepted), rej_clear, rej_out)
