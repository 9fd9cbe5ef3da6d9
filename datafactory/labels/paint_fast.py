"""The fast paint labeller: the reference's unseen pixels from one batched query per sample.

:class:`~datafactory.labels.paint_render.PaintRender` renders every valid candidate
in full (scene cast, procedural albedo and shading of all 50k pixels, paint cast,
compositing) and converts every pixel to CIELAB. A pixel is *unseen* when its ray hits
the scene, it is not painted, and its shaded colour is more than the ΔE threshold from
paint red. This module computes exactly that set, with less work:

- the candidates of a sample share the capture's orientation, so their ray
  directions are one table; all candidates' rays go to the backend's
  :meth:`~datafactory.render.base.Renderer.unpainted_hits` in one call (in chunks of
  :data:`MAX_RAYS_PER_CALL`), which amortises the per-call cost and lets the backend use
  its threads in-process;
- the paint BVH holds only the triangles some candidate ray can reach
  (:func:`~datafactory.labels.frustum.reachable_faces`), on a backend that builds one
  (:attr:`~datafactory.render.base.Renderer.culls_overlay`);
- only pixels that hit the scene and are not painted are shaded (painted pixels are
  red whatever their shade, so their ΔE is 0, never above a positive threshold);
- ΔE > threshold is looked up in a per-process table over the 2^24 sRGB colours,
  filled lazily with :func:`~datafactory.stages.count.delta_e` itself (exact by
  construction).

Every arithmetic step that decides a pixel repeats the reference's own expressions
on the same float32/float64 values (ray directions, paint limit, hit point,
shading, rounding), so the labels are identical, not close; tests/labels/
test_equal_to_reference.py checks equality against the reference. The one caveat is
BLAS: the shading's normal-light dot product and skimage's RGB->XYZ matrix product
run on sub-arrays here, whose rounding could in principle differ by one ulp from
the full-image products, which changes a label only if a colour's ΔE lies within
~1e-12 of the threshold or a shade sits on a rounding midpoint.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.labels.base import CandidatePlan, LabelConfig, Unseen
from datafactory.labels.frustum import reachable_faces
from datafactory.render.base import PAINT_RGB, PaintOverlay, Renderer, Views
from datafactory.stages.count import far_from_paint
from datafactory.stages.paint import paint
from datafactory.types import F64

MAX_RAYS_PER_CALL = 460_000
"""Rays per backend call: nine 224x224 candidates, ~25 MB of rays and results; bounds
memory at K = 81 (the dense audit)."""


def unseen_pixels(
    renderer: Renderer,
    overlay: PaintOverlay,
    intr: Intrinsics,
    pose: Pose,
    origins: F64,
    threshold: float,
) -> list[np.ndarray]:
    """Unseen pixels of candidate views that share ``pose``'s orientation.

    Parameters
    ----------
    overlay : the sample's paint overlay (``renderer.make_overlay``).
    pose : the capture pose; only its rotation is used.
    origins : (C, 3) float64 world positions of the candidate cameras.
    threshold : ΔE above which a pixel is not paint.

    Returns
    -------
    One (n_c,) int64 array of flat pixel indices (ascending) per candidate.
    """
    n = intr.height * intr.width
    c = len(origins)
    out: list[np.ndarray] = []
    # Exactly the reference's directions (Renderer.render), bit for bit.
    views = Views(intr, pose.R, np.asarray(origins, np.float64))
    dirs = views.dirs
    per_call = max(1, MAX_RAYS_PER_CALL // n)
    for g0 in range(0, c, per_call):
        part = views.take(slice(g0, g0 + per_call))
        org = part.origins
        g = len(org)
        cand, sub = renderer.unpainted_hits(overlay, part)
        gi, pix = np.divmod(cand, n)
        if cand.size:
            points = org[gi] + dirs[pix] * sub.t_m[:, None].astype(np.float64)
            rgb = np.clip(np.rint(renderer.shade(points, sub) * 255.0), 0, 255).astype(np.uint8)
            far = far_from_paint(rgb, PAINT_RGB, threshold)
            gi, pix = gi[far], pix[far]
        # ascending flat index: candidate-major, row-major within a candidate
        bounds = np.searchsorted(gi, np.arange(g + 1))
        out += [pix[bounds[j] : bounds[j + 1]] for j in range(g)]
    return out


@dataclass(frozen=True)
class PaintFast:
    """The reference's labels (exactly) from one batched, frustum-culled query per sample."""

    stores_candidate_rgb: bool = False

    def unseen(
        self,
        renderer: Renderer,
        intr: Intrinsics,
        depth_m: np.ndarray,
        pose: Pose,
        cands: CandidatePlan,
        cfg: LabelConfig,
    ) -> Unseen:
        pm = paint(depth_m, intr, pose, cfg.labels)
        idx = cands.todo
        pixels: list[np.ndarray] = []
        if idx.size:
            origins = cands.poses[idx, :3, 3]
            faces = pm.faces
            if renderer.culls_overlay:  # the same labels either way (frustum.py)
                faces = faces[reachable_faces(pm.vertices, faces, intr, pose, origins)]
            overlay = renderer.make_overlay(pm.vertices, faces)
            pixels = unseen_pixels(
                renderer, overlay, intr, pose, origins, cfg.labels.delta_e_threshold
            )
        return Unseen(pixels, None, pm.kept_triangles, pm.culled_triangles, pm.splat_points)
