"""Typed training and validation figures, and the ``metrics.json`` they are written as.

The evaluator (:func:`datafactory.train.evaluate.evaluate`) returns an
:class:`EvalResult`; an epoch is an :class:`EpochRecord`. Only :meth:`EvalResult.record`
and :meth:`EpochRecord.record` spell ``metrics.json``'s keys (``goto_rmse_px_gt_depth``,
``val_rmse_224px_pred_depth_single``, ...); nothing reads them back to decide anything.
Imports nothing heavy (no PyTorch), so the command line can print the paper's figure
before training starts.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

PAPER_RMSE_224PX = 29.23
"""The paper's GoToNet validation RMSE, Goto and Lookat together, in pixels of its
224 x 224 images: the figure ``rmse_224px`` is set beside."""

Source = Literal["gt", "pred"]
"""Where the pixel net's depth came from: the ground truth, or the depth net's prediction."""

Figure = float | None
"""A figure, or None where it is undefined (no sample it applies to)."""


def fmt(v: Figure, f: str = ".3f") -> str:
    return "-" if v is None else format(v, f)


def mean_or_none(values: list[float]) -> Figure:
    return float(np.mean(values)) if values else None


@dataclass(frozen=True)
class BlockedScores:
    """The blocked head's calls (p > 1/2) against the blocked flags."""

    precision: Figure
    """None when no sample is called blocked."""
    recall: Figure
    """None when no sample is blocked."""
    called: Figure
    """The fraction of samples called blocked."""


@dataclass(frozen=True)
class CandidateScores:
    """The candidate head on the samples that expose something."""

    top1: Figure
    """How often its most likely move is the labels' most weighted one."""
    goto_rmse_px: Figure
    """RMSE (camera px) of that move's pixel against the label's Goto."""


@dataclass(frozen=True)
class PixelScores:
    """The pixel net's validation figures from one depth source. RMSE over samples and
    both coordinates, sqrt(mean((pred - label)^2)), in camera pixels; ``rmse_224px`` the
    same error in pixels of a 224 x 224 image (the normalised error x 112)."""

    goto_rmse_px: float
    lookat_rmse_px: float
    rmse_px: float
    """Over all four numbers (the paper's figure)."""
    rmse_224px: float
    blocked: BlockedScores
    single_rmse_px: Figure = None
    """``[train] test_flip``: the single pass's ``rmse_px`` (the others are flip-averaged);
    None without it."""
    single_rmse_224px: Figure = None
    candidate: CandidateScores | None = None
    """None unless the candidate head is trained (``candidate_weight`` > 0)."""

    def record(self, source: Source) -> dict[str, Figure]:
        s = f"{source}_depth"
        out: dict[str, Figure] = {
            f"goto_rmse_px_{s}": self.goto_rmse_px,
            f"lookat_rmse_px_{s}": self.lookat_rmse_px,
            f"rmse_px_{s}": self.rmse_px,
            f"rmse_224px_{s}": self.rmse_224px,
        }
        if self.single_rmse_px is not None:
            out[f"rmse_px_{s}_single"] = self.single_rmse_px
            out[f"rmse_224px_{s}_single"] = self.single_rmse_224px
        if self.candidate is not None:
            out[f"candidate_top1_{s}"] = self.candidate.top1
            out[f"candidate_goto_rmse_px_{s}"] = self.candidate.goto_rmse_px
        out[f"blocked_precision_{s}"] = self.blocked.precision
        out[f"blocked_recall_{s}"] = self.blocked.recall
        out[f"blocked_called_{s}"] = self.blocked.called
        return out


@dataclass(frozen=True)
class DepthScores:
    """The depth net's validation figures on the pixels that hit something."""

    loss: Figure
    """DenseDepth's loss, the training objective."""
    abs_rel: Figure
    rmse_m: Figure
    delta1: Figure
    """The fraction with max(pred / gt, gt / pred) < 1.25."""


@dataclass(frozen=True)
class EvalResult:
    """One validation pass."""

    gt_depth: PixelScores | None
    """The pixel net fed the true depth; None without a pixel net."""
    pred_depth: PixelScores | None
    """The pixel net fed the depth net's prediction; None without both nets."""
    blocked_rate: Figure
    """The fraction of validation samples that are blocked."""
    depth: DepthScores | None
    """None without a depth net."""

    @property
    def sources(self) -> list[tuple[Source, PixelScores]]:
        pairs: list[tuple[Source, PixelScores | None]] = [
            ("gt", self.gt_depth),
            ("pred", self.pred_depth),
        ]
        return [(s, p) for s, p in pairs if p is not None]

    def record(self) -> dict[str, Figure]:
        """``metrics.json``'s ``final`` (an epoch's ``val_*`` without the prefix)."""
        out: dict[str, Figure] = {}
        for source, scores in self.sources:
            out.update(scores.record(source))
        if self.sources:
            out["blocked_rate"] = self.blocked_rate
        if self.depth is not None:
            out["depth_loss"] = self.depth.loss
            out["depth_abs_rel"] = self.depth.abs_rel
            out["depth_rmse_m"] = self.depth.rmse_m
            out["depth_delta1"] = self.depth.delta1
        return out


@dataclass(frozen=True)
class BlindScores:
    """A predictor that ignores the image, on the validation set (camera px)."""

    goto_rmse_px: float
    lookat_rmse_px: float
    rmse_px: float
    rmse_224px: float


