"""The evaluator: one validation pass of GoToNet, as an :class:`~datafactory.train.metrics.EvalResult`.

Goto / Lookat RMSE with ground-truth depth and with predicted depth (when a depth net is
trained or loaded), the depth net's errors on pixels that hit something, the blocked
head's precision and recall (a call is p > 1/2) and, when it is trained, the candidate
head's. And the image-blind baselines a model must beat (:func:`constant_baselines`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader

from datafactory.train.config import TrainSection
from datafactory.train.data import read_index
from datafactory.train.fit import depth_loss_of
from datafactory.train.metrics import (
    Baselines,
    BlindScores,
    BlockedScores,
    CandidateScores,
    DepthScores,
    EvalResult,
    PixelScores,
    Source,
    mean_or_none,
)
from datafactory.train.nets import (
    GoToNet,
    PixelOut,
    as_input,
    averaged,
    candidate_grid_px,
    mirrored,
    norm_to_depth,
)
from datafactory.train.transforms import from_unit

UNIT_TO_224PX = 112.0
"""A [-1, 1] coordinate's error in pixels of a 224 x 224 image (half its width)."""


def blocked_scores(prob: np.ndarray, truth: np.ndarray) -> BlockedScores:
    """Precision and recall of ``prob > 0.5`` against ``truth`` (None where undefined:
    no sample called blocked, or none blocked)."""
    call = prob > 0.5
    tp = int((call & truth).sum())
    return BlockedScores(
        precision=tp / int(call.sum()) if call.any() else None,
        recall=tp / int(truth.sum()) if truth.any() else None,
        called=float(call.mean()) if call.size else None,
    )


def candidate_scores(
    best: np.ndarray, cand_w: np.ndarray, goto_px: np.ndarray, cam_wh: tuple[int, int]
) -> CandidateScores:
    """The candidate head on the exposing samples: how often its most likely move
    ``best`` (N,) is the labels' most weighted one (``cand_w`` (N, 9)), and the RMSE
    (camera px) of that move's pixel against the label's Goto ``goto_px`` (N, 2) (beside
    ``goto_rmse_px``: the error of flying the head's choice)."""
    has = cand_w.sum(axis=1) > 0
    if not has.any():
        return CandidateScores(top1=None, goto_rmse_px=None)
    err = candidate_grid_px(*cam_wh)[best[has]] - goto_px[has]
    return CandidateScores(
        top1=float((best[has] == cand_w[has].argmax(axis=1)).mean()),
        goto_rmse_px=float(np.sqrt((err**2).mean())),
    )


def _rmse(sq: list[np.ndarray], scale: float = 1.0) -> float:
    # scaled before the cast, in the errors' own float32, as metrics.json always had it
    return float(scale * np.sqrt(np.concatenate(sq).mean()))


@dataclass
class _PixelSums:
    """One depth source's squared errors, blocked probabilities and candidate choices,
    batch by batch (``single*``: the single pass under ``[train] test_flip``)."""

    sq_px: list[np.ndarray] = field(default_factory=list)  # (B, 2 points, 2 coords)
    sq_unit: list[np.ndarray] = field(default_factory=list)  # (B, 4)
    single_px: list[np.ndarray] = field(default_factory=list)
    single_unit: list[np.ndarray] = field(default_factory=list)
    prob: list[np.ndarray] = field(default_factory=list)
    best: list[np.ndarray] = field(default_factory=list)

    def add(
        self, out: PixelOut, target: np.ndarray, cam_wh: tuple[int, int], single: bool = False
    ) -> None:
        """Add a batch's answer ``out`` against ``target`` (B, 4) in [-1, 1]; ``single``:
        only its pixels, as the single pass."""
        unit = out.pixels.cpu().numpy()
        sq_px = (from_unit(unit.reshape(-1, 2, 2), *cam_wh) - _px(target, cam_wh)) ** 2
        if single:
            self.single_px.append(sq_px)
            self.single_unit.append((unit - target) ** 2)
            return
        self.sq_px.append(sq_px)
        self.sq_unit.append((unit - target) ** 2)
        self.prob.append(torch.sigmoid(out.blocked_logit).cpu().numpy())
        if out.candidate_logits is not None:
            self.best.append(out.candidate_logits.argmax(dim=1).cpu().numpy())

    def scores(self, truth: np.ndarray, labels: _LabelSums, cfg: TrainSection) -> PixelScores:
        e = np.concatenate(self.sq_px)
        candidate = None
        if cfg.candidate_weight > 0 and self.best:
            candidate = candidate_scores(
                np.concatenate(self.best),
                np.concatenate(labels.cand_w),
                np.concatenate(labels.goto_px),
                labels.cam_wh,
            )
        return PixelScores(
            goto_rmse_px=float(np.sqrt(e[:, 0].mean())),
            lookat_rmse_px=float(np.sqrt(e[:, 1].mean())),
            rmse_px=float(np.sqrt(e.mean())),
            rmse_224px=_rmse(self.sq_unit, UNIT_TO_224PX),
            blocked=blocked_scores(np.concatenate(self.prob), truth),
            single_rmse_px=_rmse(self.single_px) if self.single_px else None,
            single_rmse_224px=_rmse(self.single_unit, UNIT_TO_224PX) if self.single_unit else None,
            candidate=candidate,
        )


