"""Procedural materials: world-space texture patterns and red-free random palettes.

Red (255, 0, 0) is the paint colour, so no scene colour may come near it, under
any shading the renderer applies (sRGB albedo times ``s`` in [0.25, 1]) and any
mix of a material's two colours.
"""

from __future__ import annotations

import colorsys
from collections.abc import Callable

import numpy as np
from skimage.color import rgb2lab

from datafactory.errors import SceneError
from datafactory.scenes.mesh import Materials, Pattern
from datafactory.types import F32, I32, U8

KINDS = ("floor", "wall", "ceiling", "furniture", "wood", "metal", "plant")

SHADES = np.linspace(0.25, 1.0, 16)
MIXES = np.linspace(0.0, 1.0, 5)
_RED_LAB = rgb2lab(np.array([1.0, 0.0, 0.0]))
# a and b must differ by this much (CIE76) so no material is a flat colour
MIN_AB_DELTA_E = 10.0
RED_MARGIN = 5.0

# hash constants (odd 32-bit multipliers from murmur/xxhash-style finalisers)
_HX = np.uint32(0x8DA6B343)
_HY = np.uint32(0xD8163841)
_HS = np.uint32(0xCB1AB31F)
_HM = np.uint32(0x2C1B3C6D)
_S16 = np.uint32(16)
_INV32 = np.float32(2.0**-32)
_M2 = np.float32(-2.0)
_P3 = np.float32(3.0)
# Points are textured in chunks: temporaries under glibc's 128 KiB mmap threshold
# come from the heap, larger ones from fresh zeroed pages (2-3x slower overall).
_CHUNK = 30000


# -- noise ----------------------------------------------------------------------
def _mix(h: np.ndarray) -> F32:
    """uint32 avalanche (in place), as float32 in [0, 2**32): scale by _INV32 later."""
    h *= _HM
    h ^= h >> _S16
    return h.astype(np.float32)


def _cell_hash(ix: np.ndarray, iy: np.ndarray, seed_h: np.ndarray) -> F32:
    """float32 in [0, 1] per integer lattice cell; ``seed_h`` is ``seed * _HS``."""
    h = ix.astype(np.int32).view(np.uint32) * _HX
    h ^= iy.astype(np.int32).view(np.uint32) * _HY
    h ^= seed_h
    f = _mix(h)
    f *= _INV32
    return f


def value_noise(u: F32, v: F32, seed_h: np.ndarray) -> F32:
    """Smooth 2D value noise in [0, 1]: a hashed lattice, smoothstep-interpolated.

    u, v : (N,) float32, lattice units
    seed_h : (N,) uint32, the material seed times the seed multiplier
    """
    # in-place arithmetic throughout: this runs on every textured pixel
    fu = np.floor(u)
    fv = np.floor(v)
    ax0 = fu.astype(np.int32).view(np.uint32)
    ax0 *= _HX
    ax1 = ax0 + _HX  # (i + 1) * A = i * A + A: no second multiply
    by0 = fv.astype(np.int32).view(np.uint32)
    by0 *= _HY
    by1 = by0 + _HY
    by0 ^= seed_h
    by1 ^= seed_h
    tu = u - fu
    tv = v - fv
    np.multiply(tu, _M2, out=fu)
    fu += _P3
    tu *= tu
    tu *= fu
    np.multiply(tv, _M2, out=fv)
    fv += _P3
    tv *= tv
    tv *= fv
    h00 = _mix(ax0 ^ by0)
    h10 = _mix(ax1 ^ by0)
    h01 = _mix(ax0 ^ by1)
    h11 = _mix(ax1 ^ by1)
    h10 -= h00
    h10 *= tu
    h10 += h00
    h11 -= h01
    h11 *= tu
    h11 += h01
    h11 -= h10
    h11 *= tv
    h11 += h10
    h11 *= _INV32
    return h11


# -- patterns (u, v in pattern periods) -------------------------------------------
def _flat_noise(u: F32, v: F32, s: np.ndarray) -> F32:
    return 0.25 * value_noise(u, v, s)


def _checker(u: F32, v: F32, s: np.ndarray) -> F32:
    c = ((np.floor(u).astype(np.int32) ^ np.floor(v).astype(np.int32)) & 1).astype(np.float32)
    return 0.82 * c + 0.18 * value_noise(u * 3.0, v * 3.0, s)


def _stripes(u: F32, v: F32, s: np.ndarray) -> F32:
    c = ((u - np.floor(u)) < 0.5).astype(np.float32)
    return 0.85 * c + 0.15 * value_noise(u * 4.0, v * 4.0, s)


