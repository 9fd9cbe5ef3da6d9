"""torchvision DenseNet-161 and VGG16 state dicts land on our nets tensor by tensor; a
wrong or truncated file is one clear line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")
torchvision = pytest.importorskip(
    "torchvision", reason="torchvision (the train extra) maps pretrained encoders"
)

from typer.testing import CliRunner  # noqa: E402

from datafactory.errors import DatafactoryError  # noqa: E402
from datafactory.train.nets import SIZES, DepthNet, PixelNet  # noqa: E402
from datafactory.train.pretrained import (  # noqa: E402
    densenet_key_map,
    load_densenet161,
    load_vgg16,
    vgg16_key_map,
)
from datafactory.train.statefile import WeightsError, read_state_file  # noqa: E402


@pytest.fixture(scope="module")
def densenet_file(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    torch.manual_seed(1)
    state = torchvision.models.densenet161(weights=None).state_dict()
    for k, v in state.items():  # batch-norm statistics are not all 0 / 1: a swap shows
        if k.endswith(("running_mean", "running_var")):
            v.uniform_(0.5, 1.5)
    path = tmp_path_factory.mktemp("tv") / "densenet161.pth"
    torch.save(state, path)
    return path, state


def _vgg_features(bn: bool) -> dict:
    torch.manual_seed(2)
    model = (torchvision.models.vgg16_bn if bn else torchvision.models.vgg16)(weights=None)
    # the classifier (fc6 alone is 103 M numbers) has no counterpart: keep the file small
    return {k: v for k, v in model.state_dict().items() if k.startswith("features.")}


def test_every_densenet161_tensor_lands_where_it_should(densenet_file):
    path, state = densenet_file
    torch.manual_seed(0)
    net = DepthNet(SIZES["paper"])
    before = {k: v.clone() for k, v in net.state_dict().items()}
    set_keys = load_densenet161(net, read_state_file(path), path)
    ours = net.state_dict()
    mapping = densenet_key_map(net)
    for src, dst in mapping.items():
        assert torch.equal(ours[dst], state[src]), (src, dst)
    # every encoder tensor is set, every torchvision tensor but the classifier is used
    assert set(set_keys) == {k for k in ours if k.startswith("encoder.")}
    assert set(state) - set(mapping) == {"classifier.weight", "classifier.bias"}
    for k in ours:  # the decoder keeps its seeded initialisation
        if not k.startswith("encoder."):
            assert torch.equal(ours[k], before[k]), k
    # a few by name, read off torchvision's layout
    assert torch.equal(ours["encoder.stem.0.weight"], state["features.conv0.weight"])
    assert torch.equal(
        ours["encoder.stages.2.36.2.weight"], state["features.transition3.conv.weight"]
    )
    assert torch.equal(
        ours["encoder.stages.3.23.body.5.weight"],
        state["features.denseblock4.denselayer24.conv2.weight"],
    )
    assert torch.equal(ours["encoder.final_norm.running_var"], state["features.norm5.running_var"])


def test_torchvisions_old_densenet_key_names_load_too(densenet_file, tmp_path):
    """The released ImageNet file names ``denselayer1.norm.1.weight`` what torchvision's
    model now calls ``denselayer1.norm1.weight``."""
    _, state = densenet_file
    old = {
        re.sub(r"(denselayer\d+\.(?:norm|conv))(\d)\.", r"\1.\2.", k): v for k, v in state.items()
    }
    assert "features.denseblock1.denselayer1.norm.1.weight" in old
    path = tmp_path / "old.pth"
    torch.save(old, path)
    net = DepthNet(SIZES["paper"])
    load_densenet161(net, read_state_file(path), path)
    key = "features.denseblock2.denselayer3.conv1.weight"
    assert torch.equal(net.state_dict()["encoder.stages.1.2.body.2.weight"], state[key])


@pytest.mark.parametrize("bn", [False, True])
def test_vgg16s_first_five_convolutions_land_on_the_pixel_net(bn, tmp_path):
    state = _vgg_features(bn)
    path = tmp_path / "vgg.pth"
    torch.save(state, path)
    torch.manual_seed(0)
    net = PixelNet(SIZES["paper"])
    before = {k: v.clone() for k, v in net.state_dict().items()}
    set_keys = load_vgg16(net, read_state_file(path), path)
    ours = net.state_dict()
    convs = (0, 3, 7, 10, 14) if bn else (0, 2, 5, 7, 10)  # conv1_1 .. conv3_1
    for n, (src_i, dst_i) in enumerate(zip(convs, (0, 1, 3, 4, 6), strict=True)):
        w = state[f"features.{src_i}.weight"]
        got = ours[f"features.{dst_i}.0.weight"]
        if n == 0:  # RGB -> the two gradient maps: the channel mean, for each
            assert got.shape == (64, 2, 3, 3)
            for c in (0, 1):
                assert torch.allclose(got[:, c], w.mean(dim=1), atol=1e-7)
        else:
            assert torch.equal(got, w)
        if bn:
            for b in ("weight", "bias", "running_mean", "running_var"):
                assert torch.equal(
                    ours[f"features.{dst_i}.1.{b}"], state[f"features.{src_i + 1}.{b}"]
                )
    assert len(set_keys) == len(vgg16_key_map(state)) == (5 + 25 if bn else 5)
    for k in ours:  # the two new CBR layers and the heads keep their initialisation
        if k not in set_keys:
            assert torch.equal(ours[k], before[k]), k


def test_a_wrong_or_truncated_file_is_one_clear_error(densenet_file, tmp_path):
    path, _ = densenet_file
    vgg = tmp_path / "vgg.pth"
    torch.save(_vgg_features(False), vgg)
    with pytest.raises(WeightsError, match="not a torchvision DenseNet-161 state dict"):
        load_densenet161(DepthNet(SIZES["paper"]), read_state_file(vgg), vgg)
    with pytest.raises(WeightsError, match="not a torchvision VGG16"):
        load_vgg16(PixelNet(SIZES["paper"]), read_state_file(path), path)
    cut = tmp_path / "cut.pth"
    cut.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(WeightsError, match="cannot be read") as e:
        read_state_file(cut)
    assert "\n" not in str(e.value) and isinstance(e.value, DatafactoryError)
    with pytest.raises(WeightsError, match="no such weights file"):
        read_state_file(tmp_path / "absent.pth")


def test_the_cli_says_a_bad_weights_file_in_one_line(tmp_path):
    """Through ``datafactory train``: exit 2, one line, no traceback; and a torchvision
    file at ``lite`` size is refused by name."""
    from fakes import make_fake_run

    from datafactory.cli import app

    run = make_fake_run(tmp_path / "run", scenes=2, per_scene=2)
    cut = tmp_path / "cut.pth"
    cut.write_bytes(b"PK\x03\x04 not all of a file")
    vgg = tmp_path / "vgg.pth"
    torch.save(_vgg_features(False), vgg)
    runner = CliRunner()
    for body, message in (
        (f'[train]\nsize = "paper"\ndepth_weights = "{cut}"\n', "cannot be read"),
        (f'[train]\nsize = "lite"\npixel_weights = "{vgg}"\n', "fits size 'paper' only"),
    ):
        conf = tmp_path / "c.toml"
        conf.write_text(body + 'device = "cpu"\nthreads = 2\nval_fraction = 0.5\n')
        out = tmp_path / f"o{len(message)}"
        r = runner.invoke(app, ["train", str(run), "--out", str(out), "--config", str(conf)])
        assert r.exit_code == 2, r.output
        assert message in r.output and "Traceback" not in r.output
        assert len(r.output.strip().splitlines()) == 1, r.output
