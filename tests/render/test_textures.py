"""Textured rendering, checked against geometry: a captured pixel is the texel at the UV of
its ray's analytic hit point times the documented shading; far surfaces read filtered
(mip) levels; paint stays exactly (255, 0, 0); the hits every query returns carry the same
barycentrics."""

from __future__ import annotations

import numpy as np
from textured_scenes import (
    bilinear_wrap,
    cool_texture,
    floor_hits,
    floor_shading,
    looking_down,
    textured_quad,
)

from datafactory.camera import Intrinsics, pixel_rays
from datafactory.render.base import PAINT_RGB, Views
from datafactory.render.raycast import RaycastRenderer
from datafactory.scenes.textures import (
    log2_approx,
    mip_levels,
    prepare_texture,
    remap_red,
    too_red,
)
from datafactory.testing.reference import unpainted_hits_reference

TOL = 1  # uint8 levels: the renderer's float32 against this float64 reference, then rounding


def test_a_captured_pixel_is_the_texel_at_its_hit_uv_times_the_shading(tiny_intr):
    img = cool_texture(16, 24)
    scene = textured_quad(img, size_m=2.0)
    r = RaycastRenderer(scene, texture_cone_rad=1.0 / tiny_intr.fx)
    pose = looking_down(1.0, 1.0, 0.9)
    frame = r.render(tiny_intr, pose)
    inside, xy = floor_hits(tiny_intr, pose, 2.0)
    assert inside.mean() > 0.9
    # 24 texels over 2 m, 0.9 m away, 1/32 rad a pixel: 0.34 texels a pixel -> level 0
    expected = bilinear_wrap(img, xy[..., 0] / 2.0, xy[..., 1] / 2.0) * floor_shading()
    diff = np.abs(frame.rgb.astype(np.float64) - expected * 255.0)[inside]
    assert diff.max() <= TOL, diff.max()
    np.testing.assert_allclose(
        frame.depth_m[inside], 0.9 / np.abs(_dirs_z(tiny_intr, pose))[inside], rtol=1e-5
    )


def _dirs_z(intr: Intrinsics, pose) -> np.ndarray:
    return (pixel_rays(intr).reshape(-1, 3) @ pose.R.T)[:, 2].reshape(intr.shape)


def test_uvs_repeat_outside_the_unit_square(tiny_intr):
    img = cool_texture(8, 8, seed=3)
    scene = textured_quad(img, size_m=2.0, uv_repeats=3.0)  # UV in [0, 3]
    r = RaycastRenderer(scene, texture_cone_rad=1.0 / tiny_intr.fx)
    pose = looking_down(1.0, 1.0, 0.5)  # 12 texels a metre, 0.5 m: under a texel a pixel
    frame = r.render(tiny_intr, pose)
    inside, xy = floor_hits(tiny_intr, pose, 2.0)
    expected = bilinear_wrap(img, xy[..., 0] * 1.5, xy[..., 1] * 1.5) * floor_shading()
    assert np.abs(frame.rgb - expected * 255.0)[inside].max() <= TOL


def test_a_distant_checker_reads_its_mean_not_aliased_texels(tiny_intr):
    """1-texel checks, 4+ texels a pixel: the pyramid averages them; point samples would not."""
    checks = (np.indices((64, 64)).sum(0) % 2).astype(np.uint8)
    img = np.repeat((40 + 180 * checks)[..., None], 3, axis=2).astype(np.uint8)
    scene = textured_quad(img, size_m=16.0, uv_repeats=8.0)  # 32 texels a metre
    r = RaycastRenderer(scene, texture_cone_rad=1.0 / tiny_intr.fx)
    pose = looking_down(8.03, 7.91, 4.0)  # 4 m: 4 texels a pixel at the centre, more off it
    frame = r.render(tiny_intr, pose)
    inside, xy = floor_hits(tiny_intr, pose, 16.0)
    grey = frame.rgb[..., 1][inside].astype(np.float64)
    assert abs(grey.mean() - 130 * floor_shading()) <= 2, grey.mean()
    assert grey.std() < 2, grey.std()
    texel = np.floor(xy[inside] * 32.0).astype(int) % 64  # the texel under each pixel centre
    point = img[63 - texel[:, 1], texel[:, 0], 1].astype(np.float64)
    assert point.std() > 30  # point samples of level 0 alias: the test can tell


def test_paint_is_drawn_exactly_red_and_unshaded_over_textures(tiny_intr):
    scene = textured_quad(cool_texture(16, 16), size_m=2.0)
    r = RaycastRenderer(scene)
    pose = looking_down(1.0, 1.0, 0.9)
    v = np.array([[0.5, 0.5, 0.0], [1.5, 0.5, 0.0], [1.5, 1.5, 0.0]])  # paint on the floor
    frame = r.render(tiny_intr, pose, r.make_overlay(v, np.array([[0, 1, 2]])))
    assert frame.painted is not None and frame.painted.sum() > 100
    assert np.all(frame.rgb[frame.painted] == PAINT_RGB)
    assert not np.any(np.all(frame.rgb[~frame.painted] == PAINT_RGB, axis=-1))


