"""The exposure map of a flight: the scene voxelised, and the voxels each capture's rays see.

The paper ("Comparison"): every voxel has a boolean S_v, set when a ray of a capture
reaches it; the new voxels of a step are those whose S_v was set at that step; the
surface voxels are the occupied voxels with at least one unoccupied neighbour, and the
exposure of a flight is the share of them seen at its end.

Why our own code: open3d's ``VoxelGrid`` stores occupied voxels only (no free-space
state, no traversal), and Octomap is not a dependency and does probabilistic updates the
paper does not. The exact traversal is written three times, each tested against the
one before: the plain per-ray definition and the same voxels from a few numpy array
operations over all rays at once (:func:`datafactory.testing.reference.ray_voxels_reference`
and :func:`~datafactory.testing.reference.ray_voxels`, kept with the other test oracles),
and the numba kernel the map uses (:func:`distinct_ray_voxels`), which walks each ray's
plane crossings with ``ray_voxels``'s very arithmetic (so the same voxels, bit for bit)
and keeps each voxel once, with no (crossings,) arrays: at 224 x 224 a capture costs
~5 ms instead of ~70. The map's updates by the numpy traversal are
:class:`datafactory.testing.reference.ReferenceVoxelMap`'s.

Grid convention: voxel (i, j, k) spans ``origin + voxel_m * [i, i + 1)`` (and so on)
in world metres; flat ids are row-major over ``shape``. :meth:`VoxelGrid.around` puts
the scene's bounding planes at voxel *centres*, never on voxel boundaries, so an
axis-aligned shell is voxelised into one unambiguous layer.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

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


# -- ray traversal: the compiled walk (its references: datafactory.testing.reference) --
@njit(cache=True, nogil=True, inline="always")
def _clip(i: int, n: int) -> int:
    return 0 if i < 0 else (n - 1 if i > n - 1 else i)


@njit(cache=True, nogil=True, inline="always")
def _cross(  # noqa: PLR0913 - the axis and the other two, written out
    sa: float,
    da: float,
    ea: float,
    sb: float,
    db: float,
    sc: float,
    dc: float,
    na: int,
    nb: int,
    nc: int,
    xa: int,
    xb: int,
    xc: int,
    stamp: np.ndarray,
    gen: int,
    out: np.ndarray,
    m: int,
) -> int:
    """The voxels one segment enters through the planes of axis ``a`` (``b``, ``c`` the
    other two; ``n*`` sizes, ``x*`` strides), as ``ray_voxels`` computes them."""
    if da == 0:
        return m
    if da > 0:
        k_first = math.floor(sa) + 1.0
        count = int((math.ceil(ea) - 1.0) - k_first + 1.0)
        sign, below = 1.0, 0.0
    else:
        k_first = math.ceil(sa) - 1.0
        count = int(k_first - (math.floor(ea) + 1.0) + 1.0)
        sign, below = -1.0, 1.0
    for off in range(count):
        k = k_first + sign * float(off)
        t = (k - sa) / da
        v = _clip(int(k - below), na) * xa
        v += _clip(int(math.floor(sb + db * t)), nb) * xb
        v += _clip(int(math.floor(sc + dc * t)), nc) * xc
        if stamp[v] != gen:
            stamp[v] = gen
            out[m] = v
            m += 1
    return m


@njit(cache=True, nogil=True)
def _walk(  # noqa: PLR0913
    origins: np.ndarray,
    dirs: np.ndarray,
    t_end: np.ndarray,
    grid_origin: np.ndarray,
    voxel_m: float,
    nx: int,
    ny: int,
    nz: int,
    stamp: np.ndarray,
    gen: int,
    out: np.ndarray,
) -> int:
    """The voxels of ``ray_voxels`` (``origins`` (R, 3) or (1, 3), ``dirs`` (R, 3),
    ``t_end`` (R,)), each once, into ``out``; returns how many. ``stamp`` (int32, one per
    voxel) holds ``gen`` where a voxel is listed (no other entry may hold it).

    Every value is computed with the expressions of ``segments`` and ``ray_voxels``
    (:mod:`datafactory.testing.reference`), operation by operation (IEEE float64, no
    contraction): the same voxels, not nearly the same."""
    sx, sy, sz = ny * nz, nz, 1
    fx, fy, fz = float(nx), float(ny), float(nz)
    one = origins.shape[0] == 1
    m = 0
    for r in range(dirs.shape[0]):
        q = 0 if one else r
        x0 = (origins[q, 0] - grid_origin[0]) / voxel_m
        y0 = (origins[q, 1] - grid_origin[1]) / voxel_m
        z0 = (origins[q, 2] - grid_origin[2]) / voxel_m
        dx, dy, dz = dirs[r, 0] / voxel_m, dirs[r, 1] / voxel_m, dirs[r, 2] / voxel_m
        # clip_to_grid: where the segment leaves the grid
        t1 = t_end[r]
        for sa, da, na in ((x0, dx, fx), (y0, dy, fy), (z0, dz, fz)):
            if da > 0:
                t1 = min(t1, (na - sa) / da)
            elif da < 0:
                t1 = min(t1, -sa / da)
        v = _clip(int(math.floor(x0) if dx >= 0 else math.ceil(x0) - 1.0), nx) * sx
        v += _clip(int(math.floor(y0) if dy >= 0 else math.ceil(y0) - 1.0), ny) * sy
        v += _clip(int(math.floor(z0) if dz >= 0 else math.ceil(z0) - 1.0), nz) * sz
        if stamp[v] != gen:
            stamp[v] = gen
            out[m] = v
            m += 1
        ex, ey, ez = x0 + dx * t1, y0 + dy * t1, z0 + dz * t1
        m = _cross(x0, dx, ex, y0, dy, z0, dz, nx, ny, nz, sx, sy, sz, stamp, gen, out, m)
        m = _cross(y0, dy, ey, x0, dx, z0, dz, ny, nx, nz, sy, sx, sz, stamp, gen, out, m)
        m = _cross(z0, dz, ez, x0, dx, y0, dy, nz, nx, ny, sz, sx, sy, stamp, gen, out, m)
    return m


class RayWalker:
    """The compiled traversal with its scratch: one voxel stamp per grid voxel and a list
    of the voxels reached (reused across calls, so a call allocates nothing of the grid's
    size). Not thread-safe: one per flight map."""

    def __init__(self, grid: VoxelGrid) -> None:
        self.grid = grid
        self._stamp = np.zeros(grid.size, np.int32)
        self._out = np.empty(grid.size, np.int64)
        self._gen = 0

    def distinct(self, origins: F64, dirs: F64, t_end: F64) -> I64:
        """(M,) int64 the distinct flat ids of ``ray_voxels`` (same arguments), in the
        order the walk first reaches them; a view valid until the next call."""
        d = np.ascontiguousarray(dirs, np.float64).reshape(-1, 3)
        o = np.ascontiguousarray(origins, np.float64).reshape(-1, 3)
        t = np.ascontiguousarray(np.broadcast_to(np.asarray(t_end, np.float64), (len(d),)))
        assert len(o) in (1, len(d)), "one origin, or one per ray"
        if self._gen >= np.iinfo(np.int32).max:
            self._stamp[:] = 0
            self._gen = 0
        self._gen += 1
        g = self.grid
        nx, ny, nz = g.shape
        m = _walk(
            o,
            d,
            t,
            np.asarray(g.origin, np.float64),
            g.voxel_m,
            nx,
            ny,
            nz,
            self._stamp,
            self._gen,
            self._out,
        )
        return self._out[:m]


def distinct_ray_voxels(grid: VoxelGrid, origins: F64, dirs: F64, t_end: F64) -> I64:
    """(M,) int64 sorted distinct flat ids of the voxels ``ray_voxels`` lists, by the
    compiled walk (:class:`RayWalker`)."""
    return np.sort(RayWalker(grid).distinct(origins, dirs, t_end))


def warm_up() -> None:
    """Load (or, the first time on a machine, compile: ~12 s) the traversal kernel."""
    g = VoxelGrid(np.zeros(3), 1.0, (2, 2, 2))
    distinct_ray_voxels(g, np.full(3, 0.5), np.array([[0.6, 0.0, 0.8]]), np.array([np.inf]))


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
        self._walker = RayWalker(vox.grid)

    def touched(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> I64:
        """(M,) int64 distinct flat ids of the voxels a capture's rays pass through or hit
        (compiled walk; valid until the map's next call)."""
        return self._walker.distinct(*capture_rays(depth_m, intr, pose, self.stride))

    def reached(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> Bool:
        """(nx * ny * nz,) bool: the voxels a capture's rays pass through or hit."""
        mark = np.zeros(self.vox.grid.size, bool)
        mark[self.touched(depth_m, intr, pose)] = True
        return mark

    def new_surface(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> int:
        """Surface voxels a capture would see for the first time (the map is not changed)."""
        ids = self.touched(depth_m, intr, pose)
        return int(np.count_nonzero(self.vox.surface[ids] & ~self.seen[ids]))

    def integrate(self, depth_m: F32, intr: Intrinsics, pose: Pose) -> tuple[int, int]:
        """Mark what a capture sees; returns (new voxels, new surface voxels)."""
        ids = self.touched(depth_m, intr, pose)
        new = ids[~self.seen[ids]]
        self.seen[new] = True
        return len(new), int(np.count_nonzero(self.vox.surface[new]))

    @property
    def surface_seen(self) -> I64:
        """(S,) int64 flat ids of the surface voxels seen so far, ascending."""
        return np.flatnonzero(self.seen & self.vox.surface).astype(np.int64)

    @property
    def surface_seen_pct(self) -> float:
        n = self.vox.n_surface
        return 100.0 * len(self.surface_seen) / n if n else 0.0
