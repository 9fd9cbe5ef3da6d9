"""Audits of a finished dataset (`datafactory audit density|visibility DIR`).

density
    The paper's "Pixels Inferring Evaluation" (Table 2): for the first
    ``[audit].density_samples`` samples, the sparse label (kx = ky = 3, weighted) against
    the dense one (kx = ky = ``dense_k``, the candidate with the largest N: its pixel p
    as Goto, its unseen centroid m as Lookat); distances in units of the screen
    diagonal, hypot(W, H) pixels.

    Non-exposing samples: a label is non-exposing when no candidate of its grid reaches
    ``[labels].non_exposing_fraction`` (the same rule for both); it then falls back to
    the deepest pixel. The table's mean and std are over the samples where NEITHER
    label is non-exposing (a sample where both fall back would add an exact 0 that says
    nothing about the sampling); how many were left out, and the figures over all
    samples with the fallback pixels, are reported beside it.

visibility
    The paint method against exact visibility (:mod:`datafactory.stages.visibility`):
    for the same samples and every valid candidate of the manifest's grid, the paint
    mask (ΔE counting of the painted render) against the geometric mask: IoU,
    precision and recall of "unseen" (geometry as the truth), pooled over a sample's
    candidates (a sample where neither mask has an unseen pixel has IoU 1), the Goto
    and Lookat error in pixels between the two labellings, and where they disagree.

Both write ``DIR/audit/NAME.npz`` (per-sample arrays) and ``DIR/audit/NAME.json``.

Samples are independent: given a ``mapper`` (the executor's, over a Dask cluster) each
audit sends chunks of :data:`AUDIT_CHUNK` samples to :func:`audit_rows` as separate
tasks; without one it loops in this process. Either way the rows come back in sample
order and the files are the same.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.errors import ShardError
from datafactory.io.atomic import tmp_name, write_json
from datafactory.io.dataset import Dataset, open_dataset
from datafactory.manifest import Manifest, parse_manifest
from datafactory.render.base import PAINT_RGB, Renderer
from datafactory.stages.candidates import candidate_pixels, plan_candidates
from datafactory.stages.count import count_unseen
from datafactory.stages.label import deepest_pixel, goto_lookat
from datafactory.stages.label_fast import label_sample_fast
from datafactory.stages.paint import paint_reference
from datafactory.stages.visibility import reproject
from datafactory.types import F32, Bool

PAPER_DENSITY = {"goto": (0.208, 0.104), "lookat": (0.021, 0.0194)}
"""GoToNet Table 2: distance between the k=9 and k=3 labels, screen diagonals, mean and std."""
IOU_REQUIRED = 0.9
EDGE_PX = 2
GRAZING_DEG = 75.0
DISCONTINUITY_M, DISCONTINUITY_REL = 0.05, 0.05
"""Neighbouring candidate pixels whose depths differ by more than this are a discontinuity."""
CATEGORIES = ("culled_edge", "depth_edge", "frame_border", "grazing", "other")

Progress = Callable[[int], None]
Mapper = Callable[..., list]
"""``mapper(fn, args, weights, progress, name)``: ``[fn(*a) for a in args]`` in order,
calling ``progress(weights[i])`` as each finishes (``executor.map_ordered`` on a client)."""
AUDIT_CHUNK = 2
"""Samples per audit task: one density sample is ~1.5 s of one core."""


# -- reading a run ---------------------------------------------------------------------
class AuditContext:
    """A finished run opened for auditing: dataset, manifest, camera, renderers."""

    def __init__(self, root: Path | str, render_threads: int = 0) -> None:
        from datafactory.pipeline import make_plan

        self.root = Path(root)
        self.ds: Dataset = open_dataset(self.root)
        self.man: Manifest = parse_manifest(self.ds.manifest, f"{self.root / 'dataset.json'} [manifest]")
        scenes = self.ds.index["scenes"]
        self.plan = make_plan(self.man, self.root, tuple(scenes[k] for k in sorted(scenes, key=int)),
                              render_threads)
        self.intr: Intrinsics = self.plan.intrinsics

    def renderer(self, scene_id: int) -> Renderer:
        from datafactory.pipeline import renderer_for

        return renderer_for(self.plan, int(scene_id))

    def samples(self, n: int) -> list[int]:
        """The first ``n`` samples in dataset order (deterministic)."""
        return list(range(min(int(n), len(self.ds))))

    def capture(self, i: int) -> tuple[int, F32, Pose]:
        s = self.ds[i]
        return int(s["scene_id"]), np.asarray(s["depth"], np.float32), Pose(np.asarray(s["pose"]))


_CONTEXTS: dict[tuple[str, int, int], AuditContext] = {}


def _worker_context(root: str, render_threads: int) -> AuditContext:
    """The run opened once per process (keyed by its index file's mtime, so a run made
    again under the same path is opened again)."""
    key = (root, (Path(root) / "dataset.json").stat().st_mtime_ns, render_threads)
    ctx = _CONTEXTS.get(key)
    if ctx is None:
        _CONTEXTS.clear()
        ctx = _CONTEXTS[key] = AuditContext(root, render_threads)
    return ctx


def _rows_of(ctx: AuditContext, kind: str, idx) -> list[dict]:  # noqa: ANN001
    fn = {"density": density_sample, "visibility": visibility_sample}[kind]
    rows = []
    for i in idx:
        scene_id, depth, pose = ctx.capture(int(i))
        rows.append(fn(ctx.renderer(scene_id), ctx.intr, depth, pose, ctx.man))
    return rows


def audit_rows(root: str, kind: str, idx: tuple[int, ...], render_threads: int = 1) -> list[dict]:
    """One audit task: the ``kind`` ("density" or "visibility") rows of samples ``idx``."""
    return _rows_of(_worker_context(root, render_threads), kind, idx)


def sample_rows(ctx: AuditContext, kind: str, idx: list[int], progress: Progress | None = None,
                mapper: Mapper | None = None) -> list[dict]:
    """Every sample's row, in the order of ``idx``: in this process, or by ``mapper``."""
    if mapper is None:
        rows = []
        for i in idx:
            rows += _rows_of(ctx, kind, [i])
            if progress:
                progress(1)
        return rows
    chunks = [tuple(idx[j:j + AUDIT_CHUNK]) for j in range(0, len(idx), AUDIT_CHUNK)]
    root = str(ctx.root.resolve())  # workers elsewhere resolve a relative path on their own
    parts = mapper(audit_rows, [(root, kind, c, 1) for c in chunks], [len(c) for c in chunks],
                   progress, f"audit-{kind}")
    return [r for part in parts for r in part]


