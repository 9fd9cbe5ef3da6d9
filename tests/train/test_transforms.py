"""The augmentations move Goto and Lookat exactly as they move the pixels."""

from __future__ import annotations

import numpy as np
import pytest

from datafactory.train.transforms import (
    CropBox,
    crop_resize,
    crop_resize_pixels,
    flip_image,
    flip_pixels,
    from_unit,
    make_net_sample,
    random_crop_box,
    to_unit,
)


def test_flip_moves_a_marked_pixel_where_the_label_goes():
    img = np.zeros((48, 64), np.uint8)
    img[7, 5] = 255
    flipped = flip_image(img)
    y, x = np.argwhere(flipped == 255)[0]
    np.testing.assert_array_equal(flip_pixels(np.array([5.0, 7.0]), 64), [x, y])
    assert (x, y) == (58, 7)  # x -> W - 1 - x
    # the image centre is a fixed point; flipping twice is the identity
    np.testing.assert_array_equal(flip_pixels(np.array([31.5, 3.0]), 64), [31.5, 3.0])
    np.testing.assert_array_equal(
        flip_pixels(flip_pixels(np.array([[2.25, 1.0]]), 64), 64), [[2.25, 1.0]]
    )


def test_crop_without_rescale_shifts_a_marked_pixel_exactly():
    img = np.zeros((48, 64), np.float32)
    img[30, 40] = 1.0
    box = CropBox(10, 6, 50, 40)
    out = crop_resize(img, box, (50, 40))
    y, x = np.argwhere(out == 1.0)[0]
    np.testing.assert_array_equal(crop_resize_pixels(np.array([40.0, 30.0]), box, (50, 40)), [x, y])
    assert (x, y) == (30, 24)


@pytest.mark.parametrize(
    "box,out_wh",
    [
        (CropBox(0, 0, 64, 48), (112, 112)),  # the lite input: upscale, aspect changes
        (CropBox(3, 2, 58, 44), (112, 112)),  # a 90 % crop
        (CropBox(5, 4, 58, 43), (29, 21)),  # downscale (area)
        (CropBox(0, 0, 64, 48), (32, 24)),  # exactly half
    ],
)
def test_crop_resize_pixels_inverts_the_image_resampling_of_a_ramp(box, out_wh):
    """Bilinear and area resampling of a linear ramp are exact: output pixel x' holds the
    source coordinate it samples, and the label map sends that coordinate back to x'
    (to 0.01 px: OpenCV's area weights at a non-integer factor are off by 0.005 px)."""
    h, w = 48, 64
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    rx = crop_resize(xx, box, out_wh)
    ry = crop_resize(yy, box, out_wh)
    grid_y, grid_x = np.mgrid[0 : out_wh[1], 0 : out_wh[0]].astype(np.float32)
    got = crop_resize_pixels(np.stack([rx, ry], -1), box, out_wh)
    # interior only: at the borders the resampler clamps to the edge pixel
    sx, sy = out_wh[0] / box.w, out_wh[1] / box.h
    m = (
        (grid_x >= sx)
        & (grid_x < out_wh[0] - sx - 1)
        & (grid_y >= sy)
        & (grid_y < out_wh[1] - sy - 1)
    )
    np.testing.assert_allclose(got[..., 0][m], grid_x[m], atol=1e-2)
    np.testing.assert_allclose(got[..., 1][m], grid_y[m], atol=1e-2)


def test_nearest_depth_resampling_picks_the_pixel_under_each_centre():
    h, w = 48, 64
    ids = np.arange(h * w, dtype=np.float32).reshape(h, w)
    box, out_wh = CropBox(4, 3, 58, 43), (112, 112)
    out = crop_resize(ids, box, out_wh, nearest=True)
    src = np.stack([out % w, out // w], -1)
    back = crop_resize_pixels(src, box, out_wh)
    gy, gx = np.mgrid[0:112, 0:112]
    assert np.abs(back[..., 0] - gx).max() <= 0.5 * out_wh[0] / box.w + 1e-4
    assert np.abs(back[..., 1] - gy).max() <= 0.5 * out_wh[1] / box.h + 1e-4


def test_unit_coordinates_put_the_pixel_edges_at_plus_minus_one():
    np.testing.assert_allclose(
        to_unit(np.array([[-0.5, -0.5], [63.5, 47.5]]), 64, 48), [[-1, -1], [1, 1]]
    )
    np.testing.assert_allclose(to_unit(np.array([31.5, 23.5]), 64, 48), [0, 0])
    p = np.array([[5.0, 7.0], [60.25, 1.5]], np.float32)
    np.testing.assert_allclose(from_unit(to_unit(p, 64, 48), 64, 48), p, atol=1e-5)
    # the same unit point in a 2x image is the same spot: x2 = (x + 0.5) 2 - 0.5
    np.testing.assert_allclose(
        from_unit(to_unit(p, 64, 48), 128, 96), (p + 0.5) * 2 - 0.5, atol=1e-4
    )


def test_random_crops_keep_at_least_the_minimum_fraction(rng):
    for _ in range(200):
        b = random_crop_box(224, 224, 0.9, rng)
        assert 0.9 * 224 - 0.5 <= b.w <= 224 and b.w == b.h
        assert 0 <= b.x0 <= 224 - b.w and 0 <= b.y0 <= 224 - b.h
    assert random_crop_box(64, 48, 1.0, rng) == CropBox(0, 0, 64, 48)


@pytest.mark.parametrize("flip", [False, True])
def test_a_net_sample_labels_the_pixel_the_label_pointed_at(flip):
    """Encode each source pixel's position in the depth; after crop, rescale and flip the
    depth under the transformed Goto is (within half an output pixel) the label's pixel."""
    h, w = 48, 64
    ids = np.arange(h * w, dtype=np.float32).reshape(h, w)
    rgb = np.zeros((h, w, 3), np.uint8)
    goto, lookat = np.array([40.0, 30.0], np.float32), np.array([9.0, 5.0], np.float32)
    box = CropBox(4, 2, 58, 44)
    s = make_net_sample(rgb, ids, goto, lookat, (112, 112), box=box, flip=flip)
    assert s.rgb.shape == (112, 112, 3) and s.depth_m.shape == (112, 112)
    assert s.target.dtype == np.float32 and s.target.shape == (4,)
    px = from_unit(s.target.reshape(2, 2), 112, 112)
    for p, label in zip(px, (goto, lookat), strict=True):
        sid = s.depth_m[int(round(p[1])), int(round(p[0]))]
        src = np.array([sid % w, sid // w])
        assert np.abs(src - label).max() <= 1.0
    if not flip:
        np.testing.assert_allclose(px[0], crop_resize_pixels(goto, box, (112, 112)), atol=1e-4)
    else:
        want = flip_pixels(crop_resize_pixels(goto, box, (112, 112)), 112)
        np.testing.assert_allclose(px[0], want, atol=1e-4)
