"""``datafactory train``'s driver: fit GoToNet to a finished run, epoch by epoch.

OUT after a run::

    train.json               what was trained on, and with what (the resolved [train])
    checkpoints/last.pt      the latest epoch, everything a resume needs
    model.pt                 the latest epoch's weights, for inference (ModelPolicy)
    metrics.json             per-epoch history and the final validation figures
    qa/index.html            loss curves (qa/loss_curves.png) and validation samples

Determinism: the weights are initialised after ``torch.manual_seed(seed)``, the sample
order of epoch e is a permutation drawn from (seed, e), each augmentation from (seed,
e, sample index) (:mod:`datafactory.train.data`); nothing else draws. A resume loads the
weights, the optimisers' momentum and the RNG states of the last finished epoch, so on
the CPU (with the same thread count) it continues bit-identically.
"""

from __future__ import annotations

import math
import os
import platform
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import Tensor, nn
from torch.utils.data import DataLoader

from datafactory.errors import ManifestError, ShardError
from datafactory.io.atomic import write_json
from datafactory.io.lock import RunLock
from datafactory.manifest import LabelsSection
from datafactory.train.checkpoint import MODEL_FORMAT, check_record, net_state, save_atomic
from datafactory.train.config import TrainSection
from datafactory.train.data import (
    JoinedSamples,
    RunSamples,
    blocked_flags,
    read_index,
    run_split,
    scene_ids,
    subset,
)
from datafactory.train.nets import (
    SIZES,
    GoToNet,
    PixelOut,
    as_input,
    averaged,
    candidate_grid_px,
    depth_loss,
    load_pixel_state,
    mirrored,
    norm_to_depth,
)
from datafactory.train.predicted import PredictedOnce, predict_whole
from datafactory.train.pretrained import (
    WeightsError,
    is_state_dict,
    load_densenet161,
    load_vgg16,
    read_state_file,
)
from datafactory.train.transforms import from_unit

ORDER_KEY = 3
"""Spawn-key prefix of the per-epoch sample-order generator."""
RESUMABLE_CHANGES = frozenset({"epochs", "num_workers", "device", "cache_in_memory", "test_flip"})
"""[train] settings a resume may change (the rest must equal the checkpoint's)."""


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


def pick_device(cfg: TrainSection) -> torch.device:
    if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ManifestError('[train] device = "cuda": no CUDA device is available here')
        return torch.device("cuda")
    return torch.device("cpu")


def set_threads(cfg: TrainSection) -> int:
    """Threads for torch (``[train] threads``, 0 = every core); also flushes denormal
    floats to zero on the CPU. Under weight decay the weights of a dead channel, and
    Adam's first moment of them, shrink geometrically into the denormal range, where x86
    arithmetic is tens of times slower: a 36-epoch run's epochs went from 90 s to 359 s
    with 50,000 such numbers in its weights and optimiser (BENCHMARKS.md). Values below
    1.2e-38 change no prediction."""
    n = cfg.threads or (os.cpu_count() or 1)
    torch.set_num_threads(n)
    torch.set_flush_denormal(True)
    return n


def trains_depth(cfg: TrainSection) -> bool:
    return cfg.stages in ("depth", "both", "end-to-end")


def trains_pixels(cfg: TrainSection) -> bool:
    return cfg.stages in ("pixel", "both", "end-to-end")


def end_to_end(cfg: TrainSection) -> bool:
    return cfg.stages == "end-to-end"


