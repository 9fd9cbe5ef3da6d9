"""Small raster drawings of a sample's images (OpenCV, BGR uint8): for pages that show many
thumbnails, where a matplotlib figure each would cost more than it shows.

The charts, and every image that needs a colour bar or axes, are in :mod:`.charts`.
"""

from __future__ import annotations

import cv2
import numpy as np

GOTO_BGR = (60, 220, 60)  # green, as charts.GOTO
LOOKAT_BGR = (255, 170, 0)  # azure, as charts.LOOKAT; both far from the red paint
PANEL_PX = 224


def scale_up(img: np.ndarray, px: int = PANEL_PX) -> np.ndarray:
    """``img`` enlarged by the integer factor that brings its width nearest ``px``."""
    s = max(1, px // img.shape[1])
    return cv2.resize(img, None, fx=s, fy=s, interpolation=cv2.INTER_NEAREST) if s > 1 else img


def depth_bgr(depth_m: np.ndarray) -> np.ndarray:
    """(H, W, 3) uint8: ``depth_m`` (metres, 0 = no hit) in turbo from 0 to its maximum,
    misses black."""
    d = np.asarray(depth_m, np.float64)
    top = d.max() if d.max() > 0 else 1.0
    out = cv2.applyColorMap(np.clip(d / top * 255, 0, 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    out[d <= 0] = 0
    return out


def _pt(p: np.ndarray, s: float) -> tuple[int, int]:
    return int(round((float(p[0]) + 0.5) * s - 0.5)), int(round((float(p[1]) + 0.5) * s - 0.5))


def crosshairs(rgb: np.ndarray, goto: np.ndarray, lookat: np.ndarray) -> np.ndarray:
    """``rgb`` (H, W, 3) enlarged to BGR, with Goto (green) and Lookat (azure) crosses at
    their (x, y) pixels (pixel centres at integers); a non-finite point is not drawn."""
    img = scale_up(np.ascontiguousarray(rgb[..., ::-1]))
    s = img.shape[1] / rgb.shape[1]
    for p, col in ((goto, GOTO_BGR), (lookat, LOOKAT_BGR)):
        if np.all(np.isfinite(p)):
            c = _pt(p, s)
            cv2.drawMarker(img, c, (0, 0, 0), cv2.MARKER_CROSS, 22, 4, cv2.LINE_AA)
            cv2.drawMarker(img, c, col, cv2.MARKER_CROSS, 20, 2, cv2.LINE_AA)
    return img
