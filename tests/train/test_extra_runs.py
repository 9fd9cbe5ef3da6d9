"""``[train] extra_runs``: other runs' samples join the training set (DAgger's aggregated
data), never the validation set, each keeping its own predictions and labels."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

torch = pytest.importorskip("torch")

from fakes import make_fake_run  # noqa: E402

from datafactory.errors import ShardError  # noqa: E402
from datafactory.train.config import TrainSection  # noqa: E402
from datafactory.train.data import JoinedSamples, RunSamples  # noqa: E402
from datafactory.train.nets import SIZES  # noqa: E402
from datafactory.train.settings import train_config  # noqa: E402
from datafactory.train.trainer import train  # noqa: E402

BASE = {"size": "lite-half", "batch_size": 6, "threads": 2, "val_fraction": 0.25}


def test_joined_items_are_their_parts_items_with_unique_indices(tmp_path: Path):
    a = make_fake_run(tmp_path / "a", scenes=2, per_scene=3)
    b = make_fake_run(tmp_path / "b", scenes=1, per_scene=4, seed=5)
    wh = SIZES["lite-half"].input_wh
    pa, pb = RunSamples(a, [1, 4], wh), RunSamples(b, [0, 2, 3], wh)
    j = JoinedSamples([pa, pb])
    assert len(j) == 5 and j.indices.tolist() == [1, 4, 6, 8, 9]  # b's after a's 6
    for k, (part, kk) in enumerate([(pa, 0), (pa, 1), (pb, 0), (pb, 1), (pb, 2)]):
        got, want = j[k], part[kk]
        torch.testing.assert_close(got["rgb"], want["rgb"])
        torch.testing.assert_close(got["target"], want["target"])
        assert int(got["index"]) == int(j.indices[k])
    j.augment = True
    assert pa.augment and pb.augment


def test_extra_runs_train_the_pixel_net_on_their_own_predictions(tmp_path: Path):
    """No crop, no flip: with the extra run's predictions made once (rows keyed by the
    joined indices) the pixel net ends as with the prediction made per batch; a mix-up of
    rows between the runs would part them."""
    run = make_fake_run(tmp_path / "run", scenes=4, per_scene=6)
    extra = make_fake_run(tmp_path / "extra", scenes=2, per_scene=5, seed=9)
    train(
        run, tmp_path / "d", TrainSection.model_validate({**BASE, "stages": "depth", "epochs": 1})
    )
    kw = {
        **BASE,
        "stages": "pixel",
        "pixel_input": "predicted",
        "depth_weights": str(tmp_path / "d" / "model.pt"),
        "extra_runs": [str(extra)],
        "epochs": 2,
        "crop_min": 1.0,
        "flip": False,
    }
    a = train(run, tmp_path / "a", TrainSection.model_validate(kw))
    train(run, tmp_path / "b", TrainSection.model_validate({**kw, "predict_depth_once": True}))
    pa = torch.load(tmp_path / "a" / "model.pt", weights_only=True)["pixel_net"]
    pb = torch.load(tmp_path / "b" / "model.pt", weights_only=True)["pixel_net"]
    for k, v in pa.items():
        torch.testing.assert_close(pb[k], v, atol=1e-4, rtol=1e-3)
    info = json.loads((tmp_path / "a" / "train.json").read_text())
    assert info["train_samples"] == 18 and info["val_samples"] == 6  # the run's own split
    assert [r["samples"] for r in info["extra_runs"]] == [10]
    assert info["extra_runs"][0]["blocked_rate"] == pytest.approx(0.2)  # fakes: every 4th
    assert a["history"][0]["train_samples"] == 28  # 18 + 10
    alone = train(run, tmp_path / "c", TrainSection.model_validate({**kw, "extra_runs": []}))
    assert alone["history"][0]["train_samples"] == 18
    assert alone["final"]["rmse_px_pred_depth"] != a["final"]["rmse_px_pred_depth"]


def test_an_extra_run_of_another_camera_gets_one_line(tmp_path: Path):
    run = make_fake_run(tmp_path / "run", scenes=4, per_scene=2)
    other = make_fake_run(tmp_path / "other", scenes=1, per_scene=2, wh=(96, 72))
    c = TrainSection.model_validate({**BASE, "epochs": 1, "extra_runs": [str(other)]})
    with pytest.raises(ShardError, match=r"has a 96 x 72 camera, the run trained on 64 x 48"):
        train(run, tmp_path / "out", c)


def test_extra_runs_are_relative_to_the_config(tmp_path: Path):
    cfg = tmp_path / "cfgs" / "t.toml"
    cfg.parent.mkdir()
    cfg.write_text('[train]\nextra_runs = ["../dagger", "/abs/run"]\n')
    got = train_config(tmp_path, cfg)
    assert got.extra_runs == [str((tmp_path / "dagger").resolve()), "/abs/run"]


def test_an_extra_run_of_other_labels_gets_one_line(tmp_path: Path):
    """Pixel-counted labels joined to voxel-counted ones would teach two answers for one
    image: refused, naming the setting; a setting that only tunes paint is not."""
    run = make_fake_run(tmp_path / "run", scenes=4, per_scene=2, labels={"count": "voxels"})
    other = make_fake_run(tmp_path / "other", scenes=1, per_scene=2)
    c = TrainSection.model_validate({**BASE, "epochs": 1, "extra_runs": [str(other)]})
    with pytest.raises(
        ShardError, match=r"other labels: \[labels\] count = 'pixels' \(the run's 'voxels'\)"
    ):
        train(run, tmp_path / "out", c)
    same = make_fake_run(
        tmp_path / "same",
        scenes=1,
        per_scene=2,
        labels={"count": "voxels", "delta_e_threshold": 40.0},
    )
    ok = TrainSection.model_validate({**BASE, "epochs": 1, "extra_runs": [str(same)]})
    assert train(run, tmp_path / "ok", ok)["history"][0]["train_samples"] > 0


def test_label_meaning_reads_a_run_made_before_a_setting_at_its_default():
    from datafactory.manifest import LabelsSection

    old = LabelsSection.meaning_of({"method": "geometric"})
    assert old["count"] == "pixels" and "count_voxel_m" not in old
    assert old["method"] == "geometric" and old["move_rule"] == "depth"
    assert list(old) == [k for k in LabelsSection.MEANING if k != "count_voxel_m"]
    vox = LabelsSection.meaning_of({"count": "voxels"})
    assert vox["count_voxel_m"] == 0.2