def _px(target: np.ndarray, cam_wh: tuple[int, int]) -> np.ndarray:
    """(B, 4) in [-1, 1] -> (B, 2 points, 2 coords) camera pixels."""
    return from_unit(target.reshape(-1, 2, 2), *cam_wh)


@dataclass
class _LabelSums:
    """The validation labels, batch by batch."""

    cam_wh: tuple[int, int]
    blocked: list[np.ndarray] = field(default_factory=list)
    cand_w: list[np.ndarray] = field(default_factory=list)
    goto_px: list[np.ndarray] = field(default_factory=list)

    def add(self, batch: dict[str, Tensor]) -> None:
        self.blocked.append(batch["blocked"].numpy() > 0.5)
        self.cand_w.append(batch["candidates"].numpy())
        self.goto_px.append(_px(batch["target"].numpy(), self.cam_wh)[:, 0])

    def truth(self) -> np.ndarray:
        return np.concatenate(self.blocked) if self.blocked else np.zeros(0, bool)


@dataclass
class _DepthSums:
    """The depth net's per-batch figures on the pixels that hit something."""

    loss: list[float] = field(default_factory=list)
    abs_rel: list[float] = field(default_factory=list)
    sq: list[float] = field(default_factory=list)
    delta1: list[float] = field(default_factory=list)

    def add(self, norm: Tensor, depth: Tensor, cfg: TrainSection) -> Tensor:
        """Add a batch's prediction ``norm`` against ``depth`` (B, 1, H, W) metres, 0 = no
        hit; returns the prediction in metres at the net's own resolution."""
        self.loss.append(float(depth_loss_of(norm, depth, cfg)))
        pred_m = norm_to_depth(norm, cfg.depth_min_m, cfg.depth_max_m)
        up = nn.functional.interpolate(
            pred_m, size=depth.shape[-2:], mode="bilinear", align_corners=False
        )
        valid = depth > 0
        gt = depth.clamp(cfg.depth_min_m, cfg.depth_max_m)[valid]
        pr = up[valid]
        if gt.numel():
            self.abs_rel.append(float(((pr - gt).abs() / gt).mean()))
            self.sq.append(float(((pr - gt) ** 2).mean()))
            self.delta1.append(float((torch.maximum(pr / gt, gt / pr) < 1.25).float().mean()))
        return pred_m

    def scores(self) -> DepthScores:
        return DepthScores(
            loss=mean_or_none(self.loss),
            abs_rel=mean_or_none(self.abs_rel),
            rmse_m=math.sqrt(float(np.mean(self.sq))) if self.sq else None,
            delta1=mean_or_none(self.delta1),
        )


