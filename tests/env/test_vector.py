"""``ExplorationVectorEnv``: the batched captures equal the single renderer's and voxel
map's bit for bit, and N flights stepped together are N single envs stepped apart."""

from __future__ import annotations

import copy
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from tiny_flights import TINY, tiny

from datafactory.env import ENV_ID, ExplorationEnv
from datafactory.env.batch import integrate_many, render_many
from datafactory.env.vector import ExplorationVectorEnv
from datafactory.flights.fly import FlightSim
from datafactory.manifest import parse_manifest
from datafactory.pipeline import make_plan, prepare_scenes


def _plan(backend: str, folder: Path):
    man = parse_manifest({**tiny(), "render": {"backend": backend}})
    return make_plan(man, folder, prepare_scenes(man, folder))


@pytest.mark.parametrize("threads", [1, 0])
@pytest.mark.parametrize("backend", ["raster", "raycast"])
def test_render_many_is_each_views_render(tmp_path, backend, threads):
    plan = _plan(backend, tmp_path)
    sims = [FlightSim(plan, "3d", i) for i in range(5)]  # five starts, their own rotations
    renderer, intr = sims[0].renderer, sims[0].intr
    poses = [s.pose for s in sims]
    assert len({p.R.tobytes() for p in poses}) == 5
    for got, pose in zip(render_many(renderer, intr, poses, threads), poses, strict=True):
        want = renderer.render(intr, pose)
        assert np.array_equal(got.rgb, want.rgb)
        assert np.array_equal(got.depth_m, want.depth_m)
        assert (got.depth_m > 0).any()
    for s in sims:
        s.close()


@pytest.mark.parametrize("threads", [1, 0])
def test_integrate_many_is_each_maps_integrate(tmp_path, threads):
    plan = _plan("raster", tmp_path)
    sims = [FlightSim(plan, "3d", i) for i in range(4)]
    renderer, intr = sims[0].renderer, sims[0].intr
    poses = [s.pose for s in sims]
    depths = [renderer.render(intr, p).depth_m for p in poses]
    maps = [s.vmap for s in sims]
    alone = [copy.deepcopy(m) for m in maps]
    maps[1].integrate(depths[0], intr, poses[0])  # a map that has seen something already
    alone[1].integrate(depths[0], intr, poses[0])
    got = integrate_many(maps, depths, intr, poses, threads)
    want = [m.integrate(d, intr, p) for m, d, p in zip(alone, depths, poses, strict=True)]
    np.testing.assert_array_equal(got, np.array(want))
    assert got[:, 1].min() > 0
    for m, a in zip(maps, alone, strict=True):
        assert np.array_equal(m.seen, a.seen)
    for s in sims:
        s.close()


def _same(a, b, where: str) -> None:
    if isinstance(a, tuple):
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{k}]")
    elif isinstance(a, dict):
        assert set(a) == set(b), where
        for k in a:
            _same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, np.ndarray) and a.dtype == object:
        assert len(a) == len(b), where
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{k}]")
    else:
        x, y = np.asarray(a), np.asarray(b)
        nan = x.dtype.kind == "f" and y.dtype.kind == "f"  # a metric of no steps is None: NaN
        assert np.array_equal(x, y, equal_nan=nan), where


CASES = {
    "kinematic": ({"dynamics": "kinematic"}, {}, "next_step", 3, 14),
    "kinematic-same-step-noise-state": (
        {"dynamics": "kinematic"},
        {"noise": {"depth": True, "rgb": True}, "state": True},
        "same_step",
        3,
        10,
    ),
    "two-scenes": ({"dynamics": "kinematic", "scenes": 2}, {}, "next_step", 4, 8),
    "pybullet": ({"dynamics": "pybullet"}, {"state": True}, "next_step", 2, 6),
}


@pytest.mark.parametrize("case", list(CASES))
def test_the_vector_env_is_n_single_envs(tmp_path, case):
    flights, kwargs, autoreset, n, steps = CASES[case]
    flights = dict(flights)
    scenes = flights.pop("scenes", 1)
    man = {**tiny(max_steps=5, **flights)}
    man["scenes"] = {**TINY["scenes"], "count": scenes}
    vec = gymnasium.make_vec(
        ENV_ID,
        num_envs=n,
        vectorization_mode="vector_entry_point",
        manifest=man,
        out=tmp_path,
        autoreset_mode=autoreset,
        **kwargs,
    )
    assert isinstance(vec.unwrapped, ExplorationVectorEnv)
    sync = gymnasium.vector.SyncVectorEnv(
        [lambda: ExplorationEnv(man, out=tmp_path, **kwargs)] * n,
        autoreset_mode=gymnasium.vector.AutoresetMode[autoreset.upper()],
    )
    try:
        got, want = vec.reset(seed=7), sync.reset(seed=7)
        _same(got, want, "reset")
        scene_ids = set(got[1]["scene_id"])
        vec.action_space.seed(3)
        ends = 0
        for k in range(steps):
            action = vec.action_space.sample()
            got, want = vec.step(action), sync.step(action)
            _same(got, want, f"step {k}")
            ends += int(np.sum(got[2] | got[3]))
            if "scene_id" in got[4]:
                scene_ids |= set(got[4]["scene_id"][got[4]["_scene_id"]])
        assert ends >= 2  # the autoreset was exercised
        assert len(scene_ids) == scenes  # the envs flew both scenes
        got, want = vec.reset(options={"episode": 4}), sync.reset(options={"episode": 4})
        _same(got, want, "reset to episode 4")
        action = vec.action_space.sample()
        _same(vec.step(action), sync.step(action), "after the reset")
    finally:
        vec.close()
        sync.close()


def test_make_vec_sync_and_async_still_build_single_envs(tmp_path):
    for mode in ("sync", "async"):
        envs = gymnasium.make_vec(
            ENV_ID, num_envs=2, vectorization_mode=mode, manifest=tiny(max_steps=4), out=tmp_path
        )
        try:
            obs, _ = envs.reset(seed=0)
            assert obs["rgb"].shape == (2, 48, 64, 3)
            assert not isinstance(envs.unwrapped, ExplorationVectorEnv)
        finally:
            envs.close()
