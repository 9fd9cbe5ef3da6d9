"""Image textures of imported scenes: baked and mip-mapped at import, sampled per pixel.

At import (:func:`prepare_texture`) an image becomes a :class:`~datafactory.scenes.mesh.Texture`:

1. alpha is dropped (surfaces are opaque) and an image larger than
   :data:`MAX_TEXTURE_PX` on a side is reduced to it by area averaging;
2. the material's colour factor (glTF ``baseColorFactor``, OBJ ``Kd``) is multiplied in,
   in linear light, and the result encoded back to sRGB (:func:`bake_factor`);
3. a mip pyramid is built, each level the 2x2 box average of the one before, in sRGB
   (:func:`mip_levels`), down to 1x1;
4. in every level, each texel that would read as paint -- within the ΔE threshold (+
   :data:`~datafactory.scenes.materials.RED_MARGIN`) of red under any shading the renderer
   applies -- is desaturated towards its own grey until it does not (:func:`remap_red`), so
   a red mug stays a mug, in greys. Bilinear mixes of two neighbouring texels are not
   checked (the procedural materials check their mixes).

At render time (:func:`sample_trilinear`) a hit's texel is the trilinear sample at its
interpolated UV (bilinear within a level, texture coordinates repeat outside [0, 1]; v
points up, so image row = (1 - v) * height) at the level of detail of its pixel's
footprint (:func:`level_of_detail`, a ray cone): distant and grazing surfaces read coarser
levels instead of aliasing.
"""

from __future__ import annotations

import numpy as np
from skimage.color import rgb2lab

from datafactory.scenes.materials import RED_MARGIN, min_delta_e_to_red
from datafactory.scenes.mesh import Texture
from datafactory.types import F32, F64, I64, U8, Bool

MAX_TEXTURE_PX = 4096
"""Longest side of a stored texture level 0; larger images are area-reduced to it."""
REMAP_RGB = (150, 150, 150)
"""What a too-red colour becomes when no desaturation clears it (the first release's grey)."""
DESATURATE_STEPS = (0.25, 0.5, 0.75, 1.0)
"""How far towards its own grey a too-red texel or vertex colour is moved, tried in order."""
MIN_COS = 1e-3
"""Grazing hits: the cosine in the level of detail is clamped to this."""
LOD_BIAS = -1.0
"""Added to the level of detail: read the level whose texels are half a pixel's footprint.
Against the exact box-filtered pixel (100 supersamples of level 0 per pixel, photo
textures, 224 px captures) captured luminance correlates 0.97 with it at -1, 0.94 at -0.5
and 0.88 at 0 (median over 98 surface views; README, "Imported scenes"), while a 1-texel
checker still reads as its flat mean."""

_RED_LAB = rgb2lab(np.array([1.0, 0.0, 0.0]))
_UNIQUE_CHUNK = 16384


# -- colour --------------------------------------------------------------------
def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB in [0, 1] -> linear light (IEC 61966-2-1)."""
    c = np.asarray(c, np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] -> sRGB in [0, 1]."""
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


_LIN_LUT = srgb_to_linear(np.arange(256) / 255.0)


def bake_factor(image: U8, factor_linear: F64) -> U8:
    """(H, W, 3) uint8 sRGB image times a (3,) linear colour factor, as sRGB uint8.

    A factor of exactly 1 returns the image unchanged (no rounding)."""
    f = np.asarray(factor_linear, np.float64).reshape(3)
    if np.all(f == 1.0):
        return np.ascontiguousarray(image, np.uint8)
    out = np.empty(image.shape, np.uint8)
    for c in range(3):  # one 256-entry table per channel
        lut = np.rint(linear_to_srgb(_LIN_LUT * f[c]) * 255.0).astype(np.uint8)
        out[..., c] = lut[image[..., c]]
    return out


