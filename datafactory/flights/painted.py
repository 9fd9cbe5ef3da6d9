"""The pixel-based exposure metric the paper wanted ("Metric design") and found too costly:
how much of the scene's surface the flight's captures have *painted*.

Each capture is painted exactly as the labeller paints it
(:func:`datafactory.stages.paint.paint`). Instead of keeping the union of every
capture's paint (its area cannot be summed, the layers overlap) the surface is probed:
``[flights] painted_samples`` points drawn uniformly by area on the scene's triangles,
kept where the surface faces the free space of the scene (a probe 5 cm in front of it is
enclosed, so the outside of the shell and faces buried in walls are left out). A probe
point is painted when a capture's paint lies on it: the paint, cast along the point's
normal from 5 cm in front, is at the point within the compositing tolerance of
:func:`datafactory.render.base.paint_wins`. Only the probes that the capture frames,
that face it and that are not painted yet are cast, so a step costs one painting and a
few thousand rays.

Only the paint near those rays is put in the ray caster's BVH (:func:`near_segments`):
a probe's answer depends on the paint its ray meets within ``PROBE_M`` plus the
tolerance (a nearer hit hides the paint, a farther one paints nothing), and a triangle
whose bounding box misses that segment's (widened by :data:`NEAR_PAD_M`) cannot be met
there. Building the BVH of the ~100k triangles of a
224 x 224 capture's paint cost ~45 ms a step; of the few thousand near the probes, ~1 ms.
:func:`datafactory.testing.reference.add_reference` casts at the whole paint (tested equal).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from datafactory.camera import Intrinsics, Pose, project
from datafactory.manifest import LabelsSection
from datafactory.render.base import Renderer
from datafactory.stages.paint import paint
from datafactory.stages.poses import free_space_mask
from datafactory.types import F32, F64, Bool

PROBE_M = 0.05
"""Distance in front of a probe point that its paint test starts from (metres)."""
NEAR_PAD_M = 1e-3
"""Widening of the probe segments' and the triangles' boxes in :func:`near_segments`, far
above the float32 rounding of rays and vertices (~1e-6 m in a scene of tens of metres)."""
NEAR_CELL_M = 0.25
"""Cell edge of the hash grid :func:`near_segments` bins the segments' boxes in."""


@njit(cache=True, nogil=True, inline="always")
def _cell(x: float, origin: float, cell_m: float, n: int) -> int:
    return min(max(int(math.floor((x - origin) / cell_m)), 0), n - 1)


