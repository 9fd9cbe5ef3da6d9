"""The blocked case and the four faults of the first flights: a move through an enclosing
wall ends a flight under every rule; forward's 2D fallback and the 2D labeller's fallback
come from the centre row; flights start below the door lintels; a blocked pilot turns."""

from __future__ import annotations

import math

import numpy as np
from conftest import box_room, cam_pose

from datafactory.camera import Intrinsics
from datafactory.flights.config import FlightsSection
from datafactory.flights.fly import blocked_rule, coverage_at
from datafactory.flights.motion import Collider, Command, object_boxes, turn_toward_deeper_half
from datafactory.flights.policies import Forward, Observation
from datafactory.flights.starts import floor_levels, height_above_floor
from datafactory.labels.weighting import goto_lookat
from datafactory.manifest import LabelsSection
from datafactory.render import make_renderer


def test_a_move_through_an_enclosing_wall_ends_the_flight_under_every_rule():
    """A welded room is one object whose box holds the start: no obstacle under ``bbox``, yet
    a move through its wall touches the mesh, and that ends the flight under both rules."""
    scene = box_room((6.0, 4.0, 3.0))
    r = make_renderer("raycast", scene, threads=1)
    start = np.array([5.5, 2.0, 1.5])
    through = np.array([6.5, 2.0, 1.5])  # 1 m east, through the wall at x = 6
    inside = np.array([4.5, 2.0, 1.5])
    for rule in ("bbox", "contact"):
        c = Collider.for_start(r, object_boxes(scene.vertices, scene.faces), start, rule, 0.0)
        assert len(c.boxes) == 0  # the room encloses the start: not an obstacle
        bbox, contact = c.check(start, through)
        assert (bbox, contact) == (False, True)
        assert c.end_reason(bbox, contact) == "contact", rule
        assert c.end_reason(*c.check(start, inside)) is None


def _obs(depth: np.ndarray, intr: Intrinsics) -> Observation:
    rgb = np.zeros((*depth.shape, 3), np.uint8)
    return Observation(rgb, depth.astype(np.float32), np.eye(4), intr, 0)


def test_forward_falls_back_on_the_centre_row_in_2d_and_says_when_it_is_blocked():
    intr = Intrinsics.from_fov(64, 48, 90.0)
    depth = np.full((48, 64), 1.0, np.float32)  # a wall 1 m ahead: the centre move collides
    depth[2, 60] = 9.0  # the deepest pixel of the image: a ceiling corner
    depth[24, 10] = 5.0  # the deepest of the centre row (y = 23.5 rounds half up to 24)
    cmd = Forward(1.0, 0.3, level=True).command(_obs(depth, intr))
    np.testing.assert_array_equal(cmd.goto_px, np.array([10.0, intr.cy], np.float32))
    assert not cmd.blocked
    cmd3 = Forward(1.0, 0.3, level=False).command(_obs(depth, intr))
    np.testing.assert_array_equal(cmd3.goto_px, np.array([60.0, 2.0], np.float32))
    # nothing deeper than step + clearance anywhere on the row: blocked
    depth[24, 10] = 1.2
    assert Forward(1.0, 0.3, level=True).command(_obs(depth, intr)).blocked


def test_the_2d_labellers_fallback_is_on_the_centre_row():
    intr = Intrinsics.from_fov(64, 48, 90.0)
    depth = np.full((48, 64), 2.0, np.float32)
    depth[0, 63] = 8.0  # a ceiling corner: the whole image's deepest pixel
    depth[24, 5] = 4.0
    lab2 = LabelsSection(mode="2d")
    assert lab2.fallback_row(48) == 23.5 == intr.cy
    counts = np.zeros(3, np.int32)  # nothing exposes: the fallback
    cents = np.full((3, 2), np.nan, np.float32)
    pix = np.array([[10, 23.5], [31.5, 23.5], [53, 23.5]], np.float32)
    g, m, ne = goto_lookat(counts, cents, pix, depth, (48, 64), 0.015, lab2.fallback_row(48))
    assert ne and g.tolist() == m.tolist() == [5.0, 23.5]
    old = LabelsSection(mode="2d", fallback_2d="image")
    g, _, _ = goto_lookat(counts, cents, pix, depth, (48, 64), 0.015, old.fallback_row(48))
    assert g.tolist() == [63.0, 0.0]
    assert LabelsSection(mode="3d").fallback_row(48) is None


