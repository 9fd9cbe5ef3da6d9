"""The frozen depth net's prediction, made once per training image (``[train]
predict_depth_once``).

In the pixel stage on a loaded, frozen depth net (``stages = "pixel"``, ``pixel_input =
"predicted"``), the depth net runs on every cropped, mirrored image of every epoch, and
that forward pass is about 40% of the stage's time (BENCHMARKS.md "The pixel stage on a
prediction made once"). With ``predict_depth_once`` it runs once per training image, on
the whole image, and each epoch's crop and flip are applied to that prediction instead
(:func:`crop_prediction`, bilinear), as they are applied to the true depth. An
approximation: a depth net shown a crop does not answer exactly the crop of its answer
for the whole image. Validation and flights still run the depth net on each image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor
from torch.utils.data import DataLoader

from datafactory.train.data import JoinedSamples, RunSamples
from datafactory.train.nets import GoToNet, as_input


def crop_prediction(pred: Tensor, boxes: Tensor, flips: Tensor, src_wh: tuple[int, int]) -> Tensor:
    """Each whole-image prediction cut to its sample's crop, rescaled back to the
    prediction's size and mirrored where the sample is.

    Parameters
    ----------
    pred : (B, 1, h, w) float32, each the depth net's answer for its whole source image
        (:func:`predict_whole`).
    boxes : (B, 4) the crops (x0, y0, width, height) in source pixels (a
        :class:`~datafactory.train.transforms.CropBox`).
    flips : (B,) bool, mirror left-right after the crop.
    src_wh : (W, H) of the source images.

    Returns
    -------
    (B, 1, h, w) float32. Output pixel centre u' samples source x = x0 + (u' + 0.5) bw / w
    - 0.5, the map of :func:`~datafactory.train.transforms.crop_resize` (so a linear ramp
    comes out exactly as the crop of the ramp); a mirrored sample reads u' as w - 1 - u'.
    """
    b, _, h, w = pred.shape
    src_w, src_h = float(src_wh[0]), float(src_wh[1])
    bx = boxes.to(pred.dtype)
    u = (torch.arange(w, dtype=pred.dtype, device=pred.device) + 0.5) / w  # (w,)
    v = (torch.arange(h, dtype=pred.dtype, device=pred.device) + 0.5) / h  # (h,)
    u = torch.where(flips[:, None].to(pred.device), 1.0 - u[None], u[None])  # (B, w)
    # grid_sample's x in [-1, 1] (align_corners=False): -1 and +1 at the source's outer edges
    gx = 2.0 * (bx[:, 0:1] + u * bx[:, 2:3]) / src_w - 1.0  # (B, w)
    gy = 2.0 * (bx[:, 1:2] + v[None] * bx[:, 3:4]) / src_h - 1.0  # (B, h)
    grid = torch.stack([gx[:, None, :].expand(b, h, w), gy[:, :, None].expand(b, h, w)], dim=-1)
    return torch.nn.functional.grid_sample(
        pred, grid, mode="bilinear", padding_mode="border", align_corners=False
    )


def predict_whole(
    model: GoToNet,
    dataset: RunSamples | JoinedSamples,
    batch_size: int,
    device: torch.device,
) -> tuple[Tensor, dict[int, int]]:
    """The depth net's output (its normalised inverse depth, 10 / metres:
    :func:`~datafactory.train.nets.norm_to_depth` makes it metres) for every image of
    ``dataset``, un-augmented. Kept as inverse depth because a plane's inverse depth is
    close to linear across the image, so the bilinear crop bends it least.

    Returns (N, 1, h, w) float32 on the CPU, and each sample's run index -> its row.
    """
    if dataset.augment:
        raise ValueError("predict_whole reads whole images: pass a dataset without augment")
    loader = DataLoader(dataset, batch_size=batch_size, shuffle=False, num_workers=0)
    was = model.depth_net.training
    model.depth_net.eval()
    rows: list[Tensor] = []
    with torch.no_grad():
        for batch in loader:
            norm = model.depth_net(as_input(batch["rgb"], device))
            rows.append(norm.float().cpu().contiguous())
    model.depth_net.train(was)
    pred = torch.cat(rows) if rows else torch.zeros((0, 1, 1, 1))
    where = {int(i): r for r, i in enumerate(np.asarray(dataset.indices, np.int64))}
    return pred, where


@dataclass(frozen=True)
class PredictedOnce:
    """The predictions of :func:`predict_whole` and what a batch needs of them."""

    norm: Tensor
    """(N, 1, h, w) the depth net's output for each training image, whole."""
    rows: dict[int, int]
    """A sample's run index -> its row of ``norm``."""
    src_wh: tuple[int, int]
    """(W, H) of the source images."""

    def batch(self, index: Tensor, crop: Tensor, flip: Tensor) -> Tensor:
        """(B, 1, h, w) the batch's crops of its predictions (``index``, ``crop`` and
        ``flip`` as :class:`~datafactory.train.data.RunSamples` items give them)."""
        rows = torch.tensor([self.rows[int(i)] for i in index], dtype=torch.int64)
        return crop_prediction(self.norm[rows], crop, flip.bool(), self.src_wh)
