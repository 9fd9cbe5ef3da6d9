"""Procedural materials: red-free palettes, pattern values, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from skimage.color import rgb2lab

from datafactory.errors import SceneError
from datafactory.scenes.materials import KINDS, SHADES, albedo, min_delta_e_to_red, random_material
from datafactory.scenes.mesh import PROCEDURAL_PATTERNS, Materials, Pattern


def _lab(rgb_u8: np.ndarray) -> np.ndarray:
    return rgb2lab(np.asarray(rgb_u8, np.float64) / 255.0)


def test_delta_e_of_red_itself_is_zero_and_far_colours_are_far():
    de = min_delta_e_to_red(np.array([[255, 0, 0], [0, 0, 255], [128, 128, 128]], np.uint8))
    assert de[0] == pytest.approx(0.0, abs=1e-6)
    assert de[1] > 100  # blue: 176 from red at full brightness, about 129 at its darkest shade
    assert de[2] > 90


def test_delta_e_takes_the_worst_shade_and_mix():
    # dark red (shade 0.25 of red) is farther from red than red itself: the minimum is at s = 1
    dark = np.array([[64, 0, 0]], np.uint8)
    assert min_delta_e_to_red(np.array([[255, 0, 0]], np.uint8))[0] < min_delta_e_to_red(dark)[0]
    # a pair whose ends are safe but whose mix passes through red-ish orange/pink is caught
    a, b = np.array([[255, 0, 255]], np.uint8), np.array([[255, 255, 0]], np.uint8)
    mixed = min_delta_e_to_red(a, b)[0]
    assert mixed < min(min_delta_e_to_red(a)[0], min_delta_e_to_red(b)[0])
    # brute force over a fine grid agrees with the sampled minimum for a single colour
    c = np.array([200, 120, 90], np.float64) / 255.0
    s = np.linspace(0.25, 1.0, 301)
    brute = np.linalg.norm(
        _lab(np.clip(c[None] * s[:, None] * 255, 0, 255)) - _lab(np.array([255, 0, 0])), axis=1
    )
    assert min_delta_e_to_red(np.array([[200, 120, 90]], np.uint8))[0] == pytest.approx(
        brute.min(), abs=1.0
    )
    assert len(SHADES) == 16


@pytest.mark.parametrize("kind", KINDS)
def test_random_material_is_red_free_and_two_coloured(kind):
    rng = np.random.default_rng(11)
    for threshold in (65.0, 80.0):
        mats = Materials.concat([random_material(rng, kind, threshold) for _ in range(25)])
        assert len(mats) == 25
        assert (min_delta_e_to_red(mats.color_a, mats.color_b) > threshold + 5).all()
        ab = np.linalg.norm(_lab(mats.color_a) - _lab(mats.color_b), axis=1)
        assert (ab > 8).all(), "a material is a flat single colour"
        assert mats.color_a.dtype == np.uint8 and mats.pattern.dtype == np.int32
        assert mats.scale_m.dtype == np.float32 and (mats.scale_m > 0).all()
        assert len(np.unique(mats.color_a, axis=0)) > 15  # varied between scenes


def test_random_material_is_deterministic_and_checks_kind():
    a = random_material(np.random.default_rng(3), "wall")
    b = random_material(np.random.default_rng(3), "wall")
    for f in ("color_a", "color_b", "pattern", "scale_m", "seed"):
        assert np.array_equal(getattr(a, f), getattr(b, f))
    with pytest.raises(SceneError, match="kind"):
        random_material(np.random.default_rng(0), "lava")


def _all_patterns(rng: np.random.Generator) -> Materials:
    base = random_material(rng, "furniture")
    n = len(PROCEDURAL_PATTERNS)  # SURFACE (imported textures) is not evaluated from points
    return Materials(
        np.repeat(base.color_a, n, 0),
        np.repeat(base.color_b, n, 0),
        np.arange(n, dtype=np.int32),
        np.full(n, 0.2, np.float32),
        np.arange(n, dtype=np.int32) * 7919,
    )


def test_albedo_in_range_and_textured_on_every_plane():
    rng = np.random.default_rng(0)
    mats = _all_patterns(rng)
    n = 4000
    for axis in range(3):
        pts = rng.uniform(-3, 3, (n, 3))
        pts[:, axis] = 1.5  # a plane
        nrm = np.zeros((n, 3), np.float32)
        nrm[:, axis] = -1.0 if axis == 1 else 1.0
        for m in range(len(mats)):
            a = albedo(mats, np.full(n, m, np.int32), pts, nrm)
            assert a.shape == (n, 3) and a.dtype == np.float32
            assert (a >= 0).all() and (a <= 1).all()
            assert a.var(axis=0).sum() > 1e-5, f"pattern {Pattern(m).name} is flat on plane {axis}"
            lo = np.minimum(mats.color_a[m], mats.color_b[m]) / 255.0 - 1e-6
            hi = np.maximum(mats.color_a[m], mats.color_b[m]) / 255.0 + 1e-6
            assert ((a >= lo) & (a <= hi)).all()  # only mixes of a and b


def test_albedo_is_a_pure_function_of_world_position():
    rng = np.random.default_rng(1)
    mats = _all_patterns(rng)
    pts = rng.uniform(-50, 50, (3000, 3))
    nrm = rng.normal(size=(3000, 3)).astype(np.float32)
    mid = rng.integers(0, len(mats), 3000).astype(np.int32)
    full = albedo(mats, mid, pts, nrm)
    perm = rng.permutation(3000)
    assert np.array_equal(albedo(mats, mid[perm], pts[perm], nrm[perm]), full[perm])
    assert np.array_equal(albedo(mats, mid[:10], pts[:10], nrm[:10]), full[:10])
    # normal length and sign do not matter, only its dominant axis
    assert np.array_equal(albedo(mats, mid, pts, -3.0 * nrm), full)
    # the per-material seed changes the texture
    other = Materials(mats.color_a, mats.color_b, mats.pattern, mats.scale_m, mats.seed + 1)
    assert not np.array_equal(albedo(other, mid, pts, nrm), full)


def test_albedo_is_continuous_for_noise():
    mats = _all_patterns(np.random.default_rng(2))
    x = np.linspace(0, 2, 2001)
    pts = np.stack([x, np.zeros_like(x), np.full_like(x, 0.37)], 1)
    nrm = np.tile(np.array([0, 1, 0], np.float32), (len(x), 1))
    a = albedo(mats, np.full(len(x), int(Pattern.NOISE), np.int32), pts, nrm)
    assert np.abs(np.diff(a, axis=0)).max() < 0.02  # smooth: no jumps between 1 mm steps


def test_albedo_of_no_points():
    mats = _all_patterns(np.random.default_rng(0))
    out = albedo(mats, np.zeros(0, np.int32), np.zeros((0, 3)), np.zeros((0, 3), np.float32))
    assert out.shape == (0, 3)