def _noise(u: F32, v: F32, s: np.ndarray) -> F32:
    # two octaves; the offset decorrelates the second octave's lattice from the first
    return 0.6 * value_noise(u, v, s) + 0.4 * value_noise(u * 2.7 + 17.3, v * 2.7 + 5.1, s)


def _brick(u: F32, v: F32, s: np.ndarray) -> F32:
    # one course per period, bricks twice as long as a course, every other course offset
    row = np.floor(v)
    ub = u * 0.5 + 0.5 * (row.astype(np.int32) & 1)
    col = np.floor(ub)
    fu = ub - col
    fv = v - row
    mortar = (fv < 0.09) | (fu < 0.045)
    body = 0.35 * _cell_hash(col.astype(np.int32), row.astype(np.int32), s)
    return np.where(mortar, np.float32(1.0), body).astype(np.float32)


def _grain(u: F32, v: F32, s: np.ndarray) -> F32:
    # planks one period wide along v; rings run along u, bent by stretched noise
    row = np.floor(v)
    n = value_noise(u * 0.5, v * 4.0, s)
    ring = 6.0 * v + 2.5 * n + 7.0 * _cell_hash(row.astype(np.int32), row.astype(np.int32), s)
    ring = ring - np.floor(ring)
    t = 0.1 + 0.7 * ring * ring
    return np.where(v - row < 0.03, np.float32(1.0), t).astype(np.float32)


_PATTERNS: dict[int, Callable[..., F32]] = {
    Pattern.FLAT_NOISE: _flat_noise,
    Pattern.CHECKER: _checker,
    Pattern.STRIPES: _stripes,
    Pattern.NOISE: _noise,
    Pattern.BRICK: _brick,
    Pattern.GRAIN: _grain,
}


