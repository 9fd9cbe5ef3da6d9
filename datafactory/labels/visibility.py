"""Exact visibility (`[labels] method = "geometric"`): seen or unseen from geometry alone.

(``geometric_stride`` > 1 samples it adaptively: :mod:`datafactory.labels.adaptive`.)

A candidate pixel is SEEN from the capture pose when its world point (the candidate's
depth back-projected) projects into the capture image and its ray distance from the
capture centre agrees with the capture depth there, within ``tol_m + tol_rel * d``.
UNSEEN = the candidate ray hits geometry and the pixel is not seen. This replaces
paint, render and ΔE counting by one depth render per candidate; it is also the
reference the paint method is audited against (`datafactory audit visibility`).

Capture depth at a projected point (u, v), which lies between pixel centres:

- in frame means inside the capture image's pixel areas, -0.5 <= u < W - 0.5 (and v
  likewise); the half-pixel border takes its value from the edge pixels;
- bilinear interpolation of *inverse z* (z = depth along the optical axis) over the
  2x2 capture pixels around (u, v) when all four have depth: perspective-correct, so
  exact on a plane, at any slant;
- or nearest-of-four: the point is also seen when any one of those four pixels'
  depths agrees. At a depth discontinuity the bilinear value mixes foreground and
  background and matches neither; the point belongs to one of the sides, and is seen
  when that side is among the four. This makes an occlusion boundary fuzzy by at most
  one capture pixel, as the painted splats (``splat_radius_px``) do.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.stages.backproject import backproject_depth, camera_rays
from datafactory.types import F32, F64, Bool


@dataclass(frozen=True)
class Reprojection:
    """Candidate pixels mapped into the capture camera.

    uv : (H, W, 2) float64 capture pixel coordinates (NaN behind the capture camera).
    ray_dist_m : (H, W) float64 distance of each candidate point from the capture centre.
    hit : (H, W) bool, the candidate ray hit geometry.
    in_frame : (H, W) bool, hit and projected inside the capture image.
    seen : (H, W) bool, in frame and the capture depth agrees there.
    """

    uv: F64
    ray_dist_m: F64
    hit: Bool
    in_frame: Bool
    seen: Bool


def _as_pose(p: F64 | Pose) -> Pose:
    return p if isinstance(p, Pose) else Pose(p)


def reproject(
    cand_depth: F32,
    cand_pose: F64 | Pose,
    cap_depth: F32,
    cap_pose: F64 | Pose,
    intr: Intrinsics,
    tol_m: float,
    tol_rel: float,
) -> Reprojection:
    """Map a candidate view into the capture camera and decide which pixels are seen.

    Parameters
    ----------
    cand_depth, cap_depth : (H, W) float32, metres along the pixel ray, 0 = no hit.
    cand_pose, cap_pose : (4, 4) T_world_cam, or :class:`~datafactory.camera.Pose`.
    intr : the camera of both views.
    tol_m, tol_rel : a point is seen when |its ray distance - capture depth| <= tol_m + tol_rel * d.
    """
    cand_pose, cap_pose = _as_pose(cand_pose), _as_pose(cap_pose)
    h, w = intr.shape
    bp = backproject_depth(cand_depth, intr, cand_pose)
    p_cam = (bp.points - cap_pose.t) @ cap_pose.R
    z = p_cam[..., 2]
    dist = np.linalg.norm(p_cam, axis=-1)
    front = bp.valid & (z > 1e-9)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(front, intr.fx * p_cam[..., 0] / z + intr.cx, np.nan)
        v = np.where(front, intr.fy * p_cam[..., 1] / z + intr.cy, np.nan)
    in_frame = front & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)

    cap = np.asarray(cap_depth, np.float64)
    cap_valid = np.isfinite(cap) & (cap > 0)
    cap = np.where(cap_valid, cap, 0.0)
    inv_z = np.where(cap_valid, 1.0 / np.maximum(cap * camera_rays(intr)[..., 2], 1e-12), 0.0)

    seen = np.zeros((h, w), bool)
    idx = np.flatnonzero(in_frame)
    if idx.size:
        uc = np.clip(u.ravel()[idx], 0.0, w - 1.0)
        vc = np.clip(v.ravel()[idx], 0.0, h - 1.0)
        c0 = np.minimum(np.floor(uc).astype(np.int64), max(w - 2, 0))
        r0 = np.minimum(np.floor(vc).astype(np.int64), max(h - 2, 0))
        c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
        fu, fv = uc - c0, vc - r0
        d = dist.ravel()[idx]
        tol = tol_m + tol_rel * d
        corners = [
            (r0, c0, (1 - fu) * (1 - fv)),
            (r0, c1, fu * (1 - fv)),
            (r1, c0, (1 - fu) * fv),
            (r1, c1, fu * fv),
        ]
        ok = np.zeros(idx.size, bool)
        all_valid = np.ones(idx.size, bool)
        iz = np.zeros(idx.size)
        for r, c, wt in corners:
            cv = cap_valid[r, c]
            all_valid &= cv
            iz += wt * inv_z[r, c]
            ok |= cv & (np.abs(d - cap[r, c]) <= tol)  # nearest-of-four
        zi = z.ravel()[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            pred = np.where(all_valid & (iz > 0), d / (iz * zi), np.inf)  # ray distance at (u, v)
        ok |= np.abs(d - pred) <= tol
        seen.ravel()[idx] = ok
    uv = np.stack([u, v], axis=-1)
    return Reprojection(uv, dist, bp.valid, in_frame, seen)


def geometric_unseen(
    cand_depth: F32,
    cand_pose: F64 | Pose,
    cap_depth: F32,
    cap_pose: F64 | Pose,
    intr: Intrinsics,
    tol_m: float,
    tol_rel: float,
) -> Bool:
    """(H, W) bool: candidate pixels that hit geometry the capture did not see.

    See :func:`reproject` for the parameters and the module doc for the test.
    """
    r = reproject(cand_depth, cand_pose, cap_depth, cap_pose, intr, tol_m, tol_rel)
    return r.hit & ~r.seen


def capture_tables(depth_m: F32, intr: Intrinsics) -> tuple[F64, Bool, F64]:
    """Flat (N,) capture depth (0 where invalid), validity and inverse z, as in :func:`reproject`."""
    cap = np.asarray(depth_m, np.float64)
    cap_valid = np.isfinite(cap) & (cap > 0)
    cap = np.where(cap_valid, cap, 0.0)
    inv_z = np.where(cap_valid, 1.0 / np.maximum(cap * camera_rays(intr)[..., 2], 1e-12), 0.0)
    return cap.ravel(), cap_valid.ravel(), inv_z.ravel()


@lru_cache(maxsize=8)
def camera_rays_t(intr: Intrinsics) -> F64:
    """(3, N) float64 :func:`camera_rays`, transposed (read-only)."""
    rays = np.ascontiguousarray(camera_rays(intr).reshape(-1, 3).T)
    rays.flags.writeable = False
    return rays


def unseen_pixels(
    t: F32,
    cand_t: F64,
    pose: Pose,
    intr: Intrinsics,
    tables: tuple[F64, Bool, F64],
    tol_m: float,
    tol_rel: float,
) -> np.ndarray:
    """Flat indices (ascending) of ``geometric_unseen`` for a candidate at ``cand_t`` with the
    capture's orientation, from its (N,) float32 ray distances ``t`` (inf = miss)."""
    return np.flatnonzero(unseen_at(t, None, cand_t, pose, intr, tables, tol_m, tol_rel))


