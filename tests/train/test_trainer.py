"""A tiny training run lowers the loss, writes what it promises, resumes bit-identically;
its model flies as a policy."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fakes import make_fake_run  # noqa: E402

from datafactory.camera import Intrinsics  # noqa: E402
from datafactory.errors import DatafactoryError  # noqa: E402
from datafactory.train.config import TrainSection  # noqa: E402
from datafactory.train.policy import ModelPolicy  # noqa: E402
from datafactory.train.trainer import train  # noqa: E402
from datafactory.train.transforms import CropBox, crop_resize  # noqa: E402

TINY = {
    "size": "lite",
    "batch_size": 6,
    "threads": 2,
    "val_fraction": 0.25,
    "device": "cpu",
}


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_fake_run(tmp_path_factory.mktemp("fake-run"), scenes=4, per_scene=6)


def cfg(**kw: object) -> TrainSection:
    return TrainSection.model_validate({**TINY, **kw})


@pytest.fixture(scope="module")
def trained(fake_run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("train") / "out"
    metrics = train(fake_run, out, cfg(epochs=4, crop_min=1.0, flip=False))
    return out, metrics


def test_a_tiny_training_run_lowers_both_losses(trained):
    out, m = trained
    h = m["history"]
    assert len(h) == 4 and m["epochs_done"] == 4
    # the paper's SGD (lr 0.0005, momentum 0.9, weight decay 0.0005), 4 epochs of 18
    assert h[-1]["train_pixel_loss"] < 0.7 * h[0]["train_pixel_loss"]
    # the depth net learns slowly at this rate (0.5-2.5 % in 4 epochs, by seed), but
    # steadily: its loss falls every epoch, on every seed tried (0, 1, 2)
    depth = [r["train_depth_loss"] for r in h]
    assert all(b < a for a, b in zip(depth, depth[1:], strict=False)), depth


def test_the_run_writes_metrics_checkpoints_model_and_qa(trained, fake_run):
    out, m = trained
    disk = json.loads((out / "metrics.json").read_text())
    assert disk["final"] == m["final"]
    for key in ("goto_rmse_px_gt_depth", "lookat_rmse_px_gt_depth", "rmse_px_pred_depth"):
        assert np.isfinite(disk["final"][key]) and disk["final"][key] >= 0
    assert 0 <= disk["final"]["depth_abs_rel"] and 0 <= disk["final"]["depth_delta1"] <= 1
    info = json.loads((out / "train.json").read_text())
    assert len(info["val_scenes"]) == 1 and info["val_samples"] == 6
    assert not set(info["val_scenes"]) & set(info["train_scenes"])
    assert (out / "checkpoints" / "last.pt").is_file() and (out / "model.pt").is_file()
    png = (out / "qa" / "loss_curves.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    page = (out / "qa" / "index.html").read_text()
    assert "loss curves" in page
    assert info["labels"]["count"] == "pixels" and "N counting unseen pixels" in page
    assert not list(out.rglob(".*.tmp*"))  # atomic writes leave no temporaries


def test_an_out_with_a_run_needs_resume(trained, fake_run):
    out, _ = trained
    with pytest.raises(DatafactoryError, match="--resume"):
        train(fake_run, out, cfg(epochs=5, crop_min=1.0, flip=False))
    with pytest.raises(DatafactoryError, match="lr"):
        train(fake_run, out, cfg(epochs=5, lr=0.02, crop_min=1.0, flip=False), resume=True)


def test_resume_continues_bit_identically(fake_run, tmp_path):
    """Two epochs straight, or one then a resume for the second: the same weights, the
    same optimiser momentum, the same losses (augmentations and both stages on). The
    resumed half reads the shards through the memory cache (a resume may switch it)."""
    c = cfg(epochs=2, samples_per_epoch=6, val_samples=2)
    train(fake_run, tmp_path / "straight", c)
    train(fake_run, tmp_path / "split", cfg(epochs=1, samples_per_epoch=6, val_samples=2))
    cached = cfg(epochs=2, samples_per_epoch=6, val_samples=2, cache_in_memory=True)
    train(fake_run, tmp_path / "split", cached, resume=True)
    a = torch.load(tmp_path / "straight" / "checkpoints" / "last.pt", weights_only=True)
    b = torch.load(tmp_path / "split" / "checkpoints" / "last.pt", weights_only=True)
    assert a["epoch"] == b["epoch"] == 2
    for k, v in a["model"].items():
        assert torch.equal(v, b["model"][k]), k
    assert set(a["optimisers"]) == {"depth", "pixel"}
    for opt in ("depth", "pixel"):
        for pid, st in a["optimisers"][opt]["state"].items():
            want = b["optimisers"][opt]["state"][pid]["momentum_buffer"]
            assert torch.equal(st["momentum_buffer"], want)
    drop = ("train_s", "val_s")
    strip = [{k: v for k, v in h.items() if k not in drop} for h in a["history"]]
    assert strip == [{k: v for k, v in h.items() if k not in drop} for h in b["history"]]


@dataclass(frozen=True)
class Obs:
    rgb: np.ndarray
    depth_m: np.ndarray
    pose: np.ndarray
    intr: Intrinsics
    step: int = 0


@pytest.mark.parametrize("depth", ["predicted", "gt"])
def test_the_model_acts_as_a_policy_in_the_observations_frame(trained, fake_run, depth):
    out, _ = trained
    pol = ModelPolicy(out / "model.pt", depth=depth)
    from datafactory import open_dataset

    s = open_dataset(fake_run)[0]
    for w, h in ((64, 48), (128, 96)):  # the training camera, and a camera twice as big
        rgb = np.repeat(np.repeat(s["rgb"], w // 64, 0), w // 64, 1)
        dep = np.repeat(np.repeat(s["depth"], w // 64, 0), w // 64, 1)
        obs = Obs(rgb, dep, np.eye(4), Intrinsics.from_fov(w, h, 90.0))
        goto, lookat = pol.act(obs)
        assert isinstance(pol.blocked(obs), bool) and pol.has_blocked_head
        seen = pol.depth_m(obs)  # what the pilot tests its move on, in obs's own pixels
        assert seen.shape == (h, w) and seen.dtype == np.float32
        if depth == "gt":
            np.testing.assert_array_equal(seen, dep)
        else:  # the depth net's prediction, within its clipping range
            assert (seen >= 0.1 - 1e-5).all() and (seen <= 10.0 + 1e-4).all()
            small_rgb = crop_resize(rgb, CropBox.whole(w, h), (112, 112))
            x = torch.from_numpy(small_rgb).permute(2, 0, 1).float().div(255.0)[None]
            with torch.no_grad():
                half = pol.model.predict_depth_m(x)[0, 0].numpy()  # 56 x 56
            assert np.isclose(seen.mean(), half.mean(), rtol=0.05)
        assert 0.0 <= pol.blocked_probability(obs) <= 1.0
        for p in (goto, lookat):
            assert p.shape == (2,) and p.dtype == np.float32 and np.isfinite(p).all()
        if w == 64:
            small = goto
    # the same picture at twice the size: the same spot, (x + 0.5) 2 - 0.5 (to a pixel:
    # the 112 x 112 input is resampled from a different source size)
    assert np.abs(goto - ((small + 0.5) * 2 - 0.5)).max() < 6.0  # a frame mix-up: ~30 px
    assert ModelPolicy(out, depth=depth).act(  # an OUT folder means its model.pt
        Obs(s["rgb"], s["depth"], np.eye(4), Intrinsics.from_fov(64, 48, 90.0))
    )[0].shape == (2,)


def test_a_depth_only_model_cannot_fly(fake_run, tmp_path):
    train(
        fake_run, tmp_path / "d", cfg(epochs=1, stages="depth", samples_per_epoch=6, val_samples=2)
    )
    m = json.loads((tmp_path / "d" / "metrics.json").read_text())
    assert "rmse_px_gt_depth" not in m["final"] and m["final"]["depth_abs_rel"] is not None
    with pytest.raises(DatafactoryError, match="no trained pixel net"):
        ModelPolicy(tmp_path / "d" / "model.pt")


def test_fine_tune_the_pixel_net_on_predicted_depth_from_local_weights(trained, fake_run, tmp_path):
    out, _ = trained
    with pytest.raises(DatafactoryError, match="depth_weights"):
        train(fake_run, tmp_path / "x", cfg(stages="pixel", pixel_input="predicted"))
    ckpt = str(out / "checkpoints" / "last.pt")  # a checkpoint serves as well as a model.pt
    c = cfg(
        epochs=1,
        stages="pixel",
        pixel_input="predicted",
        depth_weights=str(out / "model.pt"),
        pixel_weights=ckpt,
        samples_per_epoch=6,
        val_samples=2,
    )
    m = train(fake_run, tmp_path / "ft", c)
    assert "rmse_px_pred_depth" in m["final"]
    src = torch.load(out / "model.pt", weights_only=True)
    ft = torch.load(tmp_path / "ft" / "model.pt", weights_only=True)
    for k, v in src["depth_net"].items():  # the loaded depth net is not trained further
        assert torch.equal(v, ft["depth_net"][k]), k
    assert ModelPolicy(tmp_path / "ft" / "model.pt").depth == "predicted"
    with pytest.raises(DatafactoryError, match="size"):
        train(fake_run, tmp_path / "y", c.model_copy(update={"size": "paper"}))


def test_lite_half_trains_its_pixel_net_on_lites_depth_net_and_refuses_lites_pixel_net(
    trained, fake_run, tmp_path
):
    """``lite`` and ``lite-half`` share a depth net: a ``lite`` model's depth net serves a
    ``lite-half`` pixel stage unchanged, while a ``lite`` pixel net (other shapes) is
    refused in one line that names the sizes that fit."""
    out, _ = trained
    c = cfg(
        size="lite-half",
        epochs=1,
        stages="pixel",
        pixel_input="predicted",
        depth_weights=str(out / "model.pt"),
        samples_per_epoch=6,
        val_samples=2,
    )
    m = train(fake_run, tmp_path / "h", c)
    assert math.isfinite(m["final"]["rmse_px_pred_depth"])
    src = torch.load(out / "model.pt", weights_only=True)
    half = torch.load(tmp_path / "h" / "model.pt", weights_only=True)
    assert half["size"] == "lite-half"
    for k, v in src["depth_net"].items():
        assert torch.equal(v, half["depth_net"][k]), k
    assert ModelPolicy(tmp_path / "h" / "model.pt").depth == "predicted"
    bad = c.model_copy(update={"pixel_weights": str(out / "model.pt")})
    with pytest.raises(
        DatafactoryError,
        match="need a pixel_net of size 'lite-half' or 'efficientnet-lite0' or 'efficientnet-lite0-112'$",
    ):
        train(fake_run, tmp_path / "z", bad)


def test_metrics_report_the_blocked_heads_precision_and_recall(trained, fake_run):
    """Precision and recall against the held-out scenes' blocked flags (every 4th fake
    sample is a wall with no opening and no valid candidate), recomputed here from the
    model's own calls."""
    from datafactory.train.data import RunSamples

    out, m = trained
    f = m["final"]
    info = m["info"]
    pol = ModelPolicy(out / "model.pt", depth="gt")
    val = RunSamples(
        fake_run, np.flatnonzero(np.isin(scene_of(fake_run), info["val_scenes"])), (64, 48)
    )
    calls, truth = [], []
    for k in range(len(val)):
        raw = val.raw(k)
        calls.append(
            pol.blocked(Obs(raw["rgb"], raw["depth"], np.eye(4), Intrinsics.from_fov(64, 48, 90.0)))
        )
        truth.append(bool(raw["blocked"]))
    calls_a, truth_a = np.array(calls), np.array(truth)
    assert truth_a.any() and f["blocked_rate"] == pytest.approx(truth_a.mean())
    tp = int((calls_a & truth_a).sum())
    want_recall = tp / truth_a.sum()
    assert f["blocked_recall_gt_depth"] == pytest.approx(want_recall)
    if calls_a.any():
        assert f["blocked_precision_gt_depth"] == pytest.approx(tp / calls_a.sum())
    else:
        assert f["blocked_precision_gt_depth"] is None
    assert "blocked_recall_pred_depth" in f