def audit_dir(root: Path) -> Path:
    d = Path(root) / "audit"
    d.mkdir(parents=True, exist_ok=True)
    return d


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write an .npz atomically (temporary name, then rename)."""
    tmp = tmp_name(path)
    with open(tmp, "wb") as fh:
        np.savez(fh, **arrays)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _with_grid(man: Manifest, k: int) -> Manifest:
    lab = man.labels.model_copy(update={"kx": k, "ky": k, "mode": "3d", "store_candidate_rgb": False})
    return man.model_copy(update={"labels": lab})


def _stats(x: np.ndarray) -> dict[str, float | None]:
    x = np.asarray(x, np.float64)
    if x.size == 0:
        return {"mean": None, "std": None, "median": None, "max": None, "n": 0}
    return {"mean": float(x.mean()), "std": float(x.std()), "median": float(np.median(x)),
            "max": float(x.max()), "n": int(x.size)}


# -- density ---------------------------------------------------------------------------
def dense_label(counts: np.ndarray, centroids: F32, pixels: F32, depth_m: F32, hw: tuple[int, int],
                non_exposing_fraction: float) -> tuple[F32, F32, bool]:
    """The paper's dense label: the candidate with the largest N (first on ties), its pixel
    as Goto and its unseen centroid as Lookat; the deepest pixel when it does not expose."""
    n = np.asarray(counts)
    best = int(np.argmax(n))
    if n[best] == 0 or n[best] / float(hw[0] * hw[1]) < non_exposing_fraction:
        p = deepest_pixel(depth_m)
        return p, p.copy(), True
    return (np.asarray(pixels[best], np.float32).copy(), np.asarray(centroids[best], np.float32).copy(),
            False)


def density_sample(renderer: Renderer, intr: Intrinsics, depth_m: F32, pose: Pose,
                   man: Manifest) -> dict[str, np.ndarray]:
    """Sparse (3x3, weighted) and dense (``dense_k`` squared, argmax N) labels of one capture,
    both with the manifest's labelling method."""
    # The fast labeller gives the reference's labels exactly (tests/stages/test_label_fast.py).
    sparse = label_sample_fast(renderer, intr, None, depth_m, pose, _with_grid(man, 3))
    k = man.audit.dense_k
    dense = label_sample_fast(renderer, intr, None, depth_m, pose, _with_grid(man, k))
    d_goto, d_look, d_non = dense_label(dense.unseen_count, dense.unseen_centroid,
                                        candidate_pixels(intr, k, k), depth_m, intr.shape,
                                        man.labels.non_exposing_fraction)
    return {"sparse_goto": sparse.goto, "sparse_lookat": sparse.lookat,
            "sparse_non_exposing": np.bool_(sparse.non_exposing),
            "dense_goto": d_goto, "dense_lookat": d_look, "dense_non_exposing": np.bool_(d_non),
            "dense_count": dense.unseen_count}


