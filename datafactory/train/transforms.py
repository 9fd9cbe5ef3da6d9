"""The paper's augmentations, with the labels moved exactly as the pixels are.

Pure numpy and OpenCV (no torch). Pixel coordinates follow the camera's convention
(:class:`datafactory.camera.Intrinsics`): x right, y down, the centre of pixel (i, j) at
the integer coordinates (j, i), so an image of width W spans x in [-0.5, W - 0.5].

One crop-and-rescale, :func:`crop_resize`, makes every network input (with the whole
image as its box when there is no augmentation), and :func:`crop_resize_pixels` is its
exact label map; :func:`flip_pixels` mirrors a label as :func:`flip_image` mirrors the
image. The networks regress labels in normalised coordinates (:func:`to_unit`), -1 and
+1 at the image's outer pixel edges, so a prediction means the same at any resolution.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from datafactory.types import F32


@dataclass(frozen=True)
class CropBox:
    """A crop in source pixels: columns [x0, x0 + w), rows [y0, y0 + h) (integers)."""

    x0: int
    y0: int
    w: int
    h: int

    @classmethod
    def whole(cls, width: int, height: int) -> CropBox:
        return cls(0, 0, int(width), int(height))


def random_crop_box(width: int, height: int, crop_min: float, rng: np.random.Generator) -> CropBox:
    """A crop keeping a fraction s ~ U[crop_min, 1] of each side (one s for both, so the
    aspect ratio is kept), at a uniformly drawn position."""
    s = float(rng.uniform(crop_min, 1.0)) if crop_min < 1.0 else 1.0
    w = min(width, max(1, int(round(s * width))))
    h = min(height, max(1, int(round(s * height))))
    x0 = int(rng.integers(0, width - w + 1))
    y0 = int(rng.integers(0, height - h + 1))
    return CropBox(x0, y0, w, h)


def crop_resize(
    img: np.ndarray, box: CropBox, out_wh: tuple[int, int], nearest: bool = False
) -> np.ndarray:
    """The ``box`` of ``img`` rescaled to ``out_wh`` = (W', H').

    Parameters
    ----------
    img : (H, W) or (H, W, C) array; uint8 or float32.
    nearest : nearest-neighbour sampling (for depth: never averages a wall with the
        void behind an edge, keeps 0 = no hit) instead of area/bilinear.

    Returns
    -------
    (H', W'[, C]) array of ``img``'s dtype. Both samplings map output pixel centre x' to
    source x = x0 + (x' + 0.5) w / W' - 0.5, the map :func:`crop_resize_pixels` inverts.
    """
    sub = img[box.y0 : box.y0 + box.h, box.x0 : box.x0 + box.w]
    if (box.w, box.h) == tuple(out_wh):
        return np.ascontiguousarray(sub)
    if nearest:
        interp = cv2.INTER_NEAREST_EXACT
    elif out_wh[0] < box.w and out_wh[1] < box.h:
        interp = cv2.INTER_AREA
    else:
        interp = cv2.INTER_LINEAR
    return cv2.resize(
        np.ascontiguousarray(sub), tuple(int(v) for v in out_wh), interpolation=interp
    )


def crop_resize_pixels(xy: np.ndarray, box: CropBox, out_wh: tuple[int, int]) -> F32:
    """Where source pixels ``xy`` (..., 2) land in :func:`crop_resize`'s output:
    x' = (x - x0 + 0.5) W' / w - 0.5, and the same for y. Returns float32."""
    p = np.asarray(xy, np.float64)
    sx, sy = out_wh[0] / box.w, out_wh[1] / box.h
    x = (p[..., 0] - box.x0 + 0.5) * sx - 0.5
    y = (p[..., 1] - box.y0 + 0.5) * sy - 0.5
    return np.stack([x, y], axis=-1).astype(np.float32)


MIRROR = np.arange(9).reshape(3, 3)[:, ::-1].ravel()  # [2, 1, 0, 5, 4, 3, 8, 7, 6]
"""A horizontal flip's permutation of the 3 x 3 candidates (row-major from the top left)."""


def flip_image(img: np.ndarray) -> np.ndarray:
    """Mirror left-right: column j goes to column W - 1 - j."""
    return np.ascontiguousarray(img[:, ::-1])


def flip_pixels(xy: np.ndarray, width: int) -> F32:
    """Mirror pixels as :func:`flip_image` mirrors the image: x -> W - 1 - x, y kept."""
    p = np.array(xy, np.float32)
    p[..., 0] = (width - 1) - p[..., 0]
    return p


def to_unit(xy: np.ndarray, width: int, height: int) -> F32:
    """Pixels (x right, y down) -> [-1, 1]: -1 and +1 at the outer pixel edges."""
    p = np.asarray(xy, np.float64)
    u = (p[..., 0] + 0.5) / width * 2.0 - 1.0
    v = (p[..., 1] + 0.5) / height * 2.0 - 1.0
    return np.stack([u, v], axis=-1).astype(np.float32)


def from_unit(uv: np.ndarray, width: int, height: int) -> F32:
    """The inverse of :func:`to_unit`, into an image of ``width`` x ``height`` pixels."""
    q = np.asarray(uv, np.float64)
    x = (q[..., 0] + 1.0) / 2.0 * width - 0.5
    y = (q[..., 1] + 1.0) / 2.0 * height - 0.5
    return np.stack([x, y], axis=-1).astype(np.float32)


@dataclass(frozen=True)
class NetSample:
    """One network input and its target, at the network's input size (W', H').

    rgb : (H', W', 3) uint8. depth_m : (H', W') float32 metres, 0 = no hit.
    target : (4,) float32 (goto_u, goto_v, lookat_u, lookat_v) in [-1, 1] (:func:`to_unit`).
    """

    rgb: np.ndarray
    depth_m: F32
    target: F32


def make_net_sample(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    goto: np.ndarray,
    lookat: np.ndarray,
    out_wh: tuple[int, int],
    box: CropBox | None = None,
    flip: bool = False,
) -> NetSample:
    """Crop (``box``; None = the whole image), rescale to ``out_wh`` and optionally
    mirror one sample, moving Goto and Lookat with the pixels.

    Parameters
    ----------
    rgb : (H, W, 3) uint8. depth_m : (H, W) float32, metres along the ray, 0 = no hit.
    goto, lookat : (2,) float32 pixels in the (H, W) image.
    """
    h, w = depth_m.shape
    box = box or CropBox.whole(w, h)
    img = crop_resize(rgb, box, out_wh)
    dep = crop_resize(np.asarray(depth_m, np.float32), box, out_wh, nearest=True)
    pix = crop_resize_pixels(np.stack([goto, lookat]), box, out_wh)
    if flip:
        img, dep, pix = flip_image(img), flip_image(dep), flip_pixels(pix, out_wh[0])
    target = to_unit(pix, out_wh[0], out_wh[1]).reshape(4)
    return NetSample(img, dep.astype(np.float32), target)
