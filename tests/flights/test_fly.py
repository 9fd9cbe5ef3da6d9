"""Test flights end to end on a tiny procedural scene: the protocol's rules, the seam,
determinism whatever the workers, resuming, and the one-line errors."""

from __future__ import annotations

import json
import math
import sys
import types
from pathlib import Path

import numpy as np
import pytest
from tiny_flights import tiny
from typer.testing import CliRunner

from datafactory.cli import app
from datafactory.flights import policies as pol
from datafactory.flights.driver import run_flights
from datafactory.flights.fly import flight_path, fly_one
from datafactory.flights.motion import Command
from datafactory.manifest import parse_manifest
from datafactory.pipeline import make_plan, prepare_scenes


@pytest.fixture(scope="module")
def plan_of(tmp_path_factory):
    """``plan_of(**flights)``: a plan over one tiny scene built once for the module."""
    out = tmp_path_factory.mktemp("fly")
    scenes = prepare_scenes(parse_manifest(tiny()), out)

    def make(**flights: object):
        return make_plan(parse_manifest(tiny(**flights)), out, scenes)

    return make


def test_stall_rule_ends_a_flight_after_stall_steps_poor_poses(plan_of):
    f = fly_one(plan_of(stall_voxels=10**9, stall_steps=3, max_steps=20), "3d", "nbv", 0)
    assert (f.summary["steps"], f.summary["end"]) == (3, "stall")
    f = fly_one(plan_of(stall_voxels=0, max_steps=4), "3d", "nbv", 0)
    assert (f.summary["steps"], f.summary["end"]) == (4, "max_steps")  # the oracle never collides


def test_2d_flights_stay_level_at_the_start_height(plan_of):
    for name in ("teacher", "random", "nbv"):
        f = fly_one(plan_of(max_steps=8), "2d", name, 0)
        R = f.poses[:, :3, :3]
        np.testing.assert_allclose(R[:, 2, 2], 0.0, atol=1e-9)  # optical axis horizontal
        np.testing.assert_allclose(R[:, 2, 1], -1.0, atol=1e-9)  # image y points down
        np.testing.assert_allclose(f.poses[:, 2, 3], f.poses[0, 2, 3], atol=1e-9)
        assert math.isclose(f.target[2], f.poses[0, 2, 3])


def test_every_policy_starts_from_the_same_pose_toward_the_same_target(plan_of):
    p = plan_of(max_steps=2)
    flights = {(m, n): fly_one(p, m, n, 1) for m in ("3d", "2d") for n in pol.POLICIES}
    starts = {k: f.poses[0] for k, f in flights.items()}
    for (m, _), s in starts.items():
        np.testing.assert_array_equal(s, starts[(m, "teacher")])
        np.testing.assert_array_equal(flights[(m, _)].target, flights[(m, "teacher")].target)
    np.testing.assert_array_equal(starts[("3d", "nbv")][:3, 3], starts[("2d", "nbv")][:3, 3])
    assert not np.array_equal(fly_one(p, "3d", "teacher", 2).poses[0], starts[("3d", "teacher")])


def test_a_flight_ends_on_the_move_that_collides(plan_of):
    f = fly_one(plan_of(max_steps=30), "3d", "random", 0)
    s = f.summary
    assert s["end"] == "bbox" and s["collision"] and s["bbox_crossings"] >= 1
    assert len(f.goto) == s["steps"] + 1 == len(f.poses)  # the last command was not flown


def test_teacher_exposes_more_than_random(plan_of):
    """Fixed seed, ten flights each, in both modes: the labeller's Goto/Lookat pixels see more
    new voxels per pose and more of the surface than random pixels."""
    p = plan_of(max_steps=30, painted_samples=0)
    for mode in ("3d", "2d"):
        got = {}
        for name in ("teacher", "random"):
            rows = [fly_one(p, mode, name, i).summary for i in range(10)]
            per_pose = [r["new_voxels_per_pose"] for r in rows if r["new_voxels_per_pose"]]
            got[name] = (np.mean(per_pose), np.mean([r["surface_seen_pct"] for r in rows]))
        assert got["teacher"][0] > 1.5 * got["random"][0], (mode, got)
        assert got["teacher"][1] > 1.5 * got["random"][1], (mode, got)