def scene_of(run: Path) -> np.ndarray:
    from datafactory.train.data import scene_ids

    return scene_ids(run)


def test_the_blocked_head_learns_the_flag(tmp_path):
    """A wall with no opening has no depth edge: from ground-truth gradients the blocked
    head separates it within a few epochs: the training loss (from log 2, p = 1/2) falls
    well below the entropy of the base rate (what a head that learnt only the rate of
    blocked samples, 1 in 4, would reach)."""
    run = make_fake_run(tmp_path / "run", scenes=3, per_scene=8)
    c = cfg(epochs=8, stages="pixel", lr=0.01, crop_min=1.0, flip=False, val_fraction=0.34)
    h = train(run, tmp_path / "b", c)["history"]
    rate = 0.25
    base = -(rate * np.log(rate) + (1 - rate) * np.log(1 - rate))
    assert h[-1]["train_blocked_loss"] < 0.7 * base, [r["train_blocked_loss"] for r in h]


def test_end_to_end_starts_from_the_two_stage_weights_and_trains_both_nets(
    trained, fake_run, tmp_path
):
    out, _ = trained
    with pytest.raises(DatafactoryError, match="end-to-end"):
        train(fake_run, tmp_path / "x", cfg(stages="end-to-end"))
    src = torch.load(out / "model.pt", weights_only=True)
    c = cfg(
        epochs=1,
        stages="end-to-end",
        depth_weights=str(out / "model.pt"),
        pixel_weights=str(out / "model.pt"),
        samples_per_epoch=6,
        val_samples=2,
    )
    m = train(fake_run, tmp_path / "e2e", c)
    assert m["info"]["weights_loaded"] == {
        "depth_net": "datafactory model",
        "pixel_net": "datafactory model",
    }
    h = m["history"][0]
    assert h["train_depth_loss"] is not None and h["train_pixel_loss"] is not None
    e2e = torch.load(tmp_path / "e2e" / "model.pt", weights_only=True)
    ck = torch.load(tmp_path / "e2e" / "checkpoints" / "last.pt", weights_only=True)
    assert set(ck["optimisers"]) == {"all"}  # one optimiser over both nets
    for net in ("depth_net", "pixel_net"):  # both moved from where they started
        assert any(
            not torch.equal(v, e2e[net][k]) for k, v in src[net].items() if v.is_floating_point()
        ), net
    assert "rmse_px_pred_depth" in m["final"]


