"""The fast paint labeller: the reference's labels from one batched ray cast per sample.

:func:`~datafactory.stages.label.label_sample` (the reference) renders every valid
candidate in full (scene cast, procedural albedo and shading of all 50k pixels, paint
cast, compositing) and converts every pixel to CIELAB. A pixel is *unseen* when its
ray hits the scene, it is not painted, and its shaded colour is more than the ΔE
threshold from paint red. This module computes exactly that set, with less work:

- the candidates of a sample share the capture's orientation, so their ray
  directions are one table; all candidates' rays go to the scene and paint BVHs in
  one call each (in chunks of :data:`MAX_RAYS_PER_CALL`), which amortises the
  per-call cost and lets the backend use its threads in-process;
- only pixels that hit the scene and are not painted are shaded (painted pixels are
  red whatever their shade, so their ΔE is 0, never above a positive threshold);
- ΔE > threshold is looked up in a per-process table over the 2^24 sRGB colours,
  filled lazily with :func:`~datafactory.stages.count.delta_e` itself (exact by
  construction).

Every arithmetic step that decides a pixel repeats the reference's own expressions
on the same float32/float64 values (ray directions, paint limit, hit point,
shading, rounding), so the labels are identical, not close; tests/stages/
test_label_fast.py checks equality against the reference. The one caveat is
BLAS: the shading's normal-light dot product and skimage's RGB->XYZ matrix product
run on sub-arrays here, whose rounding could in principle differ by one ulp from
the full-image products, which changes a label only if a colour's ΔE lies within
~1e-12 of the threshold or a shade sits on a rounding midpoint.
"""

from __future__ import annotations

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.manifest import Manifest
from datafactory.render.base import PAINT_RGB, Hits, Renderer
from datafactory.stages.candidates import plan_candidates
from datafactory.stages.count import delta_e
from datafactory.stages.paint import paint_reference
from datafactory.types import F32, F64, U8, Bool

MAX_RAYS_PER_CALL = 460_000
"""Rays per backend call: nine 224x224 candidates, ~25 MB of rays and results; bounds
memory at K = 81 (the dense audit)."""

ABS_MARGIN_M = 1e-4
"""Float32 slack of :func:`reachable_faces`'s plane tests, besides its pixel margin."""

_LUTS: dict[tuple[tuple[int, int, int], float], np.ndarray] = {}


def far_from_paint(rgb_u8: U8, paint_rgb: tuple[int, int, int], threshold: float) -> Bool:
    """(N,) bool: ΔE(colour, paint) > threshold for (N, 3) uint8 colours, via a cached table.

    The table (2^24 int8, 16 MiB per process: -1 unknown, 0 near, 1 far) is filled
    with :func:`~datafactory.stages.count.delta_e` for the colours first met, so an
    entry is the reference's own answer for that colour.
    """
    key = (tuple(int(c) for c in paint_rgb), float(threshold))
    lut = _LUTS.get(key)
    if lut is None:
        lut = np.full(1 << 24, -1, np.int8)
        _LUTS[key] = lut
    c = np.asarray(rgb_u8, np.uint8).reshape(-1, 3)
    code = (c[:, 0].astype(np.int32) << 16) | (c[:, 1].astype(np.int32) << 8) | c[:, 2].astype(np.int32)
    got = lut[code]
    unknown = got < 0
    if unknown.any():
        new = np.unique(code[unknown])
        cols = np.stack([new >> 16, (new >> 8) & 255, new & 255], axis=-1).astype(np.uint8)
        lut[new] = delta_e(cols, key[0]) > threshold
        got = lut[code]
    return got.astype(bool)