def test_every_query_returns_the_same_barycentrics_and_cosines(tiny_intr):
    scene = textured_quad(cool_texture(16, 16), size_m=2.0)
    r = RaycastRenderer(scene, threads=1)
    pose = looking_down(1.0, 1.0, 0.9)
    dirs = pixel_rays(tiny_intr).reshape(-1, 3) @ pose.R.T
    overlay = r.make_overlay(
        np.array([[0.5, 0.5, 0.0], [1.5, 0.5, 0.0], [1.5, 1.5, 0.0]]), np.array([[0, 1, 2]])
    )
    views = Views(tiny_intr, pose.R, np.array([pose.t, pose.t + [0.1, 0.0, 0.0]]))
    idx_f, fast = r.unpainted_hits(overlay, views)
    idx_r, ref = unpainted_hits_reference(r, overlay, views)
    np.testing.assert_array_equal(idx_f, idx_r)
    for f in ("t_m", "prim", "normal", "bary", "cos_in"):
        np.testing.assert_array_equal(getattr(fast, f), getattr(ref, f), err_msg=f)
    # barycentrics rebuild the hit point: sum_k w_k p_k == o + t d
    hits = r.cast(pose.t, dirs)
    hit = hits.prim >= 0
    w = np.column_stack([1 - hits.bary[:, 0] - hits.bary[:, 1], hits.bary[:, 0], hits.bary[:, 1]])
    p = np.einsum("nk,nkc->nc", w[hit], scene.vertices[scene.faces[hits.prim[hit]]])
    np.testing.assert_allclose(p, pose.t + dirs[hit] * hits.t_m[hit, None], atol=1e-5)
    np.testing.assert_allclose(hits.cos_in[hit], np.abs(dirs[hit, 2]), atol=1e-6)


def test_shading_a_subset_of_hits_gives_the_same_colours(tiny_intr):
    """The paint labeller shades only unpainted pixels: a hit shades the same in any batch."""
    scene = textured_quad(cool_texture(16, 16), size_m=2.0)
    r = RaycastRenderer(scene)
    pose = looking_down(1.0, 1.0, 0.9)
    dirs = pixel_rays(tiny_intr).reshape(-1, 3) @ pose.R.T
    hits = r.cast(pose.t, dirs)
    pts = pose.t + dirs * np.where(np.isfinite(hits.t_m), hits.t_m, 0)[:, None]
    full = r.shade(pts, hits)
    sub = np.random.default_rng(0).permutation(len(dirs))[:777]
    np.testing.assert_array_equal(r.shade(pts[sub], hits.take(sub)), full[sub])


def test_the_pyramid_halves_to_one_texel_and_averages():
    img = cool_texture(12, 20)
    levels = mip_levels(img)
    assert [lv.shape[:2] for lv in levels] == [(12, 20), (6, 10), (3, 5), (2, 3), (1, 2), (1, 1)]
    np.testing.assert_allclose(
        levels[1].astype(float), img.reshape(6, 2, 10, 2, 3).mean((1, 3)), atol=0.5
    )


def test_log2_approx_is_exact_at_powers_of_two_and_close_between():
    x = np.float32(2.0) ** np.arange(-10, 12, dtype=np.float32)
    np.testing.assert_array_equal(log2_approx(x), np.arange(-10, 12, dtype=np.float32))
    y = np.geomspace(1e-3, 1e4, 1000).astype(np.float32)
    assert np.abs(log2_approx(y) - np.log2(y)).max() < 0.09


def test_red_texels_are_desaturated_one_by_one_and_counted():
    img = cool_texture(8, 8)
    img[2, 3] = (250, 10, 10)
    img[5, 1] = (200, 30, 40)
    tex, n = prepare_texture(img, np.ones(3), 65.0, "t")
    assert n == 2
    lv0 = tex.levels[0]
    keep = np.ones((8, 8), bool)
    keep[2, 3] = keep[5, 1] = False
    np.testing.assert_array_equal(lv0[keep], img[keep])
    luma = np.array([0.2126, 0.7152, 0.0722])
    for y, x in ((2, 3), (5, 1)):  # greyer, the same luminance (to rounding)
        new, old = lv0[y, x].astype(float), img[y, x].astype(float)
        assert np.ptp(new) < np.ptp(old) and abs(new @ luma - old @ luma) <= 1.0
    for lv in tex.levels:  # no level keeps a colour that reads as paint
        assert not too_red(lv.reshape(-1, 3), 65.0).any()
    again, n2 = remap_red(tex.levels, 65.0)
    assert n2 == 0 and all(np.array_equal(a, b) for a, b in zip(again, tex.levels, strict=True))


def test_too_red_agrees_with_the_plain_definition():
    from datafactory.scenes.materials import min_delta_e_to_red

    g = np.arange(4, 256, 8, dtype=np.uint8)  # a 32^3 grid of colours, and random ones
    grid = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(4)
    cols = np.concatenate([grid, rng.integers(0, 256, (3000, 3)).astype(np.uint8)])
    de = min_delta_e_to_red(cols)
    for thr in (20.0, 30.0, 65.0, 90.0, 120.0):
        np.testing.assert_array_equal(too_red(cols, thr), de <= thr + 5.0)
