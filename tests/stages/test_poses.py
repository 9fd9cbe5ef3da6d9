from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import mesh_part, room_with_box

from datafactory.errors import SceneError
from datafactory.manifest import PosesSection
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.mesh import SceneMesh
from datafactory.scenes.procedural import ProceduralConfig, generate_scene
from datafactory.stages.poses import free_space_mask, sample_poses


def _ypr(R):
    fwd = R @ [0, 0, 1]
    pitch = np.degrees(np.arcsin(np.clip(fwd[2], -1, 1)))
    return pitch


@pytest.mark.parametrize(
    "make",
    [
        lambda: room_with_box(),
        lambda: generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), np.random.default_rng(3)),
    ],
)
def test_poses_keep_clearance_and_stay_inside(make, rng):
    scene = make()
    r = RaycastRenderer(scene)
    cfg = PosesSection(clearance_m=0.4, pitch_deg=(-10, 20), roll_deg=(-5, 5))
    draws = sample_poses(r, scene.bounds, cfg, 40, rng)
    pos = draws.poses[:, :3, 3]
    assert np.all(r.distance(pos) >= 0.4)
    _, free = free_space_mask(r, pos, 0.4)
    assert free.all()
    lo, hi = scene.bounds
    assert np.all((pos > lo) & (pos < hi))
    pitches = np.array([_ypr(T[:3, :3]) for T in draws.poses])
    # pitch within bounds (roll does not move the optical axis)
    assert pitches.min() >= -10 - 1e-6 and pitches.max() <= 20 + 1e-6
    yaws = np.degrees(np.arctan2(draws.poses[:, 1, 2], draws.poses[:, 0, 2]))
    assert np.ptp(yaws) > 180  # random yaw
    assert all(np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3)) for T in draws.poses)


def test_points_inside_furniture_or_outside_the_shell_are_rejected():
    scene = room_with_box(box_center=(3.0, 2.0, 1.0), box_size=(1.0, 1.0, 2.0))
    r = RaycastRenderer(scene)
    inside_box = [3.0, 2.0, 1.0]
    outside = [10.0, 2.0, 1.0]
    free_pt = [1.0, 1.0, 1.5]
    clear, free = free_space_mask(r, np.array([inside_box, outside, free_pt]), 0.3)
    assert clear.tolist() == [True, True, True]  # all far from surfaces ...
    assert free.tolist() == [False, False, True]  # ... but only one is in the room's free space


def test_rejections_are_counted_and_an_impossible_scene_fails_clearly(rng):
    scene = room_with_box()
    r = RaycastRenderer(scene)
    draws = sample_poses(r, scene.bounds, PosesSection(clearance_m=0.6), 30, rng)
    assert draws.rejected["clearance"] > 0
    # An open plane has no enclosed free space.
    plane = mesh_part(
        trimesh.Trimesh([[0, 0, 0], [5, 0, 0], [5, 5, 0], [0, 5, 0]], [[0, 1, 2], [0, 2, 3]])
    )
    plane = SceneMesh(
        np.vstack([plane.vertices, [[0, 0, 3]]]), plane.faces, plane.face_material, plane.materials
    )
    with pytest.raises(SceneError, match="poses found"):
        sample_poses(
            RaycastRenderer(plane),
            plane.bounds,
            PosesSection(clearance_m=0.1, max_attempts=500),
            2,
            rng,
        )