def albedo(materials: Materials, material_id: I32, points: np.ndarray, normals: np.ndarray) -> F32:
    """sRGB albedo of surface points, from their material's world-space pattern.

    Tri-planar style: the texture plane is spanned by the two world axes
    orthogonal to the dominant axis of ``|normal|`` (walls: horizontal axis and
    z, so bricks and stripes stand upright), in units of ``scale_m``.

    Parameters
    ----------
    materials : Materials
    material_id : (N,) int, index into ``materials``
    points : (N, 3) float64, world metres
    normals : (N, 3) float, any length

    Returns
    -------
    (N, 3) float32 sRGB in [0, 1] (not linear)
    """
    mid = np.asarray(material_id, dtype=np.intp)
    p = np.asarray(points)
    nrm = np.asarray(normals)
    n_pts = len(mid)
    out = np.empty((n_pts, 3), np.float32)
    if n_pts == 0:
        return out
    inv_scale = (1.0 / np.maximum(materials.scale_m.astype(np.float64), 1e-4)).astype(np.float32)
    seed_h = materials.seed.astype(np.int32).view(np.uint32) * _HS
    pattern = materials.pattern.astype(np.intp)
    a = materials.color_a.astype(np.float32) / np.float32(255.0)
    d = materials.color_b.astype(np.float32) / np.float32(255.0) - a
    cols = [(np.ascontiguousarray(a[:, c]), np.ascontiguousarray(d[:, c])) for c in range(3)]
    n_chunks = -(-n_pts // _CHUNK)
    step = -(-n_pts // n_chunks)
    for i0 in range(0, n_pts, step):
        i1 = min(i0 + step, n_pts)
        m = mid[i0:i1]
        t = _pattern_value(p[i0:i1], nrm[i0:i1], m, inv_scale, seed_h, pattern)
        for c, (ac, dc) in enumerate(cols):
            o = np.take(dc, m)
            o *= t
            o += np.take(ac, m)
            out[i0:i1, c] = o
    return out


def tri_planar_uv(points: np.ndarray, normals: np.ndarray, inv_scale: F32) -> tuple[F32, F32]:
    """(u, v) float32 texture coordinates of world points as :func:`albedo` takes them: the
    two world axes orthogonal to the dominant axis of ``|normal|``, times ``inv_scale``
    ((N,) float32, 1 / pattern period)."""
    p = np.asarray(points)
    nrm = np.asarray(normals)
    ax, ay, az = np.abs(nrm[:, 0]), np.abs(nrm[:, 1]), np.abs(nrm[:, 2])
    dom_x = (ax >= ay) & (ax >= az)
    dom_z = (az >= ay) & ~dom_x
    u = np.where(dom_x, p[:, 1].astype(np.float32), p[:, 0].astype(np.float32))
    u *= inv_scale
    v = np.where(dom_z, p[:, 1].astype(np.float32), p[:, 2].astype(np.float32))
    v *= inv_scale
    return u, v


def _pattern_value(
    p: np.ndarray,
    nrm: np.ndarray,
    m: np.ndarray,
    inv_scale: F32,
    seed_h: np.ndarray,
    pattern: np.ndarray,
) -> F32:
    """(n,) float32 pattern value in [0, 1] of one chunk of points."""
    n_pts = len(m)
    ax = np.abs(nrm[:, 0])
    ay = np.abs(nrm[:, 1])
    az = np.abs(nrm[:, 2])
    dom_x = (ax >= ay) & (ax >= az)
    dom_z = az >= ay
    dom_z &= ~dom_x
    sc = np.take(inv_scale, m)
    x = p[:, 0].astype(np.float32)
    y = p[:, 1].astype(np.float32)
    u = np.where(dom_x, y, x)
    u *= sc
    v = np.where(dom_z, y, p[:, 2].astype(np.float32))
    v *= sc
    sh = np.take(seed_h, m)
    pat = np.take(pattern, m)
    lo, hi = int(pat.min()), int(pat.max())
    fn = _PATTERNS.get(lo)
    if lo == hi and fn is not None:  # the common case: one surface, one pattern
        t = fn(u, v, sh)
    else:
        t = np.zeros(n_pts, np.float32)  # unknown pattern codes show colour a
        for code in range(lo, hi + 1):
            fn = _PATTERNS.get(code)
            sel = np.flatnonzero(pat == code)
            if fn is None or len(sel) == 0:
                continue
            t[sel] = fn(u[sel], v[sel], sh[sel])
    np.clip(t, 0.0, 1.0, out=t)
    return t


# -- red check -------------------------------------------------------------------
def min_delta_e_to_red(rgb_u8: U8, other_u8: U8 | None = None) -> np.ndarray:
    """Smallest CIE76 ΔE (Lab, D65) to pure red over every shading the renderer applies.

    Parameters
    ----------
    rgb_u8 : (N, 3) uint8 sRGB
    other_u8 : (N, 3) uint8 sRGB, optional
        If given, colour ``i`` stands for every linear mix of ``rgb_u8[i]`` and
        ``other_u8[i]`` (a material's ``color_a`` and ``color_b``), checked at
        :data:`MIXES`.

    Returns
    -------
    (N,) float64, minimum over shading factors :data:`SHADES` (and mixes)
    """
    c = np.asarray(rgb_u8, np.float64).reshape(-1, 3) / 255.0
    if other_u8 is None:
        cols = c[:, None, :]
    else:
        o = np.asarray(other_u8, np.float64).reshape(-1, 3) / 255.0
        cols = c[:, None, :] + MIXES[None, :, None] * (o - c)[:, None, :]
    shaded = cols[:, :, None, :] * SHADES[None, None, :, None]
    de = np.linalg.norm(rgb2lab(shaded) - _RED_LAB, axis=-1)
    return de.reshape(len(c), -1).min(axis=1)


def _delta_e(a_u8: np.ndarray, b_u8: np.ndarray) -> float:
    lab = rgb2lab(np.stack([a_u8, b_u8]).astype(np.float64) / 255.0)
    return float(np.linalg.norm(lab[0] - lab[1]))


# -- palettes --------------------------------------------------------------------
def _hsv_u8(h_deg: float, s: float, v: float) -> np.ndarray:
    r, g, b = colorsys.hsv_to_rgb(
        (h_deg % 360.0) / 360.0, min(max(s, 0.0), 1.0), min(max(v, 0.0), 1.0)
    )
    return np.rint(np.array([r, g, b]) * 255.0).astype(np.uint8)


def _u(rng: np.random.Generator, lo: float, hi: float) -> float:
    return float(rng.uniform(lo, hi))


def _draw(rng: np.random.Generator, kind: str) -> tuple[Pattern, float, np.ndarray, np.ndarray]:
    """One candidate (pattern, scale_m, color_a, color_b) for ``kind``; not yet red-checked."""
    pick = float(rng.random())
    hue = _u(rng, 0.0, 360.0)
    if kind == "floor":
        if pick < 0.35:  # tiles
            v = _u(rng, 0.55, 0.95)
            a = _hsv_u8(hue, _u(rng, 0.0, 0.25), v)
            b = _hsv_u8(hue + _u(rng, -25, 25), _u(rng, 0.0, 0.3), v - _u(rng, 0.2, 0.45))
            return Pattern.CHECKER, _u(rng, 0.3, 0.8), a, b
        if pick < 0.65:  # wooden planks
            h, s, v = _u(rng, 28, 50), _u(rng, 0.25, 0.55), _u(rng, 0.45, 0.8)
            a = _hsv_u8(h, s, v)
            b = _hsv_u8(h + _u(rng, -4, 4), s + _u(rng, 0.0, 0.1), v * _u(rng, 0.55, 0.75))
            return Pattern.GRAIN, _u(rng, 0.1, 0.25), a, b
        if pick < 0.85:  # concrete
            v = _u(rng, 0.4, 0.75)
            a = _hsv_u8(hue, _u(rng, 0.0, 0.08), v)
            b = _hsv_u8(hue, _u(rng, 0.0, 0.08), v + _u(rng, -0.3, -0.15))
            return Pattern.NOISE, _u(rng, 0.15, 0.6), a, b
        v = _u(rng, 0.3, 0.7)  # carpet
        a = _hsv_u8(hue, _u(rng, 0.2, 0.6), v)
        b = _hsv_u8(hue + _u(rng, -15, 15), _u(rng, 0.2, 0.6), v * _u(rng, 0.55, 0.75))
        return Pattern.NOISE, _u(rng, 0.03, 0.12), a, b
    if kind == "wall":
        if pick < 0.4:  # plaster
            v = _u(rng, 0.7, 0.95)
            a = _hsv_u8(hue, _u(rng, 0.03, 0.3), v)
            b = _hsv_u8(hue + _u(rng, -10, 10), _u(rng, 0.05, 0.35), v - _u(rng, 0.12, 0.25))
            return Pattern.NOISE, _u(rng, 0.3, 1.2), a, b
        if pick < 0.65:  # brick or block, light mortar
            if rng.random() < 0.5:
                a = _hsv_u8(_u(rng, 30, 60), _u(rng, 0.15, 0.45), _u(rng, 0.45, 0.8))
            else:
                a = _hsv_u8(hue, _u(rng, 0.0, 0.12), _u(rng, 0.4, 0.85))
            b = _hsv_u8(_u(rng, 30, 60), _u(rng, 0.0, 0.08), _u(rng, 0.75, 0.95))
            return Pattern.BRICK, _u(rng, 0.075, 0.25), a, b
        if pick < 0.85:  # striped wallpaper
            a = _hsv_u8(hue, _u(rng, 0.1, 0.5), _u(rng, 0.6, 0.95))
            b = _hsv_u8(
                hue + _u(rng, 30, 180) * (1 if rng.random() < 0.5 else -1),
                _u(rng, 0.1, 0.5),
                _u(rng, 0.5, 0.95),
            )
            return Pattern.STRIPES, _u(rng, 0.04, 0.3), a, b
        v = _u(rng, 0.6, 0.95)  # wall tiles
        a = _hsv_u8(hue, _u(rng, 0.05, 0.4), v)
        b = _hsv_u8(hue + _u(rng, -30, 30), _u(rng, 0.05, 0.4), v - _u(rng, 0.15, 0.35))
        return Pattern.CHECKER, _u(rng, 0.1, 0.3), a, b
    if kind == "ceiling":
        v = _u(rng, 0.8, 0.98)
        a = _hsv_u8(hue, _u(rng, 0.0, 0.08), v)
        b = _hsv_u8(hue, _u(rng, 0.0, 0.1), v - _u(rng, 0.12, 0.25))
        if pick < 0.6:
            return Pattern.NOISE, _u(rng, 0.2, 1.0), a, b
        return Pattern.CHECKER, _u(rng, 0.5, 0.7), a, b
    if kind == "wood":
        h, s, v = _u(rng, 28, 52), _u(rng, 0.25, 0.6), _u(rng, 0.35, 0.85)
        a = _hsv_u8(h, s, v)
        b = _hsv_u8(h + _u(rng, -5, 5), s + _u(rng, 0.0, 0.12), v * _u(rng, 0.5, 0.75))
        return Pattern.GRAIN, _u(rng, 0.05, 0.2), a, b
    if kind == "metal":
        hm = _u(rng, 180, 240) if rng.random() < 0.5 else hue
        v = _u(rng, 0.35, 0.85)
        a = _hsv_u8(hm, _u(rng, 0.0, 0.15), v)
        b = _hsv_u8(
            hm, _u(rng, 0.0, 0.15), v + (_u(rng, 0.15, 0.3) if v < 0.6 else -_u(rng, 0.15, 0.3))
        )
        if pick < 0.7:
            return Pattern.NOISE, _u(rng, 0.02, 0.1), a, b
        return Pattern.STRIPES, _u(rng, 0.03, 0.12), a, b
    if kind == "furniture":
        a = _hsv_u8(hue, _u(rng, 0.1, 0.8), _u(rng, 0.2, 0.9))
        b = _hsv_u8(hue + _u(rng, -60, 60), _u(rng, 0.1, 0.8), _u(rng, 0.2, 0.9))
        pattern = (Pattern.NOISE, Pattern.STRIPES, Pattern.CHECKER, Pattern.GRAIN)[
            int(rng.integers(4))
        ]
        scale = {
            Pattern.NOISE: (0.05, 0.4),
            Pattern.STRIPES: (0.03, 0.2),
            Pattern.CHECKER: (0.05, 0.3),
            Pattern.GRAIN: (0.05, 0.2),
        }[pattern]
        return pattern, _u(rng, *scale), a, b
    if kind == "plant":  # leaves: greens, mottled
        h = _u(rng, 75, 150)
        v = _u(rng, 0.25, 0.6)
        a = _hsv_u8(h, _u(rng, 0.35, 0.75), v)
        b = _hsv_u8(h + _u(rng, -15, 15), _u(rng, 0.3, 0.7), v * _u(rng, 0.55, 0.8))
        return Pattern.NOISE, _u(rng, 0.03, 0.1), a, b
    if kind == "_cool":  # fallback far from red: blues, greens, greys
        h = _u(rng, 100, 260)
        v = _u(rng, 0.3, 0.8)
        a = _hsv_u8(h, _u(rng, 0.0, 0.6), v)
        b = _hsv_u8(h + _u(rng, -20, 20), _u(rng, 0.0, 0.6), v + (0.2 if v < 0.55 else -0.2))
        return Pattern.NOISE, _u(rng, 0.1, 0.6), a, b
    raise SceneError(f"unknown material kind {kind!r}; expected one of {', '.join(KINDS)}")


PHOTO_KINDS = ("floor", "wall", "ceiling")
"""The material kinds that may be photographic (``photo_texture_probability``)."""
_PHOTO_CHOICES: dict[str, tuple[tuple[Pattern, float, float], ...]] = {
    # (pattern, scale_m range): one photograph spans scale_m metres
    "wall": ((Pattern.PHOTO_BRICK, 1.2, 2.4),),
    "floor": ((Pattern.PHOTO_GRAVEL, 0.8, 1.6), (Pattern.PHOTO_GRASS, 0.8, 1.6)),
    "ceiling": ((Pattern.PHOTO_GRAVEL, 1.5, 3.0),),
}


def photo_material(rng: np.random.Generator, kind: str, base: Materials) -> Materials:
    """``base`` (one material from :func:`random_material`, its colours red-checked over
    every mix) with its pattern replaced by a photograph of ``skimage.data`` for ``kind``
    (wall: brick; floor: gravel or grass; ceiling: gravel), tinted by mixing ``color_a``
    and ``color_b`` by the photo's luminance, one photo every ``scale_m`` metres."""
    choices = _PHOTO_CHOICES[kind]
    pattern, lo, hi = choices[int(rng.integers(len(choices)))]
    return Materials(
        base.color_a,
        base.color_b,
        np.array([int(pattern)], np.int32),
        np.array([_u(rng, lo, hi)], np.float32),
        base.seed,
    )


def random_material(rng: np.random.Generator, kind: str, red_threshold: float = 65.0) -> Materials:
    """One (M=1) plausible two-colour material for ``kind``, kept far from paint red.

    Colours are redrawn until every shade and mix of them is more than
    ``red_threshold + 5`` ΔE from red and ``color_a``/``color_b`` differ by more
    than 10 ΔE; if a kind's palette keeps failing (a very high threshold) it
    falls back to cool blues, greens and greys.

    Parameters
    ----------
    rng : numpy.random.Generator, the only source of randomness
    kind : one of ``floor, wall, ceiling, furniture, wood, metal``
    red_threshold : float, CIE76 ΔE
    """
    if kind not in KINDS:
        raise SceneError(f"unknown material kind {kind!r}; expected one of {', '.join(KINDS)}")
    need = red_threshold + RED_MARGIN
    for attempt in range(128):
        pattern, scale, a, b = _draw(rng, kind if attempt < 64 else "_cool")
        if _delta_e(a, b) <= MIN_AB_DELTA_E:
            continue
        if min_delta_e_to_red(a[None], b[None])[0] <= need:
            continue
        return Materials(
            a[None].astype(np.uint8),
            b[None].astype(np.uint8),
            np.array([int(pattern)], np.int32),
            np.array([scale], np.float32),
            np.array([rng.integers(0, 2**31 - 1)], np.int32),
        )
    raise SceneError(
        f"no {kind!r} colours found more than red_threshold={red_threshold} (+{RED_MARGIN} margin) ΔE from red; "
        "use a threshold below about 100"
    )
