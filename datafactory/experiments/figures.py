"""Figures read back from what a recipe's commands wrote. Pure: parsed JSON and text in,
numbers out; the runner opens the files.

A flights table (:func:`flight_rows`) comes from ``flights.json`` as ``datafactory fly``
writes it (:func:`datafactory.flights.driver.summary`): per mode and policy the mean and
std of surface seen over the flights, the steps flown, the ends, and the per-step seconds.
"""

from __future__ import annotations

import math
import re
import statistics
from collections.abc import Iterable
from typing import Any

from datafactory.experiments.recipe import Figure, RecipeError
from datafactory.reporting.names import policy_label

COLLISION_ENDS = ("bbox", "contact")
"""The ends of a flight that are collisions (``flights.json``'s ``ends``)."""


def json_value(obj: object, dotted: str, where: str) -> object:
    """``obj`` at the dotted key path (a list index is a number)."""
    cur = obj
    done: list[str] = []
    for part in dotted.split("."):
        if isinstance(cur, dict) and part in cur:
            cur = cur[part]
        elif isinstance(cur, list) and part.isdigit() and int(part) < len(cur):
            cur = cur[int(part)]
        else:
            have = ", ".join(sorted(map(str, cur))[:12]) if isinstance(cur, dict) else type(cur)
            at = ".".join(done) or "the top level"
            raise RecipeError(f"{where}: no key {dotted!r} ({part!r} missing at {at}; has {have})")
        done.append(part)
    return cur


def regex_value(text: str, pattern: str, where: str) -> str:
    """The first group of the last match of ``pattern`` in ``text``."""
    found = list(re.finditer(pattern, text))
    if not found:
        raise RecipeError(f"{where}: the regex {pattern!r} matches nothing")
    return found[-1].group(1)


def figure_value(fig: Figure, content: object | str, where: str) -> float:
    """The number ``fig`` names in a file's content (parsed JSON, or text for a regex)."""
    if fig.json_key is not None:
        raw = json_value(content, fig.json_key, where)
    else:
        assert fig.regex is not None and isinstance(content, str)
        raw = regex_value(content, fig.regex, where)
    try:
        v = float(raw)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise RecipeError(f"{where}: {fig.key}: {raw!r} is not a number") from None
    return v * fig.scale


def flight_rows(flights: dict, where: str) -> list[dict]:
    """One row per mode and policy of a ``flights.json`` (a model's path made relative:
    :func:`policy_label`)."""
    rows = []
    try:
        modes = flights["modes"]
        for mode, rec in modes.items():
            for name, s in rec["policies"].items():
                policy = policy_label(name)
                seen, ends = s["surface_seen_pct"], s["ends"]
                rows.append(
                    {
                        "mode": mode,
                        "policy": policy,
                        "flights": s["flights"],
                        "surface_seen_pct_mean": seen["mean"],
                        "surface_seen_pct_std": seen["std"],
                        "collisions": sum(int(ends.get(k, 0)) for k in COLLISION_ENDS),
                        "ends": dict(ends),
                        "steps_mean": s["steps"]["mean"],
                        "step_s_median": s["step_s"]["median"],
                    }
                )
    except (KeyError, TypeError, AttributeError) as exc:
        raise RecipeError(f"{where}: not a flights.json of datafactory fly (no {exc})") from None
    return rows


def _sum(xs: Iterable[float | None]) -> float | None:
    v = [x for x in xs if x is not None]
    return float(sum(v)) if v else None


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def flights_mean_std(rows: list[dict]) -> tuple[float, float] | None:
    """(mean, std) of surface seen over every flight of ``rows`` (each a seed's flights:
    its mean, population std and count), by the law of total variance."""
    rs = [r for r in rows if r["surface_seen_pct_mean"] is not None and r["flights"]]
    n = sum(r["flights"] for r in rs)
    if not n:
        return None
    mean = sum(r["surface_seen_pct_mean"] * r["flights"] for r in rs) / n
    var = (
        sum(
            r["flights"]
            * ((r["surface_seen_pct_std"] or 0.0) ** 2 + (r["surface_seen_pct_mean"] - mean) ** 2)
            for r in rs
        )
        / n
    )
    return mean, math.sqrt(var)


