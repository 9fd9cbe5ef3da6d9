"""PPO (stable-baselines3) with a small CNN on the depth image, trained in the vectorised
exploration environment, then scored on seeds it never trained on beside random, forward
and the teacher.

    pip install -e '.[train,rl]'
    python examples/ppo_explore.py --out out/ppo-explore                 # ~15 min on 2 cores
    python examples/ppo_explore.py --out /tmp/ppo --timesteps 4000 --eval-episodes 4   # a smoke run

What it does:

- **The env**: ``gymnasium.make_vec("datafactory/Explore-v0", vectorization_mode=
  "vector_entry_point")`` over one procedural scene of two rooms (examples/random_agent.py's),
  a 64 x 48 camera, kinematic dynamics, ``max_steps`` moves an episode (``--max-steps``),
  ``SAME_STEP`` autoreset. Training episodes are those of seeds ``--seed`` to ``--seed + N
  - 1`` (env ``i`` flies episodes 0, 1, 2, ... of seed ``seed + i``); evaluation flies
  episode 0 of seeds from ``--eval-seed`` on, which no training env reaches.
- **The agent**: the observation is the depth image, clipped to :data:`DEPTH_MAX_M` and
  scaled to [0, 1], (1, 48, 64) float32; the action is the Goto and Lookat pixels scaled to
  [-1, 1]; the reward is the new surface voxels of the step / :data:`REWARD_SCALE`.
  A three-layer CNN (:class:`SmallCNN`) feeds PPO's policy and value heads.
- **The outputs** in ``--out``: ``curve.csv`` and ``curve.png`` (every training episode's
  return and surface seen against the env steps so far, with a moving mean),
  ``results.json`` (the training settings, wall times, and per policy the mean surface
  seen at the end of each evaluation episode), ``ppo.zip`` (the trained model).

The score is ``surface_seen_pct``: the percentage of the scene's surface voxels that the
episode's captures saw, the flight's own metric (``info["metrics"]``); forward and the
teacher are ``datafactory fly``'s pilots, flown with ``fly_one`` on the same episodes
(the same starts), with their privileges (forward checks its moves against the mesh; the
teacher ranks candidate views by what they would see).
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import datafactory.env  # noqa: F401  (registers datafactory/Explore-v0)
from datafactory.env.vector import ExplorationVectorEnv
from datafactory.flights.fly import fly_one

try:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
    from stable_baselines3.common.vec_env import VecEnv
except ImportError as e:  # the optional extras
    raise SystemExit(
        f"examples/ppo_explore.py needs torch and stable-baselines3: {e}; "
        "pip install -e '.[train,rl]'"
    ) from None

SMALL = {
    "run": {"seed": 1},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "labels": {"method": "geometric"},
    "camera": {"width": 64, "height": 48},
}
"""One procedural scene of two rooms (examples/random_agent.py's), a 64 x 48 camera."""
DEPTH_MAX_M = 8.0
"""Depth beyond this reads as this (the rooms are smaller)."""
REWARD_SCALE = 100.0
"""Surface voxels per unit of reward."""


def make_env(args: argparse.Namespace, num_envs: int) -> ExplorationVectorEnv:
    envs = gymnasium.make_vec(
        "datafactory/Explore-v0",
        num_envs=num_envs,
        vectorization_mode="vector_entry_point",
        manifest=SMALL,
        mode=args.mode,
        out=args.scenes,
        flights={"dynamics": "kinematic", "painted_samples": 0, "max_steps": args.max_steps},
        autoreset_mode="same_step",
        render_mode=None,
    )
    assert isinstance(envs, ExplorationVectorEnv)
    return envs


def depth_obs(depth_m: np.ndarray) -> np.ndarray:
    """(..., H, W) metres -> (..., 1, H, W) float32 in [0, 1]."""
    d = np.clip(np.asarray(depth_m, np.float32) / np.float32(DEPTH_MAX_M), 0.0, 1.0)
    return d[..., None, :, :]


def pixels(envs: ExplorationVectorEnv, action: np.ndarray) -> np.ndarray:
    """Actions in [-1, 1]^4 -> Goto and Lookat pixels (the env's box)."""
    box = envs.single_action_space
    assert isinstance(box, gymnasium.spaces.Box)
    a = np.clip(np.asarray(action, np.float32), -1.0, 1.0)
    return (box.low + (a + 1.0) * 0.5 * (box.high - box.low)).astype(np.float32)


class ExploreVec(VecEnv):
    """Stable-Baselines3's view of the vectorised env: depth observations, actions in
    [-1, 1], Monitor-style ``info["episode"]`` at each episode's end (and its surface seen),
    every finished episode recorded in :attr:`episodes`."""

    def __init__(self, envs: ExplorationVectorEnv, seed: int) -> None:
        self.envs = envs
        h, w = envs.single_observation_space["depth"].shape
        obs_space = gymnasium.spaces.Box(0.0, 1.0, (1, h, w), np.float32)
        act_space = gymnasium.spaces.Box(-1.0, 1.0, (4,), np.float32)
        super().__init__(envs.num_envs, obs_space, act_space)
        self.first_seed: int | None = seed
        self.returns = np.zeros(self.num_envs)
        self.lengths = np.zeros(self.num_envs, np.int64)
        self.steps = 0
        self.t0 = time.perf_counter()
        self.episodes: list[dict[str, float]] = []
        self._actions: np.ndarray | None = None

    def reset(self) -> np.ndarray:
        obs, _ = self.envs.reset(seed=self.first_seed)  # then each env's next episode
        self.first_seed = None
        self.returns[:] = 0.0
        self.lengths[:] = 0
        return depth_obs(obs["depth"])

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = actions

    def step_wait(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict[str, Any]]]:
        assert self._actions is not None
        obs, reward, term, trunc, info = self.envs.step(pixels(self.envs, self._actions))
        self.steps += self.num_envs
        reward = reward / REWARD_SCALE
        self.returns += reward
        self.lengths += 1
        dones = term | trunc
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            seen = float(info["final_info"]["metrics"]["surface_seen_pct"][i])
            episode = {"r": float(self.returns[i]), "l": int(self.lengths[i])}
            infos[i] = {
                "terminal_observation": depth_obs(info["final_obs"][i]["depth"]),
                "TimeLimit.truncated": bool(trunc[i] and not term[i]),
                "episode": {**episode, "t": time.perf_counter() - self.t0},
            }
            self.episodes.append({"env_steps": self.steps, **episode, "surface_seen_pct": seen})
            self.returns[i] = 0.0
            self.lengths[i] = 0
        return depth_obs(obs["depth"]), reward.astype(np.float32), dones, infos

    def close(self) -> None:
        self.envs.close()

    def get_attr(self, attr_name: str, indices: Any = None) -> list[Any]:
        return [getattr(self.envs, attr_name)] * len(self._get_indices(indices))

    def set_attr(self, attr_name: str, value: Any, indices: Any = None) -> None:
        setattr(self.envs, attr_name, value)

    def env_method(self, method_name: str, *args: Any, indices: Any = None, **kw: Any) -> list:
        raise NotImplementedError("one vectorised env: call its methods directly")

    def env_is_wrapped(self, wrapper_class: Any, indices: Any = None) -> list[bool]:
        return [False] * len(self._get_indices(indices))


