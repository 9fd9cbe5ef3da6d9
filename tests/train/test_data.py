"""The loader returns what the shards hold; the split keeps every scene on one side."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from fakes import make_fake_run  # noqa: E402

from datafactory import open_dataset  # noqa: E402
from datafactory.errors import ShardError  # noqa: E402
from datafactory.train.data import RunSamples, split_by_scene, split_scenes  # noqa: E402
from datafactory.train.transforms import from_unit  # noqa: E402


@pytest.fixture(scope="module")
def fake_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_fake_run(tmp_path_factory.mktemp("fake-run"), scenes=4, per_scene=5)


def test_split_is_by_scene_deterministic_and_85_15():
    scenes = np.repeat(np.arange(20), 7)
    train, val = split_scenes(scenes, 0.15, seed=3)
    assert len(val) == 3 and len(train) == 17
    assert not set(train) & set(val) and set(train) | set(val) == set(range(20))
    assert split_scenes(scenes, 0.15, seed=3) == (train, val)
    assert split_scenes(scenes, 0.15, seed=4) != (train, val)
    with pytest.raises(ShardError, match="at least 2"):
        split_scenes(np.zeros(9, np.int32), 0.15, 0)


def test_split_by_scene_of_a_run(fake_run):
    tr, va = split_by_scene(fake_run, 0.25, seed=0)
    ds = open_dataset(fake_run)
    sid = ds.array("scene_id")
    assert len(tr) + len(va) == len(ds) and not set(tr) & set(va)
    assert not set(sid[tr]) & set(sid[va]) and len(set(sid[va])) == 1


def test_loader_returns_exactly_what_the_shard_holds(fake_run):
    ds = open_dataset(fake_run)
    idx = np.array([0, 7, 19])
    loader = RunSamples(fake_run, idx, input_wh=(64, 48))  # the camera's size: no resampling
    assert len(loader) == 3
    for k, i in enumerate(idx):
        want = ds[int(i)]
        raw = loader.raw(k)
        for name in ("rgb", "depth", "goto", "lookat", "scene_id"):
            np.testing.assert_array_equal(raw[name], want[name])
            assert raw[name].dtype == want[name].dtype
        item = loader[k]
        assert item["rgb"].shape == (3, 48, 64) and item["rgb"].dtype == torch.float32
        assert item["depth"].shape == (1, 48, 64) and item["depth"].dtype == torch.float32
        np.testing.assert_array_equal(
            (item["rgb"].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8), want["rgb"]
        )
        np.testing.assert_array_equal(item["depth"][0].numpy(), want["depth"])
        px = from_unit(item["target"].numpy().reshape(2, 2), 64, 48)
        np.testing.assert_allclose(px, np.stack([want["goto"], want["lookat"]]), atol=1e-4)
        assert int(item["index"]) == i


def test_augmented_items_are_the_same_in_worker_processes(fake_run):
    """Each worker opens the shards itself; an item's crop and flip depend only on
    (seed, epoch, index), never on the worker or the order."""
    ds = RunSamples(fake_run, np.arange(12), (112, 112), augment=True, seed=5)
    ds.set_epoch(2)
    here = [ds[k] for k in range(12)]
    loader = torch.utils.data.DataLoader(ds, batch_size=4, num_workers=2)
    there = [b for b in loader]
    for k in range(12):
        b, j = there[k // 4], k % 4
        for name in ("rgb", "depth", "target"):
            assert torch.equal(b[name][j], here[k][name])
    ds.set_epoch(3)
    assert any(not torch.equal(ds[k]["target"], here[k]["target"]) for k in range(12))


def test_a_cached_dataset_gives_the_same_items_and_keeps_shards_in_memory(fake_run):
    """``cache``: every item equal to the uncached read, in any order, and the image
    arrays (not the caller's copy) kept per shard."""
    plain = RunSamples(fake_run, np.arange(12), (112, 112), augment=True, seed=5)
    cached = RunSamples(fake_run, np.arange(12), (112, 112), augment=True, seed=5, cache=True)
    for ds in (plain, cached):
        ds.set_epoch(2)
    for k in (7, 0, 11, 3, 7):
        a, b = plain[k], cached[k]
        for name in ("rgb", "depth", "target", "blocked", "candidates"):
            assert torch.equal(a[name], b[name]), (k, name)
    raw = cached.raw(3)
    raw["rgb"][:] = 0  # a caller that writes into an item does not change the cache
    np.testing.assert_array_equal(cached.raw(3)["rgb"], plain.raw(3)["rgb"])
    assert cached._images and not plain._images


def test_a_run_that_is_not_finished_is_one_clear_error(tmp_path):
    with pytest.raises(ShardError, match="no dataset.json"):
        RunSamples(tmp_path, [0], (64, 48))


def test_blocked_is_read_where_stored_and_derived_from_candidate_valid_where_not(tmp_path):
    """The same flag either way: ``blocked`` = no candidate move valid."""
    from datafactory.train.data import blocked_flags

    stored = make_fake_run(tmp_path / "a", scenes=2, per_scene=8)
    derived = make_fake_run(tmp_path / "b", scenes=2, per_scene=8, with_blocked=False)
    assert "blocked" not in open_dataset(derived)[0]
    a, b = blocked_flags(stored), blocked_flags(derived)
    np.testing.assert_array_equal(a, b)
    cv = open_dataset(derived).array("candidate_valid")
    np.testing.assert_array_equal(b, ~cv.any(axis=1))
    assert b.dtype == bool and 0 < b.sum() < b.size  # every 4th fake sample is blocked
    ds = RunSamples(derived, np.arange(16), (64, 48))
    assert [float(ds[k]["blocked"]) for k in range(16)] == b.astype(float).tolist()


def test_the_runs_own_split_wins_and_a_bad_one_is_one_clear_error(tmp_path):
    from datafactory.train.data import read_index, run_split, scene_ids

    run = make_fake_run(
        tmp_path / "r", scenes=4, per_scene=2, split={"train": [0, 1, 3], "validation": [2]}
    )
    sid = scene_ids(run)
    assert run_split(read_index(run), sid, 0.5, 0) == ([0, 1, 3], [2], "dataset.json split")
    tr, va = split_by_scene(run, 0.5, 0)
    assert set(sid[va]) == {2} and set(sid[tr]) == {0, 1, 3}
    bad = {"split": {"train": [0, 1, 2], "validation": [2]}}
    with pytest.raises(ShardError, match="in both"):
        run_split(bad, sid, 0.5, 0)
    plain = run_split({}, sid, 0.25, 0)
    assert plain[:2] == split_scenes(sid, 0.25, 0) and "seeded" in plain[2]
