"""GoToNet's two networks, in two sizes from the same code (the "Navigation model"
section of the paper).

1. :class:`DepthNet`: DenseDepth (Alhashim and Wonka 2018), a DenseNet encoder and a
   decoder of four upsampling blocks with skip connections; RGB in, DenseDepth's
   normalised depth 1000 / depth[cm] out at half the input resolution.
2. :func:`sobel_gradients`: the Sobel-Feldman x and y gradient maps of a depth image.
3. :class:`PixelNet`: the gradients-to-pixels network, 7 CBR layers (convolution, batch
   norm, ReLU): 5 shaped like VGG16's conv1_1 to conv3_1 (with 2 input channels), 2 new,
   then a fully convolutional head (a convolution over the whole last map, as FCNs turn
   a fully connected layer into one) to (goto_u, goto_v, lookat_u, lookat_v) in [-1, 1],
   and a second such head to the logit of "blocked" (no candidate move is valid: the
   flights turn in place, as the teacher does).

Sizes (:data:`SIZES`): ``paper`` is 224 x 224 input, VGG16 widths and a DenseNet-161
encoder; ``lite`` is 112 x 112 with half of VGG's widths and a small DenseNet (growth
16, blocks 2-4-6-4), to train in minutes per epoch on two CPU cores; ``lite-half`` runs
``lite``'s pixel net on the 56 x 56 predicted depth. ``efficientnet-lite0`` (224 x 224) and
``efficientnet-lite0-112`` put an ImageNet-pretrained EfficientNet-Lite0 under the same
decoder (:mod:`datafactory.train.encoders`) beside ``lite-half``'s pixel net on the
depth net's own output (its ImageNet weights ship in a wheel);
``efficientnet-lite0-112-rgb``'s pixel net reads the encoder's stride-16 features of the
image beside the gradient maps (``NetSize.pixel_rgb``). Nothing is downloaded
(nothing can be here): the networks start from a seeded initialisation, or
from a local file (``[train] depth_weights`` / ``pixel_weights``: a model file of ours, or
a torchvision DenseNet-161 / VGG16 state dict, :mod:`datafactory.train.pretrained`).

Depth conventions: a ray that hits nothing (depth 0) is treated as ``depth_max_m``
(1000 / depth clipped to DenseDepth's [1, 100] makes infinity the far limit anyway);
every depth is clipped to [depth_min_m, depth_max_m].
"""

from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the usual name
from torch import Tensor, nn

from datafactory.camera import Intrinsics
from datafactory.stages.candidates import candidate_pixels
from datafactory.train.blocks import RGB_FEATURE, DenseDepthNet, NetSize
from datafactory.train.transforms import MIRROR

if TYPE_CHECKING:
    from datafactory.train.encoders import EfficientLiteDepthNet


SIZES: dict[str, NetSize] = {
    "paper": NetSize(
        "paper", (224, 224), (64, 64, 128, 128, 256), (256, 64), 7, 96, 48, (6, 12, 36, 24)
    ),  # VGG16's first five conv layers; DenseNet-161, as DenseDepth
    "lite": NetSize(
        "lite", (112, 112), (32, 32, 64, 64, 128), (128, 32), 7, 48, 16, (2, 4, 6, 4)
    ),  # half VGG16's widths at half the resolution; a small DenseNet
    "lite-half": NetSize(
        "lite-half",
        (112, 112),
        (32, 32, 64, 64, 128),
        (128, 32),
        7,
        48,
        16,
        (2, 4, 6, 4),
        pixel_wh=(56, 56),
    ),  # lite, its pixel net on the depth net's own 56 x 56 output: about 4x cheaper
    "efficientnet-lite0": NetSize(
        "efficientnet-lite0",
        (224, 224),
        (32, 32, 64, 64, 128),
        (128, 32),
        7,
        0,
        0,
        (0, 0, 0, 0),
        decoder_width=1.0,
        pixel_wh=(112, 112),
        encoder="efficientnet-lite0",
    ),  # ImageNet EfficientNet-Lite0 at its own 224 x 224; lite-half's pixel net on 112 x 112
    "efficientnet-lite0-112": NetSize(
        "efficientnet-lite0-112",
        (112, 112),
        (32, 32, 64, 64, 128),
        (128, 32),
        7,
        0,
        0,
        (0, 0, 0, 0),
        decoder_width=1.0,
        pixel_wh=(56, 56),
        encoder="efficientnet-lite0",
    ),  # lite-half with the pretrained depth net: only the encoder differs
}
SIZES["efficientnet-lite0-112-rgb"] = replace(
    SIZES["efficientnet-lite0-112"], name="efficientnet-lite0-112-rgb", pixel_rgb=True
)  # efficientnet-lite0-112 (the same depth net), its pixel net reading the encoder too