def too_red(rgb_u8: U8, threshold: float) -> Bool:
    """(N,) bool: colours within ``threshold + RED_MARGIN`` ΔE (CIE76) of the paint red under
    some shading the renderer applies (:func:`~datafactory.scenes.materials.min_delta_e_to_red`).

    Computed once per distinct colour, equal to the plain definition: a colour within reach
    unshaded (s = 1 is a shade) is too red; a colour whose unshaded L*, a* or b* is below
    red's minus the distance, where that is positive, is not, because shading never raises
    them (exact when shading scales XYZ: f is concave with f'(s t) <= s^(-2/3) f'(t); the
    sRGB toe makes it non-uniform, and a test checks the rule on a 32^3 grid of colours
    and five thresholds); only the rest are tested at every shade."""
    c = np.ascontiguousarray(np.asarray(rgb_u8, np.uint8).reshape(-1, 3))
    if len(c) == 0:
        return np.zeros(0, bool)
    code = (c[:, 0].astype(np.int32) << 16) | (c[:, 1].astype(np.int32) << 8) | c[:, 2]
    uniq, inverse = np.unique(code, return_inverse=True)
    cols = np.stack([uniq >> 16, (uniq >> 8) & 255, uniq & 255], axis=1).astype(np.uint8)
    need = float(threshold) + RED_MARGIN
    lab = rgb2lab(cols.astype(np.float64)[None] / 255.0)[0]
    floor = _RED_LAB - need - 1e-6  # a component below a positive floor stays below it
    maybe = np.all((lab >= floor) | (floor <= 0), axis=1)
    # unshaded (s = 1, one of the shades) already within reach: too red, no need for the rest
    bad = np.linalg.norm(lab - _RED_LAB, axis=1) <= need
    maybe = np.flatnonzero(maybe & ~bad)
    for i0 in range(0, len(maybe), _UNIQUE_CHUNK):
        sel = maybe[i0 : i0 + _UNIQUE_CHUNK]
        bad[sel] = min_delta_e_to_red(cols[sel]) <= need
    return bad[inverse.reshape(-1)]


def remap_too_red(rgb_u8: U8, threshold: float) -> tuple[U8, Bool]:
    """(N, 3) uint8 colours with each too-red one (:func:`too_red`) desaturated: moved
    towards the grey of its own luminance (Rec. 709 weights on the sRGB values) by the
    first of :data:`DESATURATE_STEPS` that takes it far enough from red, so a texture
    keeps its light and dark (a grey is at least 104 ΔE from red); :data:`REMAP_RGB` if
    none does (thresholds near 100). Returns the colours and the (N,) mask of those
    changed."""
    c = np.asarray(rgb_u8, np.uint8).reshape(-1, 3)
    bad = too_red(c, threshold)
    if not bad.any():
        return c, bad
    out = c.copy()
    src = c[bad].astype(np.float32)
    grey = src @ np.array([0.2126, 0.7152, 0.0722], np.float32)
    fixed = np.tile(np.array(REMAP_RGB, np.uint8), (len(src), 1))
    todo = np.ones(len(src), bool)
    for k in DESATURATE_STEPS:
        cand = np.clip(np.rint(grey[:, None] + (src - grey[:, None]) * (1.0 - k)), 0, 255)
        cand = cand.astype(np.uint8)
        ok = todo & ~too_red(cand, threshold)
        fixed[ok] = cand[ok]
        todo &= ~ok
    out[bad] = fixed
    return out, bad


def remap_red(levels: tuple[U8, ...], threshold: float) -> tuple[tuple[U8, ...], int]:
    """Every level with its too-red texels desaturated (:func:`remap_too_red`).

    Returns the levels and how many level-0 texels were changed."""
    out, count = [], 0
    for k, lv in enumerate(levels):
        flat, bad = remap_too_red(lv.reshape(-1, 3), threshold)
        if bad.any():
            lv = flat.reshape(lv.shape)
        if k == 0:
            count = int(bad.sum())
        out.append(lv)
    return tuple(out), count


