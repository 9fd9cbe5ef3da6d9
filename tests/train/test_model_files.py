"""Model files are data: ``model.safetensors`` round-trips a model, and a truncated,
foreign or code-carrying file is one clear line, never code run."""

from __future__ import annotations

import pickle
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
safetensors_torch = pytest.importorskip("safetensors.torch", reason="the train extra")

from datafactory.errors import DatafactoryError, ModelFileError  # noqa: E402
from datafactory.train.checkpoint import (  # noqa: E402
    MODEL_FORMAT,
    load_file,
    model_file,
    read_model_file,
    save_atomic,
    save_safetensors,
)
from datafactory.train.config import TrainSection  # noqa: E402
from datafactory.train.nets import SIZES, GoToNet  # noqa: E402
from datafactory.train.policy import ModelPolicy, load_model  # noqa: E402


@pytest.fixture(scope="module")
def lite_model() -> tuple[GoToNet, TrainSection]:
    torch.manual_seed(0)
    cfg = TrainSection(size="lite-half", stages="both")
    model = GoToNet(SIZES["lite-half"]).channels_last()  # channels-last weights, as trained
    with torch.no_grad():
        model.pixel_net.head.bias.fill_(0.25)  # a head that answers something but the centre
    return model, cfg


def _write_both(tmp_path: Path, model: GoToNet, cfg: TrainSection) -> tuple[Path, Path]:
    rec = model_file(model, cfg, (64, 48), 3, blocked_head=True)
    save_atomic(rec, tmp_path / "model.pt")
    save_safetensors(rec, tmp_path / "model.safetensors")
    return tmp_path / "model.pt", tmp_path / "model.safetensors"


def test_safetensors_holds_what_model_pt_holds(tmp_path, lite_model):
    model, cfg = lite_model
    pt, st = _write_both(tmp_path, model, cfg)
    a, b = load_file(pt), load_file(st)
    assert {k for k in a if k not in ("depth_net", "pixel_net")} == {
        k for k in b if k not in ("depth_net", "pixel_net")
    }
    for k in a:
        if k in ("depth_net", "pixel_net"):
            assert a[k].keys() == b[k].keys()
            assert all(torch.equal(a[k][t], b[k][t]) for t in a[k]), k
        else:
            assert a[k] == b[k], k
    meta = safetensors_torch.safe_open(str(st), "pt").metadata()
    assert meta["format"] == MODEL_FORMAT and '"size": "lite-half"' in meta["record"]


def test_a_policy_from_safetensors_flies_as_the_one_from_model_pt(tmp_path, lite_model):
    model, cfg = lite_model
    pt, st = _write_both(tmp_path, model, cfg)
    x = torch.rand(1, 3, 112, 112)
    outs = []
    for p in (pt, st):
        net, info = load_model(p)
        assert info["has"] == {
            "depth_net": True,
            "pixel_net": True,
            "blocked_head": True,
            "candidate_head": False,
        }
        with torch.no_grad():
            outs.append((net(x).pixels, net.predict_depth_m(x)))
    assert torch.equal(outs[0][0], outs[1][0]) and outs[0][0].abs().sum() > 0
    assert torch.equal(outs[0][1], outs[1][1])
    assert ModelPolicy(st).has_blocked_head


def test_a_depth_only_model_saves_no_pixel_net(tmp_path, lite_model):
    model, _ = lite_model
    cfg = TrainSection(size="lite-half", stages="depth")
    save_safetensors(model_file(model, cfg, (64, 48), 1, False), tmp_path / "d.safetensors")
    rec = read_model_file(tmp_path / "d.safetensors")
    assert rec["pixel_net"] is None and rec["depth_net"]
    with pytest.raises(DatafactoryError, match="no trained pixel net"):
        ModelPolicy(tmp_path / "d.safetensors")


def _one_line(exc: pytest.ExceptionInfo, path: Path) -> str:
    msg = str(exc.value)
    assert "\n" not in msg and str(path) in msg
    assert isinstance(exc.value, DatafactoryError)
    return msg


