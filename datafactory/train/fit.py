"""The fit loop: optimisers, the learning-rate schedule, the losses, one training step
(:func:`train_step`) and one epoch of them (:func:`train_epoch`).

Two-stage training steps each net on its own loss; end-to-end one optimiser steps both
on the sum. Nothing here reads or writes files.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader

from datafactory.train.config import TrainSection
from datafactory.train.draws import Slot, train_rng
from datafactory.train.metrics import EpochLosses, mean_or_none
from datafactory.train.nets import GoToNet, PixelOut, as_input, depth_loss, norm_to_depth
from datafactory.train.predicted import PredictedOnce

Optimisers = Mapping[str, torch.optim.Optimizer]
"""``depth`` and / or ``pixel`` (one per net, two-stage), or ``all`` (end-to-end)."""


@dataclass(frozen=True)
class StepInfo:
    """What the progress callback hears after each training batch."""

    epoch: int
    epochs: int
    step: int
    steps: int
    depth_loss: float | None
    pixel_loss: float | None
    blocked_loss: float | None = None


Progress = Callable[[StepInfo], None]


def epoch_order(n: int, seed: int, epoch: int, limit: int | None) -> np.ndarray:
    """Positions 0..n-1 in epoch ``epoch``'s order: the first ``limit`` of them, or, where
    ``limit`` exceeds n, permutation after permutation up to ``limit`` (an epoch is then
    ``limit`` samples whatever the pool's size: the same budget at every size of a
    dataset-size curve)."""
    rng = train_rng(seed, Slot.ORDER, epoch)
    order = rng.permutation(n)
    if limit is None:
        return order
    while order.size < limit and n > 0:
        order = np.concatenate([order, rng.permutation(n)])
    return order[:limit]


def make_optimiser(params: Any, cfg: TrainSection) -> torch.optim.Optimizer:
    """``[train] optimizer``: the paper's SGD with momentum, or DenseDepth's Adam."""
    if cfg.optimizer == "adam":
        return torch.optim.Adam(params, lr=cfg.lr, weight_decay=cfg.weight_decay)
    return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)


def param_groups(net: nn.Module, encoder: nn.Module, cfg: TrainSection) -> Any:
    """``net``'s parameters for its optimiser: all of them in one group, or, with
    ``[train] encoder_lr_scale`` below 1, ``encoder``'s (the depth net's encoder, a part
    of ``net``) in a group of their own whose ``lr_scale`` :func:`set_lr` applies."""
    if cfg.encoder_lr_scale == 1.0:
        return net.parameters()  # one group: optimiser states as before the setting
    enc = {id(p) for p in encoder.parameters()}
    scale = cfg.encoder_lr_scale
    return [
        {"params": [p for p in net.parameters() if id(p) in enc], "lr": cfg.lr * scale},
        {"params": [p for p in net.parameters() if id(p) not in enc], "lr": cfg.lr},
    ]


def optimisers(model: GoToNet, cfg: TrainSection) -> dict[str, torch.optim.Optimizer]:
    """:data:`Optimisers` for ``cfg.stages`` (the encoder's parameters in their own group
    under ``encoder_lr_scale``, :func:`param_groups`)."""
    enc = model.depth_net.encoder
    if cfg.end_to_end:
        return {"all": _scaled(make_optimiser(param_groups(model, enc, cfg), cfg), cfg)}
    opts = {}
    if cfg.trains_depth:
        opts["depth"] = _scaled(make_optimiser(param_groups(model.depth_net, enc, cfg), cfg), cfg)
    if cfg.trains_pixels:
        opts["pixel"] = make_optimiser(model.pixel_net.parameters(), cfg)
    return opts


def _scaled(opt: torch.optim.Optimizer, cfg: TrainSection) -> torch.optim.Optimizer:
    """Mark the encoder's group (the first of two) with its ``lr_scale``."""
    if len(opt.param_groups) == 2:
        opt.param_groups[0]["lr_scale"] = cfg.encoder_lr_scale
    return opt


def encoder_frozen(cfg: TrainSection, epoch: int) -> bool:
    """Whether the depth net's encoder is frozen in 1-based ``epoch``: the warm-up of
    ``[train] encoder_frozen_epochs``."""
    return epoch <= cfg.encoder_frozen_epochs


def freeze_encoder(model: GoToNet, frozen: bool) -> None:
    """Freeze (no gradients, so no optimiser step, weight decay or momentum moves it; batch
    norms in eval mode, so their running statistics stay) or unfreeze the depth net's
    encoder. Unfreezing leaves its mode to the caller's ``train()``."""
    enc = model.depth_net.encoder
    for p in enc.parameters():
        p.requires_grad_(not frozen)
    if frozen:
        enc.eval()


