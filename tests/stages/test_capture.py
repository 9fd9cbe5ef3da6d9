"""Depth of analytic scenes against closed forms; back-projected points lie on the mesh."""

from __future__ import annotations

import numpy as np
import trimesh
from conftest import box_room, mesh_part

from datafactory.camera import Intrinsics, Pose, backproject, pixel_rays, rotation_from_ypr
from datafactory.render.raycast import RaycastRenderer
from datafactory.stages.capture import capture


def _pose(pos, yaw=0.0, pitch=0.0, roll=0.0) -> Pose:
    T = np.eye(4)
    T[:3, :3] = rotation_from_ypr(yaw, pitch, roll)
    T[:3, 3] = pos
    return Pose(T)


def test_plane_depth_matches_closed_form(paper_intr: Intrinsics):
    # A large plane x = 5 facing -x; camera at the origin looking along +x.
    plane = trimesh.Trimesh(
        [[5, -50, -50], [5, 50, -50], [5, 50, 50], [5, -50, 50]], [[0, 2, 1], [0, 3, 2]]
    )
    r = RaycastRenderer(mesh_part(plane))
    f = r.render(paper_intr, _pose([0.0, 0.0, 0.0]))
    rays = pixel_rays(paper_intr)
    expected = 5.0 / rays[..., 2]  # ray depth = z-distance / cos(angle to the axis)
    assert np.all(f.depth_m > 0)
    np.testing.assert_allclose(f.depth_m, expected, rtol=1e-5)
    # the corner rays are sqrt(3) longer than the central one (45 deg on both axes, near the border)
    assert 1.6 < f.depth_m[0, 0] / f.depth_m[112, 112] < np.sqrt(3)


def test_box_room_depth_matches_slab_intersection(paper_intr: Intrinsics):
    room = box_room((6.0, 4.0, 3.0))
    r = RaycastRenderer(room)
    pose = _pose([2.0, 1.5, 1.2], yaw=0.7, pitch=0.2, roll=-0.1)
    f = r.render(paper_intr, pose)
    d = pixel_rays(paper_intr).reshape(-1, 3) @ pose.R.T
    o = pose.t
    hi = np.array([6.0, 4.0, 3.0])
    with np.errstate(divide="ignore"):
        t = np.where(d > 0, (hi - o) / d, np.where(d < 0, (0 - o) / d, np.inf))
    expected = t.min(axis=1).reshape(paper_intr.shape)
    np.testing.assert_allclose(f.depth_m, expected, rtol=2e-5, atol=2e-5)


def test_backprojected_points_lie_on_procedural_and_imported_meshes(paper_intr, tmp_path, rng):
    from datafactory.manifest import PosesSection
    from datafactory.scenes.imported import load_mesh_file
    from datafactory.scenes.procedural import ProceduralConfig, generate_scene
    from datafactory.stages.poses import sample_poses

    proc = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    # An imported y-up OBJ: a room with a column, written by trimesh and read back.
    room = trimesh.creation.box(extents=(5, 3, 4))
    room.faces = room.faces[:, ::-1]
    col = trimesh.creation.cylinder(radius=0.4, height=3.0, sections=24)
    col.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [1, 0, 0]))
    col.apply_translation([1.0, 0.0, 0.5])
    path = tmp_path / "room.obj"
    trimesh.util.concatenate([room, col]).export(path)
    imported = load_mesh_file(path, up_axis="y", scale=1.0)
    assert imported.kind == "imported"
    assert np.allclose(imported.bounds[1] - imported.bounds[0], [5, 4, 3])  # y-up became z-up

    for scene in (proc, imported):
        r = RaycastRenderer(scene)
        draws = sample_poses(r, scene.bounds, PosesSection(clearance_m=0.3), 4, rng)
        cap = capture(r, paper_intr, draws.poses)
        for i in range(len(draws.poses)):
            hit = cap.depth_m[i] > 0
            assert hit.mean() > 0.99  # closed scenes
            pts = backproject(cap.depth_m[i], paper_intr, Pose(cap.pose[i]))[hit]
            dist = r.distance(pts)
            assert np.mean(dist < 0.01) >= 0.99, np.quantile(dist, [0.5, 0.99])


def test_rendered_rgb_is_textured_and_not_flat(paper_intr):
    from datafactory.scenes.procedural import ProceduralConfig, generate_scene

    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=1), np.random.default_rng(5))
    r = RaycastRenderer(scene)
    from datafactory.manifest import PosesSection
    from datafactory.stages.poses import sample_poses

    draws = sample_poses(r, scene.bounds, PosesSection(), 3, np.random.default_rng(6))
    for T in draws.poses:
        f = r.render(paper_intr, Pose(T))
        assert f.rgb.dtype == np.uint8 and f.rgb.shape == (224, 224, 3)
        assert len(np.unique(f.rgb.reshape(-1, 3), axis=0)) > 200  # textured, shaded
