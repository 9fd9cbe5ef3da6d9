"""The slow, obviously correct versions the fast code is tested and benchmarked against.

Nothing that ships calls these: the tests check that each fast path gives what its
version here gives (bit for bit, unless a test states its tolerance), and the flights
benchmark's ``--reference`` flies the same flights on :data:`REFERENCE_PARTS` (the A/B
of the same code, and of its trajectories).

- The voxel traversal, twice before the compiled walk
  (:class:`~datafactory.flights.voxels.RayWalker`): :func:`ray_voxels_reference`, the
  plain per-ray definition, and :func:`ray_voxels`, the same voxels from a few numpy
  array operations over all rays at once, whose arithmetic the walk repeats operation by
  operation.
- The voxel map's updates by :func:`ray_voxels` (:func:`reached_reference`,
  :func:`new_surface_reference`, :func:`integrate_reference`; :class:`ReferenceVoxelMap`).
- The oracle's scores one action at a time (:func:`scores_reference`;
  :class:`ReferenceNextBestView`).
- The paint metric with the whole capture's paint in the BVH (:func:`add_reference`;
  :class:`ReferencePaintedSurface`).
- A backend's batched unpainted-hits query by definition (:func:`unpainted_hits_reference`).
"""

from __future__ import annotations

import math

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.flights.motion import next_pose
from datafactory.flights.painted import PaintedSurface
from datafactory.flights.policies import FlightParts, NextBestView
from datafactory.flights.voxels import VoxelGrid, VoxelMap, capture_rays
from datafactory.render.base import Hits, PaintOverlay, Renderer, Views, paint_wins
from datafactory.stages.paint import paint
from datafactory.types import F32, F64, I64, Bool


# -- the voxel traversal ------------------------------------------------------------------
def _cell(x: F64, d: F64) -> F64:
    """The voxel coordinate a ray at ``x`` (voxel units) moving with sign ``d`` is in just
    after: floor(x), or the voxel below when x is on a boundary and d < 0."""
    return np.where(d >= 0, np.floor(x), np.ceil(x) - 1.0)


def clip_to_grid(grid: VoxelGrid, origins: F64, dirs: F64, t_end: F64) -> F64:
    """(R,) float64 ``t_end`` clipped where each ray (origin inside the grid) leaves it."""
    s = (np.asarray(origins, np.float64) - grid.origin) / grid.voxel_m
    dv = np.asarray(dirs, np.float64) / grid.voxel_m
    n = np.asarray(grid.shape, np.float64)
    with np.errstate(divide="ignore", invalid="ignore"):
        t_axis = np.where(dv > 0, (n - s) / dv, np.where(dv < 0, -s / dv, np.inf))
    return np.minimum(np.asarray(t_end, np.float64), t_axis.min(axis=-1))


def segments(grid: VoxelGrid, origins: F64, dirs: F64, t_end: F64) -> tuple[F64, F64, F64]:
    """The segments of :func:`ray_voxels` in voxel units: start ``s``, direction ``dv``
    (voxel units per metre) and end ``e`` = ``s + dv t_end`` (``t_end`` clipped to the
    grid), each (R, 3) float64. The compiled walk computes the same values in the same
    operations, ray by ray."""
    dirs = np.asarray(dirs, np.float64).reshape(-1, 3)
    r = len(dirs)
    origins = np.broadcast_to(np.asarray(origins, np.float64), (r, 3))
    t_end = clip_to_grid(grid, origins, dirs, np.broadcast_to(t_end, (r,)))
    s = (origins - grid.origin) / grid.voxel_m  # voxel units
    dv = dirs / grid.voxel_m  # voxel units per metre
    e = s + dv * t_end[:, None]
    return np.ascontiguousarray(s), np.ascontiguousarray(dv), np.ascontiguousarray(e)


