"""``datafactory train``'s driver: fit GoToNet to a finished run, epoch by epoch.

OUT after a run::

    train.json               what was trained on, and with what (the resolved [train])
    checkpoints/last.pt      the latest epoch, everything a resume needs
    model.pt                 the latest epoch's weights, for inference (ModelPolicy)
    metrics.json             per-epoch history and the final validation figures
    qa/index.html            loss curves (qa/loss_curves.png) and validation samples

The parts: :mod:`~datafactory.train.build` (device, threads, the model and its loaded
weights), :mod:`~datafactory.train.fit` (optimisers, losses, an epoch of steps),
:mod:`~datafactory.train.evaluate` (a validation pass, typed as
:mod:`~datafactory.train.metrics`), :mod:`~datafactory.train.checkpoint` (checkpoints,
model files, resume). This module splits the run, builds the datasets, runs the epochs and
writes train.json, metrics.json and the QA page.

Determinism: every draw comes from ``[train] seed`` through
:func:`datafactory.seeding.rng_for` (:mod:`datafactory.train.draws` lists them): the
initial weights (torch's generator seeded from it), the sample order of epoch e, each
augmentation from (e, sample index); nothing else draws. A resume loads the
weights, the optimisers' momentum and the RNG states of the last finished epoch, so on
the CPU (with the same thread count) it continues bit-identically.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.utils.data import DataLoader

from datafactory.errors import ShardError
from datafactory.io.atomic import write_json
from datafactory.io.lock import RunLock
from datafactory.manifest import LabelsSection
from datafactory.train.build import (
    LoadedWeights,
    check_stages,
    init_model,
    load_weights,
    pick_device,
    set_threads,
)
from datafactory.train.checkpoint import Epoch, Resumed, prepare_out, resume, save_epoch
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
from datafactory.train.evaluate import constant_baselines, evaluate
from datafactory.train.fit import Optimisers, Progress, epoch_order, optimisers, train_epoch
from datafactory.train.metrics import Baselines, EpochRecord, epoch_line, metrics_record
from datafactory.train.nets import SIZES, GoToNet
from datafactory.train.predicted import PredictedOnce, predict_whole

Say = Callable[[str], None]


def extra_runs(cfg: TrainSection, cam_wh: tuple[int, int], labels: Mapping[str, Any]) -> list[dict]:
    """``[train] extra_runs``, each read and checked: its run dir, dataset hash, sample
    count and blocked rate (:class:`ShardError` when its camera is not ``cam_wh``, or
    when its labels mean something else than ``labels``, the run's
    :meth:`LabelsSection.meaning_of`: pixel counts joined to voxel counts would teach two
    answers for one image)."""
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
        theirs = LabelsSection.meaning_of(index["manifest"].get("labels") or {})
        if theirs != dict(labels):
            diff = ", ".join(
                f"{k} = {theirs.get(k)!r} (the run's {labels.get(k)!r})"
                for k in LabelsSection.MEANING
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


@dataclass(frozen=True)
class Split:
    """Which samples of the run train and which validate: whole scenes on each side."""

    samples: int
    """Samples in the run."""
    train_scenes: list[int]
    val_scenes: list[int]
    split_from: str
    """Where the split came from, in words (the run's own, or seeded)."""
    train_idx: np.ndarray
    """(n,) int64 the training samples, dataset order (a subset with ``train_samples``)."""
    val_idx: np.ndarray


def split_run(run_dir: Path, index: dict, cfg: TrainSection) -> Split:
    """The run's :class:`Split` under ``cfg`` (``val_fraction``, ``train_samples``,
    ``val_samples``, ``seed``)."""
    sid = scene_ids(run_dir)
    train_scenes, val_scenes, split_from = run_split(index, sid, cfg.val_fraction, cfg.seed)
    is_val = np.isin(sid, np.asarray(val_scenes))
    is_train = np.isin(sid, np.asarray(train_scenes))
    train_idx = subset(np.flatnonzero(is_train).astype(np.int64), cfg.train_samples, cfg.seed)
    val_idx = np.flatnonzero(is_val).astype(np.int64)
    if cfg.val_samples is not None:
        val_idx = val_idx[: cfg.val_samples]
    return Split(int(len(sid)), train_scenes, val_scenes, split_from, train_idx, val_idx)


@dataclass(frozen=True)
class Setup:
    """A run's fixed inputs, resolved once (a resume resolves them again)."""

    run_dir: Path
    out: Path
    cfg: TrainSection
    dataset_hash: str
    cam_wh: tuple[int, int]
    device: torch.device
    split: Split


def run_info(
    s: Setup,
    threads: int,
    labels: Mapping[str, Any],
    extra: list[dict],
    loaded: LoadedWeights,
) -> dict[str, Any]:
    """``train.json``: what was trained on, and with what."""
    blocked = blocked_flags(s.run_dir)
    sp = s.split
    return {
        "run_dir": str(s.run_dir.resolve()),
        "dataset_hash": s.dataset_hash,
        "samples": sp.samples,
        "camera_wh": list(s.cam_wh),
        "split": sp.split_from,
        "train_scenes": sp.train_scenes,
        "val_scenes": sp.val_scenes,
        "train_samples": int(sp.train_idx.size),
        "val_samples": int(sp.val_idx.size),
        "train_blocked_rate": float(blocked[sp.train_idx].mean()) if sp.train_idx.size else None,
        "extra_runs": [
            {k: r[k] for k in ("run_dir", "dataset_hash", "samples", "blocked_rate")} for r in extra
        ],
        "val_blocked_rate": float(blocked[sp.val_idx].mean()) if sp.val_idx.size else None,
        "labels": dict(labels),
        "weights_loaded": loaded.record(),
        "train": s.cfg.model_dump(mode="json"),
        "device": str(s.device),
        "threads": threads,
        "torch": torch.__version__,
        "machine": f"{platform.machine()} {os.cpu_count()} cores",
    }


def datasets(
    s: Setup, extra: list[dict], say: Say
) -> tuple[RunSamples | JoinedSamples, RunSamples]:
    """(the training samples, augmented, with any ``[train] extra_runs`` joined; the
    validation samples)."""
    cfg, wh = s.cfg, SIZES[s.cfg.size].input_wh

    def augmented(run_dir: str | Path, idx: np.ndarray, seed: int) -> RunSamples:
        return RunSamples(
            run_dir, idx, wh, True, cfg.crop_min, cfg.flip, seed, cache=cfg.cache_in_memory
        )

    main = augmented(s.run_dir, s.split.train_idx, cfg.seed)
    train_ds: RunSamples | JoinedSamples = main
    if extra:
        # each its own crops (seed + 1 + p): their indices repeat the run's
        parts = [
            augmented(r["run_dir"], np.arange(r["samples"], dtype=np.int64), cfg.seed + 1 + p)
            for p, r in enumerate(extra)
        ]
        train_ds = JoinedSamples([main, *parts])
        say(
            f"training on {len(train_ds)} samples: {s.split.train_idx.size} of {s.run_dir} and "
            + ", ".join(f"{r['samples']} of {r['run_dir']}" for r in extra)
        )
    if cfg.crop_min >= 1.0 and not cfg.flip:
        train_ds.augment = False
    val_ds = RunSamples(s.run_dir, s.split.val_idx, wh, augment=False, cache=cfg.cache_in_memory)
    return train_ds, val_ds


def predict_once(
    s: Setup, model: GoToNet, train_ds: RunSamples | JoinedSamples, say: Say
) -> PredictedOnce | None:
    """``[train] predict_depth_once``: the frozen depth net's prediction for every
    training image, whole, made before the first epoch."""
    if not s.cfg.predict_depth_once:
        return None
    t0 = time.perf_counter()
    augment, train_ds.augment = train_ds.augment, False
    pred, rows = predict_whole(model, train_ds, s.cfg.batch_size, s.device)
    train_ds.augment = augment
    say(
        f"depth predicted once for {len(rows)} training images "
        f"({time.perf_counter() - t0:.0f} s, {pred.numel() * 4 / 1e6:.0f} MB)"
    )
    return PredictedOnce(pred, rows, s.cam_wh)


def run_epoch(
    s: Setup,
    epoch: int,
    model: GoToNet,
    opts: Optimisers,
    train_ds: RunSamples | JoinedSamples,
    val_loader: DataLoader,
    progress: Progress | None,
    once: PredictedOnce | None,
) -> EpochRecord:
    """Train one epoch in its own sample order, then validate."""
    cfg = s.cfg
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
    losses = train_epoch(model, loader, cfg, opts, s.device, epoch, progress, once)
    train_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    val = evaluate(model, val_loader, cfg, s.cam_wh, s.device)
    return EpochRecord(epoch, losses, int(order.size), train_s, time.perf_counter() - t1, val)


def write_epoch(
    s: Setup,
    state: Epoch,
    info: dict[str, Any],
    baselines: Baselines,
    val_ds: RunSamples,
) -> dict[str, Any]:
    """After an epoch: the checkpoint and model file, ``metrics.json`` and the QA page;
    returns ``metrics.json``'s dict."""
    save_epoch(s.out, state, s.cfg, s.dataset_hash, s.cam_wh)
    metrics = metrics_record(info, state.history, baselines)
    write_json(s.out / "metrics.json", metrics)
    from datafactory.train.qa import write_qa

    write_qa(s.out, metrics, state.model, val_ds, s.cfg, s.cam_wh, s.device)
    return metrics


def train(
    run_dir: str | Path,
    out: str | Path,
    cfg: TrainSection,
    resume: bool = False,
    progress: Progress | None = None,
    log: Say | None = None,
) -> dict:
    """Train ``cfg.stages`` of GoToNet on a finished run; returns ``metrics.json``'s dict."""
    run_dir, out = Path(run_dir), Path(out)
    check_stages(cfg)
    say = log or (lambda _msg: None)
    index = read_index(run_dir)
    ckpt_path = prepare_out(out, resume)
    with RunLock(out):
        return _train(run_dir, out, cfg, index, ckpt_path, progress, say)


def _start(
    s: Setup, ckpt_path: Path | None, say: Say
) -> tuple[GoToNet, LoadedWeights, Optimisers, Resumed]:
    """The model (seeded, its loaded weights), its optimisers, and where the run stands:
    after the checkpoint's epoch, or before the first."""
    model = init_model(s.cfg)
    loaded = load_weights(model, s.cfg)
    model = model.to(s.device).channels_last()
    opts = optimisers(model, s.cfg)
    state = Resumed(0, [])
    if ckpt_path is not None:
        state = resume(ckpt_path, model, opts, s.cfg, s.dataset_hash)
        say(f"resuming {s.out} after epoch {state.epoch}")
    return model, loaded, opts, state


def _train(
    run_dir: Path,
    out: Path,
    cfg: TrainSection,
    index: dict,
    ckpt_path: Path | None,
    progress: Progress | None,
    say: Say,
) -> dict:
    man = index["manifest"]
    cam_wh = (int(man["camera"]["width"]), int(man["camera"]["height"]))
    threads = set_threads(cfg)
    device = pick_device(cfg)
    s = Setup(
        run_dir, out, cfg, index["manifest_hash"], cam_wh, device, split_run(run_dir, index, cfg)
    )
    model, loaded, opts, state = _start(s, ckpt_path, say)
    blocked_head = cfg.trains_pixels or (
        loaded.pixel_net is not None and loaded.pixel_net.blocked_head
    )
    out.mkdir(parents=True, exist_ok=True)
    labels = LabelsSection.meaning_of(man.get("labels") or {})
    extra = extra_runs(cfg, cam_wh, labels)
    info = run_info(s, threads, labels, extra, loaded)
    write_json(out / "train.json", info)
    baselines = constant_baselines(run_dir, s.split.train_idx, s.split.val_idx, cam_wh)
    for key, what in info["weights_loaded"].items():
        say(f"{key}: initialised from a {what}")
    say(baselines.line(cam_wh))
    train_ds, val_ds = datasets(s, extra, say)
    val_loader = DataLoader(val_ds, batch_size=cfg.batch_size, num_workers=cfg.num_workers)
    once = predict_once(s, model, train_ds, say)
    history = state.history
    for epoch in range(state.epoch + 1, cfg.epochs + 1):
        rec = run_epoch(s, epoch, model, opts, train_ds, val_loader, progress, once)
        history.append(rec.record())
        write_epoch(s, Epoch(epoch, model, opts, blocked_head, history), info, baselines, val_ds)
        say(epoch_line(rec, baselines))
    return metrics_record(info, history, baselines)
