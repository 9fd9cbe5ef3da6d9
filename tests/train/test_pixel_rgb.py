"""The pixel net that reads the RGB image too (``efficientnet-lite0-112-rgb``): the
encoder's stride-16 features beside the gradient maps, one encoder pass for both nets,
the same depth net as ``efficientnet-lite0-112`` and a pixel stage that never moves it."""

from __future__ import annotations

import pytest
import torch

pytest.importorskip("timm")

from datafactory.train.blocks import RGB_FEATURE  # noqa: E402
from datafactory.train.build import init_model  # noqa: E402
from datafactory.train.config import TrainSection  # noqa: E402
from datafactory.train.fit import optimisers, train_epoch, train_step  # noqa: E402
from datafactory.train.nets import RGB_WIDTH, SIZES, GoToNet  # noqa: E402

RGB = "efficientnet-lite0-112-rgb"


def _model(seed: int = 0) -> GoToNet:
    torch.manual_seed(seed)
    return GoToNet(SIZES[RGB]).eval()


def test_it_shares_the_depth_net_and_not_the_pixel_net_of_efficientnet_lite0_112():
    rgb, plain = SIZES[RGB], SIZES["efficientnet-lite0-112"]
    assert rgb.net_shape("depth_net") == plain.net_shape("depth_net")
    assert rgb.net_shape("pixel_net") != plain.net_shape("pixel_net")
    model = _model()
    assert model.pixel_net.rgb_proj is not None
    assert model.pixel_net.rgb_proj[0].in_channels == 112  # Lite0's stride-16 channels
    assert model.pixel_net.head.in_channels == 32 + RGB_WIDTH
    assert GoToNet(plain).pixel_net.rgb_proj is None


def test_one_encoder_pass_gives_the_depth_and_the_feature_the_pixel_net_reads():
    model = _model()
    x = torch.rand(2, 3, 112, 112, generator=torch.Generator().manual_seed(1))
    with torch.no_grad():
        depth_m, feat = model.predict_both(x)
        assert torch.equal(depth_m, model.predict_depth_m(x))
        assert feat is not None and feat.shape == (2, 112, 7, 7)
        assert torch.equal(feat, model.depth_net.encoder(x)[RGB_FEATURE])
        out = model(x)
        assert torch.equal(out.pixels, model.pixels_from_depth(depth_m, feat).pixels)
    assert out.pixels.shape == (2, 4) and torch.isfinite(out.pixels).all()


def test_the_image_changes_the_answer_on_the_same_depth():
    """Two images over one depth map: a gradients-only net answers the same, this one not
    (its heads are started at zero, so give them weights first)."""
    model = _model()
    with torch.no_grad():
        for h in (model.pixel_net.head, model.pixel_net.blocked_head):
            h.weight.normal_(0, 0.05, generator=torch.Generator().manual_seed(2))
    g = torch.Generator().manual_seed(3)
    a, b = torch.rand(1, 3, 112, 112, generator=g), torch.rand(1, 3, 112, 112, generator=g)
    depth = torch.full((1, 1, 56, 56), 3.0)
    depth[..., 28:] = 6.0
    with torch.no_grad():
        pa = model.pixels_from_depth(depth, model.rgb_feature(a)).pixels
        pb = model.pixels_from_depth(depth, model.rgb_feature(b)).pixels
    assert not torch.allclose(pa, pb)


def test_the_feature_must_be_given_to_it_and_only_to_it():
    model, plain = _model(), GoToNet(SIZES["efficientnet-lite0-112"]).eval()
    depth = torch.full((1, 1, 56, 56), 3.0)
    with pytest.raises(ValueError, match="reads the RGB features too"):
        model.pixels_from_depth(depth)
    assert plain.rgb_feature(torch.rand(1, 3, 112, 112)) is None
    with pytest.raises(ValueError, match="gradient maps only"):
        plain.pixels_from_depth(depth, torch.zeros(1, 112, 7, 7))


def test_the_pixel_stage_moves_the_pixel_net_and_never_the_depth_net():
    """A pixel epoch on a loaded depth net: the projection of the encoder's features
    learns, the depth net (weights and batch-norm statistics) stays bit for bit."""
    cfg = TrainSection(size=RGB, stages="pixel", pixel_input="predicted", optimizer="adam", lr=1e-3)
    model = init_model(cfg)
    opts = optimisers(model, cfg)
    g = torch.Generator().manual_seed(4)
    batch = {
        "rgb": torch.rand(4, 3, 112, 112, generator=g),
        "depth": torch.full((4, 1, 112, 112), 2.0),
        "target": torch.rand(4, 4, generator=g) * 2 - 1,
        "blocked": torch.zeros(4),
        "candidates": torch.full((4, 9), 1 / 9),
    }
    depth0 = {k: v.clone() for k, v in model.depth_net.state_dict().items()}
    proj0 = model.pixel_net.rgb_proj[0].weight.detach().clone()  # type: ignore[index]
    train_epoch(model, [batch, batch], cfg, opts, torch.device("cpu"), 1)  # type: ignore[arg-type]
    after = model.depth_net.state_dict()
    assert [k for k, v in depth0.items() if not torch.equal(v, after[k])] == []
    assert not torch.equal(proj0, model.pixel_net.rgb_proj[0].weight)  # type: ignore[index]
    assert all(p.grad is None for p in model.depth_net.parameters())


def test_end_to_end_the_pixel_loss_alone_reaches_the_encoder_through_its_features():
    """``stages = "end-to-end"`` with the depth loss weighted 0: the encoder still gets a
    gradient, from the pixel loss through both the features and the predicted depth."""
    cfg = TrainSection(
        size=RGB, stages="end-to-end", optimizer="adam", lr=1e-3, e2e_depth_weight=0.0
    )
    model = init_model(cfg).train()
    opts = optimisers(model, cfg)
    g = torch.Generator().manual_seed(5)
    rgb = torch.rand(4, 3, 112, 112, generator=g)
    depth = torch.full((4, 1, 112, 112), 2.0)
    target = torch.rand(4, 4, generator=g) * 2 - 1
    # a non-zero head, so the pixel loss has a gradient below it
    with torch.no_grad():
        model.pixel_net.head.weight.normal_(0, 0.05, generator=g)
    train_step(model, rgb, depth, target, torch.zeros(4), cfg, opts)
    grads = [p.grad for p in model.pixel_net.rgb_proj.parameters()]  # type: ignore[union-attr]
    assert all(gr is not None and gr.abs().sum() > 0 for gr in grads)
    enc = [p.grad for p in model.depth_net.encoder.parameters() if p.grad is not None]
    assert enc and any(gr.abs().sum() > 0 for gr in enc)