def test_a_truncated_safetensors_file_is_one_line(tmp_path, lite_model):
    model, cfg = lite_model
    _, st = _write_both(tmp_path, model, cfg)
    data = st.read_bytes()
    for cut in (4, 200, len(data) // 2):
        bad = tmp_path / f"cut{cut}.safetensors"
        bad.write_bytes(data[:cut])
        with pytest.raises(ModelFileError) as exc:
            load_model(bad)
        assert "not a readable safetensors file (truncated or corrupt)" in _one_line(exc, bad)


def test_a_foreign_safetensors_file_is_one_line(tmp_path):
    other = tmp_path / "other.safetensors"
    safetensors_torch.save_file({"encoder.weight": torch.zeros(3, 3)}, str(other))
    with pytest.raises(ModelFileError) as exc:
        ModelPolicy(other)
    assert "a safetensors file, but not a datafactory model" in _one_line(exc, other)
    assert "encoder.weight" in str(exc.value)


def test_a_safetensors_with_our_format_but_other_tensors_is_one_line(tmp_path, lite_model):
    """The metadata claims a lite-half model; the tensors are another net's."""
    model, cfg = lite_model
    rec = model_file(model, cfg, (64, 48), 1, True)
    rec["depth_net"] = {"conv.weight": torch.zeros(2, 2)}
    bad = tmp_path / "shapes.safetensors"
    save_safetensors(rec, bad)
    with pytest.raises(ModelFileError) as exc:
        load_model(bad)
    assert "its weights do not fit size 'lite-half'" in _one_line(exc, bad)
    stray = tmp_path / "stray.safetensors"
    rec = model_file(model, cfg, (64, 48), 1, True)
    data = safetensors_torch.load_file(str(tmp_path / "shapes.safetensors"))
    meta = safetensors_torch.safe_open(str(bad), "pt").metadata()
    safetensors_torch.save_file({**data, "extra.bias": torch.zeros(1)}, str(stray), meta)
    with pytest.raises(ModelFileError, match="tensors of no net of ours, e.g. 'extra.bias'"):
        load_model(stray)


class _RunsCode:
    """A pickle that, unpickled by ``pickle.load``, would create the file ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_pickle_that_would_run_code_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "ran"
    evil = tmp_path / "model.pt"
    with open(evil, "wb") as fh:
        pickle.dump({"format": MODEL_FORMAT, "payload": _RunsCode(marker)}, fh)
    torch.save({"format": MODEL_FORMAT, "payload": _RunsCode(marker)}, tmp_path / "evil2.pt")
    assert not marker.exists()
    for p in (evil, tmp_path / "evil2.pt", tmp_path):  # a folder means its model.pt
        with pytest.raises(ModelFileError) as exc:
            load_model(p)
        msg = _one_line(exc, evil if p == tmp_path else p)
        assert "weights_only=True" in msg
    assert not marker.exists()


def test_a_missing_file_is_one_line(tmp_path):
    with pytest.raises(ModelFileError, match="no such model file"):
        load_model(tmp_path / "nothing.safetensors")


def test_depth_and_pixel_weights_read_a_safetensors_model_file(tmp_path, lite_model):
    """``[train] depth_weights`` / ``pixel_weights`` take a ``.safetensors`` file as they
    take a ``model.pt``: its nets land unchanged."""
    from datafactory.train.build import build_model

    model, cfg = lite_model
    _, st = _write_both(tmp_path, model, cfg)
    built = build_model(
        TrainSection(size="lite-half", depth_weights=str(st), pixel_weights=str(st))
    )
    for ours, theirs in ((built.depth_net, model.depth_net), (built.pixel_net, model.pixel_net)):
        a, b = ours.state_dict(), theirs.state_dict()
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(st.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="truncated or corrupt"):
        build_model(TrainSection(size="lite-half", depth_weights=str(bad)))
