"""From the candidates' unseen counts to the Goto and Lookat pixels.

Paper ("Inferring the Goto and Lookat pixels"): w = N^2 / sum N^2, Goto = sum w p,
Lookat = sum w m; if no candidate exposes at least ``non_exposing_fraction`` of the
image, both are the pixel of maximum depth (in the 2D mode, of the centre row: the paper's
2D labels lie on a 1 x k line, see ``[labels] fallback_2d``). The density audit's dense label (the
candidate with the largest N) lives here too, beside the sparse one it is compared with.
"""

from __future__ import annotations

import numpy as np

from datafactory.camera import Intrinsics
from datafactory.types import F32, F64

FAR_FROM_CENTRE_PX = 20.0
"""A Goto pixel farther than this from the image centre counts as "spread" in the stats."""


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


def deepest_on_row(depth_m: F32, y: float) -> F32:
    """(2,) float32 (x, y): the deepest pixel of the row through ``y`` (rounded half up; no
    hit is deepest), at height ``y`` itself."""
    row = int(np.clip(np.floor(y + 0.5), 0, depth_m.shape[0] - 1))
    x = deepest_pixel(np.asarray(depth_m)[row : row + 1])[0]
    return np.array([x, y], np.float32)


def fallback_pixel(depth_m: F32, fallback_row: float | None) -> F32:
    """The non-exposing fallback: the deepest pixel of the image, or of the row through
    ``fallback_row`` (the 2D mode's centre row) when it is given."""
    if fallback_row is None:
        return deepest_pixel(depth_m)
    return deepest_on_row(depth_m, fallback_row)


def goto_lookat(
    counts: np.ndarray,
    centroids: F32,
    pixels: F32,
    depth_m: F32,
    hw: tuple[int, int],
    non_exposing_fraction: float,
    fallback_row: float | None = None,
    exposure: np.ndarray | None = None,
) -> tuple[F32, F32, bool]:
    """Goto and Lookat pixels from the candidates' unseen counts.

    Parameters
    ----------
    counts : (K,) unseen pixels per candidate (0 for invalid ones).
    centroids : (K, 2) (x, y) centroid of each candidate's unseen pixels (ignored where count is 0).
    pixels : (K, 2) (x, y) candidate pixels.
    depth_m : (H, W) capture depth, for the non-exposing fallback.
    hw : (H, W) of the candidate images.
    non_exposing_fraction : a candidate exposes when N / (H W) reaches this.
    fallback_row : the fallback's row (y, pixels), or None for the whole image.
    exposure : (K,) unseen *pixels* per candidate, for the non-exposing test, when
        ``counts`` counts something else (``[labels] count = "voxels"``); None: ``counts``.

    Returns
    -------
    goto : (2,) float32; lookat : (2,) float32; non_exposing : bool.
    """
    n = np.asarray(counts, dtype=np.float64)
    e = n if exposure is None else np.asarray(exposure, dtype=np.float64)
    exposing = e / float(hw[0] * hw[1]) >= non_exposing_fraction
    if not exposing.any() or n.sum() == 0:
        p = fallback_pixel(depth_m, fallback_row)
        return p, p.copy(), True
    w = weights(n)
    m = np.where(w[:, None] > 0, np.asarray(centroids, np.float64), 0.0)
    goto = (w[:, None] * np.asarray(pixels, np.float64)).sum(axis=0)
    lookat = (w[:, None] * m).sum(axis=0)
    return goto.astype(np.float32), lookat.astype(np.float32), False


def dense_label(
    counts: np.ndarray,
    centroids: F32,
    pixels: F32,
    depth_m: F32,
    hw: tuple[int, int],
    non_exposing_fraction: float,
    fallback_row: float | None = None,
) -> tuple[F32, F32, bool]:
    """The paper's dense label: the candidate with the largest N (first on ties), its pixel
    as Goto and its unseen centroid as Lookat; the deepest pixel when it does not expose."""
    n = np.asarray(counts)
    best = int(np.argmax(n))
    if n[best] == 0 or n[best] / float(hw[0] * hw[1]) < non_exposing_fraction:
        p = fallback_pixel(depth_m, fallback_row)
        return p, p.copy(), True
    return (
        np.asarray(pixels[best], np.float32).copy(),
        np.asarray(centroids[best], np.float32).copy(),
        False,
    )


def goto_spread(goto: F32, intr: Intrinsics) -> dict[str, float]:
    """How far Goto pixels spread: std of x and y (pixels), and the share farther than
    :data:`FAR_FROM_CENTRE_PX` from the image centre (cx, cy)."""
    g = np.asarray(goto, np.float64).reshape(-1, 2)
    if len(g) == 0:
        return {"goto_std_x_px": 0.0, "goto_std_y_px": 0.0, "goto_far_from_centre_fraction": 0.0}
    r = np.hypot(g[:, 0] - intr.cx, g[:, 1] - intr.cy)
    return {
        "goto_std_x_px": float(g[:, 0].std()),
        "goto_std_y_px": float(g[:, 1].std()),
        "goto_far_from_centre_fraction": float(np.mean(r > FAR_FROM_CENTRE_PX)),
    }