def test_the_pixel_loss_reaches_the_depth_net_only_end_to_end():
    """Two-stage, the pixel loss leaves the depth net's gradients at zero (detached input);
    end-to-end it reaches them through the gradient maps."""
    from datafactory.train.nets import SIZES, GoToNet, norm_to_depth

    torch.manual_seed(0)
    model = GoToNet(SIZES["lite"])
    with torch.no_grad():  # a head that reads its features (it starts at zero), and a
        # depth inside [0.1, 10] m (outside, norm_to_depth's clamp passes no gradient)
        model.pixel_net.head.weight.normal_(0, 0.01)
        model.depth_net.conv3.bias.fill_(10.0)
    rgb = torch.rand(2, 3, 112, 112)
    target = torch.zeros(2, 4)
    for detach, want_grad in ((True, False), (False, True)):
        model.zero_grad(set_to_none=True)
        norm = model.depth_net(rgb)
        d = norm_to_depth(norm.detach() if detach else norm, 0.1, 10.0)
        torch.nn.functional.mse_loss(model.pixels_from_depth(d).pixels, target).backward()
        g = model.depth_net.conv3.weight.grad
        assert (g is not None and float(g.abs().sum()) > 0) == want_grad


def test_a_split_in_dataset_json_is_used_and_a_subset_draws_from_its_train_scenes(tmp_path):
    run = make_fake_run(
        tmp_path / "run", scenes=4, per_scene=4, split={"train": [0, 2, 3], "validation": [1]}
    )
    m = train(run, tmp_path / "o", cfg(epochs=1, train_samples=5, samples_per_epoch=4))
    info = m["info"]
    assert info["split"] == "dataset.json split"
    assert (info["train_scenes"], info["val_scenes"]) == ([0, 2, 3], [1])
    assert info["train_samples"] == 5 and info["val_samples"] == 4


