"""Exact visibility: the capture pose sees nothing unseen, a sideways move reveals what the
box hid, the mask agrees with rays cast from the capture, and the geometric labeller."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import cam_pose, room_with_box

from datafactory.camera import Intrinsics, backproject
from datafactory.labels import LabelConfig, adaptive, label_sample, visibility
from datafactory.labels.geometric import Geometric
from datafactory.labels.visibility import geometric_unseen, reproject
from datafactory.manifest import Manifest, parse_manifest
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.procedural import ProceduralConfig, generate_scene
from datafactory.stages.capture import capture
from datafactory.stages.poses import sample_poses

TOL_M, TOL_REL = 0.03, 0.01
BOX_Y = (1.5, 2.5)  # room_with_box's box: x in [2.5, 3.5], y in [1.5, 2.5], z in [0, 2]


def _setup(intr):
    r = RaycastRenderer(room_with_box())
    cap = cam_pose([0.8, 2.0, 1.2])
    return r, cap, r.render_depth(intr, cap)


def test_render_depth_is_the_render_depth(tiny_intr: Intrinsics):
    r, cap, depth = _setup(tiny_intr)
    assert depth.dtype == np.float32 and depth.shape == tiny_intr.shape
    np.testing.assert_array_equal(depth, r.render(tiny_intr, cap).depth_m)


def test_capture_pose_sees_nothing_unseen(tiny_intr: Intrinsics):
    r, cap, depth = _setup(tiny_intr)
    assert not geometric_unseen(depth, cap, depth, cap, tiny_intr, TOL_M, TOL_REL).any()
    # even without tolerance: points land on pixel centres, bilinear gives the depth back
    assert geometric_unseen(depth, cap, depth, cap.T_world_cam, tiny_intr, 1e-4, 0.0).sum() == 0


def test_sideways_move_reveals_the_wall_behind_the_box(tiny_intr: Intrinsics):
    r, cap, depth = _setup(tiny_intr)
    cand = cap.translated_cam([0.8, 0.0, 0.0])  # 0.8 m to the right (world -y)
    cd = r.render_depth(tiny_intr, cand)
    rp = reproject(cd, cand, depth, cap, tiny_intr, TOL_M, TOL_REL)
    unseen = rp.hit & ~rp.seen
    pts = backproject(cd, tiny_intr, cand)
    in_shadow = unseen & rp.in_frame
    assert in_shadow.sum() > 0.03 * unseen.size
    p = pts[in_shadow]
    box_side = np.abs(p[:, 1] - BOX_Y[0]) < 1e-3  # the face the move turned towards
    behind = p[~box_side]
    assert (behind[:, 0] > 6.0 - 1e-3).sum() > 0.5 * len(behind)  # mostly the back wall
    # every other unseen point is hidden by the box: the segment from the capture
    # centre to it passes through the box (slab test, 2 cm slack)
    lo, hi = np.array([2.5, BOX_Y[0], 0.0]) - 0.02, np.array([3.5, BOX_Y[1], 2.0]) + 0.02
    d = behind - cap.t
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - cap.t) / d, (hi - cap.t) / d
    t_in = np.nanmax(np.minimum(t0, t1), axis=1)
    t_out = np.nanmin(np.maximum(t0, t1), axis=1)
    assert np.all((t_in <= t_out) & (t_in < 1.0) & (t_out > 0.0))
    # out of the capture's frame: only on the right, the side the camera moved to
    out = rp.hit & ~rp.in_frame
    assert out.any() and np.all(np.nonzero(out)[1] > tiny_intr.cx)


def test_mask_agrees_with_rays_cast_from_the_capture(tiny_intr: Intrinsics):
    r, cap, depth = _setup(tiny_intr)
    for offset in ([0.8, 0.0, 0.0], [-0.5, 0.3, 0.6], [0.0, -0.4, 0.9]):
        cand = cap.translated_cam(offset)
        cd = r.render_depth(tiny_intr, cand)
        rp = reproject(cd, cand, depth, cap, tiny_intr, TOL_M, TOL_REL)
        sel = rp.in_frame
        pts = backproject(cd, tiny_intr, cand)[sel]
        dirs = pts - cap.t
        dist = np.linalg.norm(dirs, axis=1)
        hits = r.cast(cap.t, dirs / dist[:, None])
        truth = np.abs(hits.t_m - dist) <= TOL_M + TOL_REL * dist
        agree = np.mean(truth == rp.seen[sel])
        assert agree > 0.98, (offset, agree)


def label_sample_geometric(renderer, intr, depth, pose, man, stats=None):
    """The geometric labeller (exact or adaptive by the stride), counting rays in ``stats``."""
    from datafactory.labels.base import label_sample as skeleton

    return skeleton(Geometric(stats), renderer, intr, depth, pose, LabelConfig.of(man))


def _manifest(method: str):
    return parse_manifest(
        {
            "camera": {"width": 64, "height": 48},
            "labels": {"method": method},
            "poses": {"clearance_m": 0.2},
        }
    )


def test_geometric_labeller_and_dispatch(tiny_intr: Intrinsics):
    r, cap, depth = _setup(tiny_intr)
    man = _manifest("geometric")
    lab = label_sample_geometric(r, tiny_intr, depth, cap, man)
    assert lab.unseen_count.shape == (9,) and lab.unseen_count.dtype == np.int32
    assert not lab.non_exposing and lab.candidate_valid.any()
    assert np.all(lab.unseen_count[~lab.candidate_valid] == 0)
    assert np.all(np.isnan(lab.unseen_centroid[lab.unseen_count == 0]))
    via = label_sample(r, tiny_intr, depth, cap.T_world_cam, LabelConfig.of(man))
    np.testing.assert_array_equal(via.unseen_count, lab.unseen_count)
    np.testing.assert_array_equal(via.goto, lab.goto)
    # paint and geometry see the same scene: similar counts, nearly the same labels
    paint = label_sample(r, tiny_intr, depth, cap, LabelConfig.of(_manifest("paint")))
    np.testing.assert_allclose(
        paint.unseen_count, lab.unseen_count, atol=0.2 * lab.unseen_count.max()
    )
    assert np.hypot(*(paint.goto - lab.goto)) < 3.0


@pytest.fixture(scope="module")
def procedural_captures():
    rng = np.random.default_rng(np.random.SeedSequence(2025))
    scene = generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), rng)
    renderer = RaycastRenderer(scene, threads=1)
    intr = Intrinsics.from_fov(96, 72, 90.0)
    man = parse_manifest({"labels": {"method": "geometric", "geometric_stride": 1}})
    draws = sample_poses(renderer, scene.bounds, man.poses, 8, rng)
    return renderer, intr, capture(renderer, intr, draws.poses), man


# -- adaptive sampling (geometric_stride > 1) -----------------------------------------


def _with_stride(man: Manifest, stride: int) -> Manifest:
    return man.model_copy(
        update={"labels": man.labels.model_copy(update={"geometric_stride": stride})}
    )


class _FakeCaster:
    """Every ray hits at 1 m; the plane of a ray is ``plane_of(its direction index)``."""

    def __init__(self, dirs32, plane_of):
        self.dirs32, self.plane_of, self.rays = dirs32, plane_of, 0

    def cast(self, rays):
        self.rays += len(rays)
        pix = self._pix(rays[:, 3:])
        return np.ones(len(rays), np.float32), self.plane_of(pix)

    def _pix(self, d):
        key = {tuple(v): i for i, v in enumerate(self.dirs32)}
        return np.array([key[tuple(v)] for v in d], np.int64)


@pytest.mark.parametrize(("h", "w", "stride"), [(13, 9, 8), (12, 16, 4), (7, 2, 2), (2, 2, 16)])
def test_adaptive_sampling_casts_every_pixel_of_a_world_without_planes(h, w, stride):
    """Every ray on its own plane: no cell is uniform, so every pixel is cast, whatever the
    image size and stride (odd sizes, cells cut short at the last row and column), and the
    result is the exact test's own on every pixel."""
    n = h * w
    dirs32 = np.random.default_rng(0).normal(size=(n, 3)).astype(np.float32)
    truth = np.random.default_rng(1).random((2, n)) < 0.5
    origins = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])

    def exact(t, pix, origin_rows):
        return truth[origin_rows[0].astype(int), pix]  # origin x = candidate

    caster = _FakeCaster(dirs32, lambda pix: pix)
    unseen, cast = adaptive.adaptive_unseen(
        caster, np.arange(n), origins, dirs32, h, w, stride, exact, None
    )
    assert cast.all() and caster.rays == 2 * n  # each pixel once
    np.testing.assert_array_equal(unseen, truth)


