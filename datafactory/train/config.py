"""``[train]``: how ``datafactory train`` fits GoToNet to a finished run.

Every constant the paper gives is a setting with the paper's value as its default (SGD,
lr 0.0005, momentum 0.9, weight decay 0.0005; 85/15 split; horizontal flips and crops of
at least 90 %). This module imports nothing from datafactory (the manifest imports it),
and nothing heavy: the factory reads manifests without PyTorch.
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

SizeName = Literal["paper", "lite"]
Stages = Literal["depth", "pixel", "both"]
DepthSource = Literal["gt", "predicted"]


class TrainSection(BaseModel):
    """The ``[train]`` section of a manifest (never part of the manifest hash)."""

    # strict: a TOML string or float is never coerced into a count; an int is a float.
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    size: SizeName = "paper"
    """``paper``: 224 x 224 input, VGG16 widths, a DenseNet-161 encoder. ``lite``: the same
    code at 112 x 112 with narrow layers (``datafactory/train/nets.py`` lists both)."""
    stages: Stages = "both"
    """Which networks to train: the RGB-to-depth net, the gradients-to-pixels net, or both."""
    pixel_input: DepthSource = "gt"
    """The depth whose Sobel-Feldman gradients feed the pixel net during training:
    ground truth, or the depth net's prediction (then the depth net must be trained in
    the same run or loaded from ``depth_weights``)."""
    epochs: Annotated[int, Field(ge=1, le=100_000)] = 20
    batch_size: Annotated[int, Field(ge=1, le=4096)] = 16
    lr: Annotated[float, Field(gt=0, le=10)] = 0.0005
    momentum: Annotated[float, Field(ge=0, lt=1)] = 0.9
    weight_decay: Annotated[float, Field(ge=0, le=1)] = 0.0005
    seed: Annotated[int, Field(ge=0, le=2**63 - 1)] = 0
    """Seeds the split, the sample order, the augmentations and the weight init."""
    val_fraction: Annotated[float, Field(gt=0, lt=1)] = 0.15
    """Share of the run's *scenes* held out for validation (no scene in both sets)."""
    samples_per_epoch: Annotated[int, Field(ge=1, le=100_000_000)] | None = None
    """Train on this many (seeded, drawn anew each epoch) training samples per epoch;
    None = all of them. For timing a size on a slow machine."""
    val_samples: Annotated[int, Field(ge=1, le=100_000_000)] | None = None
    """Evaluate on the first this many validation samples; None = all."""
    flip: bool = True
    """Random horizontal flips (probability 1/2); both pixels mirror, x -> W - 1 - x."""
    crop_min: Annotated[float, Field(gt=0, le=1)] = 0.9
    """Random crops keep at least this fraction of each side (1 = no crops); both pixels
    follow the crop and the rescale."""
    depth_min_m: Annotated[float, Field(gt=0, le=1000)] = 0.1
    depth_max_m: Annotated[float, Field(gt=0, le=1000)] = 10.0
    """DenseDepth's range: depth is clipped to [min, max] before 1000 / depth (in cm);
    a ray that hits nothing (depth 0) counts as ``depth_max_m``."""
    ssim_weight: Annotated[float, Field(ge=0, le=1000)] = 1.0
    l1_weight: Annotated[float, Field(ge=0, le=1000)] = 0.1
    depth_weights: str | None = None
    """A local model file (a train OUT's model.pt) whose depth net initialises this run's;
    relative to the manifest that sets it."""
    pixel_weights: str | None = None
    """A local model file whose pixel net initialises this run's (relative likewise)."""
    device: Literal["auto", "cpu", "cuda"] = "auto"
    """``auto``: CUDA when available, else the CPU."""
    threads: Annotated[int, Field(ge=0, le=1024)] = 0
    """torch intra-op threads; 0 = one per core."""
    num_workers: Annotated[int, Field(ge=0, le=256)] = 0
    """DataLoader worker processes (each opens the shards itself)."""

    @model_validator(mode="after")
    def _consistent(self) -> TrainSection:
        if self.depth_min_m >= self.depth_max_m:
            raise ValueError(
                f"depth_min_m = {self.depth_min_m} must be below depth_max_m = {self.depth_max_m}"
            )
        return self
