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
    depth_loss_terms,
    depth_to_norm,
    image_gradients,
    load_pixel_state,
    norm_to_depth,
    sobel_gradients,
)


@pytest.mark.parametrize("name", ["lite", "lite-half", "paper"])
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
        assert out.pixels.shape == (2, 4) and out.pixels.dtype == torch.float32
        assert out.blocked_logit.shape == (2,)
        gt = model(rgb, torch.rand(2, 1, h, w) * 5)
        assert gt.pixels.shape == (2, 4) and torch.isfinite(gt.pixels).all()
        # both heads start at zero: the image centre, p(blocked) = 1/2
        assert torch.equal(gt.pixels, torch.zeros(2, 4))
        assert torch.equal(gt.blocked_logit, torch.zeros(2))


def test_lite_half_reads_the_depth_nets_own_resolution_and_keeps_the_last_map_size():
    """``lite-half``'s pixel net takes the 56 x 56 gradients of the 56 x 56 predicted depth
    (no resampling up to 112) and drops one pooling, so its last map is 7 x 7 like
    ``lite``'s at 112 x 112; the two sizes share a depth net, not a pixel net."""
    lite, half = SIZES["lite"], SIZES["lite-half"]
    assert half.gradients_wh == (56, 56) and lite.gradients_wh == lite.input_wh == (112, 112)
    assert (lite.pixel_pools, half.pixel_pools) == (4, 3)
    assert lite.net_shape("depth_net") == half.net_shape("depth_net")
    assert lite.net_shape("pixel_net") != half.net_shape("pixel_net")
    torch.manual_seed(0)
    for size, (w, h) in ((lite, (112, 112)), (half, (56, 56))):
        net = PixelNet(size).eval()
        with torch.no_grad():
            f = net.features[:-1](torch.rand(1, 2, h, w))  # before the average pool
        assert f.shape[-2:] == (7, 7), size.name
    model = GoToNet(half).eval()
    seen: list[tuple[int, ...]] = []
    model.pixel_net.register_forward_pre_hook(lambda _m, a: seen.append(tuple(a[0].shape)))
    with torch.no_grad():
        model(torch.rand(2, 3, 112, 112))  # the predicted depth is 56 x 56
        model(torch.rand(2, 3, 112, 112), torch.rand(2, 1, 112, 112) * 5)  # true depth, resampled
    assert seen == [(2, 2, 56, 56), (2, 2, 56, 56)]
    with pytest.raises(ValueError, match="half"):
        PixelNet(dataclasses.replace(lite, pixel_wh=(28, 28)))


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
    assert tuple(net.blocked_head.weight.shape) == (1, 64, 7, 7)  # and the blocked head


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


def test_image_gradients_are_tensorflows_forward_differences():
    x = torch.tensor([[[[1.0, 4.0, 9.0], [2.0, 2.0, 5.0]]]])
    dy, dx = image_gradients(x)
    np.testing.assert_array_equal(dy[0, 0].numpy(), [[1, -2, -4], [0, 0, 0]])
    np.testing.assert_array_equal(dx[0, 0].numpy(), [[3, 5, 0], [0, 3, 0]])


def _ssim_by_hand(a: np.ndarray, b: np.ndarray, val_range: float) -> float:
    """SSIM of 2 x 3 images with a 2 x 2 window: a 2 x 2 Gaussian window is uniform, so
    each of the two windows' statistics are plain means (population variances)."""
    c1, c2 = (0.01 * val_range) ** 2, (0.03 * val_range) ** 2
    vals = []
    for j in (0, 1):
        wa, wb = a[:, j : j + 2].ravel(), b[:, j : j + 2].ravel()
        ma, mb = wa.mean(), wb.mean()
        va, vb = (wa**2).mean() - ma**2, (wb**2).mean() - mb**2
        cov = (wa * wb).mean() - ma * mb
        vals.append(((2 * ma * mb + c1) * (2 * cov + c2)) / ((ma**2 + mb**2 + c1) * (va + vb + c2)))
    return float(np.mean(vals))


def test_densedepths_full_loss_on_a_small_tensor_by_hand():
    """DenseDepth's loss (its original release): 1 x SSIM term + 1 x edge term + 0.1 x L1,
    on 1000 / depth[cm] = 10 / depth[m]; the [train] defaults are those weights."""
    from datafactory.train.config import TrainSection

    depth = torch.tensor([[[[1.0, 2.0, 0.5], [10.0, 1.0, 2.0]]]])  # 10/d: 10 5 20 / 1 10 5
    target = np.array([[10.0, 5.0, 20.0], [1.0, 10.0, 5.0]])
    pred = np.array([[12.0, 5.0, 18.0], [1.0, 6.0, 5.0]])
    t = depth_loss_terms(torch.tensor(pred, dtype=torch.float32)[None, None], depth, 0.1, 10.0)
    # L1: |2| + |-2| + |-4| over 6 pixels
    assert float(t["l1"]) == pytest.approx(8 / 6)
    # edges: dy differs by 2, 4, 2 in the first row (the last row is 0 in both); dx by
    # 2, 2 in the first row and 4, 4 in the second (the last column 0): 20 over 6 pixels
    assert float(t["edge"]) == pytest.approx(20 / 6)
    val_range = 100.0 - 1.0  # 1000 / depth[cm] over 0.1-10 m
    want_ssim = min(max((1 - _ssim_by_hand(pred, target, val_range)) / 2, 0.0), 1.0)
    assert float(t["ssim"]) == pytest.approx(want_ssim, rel=1e-5)
    c = TrainSection()
    assert (c.ssim_weight, c.edge_weight, c.l1_weight) == (1.0, 1.0, 0.1)  # DenseDepth's
    total = depth_loss(
        torch.tensor(pred, dtype=torch.float32)[None, None],
        depth,
        0.1,
        10.0,
        c.ssim_weight,
        c.edge_weight,
        c.l1_weight,
    )
    assert float(total) == pytest.approx(want_ssim + 20 / 6 + 0.1 * 8 / 6, rel=1e-5)
    no_edges = depth_loss(
        torch.tensor(pred, dtype=torch.float32)[None, None], depth, 0.1, 10.0, 1.0, 0.0, 0.1
    )
    assert float(total - no_edges) == pytest.approx(20 / 6, rel=1e-5)


def test_a_pixel_net_saved_before_the_blocked_head_still_loads():
    torch.manual_seed(0)
    net = PixelNet(SIZES["lite"])
    old = {k: v for k, v in net.state_dict().items() if not k.startswith("blocked_head.")}
    fresh = PixelNet(SIZES["lite"])
    assert load_pixel_state(fresh, old) is False
    assert load_pixel_state(fresh, net.state_dict()) is True
    with pytest.raises(RuntimeError, match="missing"):
        load_pixel_state(fresh, {k: v for k, v in old.items() if not k.startswith("head.")})