def _pixel_pass(
    model: GoToNet,
    rgb: Tensor,
    source: Source,
    depth_m: Tensor,
    target: np.ndarray,
    sums: _PixelSums,
    cfg: TrainSection,
    cam_wh: tuple[int, int],
) -> None:
    """The pixel net on ``depth_m``; with ``[train] test_flip`` its answer averaged with
    the mirrored image's (its predicted depth, or the true depth mirrored), the single
    pass kept beside it."""
    out = model.pixels_from_depth(depth_m, model.rgb_feature(rgb))
    if cfg.test_flip:
        sums.add(out, target, cam_wh, single=True)
        rgb_m = rgb.flip(-1)
        flipped = model.predict_depth_m(rgb_m) if source == "pred" else depth_m.flip(-1)
        out = averaged(out, mirrored(model.pixels_from_depth(flipped, model.rgb_feature(rgb_m))))
    sums.add(out, target, cam_wh)


def evaluate(
    model: GoToNet,
    loader: DataLoader,
    cfg: TrainSection,
    cam_wh: tuple[int, int],
    device: torch.device,
) -> EvalResult:
    """The validation figures of ``model`` on ``loader`` (:class:`EvalResult`). With
    ``[train] test_flip`` every figure of the pixel net is of the flip-averaged answer
    (:meth:`GoToNet.predict_flip`; the depth figures stay the single pass), and
    ``single_rmse_px`` / ``single_rmse_224px`` give the single pass beside it."""
    model.eval()
    has_depth, has_pixels = cfg.has_depth_net, cfg.has_pixel_net
    labels = _LabelSums(cam_wh)
    depth_sums = _DepthSums()
    pixel_sums: dict[Source, _PixelSums] = {"gt": _PixelSums(), "pred": _PixelSums()}
    with torch.no_grad():
        for batch in loader:
            rgb, depth = as_input(batch["rgb"], device), as_input(batch["depth"], device)
            target = batch["target"].numpy()
            labels.add(batch)
            sources: list[tuple[Source, Tensor]] = [("gt", depth)]
            if has_depth:
                sources.append(("pred", depth_sums.add(model.depth_net(rgb), depth, cfg)))
            for source, depth_m in sources if has_pixels else []:
                _pixel_pass(model, rgb, source, depth_m, target, pixel_sums[source], cfg, cam_wh)
    truth = labels.truth()
    scores = {
        s: sums.scores(truth, labels, cfg) if sums.sq_px else None for s, sums in pixel_sums.items()
    }
    return EvalResult(
        gt_depth=scores["gt"],
        pred_depth=scores["pred"],
        blocked_rate=float(truth.mean()) if has_pixels and truth.size else None,
        depth=depth_sums.scores() if has_depth else None,
    )


def constant_baselines(
    run_dir: Path, train_idx: np.ndarray, val_idx: np.ndarray, cam_wh: tuple[int, int]
) -> Baselines:
    """RMSE (px) on the validation set of two predictors that ignore the image: the image
    centre, and the mean training label. A trained model has to beat both to have learnt
    anything from the pixels."""
    root = Path(run_dir)
    index = read_index(root)
    import zarr

    from datafactory.io.shard import read_array

    groups = [zarr.open_group(str(root / s["path"]), mode="r") for s in index["shards"]]
    lab = np.concatenate(
        [np.stack([read_array(g, "goto"), read_array(g, "lookat")], axis=1) for g in groups]
    ).astype(np.float64)  # (N, 2, 2)
    val = lab[val_idx]
    centre = np.array([(cam_wh[0] - 1) / 2.0, (cam_wh[1] - 1) / 2.0])
    to_224 = 224.0 / np.array(cam_wh, np.float64)  # pixels of a 224 x 224 image, per axis

    def blind(pred: np.ndarray) -> BlindScores:
        e = (val - pred) ** 2
        return BlindScores(
            goto_rmse_px=float(np.sqrt(e[:, 0].mean())),
            lookat_rmse_px=float(np.sqrt(e[:, 1].mean())),
            rmse_px=float(np.sqrt(e.mean())),
            rmse_224px=float(np.sqrt((e * to_224**2).mean())),
        )

    return Baselines(
        centre=blind(centre[None, None]), mean_label=blind(lab[train_idx].mean(0)[None])
    )
