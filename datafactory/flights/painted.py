"""The pixel-based exposure metric the paper wanted ("Metric design") and found too costly:
how much of the scene's surface the flight's captures have *painted*.

Each capture is painted exactly as the labeller paints it
(:func:`datafactory.stages.paint.paint_reference`). Instead of keeping the union of every
capture's paint (its area cannot be summed, the layers overlap) the surface is probed:
``[flights] painted_samples`` points drawn uniformly by area on the scene's triangles,
kept where the surface faces the free space of the scene (a probe 5 cm in front of it is
enclosed, so the outside of the shell and faces buried in walls are left out). A probe
point is painted when a capture's paint lies on it: the paint, cast along the point's
normal from 5 cm in front, is at the point within the compositing tolerance of
:func:`datafactory.render.base.paint_wins`. Only the probes that the capture frames,
that face it and that are not painted yet are cast, so a step costs one painting and a
few thousand rays.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose, project
from datafactory.manifest import LabelsSection
from datafactory.render.base import Renderer
from datafactory.stages.paint import paint_reference
from datafactory.stages.poses import free_space_mask
from datafactory.types import F32, F64, Bool

PROBE_M = 0.05
"""Distance in front of a probe point that its paint test starts from (metres)."""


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
        points it painted for the first time."""
        cand = self.candidates(pose)
        if cand.size == 0:
            return 0
        pm = paint_reference(depth_m, self.intr, pose, self.labels)
        if len(pm.faces) == 0:
            return 0
        overlay = self.renderer.make_overlay(pm.vertices, pm.faces)
        p, nrm = self.probes.points[cand], self.probes.normals[cand]
        t = overlay.cast_t(p + PROBE_M * nrm, -nrm).astype(np.float64)
        dist = np.linalg.norm(p - pose.t, axis=1)
        tol = self.renderer.paint_tol_m + self.renderer.paint_tol_rel * dist
        hit = np.abs(t - PROBE_M) <= tol
        self.painted[cand[hit]] = True
        return int(hit.sum())

    @property
    def painted_pct(self) -> float:
        n = len(self.painted)
        return 100.0 * float(self.painted.sum()) / n if n else float("nan")