def test_floor_levels_ignore_table_tops():
    """Floors are the heights that hold most of the upward area; a table top is not one."""
    import trimesh
    from conftest import mesh_part

    from datafactory.scenes.mesh import SceneMesh

    room = box_room((6.0, 6.0, 3.0))
    table = mesh_part(
        trimesh.creation.box(
            extents=(1.0, 1.0, 0.75),
            transform=trimesh.transformations.translation_matrix([3.0, 3.0, 0.375]),
        )
    )
    scene = SceneMesh.merge([room, table], "room-with-table", "procedural")
    floors = floor_levels(scene.vertices, scene.faces)
    np.testing.assert_allclose(floors, [0.0], atol=1e-9)
    assert math.isclose(height_above_floor(floors, 2.4), 2.4)  # above the table: still 2.4 m


def test_procedural_flight_starts_lie_within_start_height(tmp_path):
    from datafactory.flights.starts import scene_floors, start_pose
    from datafactory.manifest import parse_manifest
    from datafactory.pipeline import make_plan, prepare_scenes, renderer_for

    man = parse_manifest(
        {
            "run": {"seed": 3},
            "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
            "camera": {"width": 32, "height": 24},
        }
    )
    plan = make_plan(man, tmp_path, prepare_scenes(man, tmp_path))
    r = renderer_for(plan, 0)
    floors = scene_floors(r.scene)
    lo, hi = man.flights.start_height_m
    for i in range(12):
        p3, p2 = start_pose(r, man, "3d", i), start_pose(r, man, "2d", i)
        np.testing.assert_array_equal(p3.t, p2.t)  # both modes from the same positions
        assert lo <= height_above_floor(floors, float(p3.t[2])) <= hi
        assert p3.t[2] < man.scenes.procedural.door_height_m  # a level flight passes the doors


def test_a_blocked_pilot_turns_toward_the_deeper_half_or_keeps_its_fallback():
    intr = Intrinsics.from_fov(64, 48, 90.0)
    depth = np.full((48, 64), 0.8, np.float32)
    depth[:, 40:] = 1.1  # the right half is (a little) deeper
    cmd = turn_toward_deeper_half(depth, intr, 90.0)
    assert cmd.goto_px is None and cmd.blocked and math.isclose(cmd.yaw_rad, -math.pi / 2)
    blocked = Command(np.array([60.0, 20.0], np.float32), None, blocked=True)
    turn = blocked_rule(blocked, _obs(depth, intr), FlightsSection(blocked_turn_deg=180.0))
    assert turn.goto_px is None and math.isclose(abs(turn.yaw_rad), math.pi)
    turn = blocked_rule(blocked, _obs(depth, intr), FlightsSection())  # 90, to the right
    assert math.isclose(turn.yaw_rad, -math.pi / 2)
    keep = blocked_rule(blocked, _obs(depth, intr), FlightsSection(blocked="fallback"))
    assert keep is blocked
    free = Command(np.array([1.0, 2.0], np.float32), None)
    assert blocked_rule(free, _obs(depth, intr), FlightsSection()) is free


def test_coverage_at_fixed_steps_keeps_a_short_flights_last_value():
    new_surface = np.array([10, 5, 5, 0])  # start + 3 moves, then the flight ended
    got = coverage_at(new_surface, 100, [1, 2, 10])
    assert got == {"1": 15.0, "2": 20.0, "10": 20.0}
    assert FlightsSection(max_steps=50).coverage_at == [10, 25, 50]


def test_the_teacher_is_blocked_in_a_box_smaller_than_a_step():
    from datafactory.flights.policies import Teacher
    from datafactory.labels import LabelConfig
    from datafactory.manifest import parse_manifest

    scene = box_room((1.6, 1.6, 1.6))
    r = make_renderer("raycast", scene, threads=1)
    man = parse_manifest({"camera": {"width": 32, "height": 24}, "labels": {"method": "geometric"}})
    intr = Intrinsics.from_fov(32, 24, man.camera.fov_deg)
    pose = cam_pose([0.8, 0.8, 0.8])
    frame = r.render(intr, pose)
    obs = Observation(frame.rgb, frame.depth_m, pose.T_world_cam, intr, 0)
    cmd = Teacher(r, LabelConfig.of(man)).command(obs)
    assert cmd.blocked  # every wall is 0.8 m away: no move of 1 m + 0.3 m clearance
    turn = blocked_rule(cmd, obs, man.flights)
    assert turn.goto_px is None and math.isclose(abs(turn.yaw_rad), math.pi / 2)


