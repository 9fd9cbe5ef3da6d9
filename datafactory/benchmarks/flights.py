"""What one step of a test flight costs, per policy and mode (``python -m
datafactory.benchmarks.flights``).

Flies the first ``--flights`` flights of each policy and mode of a flights manifest
(default ``manifests/flights-paper.toml``: 224 x 224, paint teacher labels, rays at every
pixel) for at most ``--steps`` steps, in this process with one render thread, the stall
rule off (so a flight ends at the cap or by collision), and reports the median over
every step of its wall seconds: the whole step, the policy's part (``policy_s``) and
the simulation's (``sim_s``: the move, the collision test, the capture, the voxel map
and the paint metric); and the process's CPU seconds per step over those flights (their
start included; the scenes' renderers, voxels and probes are loaded by an untimed
one-step flight first). The teacher is flown four times, with ``[labels] method =
"paint"`` and ``"geometric"``, each counting unseen pixels and unseen voxels (``[labels]
count``). Run it with ``NUMBA_NUM_THREADS=1`` for one core.

``--reference`` flies the same flights built from the slow, obviously correct versions of
the voxel map, the oracle's scoring and the paint metric instead: ``fly_one``'s ``parts``
is :data:`datafactory.testing.reference.REFERENCE_PARTS` (:func:`measure`'s
``reference``). Each flight's poses are hashed (sha256 of the float64 bytes, first 12 hex
digits) into the JSON, so the two, or two versions of the code, can be compared for
unchanged trajectories.

It imports only :func:`~datafactory.flights.fly.fly_one` and the plan helpers (and, for
``--reference``, the testing module), so the same file runs against an older checkout
(``PYTHONPATH=OLD python THIS_FILE``).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import sys
import time
from pathlib import Path

VARIANTS: dict[str, tuple[str, dict | None]] = {
    "teacher-paint": ("teacher", {"method": "paint"}),
    "teacher-paint-voxels": ("teacher", {"method": "paint", "count": "voxels"}),
    "teacher-geometric": ("teacher", {"method": "geometric"}),
    "teacher-geometric-voxels": ("teacher", {"method": "geometric", "count": "voxels"}),
    "nbv": ("nbv", None),
    "random": ("random", None),
    "forward": ("forward", None),
}
"""Row name -> (policy, ``[labels]`` overrides: the labeller, and what its N counts)."""


def _say(line: str) -> None:
    sys.stdout.write(line + "\n")
    sys.stdout.flush()


def measure(
    manifest: Path,
    work: Path,
    flights: int,
    steps: int,
    variants: list[str],
    modes: list[str],
    dynamics: tuple[str, ...] = ("kinematic",),
    reference: bool = False,
) -> list[dict]:
    """One row per (dynamics, mode, variant): median seconds per step and the flights'
    pose hashes. The dynamics alternate innermost, so each pair of rows that compares
    them ran back to back (the machine's load changes slowly). ``reference``: fly every
    flight built from the reference parts (the module doc)."""
    from datafactory.config import derive
    from datafactory.flights.fly import fly_one
    from datafactory.manifest import load_manifest
    from datafactory.pipeline import make_plan, prepare_scenes

    kw: dict = {}  # no argument at all for the shipping parts: an older fly_one takes none
    if reference:
        from datafactory.testing.reference import REFERENCE_PARTS

        kw["parts"] = REFERENCE_PARTS
    base = load_manifest(manifest)
    base = derive(base, flights={"max_steps": steps, "stall_voxels": 0})
    scenes = prepare_scenes(base, work)
    rows = []
    for mode in modes:
        for name, dyn in [(n, d) for n in variants for d in dynamics]:
            policy, labels = VARIANTS[name]
            man = derive(base, flights={"dynamics": dyn})
            if labels is not None:
                man = derive(man, labels=labels)
            plan = make_plan(man, work, scenes, render_threads=1)
            short = derive(man, flights={"max_steps": 1})
            for i in range(flights):  # the scenes' renderers, voxels and probes, untimed
                fly_one(make_plan(short, work, scenes, render_threads=1), mode, policy, i, **kw)
            step_s: list[float] = []
            policy_s: list[float] = []
            sim_s: list[float] = []
            hashes, lengths = [], []
            t0, c0 = time.perf_counter(), time.process_time()
            for i in range(flights):
                f = fly_one(plan, mode, policy, i, **kw)
                policy_s += f.policy_s.tolist()
                sim_s += f.sim_s.tolist()
                step_s += (f.policy_s + f.sim_s).tolist()
                hashes.append(hashlib.sha256(f.poses.tobytes()).hexdigest()[:12])
                lengths.append(int(f.summary["steps"]))
            row = {
                "mode": mode,
                "policy": name,
                "dynamics": dyn,
                "steps_measured": len(step_s),
                "step_s": statistics.median(step_s) if step_s else None,
                "policy_s": statistics.median(policy_s) if policy_s else None,
                "sim_s": statistics.median(sim_s) if sim_s else None,
                "flight_steps": lengths,
                "pose_sha": hashes,
                "wall_s": time.perf_counter() - t0,
                # this process's CPU seconds over the flights (start poses and captures
                # included) per step: less bent by other tenants than the wall clock
                "cpu_s_per_step": (time.process_time() - c0) / max(1, len(step_s)),
            }
            rows.append(row)
            _say(
                f"{mode}  {name:18s} {dyn:9s} step {row['step_s']:.4f}  policy {row['policy_s']:.4f}"
                f"  sim {row['sim_s']:.4f}  cpu {row['cpu_s_per_step']:.4f}"
                f"  steps {len(step_s):4d}  poses {' '.join(hashes)}"
            )
    return rows


def dynamics_ratios(rows: list[dict]) -> list[dict]:
    """Per (mode, policy) flown under both dynamics: pybullet's CPU seconds a step and
    median step seconds over kinematic's (rows measured back to back)."""
    by = {(r["mode"], r["policy"], r["dynamics"]): r for r in rows}
    out = []
    for (mode, policy, dyn), pb in by.items():
        kin = by.get((mode, policy, "kinematic"))
        if dyn != "pybullet" or kin is None:
            continue
        out.append(
            {
                "mode": mode,
                "policy": policy,
                "cpu": pb["cpu_s_per_step"] / kin["cpu_s_per_step"],
                "step_s": pb["step_s"] / kin["step_s"] if kin["step_s"] else None,
            }
        )
    return out


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("manifest", nargs="?", default="manifests/flights-paper.toml", type=Path)
    ap.add_argument("--work", default=Path("out/bench/flights"), type=Path, help="scenes here")
    ap.add_argument("--flights", type=int, default=3)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--policy", action="append", choices=list(VARIANTS))
    ap.add_argument("--mode", action="append", choices=["3d", "2d"])
    ap.add_argument(
        "--dynamics", action="append", choices=["kinematic", "pybullet"], help="(repeat)"
    )
    ap.add_argument("--json", default=Path("out/bench/flights.json"), type=Path)
    ap.add_argument("--reference", action="store_true", help="fly the reference parts")
    a = ap.parse_args(argv)
    threads = os.environ.get("NUMBA_NUM_THREADS")
    if threads != "1":
        _say(f"note: NUMBA_NUM_THREADS={threads} (one core: NUMBA_NUM_THREADS=1)")
    load = os.getloadavg()
    rows = measure(
        a.manifest,
        a.work,
        a.flights,
        a.steps,
        a.policy or list(VARIANTS),
        a.mode or ["3d", "2d"],
        tuple(a.dynamics or ["kinematic"]),
        a.reference,
    )
    a.json.parent.mkdir(parents=True, exist_ok=True)
    rec = {
        "manifest": str(a.manifest),
        "flights": a.flights,
        "steps": a.steps,
        "numba_threads": threads,
        "reference": a.reference,
        "loadavg_at_start": [round(x, 2) for x in load],
        "loadavg_at_end": [round(x, 2) for x in os.getloadavg()],
        "rows": rows,
        "dynamics_ratios": dynamics_ratios(rows),
    }
    a.json.write_text(json.dumps(rec, indent=1))
    _say(f"wrote {a.json}")


if __name__ == "__main__":
    main()