def reachable_faces(vertices: F64, faces: np.ndarray, intr: Intrinsics, pose: Pose, origins: F64,
                    margin_px: float = 1.0) -> Bool:
    """(F,) bool: triangles some candidate ray can hit.

    Every ray of a candidate at ``origins[i]`` (orientation ``pose.R``) lies inside the
    pyramid from that origin through the image's corner pixel centres. A triangle whose
    three vertices are all outside one face of that pyramid (widened by ``margin_px``,
    far above float32 rounding, plus :data:`ABS_MARGIN_M`), or all behind the camera, misses every one of that
    candidate's rays; dropping the triangles that do so for every candidate leaves each
    ray's closest paint hit unchanged, and makes the paint BVH smaller (often by half)
    to build and to traverse.
    """
    h, w = intr.shape
    lx0, lx1 = (-margin_px - intr.cx) / intr.fx, (w - 1 + margin_px - intr.cx) / intr.fx
    ly0, ly1 = (-margin_px - intr.cy) / intr.fy, (h - 1 + margin_px - intr.cy) / intr.fy
    f = np.asarray(faces)
    pc = np.asarray(vertices, np.float64) @ pose.R  # camera axes; shifted per candidate
    x0, y0, z0 = (np.ascontiguousarray(pc[:, i], np.float32) for i in range(3))
    off = (np.asarray(origins, np.float64) @ pose.R).astype(np.float32)
    outside = np.full(len(f), True)
    bits = np.empty(len(pc), np.uint8)
    f0, f1, f2 = (np.ascontiguousarray(f[:, i]) for i in range(3))
    # Each candidate's 5 bits go into one uint64 per vertex, 12 candidates a word, so the
    # three per-face gathers (the cost) happen once per 12 candidates, not per candidate.
    for g0 in range(0, len(off), 12):
        group = off[g0:g0 + 12]
        word = np.zeros(len(pc), np.uint64)
        for j, (ox, oy, oz) in enumerate(group):
            x, y, z = x0 - ox, y0 - oy, z0 - oz
            # one bit per pyramid face a vertex is outside of
            np.less_equal(z, -ABS_MARGIN_M, out=bits.view(bool))
            bits |= (x < lx0 * z - ABS_MARGIN_M).view(np.uint8) << 1
            bits |= (x > lx1 * z + ABS_MARGIN_M).view(np.uint8) << 2
            bits |= (y < ly0 * z - ABS_MARGIN_M).view(np.uint8) << 3
            bits |= (y > ly1 * z + ABS_MARGIN_M).view(np.uint8) << 4
            word |= bits.astype(np.uint64) << np.uint64(5 * j)
        both = word[f0] & word[f1] & word[f2]  # a face bit: all three vertices outside it
        anyface = both.copy()
        for k in range(1, 5):  # bit 5j: candidate j has some face all three are outside of
            anyface |= both >> np.uint64(k)
        every = np.uint64(sum(1 << (5 * j) for j in range(len(group))))
        outside &= (anyface & every) == every
    return ~outside


def _fast_path_supported(renderer: Renderer, man: Manifest) -> bool:
    # The paint test needs the backend's compositing tolerances; anything else renders.
    return (man.labels.method == "paint" and not man.labels.store_candidate_rgb
            and hasattr(renderer, "paint_tol_m") and hasattr(renderer, "paint_tol_rel")
            and hasattr(renderer, "shade"))


def _unpainted(renderer: Renderer, overlay, org: F64, dirs: F64) -> tuple[np.ndarray, Hits]:  # noqa: ANN001
    """Flat indices (ascending) of the rays of ``org`` x ``dirs`` that hit the scene
    (depth > 0) where paint does not win, and their hits."""
    fast = getattr(renderer, "unpainted_hits", None)
    if fast is not None:  # the backend's own query (render/raycast_batch.py)
        idx, t, prim, normal = fast(overlay, org, dirs)
        keep = t > 0
        return idx[keep], Hits(t[keep], prim[keep], normal[keep])
    g, n = len(org), len(dirs)
    d = np.broadcast_to(dirs, (g, n, 3))
    o = org[:, None, :]
    hits = renderer.cast(o, d)
    t = hits.t_m
    tp = overlay.cast_t(o, d)
    finite = np.isfinite(t)
    # The reference's compositing, same float32 expression: paint wins within tolerance.
    limit = np.where(finite, t + renderer.paint_tol_m + renderer.paint_tol_rel * t, np.inf)
    painted = np.isfinite(tp) & (tp <= limit)
    cand = np.flatnonzero(finite & (t > 0) & ~painted)
    return cand, Hits(t[cand], hits.prim[cand], hits.normal[cand])