def ray_voxels(grid: VoxelGrid, origins: F64, dirs: F64, t_end: F64) -> I64:
    """Flat ids of every voxel the segments ``origins + t dirs``, t in [0, t_end], pass
    through (with repeats; in no particular order).

    Exact and loop-free over rays: a segment enters a new voxel exactly where it crosses
    a voxel plane, so the voxel entered at each crossing is computed on its own, the
    crossed axis's index from the plane index (no rounding), the other two from the
    position at that instant; plus each segment's first voxel. Where a segment crosses
    two planes at the same instant (an exact tie) the voxel touched only along that edge
    may be listed too; no voxel it enters is ever left out.

    Parameters
    ----------
    origins : (R, 3) or (3,) float64 world metres, inside the grid.
    dirs : (R, 3) float64 unit directions.
    t_end : (R,) float64 metres, inf = to the grid's edge.
    """
    s, dv, e = segments(grid, origins, dirs, t_end)
    r = len(s)
    n = np.asarray(grid.shape, np.int64)
    strides = np.array([n[1] * n[2], n[2], 1], np.int64)
    first = np.clip(_cell(s, dv), 0, n - 1).astype(np.int64)
    parts = [first @ strides]
    for a in range(3):
        da = dv[:, a]
        pos = da > 0
        # Planes crossed strictly inside (0, t_end): integers k with s < k < e (or e < k < s).
        k_first = np.where(pos, np.floor(s[:, a]) + 1, np.ceil(s[:, a]) - 1)
        k_last = np.where(pos, np.ceil(e[:, a]) - 1, np.floor(e[:, a]) + 1)
        count = np.where(pos, k_last - k_first + 1, k_first - k_last + 1)
        count = np.where(da == 0, 0, np.maximum(count, 0)).astype(np.int64)
        total = int(count.sum())
        if total == 0:
            continue
        ray = np.repeat(np.arange(r), count)
        offset = np.arange(total) - np.repeat(np.cumsum(count) - count, count)
        sign = np.where(pos, 1.0, -1.0)
        k = k_first[ray] + sign[ray] * offset
        t = (k - s[ray, a]) / da[ray]
        # The voxel beyond plane k: index k going up, k - 1 going down.
        beyond = (k - (~pos[ray])).astype(np.int64)
        flat = np.clip(beyond, 0, n[a] - 1) * strides[a]
        for b in range(3):
            if b != a:
                cb = np.floor(s[ray, b] + dv[ray, b] * t).astype(np.int64)
                flat += np.clip(cb, 0, n[b] - 1) * strides[b]
        parts.append(flat)
    return np.concatenate(parts)


def ray_voxels_reference(grid: VoxelGrid, origin: F64, direction: F64, t_end: float) -> set[int]:
    """The voxels one segment passes through, by definition: cut it at every voxel plane
    it crosses, and take the voxel holding the middle of each piece (pieces of zero
    length, where it crosses two planes at once, are skipped). Plain Python, per ray."""
    o = [float(x) for x in origin]
    d = [float(x) for x in direction]
    t1 = float(clip_to_grid(grid, np.array([o]), np.array([d]), np.array([t_end]))[0])
    cuts = {0.0, t1}
    for a in range(3):
        if d[a] == 0:
            continue
        s = (o[a] - grid.origin[a]) / grid.voxel_m
        e = s + d[a] / grid.voxel_m * t1
        for k in range(math.floor(min(s, e)), math.ceil(max(s, e)) + 1):
            t = (k - s) * grid.voxel_m / d[a]
            if 0.0 < t < t1:
                cuts.add(t)
    ts = sorted(cuts)
    out = set()
    for ta, tb in zip(ts[:-1], ts[1:], strict=True):
        if tb <= ta:
            continue
        mid = [o[i] + d[i] * (ta + tb) / 2 for i in range(3)]
        cell = grid.cells(np.array([mid]))
        out.add(int(grid.flat(cell)[0]))
    return out


# -- the voxel map's updates by the numpy traversal ---------------------------------------
def reached_reference(vmap: VoxelMap, depth_m: F32, intr: Intrinsics, pose: Pose) -> Bool:
    """:meth:`VoxelMap.reached` by :func:`ray_voxels`."""
    o, d, t = capture_rays(depth_m, intr, pose, vmap.stride)
    mark = np.zeros(vmap.vox.grid.size, bool)
    mark[ray_voxels(vmap.vox.grid, o, d, t)] = True
    return mark


def new_surface_reference(vmap: VoxelMap, depth_m: F32, intr: Intrinsics, pose: Pose) -> int:
    """:meth:`VoxelMap.new_surface` by :func:`ray_voxels` (the map is not changed)."""
    mark = reached_reference(vmap, depth_m, intr, pose)
    return int((mark & ~vmap.seen & vmap.vox.surface).sum())


