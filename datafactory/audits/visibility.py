"""The visibility audit: the paint method against exact visibility
(:mod:`datafactory.labels.visibility`).

For the first ``[audit].density_samples`` samples and every valid candidate of the
manifest's grid, the paint mask (ΔE counting of the painted render) against the
geometric mask: IoU, precision and recall of "unseen" (geometry as the truth), pooled
over a sample's candidates (a sample where neither mask has an unseen pixel has IoU 1),
the Goto and Lookat error in pixels between the two labellings, and where they disagree.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from datafactory.audits.base import AuditConfig, ratio, stats
from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.labels.base import count_and_centroid, plan
from datafactory.labels.visibility import reproject
from datafactory.labels.weighting import goto_lookat
from datafactory.render.base import PAINT_RGB, Renderer
from datafactory.stages.count import far_from_paint
from datafactory.stages.paint import paint
from datafactory.types import F32, Bool

IOU_REQUIRED = 0.9
EDGE_PX = 2
GRAZING_DEG = 75.0
DISCONTINUITY_M, DISCONTINUITY_REL = 0.05, 0.05
"""Neighbouring candidate pixels whose depths differ by more than this are a discontinuity."""
CATEGORIES = ("culled_edge", "depth_edge", "frame_border", "grazing", "other")


def _dilate(mask: Bool, px: int) -> Bool:
    k = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    return cv2.dilate(mask.astype(np.uint8), k).astype(bool)


def depth_discontinuities(depth_m: F32) -> Bool:
    """(H, W) bool: a pixel whose depth differs from a 4-neighbour by more than
    ``DISCONTINUITY_M + DISCONTINUITY_REL * depth`` (or whose neighbour has no hit)."""
    d = np.asarray(depth_m, np.float64)
    out = np.zeros(d.shape, bool)
    for a, b in ((np.s_[:, 1:], np.s_[:, :-1]), (np.s_[1:, :], np.s_[:-1, :])):
        da, db = d[a], d[b]
        jump = np.abs(da - db) > DISCONTINUITY_M + DISCONTINUITY_REL * np.maximum(da, db)
        jump |= (da > 0) != (db > 0)
        out[a] |= jump
        out[b] |= jump
    return out & (d > 0)


def near_mask_in_capture(mask: Bool, uv_cap: np.ndarray, px: int) -> Bool:
    """(H, W) bool: candidate pixels whose projection into the capture (``uv_cap``, (H, W, 2))
    lands within ``px`` pixels of a ``mask`` pixel of the capture."""
    h, w = mask.shape
    near = _dilate(mask, px)
    u, v = uv_cap[..., 0], uv_cap[..., 1]
    ok = np.isfinite(u) & np.isfinite(v)
    c = np.clip(np.floor(np.where(ok, u, 0) + 0.5).astype(np.int64), 0, w - 1)
    r = np.clip(np.floor(np.where(ok, v, 0) + 0.5).astype(np.int64), 0, h - 1)
    inside = ok & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)
    return inside & near[r, c]


def classify_disagreement(
    renderer: Renderer,
    intr: Intrinsics,
    cand: Pose,
    cand_depth: F32,
    uv_cap: np.ndarray,
    cull_mask: Bool,
) -> dict[str, Bool]:
    """Disjoint (H, W) masks, one per :data:`CATEGORIES`, first match wins:

    culled_edge: projects into the capture within ``EDGE_PX`` of its cull mask (painted by
        splats only);
    depth_edge: within ``EDGE_PX`` of a depth discontinuity of the candidate view;
    frame_border: projects into the capture image within 1 px of its border (or outside);
    grazing: the candidate ray meets the surface at more than ``GRAZING_DEG`` from its normal;
    other: the rest.
    """
    h, w = intr.shape
    edge_c = near_mask_in_capture(cull_mask, uv_cap, EDGE_PX)
    edge_d = _dilate(depth_discontinuities(cand_depth), EDGE_PX)
    u, v = uv_cap[..., 0], uv_cap[..., 1]
    with np.errstate(invalid="ignore"):
        border = ~((u >= 0.5) & (u <= w - 1.5) & (v >= 0.5) & (v <= h - 1.5))
    dirs = pixel_rays(intr).reshape(-1, 3) @ cand.R.T
    hits = renderer.cast(cand.t, dirs)
    cos = np.abs(np.sum(hits.normal * dirs, axis=1)).reshape(intr.shape)
    grazing = cos < np.cos(np.radians(GRAZING_DEG))
    taken = np.zeros(intr.shape, bool)
    out = {}
    for name, m in zip(
        CATEGORIES, (edge_c, edge_d, border, grazing, np.ones(intr.shape, bool)), strict=True
    ):
        out[name] = m & ~taken
        taken |= m
    return out


def visibility_sample(
    renderer: Renderer, intr: Intrinsics, depth_m: F32, pose: Pose, cfg: AuditConfig
) -> dict:
    """Paint against geometry for every valid candidate of one capture.

    Returns per-candidate (K,) int64 ``paint``, ``geometric``, ``both`` (unseen pixel
    counts), the paint and geometric labels, and ``disagree`` {category: [paint_only,
    geometric_only]} pixel counts.
    """
    lab, lc = cfg.labels.labels, cfg.labels
    cands = plan(renderer, depth_m, intr, pose, lc)
    pixels, valid, poses = cands.pixels, cands.valid, cands.poses
    k = len(pixels)
    pm = paint(depth_m, intr, pose, lab)
    overlay = renderer.make_overlay(pm.vertices, pm.faces)
    cnt = {key: np.zeros(k, np.int64) for key in ("paint", "geometric", "both")}
    cent = {key: np.full((k, 2), np.nan, np.float32) for key in ("paint", "geometric")}
    disagree = {c: [0, 0] for c in CATEGORIES}
    for i in np.flatnonzero(valid):
        cp = Pose(poses[i])
        frame = renderer.render(intr, cp, overlay)
        # ΔE > threshold by the per-colour table (count_unseen's own answer per colour)
        far = far_from_paint(frame.rgb.reshape(-1, 3), PAINT_RGB, lab.delta_e_threshold)
        p_mask = (frame.depth_m > 0) & far.reshape(intr.shape)
        rp = reproject(
            frame.depth_m, cp, depth_m, pose, intr, lc.visibility_tol_m, lc.visibility_tol_rel
        )
        g_mask = rp.hit & ~rp.seen
        for key, m in (("paint", p_mask), ("geometric", g_mask)):
            cnt[key][i], cent[key][i] = count_and_centroid(np.flatnonzero(m), intr.width)
        cnt["both"][i] = int((p_mask & g_mask).sum())
        if (p_mask != g_mask).any():
            cats = classify_disagreement(renderer, intr, cp, frame.depth_m, rp.uv, pm.cull_mask)
            for name, m in cats.items():
                disagree[name][0] += int((m & p_mask & ~g_mask).sum())
                disagree[name][1] += int((m & g_mask & ~p_mask).sum())
    # why the capture culled what it culled: incidence angle there (grazing = slanted, not an edge)
    dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
    hits = renderer.cast(pose.t, dirs)
    cos = np.abs(np.sum(hits.normal * dirs, axis=1)).reshape(intr.shape)
    cull_angle = np.degrees(np.arccos(np.clip(cos[pm.cull_mask & (depth_m > 0)], 0.0, 1.0)))
    labels = {}
    for key in ("paint", "geometric"):
        labels[key] = goto_lookat(
            cnt[key],
            cent[key],
            pixels,
            depth_m,
            intr.shape,
            lab.non_exposing_fraction,
            lab.fallback_row(intr.height),
        )
    return {
        **cnt,
        "valid": valid,
        "labels": labels,
        "disagree": disagree,
        "cull_angle_deg": cull_angle,
    }


def visibility_table(summary: dict) -> str:
    """The visibility audit as Markdown: agreement, label error, where they disagree."""

    def f(s: dict, key: str = "median", fmt: str = ".3f") -> str:
        return "n/a" if s.get(key) is None else format(s[key], fmt)

    lines = ["| paint vs geometric (per sample) | median | mean | max |", "|---|---|---|---|"]
    for key in ("iou", "precision", "recall"):
        s = summary[key]
        lines.append(f"| {key} of unseen | {f(s)} | {f(s, 'mean')} | {f(s, 'max')} |")
    for key in ("goto_error_px", "lookat_error_px"):
        s = summary[key]
        lines.append(
            f"| {key.replace('_px', '')} (px) | {f(s, fmt='.2f')} | {f(s, 'mean', '.2f')} | "
            f"{f(s, 'max', '.2f')} |"
        )
    lines += [
        "",
        "| disagreeing pixels | paint only | geometric only | share |",
        "|---|---|---|---|",
    ]
    for c, v in summary["disagreement"].items():
        lines.append(
            f"| {c} | {v['paint_only']} | {v['geometric_only']} | {100 * v['share']:.1f}% |"
        )
    ca = summary.get("cull_mask_capture_angle_deg", {})
    if ca.get("median") is not None:
        lines += [
            "",
            f"Culled capture pixels: median incidence {ca['median']:.1f} deg, "
            f"{100 * summary['cull_mask_grazing_fraction']:.0f}% above {GRAZING_DEG:g} deg.",
        ]
    ok = "meets" if summary.get("iou_median_ok") else "does NOT meet"
    lines += [
        "",
        f"{summary['samples']} samples, {summary['candidates']} candidates; median IoU {ok} "
        f"the required {summary['iou_required_median']}.",
    ]
    return "\n".join(lines)


@dataclass(frozen=True)
class Visibility:
    """The visibility audit (:func:`visibility_sample`, its summary, :func:`visibility_table`)."""

    def sample(
        self, renderer: Renderer, intr: Intrinsics, depth_m: F32, pose: Pose, cfg: AuditConfig
    ) -> dict:
        return visibility_sample(renderer, intr, depth_m, pose, cfg)

    def summarise(
        self, per: list[dict], idx: list[int], intr: Intrinsics, cfg: AuditConfig
    ) -> tuple[dict[str, np.ndarray], dict]:
        P = np.array([s["paint"] for s in per], np.int64).reshape(len(per), -1)
        G = np.array([s["geometric"] for s in per], np.int64).reshape(len(per), -1)
        B = np.array([s["both"] for s in per], np.int64).reshape(len(per), -1)
        p, g, b = P.sum(1), G.sum(1), B.sum(1)
        iou = np.array([ratio(bb, pp + gg - bb) for pp, gg, bb in zip(p, g, b, strict=True)])
        prec = np.array([ratio(bb, pp) for pp, bb in zip(p, b, strict=True)])
        rec = np.array([ratio(bb, gg) for gg, bb in zip(g, b, strict=True)])
        lab = {
            key: np.array(
                [[*s["labels"][key][0], *s["labels"][key][1]] for s in per], np.float64
            ).reshape(-1, 4)
            for key in ("paint", "geometric")
        }
        ne = {
            key: np.array([s["labels"][key][2] for s in per], bool)
            for key in ("paint", "geometric")
        }
        goto_err = np.hypot(*(lab["paint"][:, :2] - lab["geometric"][:, :2]).T)
        look_err = np.hypot(*(lab["paint"][:, 2:] - lab["geometric"][:, 2:]).T)
        dis = {c: [int(sum(s["disagree"][c][j] for s in per)) for j in (0, 1)] for c in CATEGORIES}
        n_dis = sum(sum(v) for v in dis.values())
        arrays = {
            "sample": np.array(idx, np.int64),
            "paint_unseen": P,
            "geometric_unseen": G,
            "both_unseen": B,
            "iou": iou,
            "precision": prec,
            "recall": rec,
            "paint_labels": lab["paint"],
            "geometric_labels": lab["geometric"],
            "paint_non_exposing": ne["paint"],
            "geometric_non_exposing": ne["geometric"],
            "goto_error_px": goto_err,
            "lookat_error_px": look_err,
        }
        summary = {
            "samples": len(idx),
            "candidates": int(sum(int(s["valid"].sum()) for s in per)),
            "iou": stats(iou),
            "precision": stats(prec),
            "recall": stats(rec),
            "iou_required_median": IOU_REQUIRED,
            "iou_median_ok": bool(len(iou) and np.median(iou) >= IOU_REQUIRED),
            "goto_error_px": stats(goto_err),
            "lookat_error_px": stats(look_err),
            "non_exposing": {
                "paint": int(ne["paint"].sum()),
                "geometric": int(ne["geometric"].sum()),
            },
            "unseen_pixels": {
                "paint": int(p.sum()),
                "geometric": int(g.sum()),
                "both": int(b.sum()),
            },
            "disagreement": {
                c: {
                    "paint_only": v[0],
                    "geometric_only": v[1],
                    "share": (sum(v) / n_dis) if n_dis else 0.0,
                }
                for c, v in dis.items()
            },
            "cull_mask_capture_angle_deg": stats(
                np.concatenate([s["cull_angle_deg"] for s in per]) if per else np.zeros(0)
            ),
            "cull_mask_grazing_fraction": float(
                np.mean(np.concatenate([s["cull_angle_deg"] for s in per]) > GRAZING_DEG)
            )
            if per
            else 0.0,
            "tolerance": {"m": cfg.labels.visibility_tol_m, "rel": cfg.labels.visibility_tol_rel},
            "categories": {
                "culled_edge": f"projects within {EDGE_PX} px of the capture's cull mask",
                "depth_edge": f"within {EDGE_PX} px of a candidate-view depth discontinuity",
                "frame_border": "projects within 1 px of the capture image border",
                "grazing": f"ray-to-normal angle above {GRAZING_DEG:g} degrees",
                "other": "none of the above",
            },
        }
        return arrays, summary

    def table(self, summary: dict) -> str:
        return visibility_table(summary)