def test_an_epoch_is_samples_per_epoch_long_whatever_the_pools_size():
    from datafactory.train.fit import epoch_order

    short = epoch_order(5, 0, 1, 12)
    assert short.size == 12 and set(short[:5].tolist()) == set(range(5))  # whole passes first
    assert np.array_equal(epoch_order(5, 0, 1, 12), short)
    assert np.array_equal(epoch_order(10, 0, 1, 4), epoch_order(10, 0, 1, None)[:4])


def test_the_size_curve_trains_each_size_on_the_same_budget(fake_run, tmp_path):
    from datafactory.train.curve import size_curve

    c = cfg(epochs=1, samples_per_epoch=8, val_samples=2, crop_min=1.0, flip=False)
    curve = size_curve(fake_run, tmp_path / "curve", c, [4, 12])
    pts = curve["points"]
    assert [p["train_samples"] for p in pts] == [4, 12]
    assert [p["samples_seen"] for p in pts] == [8, 8]  # the budget, whatever the pool
    assert all(np.isfinite(p["rmse_px_pred_depth"]) for p in pts)
    disk = json.loads((tmp_path / "curve" / "curve.json").read_text())
    assert disk["points"] == pts
    assert (tmp_path / "curve" / "qa" / "size_curve.png").read_bytes()[:4] == b"\x89PNG"
    assert "against the dataset" in (tmp_path / "curve" / "qa" / "index.html").read_text()