def epoch_order(n: int, seed: int, epoch: int, limit: int | None) -> np.ndarray:
    """Positions 0..n-1 in epoch ``epoch``'s order: the first ``limit`` of them, or, where
    ``limit`` exceeds n, permutation after permutation up to ``limit`` (an epoch is then
    ``limit`` samples whatever the pool's size: the same budget at every size of a
    dataset-size curve)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(ORDER_KEY, epoch)))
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


def lr_at(cfg: TrainSection, step: int, total: int) -> float:
    """``[train] lr_schedule``'s rate at 0-based ``step`` of ``total`` (every epoch's)."""
    if cfg.lr_schedule == "constant" or total <= 1:
        return cfg.lr
    t = min(max(step, 0), total - 1) / (total - 1)
    return cfg.lr * (cfg.lr_final + (1.0 - cfg.lr_final) * 0.5 * (1.0 + math.cos(math.pi * t)))


def build_model(cfg: TrainSection, loaded: dict[str, str] | None = None) -> GoToNet:
    """GoToNet of ``cfg.size``, seeded, with any local weights the config names: a model
    file or checkpoint of ours, or a torchvision DenseNet-161 / VGG16 state dict
    (:mod:`datafactory.train.pretrained`, ``paper`` size). ``loaded`` (if given) hears
    what each file was read as."""
    torch.manual_seed(cfg.seed)
    model = GoToNet(SIZES[cfg.size], cfg.depth_min_m, cfg.depth_max_m)
    for key, where in (("depth_net", cfg.depth_weights), ("pixel_net", cfg.pixel_weights)):
        if where is None:
            continue
        setting = f"[train] {key.replace('_net', '')}_weights = {where!r}"
        p = Path(where)
        obj = read_state_file(p / "model.pt" if p.is_dir() else p)
        if is_state_dict(obj):  # a torchvision file
            if cfg.size != "paper":
                raise WeightsError(
                    f"{setting}: a torchvision state dict fits size 'paper' only "
                    f"(DenseNet-161, VGG16's widths), not {cfg.size!r}"
                )
            if key == "depth_net":
                load_densenet161(model.depth_net, obj, where)
                what = "torchvision DenseNet-161 encoder"
            else:
                load_vgg16(model.pixel_net, obj, where)
                what = "torchvision VGG16 conv1_1..conv3_1"
            if loaded is not None:
                loaded[key] = what
            continue
        src = check_record(obj, where)
        size = src.get("size", (src.get("train") or {}).get("size"))
        state = net_state(src, key)
        same = [n for n, z in SIZES.items() if z.net_shape(key) == SIZES[cfg.size].net_shape(key)]
        if size not in same or state is None:
            raise ManifestError(
                f"{setting}: holds "
                f"{'no ' + key if state is None else 'size ' + str(size)}; "
                f"need a {key} of size {' or '.join(repr(n) for n in same)}"
            )
        if key == "depth_net":
            model.depth_net.load_state_dict(state)
            what = "datafactory model"
        else:
            has_blocked = load_pixel_state(model.pixel_net, state)
            what = "datafactory model" + ("" if has_blocked else " (no blocked head)")
        if loaded is not None:
            loaded[key] = what
    return model


def _needs_depth_net(cfg: TrainSection) -> bool:
    return trains_depth(cfg) or cfg.depth_weights is not None


def _has_pixel_net(cfg: TrainSection) -> bool:
    return trains_pixels(cfg) or cfg.pixel_weights is not None


def _check(cfg: TrainSection) -> None:
    if cfg.stages == "pixel" and cfg.pixel_input == "predicted" and cfg.depth_weights is None:
        raise ManifestError(
            '[train] stages = "pixel" with pixel_input = "predicted" needs a trained depth '
            "net: set [train] depth_weights to a model file, or train both stages"
        )
    if end_to_end(cfg) and (cfg.depth_weights is None or cfg.pixel_weights is None):
        raise ManifestError(
            '[train] stages = "end-to-end" fine-tunes the two-stage model as a whole: set '
            "[train] depth_weights and pixel_weights (a two-stage run's model.pt)"
        )


def _mean_or_none(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def _blocked_scores(prob: np.ndarray, truth: np.ndarray) -> dict[str, float | None]:
    """Precision and recall of ``prob > 0.5`` against ``truth`` (None where undefined:
    no sample called blocked, or none blocked)."""
    call = prob > 0.5
    tp = int((call & truth).sum())
    return {
        "precision": tp / int(call.sum()) if call.any() else None,
        "recall": tp / int(truth.sum()) if truth.any() else None,
        "called": float(call.mean()) if call.size else None,
    }


def _candidate_scores(
    best: np.ndarray,
    cand_w: list[np.ndarray],
    labels_px: list[np.ndarray],
    cam_wh: tuple[int, int],
    name: str,
) -> dict[str, float | None]:
    """The candidate head on the exposing samples: how often its most likely move is the
    labels' most weighted one, and the RMSE (camera px) of that move's pixel against the
    label's Goto (beside ``goto_rmse_px_*``: the error of flying the head's choice)."""
    w = np.concatenate(cand_w)
    has = w.sum(axis=1) > 0
    if not has.any():
        return {f"candidate_top1_{name}_depth": None, f"candidate_goto_rmse_px_{name}_depth": None}
    grid = candidate_grid_px(*cam_wh)
    goto = np.concatenate(labels_px)[has]
    err = grid[best[has]] - goto
    return {
        f"candidate_top1_{name}_depth": float((best[has] == w[has].argmax(axis=1)).mean()),
        f"candidate_goto_rmse_px_{name}_depth": float(np.sqrt((err**2).mean())),
    }


def evaluate(
    model: GoToNet,
    loader: DataLoader,
    cfg: TrainSection,
    cam_wh: tuple[int, int],
    device: torch.device,
) -> dict[str, float | None]:
    """Validation figures: Goto / Lookat RMSE in camera pixels with ground-truth depth
    (``*_gt_depth``) and with predicted depth (``*_pred_depth``, when a depth net is
    trained or loaded), the depth net's errors on pixels that hit something, and the
    blocked head's precision and recall (a call is p > 1/2).

    RMSE over samples and both coordinates, sqrt(mean((pred - label)^2)); ``rmse_px`` over
    all four numbers (the paper's figure: 29.23 px on 224 x 224); ``rmse_224px`` the same
    error in pixels of a 224 x 224 image (the normalised error x 112), to set beside the
    paper's whatever the camera.

    With ``[train] test_flip`` every figure of the pixel net is of the flip-averaged
    answer (:meth:`GoToNet.predict_flip`; the depth figures stay the single pass), and
    ``rmse_px_*_single`` / ``rmse_224px_*_single`` give the single pass beside it.
    """
    model.eval()
    has_depth, has_pixels = _needs_depth_net(cfg), _has_pixel_net(cfg)
    sq: dict[str, list[np.ndarray]] = {"gt": [], "pred": []}
    sq_unit: dict[str, list[np.ndarray]] = {"gt": [], "pred": []}
    # test_flip: the single pass's squared errors, in camera pixels and in unit coordinates
    single: dict[str, list[np.ndarray]] = {"gt": [], "pred": []}
    single_unit: dict[str, list[np.ndarray]] = {"gt": [], "pred": []}
    probs: dict[str, list[np.ndarray]] = {"gt": [], "pred": []}
    best: dict[str, list[np.ndarray]] = {"gt": [], "pred": []}
    cand_w: list[np.ndarray] = []
    labels_px: list[np.ndarray] = []
    truth: list[np.ndarray] = []
    d_abs_rel: list[float] = []
    d_sq: list[float] = []
    d_delta1: list[float] = []
    d_loss: list[float] = []
    with torch.no_grad():
        for batch in loader:
            rgb, depth = as_input(batch["rgb"], device), as_input(batch["depth"], device)
            target = batch["target"].numpy()
            truth.append(batch["blocked"].numpy() > 0.5)
            label = from_unit(target.reshape(-1, 2, 2), *cam_wh)
            cand_w.append(batch["candidates"].numpy())
            labels_px.append(label[:, 0])
            sources: list[tuple[str, Tensor]] = [("gt", depth)]
            if has_depth:
                norm = model.depth_net(rgb)
                d_loss.append(float(_depth_loss(norm, depth, cfg)))
                pred_m = norm_to_depth(norm, cfg.depth_min_m, cfg.depth_max_m)
                up = nn.functional.interpolate(
                    pred_m, size=depth.shape[-2:], mode="bilinear", align_corners=False
                )
                valid = depth > 0
                gt = depth.clamp(cfg.depth_min_m, cfg.depth_max_m)[valid]
                pr = up[valid]
                if gt.numel():
                    d_abs_rel.append(float(((pr - gt).abs() / gt).mean()))
                    d_sq.append(float(((pr - gt) ** 2).mean()))
                    d_delta1.append(float((torch.maximum(pr / gt, gt / pr) < 1.25).float().mean()))
                sources.append(("pred", pred_m))
            for name, dm in sources if has_pixels else []:
                res_out = model.pixels_from_depth(dm)
                if cfg.test_flip:
                    one = res_out.pixels.cpu().numpy()
                    single_unit[name].append((one - target) ** 2)
                    single[name].append((from_unit(one.reshape(-1, 2, 2), *cam_wh) - label) ** 2)
                    # the mirrored image: its predicted depth, or the true depth mirrored
                    dm_m = model.predict_depth_m(rgb.flip(-1)) if name == "pred" else dm.flip(-1)
                    res_out = averaged(res_out, mirrored(model.pixels_from_depth(dm_m)))
                out = res_out.pixels.cpu().numpy()
                pred = from_unit(out.reshape(-1, 2, 2), *cam_wh)
                sq[name].append((pred - label) ** 2)
                sq_unit[name].append((out - target) ** 2)
                probs[name].append(torch.sigmoid(res_out.blocked_logit).cpu().numpy())
                if res_out.candidate_logits is not None:
                    best[name].append(res_out.candidate_logits.argmax(dim=1).cpu().numpy())
    res: dict[str, float | None] = {}
    blocked = np.concatenate(truth) if truth else np.zeros(0, bool)
    for name in ("gt", "pred"):
        if not sq[name]:
            continue
        e = np.concatenate(sq[name])  # (N, 2 points, 2 coords)
        res[f"goto_rmse_px_{name}_depth"] = float(np.sqrt(e[:, 0].mean()))
        res[f"lookat_rmse_px_{name}_depth"] = float(np.sqrt(e[:, 1].mean()))
        res[f"rmse_px_{name}_depth"] = float(np.sqrt(e.mean()))
        res[f"rmse_224px_{name}_depth"] = float(
            112.0 * np.sqrt(np.concatenate(sq_unit[name]).mean())
        )
        if single[name]:
            res[f"rmse_px_{name}_depth_single"] = float(
                np.sqrt(np.concatenate(single[name]).mean())
            )
            res[f"rmse_224px_{name}_depth_single"] = float(
                112.0 * np.sqrt(np.concatenate(single_unit[name]).mean())
            )
        if cfg.candidate_weight > 0 and best[name]:
            res.update(
                _candidate_scores(np.concatenate(best[name]), cand_w, labels_px, cam_wh, name)
            )
        b = _blocked_scores(np.concatenate(probs[name]), blocked)
        res[f"blocked_precision_{name}_depth"] = b["precision"]
        res[f"blocked_recall_{name}_depth"] = b["recall"]
        res[f"blocked_called_{name}_depth"] = b["called"]
    if has_pixels:
        res["blocked_rate"] = float(blocked.mean()) if blocked.size else None
    if has_depth:
        res["depth_loss"] = _mean_or_none(d_loss)
        res["depth_abs_rel"] = _mean_or_none(d_abs_rel)
        res["depth_rmse_m"] = math.sqrt(float(np.mean(d_sq))) if d_sq else None
        res["depth_delta1"] = _mean_or_none(d_delta1)
    return res


def constant_baselines(
    run_dir: Path, train_idx: np.ndarray, val_idx: np.ndarray, cam_wh: tuple[int, int]
) -> dict[str, float]:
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
    mean = lab[train_idx].mean(axis=0)
    to_224 = 224.0 / np.array(cam_wh, np.float64)  # pixels of a 224 x 224 image, per axis
    out = {}
    for name, pred in (("centre", centre[None, None]), ("mean_label", mean[None])):
        e = (val - pred) ** 2
        out[f"{name}_goto_rmse_px"] = float(np.sqrt(e[:, 0].mean()))
        out[f"{name}_lookat_rmse_px"] = float(np.sqrt(e[:, 1].mean()))
        out[f"{name}_rmse_px"] = float(np.sqrt(e.mean()))
        out[f"{name}_rmse_224px"] = float(np.sqrt((e * to_224**2).mean()))
    return out


def model_file(
    model: GoToNet,
    cfg: TrainSection,
    cam_wh: tuple[int, int],
    epoch: int,
    blocked_head: bool | None = None,
) -> dict:
    """What inference needs (``OUT/model.pt``); ``blocked_head``: whether the pixel net's
    blocked head was trained (default: when the pixel net is)."""
    return {
        "format": MODEL_FORMAT,
        "size": cfg.size,
        "input_wh": list(model.size.input_wh),
        "camera_wh": list(cam_wh),
        "depth_min_m": cfg.depth_min_m,
        "depth_max_m": cfg.depth_max_m,
        "depth_net": model.depth_net.state_dict() if _needs_depth_net(cfg) else None,
        "pixel_net": model.pixel_net.state_dict() if _has_pixel_net(cfg) else None,
        "blocked_head": trains_pixels(cfg) if blocked_head is None else blocked_head,
        "candidate_head": trains_pixels(cfg) and cfg.candidate_weight > 0,
        "epoch": epoch,
        "train": cfg.model_dump(mode="json"),
    }


LABEL_MEANING = (
    "enabled",
    "mode",
    "method",
    "count",
    "count_voxel_m",
    "kx",
    "ky",
    "step_m",
    "non_exposing_fraction",
    "fallback_2d",
    "move_rule",
)
"""The ``[labels]`` settings that change what a Goto or Lookat label means (what is
counted, over which moves, with which fallback); the others tune how paint approximates
the same labels."""


def label_meaning(manifest: Mapping[str, Any]) -> dict[str, Any]:
    """:data:`LABEL_MEANING` of a run's resolved manifest, a missing key (a run made before
    the setting) at the default it was made with; ``count_voxel_m`` only when voxels are
    counted."""
    given = manifest.get("labels") or {}
    base = LabelsSection().model_dump(mode="json")
    got = {k: given.get(k, base[k]) for k in LABEL_MEANING}
    if got["count"] != "voxels":
        got.pop("count_voxel_m")
    return got


def extra_runs(cfg: TrainSection, cam_wh: tuple[int, int], labels: Mapping[str, Any]) -> list[dict]:
    """``[train] extra_runs``, each read and checked: its run dir, dataset hash, sample
    count and blocked rate (:class:`ShardError` when its camera is not ``cam_wh``, or
    when its labels mean something else than ``labels``, the run's :func:`label_meaning`:
    pixel counts joined to voxel counts would teach two answers for one image)."""
    out = []
    for r in cfg.extra_runs:
        index = read_index(r)
        cam = index["manifest"]["camera"]
        wh = (int(cam["width"]), int(cam["height"]))
        if wh != tuple(cam_wh):
            raise ShardError(
                f"[train] extra_runs: {r} has a {wh[0]} x {wh[1]} camera, the run trained "
                f"on {cam_wh[0]} x {cam_wh[1]}"
            )
        theirs = label_meaning(index["manifest"])
        if theirs != dict(labels):
            diff = ", ".join(
                f"{k} = {theirs.get(k)!r} (the run's {labels.get(k)!r})"
                for k in LABEL_MEANING
                if theirs.get(k) != labels.get(k)
            )
            raise ShardError(f"[train] extra_runs: {r} has other labels: [labels] {diff}")
        flags = blocked_flags(r)
        out.append(
            {
                "run_dir": r,
                "dataset_hash": index["manifest_hash"],
                "samples": int(flags.size),
                "blocked_rate": float(flags.mean()) if flags.size else None,
            }
        )
    return out


def _prepare_out(out: Path, resume: bool) -> Path | None:
    """The checkpoint to resume from (None: start afresh); refuse an OUT that is not ours
    or that holds a training run we were not asked to resume."""
    ckpt = out / "checkpoints" / "last.pt"
    if out.exists() and not out.is_dir():
        raise ShardError(f"--out {out}: is a file, not a folder")
    ours = out.is_dir() and (out / "train.json").is_file()
    if out.is_dir() and not ours and any(p.name != ".lock" for p in out.iterdir()):
        raise ShardError(
            f"--out {out}: not empty and not a datafactory train folder (no train.json); "
            "choose another --out"
        )
    if ckpt.is_file():
        if not resume:
            raise ShardError(
                f"--out {out}: holds a training run (checkpoints/last.pt); pass --resume to "
                "continue it, or choose another --out"
            )
        return ckpt
    return None


def _check_resume(ckpt: dict, cfg: TrainSection, dataset_hash: str, path: Path) -> None:
    old = ckpt["train"]
    new = cfg.model_dump(mode="json")
    # a setting added since the checkpoint was written had its default then
    fields = TrainSection.model_fields
    diff = sorted(
        k for k in new if k not in RESUMABLE_CHANGES and old.get(k, fields[k].default) != new[k]
    )
    if diff:
        shown = ", ".join(f"{k} = {old.get(k)!r} -> {new[k]!r}" for k in diff)
        raise ManifestError(
            f"--resume {path}: [train] differs from the checkpoint's ({shown}); only "
            f"{', '.join(sorted(RESUMABLE_CHANGES))} may change; choose another --out"
        )
    if ckpt["dataset_hash"] != dataset_hash:
        raise ShardError(
            f"--resume {path}: the checkpoint was trained on another dataset "
            f"(manifest hash {ckpt['dataset_hash'][:12]}, this run's {dataset_hash[:12]})"
        )


def train(
    run_dir: str | Path,
    out: str | Path,
    cfg: TrainSection,
    resume: bool = False,
    progress: Progress | None = None,
    log: Callable[[str], None] | None = None,
) -> dict:
    """Train ``cfg.stages`` of GoToNet on a finished run; returns ``metrics.json``'s dict."""
    run_dir, out = Path(run_dir), Path(out)
    _check(cfg)
    say = log or (lambda _msg: None)
    index = read_index(run_dir)
    ckpt_path = _prepare_out(out, resume)
    with RunLock(out):
        return _train(run_dir, out, cfg, index, ckpt_path, progress, say)