class SmallCNN(BaseFeaturesExtractor):
    """Three strided convolutions and a linear layer: (1, 48, 64) -> ``features_dim``."""

    def __init__(self, observation_space: gymnasium.spaces.Box, features_dim: int = 128) -> None:
        super().__init__(observation_space, features_dim)
        c = observation_space.shape[0]
        self.cnn = torch.nn.Sequential(
            torch.nn.Conv2d(c, 16, 5, stride=2, padding=2),
            torch.nn.ReLU(),
            torch.nn.Conv2d(16, 32, 3, stride=2, padding=1),
            torch.nn.ReLU(),
            torch.nn.Conv2d(32, 32, 3, stride=2, padding=1),
            torch.nn.ReLU(),
            torch.nn.Flatten(),
        )
        with torch.no_grad():
            n = self.cnn(torch.zeros(1, *observation_space.shape)).shape[1]
        self.head = torch.nn.Sequential(torch.nn.Linear(n, features_dim), torch.nn.ReLU())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.cnn(x))


class Progress(BaseCallback):
    """Prints the mean surface seen of the last episodes now and then; stops the training
    after ``minutes`` of wall time when given."""

    def __init__(self, vec: ExploreVec, every: int, minutes: float | None) -> None:
        super().__init__()
        self.vec, self.every, self.next = vec, every, every
        self.deadline = None if minutes is None else time.perf_counter() + 60.0 * minutes

    def _on_step(self) -> bool:
        if self.deadline is not None and time.perf_counter() > self.deadline:
            return False
        if self.num_timesteps >= self.next:
            self.next += self.every
            last = self.vec.episodes[-100:]
            seen = np.mean([e["surface_seen_pct"] for e in last]) if last else float("nan")
            print(  # noqa: T201
                f"{self.num_timesteps} env steps, {time.perf_counter() - self.vec.t0:.0f} s: "
                f"surface seen {seen:.2f}% (last {len(last)} episodes)",
                flush=True,
            )
        return True


