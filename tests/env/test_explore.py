"""``ExplorationEnv``: Gymnasium's own checks, a vector env of 2 in parallel, and the one
step function (an episode fed a pilot's commands is ``fly``'s flight, bit for bit)."""

from __future__ import annotations

import subprocess
import sys
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from tiny_flights import tiny

from datafactory.env import ENV_ID, ExplorationEnv, command_action
from datafactory.errors import ManifestError
from datafactory.flights.fly import fly_one, policy_slot
from datafactory.flights.policies import make_policy
from datafactory.manifest import parse_manifest
from datafactory.pipeline import make_plan, prepare_scenes
from datafactory.seeding import Stage, rng_for

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    """The scenes, built once for the module (the envs and ``fly_one`` share them)."""
    folder = tmp_path_factory.mktemp("env")
    prepare_scenes(parse_manifest(tiny()), folder)
    return folder


def quiet_check(env: gymnasium.Env) -> None:
    with warnings.catch_warnings():  # pixel coordinates and an unbounded pose are by design
        warnings.simplefilter("ignore", UserWarning)
        check_env(env)


@pytest.mark.parametrize("dynamics", ["kinematic", "pybullet"])
def test_gymnasiums_env_checker_passes(out, dynamics):
    env = gymnasium.make(ENV_ID, manifest=tiny(max_steps=8, dynamics=dynamics), out=out)
    try:
        quiet_check(env.unwrapped)
        obs, info = env.reset(seed=3)
        assert env.observation_space.contains(obs)
        assert obs["rgb"].shape == (48, 64, 3) and obs["depth"].dtype == np.float32
        np.testing.assert_array_equal(env.render(), obs["rgb"])
    finally:
        env.close()


def test_an_async_vector_env_of_two_steps_in_parallel(out):
    fns = [lambda: gymnasium.make(ENV_ID, manifest=tiny(max_steps=6), out=out)] * 2
    envs = gymnasium.vector.AsyncVectorEnv(fns)
    try:
        obs, info = envs.reset(seed=[0, 1])
        first = obs["pose"].copy()
        assert obs["rgb"].shape == (2, 48, 64, 3) and obs["pose"].shape == (2, 4, 4)
        assert not np.array_equal(obs["pose"][0], obs["pose"][1])  # other seeds, other starts
        envs.action_space.seed(0)
        ends = 0
        for _ in range(8):
            obs, reward, term, trunc, info = envs.step(envs.action_space.sample())
            assert reward.shape == (2,) and obs["depth"].shape == (2, 48, 64)
            ends += int(np.sum(term | trunc))
        assert ends >= 1  # random pixels collide or hit the step cap within 8 steps
    finally:
        envs.close()
    # each env is the one made alone: env 1's start is seed 1's
    alone = ExplorationEnv(tiny(max_steps=6), out=out)
    np.testing.assert_array_equal(alone.reset(seed=1)[0]["pose"], first[1])
    alone.close()


def _fly_through_env(env: ExplorationEnv, policy: str, index: int, mode: str):
    """Feed ``policy``'s commands (the pilot ``fly_one`` makes for flight ``index``) to the
    env; returns the poses it showed, the rewards and the last info."""
    man = env.man
    obs, info = env.reset(options={"episode": index})
    assert env.sim is not None
    pilot = make_policy(
        policy,
        man,
        env.sim.renderer,
        rng_for(man.run.seed, Stage.FLIGHTS, index, policy_slot(policy)),
        mode,
    )
    poses, rewards = [obs["pose"]], [info["new_surface"]]
    while True:
        assert env.sim.obs is not None
        obs, reward, term, trunc, info = env.step(command_action(pilot.command(env.sim.obs)))
        rewards.append(reward)
        if term or trunc:
            if info["end"] not in ("bbox", "contact"):  # a collided move shows no new pose
                poses.append(obs["pose"])
            return np.stack(poses), rewards, info
        poses.append(obs["pose"])


@pytest.mark.parametrize(
    ("policy", "mode", "dynamics"),
    [
        ("teacher", "3d", "kinematic"),
        ("random", "3d", "kinematic"),
        ("teacher", "2d", "kinematic"),
        ("teacher", "3d", "pybullet"),
    ],
)
def test_an_episode_fed_a_pilots_commands_is_its_flight_bit_for_bit(out, policy, mode, dynamics):
    m = tiny(max_steps=12, dynamics=dynamics)
    plan = make_plan(parse_manifest(m), out, prepare_scenes(parse_manifest(m), out))
    env = ExplorationEnv(m, mode=mode, out=out, blocked_action=True)
    try:
        for index in (0, 1):
            f = fly_one(plan, mode, policy, index)
            poses, rewards, info = _fly_through_env(env, policy, index, mode)
            assert poses.tobytes() == f.poses.tobytes(), (policy, mode, index)
            got = np.asarray(rewards[: len(f.new_surface)], np.int64)
            np.testing.assert_array_equal(got, f.new_surface)
            assert info["end"] == f.summary["end"]
            want = {k: v for k, v in f.summary.items() if k not in ("policy", "policy_s")}
            metrics = {k: v for k, v in info["metrics"].items() if k != "policy"}
            assert metrics == {k: v for k, v in want.items() if k not in ("sim_s", "step_s")}
    finally:
        env.close()


def test_seeds_and_episodes(out):
    env = ExplorationEnv(tiny(), out=out)
    first = env.reset()[0]["pose"]  # episode 0 of the manifest's seed
    second = env.reset()[0]["pose"]  # episode 1
    assert env.reset(seed=1)[1]["episode"] == 0
    np.testing.assert_array_equal(env.sim.obs.pose, first)
    assert not np.array_equal(first, second)
    np.testing.assert_array_equal(env.reset(options={"episode": 1})[0]["pose"], second)
    assert not np.array_equal(env.reset(seed=2)[0]["pose"], first)
    env.close()


def test_ends_are_terminated_or_truncated(out):
    env = ExplorationEnv(tiny(max_steps=2, stall_voxels=0), out=out)
    env.reset(seed=1)
    c = np.array([31.5, 23.5, 31.5, 23.5], np.float32)
    results = [env.step(c) for _ in range(2)]
    *_, term, trunc, info = results[-1]
    if info["end"] == "max_steps":
        assert trunc and not term and info["metrics"]["steps"] == 2
    else:
        assert term and info["end"] in ("bbox", "contact")
    with pytest.raises(RuntimeError, match="after the episode ended"):
        env.step(c)
    env.close()


def test_bad_arguments_are_one_clear_error(out, tmp_path):
    with pytest.raises(ManifestError, match="reward 'coverage'"):
        ExplorationEnv(tiny(), out=out, reward="coverage")
    with pytest.raises(ManifestError, match="another"):
        ExplorationEnv({**tiny(), "run": {"seed": 2}}, out=out)  # other scenes in `out`


def test_the_random_agent_example_runs(out, tmp_path):
    res = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "random_agent.py"), "--steps", "10"]
        + ["--width", "64", "--height", "48", "--out", str(tmp_path / "scenes")],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert res.returncode == 0, res.stderr
    assert "steps/s" in res.stdout