def as_input(x: Tensor, device: torch.device | str) -> Tensor:
    """A (B, C, H, W) batch on ``device`` in channels-last memory, the layout the models
    are kept in (:meth:`GoToNet.channels_last`): 4x faster convolutions on a CPU in a
    probe (oneDNN), and the layout tensor cores prefer."""
    return x.to(device).contiguous(memory_format=torch.channels_last)


# ---------------------------------------------------------------------------- depth


def depth_to_norm(depth_m: Tensor, depth_min_m: float, depth_max_m: float) -> Tensor:
    """DenseDepth's target 1000 / depth[cm], in [1000 / (100 max), 1000 / (100 min)]
    ([1, 100] for 0.1-10 m); depth 0 (no hit) counts as ``depth_max_m``."""
    d = torch.where(depth_m > 0, depth_m, torch.full_like(depth_m, depth_max_m))
    return 10.0 / d.clamp(depth_min_m, depth_max_m)


def norm_to_depth(norm: Tensor, depth_min_m: float, depth_max_m: float) -> Tensor:
    """The inverse of :func:`depth_to_norm`: metres, clipped to [min, max]."""
    lo, hi = 10.0 / depth_max_m, 10.0 / depth_min_m
    return 10.0 / norm.clamp(lo, hi)


def _gaussian_window(size: int, sigma: float, device: torch.device) -> Tensor:
    x = torch.arange(size, dtype=torch.float32, device=device) - (size - 1) / 2.0
    g = torch.exp(-(x**2) / (2 * sigma**2))
    g = g / g.sum()
    return (g[:, None] @ g[None, :])[None, None]


def ssim(a: Tensor, b: Tensor, val_range: float, window: int = 11, sigma: float = 1.5) -> Tensor:
    """Mean SSIM of (B, 1, H, W) images over the valid (unpadded) windows, as DenseDepth
    computes it (Gaussian window 11, sigma 1.5, C1 = (0.01 L)^2, C2 = (0.03 L)^2)."""
    win = min(window, a.shape[-1], a.shape[-2])
    w = _gaussian_window(win, sigma, a.device)
    c1, c2 = (0.01 * val_range) ** 2, (0.03 * val_range) ** 2
    mu_a, mu_b = F.conv2d(a, w), F.conv2d(b, w)
    saa = F.conv2d(a * a, w) - mu_a**2
    sbb = F.conv2d(b * b, w) - mu_b**2
    sab = F.conv2d(a * b, w) - mu_a * mu_b
    s = ((2 * mu_a * mu_b + c1) * (2 * sab + c2)) / ((mu_a**2 + mu_b**2 + c1) * (saa + sbb + c2))
    return s.mean()


def image_gradients(x: Tensor) -> tuple[Tensor, Tensor]:
    """(dy, dx) of (B, C, H, W) images as ``tf.image.image_gradients`` (which DenseDepth's
    edge term uses): forward differences x[i + 1] - x[i], the last row (dy) and the last
    column (dx) 0, so both keep the input's shape."""
    dy = F.pad(x[..., 1:, :] - x[..., :-1, :], (0, 0, 0, 1))
    dx = F.pad(x[..., :, 1:] - x[..., :, :-1], (0, 1, 0, 0))
    return dy, dx