class Still:
    """A test pilot: turns 10 degrees left in place, every step."""

    def command(self, obs: pol.Observation) -> Command:
        return Command(None, None, math.radians(10.0))


def test_a_new_policy_is_one_registry_line(plan_of, monkeypatch):
    monkeypatch.setitem(pol.POLICIES, "still", lambda man, r, rng, mode, parts: Still())
    f = fly_one(plan_of(max_steps=5, stall_voxels=0), "3d", "still", 0)
    assert f.summary["steps"] == 5 and np.isnan(f.goto).all()
    np.testing.assert_allclose(f.poses[:, :3, 3], np.broadcast_to(f.poses[0, :3, 3], (6, 3)))
    np.testing.assert_allclose(f.yaw_rad, math.radians(10.0))


def test_model_policies_need_a_checkpoint_and_the_train_extra(tmp_path, monkeypatch):
    with pytest.raises(pol.PolicyError, match="no checkpoint file"):
        pol.resolve_policy(f"model:{tmp_path / 'missing.pt'}")
    ckpt = tmp_path / "gotonet.pt"
    ckpt.write_bytes(b"x")
    monkeypatch.setitem(__import__("sys").modules, "datafactory.train.policy", None)
    with pytest.raises(pol.PolicyError, match=r"datafactory\[train\]"):
        pol.resolve_policy(f"model-gt-depth:{ckpt}")
    with pytest.raises(pol.PolicyError, match="unknown policy"):
        pol.resolve_policy("teachr")
    assert pol.model_spec(f"model-gt-depth:{ckpt}") == (str(ckpt), "gt")
    assert pol.model_spec(f"model:{ckpt}") == (str(ckpt), "predicted")


def test_a_model_policy_flies_through_the_seam(plan_of, tmp_path, monkeypatch):
    """``model-gt-depth:PATH`` builds ``datafactory.train.policy.ModelPolicy(path, depth="gt")``
    once per process and flies its pixels; a checkpoint that fails to load is one line."""
    calls = []

    class ModelPolicy:
        def __init__(self, path: str, depth: str = "predicted") -> None:
            if Path(path).name == "broken.pt":
                raise RuntimeError("size mismatch for head.weight\n(a long torch message)")
            calls.append((path, depth))

        def act(self, obs: pol.Observation) -> tuple[np.ndarray, np.ndarray]:
            c = np.array([obs.intr.cx, obs.intr.cy], np.float32)
            return c, c

        def blocked(self, obs: pol.Observation) -> bool:  # its head fires at the 3rd step
            return obs.step == 2

        def depth_m(self, obs: pol.Observation) -> np.ndarray:
            return np.full(obs.depth_m.shape, 5.0, np.float32)  # open space: moves pass

    module = types.ModuleType("datafactory.train.policy")
    module.ModelPolicy = ModelPolicy  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "datafactory.train.policy", module)
    ckpt = tmp_path / "gotonet.pt"
    ckpt.write_bytes(b"weights")
    name = pol.resolve_policy(f"model-gt-depth:{ckpt}")
    f = fly_one(plan_of(max_steps=3), "3d", name, 0)
    assert calls == [(str(ckpt.resolve()), "gt")]
    centre = np.broadcast_to(np.array([31.5, 23.5], np.float32), f.goto[:2].shape)
    np.testing.assert_array_equal(f.goto[:2], centre)
    # where the head fires the model turns in place, as the teacher does
    assert f.blocked.tolist() == [False, False, True] and np.isnan(f.goto[2]).all()
    np.testing.assert_array_equal(f.poses[3, :3, 3], f.poses[2, :3, 3])
    (tmp_path / "broken.pt").write_bytes(b"x")
    with pytest.raises(
        pol.PolicyError,
        match=r"cannot load the model: RuntimeError: size mismatch for head.weight$",
    ):
        pol.resolve_policy(f"model:{tmp_path / 'broken.pt'}")


