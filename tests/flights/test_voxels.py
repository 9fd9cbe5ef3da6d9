"""The voxel map against closed forms: a box room's surface voxels, the voxels a ray
crosses, and the fast traversal against its per-ray reference."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import box_room, cam_pose, room_with_box

from datafactory.flights.voxels import (
    RayWalker,
    SceneVoxels,
    VoxelGrid,
    VoxelMap,
    distinct_ray_voxels,
    surface_voxels,
)
from datafactory.render import make_renderer
from datafactory.testing.reference import ReferenceVoxelMap, ray_voxels, ray_voxels_reference
from datafactory.types import F64


def test_grid_puts_the_bounding_planes_at_voxel_centres():
    g = VoxelGrid.around(np.array([[0.0, 0.0, 0.0], [6.0, 4.0, 3.0]]), 0.5)
    assert g.shape == (15, 11, 9)  # 12, 8, 6 intervals + one face layer + a pad voxel each side
    np.testing.assert_allclose(g.centres(g.flat(np.array([[1, 1, 1]]))), [[0.0, 0.0, 0.0]])
    np.testing.assert_allclose(g.centres(g.flat(np.array([[13, 9, 7]]))), [[6.0, 4.0, 3.0]])


def test_box_room_surface_voxels_are_its_shell():
    room = box_room((6.0, 4.0, 3.0))
    vox = SceneVoxels.of(room.vertices, room.faces, room.bounds, 0.5)
    # The walls lie on layers 1 and 13 (x), 1 and 9 (y), 1 and 7 (z): a 13 x 9 x 7 shell.
    shell = 13 * 9 * 7 - 11 * 7 * 5
    assert int(vox.occupied.sum()) == shell
    assert vox.n_surface == shell  # a one-voxel shell: every voxel has a free neighbour


def test_surface_of_a_solid_block_is_its_outer_layer():
    occ = np.zeros((7, 7, 7), bool)
    occ[1:6, 1:6, 1:6] = True
    assert int(surface_voxels(occ).sum()) == 5**3 - 3**3
    occ[:] = True  # beyond the grid counts as free
    assert int(surface_voxels(occ).sum()) == 7**3 - 5**3


def test_a_ray_along_an_axis_marks_exactly_the_voxels_it_crosses():
    g = VoxelGrid(np.zeros(3), 1.0, (10, 10, 10))
    ids = ray_voxels(g, np.array([[2.5, 3.5, 4.5]]), np.array([[1.0, 0.0, 0.0]]), np.array([3.0]))
    assert sorted(set(ids.tolist())) == sorted(
        g.flat(np.array([[i, 3, 4] for i in (2, 3, 4, 5)])).tolist()
    )
    # to the grid's edge when the ray does not hit
    ids = ray_voxels(
        g, np.array([[2.5, 3.5, 4.5]]), np.array([[-1.0, 0.0, 0.0]]), np.array([np.inf])
    )
    assert set(ids.tolist()) == set(g.flat(np.array([[i, 3, 4] for i in (0, 1, 2)])).tolist())


def test_a_generic_ray_crosses_one_voxel_per_plane_plus_its_first():
    """A ray in general position enters a new voxel at each plane it crosses: the count is
    1 + the number of x, y and z planes between its ends (closed form)."""
    g = VoxelGrid(np.array([-1.0, -2.0, 0.5]), 0.3, (40, 40, 40))
    rng = np.random.default_rng(3)
    for _ in range(50):
        o = g.origin + 0.3 * (5 + 30 * rng.random(3))
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        t = 3.0 * rng.random()
        a = (o - g.origin) / 0.3
        b = (o + t * d - g.origin) / 0.3
        planes = int(np.abs(np.floor(b) - np.floor(a)).sum())
        ids = ray_voxels(g, o[None], d[None], np.array([t]))
        assert len(ids) == len(set(ids.tolist())) == 1 + planes


def test_fast_traversal_equals_the_reference_on_random_rays():
    g = VoxelGrid(np.array([-1.0, -2.0, 0.5]), 0.3, (20, 17, 9))
    rng = np.random.default_rng(0)
    hi = g.origin + 0.3 * np.array(g.shape)
    for i in range(150):
        o = g.origin + rng.random(3) * (hi - g.origin)
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        t = rng.uniform(0, 8) if i % 3 else np.inf
        fast = set(ray_voxels(g, o[None], d[None], np.array([t])).tolist())
        assert fast == ray_voxels_reference(g, o, d, t), i


def test_a_capture_sees_the_wall_it_hits_and_nothing_twice(tiny_intr):
    room = box_room((6.0, 4.0, 3.0))
    r = make_renderer("raycast", room, threads=1)
    vox = SceneVoxels.of(room.vertices, room.faces, room.bounds, 0.25)
    pose = cam_pose([1.0, 2.0, 1.5])  # looking along +x at the wall x = 6
    depth = r.render_depth(tiny_intr, pose)
    m = VoxelMap(vox)
    new, new_surface = m.integrate(depth, tiny_intr, pose)
    assert new > new_surface > 0
    # the wall voxel behind the image centre is seen: the ray hit it
    wall = vox.grid.flat(vox.grid.cells(np.array([[6.0, 2.0, 1.5]])))
    assert m.seen[wall].all() and vox.surface[wall].all()
    # nothing behind the camera: x < 1 - one voxel
    cells = np.stack(np.unravel_index(np.flatnonzero(m.seen), vox.grid.shape), 1)
    assert vox.grid.centres(vox.grid.flat(cells))[:, 0].min() >= 1.0 - 0.25
    assert m.integrate(depth, tiny_intr, pose) == (0, 0)
    assert m.new_surface(depth, tiny_intr, pose) == 0
    assert 0 < m.surface_seen_pct < 100


@pytest.mark.parametrize("stride", [1, 2])
def test_the_ray_stride_keeps_every_stride_th_pixel(tiny_intr, stride):
    from datafactory.flights.voxels import capture_rays

    depth = np.full(tiny_intr.shape, 2.0, np.float32)
    depth[0, 0] = 0.0
    o, d, t = capture_rays(depth, tiny_intr, cam_pose([1.0, 2.0, 1.5]), stride)
    assert len(d) == math.ceil(48 / stride) * math.ceil(64 / stride)
    assert np.isinf(t[0]) and np.allclose(t[1:], 2.001)


def _tie_rays(g: VoxelGrid, rng: np.random.Generator, n: int) -> tuple[F64, F64, F64]:
    """Rays made to hit the traversal's ties: origins on voxel planes, edges and corners,
    directions along axes and diagonals, ends on planes, and misses (t = inf)."""
    o = g.origin + g.voxel_m * rng.integers(1, np.array(g.shape) - 1, (n, 3)).astype(float)
    half = rng.random((n, 3)) < 0.5
    o = np.where(half, o + g.voxel_m * rng.random((n, 3)), o)  # some coordinates off-plane
    d = rng.integers(-1, 2, (n, 3)).astype(float)
    d[~d.any(axis=1)] = [1.0, 0.0, 0.0]
    generic = rng.random(n) < 0.3
    d[generic] = rng.normal(size=(int(generic.sum()), 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.where(rng.random(n) < 0.3, np.inf, g.voxel_m * rng.integers(0, 12, n))
    t = np.where(rng.random(n) < 0.5, t, rng.uniform(0, 4, n))
    return o, d, t


def test_compiled_walk_lists_exactly_the_numpy_traversals_voxels():
    """:func:`distinct_ray_voxels` against :func:`ray_voxels`, ray by ray and all at once,
    on random rays and on rays along planes, edges and corners (the ties)."""
    g = VoxelGrid(np.array([-1.0, -2.0, 0.5]), 0.25, (20, 17, 9))
    rng = np.random.default_rng(5)
    hi = g.origin + g.voxel_m * np.array(g.shape)
    o = g.origin + rng.random((300, 3)) * (hi - g.origin)
    d = rng.normal(size=(300, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = np.where(rng.random(300) < 0.3, np.inf, rng.uniform(0, 8, 300))
    for oo, dd, tt in ((o, d, t), _tie_rays(g, rng, 600)):
        for i in range(len(dd)):
            fast = distinct_ray_voxels(g, oo[i], dd[i : i + 1], tt[i : i + 1])
            assert np.array_equal(
                fast, np.unique(ray_voxels(g, oo[i], dd[i : i + 1], tt[i : i + 1]))
            ), i
        assert np.array_equal(
            distinct_ray_voxels(g, oo, dd, tt), np.unique(ray_voxels(g, oo, dd, tt))
        )


def test_a_walker_lists_each_voxel_once_across_many_calls():
    g = VoxelGrid(np.zeros(3), 1.0, (6, 6, 6))
    w = RayWalker(g)
    o, d, t = np.full(3, 3.5), np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]), np.full(2, np.inf)
    for _ in range(3):  # the stamps of one call never hide a voxel from the next
        ids = w.distinct(o, d, t)
        assert sorted(ids.tolist()) == sorted(
            g.flat(np.array([[i, 3, 3] for i in range(6)])).tolist()
        )


@pytest.mark.parametrize("backend", ["raster", "raycast"])
def test_compiled_map_updates_equal_the_reference_ones(paper_intr, backend):
    """A flight's map updates (integrate, new_surface, reached) by the compiled walk and by
    the numpy traversal, over a sequence of captures in a furnished room: the same counts
    and the same seen voxels, exactly."""
    room = room_with_box()
    r = make_renderer(backend, room, threads=1)
    vox = SceneVoxels.of(room.vertices, room.faces, room.bounds, 0.2)
    fast, ref = VoxelMap(vox), ReferenceVoxelMap(vox, stride=1)
    poses = [
        cam_pose([1.0, 2.0, 1.5]),
        cam_pose([1.2, 0.7, 1.0], yaw=0.7, pitch=-0.2),
        cam_pose([5.0, 3.0, 2.0], yaw=3.5, pitch=0.3, roll=0.1),
        cam_pose([2.0, 3.4, 0.6], yaw=-1.6),
    ]
    for pose in poses:
        depth = r.render_depth(paper_intr, pose)
        assert fast.new_surface(depth, paper_intr, pose) == ref.new_surface(depth, paper_intr, pose)
        assert np.array_equal(
            fast.reached(depth, paper_intr, pose), ref.reached(depth, paper_intr, pose)
        )
        got = fast.integrate(depth, paper_intr, pose)
        assert got == ref.integrate(depth, paper_intr, pose)
        assert got[1] > 0
        assert np.array_equal(fast.seen, ref.seen)