def lr_at(cfg: TrainSection, step: int, total: int) -> float:
    """``[train] lr_schedule``'s rate at 0-based ``step`` of ``total`` (every epoch's)."""
    if cfg.lr_schedule == "constant" or total <= 1:
        return cfg.lr
    t = min(max(step, 0), total - 1) / (total - 1)
    return cfg.lr * (cfg.lr_final + (1.0 - cfg.lr_final) * 0.5 * (1.0 + math.cos(math.pi * t)))


def depth_loss_of(norm: Tensor, depth: Tensor, cfg: TrainSection) -> Tensor:
    """DenseDepth's loss with ``[train]``'s depth range and weights."""
    return depth_loss(
        norm,
        depth,
        cfg.depth_min_m,
        cfg.depth_max_m,
        cfg.ssim_weight,
        cfg.edge_weight,
        cfg.l1_weight,
    )


def candidate_loss(logits: Tensor, weights: Tensor) -> Tensor:
    """Cross-entropy of softmax(``logits``) (B, K) against the label weights (B, K) (each
    row sums to 1, or to 0 where the sample does not expose: left out); 0 when no row
    counts."""
    has = weights.sum(dim=1) > 0
    if not bool(has.any()):
        return logits.sum() * 0.0
    logp = nn.functional.log_softmax(logits[has], dim=1)
    return -(weights[has] * logp).sum(dim=1).mean()


def pixel_losses(
    out: PixelOut, target: Tensor, blocked: Tensor, cfg: TrainSection, cands: Tensor | None = None
) -> tuple[Tensor, Tensor]:
    """(MSE of the pixels in [-1, 1] units + ``candidate_weight`` x the candidate head's
    cross-entropy (:func:`candidate_loss`), binary cross-entropy of the blocked head, the
    blocked samples weighted ``blocked_pos_weight``)."""
    mse = nn.functional.mse_loss(out.pixels, target)
    if cfg.candidate_weight > 0 and cands is not None and out.candidate_logits is not None:
        mse = mse + cfg.candidate_weight * candidate_loss(out.candidate_logits, cands)
    pos = torch.tensor(cfg.blocked_pos_weight, dtype=out.blocked_logit.dtype, device=blocked.device)
    bce = nn.functional.binary_cross_entropy_with_logits(out.blocked_logit, blocked, pos_weight=pos)
    return mse, bce


def _step(opt: torch.optim.Optimizer, loss: Tensor) -> None:
    opt.zero_grad(set_to_none=True)
    loss.backward()
    opt.step()


def _end_to_end_step(
    model: GoToNet,
    rgb: Tensor,
    depth: Tensor,
    target: Tensor,
    blocked: Tensor,
    cfg: TrainSection,
    opt: torch.optim.Optimizer,
    cands: Tensor | None,
) -> dict[str, float]:
    norm, feat = model.depth_norm_and_feature(rgb)
    ld = depth_loss_of(norm, depth, cfg)
    out = model.pixels_from_depth(norm_to_depth(norm, cfg.depth_min_m, cfg.depth_max_m), feat)
    mse, bce = pixel_losses(out, target, blocked, cfg, cands)
    _step(opt, cfg.e2e_depth_weight * ld + mse + cfg.blocked_weight * bce)
    return {
        "depth": float(ld.detach()),
        "pixel": float(mse.detach()),
        "blocked": float(bce.detach()),
    }


