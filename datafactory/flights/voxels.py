"""The exposure map of a flight: the scene voxelised, and the voxels each capture's rays see.

The paper ("Comparison"): every voxel has a boolean S_v, set when a ray of a capture
reaches it; the new voxels of a step are those whose S_v was set at that step; the
surface voxels are the occupied voxels with at least one unoccupied neighbour, and the
exposure of a flight is the share of them seen at its end.

Why our own code: open3d's ``VoxelGrid`` stores occupied voxels only (no free-space
state, no traversal), Octomap is not a dependency and does probabilistic updates the
paper does not, and numba is not installed; the exact traversal below is a few numpy
array operations over all rays at once (a Python loop per ray would take seconds per
capture). :func:`ray_voxels_reference` is the plain per-ray definition it is tested
against.

Grid convention: voxel (i, j, k) spans ``origin + voxel_m * [i, i + 1)`` (and so on)
in world metres; flat ids are row-major over ``shape``. :meth:`VoxelGrid.around` puts
the scene's bounding planes at voxel *centres*, never on voxel boundaries, so an
axis-aligned shell is voxelised into one unambiguous layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.types import F32, F64, I64, Bool

HIT_EXTEND_M = 1e-3
"""A ray that hits a surface is followed this far past the hit, so the voxel of the
surface is reached even when the surface lies on a voxel boundary (within float error)."""

SAMPLE_SPACING = 1.0 / 3.0
"""Spacing of the points sampled on each triangle to voxelise it, in voxel edges."""


@dataclass(frozen=True)
class VoxelGrid:
    """origin : (3,) float64 world corner of voxel (0, 0, 0), metres; shape : (nx, ny, nz)."""

    origin: F64
    voxel_m: float
    shape: tuple[int, int, int]

    @staticmethod
    def around(bounds: F64, voxel_m: float, pad: int = 1) -> VoxelGrid:
        """The grid covering ``bounds`` (2, 3) with ``pad`` free voxels beyond each face and
        the bounding planes at voxel centres (origin half a voxel before ``pad`` voxels)."""
        lo, hi = np.asarray(bounds[0], np.float64), np.asarray(bounds[1], np.float64)
        origin = lo - voxel_m * (pad + 0.5)
        n = np.ceil((hi - lo) / voxel_m - 1e-9).astype(np.int64) + 2 * pad + 1
        return VoxelGrid(origin, float(voxel_m), (int(n[0]), int(n[1]), int(n[2])))

    @property
    def size(self) -> int:
        return self.shape[0] * self.shape[1] * self.shape[2]

    def cells(self, points: F64) -> I64:
        """(N, 3) int64 voxel of each world point (N, 3), clipped into the grid."""
        c = np.floor((np.asarray(points, np.float64) - self.origin) / self.voxel_m)
        return np.clip(c, 0, np.asarray(self.shape) - 1).astype(np.int64)

    def flat(self, cells: I64) -> I64:
        """(N,) int64 flat ids of (N, 3) voxel cells."""
        return np.ravel_multi_index(tuple(np.asarray(cells).T), self.shape).astype(np.int64)

    def centres(self, flat_ids: I64) -> F64:
        """(N, 3) float64 world centres of voxels given by flat id."""
        c = np.stack(np.unravel_index(np.asarray(flat_ids), self.shape), axis=1)
        return self.origin + (c + 0.5) * self.voxel_m


# -- the scene: occupied and surface voxels -------------------------------------------------
def sample_triangles(vertices: F64, faces: np.ndarray, spacing_m: float) -> F64:
    """(P, 3) float64 points on every triangle: a barycentric lattice whose spacing along
    each edge is at most ``spacing_m`` (the corners included)."""
    tri = np.asarray(vertices, np.float64)[np.asarray(faces)]  # (F, 3, 3)
    edges = np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2).max(axis=1)
    m = np.maximum(1, np.ceil(edges / spacing_m)).astype(np.int64)
    out = []
    for mi in np.unique(m):
        a, b = np.meshgrid(np.arange(mi + 1), np.arange(mi + 1), indexing="ij")
        keep = (a + b) <= mi
        w1, w2 = a[keep] / mi, b[keep] / mi
        w = np.stack([1.0 - w1 - w2, w1, w2], axis=1)  # (L, 3)
        sel = tri[m == mi]
        for start in range(0, len(sel), max(1, 2_000_000 // len(w))):  # bounded memory
            chunk = sel[start : start + max(1, 2_000_000 // len(w))]
            out.append(np.einsum("lk,fkd->fld", w, chunk).reshape(-1, 3))
    return np.concatenate(out) if out else np.zeros((0, 3))


def voxelise_surface(grid: VoxelGrid, vertices: F64, faces: np.ndarray) -> Bool:
    """(nx, ny, nz) bool: the voxels the triangles pass through, found by sampling each
    triangle at :data:`SAMPLE_SPACING` voxel edges (a sliver of a voxel thinner than that
    can be missed)."""
    pts = sample_triangles(vertices, faces, grid.voxel_m * SAMPLE_SPACING)
    occ = np.zeros(grid.shape, bool)
    c = grid.cells(pts)
    occ[c[:, 0], c[:, 1], c[:, 2]] = True
    return occ


def surface_voxels(occupied: Bool) -> Bool:
    """(nx, ny, nz) bool: occupied voxels with at least one unoccupied 6-neighbour (beyond
    the grid counts as unoccupied)."""
    p = np.pad(occupied, 1, constant_values=False)
    inner = p[1:-1, 1:-1, 1:-1]
    free_nb = np.zeros_like(inner)
    for axis in range(3):
        for shift in (-1, 1):
            free_nb |= ~np.roll(p, shift, axis=axis)[1:-1, 1:-1, 1:-1]
    return inner & free_nb


@dataclass(frozen=True)
class SceneVoxels:
    """A scene voxelised once (shared by every flight in it).

    occupied, surface : (nx * ny * nz,) bool, flat (row-major) over ``grid.shape``.
    """

    grid: VoxelGrid
    occupied: Bool
    surface: Bool

    @property
    def n_surface(self) -> int:
        return int(self.surface.sum())

    @staticmethod
    def of(vertices: F64, faces: np.ndarray, bounds: F64, voxel_m: float) -> SceneVoxels:
        grid = VoxelGrid.around(bounds, voxel_m)
        occ = voxelise_surface(grid, vertices, faces)
        return SceneVoxels(grid, occ.ravel(), surface_voxels(occ).ravel())


# -- ray traversal ----------------------------------------------------------------------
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
    dirs = np.asarray(dirs, np.float64).reshape(-1, 3)
    r = len(dirs)
    origins = np.broadcast_to(np.asarray(origins, np.float64), (r, 3))
    t_end = clip_to_grid(grid, origins, dirs, np.broadcast_to(t_end, (r,)))
    s = (origins - grid.origin) / grid.voxel_m  # voxel units
    dv = dirs / grid.voxel_m  # voxel units per metre
    e = s + dv * t_end[:, None]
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


def capture_rays(
    depth_m: F32, intr: Intrinsics, pose: Pose, stride: int = 1
) -> tuple[F64, F64, F64]:
    """The rays of a capture that update the map: every ``stride``-th pixel row and column.

    Returns origin (3,) float64, dirs (R, 3) float64 world unit rays, t_end (R,) float64
    metres: the depth plus :data:`HIT_EXTEND_M` where the ray hit, inf where it did not.
    """
    rays = pixel_rays(intr)[::stride, ::stride].reshape(-1, 3) @ pose.R.T
    d = np.asarray(depth_m, np.float64)[::stride, ::stride].ravel()
    t_end = np.where(d > 0, d + HIT_EXTEND_M, np.inf)
    return pose.t, rays, t_end


class VoxelMap:
    """The seen state S_v of every voxel of one flight (mutable: the flight's state).

    Parameters
    ----------
    vox : the scene's voxels; stride : pixel stride of the rays used (``[flights]
    ray_stride``).
    """

    def __init__(self, vox: SceneVoxels, stride: int = 1) -> None:
        self.vox = vox
        self.stride = stride
        self.seen = np.zeros(vox.grid.size, bool)

    def reached(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> Bool:
        """(nx * ny * nz,) bool: the voxels a capture's rays pass through or hit."""
        o, d, t = capture_rays(depth_m, intr, pose, self.stride)
        mark = np.zeros(self.vox.grid.size, bool)
        mark[ray_voxels(self.vox.grid, o, d, t)] = True
        return mark

    def new_surface(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> int:
        """Surface voxels a capture would see for the first time (the map is not changed)."""
        return int((self.reached(depth_m, intr, pose) & ~self.seen & self.vox.surface).sum())

    def integrate(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> tuple[int, int]:
        """Mark what a capture sees; returns (new voxels, new surface voxels)."""
        new = self.reached(depth_m, intr, pose) & ~self.seen
        self.seen |= new
        return int(new.sum()), int((new & self.vox.surface).sum())

    @property
    def surface_seen(self) -> I64:
        """(S,) int64 flat ids of the surface voxels seen so far, ascending."""
        return np.flatnonzero(self.seen & self.vox.surface).astype(np.int64)

    @property
    def surface_seen_pct(self) -> float:
        n = self.vox.n_surface
        return 100.0 * len(self.surface_seen) / n if n else 0.0