def integrate_reference(
    vmap: VoxelMap, depth_m: F32, intr: Intrinsics, pose: Pose
) -> tuple[int, int]:
    """:meth:`VoxelMap.integrate` by :func:`ray_voxels`: marks ``vmap``; returns (new
    voxels, new surface voxels)."""
    new = reached_reference(vmap, depth_m, intr, pose) & ~vmap.seen
    vmap.seen |= new
    return int(new.sum()), int((new & vmap.vox.surface).sum())


class ReferenceVoxelMap(VoxelMap):
    """A :class:`VoxelMap` whose updates are the numpy traversal's."""

    def reached(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> Bool:
        return reached_reference(self, depth_m, intr, pose)

    def new_surface(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> int:
        return new_surface_reference(self, depth_m, intr, pose)

    def integrate(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> tuple[int, int]:
        return integrate_reference(self, depth_m, intr, pose)


# -- the oracle's scores, one action at a time ---------------------------------------------
def scores_reference(nbv: NextBestView, pose: Pose) -> np.ndarray:
    """:meth:`NextBestView.scores` by definition: each action moved, checked by
    :meth:`Collider.check` alone, rendered by :meth:`Renderer.render_depth` and counted by
    :func:`new_surface_reference`. (A, ) int64; -1 where the move ends the flight."""
    if nbv.collider is None:
        raise AssertionError("scores before the first observation")
    out = np.full(len(nbv.actions), -1, np.int64)
    for i, cmd in enumerate(nbv.actions):
        nxt = next_pose(pose, cmd, nbv.intr, nbv.fc.step_m, nbv.fov_deg, nbv.level)
        if cmd.goto_px is not None and nbv.collider.ends_flight(*nbv.collider.check(pose.t, nxt.t)):
            continue
        depth = nbv.renderer.render_depth(nbv.intr, nxt)
        out[i] = new_surface_reference(nbv.map, depth, nbv.intr, nxt)
    return out


class ReferenceNextBestView(NextBestView):
    """A :class:`NextBestView` that scores by :func:`scores_reference`."""

    def scores(self, pose: Pose) -> np.ndarray:
        return scores_reference(self, pose)


# -- the paint metric with all of the paint -----------------------------------------------
def add_reference(surface: PaintedSurface, depth_m: F32, pose: Pose) -> int:
    """:meth:`PaintedSurface.add` with the whole capture's paint in the BVH (not only the
    paint near the probes' rays): marks ``surface``; returns the probes newly painted."""
    cand = surface.candidates(pose)
    if cand.size == 0:
        return 0
    pm = paint(depth_m, surface.intr, pose, surface.labels)
    if len(pm.faces) == 0:
        return 0
    start, tol = surface.probe_rays(cand, pose)
    return surface.paint_probes(cand, start, tol, pm.vertices, pm.faces)


class ReferencePaintedSurface(PaintedSurface):
    """A :class:`PaintedSurface` that paints by :func:`add_reference`."""

    def add(self, depth_m: F32, pose: Pose) -> int:
        return add_reference(self, depth_m, pose)


REFERENCE_PARTS = FlightParts(
    voxel_map=ReferenceVoxelMap, painted=ReferencePaintedSurface, oracle=ReferenceNextBestView
)
"""A flight built on every reference above (the flights benchmark's ``--reference``)."""


# -- a backend's query by definition -------------------------------------------------------
def unpainted_hits_reference(
    renderer: Renderer, overlay: PaintOverlay, views: Views
) -> tuple[I64, Hits]:
    """:meth:`Renderer.unpainted_hits` by definition, for a backend whose views are ray
    casts: cast every ray at the scene and at the paint, composite with :func:`paint_wins`,
    keep the scene hits paint does not win. (Every backend's query is also tested against
    its own :meth:`Renderer.render`, view by view.)"""
    dirs = views.dirs
    g, n = len(views), len(dirs)
    d = np.broadcast_to(dirs, (g, n, 3))
    o = np.asarray(views.origins)[:, None, :]
    hits = renderer.cast(o, d)
    t = hits.t_m
    painted = paint_wins(t, overlay.cast_t(o, d), renderer.paint_tol_m, renderer.paint_tol_rel)
    idx = np.flatnonzero(np.isfinite(t) & (t > 0) & ~painted)
    return idx, hits.take(idx)
