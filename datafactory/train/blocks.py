"""What both depth nets are built from: a size's numbers (:class:`NetSize`) and
DenseDepth's upsampling block (:class:`UpBlock`), below :mod:`datafactory.train.nets` and
:mod:`datafactory.train.encoders` (which each build a depth net from them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the usual name
from torch import Tensor, nn

RGB_FEATURE = 3
"""Which of the encoder's five features (strides 2, 4, 8, 16, 32) a ``pixel_rgb`` pixel net
reads: stride 16, 7 x 7 at 112 x 112 input, the head's own grid."""


@dataclass(frozen=True)
class NetSize:
    """One size of both networks.

    input_wh : (W, H) pixels of the network input (the capture is rescaled to it).
    vgg_widths : output channels of the five VGG16-shaped CBR layers (conv1_1, conv1_2,
        conv2_1, conv2_2, conv3_1); new_widths : channels of the two new CBR layers (the
        second narrower: the head's fan-in g x g x n2 sets how large an SGD step it takes).
    head_grid : the last map is average-pooled to head_grid x head_grid before the head.
    densenet : (initial features, growth rate, layers per dense block).
    pixel_wh : (W, H) of the gradient maps the pixel net reads; None = ``input_wh``. At
        the depth net's own output size (half the input) the pixel net runs on a quarter
        of the pixels, and leaves out its last pooling so that its last map keeps the
        same size: the predicted depth has no more detail than that, and resampling it up
        first only multiplies the convolutions (measured in BENCHMARKS.md).
    """

    name: str
    input_wh: tuple[int, int]
    vgg_widths: tuple[int, int, int, int, int]
    new_widths: tuple[int, int]
    head_grid: int
    dense_init: int
    dense_growth: int
    dense_blocks: tuple[int, int, int, int]
    decoder_width: float = 0.5
    pixel_wh: tuple[int, int] | None = None
    encoder: str = "densenet"
    """The depth net's encoder: ``densenet`` (the ``dense_*`` fields), or
    ``efficientnet-lite0`` (ImageNet-pretrained, :mod:`datafactory.train.encoders`; the
    ``dense_*`` fields unused, ``decoder_width`` a fraction of its 320 channels)."""
    pixel_rgb: bool = False
    """Whether the pixel net also reads the RGB image: the depth net's encoder's stride-16
    features (:data:`RGB_FEATURE`), projected and pooled to the head's grid beside the
    gradient maps' last map. Doors and openings are semantic, not only depth: the
    ImageNet features see them where a predicted depth blurs them."""

    @property
    def gradients_wh(self) -> tuple[int, int]:
        """(W, H) of the pixel net's input gradient maps."""
        return self.pixel_wh or self.input_wh

    def net_shape(self, net: str) -> tuple:
        """What fixes ``net``'s (``"depth_net"`` or ``"pixel_net"``) tensors: sizes that agree
        here can exchange that net's weights (``lite`` and ``lite-half`` share a depth net)."""
        if net == "depth_net":
            if self.encoder != "densenet":
                return (self.encoder, self.decoder_width)
            return (self.dense_init, self.dense_growth, self.dense_blocks, self.decoder_width)
        return (
            self.vgg_widths,
            self.new_widths,
            self.head_grid,
            self.pixel_pools,
            self.encoder if self.pixel_rgb else None,
        )

    @property
    def pixel_pools(self) -> int:
        """Pooling layers of the pixel net: 4 at the input size, one fewer per halving."""
        w = self.gradients_wh[0]
        halvings = round(np.log2(self.input_wh[0] / w))
        return 4 - halvings


class UpBlock(nn.Module):
    """DenseDepth's upsampling block: bilinear up to the skip's size, concatenate the skip,
    two 3 x 3 convolutions with leaky ReLU (0.2)."""

    def __init__(self, c_in: int, c_out: int) -> None:
        super().__init__()
        self.conv_a = nn.Conv2d(c_in, c_out, 3, padding=1)
        self.conv_b = nn.Conv2d(c_out, c_out, 3, padding=1)

    def forward(self, x: Tensor, skip: Tensor) -> Tensor:
        up = F.interpolate(x, size=skip.shape[-2:], mode="bilinear", align_corners=True)
        h = F.leaky_relu(self.conv_a(torch.cat([up, skip], dim=1)), 0.2)
        return F.leaky_relu(self.conv_b(h), 0.2)


class DenseDepthNet(nn.Module):
    """DenseDepth's decoder on an encoder a subclass sets (``self.encoder``: RGB -> five
    feature maps, the deepest last): a 1 x 1 convolution to ``width`` x its channels, four
    :class:`UpBlock` s that each halve the width with the shallower maps as skips, a 3 x 3
    convolution to one channel. The decoder's tensors sit on the net itself (``conv2``,
    ``up1`` .. ``up4``, ``conv3``), the names every model file of ours uses."""

    encoder: nn.Module

    def build_decoder(self, c_enc: int, skips: list[int] | tuple[int, ...], width: float) -> None:
        """The decoder for a deepest map of ``c_enc`` channels and ``skips`` (the four
        shallower maps' channels, shallowest first)."""
        self.skip_channels = list(skips)
        f = int(c_enc * width)
        self.conv2 = nn.Conv2d(c_enc, f, 1)
        self.up1 = UpBlock(f + skips[3], f // 2)
        self.up2 = UpBlock(f // 2 + skips[2], f // 4)
        self.up3 = UpBlock(f // 4 + skips[1], f // 8)
        self.up4 = UpBlock(f // 8 + skips[0], f // 16)
        self.conv3 = nn.Conv2d(f // 16, 1, 3, padding=1)

    def forward(self, rgb: Tensor) -> Tensor:
        return self.decode(self.encoder(rgb))

    def decode(self, feats: list[Tensor]) -> Tensor:
        """The decoder on the encoder's five features (:meth:`forward` is
        ``decode(encoder(rgb))``; a ``pixel_rgb`` model shares one encoder pass)."""
        x0, x1, x2, x3, x4 = feats
        h = self.conv2(x4)
        h = self.up1(h, x3)
        h = self.up2(h, x2)
        h = self.up3(h, x1)
        h = self.up4(h, x0)
        return self.conv3(h)