def density_summary(arrays: dict[str, np.ndarray], intr: Intrinsics) -> dict:
    """The table: distances in screen diagonals, mean and std over exposing samples."""
    diag = float(np.hypot(intr.width, intr.height))
    g = np.hypot(*(arrays["sparse_goto"] - arrays["dense_goto"]).T) / diag
    m = np.hypot(*(arrays["sparse_lookat"] - arrays["dense_lookat"]).T) / diag
    sne, dne = arrays["sparse_non_exposing"], arrays["dense_non_exposing"]
    keep = ~(sne | dne)
    out = {
        "samples": int(len(g)),
        "screen_diagonal_px": diag,
        "non_exposing": {"sparse": int(sne.sum()), "dense": int(dne.sum()), "either": int((sne | dne).sum()),
                         "both": int((sne & dne).sum())},
        "goto": _stats(g[keep]), "lookat": _stats(m[keep]),
        "all_samples": {"goto": _stats(g), "lookat": _stats(m)},
        "paper": {k: {"mean": v[0], "std": v[1]} for k, v in PAPER_DENSITY.items()},
        "samples_in_table": int(keep.sum()),
    }
    return out


def audit_density(root: Path | str, progress: Progress | None = None, mapper: Mapper | None = None) -> dict:
    """Run the density audit on a finished run; writes ``audit/density.{npz,json}``."""
    ctx = AuditContext(root)
    idx = ctx.samples(ctx.man.audit.density_samples)
    rows = sample_rows(ctx, "density", idx, progress, mapper)
    k = ctx.man.audit.dense_k
    keys = ("sparse_goto", "sparse_lookat", "sparse_non_exposing", "dense_goto", "dense_lookat",
            "dense_non_exposing", "dense_count")
    shapes = {"dense_count": (k * k,)}
    arrays = {key: (np.array([r[key] for r in rows]) if rows else
                    np.zeros((0, *shapes.get(key, (2,) if "non" not in key else ())))) for key in keys}
    arrays["sample"] = np.array(idx, np.int64)
    diag = float(np.hypot(ctx.intr.width, ctx.intr.height))
    arrays["goto_distance"] = (np.hypot(*(arrays["sparse_goto"] - arrays["dense_goto"]).T) / diag
                               if rows else np.zeros(0))
    arrays["lookat_distance"] = (np.hypot(*(arrays["sparse_lookat"] - arrays["dense_lookat"]).T) / diag
                                 if rows else np.zeros(0))
    summary = density_summary(arrays, ctx.intr) if rows else {"samples": 0}
    summary.update({"method": ctx.man.labels.method, "dense_k": k, "sparse_k": 3})
    out = audit_dir(ctx.root)
    write_npz(out / "density.npz", arrays)
    write_json(out / "density.json", summary)
    return summary


def density_table(summary: dict) -> str:
    """The density audit as a Markdown table beside the paper's figures."""
    def cell(s: dict | None) -> str:
        if not s or s.get("mean") is None:
            return "n/a"
        return f"{s['mean']:.3f} ± {s['std']:.3f}"

    p = summary.get("paper", {k: {"mean": v[0], "std": v[1]} for k, v in PAPER_DENSITY.items()})
    ne = summary.get("non_exposing", {})
    lines = [
        f"| Distance between k={summary.get('dense_k', 9)} and k=3 (screen diagonals) | this run | paper |",
        "|---|---|---|",
        f"| Goto pixel | {cell(summary.get('goto'))} | {p['goto']['mean']} ± {p['goto']['std']} |",
        f"| Lookat pixel | {cell(summary.get('lookat'))} | {p['lookat']['mean']} ± {p['lookat']['std']} |",
        "",
        f"{summary.get('samples_in_table', 0)} of {summary.get('samples', 0)} samples "
        f"({ne.get('either', 0)} left out: non-exposing sparse {ne.get('sparse', 0)}, "
        f"dense {ne.get('dense', 0)}); method {summary.get('method', '?')}.",
    ]
    return "\n".join(lines)