def unseen_at(
    t: F32,
    pix: np.ndarray | None,
    cand_t: F64,
    pose: Pose,
    intr: Intrinsics,
    tables: tuple[F64, Bool, F64],
    tol_m: float,
    tol_rel: float,
) -> Bool:
    """(M,) bool ``geometric_unseen`` of the candidate pixels ``pix`` (flat indices; None =
    all N), from their float32 ray distances ``t`` (inf = miss), for a candidate at
    ``cand_t`` (3,), or one per pixel (3, M), with the capture's orientation.

    Every value that decides a pixel is :func:`reproject`'s own expression on the same
    float64 inputs, evaluated on (3, M) coordinate rows and, after the frame test, only on
    the pixels in frame. The 3x3 products are the transposed BLAS products: each output
    is the same three-term dot product (equal bit for bit, which the equality test checks).
    """
    h, w = intr.shape
    cap, cap_valid, inv_z = tables
    depth = np.where(np.isfinite(t), t, np.float32(0.0))  # render_depth's float32 depth
    valid = depth > 0
    rays = camera_rays_t(intr) if pix is None else camera_rays_t(intr)[:, pix]
    p = rays * depth.astype(np.float64)  # backproject_depth, camera frame
    p = pose.R @ p  # world: p_cam @ R.T + t
    p += cand_t[:, None] if cand_t.ndim == 1 else cand_t  # (3,) or one per pixel (3, M)
    p -= pose.t[:, None]  # into the capture camera: (points - t_cap) @ R_cap
    p = pose.R.T @ p
    x, y, z = p[0], p[1], p[2]
    front = valid & (z > 1e-9)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        u = intr.fx * x
        u /= z
        u += intr.cx
        v = intr.fy * y
        v /= z
        v += intr.cy
    in_frame = front & (u >= -0.5)
    in_frame &= u < w - 0.5
    in_frame &= v >= -0.5
    in_frame &= v < h - 0.5
    idx = np.flatnonzero(in_frame)
    unseen = valid
    if idx.size:
        uc = np.clip(u[idx], 0.0, w - 1.0)
        vc = np.clip(v[idx], 0.0, h - 1.0)
        c0 = np.minimum(uc.astype(np.int64), max(w - 2, 0))  # uc >= 0: truncation is floor
        r0 = np.minimum(vc.astype(np.int64), max(h - 2, 0))
        xi, yi, zi = x[idx], y[idx], z[idx]
        d = xi * xi
        d += yi * yi
        d += zi * zi
        np.sqrt(d, out=d)  # np.linalg.norm's sqrt((x^2 + y^2) + z^2)
        tol = tol_m + tol_rel * d
        # seen by the first corner's nearest-of-four test: most points, and decided
        f00 = r0 * w
        f00 += c0
        diff = d - cap[f00]
        np.abs(diff, out=diff)
        ok = cap_valid[f00] & (diff <= tol)
        rest = np.flatnonzero(~ok)
        if rest.size:  # the full test on the others (the first corner again, for the bilinear)
            uc, vc, c0, r0, d, tol, zi = (a[rest] for a in (uc, vc, c0, r0, d, tol, zi))
            ok[rest] = seen_in_frame(uc, vc, c0, r0, d, tol, zi, w, h, tables)
        unseen[idx[ok]] = False
    return unseen


