"""``[labels] count = "voxels"``: a candidate's N is the surface voxels its unseen pixels
show, not the pixels; the same unseen sets, a count that grows with a surface's area, the
labels consistent with what is stored, and the hash only when set."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import box_room, cam_pose

from datafactory.camera import Intrinsics
from datafactory.labels import label_sample
from datafactory.labels.base import LabelConfig
from datafactory.labels.voxelcount import unseen_voxels, voxel_count, voxel_keys
from datafactory.labels.weighting import goto_lookat
from datafactory.manifest import Manifest
from datafactory.render import make_renderer
from datafactory.stages.candidates import candidate_pixels

INTR = Intrinsics.from_fov(64, 48, 90.0)


def test_a_plane_on_a_multiple_of_the_cell_lies_inside_one_layer():
    x = 20.0 + np.array([-1e-9, 0.0, 1e-9, 0.09, -0.09])
    pts = np.stack([x, np.full(5, 3.0), np.full(5, 1.0)], axis=1)
    keys = voxel_keys(pts, 0.2)
    assert (keys[:, 0] == 100).all()  # cells centred on multiples of 0.2: [19.9, 20.1)


def test_pixels_in_one_cell_count_once_and_share_the_centroid():
    pix = np.array([0, 1, 2])  # (x, y) = (0, 0), (1, 0), (2, 0) in a 10-wide image
    pts = np.array([[0.01, 0.0, 0.0], [0.02, 0.0, 0.0], [1.0, 0.0, 0.0]])
    n, c = voxel_count(pix, pts, 10, 0.2)
    assert n == 2
    # the mean over cells of each cell's mean pixel: ((0 + 1) / 2 + 2) / 2
    np.testing.assert_allclose(c, [1.25, 0.0])
    n0, c0 = voxel_count(np.zeros(0, np.int64), np.zeros((0, 3)), 10, 0.2)
    assert n0 == 0 and np.isnan(c0).all()


@pytest.mark.parametrize("backend", ["raycast", "raster"])
def test_the_same_pixels_show_four_times_the_voxels_at_twice_the_distance(backend):
    """A camera (90 degrees both ways) facing the far wall of a large room, every pixel
    counted: 2 m away the view holds a 4 x 4 m patch of wall, 4 m away an 8 x 8 m one,
    with the same 3,072 pixels (finer than a cell at both). Voxels count the area: 21 x
    21 and 41 x 41 cells of 0.2 m (both edges' cells included)."""
    r = make_renderer(backend, box_room((20.0, 20.0, 12.0)), threads=1)
    every = np.arange(INTR.height * INTR.width)
    counts = []
    for dist in (2.0, 4.0):
        pose = cam_pose([20.0 - dist, 10.0, 6.0])
        n, c = unseen_voxels(r, INTR, pose, pose.t[None], [every], 0.2)
        counts.append(int(n[0]))
        np.testing.assert_allclose(c[0], [INTR.cx, INTR.cy], atol=0.6)  # symmetric view
    assert counts == [21 * 21, 41 * 41]


def _cfg(method: str, **labels) -> LabelConfig:
    return LabelConfig.of(Manifest.model_validate({"labels": {"method": method, **labels}}))


@pytest.mark.parametrize("method", ["geometric", "paint"])
def test_voxel_labels_count_the_same_unseen_sets_and_stay_consistent(room, method):
    """A view down the room past a corner: every candidate that exposes pixels exposes
    voxels, no more voxels than pixels at this size, the non-exposing test reads the
    unseen pixels, and the Goto and Lookat are goto_lookat of the stored counts,
    centroids and pixels (what `verify` checks)."""
    r = make_renderer("raycast", room, threads=1)
    pose = cam_pose([0.8, 0.8, 1.5], yaw=0.5)
    depth = r.render(INTR, pose).depth_m
    px = label_sample(r, INTR, depth, pose, _cfg(method))
    vx = label_sample(r, INTR, depth, pose, _cfg(method, count="voxels"))
    np.testing.assert_array_equal(vx.candidate_valid, px.candidate_valid)
    np.testing.assert_array_equal(vx.unseen_count > 0, px.unseen_count > 0)
    assert (vx.unseen_count <= px.unseen_count).all() and vx.unseen_count.sum() > 0
    # the non-exposing test reads the pixels, as the paper's does: the same decision
    assert px.unseen_pixels is None
    np.testing.assert_array_equal(vx.unseen_pixels, px.unseen_count)
    assert vx.non_exposing == px.non_exposing
    g, m, ne = goto_lookat(
        vx.unseen_count,
        vx.unseen_centroid,
        candidate_pixels(INTR, 3, 3),
        depth,
        INTR.shape,
        0.015,
        exposure=vx.unseen_pixels,
    )
    np.testing.assert_allclose(vx.goto, g, atol=1e-4)
    np.testing.assert_allclose(vx.lookat, m, atol=1e-4)
    assert vx.non_exposing == ne


def test_count_enters_the_hash_only_as_voxels_and_the_cell_only_with_it():
    base = Manifest.model_validate({}).hash()
    assert Manifest.model_validate({"labels": {"count": "pixels"}}).hash() == base
    assert (
        Manifest.model_validate({"labels": {"count": "pixels", "count_voxel_m": 0.5}}).hash()
        == base
    )
    vox = Manifest.model_validate({"labels": {"count": "voxels"}}).hash()
    assert vox != base
    assert (
        Manifest.model_validate({"labels": {"count": "voxels", "count_voxel_m": 0.2}}).hash() == vox
    )
    assert (
        Manifest.model_validate({"labels": {"count": "voxels", "count_voxel_m": 0.4}}).hash() != vox
    )


def test_a_non_exposing_view_counting_voxels_is_non_exposing_counting_pixels():
    """The 1.5% test is the paper's fraction of the image's *pixels*: in voxel units it
    would depend on the resolution (at 224 x 224, 1.5% of the pixels is 753 voxels, 30 m^2
    of new surface) and call most views non-exposing."""
    counts = np.array([40, 0, 0])  # voxels
    pixels = np.array([400, 0, 0])  # 400 / (64 x 48) = 13% of the image
    cents = np.array([[10.0, 10.0], [np.nan, np.nan], [np.nan, np.nan]], np.float32)
    cand = np.array([[10.0, 10.0], [30.0, 20.0], [50.0, 30.0]], np.float32)
    depth = np.ones((48, 64), np.float32)
    assert goto_lookat(counts, cents, cand, depth, (48, 64), 0.015)[2]  # in voxels: 1.3%
    g, m, ne = goto_lookat(counts, cents, cand, depth, (48, 64), 0.015, exposure=pixels)
    assert not ne
    np.testing.assert_allclose(g, [10.0, 10.0])
