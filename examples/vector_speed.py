"""Steps per second of N exploration flights in one process (the vectorised env), random
actions, resets included.

    python examples/vector_speed.py                          # 1, 8 and 32 envs, kinematic
    python examples/vector_speed.py --num-envs 32 --dynamics pybullet --steps 2000
    python examples/vector_speed.py --vectorization sync     # N single envs in a loop

``--vectorization``: ``vector_entry_point`` (the batched
:class:`~datafactory.env.vector.ExplorationVectorEnv`), ``sync`` (Gymnasium's
``SyncVectorEnv`` of single envs) or ``async`` (``AsyncVectorEnv``, one process per env).
Prints one line per N: env steps (N per vector step) over the wall time of the loop, and
over this process's CPU time (what other tenants of the machine bend less).
"""

from __future__ import annotations

import argparse
import time

import gymnasium

import datafactory.env  # noqa: F401  (registers datafactory/Explore-v0)

SMALL = {
    "run": {"seed": 1},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "labels": {"method": "geometric"},
}
"""The manifest flown without --manifest: examples/random_agent.py's small scene."""


def measure(args: argparse.Namespace, num_envs: int) -> tuple[float, float]:
    """Env steps per second of wall time and per CPU second of this process (all its
    threads; an ``async`` env's workers are other processes) of ``num_envs`` flights over
    ``args.steps`` env steps."""
    if args.manifest:
        manifest: object = args.manifest
        flights: dict = {"dynamics": args.dynamics}
    else:
        manifest = {**SMALL, "camera": {"width": args.width, "height": args.height}}
        flights = {"dynamics": args.dynamics, "painted_samples": 0}
    extra = {"threads": args.threads} if args.vectorization == "vector_entry_point" else {}
    envs = gymnasium.make_vec(
        "datafactory/Explore-v0",
        num_envs=num_envs,
        vectorization_mode=args.vectorization,
        manifest=manifest,
        mode=args.mode,
        out=args.out,
        flights=flights,
        **extra,
    )
    envs.action_space.seed(args.seed)
    envs.reset(seed=args.seed)
    envs.step(envs.action_space.sample())  # warm: compiled kernels loaded, worlds built
    rounds = max(1, args.steps // num_envs)
    t0, c0 = time.perf_counter(), time.process_time()
    for _ in range(rounds):
        envs.step(envs.action_space.sample())
    dt, dc = time.perf_counter() - t0, time.process_time() - c0
    envs.close()
    return rounds * num_envs / dt, rounds * num_envs / dc


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--num-envs", type=int, nargs="+", default=[1, 8, 32])
    ap.add_argument(
        "--vectorization",
        choices=["vector_entry_point", "sync", "async"],
        default="vector_entry_point",
    )
    ap.add_argument("--manifest", help="a manifest file (default: one small scene)")
    ap.add_argument("--steps", type=int, default=1000, help="env steps per N (N per round)")
    ap.add_argument("--width", type=int, default=128)
    ap.add_argument("--height", type=int, default=96)
    ap.add_argument("--dynamics", choices=["kinematic", "pybullet"], default="kinematic")
    ap.add_argument("--mode", choices=["3d", "2d"], default="3d")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--threads", type=int, default=1, help="the batched captures' threads (0 = one per core)"
    )
    ap.add_argument("--out", help="the scenes' folder (default: a cache folder)")
    args = ap.parse_args()
    for n in args.num_envs:
        rate, cpu_rate = measure(args, n)
        print(  # noqa: T201
            f"{args.vectorization} {args.dynamics} {args.width} x {args.height} "
            f"num_envs={n} threads={args.threads}: {rate:.1f} steps/s, "
            f"{cpu_rate:.1f} steps per CPU s"
        )


if __name__ == "__main__":
    main()
