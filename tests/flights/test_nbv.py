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
        fast, ref = pilot.scores(pose), pilot.scores_reference(pose)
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
