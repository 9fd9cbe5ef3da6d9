"""The model this repository ships (``models/explorer-lite0.safetensors``) loads without
running code, is found by name, and beats the image-blind guess on a small run made here,
in scenes it never saw."""

from __future__ import annotations

import tomllib
from pathlib import Path

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader

pytest.importorskip("timm")

from datafactory.flights.policies import SHIPPED_MODELS, model_path  # noqa: E402
from datafactory.manifest import Manifest  # noqa: E402
from datafactory.progress import QuietProgress  # noqa: E402
from datafactory.run import run_dataset  # noqa: E402
from datafactory.train.config import TrainSection  # noqa: E402
from datafactory.train.data import RunSamples  # noqa: E402
from datafactory.train.evaluate import constant_baselines, evaluate  # noqa: E402
from datafactory.train.policy import load_model  # noqa: E402

NAME = "explorer-lite0"
REPO = Path(__file__).resolve().parents[2]
MAX_MB = 25.0


def test_it_is_in_the_repository_within_25_mb_and_found_by_name():
    p = model_path(NAME, "--policy", f"model:{NAME}")
    assert p == SHIPPED_MODELS / f"{NAME}.safetensors" and p.is_file()
    assert p.stat().st_size / 2**20 <= MAX_MB
    with open(p, "rb") as f:  # a safetensors file: an 8-byte header length, then JSON
        n = int.from_bytes(f.read(8), "little")
        assert f.read(1) == b"{" and 0 < n < 1_000_000


def test_it_beats_the_blind_guess_in_scenes_it_never_saw(tmp_path):
    """Scenes of another seed (the model's data: seed 2021), drawn as its training data
    (``manifests/train-explorer-20k.toml``: the same rooms, camera and labels)."""
    raw = tomllib.loads((REPO / "manifests/train-explorer-20k.toml").read_text())
    raw.pop("train", None)
    raw["run"].update(name="shipped-check", seed=90125, total_samples=48, samples_per_shard=16)
    raw["scenes"]["count"] = 3
    man = Manifest.model_validate(raw)
    out = tmp_path / "run"
    run_dataset(man, out, workers=0, progress_factory=QuietProgress)

    model, info = load_model(model_path(NAME, "--policy", f"model:{NAME}"), torch.device("cpu"))
    assert info["has"]["depth_net"] and info["has"]["pixel_net"]
    size = info["size"]
    cfg = TrainSection(size=size, stages="both", test_flip=bool(info["test_flip"]))
    idx = np.arange(48)
    cam_wh = (man.camera.width, man.camera.height)
    loader = DataLoader(RunSamples(out, idx, model.size.input_wh), batch_size=16)
    res = evaluate(model, loader, cfg, cam_wh, torch.device("cpu"))
    assert res.pred_depth is not None
    # the mean label of these very samples: a blind guess that has seen their answers
    blind = constant_baselines(out, idx, idx, cam_wh)
    best_blind = min(blind.centre.rmse_224px, blind.mean_label.rmse_224px)
    assert res.pred_depth.rmse_224px < best_blind, (res.pred_depth.rmse_224px, best_blind)
