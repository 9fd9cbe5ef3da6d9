"""``[flights] dynamics``: the pybullet drone against scenes made for it (a wall ahead, an
open room), its tilt, its determinism whatever the workers, and poses with a body."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import box_room, cam_pose, room_with_box
from tiny_flights import tiny

from datafactory.camera import Pose
from datafactory.flights.config import FlightsSection
from datafactory.flights.driver import run_flights
from datafactory.flights.dynamics import (
    CRAZYFLIE,
    DYNAMICS,
    MIN_JERK_PEAK_ACCEL,
    MIN_JERK_PEAK_RATE,
    Kinematic,
    PybulletDrone,
    body_rotation,
    flight_collider,
    limit_thrust,
    make_dynamics,
    min_jerk,
    move_duration_s,
    sweep_radius_m,
)
from datafactory.flights.fly import FlightSim, flight_path
from datafactory.flights.motion import Collider, Command, object_boxes, yaw_matrix
from datafactory.manifest import PosesSection, parse_manifest
from datafactory.pipeline import make_plan, prepare_scenes
from datafactory.render import make_renderer
from datafactory.stages.poses import body_clear, sample_poses

RADIUS_M = 0.1


def _drone(scene, start: Pose, rule: str = "bbox") -> tuple[PybulletDrone, object]:
    r = make_renderer("raycast", scene, threads=1)
    fc = FlightsSection(dynamics="pybullet", drone_radius_m=RADIUS_M, collision=rule)
    drone = make_dynamics(r, fc)
    assert isinstance(drone, PybulletDrone) and drone.body_radius_m == RADIUS_M
    drone.start(
        start, Collider.for_start(r, object_boxes(scene.vertices, scene.faces), start.t, rule, 0.0)
    )
    return drone, r


def _to(pose: Pose, point, yaw_rad: float = 0.0) -> Pose:
    T = pose.T_world_cam.copy()
    T[:3, :3] = yaw_matrix(yaw_rad) @ pose.R
    T[:3, 3] = point
    return Pose(T)


def test_a_flight_across_an_open_room_arrives_within_the_tolerance():
    start = cam_pose([1.5, 2.0, 1.5], yaw=0.0)
    drone, _ = _drone(box_room(), start)
    try:
        goal = _to(start, [2.5, 2.3, 1.2], math.radians(40.0))
        mv = drone.move(start, goal)
        assert mv.arrived and not mv.contact and not mv.bbox
        assert np.linalg.norm(mv.pose.t - goal.t) < CRAZYFLIE.arrive_m
        length = float(np.linalg.norm(goal.t - start.t))
        fc = FlightsSection()
        duration = move_duration_s(
            length,
            math.radians(40.0),
            fc.max_speed_mps,
            fc.max_accel_mps2,
            math.radians(CRAZYFLIE.max_yaw_rate_dps),
        )
        # it arrived soon after its reference ended, not on the timeout
        assert duration * CRAZYFLIE.rate_hz <= mv.physics_steps
        assert mv.physics_steps < (duration + 0.5) * CRAZYFLIE.rate_hz
        # the camera looks where the command turned it, within the yaw tolerance and a
        # small tilt (the body still holds some thrust off the vertical)
        cos = float(mv.pose.R[:, 2] @ goal.R[:, 2])
        assert math.degrees(math.acos(min(cos, 1.0))) < 5.0
        assert np.all(np.linalg.norm(np.diff(mv.path_m, axis=0), axis=1) < 0.05)  # 240 Hz
    finally:
        drone.close()


def _segment_distance(points: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    d = b - a
    L2 = float(d @ d)
    t = np.clip((points - a) @ d / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(points))
    return np.linalg.norm(points - (a + t[:, None] * d), axis=1)


def test_the_minimum_jerk_profile_has_its_documented_peaks():
    T = 1.7
    t = np.linspace(0.0, T, 20001)
    s, ds, d2s = np.array([min_jerk(x, T) for x in t]).T
    assert s[0] == 0.0 and s[-1] == pytest.approx(1.0) and ds[0] == 0.0 and d2s[0] == 0.0
    assert np.all(np.diff(s) >= 0)  # never back, never beyond: no overshoot in the reference
    assert ds.max() == pytest.approx(MIN_JERK_PEAK_RATE / T, rel=1e-6)
    assert d2s.max() == pytest.approx(MIN_JERK_PEAK_ACCEL / T**2, rel=1e-4)
    # the derivatives are the profile's (finite differences)
    np.testing.assert_allclose(np.gradient(s, t)[100:-100], ds[100:-100], atol=1e-4)
    assert min_jerk(T + 1.0, T) == (1.0, 0.0, 0.0)


@pytest.mark.parametrize(("speed", "accel"), [(2.0, 3.0), (3.0, 5.0)])
def test_the_body_tracks_its_reference_within_the_documented_bound(speed, accel):
    """Moves of every direction and length, turns among them and yaw-only moves: the body
    never leaves the reference segment by more than ``tracking_bound_m``, ends within
    ``arrive_m`` of the commanded point, and keeps the speed and acceleration limits (up
    to what tracking adds)."""
    start = cam_pose([3.0, 2.0, 1.5], yaw=0.0)
    fc = FlightsSection(dynamics="pybullet", max_speed_mps=speed, max_accel_mps2=accel)
    r = make_renderer("raycast", box_room(), threads=1)
    drone = make_dynamics(r, fc)
    drone.start(start, flight_collider(r, fc, start.t))
    rng = np.random.default_rng(11)
    pose, worst, dt = start, 0.0, 1.0 / CRAZYFLIE.rate_hz
    try:
        for i in range(30):
            u = rng.normal(size=3)
            length = 0.0 if i % 5 == 0 else rng.uniform(0.05, 1.5)
            goal = np.clip(pose.t + length * u / np.linalg.norm(u), [1, 1, 0.5], [5, 3, 2.5])
            mv = drone.move(pose, _to(pose, goal, rng.uniform(-1.6, 1.6)))
            assert mv.arrived and not mv.contact and not mv.bbox
            worst = max(worst, float(_segment_distance(mv.path_m, mv.path_m[0], goal).max()))
            assert np.linalg.norm(mv.path_m[-1] - goal) < CRAZYFLIE.arrive_m
            v = np.diff(mv.path_m, axis=0) / dt
            assert np.linalg.norm(v, axis=1).max() < speed * 1.05
            pose = mv.pose
    finally:
        drone.close()
    assert worst <= CRAZYFLIE.tracking_bound_m
    assert sweep_radius_m(fc) == fc.drone_radius_m + CRAZYFLIE.tracking_bound_m
    assert sweep_radius_m(FlightsSection()) == 0.0  # kinematic: the paper's point


def test_a_turn_in_place_is_a_yaw_only_move():
    start = cam_pose([3.0, 2.0, 1.5], yaw=0.0)
    drone, _ = _drone(box_room(), start)
    try:
        mv = drone.move(start, _to(start, start.t, math.radians(90.0)))
        assert mv.arrived and not mv.contact
        assert np.linalg.norm(mv.path_m - start.t, axis=1).max() < 0.01
        yaw = math.degrees(math.atan2(mv.pose.R[1, 2], mv.pose.R[0, 2]))
        assert yaw == pytest.approx(90.0, abs=CRAZYFLIE.arrive_deg + 0.5)
        # the reference's yaw rate stays within the limit: a 90 degree turn takes its time
        assert mv.physics_steps * (1.0 / CRAZYFLIE.rate_hz) >= 1.875 * 0.5 / 1.0 * 0.99
    finally:
        drone.close()


def test_a_move_the_swept_rule_clears_never_touches_and_one_it_refuses_would():
    """The one collision rule against the body: a move past the box at the body's radius
    plus the tracking bound (and a centimetre) is cleared by the rule and flown by the
    body without contact; a move whose body would graze the box is refused by the rule
    and touches in pybullet."""
    fc = FlightsSection(dynamics="pybullet", drone_radius_m=RADIUS_M)
    sweep = sweep_radius_m(fc)
    scene = room_with_box()  # box [2.5, 3.5] x [1.5, 2.5] x [0, 2]
    for gap, touches in ((sweep + 0.015, False), (RADIUS_M * 0.6, True)):
        start = cam_pose([2.0, 1.5 - gap, 1.0])
        r = make_renderer("raycast", scene, threads=1)
        rule = flight_collider(
            r, FlightsSection(collision="contact", **fc.model_dump(exclude={"collision"})), start.t
        )
        drone = make_dynamics(r, fc)
        drone.start(start, rule)
        try:
            goal = start.t + np.array([2.0, 0.0, 0.0])  # along the box's side, y = 1.5 - gap
            assert rule.check(start.t, goal)[1] is touches
            mv = drone.move(start, _to(start, goal))
            assert mv.contact is touches
        finally:
            drone.close()


def test_a_flight_into_a_wall_ends_by_pybullet_contact():
    start = cam_pose([5.2, 2.0, 1.5])  # 0.8 m from the wall at x = 6
    drone, _ = _drone(box_room(), start)
    try:
        mv = drone.move(start, _to(start, [6.5, 2.0, 1.5]))  # 0.5 m beyond it
        assert mv.contact and not mv.arrived
        # it stopped where the sphere touches the wall: its centre a radius away
        assert 6.0 - mv.pose.t[0] == pytest.approx(RADIUS_M, abs=0.01)
        assert not mv.bbox  # the room encloses the start: its box is no obstacle
    finally:
        drone.close()


def test_a_flight_toward_an_obstacle_crosses_its_box_or_touches_it():
    """The body meets the box in the middle of the room; a point's segment test would
    cross it too."""
    start = cam_pose([1.5, 2.0, 1.0])
    drone, _ = _drone(room_with_box(), start)  # box [2.5, 3.5] x [1.5, 2.5] x [0, 2]
    try:
        mv = drone.move(start, _to(start, [3.0, 2.0, 1.0]))
        assert mv.contact and mv.pose.t[0] == pytest.approx(2.5 - RADIUS_M, abs=0.01)
    finally:
        drone.close()


def test_the_camera_rides_on_the_body():
    # hover: the camera is the mount, turned by the yaw
    R = body_rotation(np.array([0.0, 0.0, 1.0]), 0.7)
    np.testing.assert_allclose(R, yaw_matrix(0.7), atol=1e-12)
    # accelerating toward +x: the body leans into it (z tilts toward +x), x stays level-ish
    f = limit_thrust(np.array([0.3, 0.0, 0.2646]), CRAZYFLIE.max_thrust_n)
    R = body_rotation(f / np.linalg.norm(f), 0.0)
    assert R[0, 2] > 0.5 and abs(R[1, 2]) < 1e-12
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    # the thrust limit: vertical first, then what is left sideways
    big = limit_thrust(np.array([5.0, 0.0, 0.2646]), CRAZYFLIE.max_thrust_n)
    assert np.linalg.norm(big) == pytest.approx(CRAZYFLIE.max_thrust_n)
    assert big[2] == pytest.approx(0.2646)
    assert limit_thrust(np.array([0.0, 0.0, -1.0]), 1.0)[2] == 0.0  # rotors only push


def test_a_pybullet_flight_captures_the_tilt_of_its_moves(plan_of):
    sim = FlightSim(plan_of(dynamics="pybullet", max_steps=3, stall_voxels=0), "2d", 0)
    try:
        sim.reset()
        level = sim.pose.R.copy()
        c = np.array([sim.intr.cx, sim.intr.cy], np.float32)
        r = sim.step(Command.pixels(c, c))
        assert r.end is None and sim.physics_steps > 0
        # a 2D flight's camera is level only up to the body's tilt
        tilt = math.degrees(math.acos(min(1.0, float(sim.pose.R[:, 1] @ level[:, 1]))))
        assert 0.0 < tilt < 10.0
        # the flight's collision rule sweeps the body plus the tracking bound
        assert sim.collider.radius_m == sweep_radius_m(sim.fc) > sim.fc.drone_radius_m
    finally:
        sim.close()


def test_the_registry_names_both_dynamics():
    assert set(DYNAMICS) == {"kinematic", "pybullet"}
    assert FlightsSection().dynamics == "kinematic"
    r = make_renderer("raycast", box_room(), threads=1)
    assert isinstance(make_dynamics(r, FlightsSection()), Kinematic)


@pytest.fixture(scope="module")
def plan_of(tmp_path_factory):
    out = tmp_path_factory.mktemp("dyn")
    scenes = prepare_scenes(parse_manifest(tiny()), out)
    return lambda **flights: make_plan(parse_manifest(tiny(**flights)), out, scenes)


def test_pybullet_flights_are_the_same_in_process_and_on_two_workers(tmp_path):
    flights = {"count": 2, "max_steps": 5, "policies": ["teacher", "random"], "modes": ["3d"]}
    man = parse_manifest(tiny(dynamics="pybullet", **flights))
    run_flights(man, tmp_path / "a", workers=0)
    run_flights(man, tmp_path / "b", workers=2)
    for policy in flights["policies"]:
        for i in range(2):
            with (
                np.load(flight_path(tmp_path / "a", "3d", policy, i)) as a,
                np.load(flight_path(tmp_path / "b", "3d", policy, i)) as b,
            ):
                for k in ("poses", "goto", "new_voxels", "end"):
                    np.testing.assert_array_equal(a[k], b[k], err_msg=f"{policy} {i} {k}")


def test_poses_with_a_body_never_intersect_it(rng):
    r = make_renderer("raycast", room_with_box(), threads=1)
    body = PosesSection(clearance_m=0.1, body_radius_m=0.6)
    draws = sample_poses(r, r.scene.bounds, body, 64, rng)
    assert body_clear(r, draws.poses[:, :3, 3], 0.6).all()
    assert r.distance(draws.poses[:, :3, 3]).min() >= 0.6
    # a body within the clearance changes no pose
    a = sample_poses(r, r.scene.bounds, PosesSection(), 16, np.random.default_rng(3))
    b = sample_poses(
        r, r.scene.bounds, PosesSection(body_radius_m=0.2), 16, np.random.default_rng(3)
    )
    np.testing.assert_array_equal(a.poses, b.poses)
    assert PosesSection().with_body(0.1).free_m == PosesSection().free_m == 0.3


def test_a_pybullet_flight_starts_clear_of_its_body(plan_of):
    """A body larger than the clearance: the start keeps the body's radius (the pose
    sampler's check); the manifest hash does not see [poses] body_radius_m at 0."""
    sim = FlightSim(plan_of(dynamics="pybullet", drone_radius_m=0.45), "3d", 0)
    try:
        assert body_clear(sim.renderer, sim.pose.t[None], 0.45)[0]
    finally:
        sim.close()
    assert parse_manifest({}).hash() == parse_manifest({"poses": {"body_radius_m": 0.0}}).hash()
    assert parse_manifest({}).hash() != parse_manifest({"poses": {"body_radius_m": 0.4}}).hash()


def test_pybullet_worlds_of_one_scene_leak_nothing_per_flight():
    """pybullet keeps every vertex list ``createCollisionShape`` is given: the lists are
    made once per scene, so flight after flight in one scene adds no objects."""
    import gc

    r = make_renderer("raycast", room_with_box(), threads=1)
    fc = FlightsSection(dynamics="pybullet")
    start = cam_pose([1.0, 1.0, 1.0])
    counts = []
    for _ in range(6):
        d = make_dynamics(r, fc)
        d.start(start, flight_collider(r, fc, start.t))
        d.close()
        del d
        gc.collect()
        counts.append(len(gc.get_objects()))
    assert counts[-1] <= counts[1] + 20, counts
