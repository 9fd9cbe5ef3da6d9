"""Scene painting (`datafactory paint`): the capture's depth as a mesh of painted triangles.

The one painter (:func:`paint`): the labeller, the audits, the flights' paint metric
and the viewer all paint with it. Written for clarity (vectorised numpy, no loops over
pixels); any faster painter must reproduce its output.

Following the paper ("Scene painting"): neighbouring pixels form triangles, two per
2x2 pixel quad; the Sobel-Feldman gradient magnitude of the depth marks suspicious
pixels (the top ``cull_top_fraction`` of gradients over valid pixels); a triangle
touching a suspicious pixel, or a pixel without depth, is dropped, and the valid
vertices of dropped triangles are painted as small splats instead.

Gradient: ``cv2.Sobel`` (ksize=3, un-normalised 3x3 Sobel-Feldman kernels) on the
float32 depth in metres with OpenCV's default border (BORDER_REFLECT_101); the
magnitude is ``hypot(d/dx, d/dy)``. Pixels without depth enter the filter as 0 m, so
their valid neighbours get a large gradient and are culled too: a hole's border is
never bridged by a triangle. The threshold is a quantile, so the kernel's scale
does not matter.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.manifest import LabelsSection
from datafactory.stages.backproject import backproject_depth, camera_rays
from datafactory.types import F32, F64, I32, Bool


@dataclass(frozen=True)
class PaintMesh:
    """Painted geometry of one capture.

    vertices : (V, 3) float64 world metres: the H*W pixel points (row-major, unused
        where depth is 0 or every triangle around the pixel was dropped), then 4
        corners per splat.
    faces : (F, 3) int32 indices into ``vertices``: kept triangles, then 2 per splat.
    kept_triangles, culled_triangles : triangles of the pixel grid kept and dropped
        (of 2 (H-1)(W-1) in all).
    splat_points : vertices of dropped triangles painted as splats.
    cull_mask : (H, W) bool, valid pixels whose gradient is at or above the threshold.
    gradient : (H, W) float32 Sobel-Feldman gradient magnitude of the depth.
    threshold : the gradient threshold used (inf when nothing is culled).
    """

    vertices: F64
    faces: I32
    kept_triangles: int
    culled_triangles: int
    splat_points: int
    cull_mask: Bool
    gradient: F32
    threshold: float


def depth_gradient(depth_m: F32) -> F32:
    """(H, W) float32 Sobel-Feldman gradient magnitude of a depth map (see the module doc)."""
    d = np.ascontiguousarray(depth_m, dtype=np.float32)
    gx = cv2.Sobel(d, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(d, cv2.CV_32F, 0, 1, ksize=3)
    return np.hypot(gx, gy)


def cull_threshold(gradient: F32, valid: Bool, cull_top_fraction: float) -> float:
    """The (1 - fraction) quantile of the gradient over valid pixels; inf culls nothing."""
    g = gradient[valid]
    if cull_top_fraction <= 0 or g.size == 0:
        return float("inf")
    return float(np.quantile(g, 1.0 - cull_top_fraction))


@lru_cache(maxsize=8)
def grid_triangles(height: int, width: int) -> I32:
    """(2 (H-1)(W-1), 3) int32 pixel-index triangles, two per 2x2 quad.

    Quad with top-left pixel (r, c): (r,c) (r+1,c) (r,c+1) and (r,c+1) (r+1,c) (r+1,c+1),
    quads in row-major order, the two triangles of a quad next to each other.
    """
    idx = np.arange(height * width, dtype=np.int32).reshape(height, width)
    i00 = idx[:-1, :-1].ravel()
    i01 = idx[:-1, 1:].ravel()
    i10 = idx[1:, :-1].ravel()
    i11 = idx[1:, 1:].ravel()
    tris = np.stack([np.stack([i00, i10, i01], 1), np.stack([i01, i10, i11], 1)], axis=1)
    tris = tris.reshape(-1, 3)
    tris.flags.writeable = False  # cached
    return tris


def splat_squares(
    points: F64,
    rays_world: F64,
    half_size_m: F64,
    normals: F64 | None = None,
    origin: F64 | None = None,
) -> tuple[F64, I32]:
    """Squares centred at ``points`` (P, 3), seen from the capture as a square of
    ``2 half_size_m`` across, perpendicular to their unit rays (P, 3).

    With ``normals`` (P, 3) (NaN rows = unknown) and the camera centre ``origin`` (3,),
    each corner is then slid along its own ray from the camera onto the surface plane
    through the square's point, so that the square lies *on* the surface
    it marks: from the capture camera it covers the same pixels, and from another pose
    it covers the surface patch that was seen, instead of a sliver standing off a
    slanted wall (the visibility audit measured the difference: see the module doc).

    Returns (4P, 3) float64 corners and (2P, 3) int32 faces (indices from 0).
    """
    p = len(points)
    # Any axis not parallel to a ray works; the one least aligned with each ray is safe.
    axis = np.zeros_like(rays_world)
    axis[np.arange(p), np.argmin(np.abs(rays_world), axis=1)] = 1.0
    a = np.cross(rays_world, axis)
    a /= np.linalg.norm(a, axis=1, keepdims=True)
    b = np.cross(rays_world, a)
    a *= half_size_m[:, None]
    b *= half_size_m[:, None]
    # The square is shifted by a tenth of its half-size along ``a``: the diagonal that
    # splits it into two triangles then misses the point, so the capture's own ray
    # through the point hits a triangle's interior, not an edge a ray cast may miss.
    offsets = (
        np.stack([-a - b, a - b, a + b, -a + b], axis=1) + SPLAT_SHIFT * a[:, None, :]
    )  # (P, 4, 3)
    corners = points[:, None, :] + offsets
    if normals is not None:
        assert origin is not None
        n = np.where(np.isfinite(normals), normals, 0.0)
        cos = np.einsum("ij,ij->i", n, rays_world)
        ok = np.abs(cos) >= SPLAT_MIN_COS
        rel = corners - origin  # each corner's own ray from the camera centre
        num = np.einsum("pj,pj->p", points - origin, n)[:, None]
        den = np.einsum("pkj,pj->pk", rel, n)
        scale = num / np.where(ok[:, None] & (np.abs(den) > 1e-12), den, 1.0)
        corners = np.where(ok[:, None, None], origin + scale[..., None] * rel, corners)
    base = (4 * np.arange(p, dtype=np.int32))[:, None]
    faces = np.concatenate(
        [base + np.array([0, 1, 2], np.int32), base + np.array([0, 2, 3], np.int32)], axis=1
    )
    return corners.reshape(-1, 3), faces.reshape(-1, 3)


SPLAT_SHIFT = 0.1
"""Offset of a splat square from its point, in units of its half-size (see splat_squares)."""

SPLAT_MIN_COS = 0.05
"""Below this |cos| between ray and surface normal (~87 degrees) a splat stays facing
the ray. Above it, a splat covers exactly its capture pixel's footprint on the surface
plane, however elongated; the visibility audit on 8 smoke-run samples measured the median
IoU of paint against exact visibility at 0.846 with ray-facing splats, 0.865 with
this at 0.2, 0.925 at 0.05 (grazing floors far down a corridor need it)."""


def surface_normals(points: F64, depth_m: F32, valid: Bool) -> F64:
    """(H, W, 3) float64 unit surface normals from a back-projected depth map.

    Each axis uses the one-sided difference towards the neighbour whose depth is
    closer to the pixel's (the same surface at an occlusion edge); NaN where a pixel
    has no valid neighbour along an axis.
    """
    d = np.where(valid, depth_m.astype(np.float64), np.nan)

    def tangent(axis: int) -> F64:
        n = d.shape[axis]
        fwd_p = np.diff(points, axis=axis)  # p[i+1] - p[i]
        fwd_j = np.abs(np.diff(d, axis=axis))
        pad_p = [(0, 0)] * 3
        pad_j = [(0, 0)] * 2
        pad_p[axis] = (0, 1)
        pad_j[axis] = (0, 1)
        f_p = np.pad(fwd_p, pad_p, constant_values=np.nan)  # forward at i
        f_j = np.pad(fwd_j, pad_j, constant_values=np.nan)
        pad_p[axis] = (1, 0)
        pad_j[axis] = (1, 0)
        b_p = np.pad(fwd_p, pad_p, constant_values=np.nan)  # backward at i
        b_j = np.pad(fwd_j, pad_j, constant_values=np.nan)
        assert f_p.shape[axis] == n
        use_fwd = np.where(np.isnan(b_j), True, np.where(np.isnan(f_j), False, f_j <= b_j))
        return np.where(use_fwd[..., None], f_p, b_p)

    n = np.cross(tangent(1), tangent(0))
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 1e-12, n / norm, np.nan)


def surface_normals_at(points: F64, depth_m: F32, valid: Bool, idx: np.ndarray) -> F64:
    """(N, 3) float64 :func:`surface_normals` at the flat pixel indices ``idx`` only, bit
    for bit (the same differences, choices, cross product and norm, row by row): the
    painter needs them at its splats, a few percent of the pixels."""
    h, w = depth_m.shape
    d = np.where(valid, depth_m.astype(np.float64), np.nan).reshape(-1)
    p = points.reshape(-1, 3)
    i = np.asarray(idx, np.int64)
    row, col = np.divmod(i, w)

    def tangent(step: int, has_next: Bool, has_prev: Bool) -> F64:
        nxt = np.where(has_next, i + step, i)
        prv = np.where(has_prev, i - step, i)
        f_p = np.where(has_next[:, None], p[nxt] - p[i], np.nan)  # forward at i
        f_j = np.where(has_next, np.abs(d[nxt] - d[i]), np.nan)
        b_p = np.where(has_prev[:, None], p[i] - p[prv], np.nan)  # backward at i
        b_j = np.where(has_prev, np.abs(d[i] - d[prv]), np.nan)
        use_fwd = np.where(np.isnan(b_j), True, np.where(np.isnan(f_j), False, f_j <= b_j))
        return np.where(use_fwd[:, None], f_p, b_p)

    n = np.cross(tangent(1, col < w - 1, col > 0), tangent(w, row < h - 1, row > 0))
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(norm > 1e-12, n / norm, np.nan)


def paint(depth_m: F32, intr: Intrinsics, pose: Pose, cfg: LabelsSection) -> PaintMesh:
    """The capture's depth painted (vectorised numpy; no loops over pixels).

    Parameters
    ----------
    depth_m : (H, W) float32, metres along the pixel ray, 0 = no hit.
    intr, pose : the capture camera (T_world_cam).
    cfg : ``cull_top_fraction`` and ``splat_radius_px`` are used.
    """
    h, w = intr.shape
    bp = backproject_depth(depth_m, intr, pose)
    depth = np.where(bp.valid, np.asarray(depth_m, np.float32), np.float32(0.0))
    grad = depth_gradient(depth)
    thr = cull_threshold(grad, bp.valid, cfg.cull_top_fraction)
    # A zero gradient is never suspicious (a flat map would otherwise be culled whole).
    cull = bp.valid & (grad >= thr) & (grad > 0)

    # Per quad, on the pixel grid (same order as grid_triangles): triangle A is
    # (r,c) (r+1,c) (r,c+1), triangle B is (r,c+1) (r+1,c) (r+1,c+1).
    bad = cull | ~bp.valid
    b00, b01, b10, b11 = bad[:-1, :-1], bad[:-1, 1:], bad[1:, :-1], bad[1:, 1:]
    shared = b01 | b10
    drop_a, drop_b = shared | b00, shared | b11
    dropped = np.stack([drop_a, drop_b], axis=-1).ravel()
    kept = np.compress(~dropped, grid_triangles(h, w), axis=0)  # = [~dropped], faster

    # A pixel becomes a splat when it is a vertex of a dropped triangle and has depth.
    either = drop_a | drop_b
    in_dropped = np.zeros((h, w), bool)
    in_dropped[:-1, :-1] |= drop_a
    in_dropped[1:, :-1] |= either
    in_dropped[:-1, 1:] |= either
    in_dropped[1:, 1:] |= drop_b
    # The image border's pixels are splats too: the mesh ends at their centres, and a
    # ray along a mesh's boundary edge may miss it, but their pixels were seen whole.
    border = np.zeros((h, w), bool)
    border[[0, -1], :] = True
    border[:, [0, -1]] = True
    splat_idx = np.flatnonzero((in_dropped | border) & bp.valid)

    verts = bp.points.reshape(-1, 3)
    rays_world = camera_rays(intr).reshape(-1, 3)[splat_idx] @ pose.R.T
    half = cfg.splat_radius_px * depth.ravel()[splat_idx].astype(np.float64) / intr.fx
    normals = None
    if cfg.splat_orientation == "surface":
        normals = surface_normals_at(bp.points, depth, bp.valid, splat_idx)
    corners, sfaces = splat_squares(verts[splat_idx], rays_world, half, normals, pose.t)
    vertices = np.concatenate([verts, corners], axis=0)
    faces = np.concatenate([kept, sfaces + np.int32(h * w)], axis=0).astype(np.int32, copy=False)
    return PaintMesh(
        vertices,
        faces,
        int(len(kept)),
        int(dropped.sum()),
        int(len(splat_idx)),
        cull.reshape(h, w),
        grad,
        thr,
    )