# -- evaluation ----------------------------------------------------------------------
def evaluate_env_policy(envs: ExplorationVectorEnv, seeds: list[int], act) -> list[float]:
    """Surface seen at the end of episode 0 of each seed, the actions from
    ``act(depth_obs)`` (pixels); one vector env of ``len(seeds)`` envs."""
    obs, _ = envs.reset(seed=seeds)
    seen: list[float | None] = [None] * len(seeds)
    while any(s is None for s in seen):
        obs, _, term, trunc, info = envs.step(act(obs))
        for i in np.flatnonzero(term | trunc):
            if seen[i] is None:
                seen[i] = float(info["final_info"]["metrics"]["surface_seen_pct"][i])
    return [float(s) for s in seen if s is not None]


def evaluate_pilot(envs: ExplorationVectorEnv, seeds: list[int], policy: str) -> list[float]:
    """Surface seen by ``datafactory fly``'s ``policy`` on episode 0 of each seed."""
    single = envs.single
    return [
        float(fly_one(single.plan_for(s), single.mode, policy, 0).summary["surface_seen_pct"])
        for s in seeds
    ]


def summary(values: list[float]) -> dict[str, Any]:
    v = np.asarray(values, np.float64)
    return {
        "surface_seen_pct_mean": float(v.mean()),
        "surface_seen_pct_sem": float(v.std(ddof=1) / np.sqrt(len(v))) if len(v) > 1 else 0.0,
        "episodes": len(v),
        "per_episode": [round(float(x), 4) for x in v],
    }