# -- pyramid ---------------------------------------------------------------------
def _halve(img: U8) -> U8:
    """2x2 box average (odd sizes: the last row / column repeated), rounded."""
    h, w = img.shape[:2]
    a = img.astype(np.float32)
    if h % 2:
        a = np.concatenate([a, a[-1:]], axis=0)
    if w % 2:
        a = np.concatenate([a, a[:, -1:]], axis=1)
    a = a.reshape(a.shape[0] // 2, 2, a.shape[1] // 2, 2, 3).mean(axis=(1, 3))
    return np.rint(a).astype(np.uint8)


def reduce_to(img: U8, max_px: int = MAX_TEXTURE_PX) -> U8:
    """The image, halved (area average) until no side exceeds ``max_px``."""
    while max(img.shape[:2]) > max_px:
        img = _halve(img)
    return img


def mip_levels(img: U8) -> tuple[U8, ...]:
    """(h, w, 3) uint8 -> levels from the image down to 1x1 (each :func:`_halve` of the last)."""
    levels = [np.ascontiguousarray(img, np.uint8)]
    while max(levels[-1].shape[:2]) > 1:
        levels.append(_halve(levels[-1]))
    return tuple(levels)


def prepare_texture(
    image: U8, factor_linear: F64, threshold: float, name: str
) -> tuple[Texture, int]:
    """An imported image as a stored texture (module doc, steps 1-4).

    Parameters
    ----------
    image : (H, W, 3 or 4) uint8 sRGB (alpha ignored)
    factor_linear : (3,) float, the material's colour factor in linear light
    threshold : the paint ΔE threshold

    Returns
    -------
    The texture, and how many level-0 texels were remapped away from red.
    """
    img = np.ascontiguousarray(np.asarray(image, np.uint8)[..., :3])
    img = bake_factor(reduce_to(img), factor_linear)
    levels, remapped = remap_red(mip_levels(img), threshold)
    return Texture(levels, name), remapped


# -- sampling --------------------------------------------------------------------
def level_table(textures: tuple[Texture, ...]) -> tuple[I64, I64]:
    """Lookup tables for :func:`sample_trilinear` over ``pack_textures(textures)``.

    Returns
    -------
    table : (T, L, 3) int64 (height, width, byte offset) of level l of texture t (levels
        past a texture's last repeat its last)
    n_levels : (T,) int64
    """
    from datafactory.scenes.mesh import pack_textures

    _, rows = pack_textures(textures)
    n_levels = np.array([len(t.levels) for t in textures], np.int64)
    table = np.zeros((len(textures), int(n_levels.max(initial=1)), 3), np.int64)
    for i, h, w, off in rows.tolist():
        k = int(np.sum((rows[:, 0] == i) & (rows[:, 3] < off)))
        table[i, k:] = (h, w, off)
    return table, n_levels


def log2_approx(x: F32) -> F32:
    """Piecewise-linear log2 of positive ``x``, exact at powers of two (within 0.09):
    ``x = m * 2**e`` with m in [0.5, 1) gives ``e - 2 + 2 m``.

    Built from :func:`numpy.frexp` and exact arithmetic, so it is the same bit for bit on
    every machine and whatever the array's length (a SIMD ``log2`` need not be); GPUs
    approximate their level of detail in much the same way."""
    m, e = np.frexp(np.asarray(x, np.float32))
    return (e.astype(np.float32) - np.float32(2.0) + np.float32(2.0) * m).astype(np.float32)


def level_of_detail(density: F32, t_m: F32, cos_in: F32, cone_rad: float) -> F32:
    """(N,) float32 mip level of hits (unclamped): log2 of the pixel footprint in texels.

    A pixel is a cone of ``cone_rad`` radians; at distance ``t_m`` it covers
    ``t * cone`` metres across, stretched by 1 / cos on a slanted surface; the geometric
    mean of the two axes, ``t * cone / sqrt(cos)``, times the triangle's texels per metre
    (``density``, :func:`face_texel_density`) is the footprint in texels; its log2 plus
    :data:`LOD_BIAS` is the level. (A negative level is magnification: level 0.)
    """
    c = np.maximum(np.asarray(cos_in, np.float32), np.float32(MIN_COS))
    texels = np.asarray(density, np.float32) * np.asarray(t_m, np.float32)
    texels *= np.float32(cone_rad)
    texels /= np.sqrt(c)
    return log2_approx(texels) + np.float32(LOD_BIAS)


def face_texel_density(vertices: F64, faces: np.ndarray, uv: F32, texture_hw: I64) -> F32:
    """(F,) float32 texels per metre of each face at level 0: ``sqrt(A_uv * H * W / A_world)``;
    0 for a face with no UV area.

    texture_hw : (F, 2) int64 (height, width) of each face's texture level 0.
    """
    p = np.asarray(vertices, np.float64)[faces]
    q = np.asarray(uv, np.float64)[faces]
    a_w = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    e1, e2 = q[:, 1] - q[:, 0], q[:, 2] - q[:, 0]
    a_uv = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    texels = a_uv * texture_hw[:, 0] * texture_hw[:, 1]
    return np.sqrt(texels / np.maximum(a_w, 1e-20)).astype(np.float32)


def _bilinear(pixels: U8, hwo: I64, u: F64, v: F64) -> F32:
    """(N, 3) float32 in [0, 1]: bilinear samples, wrapping, of one level per point."""
    h, w, off = hwo[:, 0], hwo[:, 1], hwo[:, 2]
    x = u * w - 0.5
    y = (1.0 - v) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx = (x - x0).astype(np.float32)[:, None]
    fy = (y - y0).astype(np.float32)[:, None]
    ix0 = np.mod(x0.astype(np.int64), w)
    iy0 = np.mod(y0.astype(np.int64), h)
    ix1 = np.where(ix0 + 1 == w, 0, ix0 + 1)
    iy1 = np.where(iy0 + 1 == h, 0, iy0 + 1)
    ch = np.arange(3)

    def tap(iy: np.ndarray, ix: np.ndarray) -> F32:
        return pixels[(off + (iy * w + ix) * 3)[:, None] + ch].astype(np.float32)

    top = tap(iy0, ix0) * (1 - fx) + tap(iy0, ix1) * fx
    bot = tap(iy1, ix0) * (1 - fx) + tap(iy1, ix1) * fx
    return np.asarray((top * (1 - fy) + bot * fy) * np.float32(1.0 / 255.0), np.float32)


def sample_trilinear(
    pixels: U8, table: I64, n_levels: I64, tex: np.ndarray, u: F64, v: F64, lod: F32
) -> F32:
    """(N, 3) float32 sRGB in [0, 1]: texture ``tex[i]`` at (``u[i]``, ``v[i]``), level ``lod[i]``
    (clamped to the pyramid), bilinear in the two levels around it and linear between them.

    pixels, table, n_levels : :func:`~datafactory.scenes.mesh.pack_textures` and :func:`level_table`.
    """
    tex = np.asarray(tex, np.intp)
    top = (n_levels[tex] - 1).astype(np.float32)
    lam = np.clip(np.nan_to_num(lod, nan=0.0, posinf=0.0, neginf=0.0), 0.0, top)
    lam = lam.astype(np.float32)
    l0 = np.floor(lam).astype(np.intp)
    frac = (lam - l0).astype(np.float32)[:, None]
    l1 = np.minimum(l0 + 1, top.astype(np.intp))
    c0 = _bilinear(pixels, table[tex, l0], u, v)
    c1 = _bilinear(pixels, table[tex, l1], u, v)
    return c0 + (c1 - c0) * frac


# -- photographs for procedural materials ---------------------------------------------
_PHOTOS: dict[int, Texture] = {}


def photo_texture(pattern: int) -> Texture:
    """The grey pyramid of a :data:`~datafactory.scenes.mesh.PHOTO_PATTERNS` photograph
    (``skimage.data`` brick, grass or gravel, 512 x 512), its luminance stretched so the
    2nd and 98th percentiles map to 0 and 255; cached per process. Its red channel is the
    mix of a material's two colours (0: ``color_a``, 1: ``color_b``)."""
    if pattern not in _PHOTOS:
        import skimage.data

        from datafactory.scenes.mesh import Pattern

        name, load = {
            int(Pattern.PHOTO_BRICK): ("brick", skimage.data.brick),
            int(Pattern.PHOTO_GRASS): ("grass", skimage.data.grass),
            int(Pattern.PHOTO_GRAVEL): ("gravel", skimage.data.gravel),
        }[int(pattern)]
        g = np.asarray(load(), np.float64)
        lo, hi = np.percentile(g, [2.0, 98.0])
        g = np.clip(np.rint((g - lo) / max(hi - lo, 1.0) * 255.0), 0, 255).astype(np.uint8)
        _PHOTOS[int(pattern)] = Texture(mip_levels(np.repeat(g[..., None], 3, axis=2)), name)
    return _PHOTOS[int(pattern)]