def depth_loss_terms(
    pred_norm: Tensor, depth_m: Tensor, depth_min_m: float, depth_max_m: float
) -> dict[str, Tensor]:
    """The three terms of DenseDepth's loss (its original release, ``loss.py``), each a
    scalar on 1000 / depth[cm]: ``ssim`` clip((1 - SSIM) / 2, 0, 1), ``edge`` mean
    |dy_pred - dy_true| + |dx_pred - dx_true| (:func:`image_gradients`), ``l1`` mean
    |pred - true|. The ground truth (B, 1, H, W) metres is area-averaged (in 1 / depth)
    to the prediction's (half) resolution."""
    target = depth_to_norm(depth_m, depth_min_m, depth_max_m)
    if target.shape[-2:] != pred_norm.shape[-2:]:
        target = F.interpolate(target, size=pred_norm.shape[-2:], mode="area")
    l1 = (pred_norm - target).abs().mean()
    dy_p, dx_p = image_gradients(pred_norm)
    dy_t, dx_t = image_gradients(target)
    edge = ((dy_p - dy_t).abs() + (dx_p - dx_t).abs()).mean()
    val_range = 10.0 / depth_min_m - 10.0 / depth_max_m
    l_ssim = ((1.0 - ssim(pred_norm, target, val_range)) * 0.5).clamp(0.0, 1.0)
    return {"ssim": l_ssim, "edge": edge, "l1": l1}


def depth_loss(
    pred_norm: Tensor,
    depth_m: Tensor,
    depth_min_m: float,
    depth_max_m: float,
    ssim_weight: float = 1.0,
    edge_weight: float = 1.0,
    l1_weight: float = 0.1,
) -> Tensor:
    """DenseDepth's loss: ssim_weight SSIM term + edge_weight edge term + l1_weight L1
    (:func:`depth_loss_terms`; DenseDepth's weights 1, 1, 0.1 are the defaults)."""
    t = depth_loss_terms(pred_norm, depth_m, depth_min_m, depth_max_m)
    return ssim_weight * t["ssim"] + edge_weight * t["edge"] + l1_weight * t["l1"]


class _DenseLayer(nn.Module):
    def __init__(self, c_in: int, growth: int, bn_size: int = 4) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.BatchNorm2d(c_in),
            nn.ReLU(inplace=True),
            nn.Conv2d(c_in, bn_size * growth, 1, bias=False),
            nn.BatchNorm2d(bn_size * growth),
            nn.ReLU(inplace=True),
            nn.Conv2d(bn_size * growth, growth, 3, padding=1, bias=False),
        )

    def forward(self, x: Tensor) -> Tensor:
        return torch.cat([x, self.body(x)], dim=1)


def _transition(c_in: int, c_out: int) -> nn.Sequential:
    return nn.Sequential(
        nn.BatchNorm2d(c_in),
        nn.ReLU(inplace=True),
        nn.Conv2d(c_in, c_out, 1, bias=False),
        nn.AvgPool2d(2),
    )