def _margin(a: list[dict], b: list[dict]) -> float | None:
    """(a's mean - b's mean) over their pooled std, sqrt((sa^2 + sb^2) / 2), every flight of
    every seed counted."""
    ma, mb = flights_mean_std(a), flights_mean_std(b)
    if ma is None or mb is None:
        return None
    sd = math.sqrt((ma[1] ** 2 + mb[1] ** 2) / 2)
    return (ma[0] - mb[0]) / sd if sd > 0 else None


def pooled_flights(rows: list[dict], pairs: Iterable[tuple[str, str]]) -> dict:
    """Figures over the seeds, from rows that carry ``seed`` and ``dynamics``:

    - ``by_policy``: per (dynamics, mode, policy) the mean over seeds of surface seen, the
      surface seen summed over seeds (``pooled_sum``), collisions and flights summed, the
      mean steps and the median of the per-seed median step seconds;
    - ``ratios``: per (dynamics, mode) and pair (a, b), a's pooled surface seen over b's
      (sum over seeds of the per-seed means, as one figure rather than a mean of ratios),
      and a's lead in pooled standard deviations over every flight (:func:`_margin`);
    - ``dynamics_ratios``: per (mode, policy), pybullet's pooled surface seen, steps and
      step seconds over kinematic's.
    """
    groups: dict[tuple[str, str, str], list[dict]] = {}
    for r in rows:
        groups.setdefault((r["dynamics"], r["mode"], r["policy"]), []).append(r)
    by_policy: list[dict[str, Any]] = []
    for (dyn, mode, pol), rs in groups.items():
        seen = [r["surface_seen_pct_mean"] for r in rs if r["surface_seen_pct_mean"] is not None]
        steps = [r["steps_mean"] for r in rs if r["steps_mean"] is not None]
        step_s = [r["step_s_median"] for r in rs if r["step_s_median"] is not None]
        by_policy.append(
            {
                "dynamics": dyn,
                "mode": mode,
                "policy": pol,
                "seeds": len(rs),
                "surface_seen_pct_mean": statistics.fmean(seen) if seen else None,
                "surface_seen_pct_std_of_seeds": statistics.pstdev(seen) if seen else None,
                "pooled_sum": _sum(seen),
                "collisions": sum(r["collisions"] for r in rs),
                "flights": sum(r["flights"] for r in rs),
                "steps_mean": statistics.fmean(steps) if steps else None,
                "step_s_median": statistics.median(step_s) if step_s else None,
            }
        )
    idx: dict[tuple[str, str, str], dict[str, Any]] = {
        (p["dynamics"], p["mode"], p["policy"]): p for p in by_policy
    }
    ratios = []
    for dyn, mode in sorted({(d, m) for d, m, _ in idx}):
        for a, b in pairs:
            pa, pb = idx.get((dyn, mode, a)), idx.get((dyn, mode, b))
            if pa and pb:
                ratios.append(
                    {
                        "dynamics": dyn,
                        "mode": mode,
                        "a": a,
                        "b": b,
                        "ratio": _ratio(pa["pooled_sum"], pb["pooled_sum"]),
                        "margin_pooled_std": _margin(
                            groups[(dyn, mode, a)], groups[(dyn, mode, b)]
                        ),
                    }
                )
    dyn_ratios = []
    for mode, pol in sorted({(m, p) for _, m, p in idx}):
        kin, bul = idx.get(("kinematic", mode, pol)), idx.get(("pybullet", mode, pol))
        if kin and bul:
            dyn_ratios.append(
                {
                    "mode": mode,
                    "policy": pol,
                    "surface_seen": _ratio(bul["pooled_sum"], kin["pooled_sum"]),
                    "steps": _ratio(bul["steps_mean"], kin["steps_mean"]),
                    "step_s": _ratio(bul["step_s_median"], kin["step_s_median"]),
                }
            )
    return {"by_policy": by_policy, "ratios": ratios, "dynamics_ratios": dyn_ratios}