def test_adaptive_sampling_of_one_plane_casts_only_the_first_grid():
    h, w, stride = 30, 20, 4
    dirs32 = np.random.default_rng(0).normal(size=(h * w, 3)).astype(np.float32)
    caster = _FakeCaster(dirs32, lambda pix: np.zeros(len(pix), np.int64))
    for seen_state in (False, True):
        unseen, cast = adaptive.adaptive_unseen(
            caster,
            np.zeros(1, np.int64),
            np.zeros((1, 3)),
            dirs32,
            h,
            w,
            stride,
            lambda t, pix, o, s=seen_state: np.full(len(pix), s),
            None,
        )
        first, _ = adaptive.adaptive_levels(h, w, stride)
        assert cast.sum() == len(first) == 9 * 6  # rows 0, 4, ..., 28, 29; cols 0, ..., 16, 19
        assert np.all(unseen == seen_state)


def _exact_masks(renderer, intr, depth, pose, man):
    """(K, N) exact unseen masks of the valid candidates, from full-resolution casts."""
    from datafactory.camera import Pose
    from datafactory.render.base import Views
    from datafactory.stages.candidates import plan_candidates

    pose = Pose(pose)
    _, valid, poses = plan_candidates(depth, intr, pose, man.labels, man.poses.clearance_m)
    todo = np.flatnonzero(valid)
    views = Views(intr, pose.R, poses[todo, :3, 3])
    t = renderer.cast_t_shared(views)
    tables = visibility.capture_tables(depth, intr)
    aud = man.audit
    exact = np.stack(
        [
            visibility.unseen_at(
                t[j],
                None,
                poses[i, :3, 3],
                pose,
                intr,
                tables,
                aud.visibility_tolerance_m,
                aud.visibility_tolerance_rel,
            )
            for j, i in enumerate(todo)
        ]
    )
    return exact, poses[todo, :3, 3], views.dirs, tables, pose