@njit(cache=True, nogil=True)
def _near(  # noqa: PLR0913, C901 - a hash grid, written out
    verts: np.ndarray,
    faces: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    origin: np.ndarray,
    cell_m: float,
    nx: int,
    ny: int,
    nz: int,
    pad_m: float,
) -> np.ndarray:
    """Per triangle, whether its box (widened by ``pad_m``) overlaps a box ``lo[j]``,
    ``hi[j]``: the boxes are listed per cell they cover, and a triangle is tested against
    the boxes of its own cells only."""
    n = (nx, ny, nz)
    ns = lo.shape[0]
    c0 = np.empty((ns, 3), np.int64)
    c1 = np.empty((ns, 3), np.int64)
    start = np.zeros(nx * ny * nz + 1, np.int64)
    for j in range(ns):
        for a in range(3):
            c0[j, a] = _cell(lo[j, a], origin[a], cell_m, n[a])
            c1[j, a] = _cell(hi[j, a], origin[a], cell_m, n[a])
        for i in range(c0[j, 0], c1[j, 0] + 1):
            for k in range(c0[j, 1], c1[j, 1] + 1):
                for m in range(c0[j, 2], c1[j, 2] + 1):
                    start[(i * ny + k) * nz + m + 1] += 1
    for c in range(nx * ny * nz):
        start[c + 1] += start[c]
    fill = start[:-1].copy()
    boxes = np.empty(start[-1], np.int64)
    for j in range(ns):
        for i in range(c0[j, 0], c1[j, 0] + 1):
            for k in range(c0[j, 1], c1[j, 1] + 1):
                for m in range(c0[j, 2], c1[j, 2] + 1):
                    c = (i * ny + k) * nz + m
                    boxes[fill[c]] = j
                    fill[c] += 1
    keep = np.zeros(faces.shape[0], np.bool_)
    t_lo = np.empty(3)
    t_hi = np.empty(3)
    f0 = np.empty(3, np.int64)
    f1 = np.empty(3, np.int64)
    for f in range(faces.shape[0]):
        for a in range(3):
            v0, v1, v2 = verts[faces[f, 0], a], verts[faces[f, 1], a], verts[faces[f, 2], a]
            t_lo[a] = min(v0, min(v1, v2)) - pad_m
            t_hi[a] = max(v0, max(v1, v2)) + pad_m
            f0[a] = _cell(t_lo[a], origin[a], cell_m, n[a])
            f1[a] = _cell(t_hi[a], origin[a], cell_m, n[a])
        hit = False
        for i in range(f0[0], f1[0] + 1):
            for k in range(f0[1], f1[1] + 1):
                for m in range(f0[2], f1[2] + 1):
                    c = (i * ny + k) * nz + m
                    for q in range(start[c], start[c + 1]):
                        j = boxes[q]
                        if (
                            t_lo[0] <= hi[j, 0]
                            and lo[j, 0] <= t_hi[0]
                            and t_lo[1] <= hi[j, 1]
                            and lo[j, 1] <= t_hi[1]
                            and t_lo[2] <= hi[j, 2]
                            and lo[j, 2] <= t_hi[2]
                        ):
                            hit = True
                            break
                    if hit:
                        break
                if hit:
                    break
            if hit:
                break
        keep[f] = hit
    return keep


def near_segments(vertices: F64, faces: np.ndarray, a: F64, b: F64, bounds: F64) -> Bool:
    """(F,) bool: the triangles that may meet a segment ``a[j]`` -> ``b[j]`` (each (S, 3)
    float64 world metres): those whose box overlaps a segment's box widened by
    :data:`NEAR_PAD_M` (a hash grid of :data:`NEAR_CELL_M` cells over ``bounds`` (2, 3),
    clipped to them, finds the pairs to test; clipping keeps every overlap). Never drops
    a triangle that meets a segment; keeps some that do not."""
    f = np.ascontiguousarray(faces, np.int64)
    if len(f) == 0 or len(a) == 0:
        return np.zeros(len(f), bool)
    lo = np.ascontiguousarray(np.minimum(a, b) - NEAR_PAD_M)
    hi = np.ascontiguousarray(np.maximum(a, b) + NEAR_PAD_M)
    origin = np.asarray(bounds[0], np.float64) - 1.0
    shape = np.ceil((np.asarray(bounds[1]) - bounds[0] + 2.0) / NEAR_CELL_M).astype(int) + 1
    v = np.ascontiguousarray(vertices, np.float64)
    nx, ny, nz = (int(x) for x in shape)
    return _near(v, f, lo, hi, origin, NEAR_CELL_M, nx, ny, nz, 0.0)


@dataclass(frozen=True)
class Probes:
    """points, normals : (P, 3) float64 world points on the surface and their unit normals
    (into free space)."""

    points: F64
    normals: F64


def surface_probes(renderer: Renderer, n: int, rng: np.random.Generator) -> Probes:
    """``n`` points uniform by area over the scene's triangles, those facing free space kept."""
    scene = renderer.scene
    tri = scene.vertices[scene.faces]  # (F, 3, 3)
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(cross, axis=1)
    ok = area2 > 1e-12
    idx = np.flatnonzero(ok)
    face = idx[rng.choice(len(idx), size=n, p=area2[idx] / area2[idx].sum())]
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri[face]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    nrm = cross[face] / area2[face, None]
    _, free = free_space_mask(renderer, pts + PROBE_M * nrm, 0.0)
    return Probes(pts[free], nrm[free])