class Walled:
    """A test pilot that is always blocked (its fallback pixel is the centre)."""

    def command(self, obs: Observation) -> Command:
        c = np.array([obs.intr.cx, obs.intr.cy], np.float32)
        return Command(c, c, blocked=True)


def test_a_flight_still_blocked_after_a_full_circle_ends_as_blocked(tmp_path, monkeypatch):
    from datafactory.flights import policies as pol
    from datafactory.flights.fly import fly_one
    from datafactory.manifest import parse_manifest
    from datafactory.pipeline import make_plan, prepare_scenes

    monkeypatch.setitem(pol.POLICIES, "walled", lambda man, r, rng, mode, parts: Walled())
    tiny = {
        "run": {"seed": 1},
        "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
        "camera": {"width": 32, "height": 24},
    }
    scenes = prepare_scenes(parse_manifest(tiny), tmp_path)
    for turn_deg, turns in ((180.0, 2), (90.0, 4)):
        man = parse_manifest(
            {**tiny, "flights": {"blocked_turn_deg": turn_deg, "painted_samples": 0}}
        )
        f = fly_one(make_plan(man, tmp_path, scenes), "3d", "walled", 0)
        assert f.summary["end"] == "blocked" and f.summary["steps"] == turns
        assert f.blocked.all() and np.isnan(f.goto).all()  # it turned, it never flew
        np.testing.assert_allclose(
            f.poses[:, :3, 3], np.broadcast_to(f.poses[0, :3, 3], (turns + 1, 3))
        )
    man = parse_manifest(
        {**tiny, "flights": {"blocked": "fallback", "painted_samples": 0, "max_steps": 3}}
    )
    f = fly_one(make_plan(man, tmp_path, scenes), "3d", "walled", 0)
    assert f.summary["end"] != "blocked" and not np.isnan(f.goto).any()  # the pixels flown


def test_the_teacher_that_checks_its_moves_never_ends_a_flight_by_collision(tmp_path):
    """Under the bbox rule a plain-label teacher crosses furniture boxes; with
    ``teacher_checks_moves`` (the default) every commanded move passes the flight's test."""
    from datafactory.flights.fly import fly_one
    from datafactory.manifest import parse_manifest
    from datafactory.pipeline import make_plan, prepare_scenes

    tiny = {
        "run": {"seed": 2},
        "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
        "camera": {"width": 48, "height": 36},
        "labels": {"method": "geometric"},
    }
    scenes = prepare_scenes(parse_manifest(tiny), tmp_path)
    ends = {}
    for checks in (True, False):
        fl = {"painted_samples": 0, "max_steps": 25, "teacher_checks_moves": checks}
        plan = make_plan(parse_manifest({**tiny, "flights": fl}), tmp_path, scenes)
        ends[checks] = [fly_one(plan, "3d", "teacher", i).summary["end"] for i in range(4)]
    assert not {"bbox", "contact"} & set(ends[True]), ends


def test_a_pilot_still_blocked_keeps_turning_the_same_way():
    intr = Intrinsics.from_fov(64, 48, 90.0)
    depth = np.full((48, 64), 0.8, np.float32)
    depth[:, :20] = 1.1  # the left half is deeper: turn left ...
    blocked = Command(np.array([10.0, 20.0], np.float32), None, blocked=True)
    first = blocked_rule(blocked, _obs(depth, intr), FlightsSection())
    assert math.isclose(first.yaw_rad, math.pi / 2)
    depth2 = depth[:, ::-1].copy()  # ... then the right half looks deeper
    again = blocked_rule(blocked, _obs(depth2, intr), FlightsSection(), turning=first.yaw_rad)
    assert math.isclose(again.yaw_rad, math.pi / 2) and again.blocked  # still left
    fresh = blocked_rule(blocked, _obs(depth2, intr), FlightsSection())
    assert math.isclose(fresh.yaw_rad, -math.pi / 2)