def test_adaptive_cast_pixels_are_exact_and_the_rest_nearly(procedural_captures):
    renderer, intr, cap, man = procedural_captures
    h, w = intr.shape
    aud = man.audit
    cast_frac, agree = [], []
    for i in range(len(cap.pose)):
        truth, origins, dirs, tables, pose = _exact_masks(
            renderer, intr, cap.depth_m[i], cap.pose[i], man
        )
        if not len(origins):
            continue

        def exact(t, pix, o, pose=pose, tables=tables):
            return visibility.unseen_at(
                t,
                pix,
                o,
                pose,
                intr,
                tables,
                aud.visibility_tolerance_m,
                aud.visibility_tolerance_rel,
            )

        unseen, cast = adaptive.adaptive_unseen(
            renderer.caster(),
            renderer.face_planes(),
            origins,
            dirs.astype(np.float32),
            h,
            w,
            4,
            exact,
            None,
        )
        np.testing.assert_array_equal(unseen[cast], truth[cast])  # a cast pixel is the exact test
        cast_frac.append(cast.mean())
        agree.append((unseen == truth).mean())
    assert np.median(cast_frac) < 0.5  # most pixels were filled, not cast
    assert min(agree) > 0.995, agree


def test_adaptive_labels_are_within_the_documented_tolerance(procedural_captures):
    """BENCHMARKS.md's tolerance at stride 4: Goto and Lookat within 1% of the image
    diagonal, unseen counts within 3% plus 0.1% of the image's pixels."""
    renderer, intr, cap, man = procedural_captures
    diag = np.hypot(*intr.shape)
    for i in range(len(cap.pose)):
        ref = label_sample_geometric(renderer, intr, cap.depth_m[i], cap.pose[i], man)
        st: dict = {}
        ada = label_sample_geometric(
            renderer, intr, cap.depth_m[i], cap.pose[i], _with_stride(man, 4), st
        )
        if ref.candidate_valid.any():
            assert st["rays"] < 0.6 * st["pixels"]
        np.testing.assert_array_equal(ada.candidate_valid, ref.candidate_valid)
        bound = 0.03 * ref.unseen_count + 0.001 * intr.width * intr.height
        assert np.all(np.abs(ada.unseen_count - ref.unseen_count.astype(float)) <= bound)
        assert np.hypot(*(ada.goto - ref.goto)) <= 0.01 * diag
        assert np.hypot(*(ada.lookat - ref.lookat)) <= 0.01 * diag


def test_adaptive_labels_are_nearly_exact_in_the_box_room(tiny_intr: Intrinsics):
    """Big planes only: adaptive sampling differs from the exact test by at most a pixel
    or two per candidate (on the exact mask's own jagged occlusion boundary)."""
    r, cap, depth = _setup(tiny_intr)
    man = _manifest("geometric")
    exact = label_sample_geometric(r, tiny_intr, depth, cap, _with_stride(man, 1))
    assert exact.unseen_count.sum() > 500
    for stride in (2, 4, 8):
        st: dict = {}
        ada = label_sample_geometric(r, tiny_intr, depth, cap, _with_stride(man, stride), st)
        assert np.abs(ada.unseen_count - exact.unseen_count).max() <= 2
        assert (
            np.hypot(*(ada.goto - exact.goto)) < 0.1
            and np.hypot(*(ada.lookat - exact.lookat)) < 0.1
        )
        assert st["rays"] < 0.7 * st["pixels"]


def test_geometric_stride_must_be_a_power_of_two():
    from datafactory.errors import ManifestError

    with pytest.raises(ManifestError, match="geometric_stride"):
        parse_manifest({"labels": {"geometric_stride": 3}})
