"""The next-best-view oracle's fast scoring (batched candidate views, compiled voxel walk)
against its reference (one render_depth and one numpy traversal per action)."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.camera import Pose
from datafactory.flights.fly import start_pose
from datafactory.flights.policies import NextBestView, Observation, make_policy
from datafactory.manifest import parse_manifest
from datafactory.pipeline import make_plan, prepare_scenes, renderer_for
from datafactory.seeding import Stage, rng_for
from datafactory.testing.reference import scores_reference


def _manifest(backend: str, collision: str, width: int = 64, height: int = 48) -> dict:
    return {
        "run": {"seed": 3},
        "scenes": {"count": 1, "procedural": {"rooms_x": 2, "rooms_y": 1}},
        "camera": {"width": width, "height": height},
        "labels": {"method": "geometric"},
        "render": {"backend": backend},
        "flights": {"collision": collision, "painted_samples": 0},
    }


@pytest.mark.parametrize(
    ("backend", "collision", "mode"),
    [("raster", "bbox", "3d"), ("raster", "contact", "2d"), ("raycast", "bbox", "3d")],
)
def test_fast_scores_equal_the_reference_along_a_flight(tmp_path, backend, collision, mode):
    """At every pose of a 6-step oracle flight, every action's score (new surface voxels,
    -1 where the move would end the flight) is the reference's, exactly."""
    man = parse_manifest(_manifest(backend, collision))
    plan = make_plan(man, tmp_path, prepare_scenes(man, tmp_path), render_threads=1)
    r = renderer_for(plan, 0)
    intr = plan.intrinsics
    pilot = make_policy("nbv", man, r, rng_for(1, Stage.FLIGHTS, 0, 3), mode)
    assert isinstance(pilot, NextBestView)
    pose = start_pose(r, man, mode, 0)
    scored = 0
    for step in range(6):
        depth = r.render_depth(intr, pose)
        cmd = pilot.command(
            Observation(r.render(intr, pose).rgb, depth, pose.T_world_cam, intr, step)
        )
        fast, ref = pilot.scores(pose), scores_reference(pilot, pose)
        assert fast.dtype == ref.dtype == np.int64
        assert np.array_equal(fast, ref), (step, fast, ref)
        scored += int((fast > 0).sum())
        best = pilot.actions[int(np.argmax(fast))]
        assert best is cmd
        pose = pilot._next(pose, cmd)
    assert scored > 0


def test_a_turn_in_place_is_scored_and_never_collides(tmp_path):
    man = parse_manifest(_manifest("raster", "bbox"))
    plan = make_plan(man, tmp_path, prepare_scenes(man, tmp_path), render_threads=1)
    r = renderer_for(plan, 0)
    intr = plan.intrinsics
    pilot = make_policy("nbv", man, r, rng_for(1, Stage.FLIGHTS, 0, 3), "3d")
    assert isinstance(pilot, NextBestView)
    pose = start_pose(r, man, "3d", 0)
    depth = r.render_depth(intr, pose)
    pilot.command(Observation(r.render(intr, pose).rgb, depth, pose.T_world_cam, intr, 0))
    s = pilot.scores(Pose(pose.T_world_cam))
    turns = [i for i, a in enumerate(pilot.actions) if a.goto_px is None]
    assert (s[turns] >= 0).all()  # the 180 degree turn looks at what the start had behind it
    assert s[turns[-1]] > 0