def _depth_loss(norm: Tensor, depth: Tensor, cfg: TrainSection) -> Tensor:
    return depth_loss(
        norm,
        depth,
        cfg.depth_min_m,
        cfg.depth_max_m,
        cfg.ssim_weight,
        cfg.edge_weight,
        cfg.l1_weight,
    )


def _optimisers(model: GoToNet, cfg: TrainSection) -> dict[str, torch.optim.Optimizer]:
    """``depth`` and / or ``pixel`` (one per net, two-stage), or ``all`` (end-to-end)."""
    if end_to_end(cfg):
        return {"all": make_optimiser(model.parameters(), cfg)}
    opts = {}
    if trains_depth(cfg):
        opts["depth"] = make_optimiser(model.depth_net.parameters(), cfg)
    if trains_pixels(cfg):
        opts["pixel"] = make_optimiser(model.pixel_net.parameters(), cfg)
    return opts


def _train(
    run_dir: Path,
    out: Path,
    cfg: TrainSection,
    index: dict,
    ckpt_path: Path | None,
    progress: Progress | None,
    say: Callable[[str], None],
) -> dict:
    man = index["manifest"]
    cam_wh = (int(man["camera"]["width"]), int(man["camera"]["height"]))
    threads = set_threads(cfg)
    device = pick_device(cfg)

    sid = scene_ids(run_dir)
    train_scenes, val_scenes, split_from = run_split(index, sid, cfg.val_fraction, cfg.seed)
    is_val = np.isin(sid, np.asarray(val_scenes))
    is_train = np.isin(sid, np.asarray(train_scenes))
    train_idx = subset(np.flatnonzero(is_train).astype(np.int64), cfg.train_samples, cfg.seed)
    val_idx = np.flatnonzero(is_val).astype(np.int64)
    if cfg.val_samples is not None:
        val_idx = val_idx[: cfg.val_samples]

    loaded: dict[str, str] = {}
    model = build_model(cfg, loaded).to(device).channels_last()
    blocked_head = trains_pixels(cfg) or "no blocked head" not in loaded.get("pixel_net", "no")
    opts = _optimisers(model, cfg)
    history: list[dict] = []
    start_epoch = 1
    if ckpt_path is not None:
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        _check_resume(ck, cfg, index["manifest_hash"], ckpt_path)
        model.load_state_dict(ck["model"])
        for name, opt in opts.items():
            opt.load_state_dict(ck["optimisers"][name])
        torch.set_rng_state(ck["torch_rng"])
        history = list(ck["history"])
        start_epoch = int(ck["epoch"]) + 1
        say(f"resuming {out} after epoch {ck['epoch']}")
    out.mkdir(parents=True, exist_ok=True)
    blocked = blocked_flags(run_dir)
    labels = label_meaning(man)
    extra = extra_runs(cfg, cam_wh, labels)
    info = {
        "run_dir": str(run_dir.resolve()),
        "dataset_hash": index["manifest_hash"],
        "samples": int(len(sid)),
        "camera_wh": list(cam_wh),
        "split": split_from,
        "train_scenes": train_scenes,
        "val_scenes": val_scenes,
        "train_samples": int(train_idx.size),
        "val_samples": int(val_idx.size),
        "train_blocked_rate": float(blocked[train_idx].mean()) if train_idx.size else None,
        "extra_runs": [
            {k: r[k] for k in ("run_dir", "dataset_hash", "samples", "blocked_rate")} for r in extra
        ],
        "val_blocked_rate": float(blocked[val_idx].mean()) if val_idx.size else None,
        "labels": labels,
        "weights_loaded": loaded,
        "train": cfg.model_dump(mode="json"),
        "device": str(device),
        "threads": threads,
        "torch": torch.__version__,
        "machine": f"{platform.machine()} {os.cpu_count()} cores",
    }
    write_json(out / "train.json", info)
    baselines = constant_baselines(run_dir, train_idx, val_idx, cam_wh)
    for key, what in loaded.items():
        say(f"{key}: initialised from a {what}")
    say(baseline_line(baselines, cam_wh))

    wh = SIZES[cfg.size].input_wh
    main_ds = RunSamples(
        run_dir, train_idx, wh, True, cfg.crop_min, cfg.flip, cfg.seed, cache=cfg.cache_in_memory
    )
    train_ds: RunSamples | JoinedSamples = main_ds
    if extra:
        train_ds = JoinedSamples(
            [main_ds]
            + [
                RunSamples(
                    r["run_dir"],
                    np.arange(r["samples"], dtype=np.int64),
                    wh,
                    True,
                    cfg.crop_min,
                    cfg.flip,
                    cfg.seed + 1 + p,  # its own crops: its indices repeat the run's
                    cache=cfg.cache_in_memory,
                )
                for p, r in enumerate(extra)
            ]
        )
        say(
            f"training on {len(train_ds)} samples: {train_idx.size} of {run_dir} and "
            + ", ".join(f"{r['samples']} of {r['run_dir']}" for r in extra)
        )
    if cfg.crop_min >= 1.0 and not cfg.flip:
        train_ds.augment = False
    val_ds = RunSamples(run_dir, val_idx, wh, augment=False, cache=cfg.cache_in_memory)
    val_loader = DataLoader(val_ds, batch_size=cfg.batch_size, num_workers=cfg.num_workers)
    once: PredictedOnce | None = None
    if cfg.predict_depth_once:
        t0 = time.perf_counter()
        augment, train_ds.augment = train_ds.augment, False
        pred, rows = predict_whole(model, train_ds, cfg.batch_size, device)
        train_ds.augment = augment
        once = PredictedOnce(pred, rows, cam_wh)
        say(
            f"depth predicted once for {len(rows)} training images "
            f"({time.perf_counter() - t0:.0f} s, {pred.numel() * 4 / 1e6:.0f} MB)"
        )

    for epoch in range(start_epoch, cfg.epochs + 1):
        train_ds.set_epoch(epoch)
        order = epoch_order(len(train_ds), cfg.seed, epoch, cfg.samples_per_epoch)
        loader = DataLoader(
            torch.utils.data.Subset(train_ds, order.tolist()),
            batch_size=cfg.batch_size,
            shuffle=False,
            num_workers=cfg.num_workers,
            drop_last=False,
        )
        t0 = time.perf_counter()
        losses = _train_epoch(model, loader, cfg, opts, device, epoch, progress, once)
        train_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        val = evaluate(model, val_loader, cfg, cam_wh, device)
        val_s = time.perf_counter() - t1
        rec = {
            "epoch": epoch,
            "train_depth_loss": _mean_or_none(losses["depth"]),
            "train_pixel_loss": _mean_or_none(losses["pixel"]),
            "train_blocked_loss": _mean_or_none(losses["blocked"]),
            "train_samples": int(order.size),
            "train_s": train_s,
            "val_s": val_s,
            **{f"val_{k}": v for k, v in val.items()},
        }
        history.append(rec)
        save_atomic(
            {
                "format": MODEL_FORMAT,
                "epoch": epoch,
                "train": cfg.model_dump(mode="json"),
                "dataset_hash": index["manifest_hash"],
                "model": model.state_dict(),
                "optimisers": {name: opt.state_dict() for name, opt in opts.items()},
                "blocked_head": blocked_head,
                "torch_rng": torch.get_rng_state(),
                "history": history,
            },
            out / "checkpoints" / "last.pt",
        )
        save_atomic(model_file(model, cfg, cam_wh, epoch, blocked_head), out / "model.pt")
        metrics = _metrics(info, history, baselines)
        write_json(out / "metrics.json", metrics)
        say(epoch_line(rec, baselines))
        from datafactory.train.qa import write_qa

        write_qa(out, metrics, model, val_ds, cfg, cam_wh, device)
    return _metrics(info, history, baselines)