def unseen_counts(renderer: Renderer, overlay, intr: Intrinsics, pose: Pose, origins: F64,  # noqa: ANN001
                  threshold: float) -> tuple[np.ndarray, F32]:
    """Unseen pixels of candidate views that share ``pose``'s orientation.

    Parameters
    ----------
    overlay : the sample's paint overlay (``renderer.make_overlay``).
    pose : the capture pose; only its rotation is used.
    origins : (C, 3) float64 world positions of the candidate cameras.
    threshold : ΔE above which a pixel is not paint.

    Returns
    -------
    counts : (C,) int32 unseen pixels; centroids : (C, 2) float32 (x, y), NaN where 0.
    """
    h, w = intr.shape
    n = h * w
    c = len(origins)
    counts = np.zeros(c, np.int32)
    centroids = np.full((c, 2), np.nan, np.float32)
    # Exactly the reference's directions (RaycastRenderer.render), bit for bit.
    dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
    per_call = max(1, MAX_RAYS_PER_CALL // n)
    for g0 in range(0, c, per_call):
        org = np.asarray(origins[g0:g0 + per_call], np.float64)
        g = len(org)
        cand, sub = _unpainted(renderer, overlay, org, dirs)
        if cand.size:
            gi, pix = np.divmod(cand, n)
            points = org[gi] + dirs[pix] * sub.t_m[:, None].astype(np.float64)
            rgb = np.clip(np.rint(renderer.shade(points, sub) * 255.0), 0, 255).astype(np.uint8)
            far = far_from_paint(rgb, PAINT_RGB, threshold)
            gi, pix = gi[far], pix[far]
            counts[g0:g0 + g] = np.bincount(gi, minlength=g)
            # np.nonzero order (row-major) within each candidate, as count_unseen sees it
            bounds = np.searchsorted(gi, np.arange(g + 1))
            for j in range(g):
                p = pix[bounds[j]:bounds[j + 1]]
                if p.size:
                    rows, cols = np.divmod(p, w)
                    centroids[g0 + j] = np.array([cols.mean(), rows.mean()], np.float32)
    return counts, centroids


def label_sample_fast(renderer: Renderer, intr: Intrinsics, rgb: U8, depth_m: F32, pose: F64 | Pose,
                      man: Manifest):  # noqa: ANN201 - SampleLabels (label.py imports us)
    """Labels of one capture, identical to :func:`~datafactory.stages.label.label_sample`.

    Falls back to the reference for the geometric method, for stored candidate images
    and for a backend without the raycast compositing settings.
    """
    from datafactory.stages.label import SampleLabels, goto_lookat, label_sample

    if not _fast_path_supported(renderer, man):
        return label_sample(renderer, intr, rgb, depth_m, pose, man)
    cfg = man.labels
    pose = pose if isinstance(pose, Pose) else Pose(pose)
    pixels, valid, poses = plan_candidates(depth_m, intr, pose, man)
    k = len(pixels)

    pm = paint_reference(depth_m, intr, pose, cfg)
    counts = np.zeros(k, np.int32)
    centroids = np.full((k, 2), np.nan, np.float32)
    idx = np.flatnonzero(valid)
    if idx.size:
        faces = pm.faces[reachable_faces(pm.vertices, pm.faces, intr, pose, poses[idx, :3, 3])]
        overlay = renderer.make_overlay(pm.vertices, faces)
        counts[idx], centroids[idx] = unseen_counts(renderer, overlay, intr, pose, poses[idx, :3, 3],
                                                    cfg.delta_e_threshold)
    goto, lookat, non_exp = goto_lookat(counts, centroids, pixels, depth_m, intr.shape,
                                        cfg.non_exposing_fraction)
    return SampleLabels(goto, lookat, non_exp, counts, centroids, valid, None,
                        pm.kept_triangles, pm.culled_triangles, pm.splat_points)
