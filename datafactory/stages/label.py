"""Goto and Lookat labels (`datafactory label`): paint, render K candidates, count, weigh.

This is the REFERENCE labeller: :func:`~datafactory.stages.paint.paint_reference`, one
full render per valid candidate and :func:`~datafactory.stages.count.count_unseen` on
every candidate image. Faster implementations are checked against it.

Paper ("Inferring the Goto and Lookat pixels"): w = N^2 / sum N^2, Goto = sum w p,
Lookat = sum w m; if no candidate exposes at least ``non_exposing_fraction`` of the
image, both are the pixel of maximum depth.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.errors import ManifestError
from datafactory.manifest import Manifest
from datafactory.render.base import PAINT_RGB, Renderer
from datafactory.stages.candidates import candidate_pixels, plan_candidates
from datafactory.stages.capture import Capture
from datafactory.stages.count import count_unseen
from datafactory.stages.paint import paint_reference
from datafactory.types import F32, F64, I32, U8, Bool

FAR_FROM_CENTRE_PX = 20.0
"""A Goto pixel farther than this from the image centre counts as "spread" in the stats."""


@dataclass(frozen=True)
class SampleLabels:
    """Labels of one capture (K candidates).

    goto, lookat : (2,) float32 pixels (x right, y down).
    non_exposing : no candidate exposed enough; goto = lookat = deepest pixel.
    unseen_count : (K,) int32, 0 for invalid candidates.
    unseen_centroid : (K, 2) float32 (x, y), NaN where the count is 0.
    candidate_valid : (K,) bool.
    candidate_rgb : (K, H, W, 3) uint8 candidate renders (black where invalid), or None.
    kept_triangles, culled_triangles, splat_points : from the painter.
    """

    goto: F32
    lookat: F32
    non_exposing: bool
    unseen_count: I32
    unseen_centroid: F32
    candidate_valid: Bool
    candidate_rgb: U8 | None
    kept_triangles: int
    culled_triangles: int
    splat_points: int


def weights(counts: np.ndarray) -> F64:
    """(K,) float64 w = N^2 / sum N^2 (the paper's squared share); all zeros when sum N = 0."""
    n = np.asarray(counts, dtype=np.float64)
    sq = n * n
    s = sq.sum()
    return sq / s if s > 0 else np.zeros_like(sq)


def deepest_pixel(depth_m: F32) -> F32:
    """(2,) float32 (x, y) of the maximum depth; no hit (0) is open space, deeper than any hit.

    Ties go to the first pixel in row-major order.
    """
    d = np.asarray(depth_m, dtype=np.float64)
    d = np.where(d > 0, d, np.inf)
    r, c = np.unravel_index(int(np.argmax(d)), d.shape)
    return np.array([c, r], np.float32)


def goto_lookat(counts: np.ndarray, centroids: F32, pixels: F32, depth_m: F32, hw: tuple[int, int],
                non_exposing_fraction: float) -> tuple[F32, F32, bool]:
    """Goto and Lookat pixels from the candidates' unseen counts.

    Parameters
    ----------
    counts : (K,) unseen pixels per candidate (0 for invalid ones).
    centroids : (K, 2) (x, y) centroid of each candidate's unseen pixels (ignored where count is 0).
    pixels : (K, 2) (x, y) candidate pixels.
    depth_m : (H, W) capture depth, for the non-exposing fallback.
    hw : (H, W) of the candidate images.
    non_exposing_fraction : a candidate exposes when N / (H W) reaches this.

    Returns
    -------
    goto : (2,) float32; lookat : (2,) float32; non_exposing : bool.
    """
    n = np.asarray(counts, dtype=np.float64)
    exposing = n / float(hw[0] * hw[1]) >= non_exposing_fraction
    if not exposing.any() or n.sum() == 0:
        p = deepest_pixel(depth_m)
        return p, p.copy(), True
    w = weights(n)
    m = np.where(w[:, None] > 0, np.asarray(centroids, np.float64), 0.0)
    goto = (w[:, None] * np.asarray(pixels, np.float64)).sum(axis=0)
    lookat = (w[:, None] * m).sum(axis=0)
    return goto.astype(np.float32), lookat.astype(np.float32), False


def _check_method(man: Manifest) -> None:
    if man.labels.method not in ("paint", "geometric"):
        raise ManifestError(
            f"[labels].method = {man.labels.method!r}: not implemented by the label stage; "
            "accepted here: 'paint', 'geometric'"
        )


def label_sample(renderer: Renderer, intr: Intrinsics, rgb: U8, depth_m: F32, pose: F64 | Pose,
                 man: Manifest) -> SampleLabels:
    """Labels of one capture (reference: paint, render every valid candidate, count).

    Parameters
    ----------
    rgb : (H, W, 3) uint8 capture (not needed by the paint method).
    depth_m : (H, W) float32, metres along the pixel ray, 0 = no hit.
    pose : (4, 4) T_world_cam of the capture, or a :class:`Pose`.
    """
    _check_method(man)
    if man.labels.method == "geometric":  # exact visibility, no paint (stages/visibility.py)
        from datafactory.stages.visibility import label_sample_geometric

        return label_sample_geometric(renderer, intr, depth_m, pose, man)
    cfg = man.labels
    pose = pose if isinstance(pose, Pose) else Pose(pose)
    pixels, valid, poses = plan_candidates(depth_m, intr, pose, man)
    k = len(pixels)

    pm = paint_reference(depth_m, intr, pose, cfg)
    overlay = renderer.make_overlay(pm.vertices, pm.faces)
    counts = np.zeros(k, np.int32)
    centroids = np.full((k, 2), np.nan, np.float32)
    cand_rgb = np.zeros((k, *intr.shape, 3), np.uint8) if cfg.store_candidate_rgb else None
    for i in np.flatnonzero(valid):
        frame = renderer.render(intr, Pose(poses[i]), overlay)
        u = count_unseen(frame.rgb, frame.depth_m > 0, PAINT_RGB, cfg.delta_e_threshold)
        counts[i] = u.count
        centroids[i] = u.centroid
        if cand_rgb is not None:
            cand_rgb[i] = frame.rgb
    goto, lookat, non_exp = goto_lookat(counts, centroids, pixels, depth_m, intr.shape,
                                        cfg.non_exposing_fraction)
    return SampleLabels(goto, lookat, non_exp, counts, centroids, valid, cand_rgb,
                        pm.kept_triangles, pm.culled_triangles, pm.splat_points)


def goto_spread(goto: F32, intr: Intrinsics) -> dict[str, float]:
    """How far Goto pixels spread: std of x and y (pixels), and the share farther than
    :data:`FAR_FROM_CENTRE_PX` from the image centre (cx, cy)."""
    g = np.asarray(goto, np.float64).reshape(-1, 2)
    if len(g) == 0:
        return {"goto_std_x_px": 0.0, "goto_std_y_px": 0.0, "goto_far_from_centre_fraction": 0.0}
    r = np.hypot(g[:, 0] - intr.cx, g[:, 1] - intr.cy)
    return {"goto_std_x_px": float(g[:, 0].std()), "goto_std_y_px": float(g[:, 1].std()),
            "goto_far_from_centre_fraction": float(np.mean(r > FAR_FROM_CENTRE_PX))}


def label_capture(renderer: Renderer, intr: Intrinsics, cap: Capture, man: Manifest, shard_id: int,
                  progress: Callable[[int], None] | None = None) -> tuple[dict[str, np.ndarray], dict]:
    """Labels of every sample of a shard's capture.

    Labels draw nothing at random, so ``shard_id`` only names the shard in errors.

    Returns
    -------
    arrays : ``goto`` (N, 2) f32, ``lookat`` (N, 2) f32, ``unseen_count`` (N, K) i32,
        ``unseen_centroid`` (N, K, 2) f32 (NaN where 0), ``candidate_valid`` (N, K) bool,
        ``non_exposing`` (N,) bool, ``candidate_pixels`` (K, 2) f32, and
        ``candidate_rgb`` (N, K, H, W, 3) u8 when ``[labels].store_candidate_rgb``.
    stats : means of the painter's counts, the non-exposing rate and the Goto spread.
    """
    _check_method(man)
    kx, ky = man.labels.grid
    pixels = candidate_pixels(intr, kx, ky)
    n = len(cap.pose)
    # The paint method's fast path (stages/label_fast.py) gives label_sample's labels exactly.
    from datafactory.stages.label_fast import label_sample_fast

    labels = []
    for i in range(n):
        labels.append(label_sample_fast(renderer, intr, cap.rgb[i], cap.depth_m[i], cap.pose[i], man))
        if progress:
            progress(1)
    k = len(pixels)
    arrays: dict[str, np.ndarray] = {
        "goto": np.array([s.goto for s in labels], np.float32).reshape(n, 2),
        "lookat": np.array([s.lookat for s in labels], np.float32).reshape(n, 2),
        "unseen_count": np.array([s.unseen_count for s in labels], np.int32).reshape(n, k),
        "unseen_centroid": np.array([s.unseen_centroid for s in labels], np.float32).reshape(n, k, 2),
        "candidate_valid": np.array([s.candidate_valid for s in labels], bool).reshape(n, k),
        "non_exposing": np.array([s.non_exposing for s in labels], bool).reshape(n),
        "candidate_pixels": pixels,
    }
    if man.labels.store_candidate_rgb:
        arrays["candidate_rgb"] = np.array([s.candidate_rgb for s in labels], np.uint8).reshape(
            n, k, *intr.shape, 3)

    def mean(attr: str) -> float:
        return float(np.mean([getattr(s, attr) for s in labels])) if labels else 0.0

    stats = {
        "mean_kept_triangles": mean("kept_triangles"),
        "mean_culled_triangles": mean("culled_triangles"),
        "mean_splat_points": mean("splat_points"),
        "non_exposing_rate": float(arrays["non_exposing"].mean()) if n else 0.0,
        "candidate_valid_rate": float(arrays["candidate_valid"].mean()) if n else 0.0,
        **goto_spread(arrays["goto"], intr),
    }
    return arrays, stats
