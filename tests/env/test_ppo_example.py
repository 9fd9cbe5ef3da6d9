"""``examples/ppo_explore.py`` runs end to end (a few hundred env steps): the curve, the
model and every policy's score on the evaluation seeds, which no training env flew."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[2]


def test_ppo_example_trains_and_scores(tmp_path):
    out = tmp_path / "ppo"
    args = ["--out", str(out), "--scenes", str(tmp_path / "scenes"), "--timesteps", "256"]
    args += ["--num-envs", "2", "--max-steps", "4", "--eval-episodes", "2", "--no-teacher"]
    args += ["--torch-threads", "1"]
    done = subprocess.run(
        [sys.executable, str(ROOT / "examples" / "ppo_explore.py"), *args],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    res = json.loads((out / "results.json").read_text())
    assert res["train"]["env_steps"] >= 256
    assert set(res["scores"]) == {"ppo", "random", "forward"}
    for s in res["scores"].values():
        assert s["episodes"] == 2 and 0.0 < s["surface_seen_pct_mean"] <= 100.0
    assert res["eval"]["seeds"][0] >= res["settings"]["seed"] + res["settings"]["num_envs"]
    assert (out / "curve.png").stat().st_size > 0 and (out / "ppo.zip").is_file()
    rows = (out / "curve.csv").read_text().splitlines()
    assert rows[0] == "env_steps,r,l,surface_seen_pct" and len(rows) > 1
