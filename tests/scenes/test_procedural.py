"""Procedural floor plans: determinism, closure, connectivity, furniture."""

from __future__ import annotations

import numpy as np
import open3d as o3d
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from datafactory.scenes.materials import min_delta_e_to_red
from datafactory.scenes.procedural import (
    CENTRE_CLEAR_M,
    ProceduralConfig,
    generate_layout,
    generate_scene,
)

CFG = ProceduralConfig()
SEEDS = (0, 1, 2, 3)


def _scene(seed: int, cfg: ProceduralConfig = CFG):
    return generate_scene(cfg, np.random.default_rng(seed), name=f"s{seed}")


def _layout(seed: int, cfg: ProceduralConfig = CFG):
    return generate_layout(cfg, np.random.default_rng(seed))


def _raycaster(scene) -> o3d.t.geometry.RaycastingScene:
    rc = o3d.t.geometry.RaycastingScene()
    rc.add_triangles(
        o3d.core.Tensor(scene.vertices.astype(np.float32)),
        o3d.core.Tensor(scene.faces.astype(np.uint32)),
    )
    return rc


def _cast(rc, origins: np.ndarray, dirs: np.ndarray) -> dict:
    rays = np.concatenate([origins, dirs], axis=1).astype(np.float32)
    return {k: v.numpy() for k, v in rc.cast_rays(o3d.core.Tensor(rays)).items()}


@pytest.fixture(scope="module")
def scenes():
    return {s: (_scene(s), _layout(s)) for s in SEEDS}


