"""Per-policy summaries of flights, beside the paper's figures (Tables 3, 4 and 5)."""

from __future__ import annotations

from collections import Counter

import numpy as np

PAPER: dict[str, dict[str, dict]] = {
    "3d": {
        "gotonet": {
            "new_voxels_per_pose": {"mean": 961.93, "std": 208.65},
            "min_distance_to_target": {"mean": 303.79, "std": 239.98},
            "surface_seen_pct": {"mean": 8.89, "std": 7.60},
            "step_s": 5.67,
            "steps": 82492,
        },
        "learn_to_score": {
            "new_voxels_per_pose": {"mean": 113.15, "std": 60.42},
            "min_distance_to_target": {"mean": 340.59, "std": 244.99},
            "surface_seen_pct": {"mean": 0.89, "std": 0.80},
            "step_s": 31.58,
            "steps": 70554,
        },
    },
    "2d": {
        "gotonet": {
            "new_voxels_per_pose": {"mean": 918.61, "std": 368.04},
            "min_distance_to_target": {"mean": 327.46, "std": 244.47},
            "surface_seen_pct": {"mean": 4.92, "std": 5.69},
        },
    },
}
"""The paper's results, mean and std over its 1000 flights: GoToNet (the trained model,
which imitates our ``teacher``) and Learn-to-Score (our ``nbv`` is its oracle form).
Distances are as printed, without a unit (AirSim's unit is the metre, but a 1 m step
and ~300 suggest Unreal centimetres); voxel counts depend on a voxel size the paper
does not give; step times are on an RTX 2080 Max-Q laptop; ``steps`` is the total
over the flights."""

PAPER_MATCH = {"teacher": "gotonet", "nbv": "learn_to_score"}
"""Which of our policies the paper's columns correspond to."""


def stat(values: list) -> dict:
    """``{"mean", "std", "n"}`` of the finite values (None and NaN left out)."""
    v = np.array([x for x in values if x is not None], np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {"mean": None, "std": None, "n": 0}
    return {"mean": float(v.mean()), "std": float(v.std()), "n": int(v.size)}


def time_stat(values: list) -> dict:
    """``{"mean", "std", "median", "n"}`` of per-step seconds."""
    s = stat(values)
    s["median"] = float(np.median(values)) if len(values) else None
    return s


def summarise(flights: list[dict]) -> dict:
    """The table row of one policy in one mode from its flights' summaries (as
    :func:`datafactory.flights.fly.read_summary` returns them).

    new voxels per pose, surface seen and the rest: mean and std over flights (a flight
    that collided on its first move has no pose after the start and no new voxels per
    pose); step times: over every step of every flight.
    """
    steps_t = [t for f in flights for t in f["step_times"]]
    at = sorted({k for f in flights for k in f.get("surface_seen_pct_at", {})}, key=int)
    return {
        "flights": len(flights),
        "new_voxels_per_pose": stat([f["new_voxels_per_pose"] for f in flights]),
        "new_surface_voxels_per_pose": stat([f["new_surface_per_pose"] for f in flights]),
        "surface_seen_pct": stat([f["surface_seen_pct"] for f in flights]),
        "surface_seen_pct_at": {
            k: stat([f.get("surface_seen_pct_at", {}).get(k) for f in flights]) for k in at
        },
        "blocked_steps": stat([f.get("blocked_steps") for f in flights]),
        "painted_pct": stat([f["painted_pct"] for f in flights]),
        "min_distance_to_target_m": stat([f["min_distance_to_target_m"] for f in flights]),
        "path_length_m": stat([f["path_length_m"] for f in flights]),
        "steps": stat([f["steps"] for f in flights]),
        "step_s": time_stat(steps_t),
        "policy_s": time_stat([t for f in flights for t in f["policy_times"]]),
        "sim_s": time_stat([t for f in flights for t in f["sim_times"]]),
        "collisions": sum(bool(f["collision"]) for f in flights),
        "contacts": sum(f["contacts"] > 0 for f in flights),
        "ends": dict(sorted(Counter(f["end"] for f in flights).items())),
    }


def versus(rows: dict[str, dict], policy: str = "teacher") -> list[str]:
    """Lines that put ``policy``'s surface seen beside the oracles' (``nbv``, and
    ``nbv-moves``, the oracle without turns in place: the share of each) and the
    baselines' (``random``, ``forward``: the margin in their standard deviations), for
    the policies present in ``rows`` (one mode's table)."""
    me = rows.get(policy, {}).get("surface_seen_pct", {})
    if me.get("mean") is None:
        return []
    out = []
    oracles = {"nbv": "the oracle", "nbv-moves": "the oracle with only the moves it has"}
    for name, what in oracles.items():
        o = rows.get(name, {}).get("surface_seen_pct", {})
        if o.get("mean"):
            share = 100 * me["mean"] / o["mean"]
            out.append(f"{policy} sees {share:.0f}% of what {name} ({what}) sees")
    for base in ("random", "forward", "forward-depth"):
        b = rows.get(base, {}).get("surface_seen_pct", {})
        if b.get("mean") is None:
            continue
        gap = me["mean"] - b["mean"]
        sd = b["std"] or 0.0
        how = f"{gap / sd:+.1f} of its std" if sd > 0 else "its std is 0"
        out.append(f"{policy} {gap:+.2f} points over {base} ({how})")
    return out