# -- visibility ------------------------------------------------------------------------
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


def classify_disagreement(renderer: Renderer, intr: Intrinsics, cand: Pose, cand_depth: F32,
                          uv_cap: np.ndarray, cull_mask: Bool) -> dict[str, Bool]:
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
    for name, m in zip(CATEGORIES, (edge_c, edge_d, border, grazing, np.ones(intr.shape, bool)),
                       strict=True):
        out[name] = m & ~taken
        taken |= m
    return out


def visibility_sample(renderer: Renderer, intr: Intrinsics, depth_m: F32, pose: Pose,
                      man: Manifest) -> dict:
    """Paint against geometry for every valid candidate of one capture.

    Returns per-candidate (K,) int64 ``paint``, ``geometric``, ``both`` (unseen pixel
    counts), the paint and geometric labels, and ``disagree`` {category: [paint_only,
    geometric_only]} pixel counts.
    """
    cfg, aud = man.labels, man.audit
    pixels, valid, poses = plan_candidates(depth_m, intr, pose, man)
    k = len(pixels)
    pm = paint_reference(depth_m, intr, pose, cfg)
    overlay = renderer.make_overlay(pm.vertices, pm.faces)
    cnt = {key: np.zeros(k, np.int64) for key in ("paint", "geometric", "both")}
    cent = {key: np.full((k, 2), np.nan, np.float32) for key in ("paint", "geometric")}
    disagree = {c: [0, 0] for c in CATEGORIES}
    for i in np.flatnonzero(valid):
        cp = Pose(poses[i])
        frame = renderer.render(intr, cp, overlay)
        p_mask = count_unseen(frame.rgb, frame.depth_m > 0, PAINT_RGB, cfg.delta_e_threshold).mask
        rp = reproject(frame.depth_m, cp, depth_m, pose, intr, aud.visibility_tolerance_m,
                       aud.visibility_tolerance_rel)
        g_mask = rp.hit & ~rp.seen
        for key, m in (("paint", p_mask), ("geometric", g_mask)):
            cnt[key][i] = int(m.sum())
            if m.any():
                r, c = np.nonzero(m)
                cent[key][i] = (c.mean(), r.mean())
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
        labels[key] = goto_lookat(cnt[key], cent[key], pixels, depth_m, intr.shape, cfg.non_exposing_fraction)
    return {**cnt, "valid": valid, "labels": labels, "disagree": disagree, "cull_angle_deg": cull_angle}


def _ratio(a: float, b: float) -> float:
    return float(a / b) if b > 0 else 1.0


