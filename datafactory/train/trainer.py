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
from collections.abc import Callable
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
from datafactory.train.checkpoint import MODEL_FORMAT, load_file, net_state, save_atomic
from datafactory.train.config import TrainSection
from datafactory.train.data import RunSamples, read_index, scene_ids, split_scenes
from datafactory.train.nets import SIZES, GoToNet, as_input, depth_loss, norm_to_depth
from datafactory.train.transforms import from_unit

ORDER_KEY = 3
"""Spawn-key prefix of the per-epoch sample-order generator."""
RESUMABLE_CHANGES = frozenset({"epochs", "num_workers", "device"})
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


Progress = Callable[[StepInfo], None]


def pick_device(cfg: TrainSection) -> torch.device:
    if cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available()):
        if not torch.cuda.is_available():
            raise ManifestError('[train] device = "cuda": no CUDA device is available here')
        return torch.device("cuda")
    return torch.device("cpu")


def set_threads(cfg: TrainSection) -> int:
    n = cfg.threads or (os.cpu_count() or 1)
    torch.set_num_threads(n)
    return n


def trains_depth(cfg: TrainSection) -> bool:
    return cfg.stages in ("depth", "both")


def trains_pixels(cfg: TrainSection) -> bool:
    return cfg.stages in ("pixel", "both")


def epoch_order(n: int, seed: int, epoch: int, limit: int | None) -> np.ndarray:
    """Positions 0..n-1 in epoch ``epoch``'s order (the first ``limit`` of them)."""
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(ORDER_KEY, epoch)))
    order = rng.permutation(n)
    return order[:limit] if limit is not None else order


def _sgd(params: Any, cfg: TrainSection) -> torch.optim.SGD:
    return torch.optim.SGD(params, lr=cfg.lr, momentum=cfg.momentum, weight_decay=cfg.weight_decay)


def build_model(cfg: TrainSection) -> GoToNet:
    """GoToNet of ``cfg.size``, seeded, with any local weights the config names."""
    torch.manual_seed(cfg.seed)
    model = GoToNet(SIZES[cfg.size], cfg.depth_min_m, cfg.depth_max_m)
    for key, part, where in (
        ("depth_net", model.depth_net, cfg.depth_weights),
        ("pixel_net", model.pixel_net, cfg.pixel_weights),
    ):
        if where is None:
            continue
        src = load_file(where)
        size = src.get("size", (src.get("train") or {}).get("size"))
        state = net_state(src, key)
        if size != cfg.size or state is None:
            raise ManifestError(
                f"[train] {key.replace('_net', '')}_weights = {where!r}: holds "
                f"{'no ' + key if state is None else 'size ' + str(size)}; "
                f"need a {key} of size {cfg.size!r}"
            )
        part.load_state_dict(state)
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


def _mean_or_none(values: list[float]) -> float | None:
    return float(np.mean(values)) if values else None


def evaluate(
    model: GoToNet,
    loader: DataLoader,
    cfg: TrainSection,
    cam_wh: tuple[int, int],
    device: torch.device,
) -> dict[str, float | None]:
    """Validation figures: Goto / Lookat RMSE in camera pixels with ground-truth depth
    (``*_gt_depth``) and with predicted depth (``*_pred_depth``, when a depth net is
    trained or loaded), and the depth net's errors on pixels that hit something.

    RMSE over samples and both coordinates, sqrt(mean((pred - label)^2)); ``rmse_px`` over
    all four numbers (the paper's figure: 29.23 px on 224 x 224).
    """
    model.eval()
    has_depth, has_pixels = _needs_depth_net(cfg), _has_pixel_net(cfg)
    sq: dict[str, list[np.ndarray]] = {"gt": [], "pred": []}
    d_abs_rel: list[float] = []
    d_sq: list[float] = []
    d_delta1: list[float] = []
    d_loss: list[float] = []
    with torch.no_grad():
        for batch in loader:
            rgb, depth = as_input(batch["rgb"], device), as_input(batch["depth"], device)
            target = batch["target"].numpy()
            label = from_unit(target.reshape(-1, 2, 2), *cam_wh)
            sources: list[tuple[str, Tensor]] = [("gt", depth)]
            if has_depth:
                norm = model.depth_net(rgb)
                d_loss.append(
                    float(
                        depth_loss(
                            norm,
                            depth,
                            cfg.depth_min_m,
                            cfg.depth_max_m,
                            cfg.ssim_weight,
                            cfg.l1_weight,
                        )
                    )
                )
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
                out = model.pixels_from_depth(dm).cpu().numpy()
                pred = from_unit(out.reshape(-1, 2, 2), *cam_wh)
                sq[name].append((pred - label) ** 2)
    res: dict[str, float | None] = {}
    for name in ("gt", "pred"):
        if not sq[name]:
            continue
        e = np.concatenate(sq[name])  # (N, 2 points, 2 coords)
        res[f"goto_rmse_px_{name}_depth"] = float(np.sqrt(e[:, 0].mean()))
        res[f"lookat_rmse_px_{name}_depth"] = float(np.sqrt(e[:, 1].mean()))
        res[f"rmse_px_{name}_depth"] = float(np.sqrt(e.mean()))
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
    out = {}
    for name, pred in (("centre", centre[None, None]), ("mean_label", mean[None])):
        e = (val - pred) ** 2
        out[f"{name}_goto_rmse_px"] = float(np.sqrt(e[:, 0].mean()))
        out[f"{name}_lookat_rmse_px"] = float(np.sqrt(e[:, 1].mean()))
        out[f"{name}_rmse_px"] = float(np.sqrt(e.mean()))
    return out


