"""``datafactory train``: its settings, its one-line errors, and a run end to end."""

from __future__ import annotations

import importlib.util
import json
from dataclasses import replace
from pathlib import Path

import pytest
from fakes import make_fake_run
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.cli.train import train_config
from datafactory.manifest import parse_manifest

runner = CliRunner()


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_fake_run(tmp_path_factory.mktemp("fake-run"), scenes=3, per_scene=4)


def write_config(path: Path, body: str) -> Path:
    path.write_text(body)
    return path


def test_train_settings_never_change_the_dataset_hash():
    plain = parse_manifest({})
    trained = parse_manifest({"train": {"epochs": 3, "size": "lite", "lr": 0.01}})
    assert trained.train.epochs == 3 and plain.train.lr == 0.0005  # the paper's SGD
    assert (plain.train.momentum, plain.train.weight_decay) == (0.9, 0.0005)
    assert trained.hash() == plain.hash()


def test_config_then_command_line_overrides(fake_run, tmp_path):
    conf = write_config(tmp_path / "c.toml", '[train]\nsize = "lite"\nepochs = 7\nbatch_size = 4\n')
    c = train_config(fake_run, conf, epochs=2, stages="pixel")
    assert (c.size, c.epochs, c.stages, c.batch_size) == ("lite", 2, "pixel", 4)
    assert train_config(fake_run, None).size == "paper"  # the run's manifest has no [train]
    conf = write_config(tmp_path / "w.toml", '[train]\ndepth_weights = "m/model.pt"\n')
    assert train_config(fake_run, conf).depth_weights == str(tmp_path / "m" / "model.pt")


@pytest.mark.parametrize(
    "body,message",
    [
        ("[train]\nepoch = 3\n", "[train].epoch: unknown key"),
        ('[train]\nepochs = "3"\n', "[train].epochs"),
        ("[train]\ndepth_min_m = 5.0\ndepth_max_m = 1.0\n", "must be below depth_max_m"),
    ],
)
def test_a_bad_train_section_is_one_line_and_exit_2(fake_run, tmp_path, body, message):
    conf = write_config(tmp_path / "bad.toml", body)
    r = runner.invoke(
        app, ["train", str(fake_run), "--out", str(tmp_path / "o"), "--config", str(conf)]
    )
    assert r.exit_code == 2, r.output
    assert message in r.output and "Traceback" not in r.output
    assert not (tmp_path / "o").exists()


def test_an_unfinished_run_is_one_line_and_exit_2(tmp_path):
    r = runner.invoke(app, ["train", str(tmp_path), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "no dataset.json" in r.output


def test_without_torch_train_says_how_to_install_it(fake_run, tmp_path, monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "torch" else real(name, *a)
    )
    r = runner.invoke(app, ["train", str(fake_run), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2 and "needs PyTorch" in r.output and "[train]" in r.output


def test_train_end_to_end_on_a_run(fake_run, tmp_path):
    pytest.importorskip("torch")
    conf = write_config(
        tmp_path / "c.toml",
        '[train]\nsize = "lite"\nbatch_size = 4\nsamples_per_epoch = 4\nval_fraction = 0.34\n'
        'threads = 2\ndevice = "cpu"\n',
    )
    out = tmp_path / "o"
    args = ["train", str(fake_run), "--out", str(out), "--config", str(conf), "--epochs", "1"]
    r = runner.invoke(app, args)
    assert r.exit_code == 0, r.output
    assert "validation RMSE (ground-truth depth)" in r.output and "paper: 29.23 px" in r.output
    assert "image-blind baselines on the held-out scenes" in r.output  # before the epochs
    assert "(blind: centre" in r.output  # beside each epoch's RMSE
    assert "blind baselines: image centre" in r.output and "blocked head: precision" in r.output
    m0 = json.loads((out / "metrics.json").read_text())
    verdict = (
        "NO BETTER" if m0["final"]["rmse_px_gt_depth"] >= m0["best_blind_rmse_px"] else "beats"
    )
    assert verdict in r.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["epochs_done"] == 1 and m["info"]["val_samples"] == 4
    r = runner.invoke(app, args)  # again without --resume: refused, nothing lost
    assert r.exit_code == 2 and "--resume" in r.output
    r = runner.invoke(app, [*args[:-1], "2", "--resume"])
    assert r.exit_code == 0, r.output
    assert json.loads((out / "metrics.json").read_text())["epochs_done"] == 2


def test_the_factory_never_imports_torch_unless_it_trains():
    import subprocess
    import sys

    code = (
        "import sys, datafactory, datafactory.cli, datafactory.manifest, datafactory.train.config;"
        "assert 'torch' not in sys.modules, 'torch imported'"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_an_epoch_line_says_when_the_model_is_no_better_than_a_blind_guess():
    pytest.importorskip("torch")
    from datafactory.train.metrics import (
        Baselines,
        BlindScores,
        BlockedScores,
        EpochLosses,
        EpochRecord,
        EvalResult,
        PixelScores,
        epoch_line,
    )

    baselines = Baselines(BlindScores(60.0, 61.0, 60.9, 0.0), BlindScores(59.0, 61.0, 59.99, 0.0))
    pred = PixelScores(61.0, 61.1, 61.03, 0.0, BlockedScores(None, None, None))
    val = EvalResult(gt_depth=None, pred_depth=pred, blocked_rate=None, depth=None)
    rec = EpochRecord(3, EpochLosses(None, None, None), 6, 12.0, 1.0, val)
    line = epoch_line(rec, baselines)
    assert "(blind: centre 60.9, mean label 60.0 px)" in line
    assert "no better than the best blind guess (60.0 px)" in line
    better = EvalResult(None, replace(pred, rmse_px=45.0), None, None)
    line = epoch_line(replace(rec, val=better), baselines)
    assert "blind: centre" in line and "no better" not in line
