"""The paint metric's culled BVH against the whole paint, and the box culling itself."""

from __future__ import annotations

import numpy as np
from conftest import room_with_box

from datafactory.camera import Intrinsics, Pose
from datafactory.flights.painted import PaintedSurface, near_segments, surface_probes
from datafactory.manifest import LabelsSection, PosesSection
from datafactory.render import make_renderer
from datafactory.stages.poses import sample_poses
from datafactory.testing.reference import ReferencePaintedSurface


def test_paint_near_the_probes_paints_exactly_what_the_whole_paint_does():
    """Over 12 captures, the probes painted with only the paint near their rays in the
    BVH are those painted with all of it, capture by capture."""
    room = room_with_box()
    r = make_renderer("raster", room, threads=1)
    intr = Intrinsics.from_fov(112, 112, 90.0)
    rng = np.random.default_rng(7)
    probes = surface_probes(r, 4000, rng)
    fast = PaintedSurface(r, probes, LabelsSection(), intr)
    ref = ReferencePaintedSurface(r, probes, LabelsSection(), intr)
    poses = sample_poses(r, room.bounds, PosesSection(), 12, rng).poses
    for T in poses:
        pose = Pose(T)
        depth = r.render_depth(intr, pose)
        assert fast.add(depth, pose) == ref.add(depth, pose)
        assert np.array_equal(fast.painted, ref.painted)
    assert 0 < fast.painted.sum() < len(probes.points)


def test_near_segments_keeps_every_triangle_a_segment_meets():
    """Random tiny triangles and segments: every triangle that a segment passes through
    (brute force, on their boxes) is kept, and far ones are dropped."""
    rng = np.random.default_rng(2)
    bounds = np.array([[0.0, 0.0, 0.0], [4.0, 3.0, 2.0]])
    centres = rng.uniform(-0.5, 4.5, (3000, 3))
    verts = (centres[:, None, :] + rng.normal(scale=0.02, size=(3000, 3, 3))).reshape(-1, 3)
    faces = np.arange(len(verts)).reshape(-1, 3)
    a = rng.uniform(-0.3, 4.3, (200, 3))
    b = a + rng.normal(scale=0.08, size=(200, 3))
    keep = near_segments(verts, faces, a, b, bounds)
    tri = verts[faces]
    t_lo, t_hi = tri.min(axis=1), tri.max(axis=1)
    s_lo, s_hi = np.minimum(a, b), np.maximum(a, b)
    overlap = (
        ((t_lo[:, None] <= s_hi[None]) & (s_lo[None] <= t_hi[:, None])).all(axis=2).any(axis=1)
    )
    assert overlap.any()
    assert keep[overlap].all()
    far = (
        ((t_lo[:, None] > s_hi[None] + 0.01) | (s_lo[None] > t_hi[:, None] + 0.01))
        .any(axis=2)
        .all(axis=1)
    )
    assert not keep[far].any()


def test_the_flights_kernels_load_before_any_flight():
    from datafactory.flights.scene import warm_up

    warm_up()  # the driver's hook: compiles once per machine, then loads from numba's cache