# -- the curve -------------------------------------------------------------------------
def write_curve(episodes: list[dict[str, float]], out: Path, window: int = 200) -> None:
    with open(out / "curve.csv", "w", newline="") as fh:
        w = csv.DictWriter(fh, ["env_steps", "r", "l", "surface_seen_pct"])
        w.writeheader()
        w.writerows(episodes)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.array([e["env_steps"] for e in episodes])
    y = np.array([e["surface_seen_pct"] for e in episodes])
    k = max(1, min(window, len(y)))
    mean = np.convolve(y, np.ones(k) / k, mode="valid")
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.scatter(x, y, s=2, alpha=0.15, color="tab:blue", label="training episodes")
    ax.plot(x[k - 1 :], mean, color="tab:blue", label=f"mean of {k} episodes")
    ax.set_xlabel("env steps")
    ax.set_ylabel("surface seen at episode end (%)")
    ax.set_title("PPO in datafactory/Explore-v0 (depth, 64 x 48, kinematic)")
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(out / "curve.png", dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", required=True, help="the folder the outputs go to")
    ap.add_argument("--scenes", help="the scenes' folder (default: a cache folder)")
    ap.add_argument("--timesteps", type=int, default=150_000, help="env steps of training")
    ap.add_argument(
        "--minutes", type=float, default=None, help="stop training after this wall time"
    )
    ap.add_argument("--num-envs", type=int, default=16)
    ap.add_argument("--max-steps", type=int, default=50, help="moves an episode at most")
    ap.add_argument("--mode", choices=["3d", "2d"], default="3d")
    ap.add_argument("--seed", type=int, default=0, help="the first training seed")
    ap.add_argument("--eval-seed", type=int, default=100_000, help="the first evaluation seed")
    ap.add_argument("--eval-episodes", type=int, default=32)
    ap.add_argument("--torch-threads", type=int, default=2)
    ap.add_argument("--no-teacher", action="store_true", help="leave the teacher out")
    args = ap.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    torch.set_num_threads(args.torch_threads)
    assert args.seed + args.num_envs <= args.eval_seed, "evaluation seeds are never trained on"

    vec = ExploreVec(make_env(args, args.num_envs), args.seed)
    model = PPO(
        "CnnPolicy",
        vec,
        n_steps=64,
        batch_size=256,
        n_epochs=4,
        learning_rate=3e-4,
        gamma=0.95,
        gae_lambda=0.95,
        ent_coef=0.0,
        clip_range=0.2,
        policy_kwargs={
            "features_extractor_class": SmallCNN,
            "features_extractor_kwargs": {"features_dim": 128},
            "normalize_images": False,
            "net_arch": [64],
            "log_std_init": -0.5,
        },
        seed=args.seed,
        device="cpu",
        verbose=0,
    )
    t0 = time.perf_counter()
    model.learn(args.timesteps, callback=Progress(vec, max(args.timesteps // 20, 1), args.minutes))
    train_s = time.perf_counter() - t0
    model.save(out / "ppo.zip")
    write_curve(vec.episodes, out)
    vec.close()

    seeds = list(range(args.eval_seed, args.eval_seed + args.eval_episodes))
    envs = make_env(args, len(seeds))
    rng = np.random.default_rng(np.random.SeedSequence(args.eval_seed))
    box = envs.action_space

    def ppo_act(obs: dict[str, np.ndarray]) -> np.ndarray:
        a, _ = model.predict(depth_obs(obs["depth"]), deterministic=True)
        return pixels(envs, a)

    def random_act(obs: dict[str, np.ndarray]) -> np.ndarray:
        assert isinstance(box, gymnasium.spaces.Box)
        return rng.uniform(box.low, box.high).astype(np.float32)

    t1 = time.perf_counter()
    scores = {
        "ppo": summary(evaluate_env_policy(envs, seeds, ppo_act)),
        "random": summary(evaluate_env_policy(envs, seeds, random_act)),
        "forward": summary(evaluate_pilot(envs, seeds, "forward")),
    }
    if not args.no_teacher:
        scores["teacher"] = summary(evaluate_pilot(envs, seeds, "teacher"))
    envs.close()
    last = vec.episodes[-200:]
    results = {
        "settings": {k: v for k, v in vars(args).items() if k != "out"},
        "camera": SMALL["camera"],
        "train": {
            "env_steps": int(model.num_timesteps),
            "stopped_by_minutes": int(model.num_timesteps) < args.timesteps,
            "episodes": len(vec.episodes),
            "wall_s": round(train_s, 1),
            "last_200_episodes_surface_seen_pct": float(
                np.mean([e["surface_seen_pct"] for e in last])
            ),
            "first_200_episodes_surface_seen_pct": float(
                np.mean([e["surface_seen_pct"] for e in vec.episodes[:200]])
            ),
        },
        "eval": {"seeds": [seeds[0], seeds[-1]], "wall_s": round(time.perf_counter() - t1, 1)},
        "scores": scores,
        "ppo_over_random": scores["ppo"]["surface_seen_pct_mean"]
        / max(scores["random"]["surface_seen_pct_mean"], 1e-9),
    }
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    for name, s in scores.items():
        print(  # noqa: T201
            f"{name}: surface seen {s['surface_seen_pct_mean']:.2f}% "
            f"(+- {s['surface_seen_pct_sem']:.2f}, {s['episodes']} unseen episodes)"
        )
    print(f"ppo / random: {results['ppo_over_random']:.2f}x")  # noqa: T201


if __name__ == "__main__":
    main()