class PaintedSurface:
    """Which probe points a flight's captures have painted (mutable: the flight's state)."""

    def __init__(
        self, renderer: Renderer, probes: Probes, labels: LabelsSection, intr: Intrinsics
    ) -> None:
        self.renderer, self.probes, self.labels, self.intr = renderer, probes, labels, intr
        self.painted: Bool = np.zeros(len(probes.points), bool)

    def candidates(self, pose: Pose) -> np.ndarray:
        """(C,) int64 probes not painted yet that ``pose`` frames and faces."""
        todo = np.flatnonzero(~self.painted)
        p, nrm = self.probes.points[todo], self.probes.normals[todo]
        uv, _ = project(p, self.intr, pose)
        w, h = self.intr.width, self.intr.height
        with np.errstate(invalid="ignore"):
            inside = (
                (uv[:, 0] >= -0.5)
                & (uv[:, 0] <= w - 0.5)
                & (uv[:, 1] >= -0.5)
                & (uv[:, 1] <= h - 0.5)
            )
        facing = np.einsum("ij,ij->i", nrm, pose.t - p) > 0
        return todo[inside & facing]

    def add(self, depth_m: F32, pose: Pose) -> int:
        """Paint one capture (depth (H, W) float32 metres, 0 = no hit); returns the probe
        points it painted for the first time. The probes' rays are cast at the paint near
        them only (module doc)."""
        cand = self.candidates(pose)
        if cand.size == 0:
            return 0
        pm = paint(depth_m, self.intr, pose, self.labels)
        if len(pm.faces) == 0:
            return 0
        start, tol = self.probe_rays(cand, pose)
        # a hit beyond PROBE_M + tol paints nothing, nor hides a nearer one
        end = self.probes.points[cand] - tol[:, None] * self.probes.normals[cand]
        near = near_segments(pm.vertices, pm.faces, start, end, self.renderer.scene.bounds)
        return self.paint_probes(cand, start, tol, pm.vertices, pm.faces[near])

    def probe_rays(self, cand: np.ndarray, pose: Pose) -> tuple[F64, F64]:
        """The paint tests of the probes ``cand`` (C,) int64 seen from ``pose``: start
        (C, 3) float64 world points :data:`PROBE_M` in front of them, and tol (C,) float64
        metres, how far from its probe a paint hit may lie (the compositing tolerance of
        :func:`datafactory.render.base.paint_wins` at the probe's distance)."""
        p, nrm = self.probes.points[cand], self.probes.normals[cand]
        dist = np.linalg.norm(p - pose.t, axis=1)
        tol = self.renderer.paint_tol_m + self.renderer.paint_tol_rel * dist
        return p + PROBE_M * nrm, tol

    def paint_probes(
        self, cand: np.ndarray, start: F64, tol: F64, vertices: F64, faces: np.ndarray
    ) -> int:
        """Cast the probes ``cand``'s rays (:meth:`probe_rays`) at the paint ``vertices``
        (V, 3) float64, ``faces`` (F, 3) int; marks the probes it lies on and returns how
        many."""
        overlay = self.renderer.make_overlay(vertices, faces)
        t = overlay.cast_t(start, -self.probes.normals[cand]).astype(np.float64)
        hit = np.abs(t - PROBE_M) <= tol
        self.painted[cand[hit]] = True
        return int(hit.sum())

    @property
    def painted_pct(self) -> float:
        n = len(self.painted)
        return 100.0 * float(self.painted.sum()) / n if n else float("nan")


def warm_up() -> None:
    """Load (or, the first time on a machine, compile: ~9 s) :func:`near_segments`' kernel."""
    tri = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    box = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]])
    near_segments(tri, np.array([[0, 1, 2]]), np.full((1, 3), 0.2), np.full((1, 3), 0.3), box)
