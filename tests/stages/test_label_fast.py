"""The fast paint labeller gives the reference labeller's labels, exactly."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.camera import Intrinsics
from datafactory.manifest import Manifest
from datafactory.render.base import PAINT_RGB
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.procedural import ProceduralConfig, generate_scene
from datafactory.stages import label_fast
from datafactory.stages.capture import capture
from datafactory.stages.count import delta_e
from datafactory.stages.label import label_capture, label_sample
from datafactory.stages.label_fast import far_from_paint, label_sample_fast
from datafactory.stages.poses import sample_poses

FIELDS = ("goto", "lookat", "non_exposing", "unseen_count", "unseen_centroid", "candidate_valid",
          "kept_triangles", "culled_triangles", "splat_points")


@pytest.fixture(scope="module")
def procedural_captures():
    rng = np.random.default_rng(np.random.SeedSequence(2024))
    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    renderer = RaycastRenderer(scene, threads=1)
    intr = Intrinsics.from_fov(96, 72, 90.0)
    man = Manifest()
    draws = sample_poses(renderer, scene.bounds, man.poses, 6, rng)
    return renderer, intr, capture(renderer, intr, draws.poses), man


def assert_same_labels(a, b) -> None:  # noqa: ANN001
    for f in FIELDS:
        x, y = getattr(a, f), getattr(b, f)
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y), err_msg=f)


def test_fast_labels_equal_the_reference(procedural_captures):
    renderer, intr, cap, man = procedural_captures
    exposing = 0
    for i in range(len(cap.pose)):
        ref = label_sample(renderer, intr, cap.rgb[i], cap.depth_m[i], cap.pose[i], man)
        fast = label_sample_fast(renderer, intr, cap.rgb[i], cap.depth_m[i], cap.pose[i], man)
        assert_same_labels(ref, fast)
        exposing += int(not ref.non_exposing)
    assert exposing >= 3  # the comparison covered real, weighted labels


def test_fast_labels_equal_the_reference_in_chunks_and_at_k81(procedural_captures, monkeypatch):
    renderer, intr, cap, man = procedural_captures
    dense = man.model_copy(update={"labels": man.labels.model_copy(update={"kx": 9, "ky": 9})})
    monkeypatch.setattr(label_fast, "MAX_RAYS_PER_CALL", 5 * intr.width * intr.height)  # 5 per call
    ref = label_sample(renderer, intr, cap.rgb[0], cap.depth_m[0], cap.pose[0], dense)
    fast = label_sample_fast(renderer, intr, cap.rgb[0], cap.depth_m[0], cap.pose[0], dense)
    assert_same_labels(ref, fast)
    assert ref.unseen_count.sum() > 0


def test_label_capture_uses_labels_equal_to_the_reference(procedural_captures):
    renderer, intr, cap, man = procedural_captures
    arrays, _ = label_capture(renderer, intr, cap, man, shard_id=0)
    for i in range(len(cap.pose)):
        ref = label_sample(renderer, intr, cap.rgb[i], cap.depth_m[i], cap.pose[i], man)
        np.testing.assert_array_equal(arrays["unseen_count"][i], ref.unseen_count)
        np.testing.assert_array_equal(arrays["goto"][i], ref.goto)
        np.testing.assert_array_equal(arrays["lookat"][i], ref.lookat)


class _PlainBackend:
    """The renderer without its batched query: the fast labeller's generic path."""

    def __init__(self, inner: RaycastRenderer) -> None:
        self._inner = inner
        self.paint_tol_m, self.paint_tol_rel = inner.paint_tol_m, inner.paint_tol_rel

    def cast(self, origins, dirs):  # noqa: ANN001, ANN201
        return self._inner.cast(origins, dirs)

    def shade(self, points, hits):  # noqa: ANN001, ANN201
        return self._inner.shade(points, hits)

    def make_overlay(self, vertices, faces):  # noqa: ANN001, ANN201
        return self._inner.make_overlay(vertices, faces)


def test_generic_backend_path_equals_the_reference(procedural_captures):
    renderer, intr, cap, man = procedural_captures
    plain = _PlainBackend(renderer)
    for i in range(2):
        ref = label_sample(renderer, intr, cap.rgb[i], cap.depth_m[i], cap.pose[i], man)
        fast = label_sample_fast(plain, intr, cap.rgb[i], cap.depth_m[i], cap.pose[i], man)
        assert_same_labels(ref, fast)


def test_stored_candidate_images_fall_back_to_the_reference(procedural_captures):
    renderer, intr, cap, man = procedural_captures
    store = man.model_copy(update={"labels": man.labels.model_copy(update={"store_candidate_rgb": True})})
    fast = label_sample_fast(renderer, intr, cap.rgb[0], cap.depth_m[0], cap.pose[0], store)
    assert fast.candidate_rgb is not None and fast.candidate_rgb.shape == (9, *intr.shape, 3)


def test_far_from_paint_is_the_reference_delta_e(rng):
    cols = rng.integers(0, 256, size=(5000, 3), dtype=np.uint8)
    cols[:50] = PAINT_RGB  # paint itself is near
    cols[50:100] = (200, 40, 30)  # a red-ish orange, repeated (the table fills once)
    for thr in (20.0, 65.0):
        want = delta_e(cols, PAINT_RGB) > thr
        np.testing.assert_array_equal(far_from_paint(cols, PAINT_RGB, thr), want)
        np.testing.assert_array_equal(far_from_paint(cols[::-1], PAINT_RGB, thr), want[::-1])  # cached
    assert not far_from_paint(cols[:1], PAINT_RGB, 65.0)[0]


# -- reachable_faces: which triangles some candidate ray can hit --------------------


def _tri(*pts):  # noqa: ANN002, ANN202
    return np.array(pts, np.float64)


def test_reachable_faces_keeps_what_the_view_sees_and_drops_the_rest():
    from datafactory.camera import Pose
    from datafactory.stages.label_fast import reachable_faces

    intr = Intrinsics.from_fov(32, 24, 90.0)
    pose = Pose(np.eye(4))  # camera at the origin looking down +z (x right, y down)
    tris = [
        _tri([-0.1, -0.1, 2.0], [0.1, -0.1, 2.0], [0.0, 0.1, 2.0]),  # straight ahead
        _tri([-0.1, -0.1, -2.0], [0.1, -0.1, -2.0], [0.0, 0.1, -2.0]),  # behind
        _tri([-5.0, 0.0, 1.0], [-4.0, 0.0, 1.0], [-4.5, 0.5, 1.0]),  # far left of the 90 deg view
        _tri([-9.0, -9.0, 3.0], [9.0, -9.0, 3.0], [0.0, 9.0, 3.0]),  # covers the view, vertices outside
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
    from datafactory.stages.label_fast import reachable_faces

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
