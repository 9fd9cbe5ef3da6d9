"""Unseen surface voxels instead of unseen pixels (``[labels] count = "voxels"``).

A labeller gives each valid candidate's unseen pixels. The paper counts them: N is a
pixel count, so a wall 1 m away outweighs a room 5 m away that shows as much new
surface in a 25th of the pixels. The flights measure exposure in surface voxels seen
(:mod:`datafactory.flights.voxels`); counting the distinct voxels the unseen pixels'
surface points fall in gives N in that unit, from the same one capture (nothing is
remembered between captures, so a one-image model can still learn the labels).

:func:`voxel_count` is the definition on given surface points; :func:`unseen_voxels`
finds those points for all candidates of a sample with one cast of only their unseen
pixels' rays (the candidates share the capture's orientation, so one direction table).
"""

from __future__ import annotations

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.render.base import Renderer
from datafactory.types import F32, F64, I32


def voxel_keys(points: F64, voxel_m: float) -> np.ndarray:
    """(N, 3) int64 cell of each world point in a grid of ``voxel_m`` whose cells are
    *centred* on multiples of ``voxel_m`` (a plane at a multiple lies mid-cell)."""
    return np.floor(np.asarray(points, np.float64) / voxel_m + 0.5).astype(np.int64)


def voxel_count(pix: np.ndarray, points: F64, width: int, voxel_m: float) -> tuple[int, F32]:
    """N and centroid of one candidate's unseen pixels, counted in voxels.

    Parameters
    ----------
    pix : (n,) flat pixel indices (row-major) of the unseen pixels.
    points : (n, 3) float64 world surface point of each (rows of ``pix``'s order).
    width : image width, for the (x, y) of a flat index.

    Returns
    -------
    The number of distinct cells, and the (2,) float32 (x, y) mean over cells of each
    cell's mean pixel (every pixel weighted 1 / its cell's pixel count); 0 and NaN when
    ``pix`` is empty.
    """
    if pix.size == 0:
        return 0, np.full(2, np.nan, np.float32)
    _, inv, per = np.unique(
        voxel_keys(points, voxel_m), axis=0, return_inverse=True, return_counts=True
    )
    wt = 1.0 / per[inv.reshape(-1)]
    rows, cols = np.divmod(pix, width)
    c = np.array([np.average(cols, weights=wt), np.average(rows, weights=wt)], np.float32)
    return int(per.size), c


def unseen_voxels(
    renderer: Renderer,
    intr: Intrinsics,
    pose: Pose,
    origins: F64,
    pixels: list[np.ndarray],
    voxel_m: float,
) -> tuple[I32, F32]:
    """Voxel counts and centroids of candidates that share ``pose``'s orientation.

    Parameters
    ----------
    origins : (C, 3) float64 world positions of the candidate cameras.
    pixels : one (n_c,) array of unseen flat pixel indices per candidate.

    Returns
    -------
    (C,) int32 counts and (C, 2) float32 centroids (NaN where the count is 0). A ray
    that misses (no surface behind an unseen pixel) adds nothing.
    """
    c = len(origins)
    counts = np.zeros(c, np.int32)
    centroids = np.full((c, 2), np.nan, np.float32)
    sizes = np.array([p.size for p in pixels], np.int64)
    if c == 0 or sizes.sum() == 0:
        return counts, centroids
    dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
    org = np.repeat(np.asarray(origins, np.float64), sizes, axis=0)
    d = dirs[np.concatenate(pixels)]
    rays = np.concatenate([org, d], axis=1).astype(np.float32)
    t = renderer.caster().cast_t(rays).astype(np.float64)
    points = org + d * t[:, None]
    bounds = np.concatenate([[0], np.cumsum(sizes)])
    for j in range(c):
        sl = slice(bounds[j], bounds[j + 1])
        hit = np.isfinite(t[sl])
        counts[j], centroids[j] = voxel_count(pixels[j][hit], points[sl][hit], intr.width, voxel_m)
    return counts, centroids
