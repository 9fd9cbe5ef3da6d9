"""The z-buffer backend against the ray caster, and its fill rule on closed forms."""

from __future__ import annotations

import numpy as np
import pytest
from textured_scenes import looking_down, surface_correlations, write_interior_glb

from datafactory.camera import Intrinsics, Pose, pixel_rays, rotation_from_ypr
from datafactory.labels import LabelConfig, label_sample
from datafactory.manifest import parse_manifest
from datafactory.render.base import Views
from datafactory.render.raster import RasterRenderer
from datafactory.render.raycast import RaycastRenderer
from datafactory.render.zbuffer import draw
from datafactory.scenes.mesh import Materials, SceneMesh
from datafactory.scenes.procedural import ProceduralConfig, generate_scene
from datafactory.stages.capture import capture
from datafactory.stages.poses import sample_poses


def _scene(vertices: np.ndarray, faces: np.ndarray) -> SceneMesh:
    one = np.array([[200, 180, 160]], np.uint8)
    mats = Materials(one, one, np.zeros(1, np.int32), np.ones(1, np.float32), np.zeros(1, np.int32))
    return SceneMesh(
        np.asarray(vertices, np.float64),
        np.asarray(faces, np.int64),
        np.zeros(len(faces), np.int32),
        mats,
    )