def candidate_loss(logits: Tensor, weights: Tensor) -> Tensor:
    """Cross-entropy of softmax(``logits``) (B, K) against the label weights (B, K) (each
    row sums to 1, or to 0 where the sample does not expose: left out); 0 when no row
    counts."""
    has = weights.sum(dim=1) > 0
    if not bool(has.any()):
        return logits.sum() * 0.0
    logp = nn.functional.log_softmax(logits[has], dim=1)
    return -(weights[has] * logp).sum(dim=1).mean()


def _pixel_losses(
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


def train_step(
    model: GoToNet,
    rgb: Tensor,
    depth: Tensor,
    target: Tensor,
    blocked: Tensor,
    cfg: TrainSection,
    opts: Mapping[str, torch.optim.Optimizer],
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
    res: dict[str, float] = {}
    if "all" in opts:
        norm = model.depth_net(rgb)
        ld = _depth_loss(norm, depth, cfg)
        out = model.pixels_from_depth(norm_to_depth(norm, cfg.depth_min_m, cfg.depth_max_m))
        mse, bce = _pixel_losses(out, target, blocked, cfg, cands)
        loss = cfg.e2e_depth_weight * ld + mse + cfg.blocked_weight * bce
        opts["all"].zero_grad(set_to_none=True)
        loss.backward()
        opts["all"].step()
        return {
            "depth": float(ld.detach()),
            "pixel": float(mse.detach()),
            "blocked": float(bce.detach()),
        }
    norm = None
    if "depth" in opts:
        norm = model.depth_net(rgb)
        loss = _depth_loss(norm, depth, cfg)
        opts["depth"].zero_grad(set_to_none=True)
        loss.backward()
        opts["depth"].step()
        res["depth"] = float(loss.detach())
    if "pixel" in opts:
        if cfg.pixel_input == "gt":
            depth_in = depth
        elif depth_in is None:
            if norm is None:
                with torch.no_grad():
                    norm = model.depth_net(rgb)
            depth_in = norm_to_depth(norm.detach(), cfg.depth_min_m, cfg.depth_max_m)
        mse, bce = _pixel_losses(model.pixels_from_depth(depth_in), target, blocked, cfg, cands)
        loss = mse + cfg.blocked_weight * bce
        opts["pixel"].zero_grad(set_to_none=True)
        loss.backward()
        opts["pixel"].step()
        res["pixel"], res["blocked"] = float(mse.detach()), float(bce.detach())
    return res


def _train_epoch(
    model: GoToNet,
    loader: DataLoader,
    cfg: TrainSection,
    opts: Mapping[str, torch.optim.Optimizer],
    device: torch.device,
    epoch: int,
    progress: Progress | None,
    once: PredictedOnce | None = None,
) -> dict[str, list[float]]:
    """One pass over ``loader`` (:func:`train_step` per batch); each loss per batch. With
    ``once``, the pixel net reads its crops of the predictions made before the run."""
    model.train()
    if not ({"depth", "all"} & set(opts)):
        model.depth_net.eval()  # a loaded depth net that only feeds the pixel net
    if not ({"pixel", "all"} & set(opts)):
        model.pixel_net.eval()
    losses: dict[str, list[float]] = {"depth": [], "pixel": [], "blocked": []}
    steps = len(loader)
    total = steps * cfg.epochs
    for step, batch in enumerate(loader, 1):
        rate = lr_at(cfg, (epoch - 1) * steps + step - 1, total)
        for opt in opts.values():
            for group in opt.param_groups:
                group["lr"] = rate
        rgb, depth = as_input(batch["rgb"], device), as_input(batch["depth"], device)
        depth_in = None
        if once is not None:
            norm = once.batch(batch["index"], batch["crop"], batch["flip"])
            depth_in = as_input(norm_to_depth(norm, cfg.depth_min_m, cfg.depth_max_m), device)
        got = train_step(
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
        for k, v in got.items():
            losses[k].append(v)
        if progress is not None:
            last = {k: (v[-1] if v else None) for k, v in losses.items()}
            progress(
                StepInfo(
                    epoch, cfg.epochs, step, steps, last["depth"], last["pixel"], last["blocked"]
                )
            )
    return losses


def _metrics(info: dict, history: list[dict], baselines: dict) -> dict:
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
        "baselines": baselines,
        "best_blind_rmse_px": best_blind(baselines),
        "paper_rmse_px": 29.23,
        "history": history,
        "info": info,
    }


def _fmt(v: float | None, f: str = ".3f") -> str:
    return "-" if v is None else format(v, f)


def best_blind(baselines: dict) -> float:
    """The lower RMSE (camera px) of the two image-blind predictors."""
    return min(float(baselines["centre_rmse_px"]), float(baselines["mean_label_rmse_px"]))


def baseline_line(baselines: dict, cam_wh: tuple[int, int]) -> str:
    """What a model must beat: the blind predictors' validation RMSE."""
    return (
        f"image-blind baselines on the held-out scenes ({cam_wh[0]} x {cam_wh[1]} px): "
        f"the image centre {baselines['centre_rmse_px']:.1f} px, the mean training label "
        f"{baselines['mean_label_rmse_px']:.1f} px (the paper: 29.23 px on 224 x 224)"
    )


def epoch_line(rec: dict, baselines: dict | None = None) -> str:
    """One epoch's summary: losses, validation RMSE beside the blind baselines (and a
    warning where the model is no better than the best of them), depth and blocked
    figures."""
    parts = [f"epoch {rec['epoch']}: {rec['train_s']:.0f} s"]
    if rec.get("train_depth_loss") is not None:
        parts.append(f"depth loss {_fmt(rec['train_depth_loss'])}")
    if rec.get("train_pixel_loss") is not None:
        parts.append(f"pixel loss {_fmt(rec['train_pixel_loss'], '.4f')}")
    blind = best_blind(baselines) if baselines else None
    for src in ("gt", "pred"):
        k = f"val_rmse_px_{src}_depth"
        if rec.get(k) is not None:
            txt = (
                f"val RMSE ({src} depth) goto {_fmt(rec[f'val_goto_rmse_px_{src}_depth'], '.1f')}"
                f" / lookat {_fmt(rec[f'val_lookat_rmse_px_{src}_depth'], '.1f')}"
                f" / all {_fmt(rec[k], '.1f')} px"
            )
            if blind is not None and baselines is not None:
                txt += (
                    f" (blind: centre {baselines['centre_rmse_px']:.1f}, mean label "
                    f"{baselines['mean_label_rmse_px']:.1f} px)"
                )
                if rec[k] >= blind:
                    txt += f": no better than the best blind guess ({blind:.1f} px)"
            parts.append(txt)
    if rec.get("val_depth_abs_rel") is not None:
        parts.append(f"depth abs rel {_fmt(rec['val_depth_abs_rel'])}")
    src = "pred" if "val_blocked_recall_pred_depth" in rec else "gt"
    if f"val_blocked_recall_{src}_depth" in rec:
        parts.append(
            f"blocked ({src} depth) precision {_fmt(rec[f'val_blocked_precision_{src}_depth'], '.2f')}"
            f" recall {_fmt(rec[f'val_blocked_recall_{src}_depth'], '.2f')}"
            f" (rate {_fmt(rec.get('val_blocked_rate'), '.2f')})"
        )
    return "; ".join(parts)
