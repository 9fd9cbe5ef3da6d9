"""Goto and Lookat labels of a shard's captures (`datafactory label`).

The labelling method is ``[labels] method``, looked up in :data:`datafactory.labels.LABELLERS`;
labels draw nothing at random.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from datafactory.camera import Intrinsics
from datafactory.labels import LabelConfig, label_sample
from datafactory.labels.weighting import goto_spread
from datafactory.render.base import Renderer
from datafactory.stages.candidates import candidate_pixels
from datafactory.stages.capture import Capture


def label_capture(
    renderer: Renderer,
    intr: Intrinsics,
    cap: Capture,
    cfg: LabelConfig,
    progress: Callable[[int], None] | None = None,
) -> tuple[dict[str, np.ndarray], dict]:
    """Labels of every sample of a shard's capture.

    Returns
    -------
    arrays : ``goto`` (N, 2) f32, ``lookat`` (N, 2) f32, ``unseen_count`` (N, K) i32,
        ``unseen_centroid`` (N, K, 2) f32 (NaN where 0), ``candidate_valid`` (N, K) bool,
        ``non_exposing`` (N,) bool, ``blocked`` (N,) bool (no candidate valid: every
        move of the grid would collide), ``candidate_pixels`` (K, 2) f32, and
        ``unseen_pixels`` (N, K) i32 when ``[labels] count = "voxels"``, and
        ``candidate_rgb`` (N, K, H, W, 3) u8 when ``[labels].store_candidate_rgb``.
    stats : means of the painter's counts, the non-exposing rate and the Goto spread.
    """
    pixels = candidate_pixels(intr, *cfg.labels.grid)
    n = len(cap.pose)
    labels = []
    for i in range(n):
        labels.append(label_sample(renderer, intr, cap.depth_m[i], cap.pose[i], cfg))
        if progress:
            progress(1)
    k = len(pixels)
    arrays: dict[str, np.ndarray] = {
        "goto": np.array([s.goto for s in labels], np.float32).reshape(n, 2),
        "lookat": np.array([s.lookat for s in labels], np.float32).reshape(n, 2),
        "unseen_count": np.array([s.unseen_count for s in labels], np.int32).reshape(n, k),
        "unseen_centroid": np.array([s.unseen_centroid for s in labels], np.float32).reshape(
            n, k, 2
        ),
        "candidate_valid": np.array([s.candidate_valid for s in labels], bool).reshape(n, k),
        "non_exposing": np.array([s.non_exposing for s in labels], bool).reshape(n),
        "blocked": np.array([s.blocked for s in labels], bool).reshape(n),
        "candidate_pixels": pixels,
    }
    if cfg.labels.count == "voxels":
        arrays["unseen_pixels"] = np.array([s.unseen_pixels for s in labels], np.int32).reshape(
            n, k
        )
    if cfg.labels.store_candidate_rgb:
        arrays["candidate_rgb"] = np.array([s.candidate_rgb for s in labels], np.uint8).reshape(
            n, k, *intr.shape, 3
        )

    def mean(values: list[int]) -> float:
        return float(np.mean(values)) if values else 0.0

    stats = {
        "mean_kept_triangles": mean([s.kept_triangles for s in labels]),
        "mean_culled_triangles": mean([s.culled_triangles for s in labels]),
        "mean_splat_points": mean([s.splat_points for s in labels]),
        "non_exposing_rate": float(arrays["non_exposing"].mean()) if n else 0.0,
        "blocked_rate": float(arrays["blocked"].mean()) if n else 0.0,
        "candidate_valid_rate": float(arrays["candidate_valid"].mean()) if n else 0.0,
        **goto_spread(arrays["goto"], intr),
    }
    return arrays, stats
