"""The flights' and the environment's observation with ``[camera.noise]``: off, it is the
render; on, the pilot reads the noisy view while the metrics keep measuring the exact
one, the same bytes on 0 and 2 workers; the optional ``state`` key is the body's motion."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from tiny_flights import TINY, tiny

from datafactory.env import ExplorationEnv
from datafactory.flights.driver import run_flights
from datafactory.flights.fly import FlightSim, flight_path, fly_one
from datafactory.manifest import parse_manifest
from datafactory.pipeline import make_plan, prepare_scenes

NOISE = {"depth": True, "rgb": True, "exposure_s": 0.05}


def noisy(**flights: object) -> dict:
    m = tiny(**flights)
    return {**m, "camera": {**TINY["camera"], "noise": NOISE}}


@pytest.fixture(scope="module")
def out(tmp_path_factory):
    folder = tmp_path_factory.mktemp("sensor")
    prepare_scenes(parse_manifest(tiny()), folder)
    return folder


def _plan(m: dict, out):
    man = parse_manifest(m)
    return make_plan(man, out, prepare_scenes(man, out))


def test_noise_off_the_pilot_sees_the_render_and_flies_todays_flight(out):
    sim = FlightSim(_plan(tiny(max_steps=4), out), "3d", 0)
    obs = sim.reset()[0]
    frame = sim.renderer.render(sim.intr, sim.pose)
    assert np.array_equal(obs.rgb, frame.rgb) and np.array_equal(obs.depth_m, frame.depth_m)
    sim.close()
    # parameters of models that are off change nothing: the same flight, the same key
    off = tiny(max_steps=4)
    off["camera"] = {**TINY["camera"], "noise": {"depth_sigma0_m": 0.05, "rgb_read_noise_e": 9.0}}
    assert parse_manifest(off).hash() == parse_manifest(tiny(max_steps=4)).hash()
    a = fly_one(_plan(tiny(max_steps=4), out), "3d", "nbv", 0)
    b = fly_one(_plan(off, out), "3d", "nbv", 0)
    assert a.poses.tobytes() == b.poses.tobytes()
    assert np.array_equal(a.new_surface, b.new_surface)


def test_a_noisy_capture_is_seen_by_the_pilot_and_not_by_the_metrics(out):
    clean = FlightSim(_plan(tiny(max_steps=4), out), "3d", 1)
    sim = FlightSim(_plan(noisy(max_steps=4), out), "3d", 1)
    o0, *counts0 = clean.reset()
    o1, *counts1 = sim.reset()
    assert counts0 == counts1  # the map and the probes read the exact depth
    assert not np.array_equal(o0.rgb, o1.rgb) and not np.array_equal(o0.depth_m, o1.depth_m)
    hit = (o0.depth_m > 0) & (o1.depth_m > 0)
    assert np.abs(o1.depth_m[hit] - o0.depth_m[hit]).max() < 0.5  # mm to cm, not metres
    again = FlightSim(_plan(noisy(max_steps=4), out), "3d", 1)
    o2 = again.reset()[0]  # the same capture, the same noisy bytes
    assert np.array_equal(o1.rgb, o2.rgb) and np.array_equal(o1.depth_m, o2.depth_m)
    for s in (clean, sim, again):
        s.close()


def test_noisy_flights_are_the_same_in_process_and_on_two_workers(tmp_path):
    flights = {"count": 2, "max_steps": 5, "policies": ["nbv", "forward"], "modes": ["3d"]}
    man = parse_manifest(noisy(**flights))
    a = run_flights(man, tmp_path / "a", workers=0)
    b = run_flights(man, tmp_path / "b", workers=2)
    assert a["made"] == b["made"] == 4
    for policy in flights["policies"]:
        for i in range(2):
            with (
                np.load(flight_path(tmp_path / "a", "3d", policy, i)) as za,
                np.load(flight_path(tmp_path / "b", "3d", policy, i)) as zb,
            ):
                for k in ("poses", "goto", "lookat", "new_surface"):
                    np.testing.assert_array_equal(za[k], zb[k], err_msg=f"{policy} {i} {k}")
                assert str(za["key"]) == str(zb["key"])
                sa = json.loads(str(za["summary"]))
                assert sa["end"] == json.loads(str(zb["summary"]))["end"]
    # a noisy flight is another flight than a clean one: its key differs
    clean = parse_manifest(tiny(**flights))
    assert clean.hash() != man.hash()


def test_the_state_key_is_the_bodys_velocity_and_passes_the_checker(out):
    env = ExplorationEnv(tiny(max_steps=6, dynamics="pybullet"), out=out, state=True, noise=NOISE)
    try:
        assert env.observation_space["state"].shape == (4,)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            check_env(env)
        obs, _ = env.reset(seed=0)
        assert obs["state"].dtype == np.float32 and np.array_equal(obs["state"], np.zeros(4))
        assert env.observation_space.contains(obs)
        moved = False
        for _ in range(3):
            obs, _, term, trunc, info = env.step(np.array([31.5, 23.5, 31.5, 23.5], np.float32))
            if info["end"] in ("bbox", "contact"):
                break
            assert env.sim is not None
            want = np.append(env.sim.velocity_mps, env.sim.yaw_rate_rps).astype(np.float32)
            np.testing.assert_array_equal(obs["state"], want)
            moved |= bool(np.any(obs["state"] != 0))
            if term or trunc:
                break
        assert moved  # pybullet flies a body: it is moving when the view is taken
    finally:
        env.close()
    kin = ExplorationEnv(tiny(max_steps=3), out=out, state=True)
    try:
        kin.reset(seed=0)
        obs = kin.step(np.array([31.5, 23.5, 31.5, 23.5], np.float32))[0]
        assert np.array_equal(obs["state"], np.zeros(4, np.float32))  # a camera that jumps
        assert "state" not in ExplorationEnv(tiny(), out=out).observation_space.spaces
    finally:
        kin.close()


def test_a_bad_noise_argument_is_one_clear_error(out):
    from datafactory.errors import ManifestError

    with pytest.raises(ManifestError, match=r"ExplorationEnv\(noise=...\).*noise.dept"):
        ExplorationEnv(tiny(), out=out, noise={"dept": True})


def test_motion_blur_only_where_the_body_moves(out):
    from datafactory.flights.motion import Command

    blur = {"exposure_s": 0.05}
    seen = {}
    for dynamics in ("kinematic", "pybullet"):
        m = tiny(max_steps=3, dynamics=dynamics)
        m["camera"] = {**TINY["camera"], "noise": blur}
        sim = FlightSim(_plan(m, out), "3d", 0)
        try:
            sim.reset()
            r = sim.step(Command(np.array([31.5, 23.5]), np.array([31.5, 23.5])))
            assert r.end not in ("bbox", "contact")
            frame = sim.renderer.render(sim.intr, sim.pose)
            assert np.array_equal(r.obs.depth_m, frame.depth_m)  # depth is never blurred
            seen[dynamics] = (np.array_equal(r.obs.rgb, frame.rgb), sim.velocity_mps.copy())
        finally:
            sim.close()
    assert seen["kinematic"][0] and not np.any(seen["kinematic"][1])  # a jump: no blur
    assert not seen["pybullet"][0] and np.any(seen["pybullet"][1])  # a moving body: blur
