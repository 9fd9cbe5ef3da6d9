"""Every fast labeller gives its reference's labels exactly (the registry's pairs), and the
backend's batched paint query equals its plain definition."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.camera import Intrinsics, Pose
from datafactory.labels import LABELLERS, LabelConfig, label_sample, labeller_for
from datafactory.labels import geometric as geometric_mod
from datafactory.labels import paint_fast as paint_fast_mod
from datafactory.labels.capture import label_capture
from datafactory.manifest import parse_manifest
from datafactory.render import BACKENDS, make_renderer
from datafactory.render.base import Views
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.procedural import ProceduralConfig, generate_scene
from datafactory.stages.capture import capture
from datafactory.stages.poses import sample_poses
from datafactory.testing.reference import unpainted_hits_reference

FIELDS = (
    "goto",
    "lookat",
    "non_exposing",
    "unseen_count",
    "unseen_centroid",
    "candidate_valid",
    "candidate_rgb",
    "kept_triangles",
    "culled_triangles",
    "splat_points",
)
METHODS = sorted(LABELLERS)
CHUNK_MODULE = {"paint": paint_fast_mod, "geometric": geometric_mod}
SEED = {"paint": 2024, "geometric": 2025}


def _config(method: str, **labels: object) -> LabelConfig:
    lab: dict = {"method": method, **labels}
    if method == "geometric":
        lab.setdefault("geometric_stride", 1)  # the exact test: equal bit for bit
    return LabelConfig.of(parse_manifest({"labels": lab}))


@pytest.fixture(
    scope="module",
    params=[(m, b) for m in METHODS for b in sorted(BACKENDS)],
    ids=lambda p: f"{p[0]}-{p[1]}",
)
def captures(request):
    """Captures of a procedural scene, per labeller and backend: each backend's fast
    labeller equals its reference on that backend's own views."""
    method, backend = request.param
    rng = np.random.default_rng(np.random.SeedSequence(SEED[method]))
    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    renderer = make_renderer(backend, scene, threads=1)
    intr = Intrinsics.from_fov(96, 72, 90.0)
    cfg = _config(method)
    draws = sample_poses(
        renderer, scene.bounds, parse_manifest({}).poses, 6 if method == "paint" else 8, rng
    )
    return method, renderer, intr, capture(renderer, intr, draws.poses), cfg


def assert_same_labels(a, b) -> None:
    for f in FIELDS:
        x, y = np.asarray(getattr(a, f)), np.asarray(getattr(b, f))
        assert x.dtype == y.dtype and x.shape == y.shape, f
        np.testing.assert_array_equal(x, y, err_msg=f)  # exact; NaN centroids match NaN


def test_the_registry_is_what_the_manifest_accepts():
    from typing import get_args

    from datafactory.manifest import LabelsSection, RenderSection

    assert set(get_args(LabelsSection.model_fields["method"].annotation)) == set(LABELLERS)
    assert set(get_args(RenderSection.model_fields["backend"].annotation)) == set(BACKENDS)


def test_fast_labels_equal_the_reference(captures):
    method, renderer, intr, cap, cfg = captures
    exposing = unseen = 0
    for i in range(len(cap.pose)):
        ref = label_sample(renderer, intr, cap.depth_m[i], cap.pose[i], cfg, reference=True)
        fast = label_sample(renderer, intr, cap.depth_m[i], cap.pose[i], cfg)
        assert_same_labels(ref, fast)
        exposing += int(not ref.non_exposing)
        unseen += int(ref.unseen_count.sum())
    assert exposing >= 3 and unseen > 0  # the comparison covered real, weighted labels
    assert type(labeller_for(cfg)) is LABELLERS[method].fast
    assert type(labeller_for(cfg, reference=True)) is LABELLERS[method].reference


def test_fast_labels_equal_the_reference_in_chunks_at_k81(captures, monkeypatch):
    method, renderer, intr, cap, _ = captures
    extra = (
        {"visibility_tolerance_m": 1e-3, "visibility_tolerance_rel": 0.0}
        if method == "geometric"
        else {}
    )
    dense = _config(method, kx=9, ky=9)
    if extra:  # and a tight tolerance
        from dataclasses import replace

        dense = replace(dense, visibility_tol_m=1e-3, visibility_tol_rel=0.0)
    monkeypatch.setattr(
        CHUNK_MODULE[method], "MAX_RAYS_PER_CALL", 5 * intr.width * intr.height
    )  # 5 a call
    for i in range(2 if method == "geometric" else 1):
        ref = label_sample(renderer, intr, cap.depth_m[i], cap.pose[i], dense, reference=True)
        fast = label_sample(renderer, intr, cap.depth_m[i], cap.pose[i], dense)
        assert_same_labels(ref, fast)
        assert ref.unseen_count.sum() > 0