def test_the_optimizer_setting_picks_the_papers_sgd_or_densedepths_adam():
    from datafactory.train.fit import make_optimiser

    w = torch.nn.Parameter(torch.zeros(3))
    sgd = make_optimiser([w], cfg())
    assert type(sgd) is torch.optim.SGD and sgd.defaults["momentum"] == 0.9
    adam = make_optimiser([w], cfg(optimizer="adam", lr=1e-4))
    assert type(adam) is torch.optim.Adam and adam.defaults["lr"] == 1e-4
    # one Adam step moves every coordinate by about lr, whatever its gradient's size
    w.grad = torch.tensor([1e-3, 1.0, -50.0])
    adam.step()
    assert torch.allclose(w.detach().abs(), torch.full((3,), 1e-4), rtol=1e-3)


def test_the_cosine_schedule_runs_from_lr_to_lr_final_and_constant_stays_put():
    from datafactory.train.fit import lr_at

    const = cfg(lr=0.01)
    assert [lr_at(const, s, 10) for s in (0, 5, 9)] == [0.01, 0.01, 0.01]
    cos = cfg(lr=0.01, lr_schedule="cosine", lr_final=0.1)
    rates = [lr_at(cos, s, 11) for s in range(11)]
    assert rates[0] == pytest.approx(0.01) and rates[-1] == pytest.approx(0.001)
    assert rates[5] == pytest.approx(0.0055)  # half-way: the mean of the two ends
    assert all(a > b for a, b in zip(rates, rates[1:], strict=False))


def test_a_cosine_run_ends_its_last_epoch_at_lr_final(fake_run, tmp_path):
    from datafactory.train.trainer import train

    c = cfg(
        epochs=2,
        samples_per_epoch=8,
        val_samples=2,
        lr=0.01,
        lr_schedule="cosine",
        lr_final=0.25,
        stages="depth",
    )
    train(fake_run, tmp_path / "m", c)
    ck = torch.load(
        tmp_path / "m" / "checkpoints" / "last.pt", map_location="cpu", weights_only=True
    )
    assert ck["optimisers"]["depth"]["param_groups"][0]["lr"] == pytest.approx(0.0025)


def test_a_checkpoint_from_before_a_setting_existed_still_resumes(trained, fake_run):
    from datafactory.train.checkpoint import check_resume

    out, _ = trained
    ck = torch.load(out / "checkpoints" / "last.pt", map_location="cpu", weights_only=True)
    old = dict(ck["train"])
    old.pop("optimizer")  # written before [train] optimizer: it was SGD then
    same = cfg(epochs=4, crop_min=1.0, flip=False)
    check_resume({**ck, "train": old}, same, ck["dataset_hash"], out)
    with pytest.raises(DatafactoryError, match="optimizer"):
        adam = cfg(epochs=4, crop_min=1.0, flip=False, optimizer="adam")
        check_resume({**ck, "train": old}, adam, ck["dataset_hash"], out)


def test_the_curve_command_takes_its_budget_in_epochs(fake_run, tmp_path, capsys):
    from datafactory.train.curve import main

    conf = tmp_path / "curve.toml"
    conf.write_text(
        '[train]\nsize = "lite"\nbatch_size = 6\nthreads = 2\nval_fraction = 0.25\n'
        'device = "cpu"\nepochs = 5\nsamples_per_epoch = 6\nval_samples = 2\n'
        "crop_min = 1.0\nflip = false\n"
    )
    out = tmp_path / "c"
    main([str(fake_run), "--config", str(conf), "--epochs", "1", "--sizes", "6", "--out", str(out)])
    curve = json.loads((out / "curve.json").read_text())
    assert curve["train"]["epochs"] == 1 and curve["points"][0]["samples_seen"] == 6
    assert "6 samples: RMSE" in capsys.readouterr().out