@dataclass(frozen=True)
class Baselines:
    """What a model must beat to have learnt anything from the pixels."""

    centre: BlindScores
    """Always the image centre."""
    mean_label: BlindScores
    """Always the mean training label."""

    @property
    def best_rmse_px(self) -> float:
        """The lower RMSE (camera px) of the two."""
        return min(self.centre.rmse_px, self.mean_label.rmse_px)

    def record(self) -> dict[str, float]:
        out = {}
        for name, b in (("centre", self.centre), ("mean_label", self.mean_label)):
            out[f"{name}_goto_rmse_px"] = b.goto_rmse_px
            out[f"{name}_lookat_rmse_px"] = b.lookat_rmse_px
            out[f"{name}_rmse_px"] = b.rmse_px
            out[f"{name}_rmse_224px"] = b.rmse_224px
        return out

    def line(self, cam_wh: tuple[int, int]) -> str:
        """The log line that says what a model must beat."""
        return (
            f"image-blind baselines on the held-out scenes ({cam_wh[0]} x {cam_wh[1]} px): "
            f"the image centre {self.centre.rmse_px:.1f} px, the mean training label "
            f"{self.mean_label.rmse_px:.1f} px (the paper: {PAPER_RMSE_224PX} px on 224 x 224)"
        )


@dataclass(frozen=True)
class EpochLosses:
    """The mean training losses of an epoch; None for a loss no step computed."""

    depth: Figure
    pixel: Figure
    """MSE in [-1, 1] units (+ the candidate head's cross-entropy)."""
    blocked: Figure
    """The blocked head's binary cross-entropy."""


@dataclass(frozen=True)
class EpochRecord:
    """One finished epoch: ``metrics.json``'s ``history`` row."""

    epoch: int
    losses: EpochLosses
    train_samples: int
    train_s: float
    val_s: float
    val: EvalResult

    def record(self) -> dict[str, Any]:
        return {
            "epoch": self.epoch,
            "train_depth_loss": self.losses.depth,
            "train_pixel_loss": self.losses.pixel,
            "train_blocked_loss": self.losses.blocked,
            "train_samples": self.train_samples,
            "train_s": self.train_s,
            "val_s": self.val_s,
            **{f"val_{k}": v for k, v in self.val.record().items()},
        }


def _source_words(source: Source, scores: PixelScores, baselines: Baselines | None) -> str:
    txt = (
        f"val RMSE ({source} depth) goto {fmt(scores.goto_rmse_px, '.1f')}"
        f" / lookat {fmt(scores.lookat_rmse_px, '.1f')} / all {fmt(scores.rmse_px, '.1f')} px"
    )
    if baselines is not None:
        blind = baselines.best_rmse_px
        txt += (
            f" (blind: centre {baselines.centre.rmse_px:.1f}, mean label "
            f"{baselines.mean_label.rmse_px:.1f} px)"
        )
        if scores.rmse_px >= blind:
            txt += f": no better than the best blind guess ({blind:.1f} px)"
    return txt


def epoch_line(rec: EpochRecord, baselines: Baselines | None = None) -> str:
    """One epoch's summary: losses, validation RMSE beside the blind baselines (and a
    warning where the model is no better than the best of them), depth and blocked
    figures (of the predicted depth where there is one: what the model flies on)."""
    parts = [f"epoch {rec.epoch}: {rec.train_s:.0f} s"]
    if rec.losses.depth is not None:
        parts.append(f"depth loss {fmt(rec.losses.depth)}")
    if rec.losses.pixel is not None:
        parts.append(f"pixel loss {fmt(rec.losses.pixel, '.4f')}")
    val = rec.val
    parts += [_source_words(source, scores, baselines) for source, scores in val.sources]
    if val.depth is not None and val.depth.abs_rel is not None:
        parts.append(f"depth abs rel {fmt(val.depth.abs_rel)}")
    if val.sources:
        source, scores = val.sources[-1]
        parts.append(
            f"blocked ({source} depth) precision {fmt(scores.blocked.precision, '.2f')}"
            f" recall {fmt(scores.blocked.recall, '.2f')} (rate {fmt(val.blocked_rate, '.2f')})"
        )
    return "; ".join(parts)


def metrics_record(
    info: Mapping[str, Any], history: list[dict[str, Any]], baselines: Baselines
) -> dict[str, Any]:
    """``metrics.json``: the last epoch's validation figures (``final``), the timings, the
    blind baselines and the paper's figure, the history and ``train.json``'s ``info``.
    ``history`` is the rows as written (a resumed run's earlier rows come from its
    checkpoint)."""
    last = history[-1] if history else {}
    final = {k.removeprefix("val_"): v for k, v in last.items() if k.startswith("val_")}
    final.pop("s", None)
    times = [h["train_s"] for h in history]
    per_sample = [h["train_s"] / max(h["train_samples"], 1) for h in history]
    return {
        "final": final,
        "epochs_done": last.get("epoch", 0),
        "epoch_train_s_mean": float(np.mean(times)) if times else None,
        "train_s_total": float(np.sum(times)) if times else None,
        "train_s_per_sample_mean": float(np.mean(per_sample)) if per_sample else None,
        "full_epoch_train_s_estimate": (
            float(np.mean(per_sample)) * info["train_samples"] if per_sample else None
        ),
        "baselines": baselines.record(),
        "best_blind_rmse_px": baselines.best_rmse_px,
        "paper_rmse_px": PAPER_RMSE_224PX,
        "history": history,
        "info": dict(info),
    }