class DenseNetEncoder(nn.Module):
    """A DenseNet (Huang et al.) returning DenseDepth's five skip features: after the
    stem's ReLU (1/2), its pool (1/4), transitions 1 and 2 (1/8, 1/16) and the last
    block (1/32)."""

    def __init__(self, init: int, growth: int, blocks: tuple[int, ...]) -> None:
        super().__init__()
        self.stem = nn.Sequential(
            nn.Conv2d(3, init, 7, stride=2, padding=3, bias=False),
            nn.BatchNorm2d(init),
            nn.ReLU(inplace=True),
        )
        self.pool0 = nn.MaxPool2d(3, stride=2, padding=1)
        stages: list[nn.Module] = []
        c = init
        self.channels = [init, init]
        for i, n in enumerate(blocks):
            layers: list[nn.Module] = []
            for _ in range(n):
                layers.append(_DenseLayer(c, growth))
                c += growth
            if i < len(blocks) - 1:
                layers.append(_transition(c, c // 2))
                c //= 2
                self.channels.append(c)
            stages.append(nn.Sequential(*layers))
        self.stages = nn.ModuleList(stages)
        self.final_norm = nn.BatchNorm2d(c)
        self.out_channels = c

    def forward(self, x: Tensor) -> list[Tensor]:
        x0 = self.stem(x)
        x1 = self.pool0(x0)
        feats = [x0, x1]
        h = x1
        for i, stage in enumerate(self.stages):
            h = stage(h)
            if i < 2:
                feats.append(h)
        feats.append(F.relu(self.final_norm(h)))
        return feats


class DepthNet(DenseDepthNet):
    """RGB (B, 3, H, W) in [0, 1] -> (B, 1, H/2, W/2) 1000 / depth[cm] (DenseDepth)."""

    encoder: DenseNetEncoder

    def __init__(self, size: NetSize) -> None:
        super().__init__()
        self.encoder = DenseNetEncoder(size.dense_init, size.dense_growth, size.dense_blocks)
        # skips: [stem, pool0, transition1, transition2]
        self.build_decoder(self.encoder.out_channels, self.encoder.channels, size.decoder_width)


# ---------------------------------------------------------------------------- gradients

SOBEL_X = ((-1.0, 0.0, 1.0), (-2.0, 0.0, 2.0), (-1.0, 0.0, 1.0))
"""The Sobel-Feldman kernel for d/dx (x right); its transpose is d/dy (y down)."""


def sobel_gradients(
    depth_m: Tensor, depth_min_m: float, depth_max_m: float, out_hw: tuple[int, int] | None = None
) -> Tensor:
    """The Sobel-Feldman gradient maps of a depth image, the pixel net's input.

    Parameters
    ----------
    depth_m : (B, 1, H, W) metres along the ray, 0 = no hit (taken as ``depth_max_m``),
        clipped to [depth_min_m, depth_max_m].
    out_hw : resample the depth (bilinear) to this size first (a half-resolution
        prediction to the input size).

    Returns
    -------
    (B, 2, H, W) float32: d depth / dx and d depth / dy in metres per pixel (the
    kernel divided by 8, so a ramp of a metres per pixel gives a), replicate-padded.
    """
    d = torch.where(depth_m > 0, depth_m, torch.full_like(depth_m, depth_max_m))
    d = d.clamp(depth_min_m, depth_max_m)
    if out_hw is not None and tuple(d.shape[-2:]) != tuple(out_hw):
        d = F.interpolate(d, size=out_hw, mode="bilinear", align_corners=False)
    kx = torch.tensor(SOBEL_X, dtype=d.dtype, device=d.device) / 8.0
    k = torch.stack([kx, kx.T])[:, None]
    return F.conv2d(F.pad(d, (1, 1, 1, 1), mode="replicate"), k)


# ---------------------------------------------------------------------------- pixels


def cbr(c_in: int, c_out: int) -> nn.Sequential:
    """A CBR layer: 3 x 3 convolution (VGG's shape), batch normalisation, ReLU."""
    return nn.Sequential(
        nn.Conv2d(c_in, c_out, 3, padding=1, bias=False),
        nn.BatchNorm2d(c_out),
        nn.ReLU(inplace=True),
    )


RGB_WIDTH = 64
"""Channels of a ``pixel_rgb`` pixel net's projection of the encoder's features."""

CANDIDATES = (3, 3)
"""The candidate head's grid (kx, ky): the paper's 3 x 3, ``[labels]``'s default."""


def candidate_grid_px(width: int, height: int) -> np.ndarray:
    """(9, 2) float32 pixels of the candidate head's moves on a ``width`` x ``height``
    image: the labels' grid (:func:`~datafactory.stages.candidates.candidate_pixels`,
    which reads only the image size)."""
    return candidate_pixels(Intrinsics.from_fov(width, height, 90.0), *CANDIDATES)


class PixelOut(NamedTuple):
    """The pixel net's heads: ``pixels`` (B, 4) (goto_u, goto_v, lookat_u, lookat_v) in
    [-1, 1]; ``blocked_logit`` (B,) the logit of "no candidate move is valid";
    ``candidate_logits`` (B, K) the logits of which of the K = 3 x 3 candidate moves
    exposes most (row-major from the top left, as the labels' grid), or None."""

    pixels: Tensor
    blocked_logit: Tensor
    candidate_logits: Tensor | None = None


def mirrored(out: PixelOut) -> PixelOut:
    """The heads' answer for an image from their answer for its mirror image (left-right):
    each u negated (:func:`~datafactory.train.transforms.to_unit` is symmetric about the
    centre), the candidates permuted (:data:`~datafactory.train.transforms.MIRROR`), the
    blocked logit as it is."""
    px = out.pixels.clone()
    px[:, 0::2] = -px[:, 0::2]
    cand = out.candidate_logits
    if cand is not None:
        cand = cand[:, torch.from_numpy(MIRROR).to(cand.device)]
    return PixelOut(px, out.blocked_logit, cand)


def averaged(a: PixelOut, b: PixelOut) -> PixelOut:
    """The mean of two answers, head by head (logits averaged as logits)."""
    cand = None
    if a.candidate_logits is not None and b.candidate_logits is not None:
        cand = (a.candidate_logits + b.candidate_logits) / 2
    return PixelOut((a.pixels + b.pixels) / 2, (a.blocked_logit + b.blocked_logit) / 2, cand)


class PixelNet(nn.Module):
    """Gradient maps (B, 2, H, W) -> :class:`PixelOut`: (goto_u, goto_v, lookat_u,
    lookat_v) in [-1, 1] of the input (:func:`datafactory.train.transforms.to_unit`) and
    the blocked logit.

    Layers: CBR 2->w1, CBR w1->w1, pool, CBR w1->w2, CBR w2->w2, pool, CBR w2->w3 (VGG16's
    conv1_1..conv3_1 with their widths at ``paper`` size), pool, CBR w3->n1, pool,
    CBR n1->n2 (the two new ones), average-pool to g x g, then two g x g convolutions over
    the same map: ``head`` to 4 numbers, ``blocked_head`` to 1 (a model file written
    before the blocked head loads without it: :func:`load_pixel_state`).
    """

    def __init__(self, size: NetSize, rgb_channels: int = 0) -> None:
        super().__init__()
        w1, w1b, w2, w2b, w3 = size.vgg_widths
        (n1, n2), g = size.new_widths, size.head_grid
        pool = nn.MaxPool2d(2)
        last_pool = [pool] if size.pixel_pools == 4 else []  # lite-half: 3 pools
        if size.pixel_pools not in (3, 4):
            raise ValueError(f"size {size.name!r}: pixel_wh must be input_wh or half of it")
        self.features = nn.Sequential(
            cbr(2, w1),
            cbr(w1, w1b),
            pool,
            cbr(w1b, w2),
            cbr(w2, w2b),
            pool,
            cbr(w2b, w3),
            pool,
            cbr(w3, n1),
            *last_pool,
            cbr(n1, n2),
            nn.AdaptiveAvgPool2d(g),
        )
        # size.pixel_rgb: the encoder's stride-16 map, 1 x 1-projected to RGB_WIDTH channels
        # and pooled to the same g x g grid, concatenated with the gradient branch's
        self.rgb_proj: nn.Sequential | None = None
        if rgb_channels:
            self.rgb_proj = nn.Sequential(
                nn.Conv2d(rgb_channels, RGB_WIDTH, 1, bias=False),
                nn.BatchNorm2d(RGB_WIDTH),
                nn.ReLU(inplace=True),
                nn.AdaptiveAvgPool2d(g),
            )
        c = n2 + (RGB_WIDTH if rgb_channels else 0)
        self.head = nn.Conv2d(c, 4, g, bias=True)
        self.blocked_head = nn.Conv2d(c, 1, g, bias=True)
        self.candidate_head = nn.Conv2d(c, CANDIDATES[0] * CANDIDATES[1], g, bias=True)
        # start at the image centre (0, 0) and at p(blocked) = 1/2: a default-initialised
        # head over g x g x n features starts tens of units off and the first SGD steps
        # overshoot
        with torch.no_grad():
            for h in (self.head, self.blocked_head, self.candidate_head):
                h.weight.zero_()
                h.bias.zero_()  # type: ignore[union-attr]  # bias=True

    def forward(self, grads: Tensor, rgb_feat: Tensor | None = None) -> PixelOut:
        """``grads`` (B, 2, H, W); ``rgb_feat`` (B, C, h, w) the encoder's
        :data:`~datafactory.train.blocks.RGB_FEATURE` map, for a net built with
        ``rgb_channels`` (and only for one)."""
        f = self.features(grads)
        if (self.rgb_proj is None) != (rgb_feat is None):
            raise ValueError(
                "this pixel net reads the RGB features too: pass rgb_feat"
                if self.rgb_proj is not None
                else "this pixel net reads the gradient maps only: rgb_feat must be None"
            )
        if self.rgb_proj is not None:
            f = torch.cat([f, self.rgb_proj(rgb_feat)], dim=1)
        return PixelOut(
            self.head(f).flatten(1),
            self.blocked_head(f).flatten(),
            self.candidate_head(f).flatten(1),
        )


VGG_CONV_INDICES = (0, 1, 3, 4, 6)
"""Positions in :attr:`PixelNet.features` of the five VGG16-shaped CBR layers."""


def load_pixel_state(net: PixelNet, state: dict[str, Tensor]) -> bool:
    """Load a pixel net's weights; one written before the blocked head (no
    ``blocked_head.*``) loads too, its blocked head left at p = 1/2. Returns whether the
    state had a blocked head."""
    has_blocked = any(k.startswith("blocked_head.") for k in state)
    missing, unexpected = net.load_state_dict(state, strict=False)
    allowed = {"blocked_head.weight", "blocked_head.bias"} if not has_blocked else set()
    allowed |= {"candidate_head.weight", "candidate_head.bias"}  # older files: uniform
    bad = [k for k in missing if k not in allowed]
    if bad or unexpected:
        raise RuntimeError(  # load_state_dict's own strict complaint, for the same mistake
            f"pixel net state: missing {bad[:3]}, unexpected {list(unexpected)[:3]}"
        )
    return has_blocked


def depth_net_for(size: NetSize) -> DepthNet | EfficientLiteDepthNet:
    """``size``'s depth net, at its seeded initialisation (the ImageNet encoder's weights
    are loaded by :func:`datafactory.train.build.load_weights`, not here: a model file
    brings its own)."""
    if size.encoder == "densenet":
        return DepthNet(size)
    if size.encoder == "efficientnet-lite0":
        from datafactory.train.encoders import EfficientLiteDepthNet  # timm, only for it

        return EfficientLiteDepthNet(size)
    raise ValueError(f"size {size.name!r}: unknown encoder {size.encoder!r}")


class GoToNet(nn.Module):
    """The whole model: RGB (or a depth image) -> Goto and Lookat in [-1, 1] and the
    blocked logit (:class:`PixelOut`).

    ``forward(rgb)`` predicts depth, takes its gradients and regresses the pixels;
    ``forward(rgb, depth_m)`` uses the given (ground-truth) depth instead. A
    ``pixel_rgb`` size's pixel net also reads the depth net's encoder features of the
    image (:meth:`rgb_feature`), so its pixel calls take them (``rgb_feat``).
    """

    def __init__(self, size: NetSize, depth_min_m: float = 0.1, depth_max_m: float = 10.0) -> None:
        super().__init__()
        self.size = size
        self.depth_min_m, self.depth_max_m = depth_min_m, depth_max_m
        self.depth_net = depth_net_for(size)
        rgb_channels = self.depth_net.skip_channels[RGB_FEATURE] if size.pixel_rgb else 0
        self.pixel_net = PixelNet(size, rgb_channels)

    def channels_last(self) -> GoToNet:
        """Keep the weights channels-last (see :func:`as_input`); returns self."""
        return self.to(memory_format=torch.channels_last)

    def rgb_feature(self, rgb: Tensor) -> Tensor | None:
        """The encoder's :data:`~datafactory.train.blocks.RGB_FEATURE` map of ``rgb``, which
        a ``pixel_rgb`` pixel net reads; None for the other sizes (nothing computed)."""
        if not self.size.pixel_rgb:
            return None
        return self.depth_net.encoder(rgb)[RGB_FEATURE]

    def predict_depth_m(self, rgb: Tensor) -> Tensor:
        """(B, 1, H/2, W/2) metres from (B, 3, H, W) RGB in [0, 1]."""
        return norm_to_depth(self.depth_net(rgb), self.depth_min_m, self.depth_max_m)

    def depth_norm_and_feature(self, rgb: Tensor) -> tuple[Tensor, Tensor | None]:
        """(the depth net's output, :meth:`rgb_feature`) from one encoder pass."""
        feats = self.depth_net.encoder(rgb)
        return self.depth_net.decode(feats), feats[RGB_FEATURE] if self.size.pixel_rgb else None

    def predict_both(self, rgb: Tensor) -> tuple[Tensor, Tensor | None]:
        """(depth metres, :meth:`rgb_feature`) from one encoder pass."""
        norm, feat = self.depth_norm_and_feature(rgb)
        return norm_to_depth(norm, self.depth_min_m, self.depth_max_m), feat

    def pixels_from_depth(self, depth_m: Tensor, rgb_feat: Tensor | None = None) -> PixelOut:
        w, h = self.size.gradients_wh
        grads = sobel_gradients(depth_m, self.depth_min_m, self.depth_max_m, out_hw=(h, w))
        return self.pixel_net(grads, rgb_feat)

    def pixels_from_depth_flip(self, depth_m: Tensor, rgb: Tensor | None = None) -> PixelOut:
        """:meth:`pixels_from_depth` averaged with the mirrored answer for the mirrored
        depth (``[train] test_flip``, DenseDepth's test-time flip); ``rgb``: the image, which
        a ``pixel_rgb`` size reads (mirrored likewise)."""
        feat = self.rgb_feature(rgb) if rgb is not None else None
        feat_m = self.rgb_feature(rgb.flip(-1)) if rgb is not None else None
        out = self.pixels_from_depth(depth_m, feat)
        return averaged(out, mirrored(self.pixels_from_depth(depth_m.flip(-1), feat_m)))

    def predict_flip(self, rgb: Tensor) -> tuple[PixelOut, Tensor]:
        """RGB -> (:class:`PixelOut`, depth metres), each averaged over the image and its
        mirror (``[train] test_flip``): the depth net and the pixel net run on both, the
        mirror's answers mirrored back. Twice the cost of :meth:`forward`."""
        d, f = self.predict_both(rgb)
        d_m, f_m = self.predict_both(rgb.flip(-1))
        out = averaged(self.pixels_from_depth(d, f), mirrored(self.pixels_from_depth(d_m, f_m)))
        return out, (d + d_m.flip(-1)) / 2

    def forward(self, rgb: Tensor, depth_m: Tensor | None = None) -> PixelOut:
        if depth_m is None:
            depth_m, feat = self.predict_both(rgb)
        else:
            feat = self.rgb_feature(rgb)
        return self.pixels_from_depth(depth_m, feat)