def test_the_candidate_loss_is_the_cross_entropy_against_the_label_weights_by_hand():
    from datafactory.train.fit import candidate_loss

    logits = torch.zeros(3, 9)  # uniform: every candidate 1/9
    logits[1, 4] = math.log(8.0)  # candidate 4 at 8/16 = 1/2, the other eight at 1/16
    w = torch.zeros(3, 9)
    w[0, 2] = 1.0
    w[1, 4], w[1, 0] = 0.5, 0.5
    # row 2 does not expose (all zeros): left out of the mean
    expected = (math.log(9.0) + 0.5 * math.log(2.0) + 0.5 * math.log(16.0)) / 2
    assert float(candidate_loss(logits, w)) == pytest.approx(expected, rel=1e-6)
    assert float(candidate_loss(logits, torch.zeros(3, 9))) == 0.0


def test_the_candidate_target_is_the_labels_weights_and_mirrors_with_the_image(fake_run):
    from datafactory import open_dataset
    from datafactory.train.data import MIRROR, RunSamples

    counts = open_dataset(fake_run).array("unseen_count").astype(np.float64)
    plain = RunSamples(fake_run, np.arange(12), (64, 48), augment=False)
    flipped = RunSamples(fake_run, np.arange(12), (64, 48), True, crop_min=1.0, flip=True)
    flips = 0
    for k in range(12):
        t = plain.candidate_target(k)
        if plain.raw_blocked(k):  # no valid move: non-exposing, no candidate to learn
            assert t.sum() == 0
            continue
        np.testing.assert_allclose(t, counts[k] ** 2 / (counts[k] ** 2).sum(), rtol=1e-6)
        mirrored = not np.array_equal(flipped.net_sample(k).depth_m, plain.net_sample(k).depth_m)
        np.testing.assert_array_equal(flipped.candidate_target(k), t[MIRROR] if mirrored else t)
        flips += mirrored
    assert 0 < flips < 9  # some drawn flipped, some not


def test_a_run_with_the_candidate_head_reports_it_and_flies_its_best_move(
    fake_run, trained, tmp_path
):
    import types

    c = cfg(epochs=2, val_samples=6, crop_min=1.0, flip=False, candidate_weight=1.0, lr=0.01)
    metrics = train(fake_run, tmp_path / "cand", c)
    last = metrics["history"][-1]
    assert 0.0 <= last["val_candidate_top1_gt_depth"] <= 1.0
    assert last["val_candidate_goto_rmse_px_gt_depth"] > 0
    pol = ModelPolicy(tmp_path / "cand" / "model.pt")
    assert pol.has_candidate_head
    intr = Intrinsics.from_fov(64, 48, 90.0)
    obs = types.SimpleNamespace(
        rgb=np.zeros((48, 64, 3), np.uint8), depth_m=np.ones((48, 64), np.float32), intr=intr
    )
    grid = [(x, y) for y in (7.5, 23.5, 39.5) for x in (10.1667, 31.5, 52.8333)]
    assert min(np.abs(pol.best_candidate(obs) - np.array(g)).max() for g in grid) < 1e-3
    # a model trained without the head (candidate_weight = 0, the paper's) says so
    out, _ = trained
    assert not ModelPolicy(out / "model.pt").has_candidate_head
    with pytest.raises(DatafactoryError, match="candidate head"):
        ModelPolicy(out / "model.pt").best_candidate(obs)


def test_training_flushes_denormal_floats_to_zero():
    """Under weight decay a dead channel's weights sink into the denormal range, where the
    CPU's arithmetic is many times slower; the trainer (and a flying model) flush them."""
    from datafactory.train.build import set_threads

    torch.set_flush_denormal(False)
    tiny = torch.tensor([1e-39], dtype=torch.float32)
    assert (tiny * 1.0).item() != 0.0  # a denormal, computed as one
    set_threads(cfg())
    assert (tiny * 1.0).item() == 0.0
