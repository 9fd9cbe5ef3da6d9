"""A trained GoToNet as a flight policy (``datafactory fly --policy model:PATH``).

:class:`ModelPolicy` implements ``datafactory.flights.policies.Policy``: an observation
in, the Goto and Lookat pixels out, in the observation's own pixel frame; and
:meth:`ModelPolicy.blocked`, whether the model's blocked head fires for that
observation (no candidate move valid: the teacher turns in place there). The flights
registry imports this module only for a ``model:`` or ``model-gt-depth:`` policy, so the
factory flies its other policies without torch.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np
import torch
import torch.nn.functional as F  # noqa: N812 - the usual name

from datafactory.errors import ModelFileError, ShardError
from datafactory.train.checkpoint import load_file
from datafactory.train.nets import (
    SIZES,
    GoToNet,
    PixelOut,
    as_input,
    candidate_grid_px,
    load_pixel_state,
)
from datafactory.train.transforms import CropBox, crop_resize, from_unit


class _Intr(Protocol):
    @property
    def width(self) -> int: ...
    @property
    def height(self) -> int: ...


class _Obs(Protocol):
    """What :meth:`ModelPolicy.act` reads of a ``datafactory.flights`` observation."""

    @property
    def rgb(self) -> np.ndarray: ...
    @property
    def depth_m(self) -> np.ndarray: ...
    @property
    def intr(self) -> _Intr: ...


def load_model(path: str | Path, device: torch.device | str = "cpu") -> tuple[GoToNet, dict]:
    """GoToNet from ``OUT/model.pt``, a train OUT folder, a ``checkpoints/last.pt`` or a
    ``.safetensors`` model file (no code runs to read any of them), in eval mode; and the
    file's record (size, input size, which nets it holds, and ``has["blocked_head"]``:
    whether its blocked head was trained; a file written before the head has none).

    Raises
    ------
    ModelFileError
        The file is missing, truncated, not ours, or its weights do not fit its size.
    """
    rec = load_file(path)
    train = rec.get("train") or {}
    size = rec.get("size", train.get("size"))
    if size not in SIZES:
        raise ModelFileError(f"{path}: unknown model size {size!r}; known: {', '.join(SIZES)}")
    lo = float(rec.get("depth_min_m", train.get("depth_min_m", 0.1)))
    hi = float(rec.get("depth_max_m", train.get("depth_max_m", 10.0)))
    model = GoToNet(SIZES[size], lo, hi)
    try:
        has = _load_nets(model, rec, train)
    except RuntimeError as exc:  # load_state_dict: missing, unexpected or misshapen tensors
        first = (str(exc).strip().splitlines() or [""])[0][:160]
        raise ModelFileError(f"{path}: its weights do not fit size {size!r}: {first}") from None
    model.to(device).channels_last().eval()
    flip = bool(train.get("test_flip", False))
    return model, {"size": size, "has": has, "epoch": rec.get("epoch"), "test_flip": flip}


def _load_nets(model: GoToNet, rec: dict, train: dict) -> dict[str, bool]:
    """Load a model file's or checkpoint's nets into ``model``; which it holds."""
    if "model" in rec:  # a full checkpoint: both nets, as trained so far
        state = rec["model"]
        model.depth_net.load_state_dict(
            {k[10:]: v for k, v in state.items() if k.startswith("depth_net.")}
        )
        in_file = load_pixel_state(
            model.pixel_net, {k[10:]: v for k, v in state.items() if k.startswith("pixel_net.")}
        )
        stages = train.get("stages", "both")
        has = {
            "depth_net": stages != "pixel" or train.get("depth_weights") is not None,
            "pixel_net": stages != "depth" or train.get("pixel_weights") is not None,
        }
        has["blocked_head"] = in_file and bool(rec.get("blocked_head", False))
        has["candidate_head"] = has["pixel_net"] and float(train.get("candidate_weight", 0.0)) > 0
        return has
    has = {"depth_net": rec.get("depth_net") is not None}
    if has["depth_net"]:
        model.depth_net.load_state_dict(rec["depth_net"])
    has["pixel_net"] = rec.get("pixel_net") is not None
    in_file = has["pixel_net"] and load_pixel_state(model.pixel_net, rec["pixel_net"])
    has["blocked_head"] = in_file and bool(rec.get("blocked_head", False))
    has["candidate_head"] = has["pixel_net"] and bool(rec.get("candidate_head", False))
    return has


class ModelPolicy:
    """Goto and Lookat from a trained GoToNet.

    Parameters
    ----------
    path : ``OUT/model.pt`` of ``datafactory train`` (or its OUT folder, a checkpoint, or
        a ``.safetensors`` model file such as ``OUT/model.safetensors``).
    depth : ``"predicted"``: RGB -> depth net -> gradients -> pixels (the paper's
        inference, RGB only); ``"gt"``: the observation's depth (a depth camera) feeds the
        gradients instead.
    """

    def __init__(self, path: str | Path, depth: str = "predicted") -> None:
        if depth not in ("predicted", "gt"):
            raise ShardError(f"ModelPolicy depth = {depth!r}: accepted: predicted, gt")
        self.device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
        torch.set_flush_denormal(True)  # a trained net's denormal weights: as in training
        self.model, info = load_model(path, self.device)
        if not info["has"]["pixel_net"]:
            raise ShardError(f"{path}: has no trained pixel net (trained with stages = depth)")
        if depth == "predicted" and not info["has"]["depth_net"]:
            raise ShardError(
                f"{path}: has no trained depth net (trained with stages = pixel); fly it with "
                "model-gt-depth:PATH"
            )
        self.depth = depth
        self.input_wh = self.model.size.input_wh
        self.has_blocked_head = bool(info["has"]["blocked_head"])
        """False for a model file written before the blocked head: :meth:`blocked` then
        never fires."""
        self.has_candidate_head = bool(info["has"]["candidate_head"])
        """Whether its candidate head was trained (``[train] candidate_weight`` > 0)."""
        self.test_flip = bool(info["test_flip"])
        """``[train] test_flip`` of its training: each answer (and the depth it reads) is
        averaged with the mirrored image's, as its validation figures were."""
        self._last: tuple[_Obs, PixelOut, torch.Tensor | None] | None = None

    def _run(self, obs: _Obs) -> PixelOut:
        """The model on ``obs``, once per observation (``act`` then ``blocked`` on the
        same object share one forward pass; the object is kept, so its id is not reused)."""
        if self._last is not None and self._last[0] is obs:
            return self._last[1]
        w, h = int(obs.intr.width), int(obs.intr.height)
        box = CropBox.whole(w, h)
        rgb = crop_resize(np.asarray(obs.rgb, np.uint8), box, self.input_wh)
        x = as_input(torch.from_numpy(rgb).permute(2, 0, 1).float().div_(255.0)[None], self.device)
        with torch.no_grad():
            if self.depth == "gt":
                d = crop_resize(np.asarray(obs.depth_m, np.float32), box, self.input_wh, True)
                dt = as_input(torch.from_numpy(np.ascontiguousarray(d))[None, None], self.device)
                # a pixel_rgb model reads the image beside the depth (rgb_feature is None
                # and costs nothing for the others)
                if self.test_flip:
                    out = self.model.pixels_from_depth_flip(dt, x)
                else:
                    out = self.model.pixels_from_depth(dt, self.model.rgb_feature(x))
                pred = None
            elif self.test_flip:
                out, pred = self.model.predict_flip(x)
            else:
                pred, feat = self.model.predict_both(x)
                out = self.model.pixels_from_depth(pred, feat)
        cand = None if out.candidate_logits is None else out.candidate_logits.cpu()
        res = PixelOut(out.pixels.cpu(), out.blocked_logit.cpu(), cand)
        self._last = (obs, res, pred)
        return res

    def depth_m(self, obs: _Obs) -> np.ndarray:
        """(H, W) float32 metres along each pixel's ray of ``obs``'s image: the depth the
        model reads, its depth net's prediction from the RGB (``depth = "predicted"``,
        upsampled bilinearly, as the pixel net's gradients are taken of it) or the
        observation's own depth (``"gt"``)."""
        self._run(obs)
        assert self._last is not None
        pred = self._last[2]
        if pred is None:
            return np.asarray(obs.depth_m, np.float32)
        hw = (int(obs.intr.height), int(obs.intr.width))
        full = F.interpolate(pred.float(), size=hw, mode="bilinear", align_corners=False)
        return full[0, 0].cpu().numpy().astype(np.float32)

    def act(self, obs: _Obs) -> tuple[np.ndarray, np.ndarray]:
        """Goto and Lookat, each (2,) float32 pixels (x right, y down) of ``obs``'s image.

        The observation is rescaled to the model's input size as in training (the whole
        image, :func:`~datafactory.train.transforms.crop_resize`); the prediction, in
        [-1, 1] of the image, is mapped back to ``obs.intr``'s width and height.
        """
        w, h = int(obs.intr.width), int(obs.intr.height)
        p = from_unit(self._run(obs).pixels.numpy().reshape(2, 2), w, h)
        return p[0].astype(np.float32), p[1].astype(np.float32)

    def best_candidate(self, obs: _Obs) -> np.ndarray:
        """(2,) float32: the pixel of the 3 x 3 candidate move (the labels' grid on
        ``obs``'s image) that the candidate head finds most likely to expose most."""
        logits = self._run(obs).candidate_logits
        if not self.has_candidate_head or logits is None:
            raise ShardError("this model has no trained candidate head ([train] candidate_weight)")
        w, h = int(obs.intr.width), int(obs.intr.height)
        return candidate_grid_px(w, h)[int(torch.argmax(logits[0]))].astype(np.float32)

    def blocked_probability(self, obs: _Obs) -> float:
        """The blocked head's p(no candidate move is valid) for ``obs`` (0 without a
        trained head)."""
        if not self.has_blocked_head:
            return 0.0
        return float(torch.sigmoid(self._run(obs).blocked_logit)[0])

    def blocked(self, obs: _Obs) -> bool:
        """Whether the blocked head fires (p > 1/2) for ``obs``: the model sees no valid
        move, where its teacher turns in place."""
        return self.blocked_probability(obs) > 0.5