def test_nbv_moves_has_only_the_teachers_moves_and_is_blocked_facing_a_wall(tmp_path):
    """``nbv-moves``: the oracle's scores for the label grid's moves alone (the teacher's
    action space), the same numbers as ``nbv``'s for those moves; blocked, with a move
    toward the deepest pixel, where a wall fills the view within a step."""
    man = parse_manifest(_manifest("raster", "contact"))
    plan = make_plan(man, tmp_path, prepare_scenes(man, tmp_path), render_threads=1)
    r = renderer_for(plan, 0)
    intr = plan.intrinsics
    moves = make_policy("nbv-moves", man, r, rng_for(1, Stage.FLIGHTS, 0, 3), "3d")
    full = make_policy("nbv", man, r, rng_for(1, Stage.FLIGHTS, 0, 3), "3d")
    assert isinstance(moves, NextBestView) and isinstance(full, NextBestView)
    assert len(moves.actions) == 9 and all(a.goto_px is not None for a in moves.actions)
    pose = start_pose(r, man, "3d", 0)
    obs = Observation(
        r.render(intr, pose).rgb, r.render_depth(intr, pose), pose.T_world_cam, intr, 0
    )
    moves.command(obs), full.command(obs)
    np.testing.assert_array_equal(moves.scores(pose), full.scores(pose)[:9])
    # 0.3 m from a wall, facing it: every 1 m move meets the wall
    lo, hi = r.scene.bounds
    T = np.eye(4)
    T[:3, :3] = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # looks +x
    T[:3, 3] = [0.0, 0.5 * (lo[1] + hi[1]), 1.2]
    hit = r.cast(T[:3, 3][None], np.array([[1.0, 0.0, 0.0]]))
    T[0, 3] = float(hit.t_m[0]) - 0.3
    wall = Pose(T)
    d = r.render_depth(intr, wall)
    cmd = moves.command(Observation(r.render(intr, wall).rgb, d, wall.T_world_cam, intr, 1))
    assert cmd.blocked and cmd.goto_px is not None
    assert (moves.scores(wall) < 0).all()


class _Stub:
    """An oracle with fixed scores (2 moves, 2 turns) and a teacher that says what it did."""

    def __init__(self, scores: list[int]) -> None:
        from datafactory.flights.motion import Command

        px = np.zeros(2, np.float32)
        self.actions = [Command(px, None, 0.0), Command(px, None, 0.0)]
        self.actions += [Command(None, None, 0.4), Command(None, None, 3.1)]
        self.s = np.array(scores, np.int64)
        self.observed = 0

    def observe(self, obs):
        self.observed += 1
        return Pose(np.eye(4))

    def scores(self, pose):
        return self.s

    def command(self, obs):  # the teacher's role
        from datafactory.flights.motion import Command

        return Command(np.ones(2, np.float32), np.ones(2, np.float32))


def test_teacher_map_turns_only_where_a_turn_beats_every_move():
    """``teacher-map`` takes the oracle's best turn in place when it shows more new surface
    than every move, and the teacher's own command otherwise (a tie, or nothing new)."""
    from datafactory.flights.policies import MapTurns

    obs = None
    for scores, turn in (
        ([5, 7, 9, 8], 0.4),  # the first turn shows most
        ([5, 7, 3, 8], 3.1),
        ([5, 8, 3, 8], None),  # a tie goes to the labels
        ([-1, -1, 0, 0], None),  # no safe move and nothing new: the teacher (blocked rule)
        ([-1, -1, 2, 0], 0.4),
    ):
        stub = _Stub(scores)
        cmd = MapTurns(stub, stub).command(obs)  # type: ignore[arg-type]
        assert stub.observed == 1  # each capture goes into the map once
        if turn is None:
            assert cmd.goto_px is not None and cmd.goto_px[0] == 1.0
        else:
            assert cmd.goto_px is None and cmd.yaw_rad == turn and not cmd.blocked
    moves_only = _Stub([1, 2, 3, 4])
    moves_only.actions = moves_only.actions[:2]
    with pytest.raises(ValueError, match="turn in place"):
        MapTurns(moves_only, moves_only)  # type: ignore[arg-type]


def test_teacher_map_flies_the_labels_and_the_maps_turns(tmp_path):
    """Flown, ``teacher-map`` turns in place (no Goto, not blocked) and flies label moves,
    never collides, and gives the same flight twice."""
    from datafactory.flights.fly import fly_one

    m = _manifest("raster", "bbox")
    m["flights"] = {**m["flights"], "max_steps": 12}
    man = parse_manifest(m)
    plan = make_plan(man, tmp_path, prepare_scenes(man, tmp_path), render_threads=1)
    a, b = (fly_one(plan, "3d", "teacher-map", 0) for _ in range(2))
    np.testing.assert_array_equal(a.poses, b.poses)
    turned = np.isnan(a.goto[:, 0]) & ~a.blocked
    assert turned.any() and (~np.isnan(a.goto[:, 0])).any(), a.goto
    assert not a.summary["collision"]
