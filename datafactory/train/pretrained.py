"""ImageNet-pretrained encoders from a local file: torchvision state dicts mapped onto our nets.

The paper's encoders were ImageNet-pretrained: DenseNet-161 under DenseDepth, VGG16's
first five convolutions in the pixel net. Nothing can be downloaded here, but a user may
have torchvision's files (``densenet161-8d451a50.pth``, ``vgg16-397923af.pth``,
``vgg16_bn-6c64b313.pth``), or save them with ``torch.save(model.state_dict(), path)``.
Both are plain state dicts; this module names, for every tensor of such a file, the
tensor of ours it initialises (``paper`` size only: the other sizes have other shapes).

- DenseNet-161 -> :class:`~datafactory.train.nets.DepthNet`'s encoder (stem, the four
  dense blocks, the transitions, the last norm). The decoder and torchvision's
  classifier have no counterpart: the decoder keeps its seeded initialisation.
  torchvision's old key names (``denselayer1.norm.1.weight``, the ones its released
  file uses) are read as the new ones (``denselayer1.norm1.weight``).
- VGG16 or VGG16-BN -> :class:`~datafactory.train.nets.PixelNet`'s five VGG-shaped CBR
  layers (conv1_1 .. conv3_1). conv1_1's three RGB input channels are averaged into one
  filter, used for both gradient channels (a gradient map is one-channel, as a grey
  image is). VGG16's convolution biases are dropped: a batch norm follows each of ours,
  whose mean subtraction cancels a bias anyway; VGG16-BN's batch norms are loaded. The
  two new CBR layers and the heads keep their initialisation.

A file that cannot be read, or that is not such a state dict, is one
:class:`WeightsError` naming the file and what it lacks.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import torch
from torch import Tensor

from datafactory.train.nets import VGG_CONV_INDICES, DepthNet, PixelNet
from datafactory.train.statefile import WeightsError

BN_KEYS = ("weight", "bias", "running_mean", "running_var", "num_batches_tracked")
VGG16_CONVS = (0, 2, 5, 7, 10)
"""torchvision ``vgg16.features`` indices of conv1_1, conv1_2, conv2_1, conv2_2, conv3_1."""
VGG16_BN_CONVS = (0, 3, 7, 10, 14)
"""The same convolutions in ``vgg16_bn.features`` (each followed by its batch norm)."""
_LEGACY = re.compile(
    r"^(.*denselayer\d+\.(?:norm|relu|conv))\.((?:[12])\.(?:weight|bias|running_mean|running_var))$"
)


def _new_densenet_names(state: dict[str, Tensor]) -> dict[str, Tensor]:
    out = {}
    for k, v in state.items():
        m = _LEGACY.match(k)
        out[m.group(1) + m.group(2) if m else k] = v
    return out


def densenet_key_map(net: DepthNet) -> dict[str, str]:
    """torchvision DenseNet key -> our ``DepthNet`` key, for every encoder tensor."""
    enc = net.encoder
    mapping: dict[str, str] = {"features.conv0.weight": "encoder.stem.0.weight"}
    for b in BN_KEYS:
        mapping[f"features.norm0.{b}"] = f"encoder.stem.1.{b}"
        mapping[f"features.norm5.{b}"] = f"encoder.final_norm.{b}"
    for i, stage in enumerate(enc.stages):
        assert isinstance(stage, torch.nn.Sequential)
        n_layers = sum(1 for m in stage if m.__class__.__name__ == "_DenseLayer")
        for j in range(n_layers):
            src, dst = f"features.denseblock{i + 1}.denselayer{j + 1}", f"encoder.stages.{i}.{j}"
            for b in BN_KEYS:
                mapping[f"{src}.norm1.{b}"] = f"{dst}.body.0.{b}"
                mapping[f"{src}.norm2.{b}"] = f"{dst}.body.3.{b}"
            mapping[f"{src}.conv1.weight"] = f"{dst}.body.2.weight"
            mapping[f"{src}.conv2.weight"] = f"{dst}.body.5.weight"
        if i < len(enc.stages) - 1:
            src, dst = f"features.transition{i + 1}", f"encoder.stages.{i}.{n_layers}"
            for b in BN_KEYS:
                mapping[f"{src}.norm.{b}"] = f"{dst}.0.{b}"
            mapping[f"{src}.conv.weight"] = f"{dst}.2.weight"
    return mapping


def vgg16_key_map(state: dict[str, Tensor]) -> dict[str, str]:
    """torchvision VGG16 (or VGG16-BN, told by its batch-norm keys) key -> our
    ``PixelNet`` key, for the five pretrained convolutions (and VGG16-BN's norms)."""
    bn = "features.1.running_mean" in state
    mapping: dict[str, str] = {}
    for src_i, dst_i in zip(VGG16_BN_CONVS if bn else VGG16_CONVS, VGG_CONV_INDICES, strict=True):
        mapping[f"features.{src_i}.weight"] = f"features.{dst_i}.0.weight"
        if bn:
            for b in BN_KEYS:
                mapping[f"features.{src_i + 1}.{b}"] = f"features.{dst_i}.1.{b}"
    return mapping


def _check_and_copy(
    net: torch.nn.Module,
    state: dict[str, Tensor],
    mapping: dict[str, str],
    path: str | Path,
    what: str,
    adapt: dict[str, Any] | None = None,
) -> list[str]:
    """Copy ``state[src]`` into ``net``'s ``mapping[src]`` for every pair, after
    checking every source key is there with the shape ours needs; returns our keys set."""
    ours = net.state_dict()
    missing = [k for k in mapping if k not in state and not k.endswith("num_batches_tracked")]
    if missing:
        raise WeightsError(
            f"{path}: not a torchvision {what} state dict ({len(missing)} of its "
            f"{len(mapping)} tensors missing, e.g. {missing[0]!r})"
        )
    new: dict[str, Tensor] = {}
    for src, dst in mapping.items():
        if src not in state:  # num_batches_tracked: torchvision files before 0.4 lack it
            continue
        t = state[src]
        if adapt and src in adapt:
            t = adapt[src](t)
        if tuple(t.shape) != tuple(ours[dst].shape):
            raise WeightsError(
                f"{path}: {src!r} has shape {tuple(state[src].shape)}, {what} at size "
                f"'paper' needs {tuple(ours[dst].shape)}"
            )
        new[dst] = t.to(ours[dst].dtype)
    net.load_state_dict(new, strict=False)
    return list(new)


def load_densenet161(net: DepthNet, state: dict[str, Tensor], path: str | Path) -> list[str]:
    """Load a torchvision DenseNet-161 state dict into ``net``'s encoder; returns the
    keys of ``net`` it set (every encoder tensor)."""
    return _check_and_copy(
        net, _new_densenet_names(state), densenet_key_map(net), path, "DenseNet-161"
    )


def _rgb_to_gradients(w: Tensor) -> Tensor:
    """conv1_1 (out, 3, k, k) -> (out, 2, k, k): the RGB mean, for each gradient map."""
    return w.mean(dim=1, keepdim=True).expand(-1, 2, -1, -1).contiguous()


def load_vgg16(net: PixelNet, state: dict[str, Tensor], path: str | Path) -> list[str]:
    """Load a torchvision VGG16 / VGG16-BN state dict's first five convolutions into
    ``net``; returns the keys of ``net`` it set."""
    mapping = vgg16_key_map(state)
    first = next(iter(mapping))
    return _check_and_copy(net, state, mapping, path, "VGG16", {first: _rgb_to_gradients})
