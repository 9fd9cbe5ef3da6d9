"""The factory with ``[camera.noise]``: off, a shard is today's bytes; on, a shard stores
the noisy observation, its labels are the exact capture's, its card names the model, and
its bytes do not depend on the workers."""

from __future__ import annotations

import json

import numpy as np
import pytest
from tiny_runs import write_manifest

from datafactory.camera import pixel_rays
from datafactory.manifest import load_manifest
from datafactory.pipeline import (
    FinishedRun,
    compute_shard,
    make_plan,
    prepare_scenes,
    relabel_shard,
    renderer_for,
)
from datafactory.progress import QuietProgress
from datafactory.render import sensor as S
from datafactory.run import run_dataset
from datafactory.stages.capture import capture

NOISE_ON = "\n[camera.noise]\ndepth = true\nrgb = true\n"
NOISE_OFF = (
    "\n[camera.noise]\ndepth = false\nrgb = false\nexposure_s = 0.0\ndepth_sigma0_m = 0.01\n"
    "rgb_full_well_e = 20.0\n"
)


def _manifest(folder, extra: str = "", labels: bool = False, name: str = "tiny.toml"):
    path = write_manifest(folder, shards=2, samples=2, name=name)
    text = path.read_text()
    if labels:
        text = text.replace("[labels]\nenabled = false", "[labels]\nenabled = true")
    path.write_text(text + extra)
    return load_manifest(path)


def _shard(man, out, shard_id=0):
    plan = make_plan(man, out, prepare_scenes(man, out))
    return plan, compute_shard(plan, shard_id)[0]


def test_noise_off_is_todays_shard_and_hash(tmp_path):
    base = _manifest(tmp_path)
    off = _manifest(tmp_path, NOISE_OFF, name="off.toml")
    assert not off.camera.noise.on
    assert off.hash() == base.hash()
    plan, a = _shard(base, tmp_path / "a", 1)
    _, b = _shard(off, tmp_path / "b", 1)
    assert set(a) == set(b)
    for k in a:
        assert np.array_equal(a[k], b[k]), k
    # ... and the arrays are the renderer's exact capture (the capture stage of today)
    exact = capture(renderer_for(plan, int(a["scene_id"][0])), plan.intrinsics, a["pose"])
    assert np.array_equal(a["rgb"], exact.rgb) and np.array_equal(a["depth"], exact.depth_m)


def test_a_noisy_shard_stores_the_observation_and_labels_the_exact_capture(tmp_path):
    clean = _manifest(tmp_path, labels=True, name="clean.toml")
    noisy = _manifest(tmp_path, NOISE_ON, labels=True, name="noisy.toml")
    plan, a = _shard(clean, tmp_path / "clean")
    _, b = _shard(noisy, tmp_path / "noisy")
    assert {"goto", "lookat", "unseen_count"} <= set(a)
    for k in a:
        if k in ("rgb", "depth"):
            assert not np.array_equal(a[k], b[k]), k
        else:  # the same poses, and labels from the exact depth
            assert np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"), k
    # the stored depth's noise is the documented model's, on the room's real surfaces
    dz = pixel_rays(plan.intrinsics)[..., 2]
    both = (a["depth"] > 0) & (b["depth"] > 0)
    z = a["depth"].astype(np.float64) * dz
    resid = (b["depth"].astype(np.float64) - a["depth"]) * dz
    ratio = resid[both] / S.depth_sigma_m(z[both], noisy.camera.noise)
    assert both.sum() > 5000
    assert ratio.std() == pytest.approx(1.0, rel=0.1)
    dropped = (a["depth"] > 0) & (b["depth"] == 0)
    assert 0 < dropped.mean() < 0.2  # the room's edges and grazing floor


def test_a_noisy_run_is_the_same_on_two_workers_relabels_the_same_and_says_so(tmp_path):
    man = _manifest(tmp_path, NOISE_ON)
    sums = {}
    for workers in (0, 2):
        out = tmp_path / f"w{workers}"
        run_dataset(man, out, workers=workers, progress_factory=QuietProgress)
        sums[workers] = {
            p.name: {k: v["checksum"] for k, v in json.loads(p.read_text())["arrays"].items()}
            for p in sorted((out / "shards").glob("*.manifest.json"))
        }
        rec = json.loads((out / "shards" / "shard-00000.manifest.json").read_text())
        assert rec["seed"]["spawn_keys"]["sensor"] == [3, 0]
    assert len(sums[0]) == 2 and sums[0] == sums[2]
    card = (tmp_path / "w0" / "README.md").read_text()
    assert "sensor noise (`[camera.noise]`)" in card
    assert "0.0012 m + 0.0019 /m x (z - 0.4 m)^2" in card and "1000.0 electrons" in card

    # `datafactory label` of the noisy captures gives the labels of a labelled noisy run
    run = FinishedRun(tmp_path / "w0")
    labelled = man.model_copy(update={"labels": man.labels.model_copy(update={"enabled": True})})
    plan = make_plan(labelled, tmp_path / "w0", run.plan.scene_files)
    relabel_shard(plan, 0)
    after = FinishedRun(tmp_path / "w0").ds[0]
    direct = compute_shard(plan, 0)[0]
    for k in ("goto", "lookat", "unseen_count", "depth", "rgb"):
        assert np.array_equal(after[k], direct[k][0]), k
    # the audits read the exact depth, not the stored noisy one
    scene_id, depth, pose = run.capture(0)
    exact = run.renderer(scene_id).render_depth(run.intr, pose)
    assert np.array_equal(depth, exact) and not np.array_equal(depth, after["depth"])


def test_a_clean_runs_card_does_not_mention_noise(tmp_path):
    man = _manifest(tmp_path)
    run_dataset(man, tmp_path / "out", workers=0, progress_factory=QuietProgress)
    card = (tmp_path / "out" / "README.md").read_text()
    assert "render backend" in card and "sensor noise" not in card
    rec = json.loads((tmp_path / "out" / "shards" / "shard-00000.manifest.json").read_text())
    assert "sensor" not in rec["seed"]["spawn_keys"]
