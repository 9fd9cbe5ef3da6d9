"""The fast paint labeller's parts: the ΔE table and the frustum culling."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.camera import Intrinsics
from datafactory.manifest import Manifest
from datafactory.render.base import PAINT_RGB
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.procedural import ProceduralConfig, generate_scene
from datafactory.stages.capture import capture
from datafactory.stages.count import delta_e, far_from_paint
from datafactory.stages.poses import sample_poses


@pytest.fixture(scope="module")
def procedural_captures():
    rng = np.random.default_rng(np.random.SeedSequence(2024))
    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    renderer = RaycastRenderer(scene, threads=1)
    intr = Intrinsics.from_fov(96, 72, 90.0)
    man = Manifest()
    draws = sample_poses(renderer, scene.bounds, man.poses, 6, rng)
    return renderer, intr, capture(renderer, intr, draws.poses), man


def test_far_from_paint_is_the_reference_delta_e(rng):
    cols = rng.integers(0, 256, size=(5000, 3), dtype=np.uint8)
    cols[:50] = PAINT_RGB  # paint itself is near
    cols[50:100] = (200, 40, 30)  # a red-ish orange, repeated (the table fills once)
    for thr in (20.0, 65.0):
        want = delta_e(cols, PAINT_RGB) > thr
        np.testing.assert_array_equal(far_from_paint(cols, PAINT_RGB, thr), want)
        np.testing.assert_array_equal(
            far_from_paint(cols[::-1], PAINT_RGB, thr), want[::-1]
        )  # cached
    assert not far_from_paint(cols[:1], PAINT_RGB, 65.0)[0]


# -- reachable_faces: which triangles some candidate ray can hit --------------------


def _tri(*pts):
    return np.array(pts, np.float64)


def test_reachable_faces_keeps_what_the_view_sees_and_drops_the_rest():
    from datafactory.camera import Pose
    from datafactory.labels.frustum import reachable_faces

    intr = Intrinsics.from_fov(32, 24, 90.0)
    pose = Pose(np.eye(4))  # camera at the origin looking down +z (x right, y down)
    tris = [
        _tri([-0.1, -0.1, 2.0], [0.1, -0.1, 2.0], [0.0, 0.1, 2.0]),  # straight ahead
        _tri([-0.1, -0.1, -2.0], [0.1, -0.1, -2.0], [0.0, 0.1, -2.0]),  # behind
        _tri([-5.0, 0.0, 1.0], [-4.0, 0.0, 1.0], [-4.5, 0.5, 1.0]),  # far left of the 90 deg view
        _tri(
            [-9.0, -9.0, 3.0], [9.0, -9.0, 3.0], [0.0, 9.0, 3.0]
        ),  # covers the view, vertices outside
    ]
    verts = np.concatenate(tris)
    faces = np.arange(len(verts)).reshape(-1, 3)
    got = reachable_faces(verts, faces, intr, pose, np.zeros((1, 3)))
    assert got.tolist() == [True, False, False, True]
    # moved 5 m left, the left triangle is straight ahead and the first one is out of view
    got = reachable_faces(verts, faces, intr, pose, np.array([[-4.5, 0.0, -1.0]]))
    assert got[2] and not got[1]


def test_reachable_faces_of_many_candidates_is_the_union_of_each(procedural_captures):
    """Candidates are packed 12 to a word: 30 candidates (three words, one partial) give
    the union of one-candidate calls, and no triangle a candidate ray hits is dropped."""
    from datafactory.camera import Pose, pixel_rays
    from datafactory.labels.frustum import reachable_faces

    renderer, intr, cap, _ = procedural_captures
    scene = renderer.scene
    pose = Pose(cap.pose[0])
    rng = np.random.default_rng(3)
    origins = pose.t + rng.normal(scale=0.5, size=(30, 3))
    got = reachable_faces(scene.vertices, scene.faces, intr, pose, origins)
    union = np.zeros(len(scene.faces), bool)
    for o in origins:  # one candidate per call: one word, one group bit
        union |= reachable_faces(scene.vertices, scene.faces, intr, pose, o[None])
    np.testing.assert_array_equal(got, union)
    assert 0 < got.sum() < len(got)
    dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
    for o in origins[::7]:
        hits = renderer.cast(o, dirs)
        hit_faces = np.unique(hits.prim[hits.prim >= 0])
        assert got[hit_faces].all()