def _manifest(folder: Path, **flights: object) -> Path:
    """The tiny manifest as a TOML file, with these ``[flights]`` settings."""
    text = (
        "[run]\nseed = 1\n[scenes]\ncount = 1\n[scenes.procedural]\nrooms_x = 1\nrooms_y = 2\n"
        '[camera]\nwidth = 64\nheight = 48\n[labels]\nmethod = "geometric"\n[flights]\n'
        + "\n".join(f"{k} = {json.dumps(v)}" for k, v in flights.items())
        + "\n"
    )
    folder.mkdir(parents=True, exist_ok=True)
    p = folder / "flights.toml"
    p.write_text(text)
    return p


FLOWN = (
    "poses",
    "goto",
    "lookat",
    "yaw_rad",
    "blocked",
    "new_voxels",
    "new_surface",
    "new_painted",
    "target",
    "end",
)


def _arrays(out: Path, man, names) -> dict:
    got = {}
    for m in man.flights.modes:
        for n in names:
            for i in range(man.flights.count):
                with np.load(flight_path(out, m, n, i)) as z:
                    got[(m, n, i)] = {k: z[k] for k in (*FLOWN, "summary", "key")}
    return got


def test_identical_trajectories_in_process_and_on_two_workers_and_resume(tmp_path):
    flights = {"count": 2, "max_steps": 6, "policies": ["teacher", "nbv", "random", "forward"]}
    man = parse_manifest(tiny(**flights))
    a = run_flights(man, tmp_path / "a", workers=0)
    b = run_flights(man, tmp_path / "b", workers=2)
    assert a["made"] == b["made"] == 16 and a["kept"] == 0
    fa, fb = (
        _arrays(tmp_path / "a", man, flights["policies"]),
        _arrays(tmp_path / "b", man, flights["policies"]),
    )
    for k in fa:
        for name in FLOWN:
            np.testing.assert_array_equal(fa[k][name], fb[k][name], err_msg=f"{k} {name}")
        sa, sb = json.loads(str(fa[k]["summary"])), json.loads(str(fb[k]["summary"]))
        for t in ("policy_s", "sim_s", "step_s"):
            sa.pop(t), sb.pop(t)
        assert sa == sb
    # flights.json: the table per mode and policy, the paper's figures beside it
    rec = json.loads((tmp_path / "a" / "flights.json").read_text())
    assert set(rec["modes"]) == {"3d", "2d"}
    row = rec["modes"]["3d"]["policies"]["teacher"]
    assert row["flights"] == 2 and {"mean", "std"} <= set(row["new_voxels_per_pose"])
    assert {"surface_seen_pct", "min_distance_to_target_m", "steps", "step_s", "collisions"} <= set(
        row
    )
    assert rec["modes"]["3d"]["paper"]["gotonet"]["new_voxels_per_pose"]["mean"] == 961.93
    page = (tmp_path / "a" / "report" / "index.html").read_text()
    assert page.count("data:image/png;base64,") >= 10 and "Learn-to-Score" in page

    # Resume: a lost flight is flown again, the others are kept; the result is the same.
    lost = flight_path(tmp_path / "a", "2d", "random", 1)
    lost.unlink()
    stale = lost.with_name(f".{lost.name}.tmp-123-deadbeef")  # a write a kill interrupted
    stale.write_bytes(b"half")
    c = run_flights(man, tmp_path / "a", workers=0)
    assert (c["made"], c["kept"]) == (1, 15) and not stale.exists()
    with np.load(lost) as z:
        np.testing.assert_array_equal(z["poses"], fa[("2d", "random", 1)]["poses"])
    # Another [flights] setting a flight depends on: every flight again.
    man2 = parse_manifest(tiny(**{**flights, "max_steps": 5}))
    d = run_flights(man2, tmp_path / "a", workers=0, policies=["random"], n_flights=1)
    assert (d["made"], d["kept"]) == (2, 0)


