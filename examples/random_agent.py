"""A random agent in the exploration environment, in a plain loop.

    python examples/random_agent.py                      # a small procedural scene, 128 x 96
    python examples/random_agent.py --width 224 --height 224 --dynamics pybullet
    python examples/random_agent.py --manifest manifests/flights-smoke.toml --steps 500

Prints the episodes it flew and the steps per second of wall time and of this process's
CPU time (the env's step: the move, the collision test, the capture and the voxel map; the
agent itself costs nothing).
"""

from __future__ import annotations

import argparse
import time

import gymnasium
import numpy as np

import datafactory.env  # noqa: F401  (registers datafactory/Explore-v0)

SMALL = {
    "run": {"seed": 1},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "labels": {"method": "geometric"},
}
"""The manifest flown without --manifest: one procedural scene of two rooms."""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--manifest", help="a manifest file (default: one small scene)")
    ap.add_argument("--steps", type=int, default=200, help="env steps in all")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--dynamics", choices=["kinematic", "pybullet"], default="kinematic")
    ap.add_argument("--mode", choices=["3d", "2d"], default="3d")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", help="the scenes' folder (default: a cache folder)")
    args = ap.parse_args()

    camera = {"width": args.width, "height": args.height}
    if args.manifest:
        manifest: object = args.manifest
        flights = {"dynamics": args.dynamics}
    else:
        manifest = {**SMALL, "camera": camera}
        flights = {"dynamics": args.dynamics, "painted_samples": 0}
    env = gymnasium.make(
        "datafactory/Explore-v0", manifest=manifest, mode=args.mode, out=args.out, flights=flights
    )
    env.action_space.seed(args.seed)

    obs, info = env.reset(seed=args.seed)
    episode_return, episodes = 0.0, []
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(args.steps):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        episode_return += float(reward)
        if terminated or truncated:
            episodes.append((info["end"], info["steps"], episode_return))
            obs, info = env.reset()
            episode_return = 0.0
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    env.close()

    for i, (end, steps, ret) in enumerate(episodes):
        print(f"episode {i}: {steps} steps, ended by {end}, return {ret:.0f}")  # noqa: T201
    print(  # noqa: T201
        f"{args.steps} steps at {args.width} x {args.height} ({args.dynamics}): "
        f"{args.steps / dt:.1f} steps/s (resets included; {args.steps / dc:.1f} steps per "
        "CPU s), "
        f"{np.mean([s for _, s, _ in episodes]) if episodes else 0:.1f} steps an episode"
    )


if __name__ == "__main__":
    main()
