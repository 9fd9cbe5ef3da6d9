"""Frustum culling shared by the labellers: the triangles some candidate ray can reach.

Dropping the triangles no candidate ray can hit leaves every ray's closest hit, and its
float32 distance, unchanged, and makes the BVH built for the candidates smaller.
"""

from __future__ import annotations

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.types import F64, Bool

ABS_MARGIN_M = 1e-4
"""Float32 slack of :func:`reachable_faces`'s plane tests, besides its pixel margin."""


def reachable_faces(
    vertices: F64,
    faces: np.ndarray,
    intr: Intrinsics,
    pose: Pose,
    origins: F64,
    margin_px: float = 1.0,
) -> Bool:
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
        group = off[g0 : g0 + 12]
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
