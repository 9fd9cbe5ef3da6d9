"""Why a model pilot crashes: replay its flights and test every move it flew with the body's
sweep through the true depth and through the depth it read (its prediction from the RGB).

    python tools/crash_moves.py MANIFEST [--policy model:explorer-lite0] [--mode 3d] [--json OUT]

Flies ``[flights] count`` flights of the policy in ``mode`` under the manifest (its
dynamics, one thread, as ``datafactory fly`` flies them on a worker) and, for each move,
the smallest distance from the move's segment to a surface point that each depth shows
ahead (:func:`datafactory.flights.motion.sweep_clearance_m`, what ``sweep_clear`` tests
against the swept radius), and whether the move ended the flight. Prints, per radius, how many crash moves
and how many clear moves each depth would have refused, and at the crashes how far the
read depth was from the true one where the true depth is under 1 m. The figures in
docs/flights.md ("The RGB explorer as a drone") are this on seeds 5 and 2718, pybullet.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from tempfile import TemporaryDirectory

import numpy as np
import torch

from datafactory.flights.fly import COLLISION_ENDS, FlightSim, blocked_rule, policy_slot
from datafactory.flights.motion import move_direction, sweep_clearance_m
from datafactory.flights.policies import ModelPilot, make_policy, resolve_policy
from datafactory.manifest import load_manifest
from datafactory.pipeline import make_plan, prepare_scenes
from datafactory.seeding import Stage, rng_for

RADII_M = (0.15, 0.2, 0.3, 0.45, 0.6)


def replay(manifest: Path, policy: str, mode: str) -> list[dict]:
    man = load_manifest(manifest)
    name = resolve_policy(policy)
    moves = []
    with TemporaryDirectory() as tmp:
        out = Path(tmp)
        plan = make_plan(man, out, prepare_scenes(man, out))
        for i in range(man.flights.count):
            sim = FlightSim(plan, mode, i)
            rng = rng_for(man.run.seed, Stage.FLIGHTS, i, policy_slot(name))
            pilot = make_policy(name, man, sim.renderer, rng, mode)
            if not isinstance(pilot, ModelPilot):
                raise SystemExit(f"{policy!r} is not a model pilot")
            try:
                obs = sim.reset()[0]
                while sim.end is None:
                    cmd = blocked_rule(pilot.command(obs), obs, man.flights, sim.turning)
                    pose, before = sim.pose, obs
                    obs = sim.step(cmd).obs
                    if cmd.goto_px is None:
                        continue
                    read = np.asarray(pilot.policy.depth_m(before), np.float32)
                    u = pose.R.T @ move_direction(pose, before.intr, cmd.goto_px, sim.level)
                    true = before.depth_m
                    near = (true > 0) & (true < 1.0)
                    moves.append(
                        {
                            "flight": i,
                            "crash": sim.end in COLLISION_ENDS,
                            "true_clearance_m": _finite(
                                sweep_clearance_m(true, before.intr, u, man.flights.step_m)
                            ),
                            "read_clearance_m": _finite(
                                sweep_clearance_m(read, before.intr, u, man.flights.step_m)
                            ),
                            "read_minus_true_under_1m": float((read - true)[near].mean())
                            if near.any()
                            else None,
                        }
                    )
            finally:
                sim.close()
    return moves


def _finite(x: float) -> float | None:
    """A clearance as JSON writes it: None where the depth showed nothing ahead."""
    return x if math.isfinite(x) else None


def _within(clearance_m: float | None, radius_m: float) -> bool:
    return clearance_m is not None and clearance_m < radius_m


def tally(moves: list[dict]) -> dict:
    crash = [m for m in moves if m["crash"]]
    clear = [m for m in moves if not m["crash"]]
    refused = {
        f"{r:.2f}": {
            depth: {
                "crash": sum(_within(m[f"{depth}_clearance_m"], r) for m in crash),
                "clear": sum(_within(m[f"{depth}_clearance_m"], r) for m in clear),
            }
            for depth in ("true", "read")
        }
        for r in RADII_M
    }
    bias = [
        m["read_minus_true_under_1m"] for m in crash if m["read_minus_true_under_1m"] is not None
    ]
    return {
        "moves": len(moves),
        "crash_moves": len(crash),
        "refused_by_radius_m": refused,
        "read_minus_true_under_1m_at_crashes_m": [round(b, 3) for b in bias],
    }


def say(*parts: object) -> None:
    sys.stdout.write(" ".join(str(p) for p in parts) + "\n")


def main() -> None:
    ap = argparse.ArgumentParser(
        description="Replay a model pilot's flights and test every move with the body's sweep "
        "through the true depth and through the depth it read (its prediction)."
    )
    ap.add_argument("manifest", type=Path)
    ap.add_argument("--policy", default="model:explorer-lite0")
    ap.add_argument("--mode", default="3d", choices=["3d", "2d"])
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args()
    torch.set_num_threads(1)  # as a worker flies it: the same flights as `datafactory fly`
    moves = replay(a.manifest, a.policy, a.mode)
    t = tally(moves)
    say(
        f"{t['crash_moves']} of {t['moves']} moves crashed; refused by the body's sweep of radius r:"
    )
    for r, v in t["refused_by_radius_m"].items():
        say(
            f"  r = {r} m: true depth {v['true']['crash']} crash / {v['true']['clear']} clear moves;"
            f" read depth {v['read']['crash']} crash / {v['read']['clear']} clear moves"
        )
    say(
        "read - true depth where the true is under 1 m, at each crash (m):",
        t["read_minus_true_under_1m_at_crashes_m"],
    )
    if a.json is not None:
        a.json.write_text(json.dumps({"summary": t, "moves": moves}, indent=1))


if __name__ == "__main__":
    main()