def seen_in_frame(
    uc: F64,
    vc: F64,
    c0: np.ndarray,
    r0: np.ndarray,
    d: F64,
    tol: F64,
    zi: F64,
    w: int,
    h: int,
    tables: tuple[F64, Bool, F64],
) -> Bool:
    """:func:`reproject`'s bilinear and nearest-of-four test of in-frame points."""
    cap, cap_valid, inv_z = tables
    c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
    fu, fv = uc - c0, vc - r0
    gu, gv = 1 - fu, 1 - fv
    r0 = r0 * w
    r1 *= w
    ok = np.zeros(d.size, bool)
    all_valid = np.ones(d.size, bool)
    iz = np.zeros(d.size)
    for rr, cc, wt in ((r0, c0, gu * gv), (r0, c1, fu * gv), (r1, c0, gu * fv), (r1, c1, fu * fv)):
        flat = rr + cc
        cv = cap_valid[flat]
        all_valid &= cv
        wt *= inv_z[flat]
        iz += wt
        diff = d - cap[flat]
        np.abs(diff, out=diff)
        ok |= cv & (diff <= tol)  # nearest-of-four
    with np.errstate(divide="ignore", invalid="ignore"):
        pred = np.where(all_valid & (iz > 0), d / (iz * zi), np.inf)  # ray distance at (u, v)
    pred = d - pred
    np.abs(pred, out=pred)
    ok |= pred <= tol
    return ok