def test_cli_errors_are_one_line(tmp_path):
    man = _manifest(tmp_path, count=1, max_steps=2)
    runner = CliRunner()
    for args, expect in (
        (["--policy", "teachr"], "unknown policy"),
        (["--policy", f"model:{tmp_path / 'nope.pt'}"], "no checkpoint file"),
    ):
        res = runner.invoke(
            app, ["fly", str(man), "--out", str(tmp_path / "o"), "--workers", "0", *args]
        )
        lines = [ln for ln in res.output.splitlines() if ln.strip()]
        assert res.exit_code == 2 and len(lines) == 1 and expect in lines[0], res.output
        assert not (tmp_path / "o").exists()
    bad = tmp_path / "bad.toml"
    bad.write_text("[flights]\nmodes = ['3d', '4d']\n")
    res = runner.invoke(app, ["fly", str(bad), "--out", str(tmp_path / "o")])
    assert res.exit_code == 2 and "[flights].modes[1]" in res.output, res.output
    # A dataset's OUT is never a flights OUT.
    ds = tmp_path / "dataset"
    ds.mkdir()
    (ds / "run.json").write_text(json.dumps({"manifest_hash": "x", "manifest": {}}))
    res = runner.invoke(app, ["fly", str(man), "--out", str(ds), "--workers", "0"])
    assert res.exit_code == 2 and "dataset" in res.output, res.output


def test_cli_flies_and_reports(tmp_path):
    man = _manifest(tmp_path, count=1, max_steps=3, modes=["2d"])
    out = tmp_path / "o"
    res = CliRunner().invoke(
        app,
        [
            "fly",
            str(man),
            "--out",
            str(out),
            "--workers",
            "0",
            "--policy",
            "forward",
            "--policy",
            "random",
        ],
    )
    assert res.exit_code == 0, res.output
    assert "2d forward: 1 flights" in res.output and (out / "report" / "index.html").is_file()
    assert sorted(p.name for p in (out / "flights" / "2d").iterdir()) == ["forward", "random"]
    res = CliRunner().invoke(
        app,
        ["fly", str(man), "--out", str(out), "--workers", "0", "--policy", "forward", "--force"],
    )
    assert res.exit_code == 0 and "1 flights flown, 0 kept" in res.output, res.output
    assert not (out / "flights" / "2d" / "random").exists()  # --force removed what fly wrote


def test_report_says_how_pilots_checked_their_moves():
    from datafactory.flights.report import checks_paragraph

    modes = {"3d": {"policies": {"teacher": {}, "model:m.pt": {}}}}
    fs = {
        "teacher_checks_moves": True,
        "model_checks_moves": True,
        "model_check_radius_m": 0.3,
        "model_check_margin_m": 0.0,
        "model_goto": "regressed",
    }
    line = checks_paragraph(fs, modes)
    assert "the teacher tests its moves" in line
    assert "swept radius 0.3 m, margin 0 m" in line and "regressed" in line
    off = checks_paragraph({**fs, "model_checks_moves": False}, modes)
    assert "a model pilot does not check its moves" in off
    # no model pilot flown: nothing said about one
    assert "model pilot" not in checks_paragraph(fs, {"3d": {"policies": {"teacher": {}}}})
    assert "teacher-map" not in line  # said only where it flew
    # a drone's body: the model's sweep is at least the body's (0.1 m + the tracking
    # bound), whatever its own radius; the safety layer is said where it vetoes
    drone = {**fs, "model_check_radius_m": 0.0, "dynamics": "pybullet", "drone_radius_m": 0.1}
    assert "swept radius 0.15 m" in checks_paragraph(drone, modes)
    assert "safety layer" not in checks_paragraph(drone, modes)
    assert "collision rule vetoes" in checks_paragraph({**drone, "model_safety": "collider"}, modes)
    camera = checks_paragraph({**drone, "model_safety": "depth-camera"}, modes)
    assert "depth camera's image vetoes its moves (the safety layer)" in camera
    both = checks_paragraph(fs, {"3d": {"policies": {"forward": {}, "forward-depth": {}}}})
    assert "nbv and forward test theirs by the same rule" in both
    assert "forward-depth tests its moves on the depth camera alone" in both
    tm = checks_paragraph(fs, {"2d": {"policies": {"teacher": {}, "teacher-map": {}}}})
    assert "teacher-map flies the teacher's labels, and turns in place" in tm


def test_the_qa_page_says_how_the_commands_were_flown():
    from datafactory.flights.report import dynamics_paragraph

    assert "kinematic" in dynamics_paragraph({"dynamics": "kinematic"})
    line = dynamics_paragraph({"dynamics": "pybullet", "drone_radius_m": 0.2, "max_speed_mps": 1.5})
    assert "sphere body of 0.2 m" in line and "1.5 m/s" in line
    assert "sweeps 0.25 m" in line  # the body plus the 0.05 m tracking bound
