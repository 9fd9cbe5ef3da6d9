"""The shape every labeller shares, written once.

A labeller answers one question: for each valid candidate of a capture, which of its
pixels are *unseen* (flat pixel indices, ascending). :func:`label_sample` does the rest
the same way for all of them: plan the K candidates, ask the labeller, count the unseen
pixels (or the surface voxels they show, ``[labels] count``) and take their centroids,
then N^2-weighting and the non-exposing fallback (:mod:`datafactory.labels.weighting`).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.config import derive
from datafactory.labels.voxelcount import unseen_voxels
from datafactory.labels.weighting import goto_lookat
from datafactory.manifest import LabelsSection, Manifest
from datafactory.render.base import Renderer
from datafactory.stages.candidates import candidate_poses, plan_candidates
from datafactory.stages.obstacles import moves_cross_boxes
from datafactory.types import F32, F64, I32, U8, Bool


@dataclass(frozen=True)
class LabelConfig:
    """What labelling reads from a manifest: ``[labels]``, the clearance a candidate move
    needs (``[poses] clearance_m``) and the exact-visibility tolerance
    (``[audit] visibility_tolerance_m`` / ``_rel``, used by the geometric method)."""

    labels: LabelsSection
    clearance_m: float
    visibility_tol_m: float
    visibility_tol_rel: float

    @staticmethod
    def of(man: Manifest) -> LabelConfig:
        return LabelConfig(
            man.labels,
            man.poses.clearance_m,
            man.audit.visibility_tolerance_m,
            man.audit.visibility_tolerance_rel,
        )

    def with_labels(self, **update: object) -> LabelConfig:
        """This config with some ``[labels]`` settings changed (e.g. the audit's grids)."""
        return replace(self, labels=derive(self.labels, **update))


@dataclass(frozen=True)
class CandidatePlan:
    """The K candidates of one capture.

    pixels : (K, 2) float32 (x, y); valid : (K,) bool (the move is collision-free);
    poses : (K, 4, 4) float64 T_world_cam, the capture's orientation, moved one step.
    """

    pixels: F32
    valid: Bool
    poses: F64

    @property
    def todo(self) -> np.ndarray:
        """(V,) int64 indices of the valid candidates, ascending."""
        return np.flatnonzero(self.valid)


@dataclass(frozen=True)
class Unseen:
    """A labeller's answer for one capture.

    pixels : one (n_i,) int64 array of flat unseen pixel indices (row-major, ascending)
        per valid candidate, in the order of :attr:`CandidatePlan.todo`.
    candidate_rgb : (K, H, W, 3) uint8 candidate renders (black where invalid), or None.
    kept_triangles, culled_triangles, splat_points : the painter's counts (0 without paint).
    """

    pixels: list[np.ndarray]
    candidate_rgb: U8 | None = None
    kept_triangles: int = 0
    culled_triangles: int = 0
    splat_points: int = 0


class Labeller(Protocol):
    """One labelling method. ``stores_candidate_rgb``: it can return the candidate images
    (``[labels] store_candidate_rgb``)."""

    @property
    def stores_candidate_rgb(self) -> bool: ...

    def unseen(
        self,
        renderer: Renderer,
        intr: Intrinsics,
        depth_m: F32,
        pose: Pose,
        cands: CandidatePlan,
        cfg: LabelConfig,
    ) -> Unseen:
        """The unseen pixels of every valid candidate of the capture (``depth_m``, ``pose``)."""
        ...


@dataclass(frozen=True)
class SampleLabels:
    """Labels of one capture (K candidates).

    goto, lookat : (2,) float32 pixels (x right, y down).
    non_exposing : no candidate exposed enough; goto = lookat = deepest pixel (of the
        centre row for 2D labels, ``[labels] fallback_2d``).
    unseen_count : (K,) int32 unseen pixels (surface voxels under ``[labels] count =
        "voxels"``), 0 for invalid candidates.
    unseen_centroid : (K, 2) float32 (x, y), NaN where the count is 0.
    candidate_valid : (K,) bool.
    blocked : no candidate is valid: every move of the grid would collide (the whole view
        is closer than ``step_m + clearance_m`` there); then also non-exposing.
    candidate_rgb : (K, H, W, 3) uint8 candidate renders (black where invalid), or None.
    kept_triangles, culled_triangles, splat_points : from the painter.
    unseen_pixels : (K,) int32 unseen pixels when ``unseen_count`` counts voxels (the
        non-exposing test reads them), else None.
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
    unseen_pixels: I32 | None = None

    @property
    def blocked(self) -> bool:
        return not bool(np.any(self.candidate_valid))


def count_and_centroid(pix: np.ndarray, w: int) -> tuple[int, F32]:
    """Pixels in a set of flat indices (row-major, ascending) and their centroid (x, y),
    NaN when empty: the mean column and row, as ``np.nonzero`` of the mask gives them."""
    if pix.size == 0:
        return 0, np.full(2, np.nan, np.float32)
    rows, cols = np.divmod(pix, w)
    return int(pix.size), np.array([cols.mean(), rows.mean()], np.float32)


def plan(
    renderer: Renderer, depth_m: F32, intr: Intrinsics, pose: Pose, cfg: LabelConfig
) -> CandidatePlan:
    """The K candidates of one capture as ``cfg`` defines them (grid, step, clearance;
    ``[labels] move_rule = "bbox"`` also drops those whose move crosses an object's box)."""
    pixels, valid, poses = plan_candidates(depth_m, intr, pose, cfg.labels, cfg.clearance_m)
    if cfg.labels.move_rule == "bbox" and valid.any():
        todo = np.flatnonzero(valid)
        valid = valid.copy()
        valid[todo] = ~moves_cross_boxes(renderer, pose.t, poses[todo, :3, 3])
    return CandidatePlan(pixels, valid, poses)


def safe_goto(
    renderer: Renderer,
    intr: Intrinsics,
    pose: Pose,
    cfg: LabelConfig,
    labels: tuple[F32, F32, bool],
    counts: np.ndarray,
    centroids: F32,
    cands: CandidatePlan,
) -> tuple[F32, F32, bool]:
    """``move_rule = "bbox"``: the Goto (or the fallback) whose own move crosses an object's
    box gives way to the valid candidate with the most unseen pixels (its pixel as Goto,
    its unseen centroid, or its pixel where it has none, as Lookat: the flights' teacher's
    rule). Unchanged under ``depth``, or when no candidate is valid (the sample is blocked)."""
    goto, lookat, non_exp = labels
    if cfg.labels.move_rule != "bbox" or not cands.valid.any():
        return goto, lookat, non_exp
    end = candidate_poses(pose, intr, goto[None], cfg.labels.step_m)[0, :3, 3]
    if not moves_cross_boxes(renderer, pose.t, end[None])[0]:
        return goto, lookat, non_exp
    n = np.where(cands.valid, counts.astype(np.int64), -1)
    k = int(np.argmax(n))  # the first of the most exposing valid candidates
    look = centroids[k] if np.isfinite(centroids[k]).all() else cands.pixels[k]
    return cands.pixels[k].astype(np.float32), np.asarray(look, np.float32).copy(), non_exp


def label_sample(
    labeller: Labeller,
    renderer: Renderer,
    intr: Intrinsics,
    depth_m: F32,
    pose: F64 | Pose,
    cfg: LabelConfig,
) -> SampleLabels:
    """Labels of one capture by ``labeller``: the skeleton every method shares.

    Parameters
    ----------
    depth_m : (H, W) float32 capture depth, metres along the pixel ray, 0 = no hit.
    pose : (4, 4) T_world_cam of the capture, or a :class:`Pose`.
    """
    pose = pose if isinstance(pose, Pose) else Pose(pose)
    cands = plan(renderer, depth_m, intr, pose, cfg)
    k = len(cands.pixels)
    counts = np.zeros(k, np.int32)
    centroids = np.full((k, 2), np.nan, np.float32)
    u = labeller.unseen(renderer, intr, depth_m, pose, cands, cfg)
    todo = cands.todo
    assert len(u.pixels) == todo.size, "one pixel set per valid candidate"
    pixel_counts: I32 | None = None
    if cfg.labels.count == "voxels":
        pixel_counts = np.zeros(k, np.int32)
        pixel_counts[todo] = [p.size for p in u.pixels]
        counts[todo], centroids[todo] = unseen_voxels(
            renderer, intr, pose, cands.poses[todo, :3, 3], u.pixels, cfg.labels.count_voxel_m
        )
    else:
        for i, pix in zip(todo, u.pixels, strict=True):
            counts[i], centroids[i] = count_and_centroid(pix, intr.width)
    weighted = goto_lookat(
        counts,
        centroids,
        cands.pixels,
        depth_m,
        intr.shape,
        cfg.labels.non_exposing_fraction,
        cfg.labels.fallback_row(intr.height),
        pixel_counts,
    )
    goto, lookat, non_exp = safe_goto(renderer, intr, pose, cfg, weighted, counts, centroids, cands)
    return SampleLabels(
        goto,
        lookat,
        non_exp,
        counts,
        centroids,
        cands.valid,
        u.candidate_rgb,
        u.kept_triangles,
        u.culled_triangles,
        u.splat_points,
        pixel_counts,
    )
