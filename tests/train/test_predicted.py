"""``[train] predict_depth_once``: the frozen depth net's whole-image prediction, cut to
each sample's crop and flip, trains the pixel net as the per-crop prediction does."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fakes import make_fake_run  # noqa: E402
from pydantic import ValidationError  # noqa: E402

from datafactory.train.config import TrainSection  # noqa: E402
from datafactory.train.data import RunSamples  # noqa: E402
from datafactory.train.nets import SIZES  # noqa: E402
from datafactory.train.predicted import crop_prediction  # noqa: E402
from datafactory.train.trainer import train  # noqa: E402
from datafactory.train.transforms import CropBox, crop_resize, flip_image  # noqa: E402

SRC_WH = (128, 96)
H = W = 56


def ramp(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return 0.5 + 0.01 * x - 0.02 * y


def whole_map() -> torch.Tensor:
    """A (1, 1, 56, 56) prediction that is linear in source pixels: at map pixel centre
    u the source x is (u + 0.5) W / 56 - 0.5 (the same for y)."""
    u = (np.arange(W) + 0.5) * SRC_WH[0] / W - 0.5
    v = (np.arange(H) + 0.5) * SRC_WH[1] / H - 0.5
    return torch.from_numpy(ramp(u[None, :], v[:, None]).astype(np.float32))[None, None]


def test_a_crop_of_a_linear_prediction_is_the_ramp_at_the_crops_pixels():
    box = (7, 4, 113, 85)  # (x0, y0, w, h) in source pixels, inside the outer map centres
    out = crop_prediction(whole_map(), torch.tensor([box]), torch.tensor([False]), SRC_WH)[
        0, 0
    ].numpy()
    x = box[0] + (np.arange(W) + 0.5) * box[2] / W - 0.5  # crop_resize's map
    y = box[1] + (np.arange(H) + 0.5) * box[3] / H - 0.5
    np.testing.assert_allclose(out, ramp(x[None, :], y[:, None]), atol=1e-5)
    flipped = crop_prediction(whole_map(), torch.tensor([box]), torch.tensor([True]), SRC_WH)
    np.testing.assert_allclose(flipped[0, 0].numpy(), out[:, ::-1], atol=1e-6)


def test_the_whole_image_unflipped_is_the_prediction_itself():
    pred = torch.rand(3, 1, H, W)
    boxes = torch.tensor([[0, 0, *SRC_WH]] * 3)
    out = crop_prediction(pred, boxes, torch.zeros(3, dtype=torch.bool), SRC_WH)
    torch.testing.assert_close(out, pred, atol=1e-5, rtol=0)  # grid coordinates in float32


def test_an_item_carries_the_crop_and_flip_its_images_got(tmp_path: Path):
    run = make_fake_run(tmp_path, scenes=1, per_scene=4)
    ds = RunSamples(run, [0, 1, 2, 3], (16, 16), augment=True, crop_min=0.5, seed=3)
    ds.set_epoch(2)
    for k in range(4):
        item = ds[k]
        a = ds.raw(k)
        box = CropBox(*(int(v) for v in item["crop"]))
        assert 0 < box.w <= a["rgb"].shape[1] and 0 < box.h <= a["rgb"].shape[0]
        mine = crop_resize(a["rgb"], box, (16, 16))
        if bool(item["flip"]):
            mine = flip_image(mine)
        np.testing.assert_array_equal(ds.net_sample(k).rgb, mine)


def test_predict_depth_once_needs_a_frozen_depth_net():
    with pytest.raises(ValidationError, match="predict_depth_once"):
        TrainSection.model_validate({"predict_depth_once": True, "stages": "both"})
    with pytest.raises(ValidationError, match="pixel_input = 'gt'"):
        TrainSection.model_validate({"predict_depth_once": True, "stages": "pixel"})


def test_without_augmentation_the_prediction_made_once_trains_the_same_pixel_net(tmp_path: Path):
    """No crop, no flip: the pixel net sees the prediction the per-batch path computes, so
    the two runs end with the same pixel net (to float rounding of batched convolutions)."""
    run = make_fake_run(tmp_path / "run", scenes=4, per_scene=6)
    base = {"size": "lite-half", "batch_size": 6, "threads": 2, "val_fraction": 0.25}
    dcfg = TrainSection.model_validate({**base, "stages": "depth", "epochs": 1})
    train(run, tmp_path / "d", dcfg)
    kw = {
        **base,
        "stages": "pixel",
        "pixel_input": "predicted",
        "depth_weights": str(tmp_path / "d" / "model.pt"),
        "epochs": 2,
        "crop_min": 1.0,
        "flip": False,
    }
    a = train(run, tmp_path / "a", TrainSection.model_validate(kw))
    b = train(run, tmp_path / "b", TrainSection.model_validate({**kw, "predict_depth_once": True}))
    pa = torch.load(tmp_path / "a" / "model.pt", weights_only=True)["pixel_net"]
    pb = torch.load(tmp_path / "b" / "model.pt", weights_only=True)["pixel_net"]
    for k, v in pa.items():
        torch.testing.assert_close(pb[k], v, atol=1e-4, rtol=1e-3)
    assert abs(a["final"]["rmse_px_pred_depth"] - b["final"]["rmse_px_pred_depth"]) < 0.05
    assert SIZES["lite-half"].pixel_wh == (W, H)
