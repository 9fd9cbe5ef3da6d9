"""The paint labeller by full renders: :func:`~datafactory.stages.paint.paint`, one full
render per valid candidate and :func:`~datafactory.stages.count.count_unseen` (a full
sRGB -> CIELAB conversion) of every candidate image. It is the paint method's
definition, the reference :class:`~datafactory.labels.paint_fast.PaintFast` is tested
against, and a feature: the one paint labeller that can store the candidate images
(``[labels] store_candidate_rgb = true`` selects it).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.labels.base import CandidatePlan, LabelConfig, Unseen
from datafactory.render.base import PAINT_RGB, Renderer
from datafactory.stages.count import count_unseen
from datafactory.stages.paint import paint
from datafactory.types import F32


@dataclass(frozen=True)
class PaintRender:
    """Paint, render every valid candidate, count pixels far (ΔE) from paint red."""

    stores_candidate_rgb: bool = True

    def unseen(
        self,
        renderer: Renderer,
        intr: Intrinsics,
        depth_m: F32,
        pose: Pose,
        cands: CandidatePlan,
        cfg: LabelConfig,
    ) -> Unseen:
        lab = cfg.labels
        pm = paint(depth_m, intr, pose, lab)
        overlay = renderer.make_overlay(pm.vertices, pm.faces)
        k = len(cands.pixels)
        cand_rgb = np.zeros((k, *intr.shape, 3), np.uint8) if lab.store_candidate_rgb else None
        pixels = []
        for i in cands.todo:
            frame = renderer.render(intr, Pose(cands.poses[i]), overlay)
            u = count_unseen(frame.rgb, frame.depth_m > 0, PAINT_RGB, lab.delta_e_threshold)
            pixels.append(np.flatnonzero(u.mask))
            if cand_rgb is not None:
                cand_rgb[i] = frame.rgb
        return Unseen(pixels, cand_rgb, pm.kept_triangles, pm.culled_triangles, pm.splat_points)
