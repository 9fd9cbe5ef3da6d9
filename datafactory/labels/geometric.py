"""The geometric labellers (``[labels] method = "geometric"``): unseen from exact visibility
(:mod:`datafactory.labels.visibility`) instead of paint, render and ΔE counting.

:class:`GeometricRender` renders each valid candidate's depth and calls
:func:`~datafactory.labels.visibility.geometric_unseen`; it is the definition, and the
geometric labeller that can store the candidate images (``store_candidate_rgb``).
:class:`Geometric` gives the same pixels (bit for bit at ``geometric_stride = 1``) with
less work: the candidates share the capture's orientation, so their rays are one
direction table and go to the backend in few casts (``cast_t_shared``, distances
only, in chunks of :data:`MAX_RAYS_PER_CALL`), against only the triangles a candidate
ray can reach (:data:`CULL_FACES`; as in the fast paint labeller, dropping triangles
no ray can hit leaves every ray's closest hit, and its float32 distance, unchanged);
the capture's side of the depth test is computed once per sample; the reprojection
runs on coordinate rows, without the unused outputs, and the full corner test only
on the points the first corner does not already show seen.

``geometric_stride`` > 1 (the default is 4) casts far fewer rays by adaptive sampling
(:func:`~datafactory.labels.adaptive.adaptive_unseen`): every cast pixel still gets the
exact test, but pixels inside a cell whose corners agree are filled, so labels are
within a measured tolerance of stride 1's, not equal (tests/labels/, BENCHMARKS.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.labels.adaptive import adaptive_unseen
from datafactory.labels.base import CandidatePlan, LabelConfig, Unseen
from datafactory.labels.frustum import reachable_faces
from datafactory.labels.visibility import capture_tables, geometric_unseen, unseen_at, unseen_pixels
from datafactory.render.base import Renderer, Views
from datafactory.types import F32, F64, Bool

MAX_RAYS_PER_CALL = 460_000
"""Candidate rays per backend cast: nine 224x224 candidates (one culled BVH per sample);
bounds memory at K = 81. Three per call measured the same within noise."""

CULL_FACES = True
"""Cast against the triangles some candidate ray can reach (``reachable_faces``), in a
BVH built per call: ~10% less traversal on the bench scenes."""


@dataclass(frozen=True)
class GeometricRender:
    """One depth render and :func:`geometric_unseen` per valid candidate (the definition)."""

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
        k = len(cands.pixels)
        cand_rgb = (
            np.zeros((k, *intr.shape, 3), np.uint8) if cfg.labels.store_candidate_rgb else None
        )
        pixels = []
        for i in cands.todo:
            cp = Pose(cands.poses[i])
            if cand_rgb is not None:
                frame = renderer.render(intr, cp)
                cand_rgb[i], cd = frame.rgb, frame.depth_m
            else:
                cd = renderer.render_depth(intr, cp)
            mask = geometric_unseen(
                cd, cp, depth_m, pose, intr, cfg.visibility_tol_m, cfg.visibility_tol_rel
            )
            pixels.append(np.flatnonzero(mask))
        return Unseen(pixels, cand_rgb)


@dataclass(frozen=True)
class Geometric:
    """Exact visibility by batched casts, adaptively sampled when ``geometric_stride`` > 1.

    ``stats``: when given, ``rays`` cast and candidate ``pixels`` are added to it (the bench).
    """

    stats: dict | None = field(default=None, compare=False)
    stores_candidate_rgb: bool = False

    def unseen(
        self,
        renderer: Renderer,
        intr: Intrinsics,
        depth_m: F32,
        pose: Pose,
        cands: CandidatePlan,
        cfg: LabelConfig,
    ) -> Unseen:
        todo = cands.todo
        if not todo.size:
            return Unseen([])
        h, w = intr.shape
        n = h * w
        poses, stats = cands.poses, self.stats
        # render_depth's directions: every candidate has the capture's rotation, bit for bit
        dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
        tables = capture_tables(depth_m, intr)
        faces: Bool | None = None
        if CULL_FACES:
            faces = reachable_faces(
                renderer.scene.vertices, renderer.scene.faces, intr, pose, poses[todo, :3, 3]
            )
            faces = None if faces.all() else faces
        tol_m, tol_rel = cfg.visibility_tol_m, cfg.visibility_tol_rel
        stride = cfg.labels.geometric_stride
        if stride > 1 and h >= 2 and w >= 2:

            def exact(t_j: F32, pix: np.ndarray, origin_rows: F64) -> Bool:
                return unseen_at(t_j, pix, origin_rows, pose, intr, tables, tol_m, tol_rel)

            masks, _ = adaptive_unseen(
                renderer.caster(faces),
                renderer.face_planes(),
                poses[todo, :3, 3],
                dirs.astype(np.float32),
                h,
                w,
                stride,
                exact,
                stats,
            )
            return Unseen([np.flatnonzero(m) for m in masks])
        pixels = []
        per_call = max(1, MAX_RAYS_PER_CALL // n)
        for g0 in range(0, todo.size, per_call):
            origins = poses[todo[g0 : g0 + per_call], :3, 3]
            t = renderer.cast_t_shared(Views(intr, pose.R, origins), faces)
            pixels += [
                unseen_pixels(t[j], origins[j], pose, intr, tables, tol_m, tol_rel)
                for j in range(len(origins))
            ]
        if stats is not None:
            stats["rays"] = stats.get("rays", 0) + todo.size * n
            stats["pixels"] = stats.get("pixels", 0) + todo.size * n
        return Unseen(pixels)