def test_label_capture_uses_labels_equal_to_the_reference(captures):
    _, renderer, intr, cap, cfg = captures
    arrays, _ = label_capture(renderer, intr, cap, cfg)
    for i in range(len(cap.pose)):
        ref = label_sample(renderer, intr, cap.depth_m[i], cap.pose[i], cfg, reference=True)
        np.testing.assert_array_equal(arrays["unseen_count"][i], ref.unseen_count)
        np.testing.assert_array_equal(arrays["goto"][i], ref.goto)
        np.testing.assert_array_equal(arrays["lookat"][i], ref.lookat)


def test_stored_candidate_images_come_from_the_reference(captures):
    method, renderer, intr, cap, _ = captures
    store = _config(method, store_candidate_rgb=True)
    assert type(labeller_for(store)) is LABELLERS[method].reference
    lab = label_sample(renderer, intr, cap.depth_m[0], cap.pose[0], store)
    assert lab.candidate_rgb is not None and lab.candidate_rgb.shape == (9, *intr.shape, 3)


class _PlainQuery(RaycastRenderer):
    """The ray caster with its batched paint query replaced by the plain definition."""

    def unpainted_hits(self, overlay, views):
        return unpainted_hits_reference(self, overlay, views)


def test_plain_paint_query_labels_equal_the_reference():
    rng = np.random.default_rng(np.random.SeedSequence(SEED["paint"]))
    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    fast_r, plain_r = RaycastRenderer(scene, threads=1), _PlainQuery(scene, threads=1)
    intr = Intrinsics.from_fov(96, 72, 90.0)
    cfg = _config("paint")
    cap = capture(
        fast_r, intr, sample_poses(fast_r, scene.bounds, parse_manifest({}).poses, 2, rng).poses
    )
    for i in range(2):
        ref = label_sample(fast_r, intr, cap.depth_m[i], cap.pose[i], cfg, reference=True)
        assert_same_labels(ref, label_sample(plain_r, intr, cap.depth_m[i], cap.pose[i], cfg))


def test_the_backend_paint_query_equals_its_definition(captures):
    method, renderer, intr, cap, cfg = captures
    if method != "paint":
        pytest.skip("one backend query; the paint captures exercise it")
    from datafactory.labels.base import plan
    from datafactory.labels.frustum import reachable_faces
    from datafactory.stages.paint import paint

    for i in range(3):
        pose = Pose(cap.pose[i])
        cands = plan(renderer, cap.depth_m[i], intr, pose, cfg)
        origins = cands.poses[cands.todo, :3, 3]
        pm = paint(cap.depth_m[i], intr, pose, cfg.labels)
        overlay = renderer.make_overlay(
            pm.vertices, pm.faces[reachable_faces(pm.vertices, pm.faces, intr, pose, origins)]
        )
        views = Views(intr, pose.R, origins)
        idx, hits = renderer.unpainted_hits(overlay, views)
        n = len(views.dirs)
        for g, k in enumerate(cands.todo):  # exactly as render composites them, view by view
            frame = renderer.render(intr, Pose(cands.poses[k]), overlay)
            assert frame.painted is not None
            want = np.flatnonzero((frame.depth_m > 0) & ~frame.painted)
            sel = (idx >= g * n) & (idx < (g + 1) * n)
            np.testing.assert_array_equal(idx[sel] - g * n, want)
            np.testing.assert_array_equal(hits.t_m[sel], frame.depth_m.reshape(-1)[want])
        if isinstance(renderer, RaycastRenderer):  # and the ray caster's plain definition
            ref_idx, ref_hits = unpainted_hits_reference(renderer, overlay, views)
            np.testing.assert_array_equal(idx, ref_idx)
            for f in ("t_m", "prim", "normal"):
                np.testing.assert_array_equal(getattr(hits, f), getattr(ref_hits, f))
        assert 0 < idx.size < len(origins) * n


def test_fast_paint_labels_equal_the_reference_in_a_textured_scene(tmp_path):
    """Image textures (trilinear, per pixel) shade the same in the fast labeller's subsets
    of rays as in the reference's full candidate renders."""
    from textured_scenes import write_interior_glb

    from datafactory.scenes.imported import load_mesh_file

    write_interior_glb(tmp_path / "room.glb")
    scene = load_mesh_file(tmp_path / "room.glb")
    assert scene.info["textured_faces"] == 1.0
    intr = Intrinsics.from_fov(96, 72, 90.0)
    renderer = RaycastRenderer(scene, threads=1, texture_cone_rad=1.0 / intr.fx)
    rng = np.random.default_rng(np.random.SeedSequence(2026))
    cfg = _config("paint")
    cap = capture(
        renderer, intr, sample_poses(renderer, scene.bounds, parse_manifest({}).poses, 4, rng).poses
    )
    unseen = 0
    for i in range(len(cap.pose)):
        ref = label_sample(renderer, intr, cap.depth_m[i], cap.pose[i], cfg, reference=True)
        assert_same_labels(ref, label_sample(renderer, intr, cap.depth_m[i], cap.pose[i], cfg))
        unseen += int(ref.unseen_count.sum())
    assert unseen > 0
