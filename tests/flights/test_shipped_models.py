"""``--policy model:NAME`` flies ``models/NAME.safetensors`` of the repository; an
unknown name lists the shipped ones."""

from __future__ import annotations

from pathlib import Path

import pytest

import datafactory.flights.policies as pol


def test_the_shipped_models_live_in_the_repositorys_models_folder():
    root = Path(__file__).resolve().parents[2]
    assert pol.SHIPPED_MODELS == root / "models"
    assert (root / "models" / "README.md").is_file()  # the model card


def test_an_unknown_name_lists_the_shipped_models(tmp_path, monkeypatch):
    monkeypatch.setattr(pol, "SHIPPED_MODELS", tmp_path)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(pol.PolicyError, match="no shipped model 'gotonet'.*shipped: none yet"):
        pol.resolve_policy("model:gotonet")
    (tmp_path / "a.safetensors").write_bytes(b"")
    (tmp_path / "b.safetensors").write_bytes(b"")
    with pytest.raises(pol.PolicyError, match="shipped: a, b$") as exc:
        pol.resolve_policy("model:gotonet")
    assert "\n" not in str(exc.value)
    assert pol.shipped_models() == ["a", "b"]


def test_a_path_is_never_taken_for_a_name(tmp_path, monkeypatch):
    """A PATH with a folder or a suffix that does not exist is the old one-line error."""
    monkeypatch.setattr(pol, "SHIPPED_MODELS", tmp_path)
    (tmp_path / "m.safetensors").write_bytes(b"")
    for path in (f"{tmp_path}/nothing", "m.safetensors", "sub/m"):
        with pytest.raises(pol.PolicyError, match="no checkpoint file or folder") as exc:
            pol.resolve_policy(f"model:{path}")
        assert "shipped" not in str(exc.value)


def test_a_shipped_model_is_found_by_name(tmp_path, monkeypatch):
    torch = pytest.importorskip("torch")
    pytest.importorskip("safetensors")
    from datafactory.train.checkpoint import model_file, save_safetensors
    from datafactory.train.config import TrainSection
    from datafactory.train.nets import SIZES, GoToNet

    torch.manual_seed(0)
    cfg = TrainSection(size="lite-half")
    rec = model_file(GoToNet(SIZES["lite-half"]), cfg, (64, 48), 1, True)
    save_safetensors(rec, tmp_path / "models" / "tiny.safetensors")
    monkeypatch.setattr(pol, "SHIPPED_MODELS", tmp_path / "models")
    monkeypatch.chdir(tmp_path)  # no "tiny" here: the name, not a path
    resolved = pol.resolve_policy("model:tiny")
    assert resolved == f"model:{tmp_path / 'models' / 'tiny.safetensors'}"
    assert pol.resolve_policy("model-gt-depth:tiny").startswith("model-gt-depth:/")
    assert pol.load_model(resolved).has_blocked_head
