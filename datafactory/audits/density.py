"""The density audit: the paper's "Pixels Inferring Evaluation" (Table 2).

For the first ``[audit].density_samples`` samples, the sparse label (kx = ky = 3, weighted)
against the dense one (kx = ky = ``dense_k``, the candidate with the largest N: its pixel
p as Goto, its unseen centroid m as Lookat), both by the manifest's ``[labels].method``;
distances in units of the screen diagonal, hypot(W, H) pixels.

Non-exposing samples: a label is non-exposing when no candidate of its grid reaches
``[labels].non_exposing_fraction`` (the same rule for both); it then falls back to the
deepest pixel. The table's mean and std are over the samples where NEITHER label is
non-exposing (a sample where both fall back would add an exact 0 that says nothing
about the sampling); how many were left out, and the figures over all samples with the
fallback pixels, are reported beside it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datafactory.audits.base import AuditConfig, stats
from datafactory.camera import Intrinsics, Pose
from datafactory.labels import LabelConfig, label_sample
from datafactory.labels.weighting import dense_label, goto_lookat
from datafactory.render.base import Renderer
from datafactory.stages.candidates import candidate_pixels
from datafactory.types import F32

PAPER_DENSITY = {"goto": (0.208, 0.104), "lookat": (0.021, 0.0194)}
"""GoToNet Table 2: distance between the k=9 and k=3 labels, screen diagonals, mean and std."""
KEYS = (
    "sparse_goto",
    "sparse_lookat",
    "sparse_non_exposing",
    "dense_goto",
    "dense_lookat",
    "dense_non_exposing",
    "dense_count",
)


def with_grid(cfg: LabelConfig, k: int) -> LabelConfig:
    """``cfg`` on a k x k grid (3D mode), without candidate images."""
    return cfg.with_labels(kx=k, ky=k, mode="3d", store_candidate_rgb=False)


def sparse_within_dense(intr: Intrinsics, dense_k: int) -> np.ndarray | None:
    """Indices of the 3x3 grid's candidates among the ``dense_k`` x ``dense_k`` grid's, when
    every one of them is a dense candidate bit for bit (``dense_k`` an odd multiple of 3:
    cell centres (i + 1/2) / 3 = (j + 1/2) / k, and both are correctly rounded quotients of
    the same exact numbers), else None. A candidate's pose, validity and unseen pixels
    depend on its pixel alone, so its dense count is its sparse count (tested)."""
    if dense_k % 3 or (dense_k // 3) % 2 == 0:
        return None
    r = dense_k // 3
    idx = np.array(
        [(r * j + r // 2) * dense_k + (r * i + r // 2) for j in range(3) for i in range(3)]
    )
    dense, sparse = candidate_pixels(intr, dense_k, dense_k), candidate_pixels(intr, 3, 3)
    return idx if dense[idx].tobytes() == sparse.tobytes() else None


def density_sample(
    renderer: Renderer, intr: Intrinsics, depth_m: F32, pose: Pose, cfg: AuditConfig
) -> dict[str, np.ndarray | np.bool_]:
    """Sparse (3x3, weighted) and dense (``dense_k`` squared, argmax N) labels of one capture,
    both with the manifest's labelling method."""
    k = cfg.audit.dense_k
    dense = label_sample(renderer, intr, depth_m, pose, with_grid(cfg.labels, k))
    sub = sparse_within_dense(intr, k)
    if sub is None:
        sparse = label_sample(renderer, intr, depth_m, pose, with_grid(cfg.labels, 3))
        s_goto, s_look, s_non = sparse.goto, sparse.lookat, sparse.non_exposing
    else:  # the 3x3 candidates are dense candidates: their counts, weighted
        s_goto, s_look, s_non = goto_lookat(
            dense.unseen_count[sub],
            dense.unseen_centroid[sub],
            candidate_pixels(intr, 3, 3),
            depth_m,
            intr.shape,
            cfg.labels.labels.non_exposing_fraction,
            cfg.labels.labels.fallback_row(intr.height),
        )
    d_goto, d_look, d_non = dense_label(
        dense.unseen_count,
        dense.unseen_centroid,
        candidate_pixels(intr, k, k),
        depth_m,
        intr.shape,
        cfg.labels.labels.non_exposing_fraction,
        cfg.labels.labels.fallback_row(intr.height),
    )
    return {
        "sparse_goto": s_goto,
        "sparse_lookat": s_look,
        "sparse_non_exposing": np.bool_(s_non),
        "dense_goto": d_goto,
        "dense_lookat": d_look,
        "dense_non_exposing": np.bool_(d_non),
        "dense_count": dense.unseen_count,
    }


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
        "non_exposing": {
            "sparse": int(sne.sum()),
            "dense": int(dne.sum()),
            "either": int((sne | dne).sum()),
            "both": int((sne & dne).sum()),
        },
        "goto": stats(g[keep]),
        "lookat": stats(m[keep]),
        "all_samples": {"goto": stats(g), "lookat": stats(m)},
        "paper": {k: {"mean": v[0], "std": v[1]} for k, v in PAPER_DENSITY.items()},
        "samples_in_table": int(keep.sum()),
    }
    return out


def density_arrays(
    rows: list[dict], idx: list[int], intr: Intrinsics, dense_k: int
) -> dict[str, np.ndarray]:
    """The rows stacked per key, plus ``sample`` and the two distances in screen diagonals."""
    shapes = {"dense_count": (dense_k * dense_k,)}
    arrays = {
        key: (
            np.array([r[key] for r in rows])
            if rows
            else np.zeros((0, *shapes.get(key, (2,) if "non" not in key else ())))
        )
        for key in KEYS
    }
    arrays["sample"] = np.array(idx, np.int64)
    diag = float(np.hypot(intr.width, intr.height))
    arrays["goto_distance"] = (
        np.hypot(*(arrays["sparse_goto"] - arrays["dense_goto"]).T) / diag if rows else np.zeros(0)
    )
    arrays["lookat_distance"] = (
        np.hypot(*(arrays["sparse_lookat"] - arrays["dense_lookat"]).T) / diag
        if rows
        else np.zeros(0)
    )
    return arrays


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


@dataclass(frozen=True)
class Density:
    """The density audit (:func:`density_sample`, :func:`density_summary`, :func:`density_table`)."""

    def sample(
        self, renderer: Renderer, intr: Intrinsics, depth_m: F32, pose: Pose, cfg: AuditConfig
    ) -> dict:
        return density_sample(renderer, intr, depth_m, pose, cfg)

    def summarise(
        self, rows: list[dict], idx: list[int], intr: Intrinsics, cfg: AuditConfig
    ) -> tuple[dict[str, np.ndarray], dict]:
        k = cfg.audit.dense_k
        arrays = density_arrays(rows, idx, intr, k)
        summary = density_summary(arrays, intr) if rows else {"samples": 0}
        summary.update({"method": cfg.labels.labels.method, "dense_k": k, "sparse_k": 3})
        return arrays, summary

    def table(self, summary: dict) -> str:
        return density_table(summary)