def train_step(
    model: GoToNet,
    rgb: Tensor,
    depth: Tensor,
    target: Tensor,
    blocked: Tensor,
    cfg: TrainSection,
    opts: Optimisers,
    cands: Tensor | None = None,
    depth_in: Tensor | None = None,
) -> dict[str, float]:
    """One batch; returns its losses (``depth``, ``pixel`` (MSE), ``blocked`` (BCE)).

    Two-stage (``opts`` has ``depth`` and / or ``pixel``): a depth step on DenseDepth's
    loss, and a pixel step on MSE + blocked_weight x BCE, the pixel net fed ground-truth
    or predicted depth, detached: each loss trains its own net. End-to-end (``opts`` has
    ``all``): one step on e2e_depth_weight x depth loss + MSE + blocked_weight x BCE, the
    pixel net fed the prediction, not detached, so the pixel loss reaches the depth net
    through the gradient maps.

    Parameters
    ----------
    rgb : (B, 3, H, W) in [0, 1]; depth : (B, 1, H, W) metres, 0 = no hit;
    target : (B, 4) Goto and Lookat in [-1, 1] (:func:`~datafactory.train.transforms.to_unit`);
    blocked : (B,) float32, 1 where no candidate move is valid;
    cands : (B, 9) float32 the labels' candidate weights (the candidate head's target,
    used when ``candidate_weight`` > 0; its cross-entropy is added to ``pixel``).
    depth_in : (B, 1, h, w) metres, the frozen depth net's prediction for this batch made
    beforehand (``predict_depth_once``); the pixel step reads it instead of running the
    depth net on ``rgb``.
    """
    if "all" in opts:
        return _end_to_end_step(model, rgb, depth, target, blocked, cfg, opts["all"], cands)
    res: dict[str, float] = {}
    norm = None
    if "depth" in opts:
        norm = model.depth_net(rgb)
        loss = depth_loss_of(norm, depth, cfg)
        _step(opts["depth"], loss)
        res["depth"] = float(loss.detach())
    if "pixel" in opts:
        if cfg.pixel_input == "gt":
            depth_in = depth
        elif depth_in is None:
            if norm is None:
                with torch.no_grad():
                    norm = model.depth_net(rgb)
            depth_in = norm_to_depth(norm.detach(), cfg.depth_min_m, cfg.depth_max_m)
        # a pixel_rgb pixel net reads the encoder's features: no gradient reaches the
        # encoder here (a two-stage step trains each net on its own loss)
        with torch.no_grad():
            feat = model.rgb_feature(rgb)
        out = model.pixels_from_depth(depth_in, feat)
        mse, bce = pixel_losses(out, target, blocked, cfg, cands)
        _step(opts["pixel"], mse + cfg.blocked_weight * bce)
        res["pixel"], res["blocked"] = float(mse.detach()), float(bce.detach())
    return res


def set_lr(opts: Optimisers, rate: float) -> None:
    """The schedule's ``rate`` into every parameter group, times the group's ``lr_scale``
    (the encoder's ``encoder_lr_scale``; 1 for the rest)."""
    for opt in opts.values():
        for group in opt.param_groups:
            group["lr"] = rate * group.get("lr_scale", 1.0)


def _batch_step(
    model: GoToNet,
    batch: dict[str, Tensor],
    cfg: TrainSection,
    opts: Optimisers,
    device: torch.device,
    once: PredictedOnce | None,
) -> dict[str, float]:
    rgb, depth = as_input(batch["rgb"], device), as_input(batch["depth"], device)
    depth_in = None
    if once is not None:
        norm = once.batch(batch["index"], batch["crop"], batch["flip"])
        depth_in = as_input(norm_to_depth(norm, cfg.depth_min_m, cfg.depth_max_m), device)
    return train_step(
        model,
        rgb,
        depth,
        batch["target"].to(device),
        batch["blocked"].to(device),
        cfg,
        opts,
        batch["candidates"].to(device),
        depth_in,
    )


def train_epoch(
    model: GoToNet,
    loader: DataLoader,
    cfg: TrainSection,
    opts: Optimisers,
    device: torch.device,
    epoch: int,
    progress: Progress | None = None,
    once: PredictedOnce | None = None,
) -> EpochLosses:
    """One pass over ``loader`` (:func:`train_step` each, at the
    schedule's rate); the mean of each loss. With ``once``, the pixel net reads its crops
    of the predictions made before the run. The depth net's encoder is frozen in the
    warm-up epochs (:func:`encoder_frozen`), fine-tuned after."""
    model.train()
    if not ({"depth", "all"} & set(opts)):
        model.depth_net.eval()  # a loaded depth net that only feeds the pixel net
    if not ({"pixel", "all"} & set(opts)):
        model.pixel_net.eval()
    if {"depth", "all"} & set(opts):
        freeze_encoder(model, encoder_frozen(cfg, epoch))
    losses: dict[str, list[float]] = {"depth": [], "pixel": [], "blocked": []}
    steps = len(loader)
    for step, batch in enumerate(loader, 1):
        set_lr(opts, lr_at(cfg, (epoch - 1) * steps + step - 1, steps * cfg.epochs))
        for k, v in _batch_step(model, batch, cfg, opts, device, once).items():
            losses[k].append(v)
        if progress is not None:
            last = {k: (v[-1] if v else None) for k, v in losses.items()}
            progress(
                StepInfo(
                    epoch, cfg.epochs, step, steps, last["depth"], last["pixel"], last["blocked"]
                )
            )
    return EpochLosses(
        depth=mean_or_none(losses["depth"]),
        pixel=mean_or_none(losses["pixel"]),
        blocked=mean_or_none(losses["blocked"]),
    )
