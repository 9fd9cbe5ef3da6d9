"""Shapes, dtypes and closed forms of GoToNet's parts."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from datafactory.train.nets import (  # noqa: E402
    SIZES,
    DepthNet,
    GoToNet,
    PixelNet,
    depth_loss,
    depth_to_norm,
    norm_to_depth,
    sobel_gradients,
)


@pytest.mark.parametrize("name", ["lite", "paper"])
def test_shapes_and_dtypes_through_both_networks(name):
    """``lite`` at its own 112 x 112 input; ``paper`` (VGG16 widths, DenseNet-161) at a
    reduced 64 x 64 input to keep the test fast: the code is the same, only the maps are
    smaller."""
    size = SIZES[name]
    if name == "paper":
        size = dataclasses.replace(size, input_wh=(64, 64))
    torch.manual_seed(0)
    model = GoToNet(size).eval()
    w, h = size.input_wh
    rgb = torch.rand(2, 3, h, w)
    with torch.no_grad():
        norm = model.depth_net(rgb)
        assert norm.shape == (2, 1, h // 2, w // 2) and norm.dtype == torch.float32
        out = model(rgb)
        assert out.shape == (2, 4) and out.dtype == torch.float32
        gt = model(rgb, torch.rand(2, 1, h, w) * 5)
        assert gt.shape == (2, 4) and torch.isfinite(gt).all()


def test_paper_pixel_net_has_vgg16s_first_five_conv_layers_and_two_new_ones():
    net = PixelNet(SIZES["paper"])
    convs = [m for m in net.features.modules() if isinstance(m, torch.nn.Conv2d)]
    shapes = [tuple(c.weight.shape) for c in convs]
    assert shapes[:5] == [  # conv1_1 (2 gradient channels in, not RGB) .. conv3_1
        (64, 2, 3, 3),
        (64, 64, 3, 3),
        (128, 64, 3, 3),
        (128, 128, 3, 3),
        (256, 128, 3, 3),
    ]
    assert len(shapes) == 7  # 5 + 2 new CBR layers
    bns = [m for m in net.features.modules() if isinstance(m, torch.nn.BatchNorm2d)]
    assert len(bns) == 7
    assert tuple(net.head.weight.shape) == (4, 64, 7, 7)  # fully convolutional head


def test_paper_depth_net_is_densenet161_sized():
    net = DepthNet(SIZES["paper"])
    assert net.encoder.out_channels == 2208  # DenseNet-161's last block
    n = sum(p.numel() for p in net.parameters())
    assert 30e6 < n < 60e6


def test_sobel_of_a_depth_ramp_is_its_slope():
    h, w = 20, 30
    yy, xx = torch.meshgrid(torch.arange(h), torch.arange(w), indexing="ij")
    a, b, c = 0.05, -0.02, 3.0
    depth = (a * xx + b * yy + c).float()[None, None]
    g = sobel_gradients(depth, 0.1, 10.0)
    assert g.shape == (1, 2, h, w)
    np.testing.assert_allclose(g[0, 0, 1:-1, 1:-1].numpy(), a, atol=1e-6)
    np.testing.assert_allclose(g[0, 1, 1:-1, 1:-1].numpy(), b, atol=1e-6)


def test_sobel_of_a_step_marks_the_edge_and_no_hit_is_the_far_limit():
    depth = torch.full((1, 1, 8, 8), 2.0)
    depth[..., 4:] = 0.0  # no hit right of column 4: read as depth_max_m = 10 m
    g = sobel_gradients(depth, 0.1, 10.0)[0, 0]
    # columns 3 and 4 straddle the step of 8 m; (0 + 8 x 4) / 8 / ... = 4 m per pixel
    np.testing.assert_allclose(g[2:6, 3].numpy(), 4.0)
    np.testing.assert_allclose(g[2:6, 4].numpy(), 4.0)
    np.testing.assert_allclose(g[2:6, :2].numpy(), 0.0)


def test_depth_norm_is_densedepths_1000_over_centimetres():
    d = torch.tensor([0.1, 1.0, 10.0, 0.0, 50.0, 0.01])
    n = depth_to_norm(d, 0.1, 10.0)
    np.testing.assert_allclose(n.numpy(), [100.0, 10.0, 1.0, 1.0, 1.0, 100.0])
    np.testing.assert_allclose(norm_to_depth(n, 0.1, 10.0).numpy(), [0.1, 1.0, 10, 10, 10, 0.1])


def test_depth_loss_is_zero_for_a_perfect_prediction_and_grows_with_error():
    torch.manual_seed(0)
    depth = torch.rand(2, 1, 32, 32) * 5 + 0.5
    pred = depth_to_norm(depth, 0.1, 10.0)
    pred_half = torch.nn.functional.interpolate(pred, size=(16, 16), mode="area")
    assert float(depth_loss(pred_half, depth, 0.1, 10.0)) == pytest.approx(0.0, abs=1e-6)
    worse = float(depth_loss(pred_half + 5.0, depth, 0.1, 10.0))
    assert worse > 0.5 * 0.1 * 5  # the L1 term alone


def test_the_step_benchmark_runs_the_training_step(capsys):
    from datafactory.train.bench import main

    main(["--size", "lite", "--batch", "2", "--steps", "1", "--warmup", "0", "--threads", "2"])
    out = capsys.readouterr().out
    assert out.startswith("lite on cpu") and "ms/sample" in out