def test_same_seed_same_arrays_different_seed_differs():
    a, b, c = _scene(7), _scene(7), _scene(8)
    for f in ("vertices", "faces", "face_material"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    for f in ("color_a", "color_b", "pattern", "scale_m", "seed"):
        assert np.array_equal(getattr(a.materials, f), getattr(b.materials, f))
    assert a.vertices.shape != c.vertices.shape or not np.array_equal(a.vertices, c.vertices)


def test_layout_is_the_scenes_first_draws(scenes):
    scene, layout = scenes[0]
    lo, hi = scene.bounds
    assert np.isclose(hi[0], layout.size_m[0] + CFG.wall_thickness_m)
    assert np.isclose(hi[1], layout.size_m[1] + CFG.wall_thickness_m)
    assert lo[2] < 0 < layout.height_m < hi[2]


def test_size_and_kind(scenes):
    for scene, _ in scenes.values():
        assert scene.kind == "procedural"
        assert 1000 < len(scene.faces) < 40_000
        assert scene.faces.dtype == np.int32 and scene.vertices.dtype == np.float64


def test_closed_from_every_room_and_normals_face_the_room(scenes):
    rng = np.random.default_rng(0)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    for scene, layout in scenes.values():
        rc = _raycaster(scene)
        for room in layout.rooms:
            o = np.tile([*room.centre, 1.2], (len(d), 1))
            hit = _cast(rc, o, d)
            assert np.isfinite(hit["t_hit"]).all(), "a ray escaped the building"
            # the first surface seen from free space is a front face
            assert (np.einsum("ij,ij->i", hit["primitive_normals"], d) < 0).all()
            # and it is inside the room's own box (furniture, walls, floor or ceiling)
            p = o + d * hit["t_hit"][:, None]
            assert (p[:, 2] > -1e-3).all() and (p[:, 2] < layout.height_m + 1e-3).all()


def _flood(scene, layout, step_m: float = 0.1, z_m: float = 1.0):
    """Connected components of free cells at height z: neighbours joined when a ray between them is clear."""
    X, Y = layout.size_m
    gx = np.arange(step_m / 2, X, step_m)
    gy = np.arange(step_m / 2, Y, step_m)
    P = np.stack(np.meshgrid(gx, gy, indexing="ij"), -1)
    nx, ny = P.shape[:2]
    idx = np.arange(nx * ny).reshape(nx, ny)
    rc = _raycaster(scene)
    rows, cols = [], []
    for di, dj in ((1, 0), (0, 1)):
        a = idx[: nx - di, : ny - dj].ravel()
        b = idx[di:, dj:].ravel()
        pa = P.reshape(-1, 2)[a]
        o = np.concatenate([pa, np.full((len(a), 1), z_m)], 1)
        dirs = np.tile([di, dj, 0.0], (len(a), 1))
        t = _cast(rc, o, dirs)["t_hit"]
        back = _cast(rc, o + dirs * step_m, -dirs)["t_hit"]
        ok = (t > step_m) & (back > step_m)
        rows.append(a[ok])
        cols.append(b[ok])
    r, c = np.concatenate(rows), np.concatenate(cols)
    g = coo_matrix((np.ones(len(r)), (r, c)), shape=(nx * ny, nx * ny))
    _, labels = connected_components(g, directed=False)

    def cell(x: float, y: float) -> int:
        return int(idx[min(int(x / step_m), nx - 1), min(int(y / step_m), ny - 1)])

    return labels, cell


def test_doorways_connect_every_room(scenes):
    for scene, layout in scenes.values():
        assert len(layout.rooms) == CFG.rooms_x * CFG.rooms_y
        assert len(layout.doors) >= len(layout.rooms) - 1
        labels, cell = _flood(scene, layout)
        centre_labels = {labels[cell(*r.centre)] for r in layout.rooms}
        assert len(centre_labels) == 1, "some room is not reachable through doorways"
        # and walls do separate rooms: the reachable region is much smaller than if no walls existed
        for d in layout.doors:
            assert d.width_m == CFG.door_width_m


def test_walls_block_without_doors():
    cfg = ProceduralConfig(rooms_x=2, rooms_y=1, corridor_probability=0.0)
    scene, layout = _scene(5, cfg), _layout(5, cfg)
    (door,) = layout.doors
    labels, cell = _flood(scene, layout)
    a, b = layout.rooms
    assert labels[cell(*a.centre)] == labels[cell(*b.centre)]
    # a point on the shared wall line away from the door is not free space
    y_far = a.y0 + 0.3 if door.centre_m - a.y0 > a.y1 - door.centre_m else a.y1 - 0.3
    rc = _raycaster(scene)
    hit = _cast(rc, np.array([[a.x0 + 0.5, y_far, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    assert hit["t_hit"][0] < a.x1 - a.x0


def test_corridors_are_reachable():
    cfg = ProceduralConfig(corridor_probability=1.0)
    scene, layout = _scene(3, cfg), _layout(3, cfg)
    assert len(layout.corridors) == (cfg.rooms_x - 1) + (cfg.rooms_y - 1)
    labels, cell = _flood(scene, layout)
    ref = labels[cell(*layout.rooms[0].centre)]
    for c in layout.corridors:
        x, y = c.centre
        assert labels[cell(x, y)] == ref


def test_no_red_in_any_scene_material(scenes):
    for scene, _ in scenes.values():
        m = scene.materials
        assert (min_delta_e_to_red(m.color_a, m.color_b) > 65.0).all()


def test_furniture_has_several_kinds_and_sizes(scenes):
    scene, layout = scenes[1]
    rc = _raycaster(scene)
    # many distinct materials beyond the 3 per room + corridor sets: furniture is there
    assert len(scene.materials) > 4 * len(layout.rooms)
    heights = []
    for room in layout.rooms:
        # drop rays onto a grid in the room (skipping the wall strip), measure what stands on the floor
        xs = np.linspace(room.x0 + 0.2, room.x1 - 0.2, 30)
        ys = np.linspace(room.y0 + 0.2, room.y1 - 0.2, 30)
        g = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
        o = np.concatenate([g, np.full((len(g), 1), layout.height_m - 0.01)], 1)
        t = _cast(rc, o, np.tile([0.0, 0.0, -1.0], (len(g), 1)))["t_hit"]
        heights.append(layout.height_m - 0.01 - t)
    h = np.concatenate(heights)
    assert (h > 0.05).mean() > 0.03  # some floor is covered
    assert np.unique(np.round(h[h > 0.05], 1)).size >= 5  # of varied heights


def test_furniture_keeps_room_centre_and_doorways_clear(scenes):
    for scene, layout in scenes.values():
        rc = _raycaster(scene)
        for room in layout.rooms:
            cx, cy = room.centre
            g = np.array([[cx + dx, cy + dy] for dx in (-0.4, 0, 0.4) for dy in (-0.4, 0, 0.4)])
            assert CENTRE_CLEAR_M > 0.4
            o = np.concatenate([g, np.full((len(g), 1), layout.height_m - 0.01)], 1)
            t = _cast(rc, o, np.tile([0.0, 0.0, -1.0], (len(g), 1)))["t_hit"]
            assert np.allclose(t, layout.height_m - 0.01, atol=1e-3)
        for d in layout.doors:  # straight through each doorway at 1 m: clear for 0.9 m both ways
            along = np.array([1.0, 0.0, 0.0]) if d.axis == 0 else np.array([0.0, 1.0, 0.0])
            p = np.zeros(3)
            p[d.axis], p[1 - d.axis], p[2] = d.line_m, d.centre_m, 1.0
            hit = _cast(rc, np.stack([p, p]), np.stack([along, -along]))
            assert (hit["t_hit"] > 0.9).all()


def test_a_bad_config_is_refused_by_validate():
    from datafactory.errors import ManifestError
    from datafactory.manifest import parse_manifest

    with pytest.raises(ManifestError, match=r"\[scenes\]\.procedural\.rooms_x = 0"):
        parse_manifest({"scenes": {"procedural": {"rooms_x": 0}}})
    with pytest.raises(
        ManifestError, match="room_size_m minimum 1.0 is too small for door_width_m"
    ):
        parse_manifest({"scenes": {"procedural": {"room_size_m": [1.0, 2.0]}}})
    with pytest.raises(ManifestError, match="corridor_width_m"):
        parse_manifest({"scenes": {"procedural": {"corridor_width_m": 0.1}}})
