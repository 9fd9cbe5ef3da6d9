"""One collision rule for a body: the flight and every pilot that checks its moves sweep
the same radius, and a pybullet drone flown by the pilots that check their moves by that
rule never touches the scene."""

from __future__ import annotations

import numpy as np
import pytest
from tiny_flights import tiny

from datafactory.flights.config import FlightsSection
from datafactory.flights.dynamics import CRAZYFLIE, sweep_radius_m
from datafactory.flights.fly import FlightSim, blocked_rule, fly_one, policy_slot
from datafactory.flights.motion import next_pose
from datafactory.flights.policies import Forward, MoveCheck, NextBestView, Teacher, make_policy
from datafactory.manifest import parse_manifest
from datafactory.pipeline import make_plan, prepare_scenes
from datafactory.seeding import Stage, rng_for


@pytest.fixture(scope="module")
def plan_of(tmp_path_factory):
    out = tmp_path_factory.mktemp("body")
    scenes = prepare_scenes(parse_manifest(tiny()), out)
    return lambda **flights: make_plan(
        parse_manifest(tiny(painted_samples=0, **flights)), out, scenes
    )


def _pilot(plan, sim, name: str):
    man = plan.manifest
    rng = rng_for(man.run.seed, Stage.FLIGHTS, sim.index, policy_slot(name))
    return make_policy(name, man, sim.renderer, rng, sim.mode)


@pytest.mark.parametrize("dynamics", ["kinematic", "pybullet"])
def test_every_pilot_that_checks_moves_uses_the_flights_rule(plan_of, dynamics):
    plan = plan_of(dynamics=dynamics)
    sim = FlightSim(plan, "3d", 0)
    try:
        obs = sim.reset()[0]
        radius = sweep_radius_m(plan.manifest.flights)
        assert sim.collider.radius_m == radius
        assert radius == (0.0 if dynamics == "kinematic" else 0.1 + CRAZYFLIE.tracking_bound_m)
        for name in ("teacher", "nbv", "forward"):
            pilot = _pilot(plan, sim, name)
            pilot.command(obs)
            check = pilot.check if isinstance(pilot, Teacher | Forward) else pilot
            assert isinstance(check, MoveCheck | NextBestView)
            c = check.collider
            assert c is not None and c.rule == sim.collider.rule, name
            assert c.radius_m == sim.collider.radius_m, name  # the same sweep
            np.testing.assert_array_equal(c.boxes, sim.collider.boxes)
        # forward-depth reads the depth camera alone, sweeping the same radius through it
        fd = _pilot(plan, sim, "forward-depth")
        assert isinstance(fd, Forward) and fd.check is None and fd.depth.radius_m == radius
    finally:
        sim.close()


def test_forward_never_commands_a_move_the_flights_rule_refuses(plan_of):
    """Step forward and forward-depth side by side from the same poses: forward's every
    command passes the flight's rule; forward-depth, which cannot see boxes, commands
    what forward would have refused at least once, and forward flies instead."""
    plan = plan_of(dynamics="kinematic", max_steps=40, stall_voxels=0)
    fc = plan.manifest.flights
    refused = 0
    for i in range(3):
        sim = FlightSim(plan, "3d", i)
        fwd, depth_only = _pilot(plan, sim, "forward"), _pilot(plan, sim, "forward-depth")
        try:
            obs = sim.reset()[0]
            while sim.end is None:
                cmd = blocked_rule(fwd.command(obs), obs, fc, sim.turning)
                alt = depth_only.command(obs)
                pose = sim.pose
                for c, mine in ((cmd, True), (alt, False)):
                    if c.goto_px is None:
                        continue
                    nxt = next_pose(pose, c, sim.intr, fc.step_m, 90.0, False)
                    ends = sim.collider.ends_flight(*sim.collider.check(pose.t, nxt.t))
                    if mine:
                        assert not ends
                    else:
                        refused += ends
                obs = sim.step(cmd).obs
            assert sim.end not in ("bbox", "contact")
        finally:
            sim.close()
    assert refused > 0


def test_pybullet_flights_of_the_checking_pilots_never_touch(plan_of):
    """The swept rule is what the body flies: under pybullet the teacher, nbv and forward
    fly without a contact or a box crossing, where the point's rule crashed them."""
    plan = plan_of(dynamics="pybullet", max_steps=15)
    for name in ("teacher", "nbv", "forward"):
        for i in range(2):
            f = fly_one(plan, "3d", name, i)
            assert f.summary["end"] not in ("bbox", "contact"), (name, i, f.summary["end"])
            assert f.summary["contacts"] == 0 and f.summary["bbox_crossings"] == 0