def model_file(model: GoToNet, cfg: TrainSection, cam_wh: tuple[int, int], epoch: int) -> dict:
    """What inference needs (``OUT/model.pt``)."""
    return {
        "format": MODEL_FORMAT,
        "size": cfg.size,
        "input_wh": list(model.size.input_wh),
        "camera_wh": list(cam_wh),
        "depth_min_m": cfg.depth_min_m,
        "depth_max_m": cfg.depth_max_m,
        "depth_net": model.depth_net.state_dict() if _needs_depth_net(cfg) else None,
        "pixel_net": model.pixel_net.state_dict() if _has_pixel_net(cfg) else None,
        "epoch": epoch,
        "train": cfg.model_dump(mode="json"),
    }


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
    diff = sorted(k for k in new if k not in RESUMABLE_CHANGES and old.get(k) != new[k])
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
    train_scenes, val_scenes = split_scenes(sid, cfg.val_fraction, cfg.seed)
    is_val = np.isin(sid, np.asarray(val_scenes))
    train_idx = np.flatnonzero(~is_val).astype(np.int64)
    val_idx = np.flatnonzero(is_val).astype(np.int64)
    if cfg.val_samples is not None:
        val_idx = val_idx[: cfg.val_samples]

    model = build_model(cfg).to(device).channels_last()
    opt_d = _sgd(model.depth_net.parameters(), cfg) if trains_depth(cfg) else None
    opt_p = _sgd(model.pixel_net.parameters(), cfg) if trains_pixels(cfg) else None
    history: list[dict] = []
    start_epoch = 1
    if ckpt_path is not None:
        ck = torch.load(ckpt_path, map_location="cpu", weights_only=True)
        _check_resume(ck, cfg, index["manifest_hash"], ckpt_path)
        model.load_state_dict(ck["model"])
        if opt_d is not None:
            opt_d.load_state_dict(ck["opt_depth"])
        if opt_p is not None:
            opt_p.load_state_dict(ck["opt_pixel"])
        torch.set_rng_state(ck["torch_rng"])
        history = list(ck["history"])
        start_epoch = int(ck["epoch"]) + 1
        say(f"resuming {out} after epoch {ck['epoch']}")
    out.mkdir(parents=True, exist_ok=True)
    info = {
        "run_dir": str(run_dir.resolve()),
        "dataset_hash": index["manifest_hash"],
        "samples": int(len(sid)),
        "camera_wh": list(cam_wh),
        "train_scenes": train_scenes,
        "val_scenes": val_scenes,
        "train_samples": int(train_idx.size),
        "val_samples": int(val_idx.size),
        "train": cfg.model_dump(mode="json"),
        "device": str(device),
        "threads": threads,
        "torch": torch.__version__,
        "machine": f"{platform.machine()} {os.cpu_count()} cores",
    }
    write_json(out / "train.json", info)
    baselines = constant_baselines(run_dir, train_idx, val_idx, cam_wh)

    wh = SIZES[cfg.size].input_wh
    train_ds = RunSamples(run_dir, train_idx, wh, True, cfg.crop_min, cfg.flip, cfg.seed)
    if cfg.crop_min >= 1.0 and not cfg.flip:
        train_ds.augment = False
    val_ds = RunSamples(run_dir, val_idx, wh, augment=False)
    val_loader = DataLoader(val_ds, batch_size=cfg.batch_size, num_workers=cfg.num_workers)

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
        losses_d, losses_p = _train_epoch(model, loader, cfg, opt_d, opt_p, device, epoch, progress)
        train_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        val = evaluate(model, val_loader, cfg, cam_wh, device)
        val_s = time.perf_counter() - t1
        rec = {
            "epoch": epoch,
            "train_depth_loss": _mean_or_none(losses_d),
            "train_pixel_loss": _mean_or_none(losses_p),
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
                "opt_depth": opt_d.state_dict() if opt_d is not None else None,
                "opt_pixel": opt_p.state_dict() if opt_p is not None else None,
                "torch_rng": torch.get_rng_state(),
                "history": history,
            },
            out / "checkpoints" / "last.pt",
        )
        save_atomic(model_file(model, cfg, cam_wh, epoch), out / "model.pt")
        metrics = _metrics(info, history, baselines)
        write_json(out / "metrics.json", metrics)
        say(_epoch_line(rec))
        from datafactory.train.qa import write_qa

        write_qa(out, metrics, model, val_ds, cfg, cam_wh, device)
    return _metrics(info, history, baselines)


