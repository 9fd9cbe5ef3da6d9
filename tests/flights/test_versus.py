"""The comparison ``fly`` prints under each mode's table: the teacher beside the oracles
(a share of each) and the blind baselines (a margin in their standard deviations)."""

from __future__ import annotations

from datafactory.flights.metrics import versus


def _row(mean: float, std: float) -> dict:
    return {"surface_seen_pct": {"mean": mean, "std": std}}


def test_versus_names_both_oracles_and_each_baselines_margin_in_its_std():
    rows = {
        "teacher": _row(30.0, 5.0),
        "nbv": _row(40.0, 6.0),
        "nbv-moves": _row(28.0, 4.0),
        "random": _row(4.0, 2.0),
        "forward": _row(20.0, 8.0),
    }
    lines = versus(rows)
    assert lines[0] == "teacher sees 75% of what nbv (the oracle) sees"
    assert lines[1].startswith("teacher sees 107% of what nbv-moves")
    assert lines[2] == "teacher +26.00 points over random (+13.0 of its std)"
    assert lines[3] == "teacher +10.00 points over forward (+1.2 of its std)"


def test_versus_says_nothing_of_policies_that_did_not_fly():
    assert versus({"random": _row(4.0, 2.0)}) == []
    assert versus({"teacher": _row(30.0, 5.0), "forward": _row(20.0, 0.0)}) == [
        "teacher +10.00 points over forward (its std is 0)"
    ]
