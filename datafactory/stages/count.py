"""Counting unseen pixels (`datafactory count`): CIE76 ΔE from the paint colour in CIELAB.

This is the REFERENCE counter (:func:`count_unseen`): a full sRGB -> CIELAB conversion
(scikit-image, D65, 2° observer) of every pixel of every candidate image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from skimage.color import rgb2lab

from datafactory.types import F32, F64, U8, Bool


@dataclass(frozen=True)
class UnseenPixels:
    """count : N, unseen pixels; centroid : (2,) float32 (x, y) of them in pixels, NaN when
    N = 0; mask : (H, W) bool, the unseen pixels."""

    count: int
    centroid: F32
    mask: Bool


def rgb_to_lab(rgb_u8: U8) -> F64:
    """(..., 3) float64 CIELAB (L in [0, 100]) of (..., 3) uint8 sRGB, via skimage.color.rgb2lab."""
    rgb = np.asarray(rgb_u8)
    assert rgb.dtype == np.uint8, rgb.dtype
    return rgb2lab(rgb.astype(np.float64) / 255.0)


def delta_e(rgb_u8: U8, ref_rgb: tuple[int, int, int]) -> F64:
    """(...) float64 CIE76 ΔE (Euclidean distance in CIELAB) of each colour from ``ref_rgb``."""
    ref = rgb_to_lab(np.asarray(ref_rgb, np.uint8).reshape(1, 1, 3)).reshape(3)
    return np.linalg.norm(rgb_to_lab(rgb_u8) - ref, axis=-1)


def count_unseen(
    rgb_u8: U8, hit: Bool, paint_rgb: tuple[int, int, int], threshold: float
) -> UnseenPixels:
    """Unseen pixels of one candidate image.

    Parameters
    ----------
    rgb_u8 : (H, W, 3) uint8 sRGB render of the painted scene.
    hit : (H, W) bool, the pixel ray hit geometry (depth > 0).
    paint_rgb : the paint colour.
    threshold : ΔE above which a pixel is not paint (the paper's alpha = 65).
    """
    unseen = np.asarray(hit, bool) & (delta_e(rgb_u8, paint_rgb) > threshold)
    n = int(unseen.sum())
    if n == 0:
        return UnseenPixels(0, np.full(2, np.nan, np.float32), unseen)
    rows, cols = np.nonzero(unseen)
    return UnseenPixels(n, np.array([cols.mean(), rows.mean()], np.float32), unseen)


_LUTS: dict[tuple[tuple[int, int, int], float], np.ndarray] = {}


def far_from_paint(rgb_u8: U8, paint_rgb: tuple[int, int, int], threshold: float) -> Bool:
    """(N,) bool: ΔE(colour, paint) > threshold for (N, 3) uint8 colours, via a cached table.

    The table (2^24 int8, 16 MiB per process: -1 unknown, 0 near, 1 far) is filled
    with :func:`~datafactory.stages.count.delta_e` for the colours first met, so an
    entry is the reference's own answer for that colour.
    """
    r, g, b = (int(c) for c in paint_rgb)
    key = ((r, g, b), float(threshold))
    lut = _LUTS.get(key)
    if lut is None:
        lut = np.full(1 << 24, -1, np.int8)
        _LUTS[key] = lut
    c = np.asarray(rgb_u8, np.uint8).reshape(-1, 3)
    code = (
        (c[:, 0].astype(np.int32) << 16)
        | (c[:, 1].astype(np.int32) << 8)
        | c[:, 2].astype(np.int32)
    )
    got = lut[code]
    unknown = got < 0
    if unknown.any():
        new = np.unique(code[unknown])
        cols = np.stack([new >> 16, (new >> 8) & 255, new & 255], axis=-1).astype(np.uint8)
        lut[new] = delta_e(cols, key[0]) > threshold
        got = lut[code]
    return got.astype(bool)