def test_a_kinematic_flight_sweeps_a_point():
    assert sweep_radius_m(FlightsSection()) == 0.0
    assert sweep_radius_m(FlightsSection(dynamics="pybullet", drone_radius_m=0.3)) == (
        pytest.approx(0.3 + CRAZYFLIE.tracking_bound_m)
    )


class _BlindModel:
    """A fake model pilot's network: Goto and Lookat at the centre pixel, and a predicted
    depth that shows nothing near (a model whose own check never fires)."""

    has_candidate_head = False

    def act(self, obs):
        c = np.array([obs.intr.cx, obs.intr.cy], np.float32)
        return c, c.copy()

    def blocked(self, obs):
        return False

    def depth_m(self, obs):
        return np.full(obs.depth_m.shape, 20.0, np.float32)


def test_the_depth_camera_layer_vetoes_what_the_camera_shows_in_the_way(plan_of, monkeypatch):
    """``model_safety = "depth-camera"``: the body's sweep through the depth camera's image
    (forward-depth's test) vetoes the model's move where the camera shows a surface in the
    way, whatever the model's own depth says; the model reads no depth for it."""
    import datafactory.flights.policies as pol
    from datafactory.camera import Intrinsics, Pose

    monkeypatch.setattr(pol, "load_model", lambda name: _BlindModel())
    plan = plan_of(dynamics="pybullet", model_checks_moves=True, model_safety="depth-camera")
    sim = FlightSim(plan, "3d", 0)
    try:
        pilot = _pilot(plan, sim, "model:/blind.pt")
        assert isinstance(pilot, pol.ModelPilot) and isinstance(pilot.safety, pol.CameraVeto)
        assert pilot.safety.check.radius_m == sweep_radius_m(plan.manifest.flights)
    finally:
        sim.close()
    intr = Intrinsics.from_fov(16, 12, 90.0)
    wall = np.full(intr.shape, 0.5, np.float32)  # the camera: a wall 0.5 m ahead
    far = np.full(intr.shape, 9.0, np.float32)
    for depth, vetoed in ((wall, True), (far, False)):
        obs = pol.Observation(np.zeros((*intr.shape, 3), np.uint8), depth, np.eye(4), intr, 0)
        centre = np.array([intr.cx, intr.cy], np.float32)
        assert pilot.safety.vetoes(obs, Pose(np.eye(4)), centre) is vetoed
        cmd = pilot.command(obs)  # its own depth says 20 m everywhere
        assert cmd.blocked is vetoed


@pytest.mark.parametrize("dynamics", ["kinematic", "pybullet"])
def test_the_safety_layer_vetoes_every_move_the_flights_rule_refuses(
    plan_of, dynamics, monkeypatch
):
    """``[flights] model_safety = "collider"``: a model pilot's every move passes the
    flight's own rule (the one the teacher, nbv and forward test with), so a model that
    sees nothing near never crashes; without the layer the same model crashes."""
    import datafactory.flights.policies as pol

    monkeypatch.setattr(pol, "load_model", lambda name: _BlindModel())
    ends = {}
    for safety in ("collider", "none"):
        plan = plan_of(
            dynamics=dynamics,
            max_steps=12,
            stall_voxels=0,
            model_checks_moves=True,
            model_safety=safety,
        )
        fc = plan.manifest.flights
        ends[safety] = []
        for i in range(3):
            sim = FlightSim(plan, "3d", i)
            pilot = _pilot(plan, sim, "model:/blind.pt")
            assert isinstance(pilot, pol.ModelPilot)
            assert (pilot.safety is not None) is (safety == "collider")
            try:
                obs = sim.reset()[0]
                while sim.end is None:
                    cmd = blocked_rule(pilot.command(obs), obs, fc, sim.turning)
                    if safety == "collider" and cmd.goto_px is not None:
                        nxt = next_pose(sim.pose, cmd, sim.intr, fc.step_m, 90.0, False)
                        assert not sim.collider.ends_flight(*sim.collider.check(sim.pose.t, nxt.t))
                    obs = sim.step(cmd).obs
                ends[safety].append(sim.end)
            finally:
                sim.close()
    assert not set(ends["collider"]) & {"bbox", "contact"}, ends
    assert set(ends["none"]) & {"bbox", "contact"}, ends