def train_step(
    model: GoToNet,
    rgb: Tensor,
    depth: Tensor,
    target: Tensor,
    cfg: TrainSection,
    opt_d: torch.optim.Optimizer | None,
    opt_p: torch.optim.Optimizer | None,
) -> tuple[float | None, float | None]:
    """One batch: a depth step (``opt_d``) and/or a pixel step (``opt_p``); returns their
    losses. The pixel net takes ground-truth or predicted depth, detached: each loss
    trains its own net.

    Parameters
    ----------
    rgb : (B, 3, H, W) in [0, 1]; depth : (B, 1, H, W) metres, 0 = no hit;
    target : (B, 4) Goto and Lookat in [-1, 1] (:func:`~datafactory.train.transforms.to_unit`).
    """
    norm = None
    ld = lp = None
    if opt_d is not None:
        norm = model.depth_net(rgb)
        loss = depth_loss(
            norm, depth, cfg.depth_min_m, cfg.depth_max_m, cfg.ssim_weight, cfg.l1_weight
        )
        opt_d.zero_grad(set_to_none=True)
        loss.backward()
        opt_d.step()
        ld = float(loss.detach())
    if opt_p is not None:
        if cfg.pixel_input == "gt":
            depth_in = depth
        else:
            if norm is None:
                with torch.no_grad():
                    norm = model.depth_net(rgb)
            depth_in = norm_to_depth(norm.detach(), cfg.depth_min_m, cfg.depth_max_m)
        pred = model.pixels_from_depth(depth_in)
        loss = nn.functional.mse_loss(pred, target)
        opt_p.zero_grad(set_to_none=True)
        loss.backward()
        opt_p.step()
        lp = float(loss.detach())
    return ld, lp


def _train_epoch(
    model: GoToNet,
    loader: DataLoader,
    cfg: TrainSection,
    opt_d: torch.optim.Optimizer | None,
    opt_p: torch.optim.Optimizer | None,
    device: torch.device,
    epoch: int,
    progress: Progress | None,
) -> tuple[list[float], list[float]]:
    """One pass over ``loader`` (:func:`train_step` per batch)."""
    model.train()
    if opt_d is None:
        model.depth_net.eval()  # a loaded depth net that only feeds the pixel net
    if opt_p is None:
        model.pixel_net.eval()
    losses_d: list[float] = []
    losses_p: list[float] = []
    steps = len(loader)
    for step, batch in enumerate(loader, 1):
        rgb, depth = as_input(batch["rgb"], device), as_input(batch["depth"], device)
        ld, lp = train_step(model, rgb, depth, batch["target"].to(device), cfg, opt_d, opt_p)
        if ld is not None:
            losses_d.append(ld)
        if lp is not None:
            losses_p.append(lp)
        if progress is not None:
            progress(
                StepInfo(
                    epoch,
                    cfg.epochs,
                    step,
                    steps,
                    losses_d[-1] if losses_d else None,
                    losses_p[-1] if losses_p else None,
                )
            )
    return losses_d, losses_p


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
        "train_s_per_sample_mean": float(np.mean(per_sample)) if per_sample else None,
        "full_epoch_train_s_estimate": (
            float(np.mean(per_sample)) * info["train_samples"] if per_sample else None
        ),
        "baselines": baselines,
        "paper_rmse_px": 29.23,
        "history": history,
        "info": info,
    }


def _fmt(v: float | None, f: str = ".3f") -> str:
    return "-" if v is None else format(v, f)


def _epoch_line(rec: dict) -> str:
    parts = [f"epoch {rec['epoch']}: {rec['train_s']:.0f} s"]
    if rec.get("train_depth_loss") is not None:
        parts.append(f"depth loss {_fmt(rec['train_depth_loss'])}")
    if rec.get("train_pixel_loss") is not None:
        parts.append(f"pixel loss {_fmt(rec['train_pixel_loss'], '.4f')}")
    for src in ("gt", "pred"):
        k = f"val_rmse_px_{src}_depth"
        if rec.get(k) is not None:
            parts.append(
                f"val RMSE ({src} depth) goto {_fmt(rec[f'val_goto_rmse_px_{src}_depth'], '.1f')}"
                f" / lookat {_fmt(rec[f'val_lookat_rmse_px_{src}_depth'], '.1f')}"
                f" / all {_fmt(rec[k], '.1f')} px"
            )
    if rec.get("val_depth_abs_rel") is not None:
        parts.append(f"depth abs rel {_fmt(rec['val_depth_abs_rel'])}")
    return "; ".join(parts)
