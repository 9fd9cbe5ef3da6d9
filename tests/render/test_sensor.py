"""The sensor models (``[camera.noise]``, :mod:`datafactory.render.sensor`) against their
documented formulas, on closed-form depth images: a plane's depth along each ray is
``c / (n . d)``."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.camera import Intrinsics, pixel_rays
from datafactory.manifest import CameraNoise, parse_manifest
from datafactory.render import sensor as S
from datafactory.seeding import Stage, rng_for


def plane_depth(intr: Intrinsics, normal, point) -> np.ndarray:
    """(H, W) float32 ray depth of the plane through ``point`` with ``normal`` (camera
    frame), 0 where the ray misses it (parallel or behind)."""
    d = pixel_rays(intr)
    n = np.asarray(normal, np.float64) / np.linalg.norm(normal)
    with np.errstate(divide="ignore"):
        t = np.dot(point, n) / (d @ n)
    return np.where(np.isfinite(t) & (t > 0), t, 0.0).astype(np.float32)


def wall(intr: Intrinsics, z_m: float) -> np.ndarray:
    return plane_depth(intr, (0.0, 0.0, 1.0), (0.0, 0.0, z_m))


NO_DROPOUT = {"grazing_start_deg": 90.0, "edge_dropout": 0.0}


@pytest.mark.parametrize("z_m", [1.5, 4.0])
def test_depth_noise_std_on_a_wall_is_the_formulas(paper_intr, z_m):
    cfg = CameraNoise(depth=True, **NO_DROPOUT)
    t = wall(paper_intr, z_m)
    out = S.noisy_depth(t, paper_intr, cfg, np.random.default_rng(7))
    dz = pixel_rays(paper_intr)[..., 2]
    err = out.astype(np.float64) * dz - z_m  # axial error, every pixel at the same z
    want = 0.0012 + 0.0019 * (z_m - 0.4) ** 2  # Nguyen et al. 2012, the defaults
    assert S.depth_sigma_m(z_m, cfg) == pytest.approx(want)
    assert err.std() == pytest.approx(want, rel=0.03)  # 50k pixels: ~0.3% sampling error
    assert abs(err.mean()) < 4 * want / np.sqrt(err.size)
    # the point moves along its own ray: its direction is the pixel's
    assert np.all(out > 0)


def test_the_depth_noise_grows_with_distance_as_the_formula_says(paper_intr):
    cfg = CameraNoise(depth=True, **NO_DROPOUT)
    dz = pixel_rays(paper_intr)[..., 2]
    stds = []
    for z in (1.0, 5.0):
        out = S.noisy_depth(wall(paper_intr, z), paper_intr, cfg, np.random.default_rng(3))
        stds.append((out * dz - z).std())
    ratio = S.depth_sigma_m(5.0, cfg) / S.depth_sigma_m(1.0, cfg)
    assert stds[1] / stds[0] == pytest.approx(ratio, rel=0.05)


def test_a_planes_normal_from_its_depth_is_exact():
    intr = Intrinsics.from_fov(64, 48, 90.0)
    n = np.array([0.3, -0.2, -1.0])
    n /= np.linalg.norm(n)
    t = plane_depth(intr, n, (0.0, 0.0, 3.0))
    got = S.depth_normals(t, intr)
    ok = t > 0
    assert ok.all()
    assert np.abs(got[ok] - n).max() < 1e-4  # float32 depth; facing the camera


def _grazing_plane(intr: Intrinsics, theta_deg: float) -> np.ndarray:
    """A plane whose normal makes ``theta_deg`` with the optical axis, 3 m ahead."""
    a = np.radians(theta_deg)
    return plane_depth(intr, (np.sin(a), 0.0, -np.cos(a)), (0.0, 0.0, 3.0))


@pytest.mark.parametrize("theta_deg", [0.0, 45.0, 80.0, 85.0])
def test_grazing_dropout_rate_is_the_formulas(theta_deg):
    intr = Intrinsics.from_fov(96, 96, 8.0)  # narrow: every ray meets the plane near theta
    cfg = CameraNoise(depth=True, edge_dropout=0.0)
    t = _grazing_plane(intr, theta_deg)
    hit = t > 0
    assert hit.all()
    a = np.radians(theta_deg)
    cos_true = np.abs(pixel_rays(intr) @ np.array([np.sin(a), 0.0, -np.cos(a)]))
    want = S.grazing_dropout_p(cos_true, 70.0).mean()  # 0 below 70 deg, 1 at 90
    if theta_deg < 70 - 4:
        assert want == 0.0
    out = S.noisy_depth(t, intr, cfg, np.random.default_rng(11))
    rate = float((out == 0).mean())
    assert rate == pytest.approx(want, abs=0.02)
    if theta_deg == 80.0:
        assert 0.4 < rate < 0.6  # halfway from 70 to 90 degrees


def test_a_facing_plane_keeps_every_return_a_grazing_one_loses_many(paper_intr):
    cfg = CameraNoise(depth=True)
    facing = S.noisy_depth(wall(paper_intr, 2.0), paper_intr, cfg, np.random.default_rng(1))
    intr = Intrinsics.from_fov(96, 96, 8.0)
    grazing = S.noisy_depth(_grazing_plane(intr, 82.0), intr, cfg, np.random.default_rng(1))
    # a 90 degree wall meets the corner rays at 54.7 degrees: below the 70 degree start
    assert (facing == 0).mean() == 0.0
    assert (grazing == 0).mean() > 0.5


def _step_image(intr: Intrinsics, near_m: float, far_m: float) -> np.ndarray:
    """A near wall on the left half, a far one on the right: a vertical depth edge."""
    t = wall(intr, far_m)
    t[:, : intr.width // 2] = wall(intr, near_m)[:, : intr.width // 2]
    return t


def test_dropout_falls_on_the_far_side_of_a_depth_edge():
    intr = Intrinsics.from_fov(64, 48, 60.0)
    t = _step_image(intr, 2.0, 4.0)
    out = S.noisy_depth(t, intr, CameraNoise(depth=True), np.random.default_rng(0))
    col = intr.width // 2
    assert np.all(out[:, col] == 0)  # the far side's first column: no return
    assert np.all(out[:, col - 1] > 0)  # the near side keeps its returns
    assert np.all(out[:, : col - 1] > 0) and np.all(out[:, col + 1 :] > 0)
    half = S.noisy_depth(
        t, intr, CameraNoise(depth=True, edge_dropout=0.5), np.random.default_rng(0)
    )
    assert (half[:, col] == 0).mean() == pytest.approx(0.5, abs=0.25)  # 48 draws
    big = Intrinsics.from_fov(64, 2000, 60.0, 60.0)
    half = S.noisy_depth(
        _step_image(big, 2.0, 4.0),
        big,
        CameraNoise(depth=True, edge_dropout=0.5),
        np.random.default_rng(0),
    )
    assert (half[:, col] == 0).mean() == pytest.approx(0.5, abs=0.05)  # 2000 draws
    # a jump below edge_jump_rel is no edge
    small = S.noisy_depth(
        _step_image(intr, 2.0, 2.05), intr, CameraNoise(depth=True), np.random.default_rng(0)
    )
    assert np.all(small > 0)


@pytest.mark.parametrize("level", [60, 200])
def test_rgb_noise_std_in_linear_light_is_the_formulas(level):
    cfg = CameraNoise(rgb=True)
    rgb = np.full((200, 200, 3), level, np.uint8)
    out = S.add_rgb_noise(S._LIN[rgb], cfg, np.random.default_rng(5))
    x = S._LIN[level]
    want = np.sqrt(x * 1000.0 + 5.0**2) / 1000.0  # shot + read noise, the defaults
    assert S.rgb_sigma(x, cfg) == pytest.approx(want)
    assert out.std() == pytest.approx(want, rel=0.03)
    assert out.mean() == pytest.approx(x, abs=4 * want / np.sqrt(out.size))
    # through the 8-bit sRGB encoding, as observe writes it: rounding adds < 1%
    enc = S.encode_srgb8(out)
    assert S._LIN[enc].std() == pytest.approx(want, rel=0.1)


def test_a_brighter_pixel_is_noisier_in_electrons_but_less_in_relative_terms():
    cfg = CameraNoise(rgb=True, rgb_read_noise_e=0.0)
    lo, hi = S.rgb_sigma(0.04, cfg), S.rgb_sigma(0.64, cfg)
    assert hi / lo == pytest.approx(4.0)  # shot noise alone: std grows as sqrt(x)
    assert (hi / 0.64) < (lo / 0.04)


def _dot_image(intr: Intrinsics) -> np.ndarray:
    rgb = np.zeros((intr.height, intr.width, 3), np.uint8)
    rgb[intr.height // 2, intr.width // 2] = 255
    return rgb


def _moments(img: np.ndarray) -> tuple[float, float, float, float]:
    w = S._LIN[img[..., 0]]
    v, u = np.mgrid[0 : img.shape[0], 0 : img.shape[1]]
    s = w.sum()
    mu, mv = (w * u).sum() / s, (w * v).sum() / s
    return mu, mv, (w * (u - mu) ** 2).sum() / s, (w * (v - mv) ** 2).sum() / s


def test_a_sideways_move_smears_a_dot_along_the_motion_by_the_flow_over_the_exposure():
    intr = Intrinsics.from_fov(64, 48, 90.0, 90.0)  # fx = 32 px
    cfg = CameraNoise(exposure_s=0.5)
    depth = wall(intr, 2.0)
    rgb = _dot_image(intr)
    R = np.eye(3)  # camera axes = world axes: moving along world x moves along camera x
    out, d = S.observe(rgb, depth, intr, R, cfg, np.random.default_rng(0), np.array([1.0, 0, 0]))
    assert d is depth
    flow = S.motion_flow_px(depth, intr, R, np.array([1.0, 0, 0]), 0.0)
    np.testing.assert_allclose(flow[..., 0], -32.0 * 1.0 / 2.0, rtol=1e-5)  # -fx v / z
    np.testing.assert_allclose(flow[..., 1], 0.0, atol=1e-9)
    streak = 16.0 * 0.5  # px: |flow| x exposure
    mu0, mv0, vu0, vv0 = _moments(rgb)
    mu, mv, vu, vv = _moments(out)
    assert vu == pytest.approx(vu0 + streak**2 / 12.0, rel=0.1)  # a box kernel of 8 px
    assert vv == pytest.approx(vv0, abs=1e-3)  # nothing across the motion
    assert mu == pytest.approx(mu0, abs=0.05) and mv == pytest.approx(mv0, abs=1e-6)


def test_a_yaw_smears_along_the_rows_and_a_climb_along_the_columns():
    intr = Intrinsics.from_fov(64, 48, 90.0, 90.0)  # fx = 32, fy = 24 px
    cfg = CameraNoise(exposure_s=0.1)
    depth, rgb = wall(intr, 2.0), _dot_image(intr)
    # a level camera looking along world x: camera x = -world y, y = -world z, z = world x
    R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    yaw, _ = S.observe(rgb, depth, intr, R, cfg, np.random.default_rng(0), None, 2.0)
    climb, _ = S.observe(
        rgb, depth, intr, R, cfg, np.random.default_rng(0), np.array([0.0, 0.0, 8.0])
    )
    _, _, vu0, vv0 = _moments(rgb)
    _, _, vu, vv = _moments(yaw)
    streak = 32.0 * 2.0 * 0.1  # the centre's flow fx w, over the exposure
    assert vu == pytest.approx(vu0 + streak**2 / 12.0, rel=0.15)
    assert vv == pytest.approx(vv0, abs=0.05)
    _, _, vu, vv = _moments(climb)
    streak = 24.0 * 8.0 / 2.0 * 0.1  # fy v / z
    assert vv == pytest.approx(vv0 + streak**2 / 12.0, rel=0.15)
    assert vu == pytest.approx(vu0, abs=0.05)


def test_the_flow_is_the_projection_of_the_moved_camera():
    """The motion field against a finite difference: move and turn the camera by a small
    dt, project the back-projected points again."""
    intr = Intrinsics.from_fov(40, 30, 80.0)
    depth = plane_depth(intr, (0.2, -0.1, -1.0), (0.0, 0.0, 2.5))
    c, s = np.cos(0.3), np.sin(0.3)
    R0 = np.array([[s, 0.0, c], [-c, 0.0, s], [0.0, -1.0, 0.0]])  # level, yawed 0.3 rad
    v, w = np.array([0.7, -0.4, 0.3]), 0.9
    flow = S.motion_flow_px(depth, intr, R0, v, w)
    dt = 1e-5
    pts_cam = pixel_rays(intr) * depth[..., None].astype(np.float64)
    pts_w = pts_cam @ R0.T  # camera at the origin at t = 0
    a = w * dt
    Rz = np.array([[np.cos(a), -np.sin(a), 0.0], [np.sin(a), np.cos(a), 0.0], [0.0, 0.0, 1.0]])
    R1, o1 = Rz @ R0, v * dt
    p1 = (pts_w - o1) @ R1
    u1 = intr.fx * p1[..., 0] / p1[..., 2] + intr.cx
    v1 = intr.fy * p1[..., 1] / p1[..., 2] + intr.cy
    u0, v0 = np.meshgrid(np.arange(intr.width), np.arange(intr.height))
    fd = np.stack([(u1 - u0) / dt, (v1 - v0) / dt], axis=-1)
    np.testing.assert_allclose(flow, fd, rtol=1e-3, atol=1e-2)


def test_a_still_camera_and_every_model_off_give_the_renders_own_arrays(paper_intr):
    rgb = np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8)
    depth = wall(paper_intr, 2.0)
    R = np.eye(3)
    off = CameraNoise()
    assert not off.on
    got = S.observe(rgb, depth, paper_intr, R, off, np.random.default_rng(0), np.ones(3), 1.0)
    assert got[0] is rgb and got[1] is depth
    blur = CameraNoise(exposure_s=0.05)
    got = S.observe(rgb, depth, paper_intr, R, blur, np.random.default_rng(0), np.zeros(3), 0.0)
    assert got[0] is rgb and got[1] is depth  # still: no blur, the same bytes
    moving = S.observe(rgb, depth, paper_intr, R, blur, np.random.default_rng(0), np.ones(3))
    assert not np.array_equal(moving[0], rgb)


def test_the_same_generator_gives_the_same_noisy_bytes_and_models_do_not_share_draws(
    paper_intr,
):
    rgb = np.full((224, 224, 3), 128, np.uint8)
    depth = wall(paper_intr, 3.0)
    both = CameraNoise(depth=True, rgb=True)

    def obs(cfg, sample):
        return S.observe(
            rgb, depth, paper_intr, np.eye(3), cfg, rng_for(9, Stage.CAPTURE, 0, sample)
        )

    a, b = obs(both, 0), obs(both, 0)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    c = obs(both, 1)
    assert not np.array_equal(a[0], c[0]) and not np.array_equal(a[1], c[1])
    # the depth's noise is the same with the RGB's on or off, and the other way round
    assert np.array_equal(obs(CameraNoise(depth=True), 0)[1], a[1])
    assert np.array_equal(obs(CameraNoise(rgb=True), 0)[0], a[0])


def test_the_noise_settings_keep_the_hash_until_a_model_is_on():
    base = parse_manifest({})
    assert parse_manifest({"camera": {"noise": {}}}).hash() == base.hash()
    # parameters of a model that is off change no data, so no hash
    assert parse_manifest({"camera": {"noise": {"depth_sigma0_m": 0.01}}}).hash() == base.hash()
    on = parse_manifest({"camera": {"noise": {"depth": True}}})
    assert on.hash() != base.hash()
    # with depth on, its parameters count, the RGB's do not
    tuned = parse_manifest({"camera": {"noise": {"depth": True, "depth_sigma0_m": 0.01}}})
    assert tuned.hash() != on.hash()
    rgb_param = parse_manifest({"camera": {"noise": {"depth": True, "rgb_full_well_e": 50.0}}})
    assert rgb_param.hash() == on.hash()
    blur = parse_manifest({"camera": {"noise": {"exposure_s": 0.01}}})
    assert blur.hash() not in (base.hash(), on.hash())


@pytest.mark.parametrize(
    ("noise", "words"),
    [
        ({"dept": True}, "[camera].noise.dept: unknown key; did you mean depth?"),
        ({"depth": "yes"}, "[camera].noise.depth"),
        ({"edge_dropout": 1.5}, "less than or equal to 1"),
        ({"exposure_s": -0.01}, "[camera].noise.exposure_s = -0.01"),
    ],
)
def test_a_bad_noise_setting_is_one_clear_line(noise, words):
    from datafactory.errors import ManifestError

    with pytest.raises(ManifestError) as e:
        parse_manifest({"camera": {"noise": noise}}, "m.toml")
    msg = str(e.value)
    assert "\n" not in msg and words in msg and msg.startswith("m.toml: ")


def test_a_misspelt_noise_table_is_named():
    from datafactory.errors import ManifestError

    with pytest.raises(ManifestError, match=r"\[camera.nosie\]: unknown table; did you mean"):
        parse_manifest({"camera": {"nosie": {"depth": True}}})