def audit_visibility(root: Path | str, n_samples: int | None = None, progress: Progress | None = None,
                     mapper: Mapper | None = None) -> dict:
    """Run the visibility audit; writes ``audit/visibility.{npz,json}``."""
    ctx = AuditContext(root)
    idx = ctx.samples(ctx.man.audit.density_samples if n_samples is None else n_samples)
    per = sample_rows(ctx, "visibility", idx, progress, mapper)
    P = np.array([s["paint"] for s in per], np.int64).reshape(len(per), -1)
    G = np.array([s["geometric"] for s in per], np.int64).reshape(len(per), -1)
    B = np.array([s["both"] for s in per], np.int64).reshape(len(per), -1)
    p, g, b = P.sum(1), G.sum(1), B.sum(1)
    iou = np.array([_ratio(bb, pp + gg - bb) for pp, gg, bb in zip(p, g, b, strict=True)])
    prec = np.array([_ratio(bb, pp) for pp, bb in zip(p, b, strict=True)])
    rec = np.array([_ratio(bb, gg) for gg, bb in zip(g, b, strict=True)])
    lab = {key: np.array([[*s["labels"][key][0], *s["labels"][key][1]] for s in per], np.float64).reshape(-1, 4)
           for key in ("paint", "geometric")}
    ne = {key: np.array([s["labels"][key][2] for s in per], bool) for key in ("paint", "geometric")}
    goto_err = np.hypot(*(lab["paint"][:, :2] - lab["geometric"][:, :2]).T)
    look_err = np.hypot(*(lab["paint"][:, 2:] - lab["geometric"][:, 2:]).T)
    dis = {c: [int(sum(s["disagree"][c][j] for s in per)) for j in (0, 1)] for c in CATEGORIES}
    n_dis = sum(sum(v) for v in dis.values())
    arrays = {"sample": np.array(idx, np.int64), "paint_unseen": P, "geometric_unseen": G,
              "both_unseen": B, "iou": iou, "precision": prec, "recall": rec,
              "paint_labels": lab["paint"], "geometric_labels": lab["geometric"],
              "paint_non_exposing": ne["paint"], "geometric_non_exposing": ne["geometric"],
              "goto_error_px": goto_err, "lookat_error_px": look_err}
    summary = {
        "samples": len(idx),
        "candidates": int(sum(int(s["valid"].sum()) for s in per)),
        "iou": _stats(iou), "precision": _stats(prec), "recall": _stats(rec),
        "iou_required_median": IOU_REQUIRED,
        "iou_median_ok": bool(len(iou) and np.median(iou) >= IOU_REQUIRED),
        "goto_error_px": _stats(goto_err), "lookat_error_px": _stats(look_err),
        "non_exposing": {"paint": int(ne["paint"].sum()), "geometric": int(ne["geometric"].sum())},
        "unseen_pixels": {"paint": int(p.sum()), "geometric": int(g.sum()), "both": int(b.sum())},
        "disagreement": {c: {"paint_only": v[0], "geometric_only": v[1],
                             "share": (sum(v) / n_dis) if n_dis else 0.0} for c, v in dis.items()},
        "cull_mask_capture_angle_deg": _stats(np.concatenate([s["cull_angle_deg"] for s in per])
                                              if per else np.zeros(0)),
        "cull_mask_grazing_fraction": float(np.mean(np.concatenate(
            [s["cull_angle_deg"] for s in per]) > GRAZING_DEG)) if per else 0.0,
        "tolerance": {"m": ctx.man.audit.visibility_tolerance_m, "rel": ctx.man.audit.visibility_tolerance_rel},
        "categories": {"culled_edge": f"projects within {EDGE_PX} px of the capture's cull mask",
                       "depth_edge": f"within {EDGE_PX} px of a candidate-view depth discontinuity",
                       "frame_border": "projects within 1 px of the capture image border",
                       "grazing": f"ray-to-normal angle above {GRAZING_DEG:g} degrees",
                       "other": "none of the above"},
    }
    out = audit_dir(ctx.root)
    write_npz(out / "visibility.npz", arrays)
    write_json(out / "visibility.json", summary)
    return summary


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
        lines.append(f"| {key.replace('_px', '')} (px) | {f(s, fmt='.2f')} | {f(s, 'mean', '.2f')} | "
                     f"{f(s, 'max', '.2f')} |")
    lines += ["", "| disagreeing pixels | paint only | geometric only | share |", "|---|---|---|---|"]
    for c, v in summary["disagreement"].items():
        lines.append(f"| {c} | {v['paint_only']} | {v['geometric_only']} | {100 * v['share']:.1f}% |")
    ca = summary.get("cull_mask_capture_angle_deg", {})
    if ca.get("median") is not None:
        lines += ["", f"Culled capture pixels: median incidence {ca['median']:.1f} deg, "
                  f"{100 * summary['cull_mask_grazing_fraction']:.0f}% above {GRAZING_DEG:g} deg."]
    ok = "meets" if summary.get("iou_median_ok") else "does NOT meet"
    lines += ["", f"{summary['samples']} samples, {summary['candidates']} candidates; median IoU {ok} "
              f"the required {summary['iou_required_median']}."]
    return "\n".join(lines)


def run_audits(root: Path | str, progress: Progress | None = None, mapper: Mapper | None = None) -> dict:
    """Both audits of a finished run (what `run` calls at its end). Returns both summaries."""
    root = Path(root)
    if not (root / "dataset.json").is_file():
        raise ShardError(f"{root}: not a finished dataset (no dataset.json)")
    ctx_man = json.loads((root / "dataset.json").read_text())["manifest"]
    if not ctx_man.get("labels", {}).get("enabled", True):
        return {}
    return {"density": audit_density(root, progress, mapper),
            "visibility": audit_visibility(root, progress=progress, mapper=mapper)}