def _grid(n: int, size: float, flip_every: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """A flat n x n grid of squares on z = 0 centred on the origin, two triangles each
    (diagonals alternating); every ``flip_every``-th triangle wound the other way."""
    xs = np.linspace(-size / 2, size / 2, n + 1)
    vx, vy = np.meshgrid(xs, xs, indexing="xy")
    verts = np.column_stack([vx.ravel(), vy.ravel(), np.zeros(vx.size)])
    faces = []
    for j in range(n):
        for i in range(n):
            a, b = j * (n + 1) + i, j * (n + 1) + i + 1
            c, d = a + n + 1, b + n + 1
            if (i + j) % 2:
                faces += [[a, b, d], [a, d, c]]
            else:
                faces += [[a, b, c], [b, d, c]]
    f = np.array(faces, np.int64)
    if flip_every:
        f[::flip_every] = f[::flip_every, ::-1]
    return verts, f


def _coverage(verts: np.ndarray, faces: np.ndarray, intr: Intrinsics, pose: Pose) -> np.ndarray:
    """(H*W,) how many triangles cover each pixel, each drawn alone."""
    dirs = (pixel_rays(intr).reshape(-1, 3) @ pose.R.T).astype(np.float32).astype(np.float64)
    v = verts.astype(np.float32).astype(np.float64)
    o = pose.t.astype(np.float32).astype(np.float64)[None]
    k = (intr.fx, intr.fy, intr.cx, intr.cy)
    count = np.zeros(intr.width * intr.height, np.int64)
    for f in range(len(faces)):
        _, ids = draw(v, faces[f : f + 1], o, pose.R, dirs, intr.width, intr.height, k, 1)
        count += ids[0] >= 0
    return count


@pytest.mark.parametrize("flip_every", [0, 3])
def test_a_grid_is_covered_exactly_once_even_where_rays_run_along_edges(flip_every):
    # 33 px, 90 deg, 1 m above a grid of 0.125 m squares: the centre pixel's ray passes
    # exactly through a grid vertex, the centre row and column exactly along grid lines
    intr = Intrinsics.from_fov(33, 33, 90.0)
    pose = looking_down(0.0, 0.0, 1.0)
    verts, faces = _grid(16, 2.0, flip_every)
    count = _coverage(verts, faces, intr, pose)
    np.testing.assert_array_equal(count, 1)  # no crack, no double hit, at any pixel


def test_edges_and_vertices_through_pixel_centres_are_shared_by_more_triangles():
    # a fan of 8 triangles round the point below the camera: the centre ray hits their
    # common vertex, 4 rays lie on their shared edges; each pixel goes to exactly one
    intr = Intrinsics.from_fov(21, 21, 90.0)
    pose = looking_down(0.0, 0.0, 1.0)
    ang = np.arange(8) * np.pi / 4
    rim = np.column_stack([3 * np.cos(ang), 3 * np.sin(ang), np.zeros(8)])
    verts = np.vstack([[0.0, 0.0, 0.0], rim])
    faces = np.array([[0, 1 + i, 1 + (i + 1) % 8] for i in range(8)], np.int64)
    faces[1::2] = faces[1::2, ::-1]  # half of them wound the other way
    inside = _coverage(verts, faces, intr, pose)
    np.testing.assert_array_equal(inside, 1)


def test_triangles_crossing_and_behind_the_camera_plane_match_the_ray_caster():
    # a floor far larger than the view, passing under and behind the camera, and a wall
    # triangle behind it: the z-buffer draws what the rays hit, no more
    verts = np.array(
        [[-50, -50, 0], [50, -50, 0], [0, 80, 0], [-1, -3, 0], [1, -3, 0], [0, -3, 2]],
        np.float64,
    )
    faces = np.array([[0, 1, 2], [3, 4, 5]], np.int64)
    scene = _scene(verts, faces)
    intr = Intrinsics.from_fov(64, 48, 90.0)
    T = np.eye(4)
    T[:3, :3] = rotation_from_ypr(0.3, -0.2, 0.0)
    T[:3, 3] = [0.1, 0.2, 1.5]
    pose = Pose(T)
    ray, ras = RaycastRenderer(scene, threads=1), RasterRenderer(scene, threads=1)
    dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
    want = ray.cast(pose.t, dirs)
    got = ras._view_hits(Views(intr, pose.R, pose.t[None]), dirs.astype(np.float32).astype(float))
    np.testing.assert_array_equal(got[0].prim, want.prim)
    hit = want.prim >= 0
    assert 0 < hit.sum() < hit.size
    np.testing.assert_allclose(got[0].t_m[hit], want.t_m[hit], rtol=1e-5)


@pytest.fixture(scope="module")
def procedural():
    rng = np.random.default_rng(np.random.SeedSequence(77))
    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    intr = Intrinsics.from_fov(96, 72, 90.0)
    ray = RaycastRenderer(scene, threads=1)
    poses = sample_poses(ray, scene.bounds, parse_manifest({}).poses, 6, rng).poses
    return scene, intr, poses


def _agreement(scene: SceneMesh, intr: Intrinsics, poses: np.ndarray) -> tuple[float, float, float]:
    """Over ``poses``: the share of pixels where both backends find the same triangle, the
    share where they find the same plane (a shared edge within a plane, or coplanar
    overlapping faces, may go either way) or both miss, and the largest relative depth
    difference where they find the same triangle."""
    ray, ras = RaycastRenderer(scene, threads=1), RasterRenderer(scene, threads=1)
    planes = ray.face_planes()
    same = surface = n = 0
    worst = 0.0
    for T in poses:
        pose = Pose(T)
        dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
        want = ray.cast(pose.t, dirs)
        views = Views(intr, pose.R, pose.t[None])
        got = ras._view_hits(views, dirs.astype(np.float32).astype(np.float64))[0]
        eq = got.prim == want.prim
        hit = (got.prim >= 0) & (want.prim >= 0)
        coplanar = hit & (planes[np.maximum(got.prim, 0)] == planes[np.maximum(want.prim, 0)])
        same += int(eq.sum())
        surface += int((eq | coplanar).sum())
        n += eq.size
        both = eq & (want.prim >= 0)
        worst = max(worst, float(np.max(np.abs(got.t_m[both] - want.t_m[both]) / want.t_m[both])))
        np.testing.assert_array_equal(ras.render_depth(intr, pose).reshape(-1) > 0, want.prim >= 0)
    return same / n, surface / n, worst


def test_procedural_views_agree_with_the_ray_caster(procedural):
    scene, intr, poses = procedural
    same, surface, worst = _agreement(scene, intr, poses)
    assert same >= 0.99 and surface == 1.0  # measured: 99.8 % the same triangle
    assert worst <= 1e-4  # the bound; measured ~2e-7


def _imported_poses(scene: SceneMesh, n: int) -> np.ndarray:
    ray = RaycastRenderer(scene, threads=1)
    rng = np.random.default_rng(5)
    return sample_poses(ray, scene.bounds, parse_manifest({}).poses, n, rng).poses


def test_imported_views_agree_with_the_ray_caster():
    from pathlib import Path

    from datafactory.scenes.imported import load_mesh_file

    path = Path(__file__).parents[2] / "scenes" / "assets" / "two-rooms-yup-cm.ply"
    scene = load_mesh_file(path, up_axis="y", scale=0.01)
    intr = Intrinsics.from_fov(96, 72, 90.0)
    same, surface, worst = _agreement(scene, intr, _imported_poses(scene, 4))
    assert same >= 0.99 and surface >= 0.9999 and worst <= 1e-4


def test_textured_frames_agree_with_the_ray_casters(tmp_path):
    from datafactory.scenes.imported import load_mesh_file

    write_interior_glb(tmp_path / "room.glb")
    scene = load_mesh_file(tmp_path / "room.glb")
    intr = Intrinsics.from_fov(96, 72, 90.0)
    poses = _imported_poses(scene, 4)
    share, worst = _same_triangle_rgb(scene, intr, poses)
    assert share >= 0.999 and worst <= 2
    b = capture(RasterRenderer(scene, threads=1), intr, poses)
    for i in range(len(poses)):  # and the texture shows as it does on the ray caster
        corr = surface_correlations(b.rgb[i], b.depth_m[i], Pose(poses[i]), intr)
        assert corr and np.median(corr) >= 0.8


def _same_triangle_rgb(scene: SceneMesh, intr: Intrinsics, poses: np.ndarray) -> tuple[float, int]:
    """Where both backends find the same triangle: the share of pixels of equal colour, and
    the largest difference of a colour channel."""
    ray, ras = RaycastRenderer(scene, threads=1), RasterRenderer(scene, threads=1)
    equal = n = worst = 0
    for T in poses:
        pose = Pose(T)
        dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
        a, b = ray.render(intr, pose), ras.render(intr, pose)
        np.testing.assert_allclose(b.depth_m, a.depth_m, rtol=1e-5, atol=0)
        views = Views(intr, pose.R, pose.t[None])
        prim = ras._view_hits(views, dirs.astype(np.float32).astype(np.float64))[0].prim
        eq = (prim == ray.cast(pose.t, dirs).prim).reshape(intr.shape)
        diff = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(axis=-1)[eq]
        equal += int((diff == 0).sum())
        n += diff.size
        worst = max(worst, int(diff.max()))
    return equal / n, worst


def test_frames_are_the_ray_casters_where_the_triangles_agree(procedural):
    share, worst = _same_triangle_rgb(*procedural)
    assert share >= 0.999 and worst <= 2


def test_labels_agree_with_the_ray_casters(procedural):
    # the paint method on both backends: the same labels within the adaptive geometric
    # labeller's tolerance (1.6 px Goto at stride 4); measured identical on these views
    scene, intr, poses = procedural
    cfg = LabelConfig.of(parse_manifest({}))
    ray, ras = RaycastRenderer(scene, threads=1), RasterRenderer(scene, threads=1)
    cap = capture(ray, intr, poses)
    exposing = 0
    for i in range(len(poses)):
        a = label_sample(ray, intr, cap.depth_m[i], cap.pose[i], cfg)
        b = label_sample(ras, intr, cap.depth_m[i], cap.pose[i], cfg)
        assert a.non_exposing == b.non_exposing
        assert np.linalg.norm(a.goto - b.goto) <= 1.6
        assert np.linalg.norm(a.lookat - b.lookat) <= 1.6
        count_err = np.abs(a.unseen_count.astype(int) - b.unseen_count.astype(int))
        assert np.all(count_err <= 0.01 * np.maximum(a.unseen_count, 100))
        exposing += int(not a.non_exposing)
    assert exposing >= 2


def test_views_are_the_same_on_any_number_of_threads(procedural):
    scene, intr, poses = procedural
    views = Views(intr, Pose(poses[0]).R, poses[:, :3, 3])
    one = RasterRenderer(scene, threads=1).cast_t_shared(views)
    two = RasterRenderer(scene, threads=2).cast_t_shared(views)
    assert one.tobytes() == two.tobytes()


def test_a_big_scene_shows_by_the_ray_caster_and_paint_still_by_z_buffer(procedural, monkeypatch):
    from datafactory.render import raster

    scene, intr, poses = procedural
    monkeypatch.setattr(raster, "SCENE_RAYS_ABOVE", 10)  # as if this scene were a scan
    ras, ray = RasterRenderer(scene, threads=1), RaycastRenderer(scene, threads=1)
    assert ras._scene_by_rays
    a, b = capture(ray, intr, poses), capture(ras, intr, poses)
    assert a.rgb.tobytes() == b.rgb.tobytes() and a.depth_m.tobytes() == b.depth_m.tobytes()
    cfg = LabelConfig.of(parse_manifest({}))
    for i in range(3):
        fast = label_sample(ras, intr, a.depth_m[i], a.pose[i], cfg)
        ref = label_sample(ras, intr, a.depth_m[i], a.pose[i], cfg, reference=True)
        for f in ("goto", "lookat", "non_exposing", "unseen_count", "unseen_centroid"):
            # the batched query is exactly its own render's compositing
            np.testing.assert_array_equal(getattr(fast, f), getattr(ref, f), err_msg=f)
        other = label_sample(ray, intr, a.depth_m[i], a.pose[i], cfg)
        assert np.linalg.norm(fast.goto - other.goto) <= 1.6


def _box(lo: np.ndarray, hi: np.ndarray, inward: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A closed axis-aligned box, 12 triangles wound outwards (or inwards)."""
    import trimesh

    m = trimesh.creation.box(bounds=np.array([lo, hi], np.float64))
    f = np.asarray(m.faces, np.int64)
    return np.asarray(m.vertices, np.float64), (f[:, ::-1] if inward else f)


def test_closed_solids_are_found_and_oriented():
    from datafactory.render.zbuffer import closed_solids

    v1, f1 = _box(np.zeros(3), np.ones(3))
    v2, f2 = _box(np.full(3, 2.0), np.full(3, 3.0), inward=True)
    plane_v = np.array([[5.0, 0, 0], [6, 0, 0], [6, 1, 0], [5, 1, 0]])
    plane_f = np.array([[0, 1, 2], [0, 2, 3]])
    verts = np.vstack([v1, v2, plane_v])
    faces = np.vstack([f1, f2 + len(v1), plane_f + len(v1) + len(v2)])
    part, side, box = closed_solids(verts, faces)
    assert len(side) == 3
    assert side[part[0]] == 1 and side[part[12]] == -1 and side[part[24]] == 0
    np.testing.assert_array_equal(box[part[0]], [[0, 0, 0], [1, 1, 1]])


def test_skipping_the_far_side_of_closed_solids_changes_no_pixel(procedural):
    scene, intr, poses = procedural
    ras = RasterRenderer(scene, threads=1)
    assert (ras._side != 0).any()  # the procedural scene has closed solids to skip
    for T in poses:
        pose = Pose(T)
        views = Views(intr, pose.R, pose.t[None])
        dirs32 = views.dirs.astype(np.float32).astype(np.float64)
        k = (intr.fx, intr.fy, intr.cx, intr.cy)
        args = (ras._verts, ras._faces, pose.t.astype(np.float32).astype(np.float64)[None])
        z0, id0 = draw(*args, pose.R, dirs32, intr.width, intr.height, k, 1, True)
        z1, id1 = draw(
            *args, pose.R, dirs32, intr.width, intr.height, k, 1, True, ras._backface(views)
        )
        np.testing.assert_array_equal(id1, id0)
        assert z1.tobytes() == z0.tobytes()
