"""CIELAB against reference values and OpenCV; ΔE counting; the rendered paint colour."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from conftest import cam_pose, paint_overlay, room_with_box
from skimage.color import rgb2lab

from datafactory.camera import Intrinsics
from datafactory.manifest import LabelsSection
from datafactory.render.base import PAINT_RGB
from datafactory.render.raycast import RaycastRenderer
from datafactory.stages.count import count_unseen, delta_e, rgb_to_lab

# sRGB (D65) -> CIELAB reference values (Lindbloom's calculator, 2 deg observer).
PATCHES = {
    (255, 255, 255): (100.0, 0.0, 0.0),
    (0, 0, 0): (0.0, 0.0, 0.0),
    (255, 0, 0): (53.24, 80.09, 67.20),
    (0, 255, 0): (87.73, -86.18, 83.18),
    (0, 0, 255): (32.30, 79.19, -107.86),
    (128, 128, 128): (53.59, 0.0, 0.0),
    (255, 255, 0): (97.14, -21.55, 94.48),
}


def test_lab_of_reference_patches_matches_published_values_and_opencv():
    rgb = np.array(list(PATCHES), np.uint8).reshape(1, -1, 3)
    expected = np.array(list(PATCHES.values()))
    ours = rgb_to_lab(rgb)[0]
    np.testing.assert_allclose(ours, expected, atol=0.05)
    np.testing.assert_allclose(ours, rgb2lab(rgb)[0], atol=1e-9)
    ocv = cv2.cvtColor(rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)[0]
    np.testing.assert_allclose(ours, ocv, atol=0.5)


def test_lab_agrees_with_opencv_over_random_colours():
    rgb = np.random.default_rng(0).integers(0, 256, (1, 2000, 3), dtype=np.uint8)
    ocv = cv2.cvtColor(rgb.astype(np.float32) / 255.0, cv2.COLOR_RGB2Lab)
    assert np.abs(rgb_to_lab(rgb) - ocv).max() < 0.5


def test_delta_e_is_the_cie76_distance():
    assert delta_e(np.array([255, 0, 0], np.uint8), PAINT_RGB) == pytest.approx(0.0)
    white = np.linalg.norm(np.subtract(PATCHES[(255, 255, 255)], PATCHES[(255, 0, 0)]))
    assert delta_e(np.array([255, 255, 255], np.uint8), PAINT_RGB) == pytest.approx(white, abs=0.05)


def test_count_and_centroid_of_unseen_pixels():
    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[:] = PAINT_RGB
    rgb[1, 2] = rgb[3, 4] = (0, 200, 0)  # far from red
    rgb[0, 0] = (250, 10, 5)  # nearly red: seen
    rgb[2, 5] = (30, 30, 200)  # not red, but no hit: sky does not count
    hit = np.ones((4, 6), bool)
    hit[2, 5] = False
    u = count_unseen(rgb, hit, PAINT_RGB, 65.0)
    assert u.count == 2
    np.testing.assert_allclose(u.centroid, [(2 + 4) / 2, (1 + 3) / 2])  # (x, y)
    assert u.mask.sum() == 2 and u.mask[1, 2] and u.mask[3, 4]
    none = count_unseen(np.full((4, 6, 3), PAINT_RGB, np.uint8), hit, PAINT_RGB, 65.0)
    assert none.count == 0 and np.isnan(none.centroid).all() and none.centroid.dtype == np.float32


def test_rendered_paint_stays_red_and_the_scene_never_does(tiny_intr: Intrinsics):
    from datafactory.scenes.procedural import ProceduralConfig, generate_scene

    cfg = LabelsSection()
    for scene in (
        room_with_box(),
        generate_scene(ProceduralConfig(rooms_x=2, rooms_y=2), np.random.default_rng(3)),
    ):
        r = RaycastRenderer(scene)
        lo, hi = scene.bounds
        pose = cam_pose((lo + hi) / 2 * [1, 1, 0] + [0, 0, 1.2], yaw=0.3, pitch=0.1)
        if r.distance(pose.t[None])[0] < 0.2:
            pose = cam_pose(lo + [0.8, 0.8, 1.2], yaw=0.8)
        plain = r.render(tiny_intr, pose)
        hit = plain.depth_m > 0
        # the scene itself is never taken for paint: every hit pixel is unseen
        assert count_unseen(plain.rgb, hit, PAINT_RGB, cfg.delta_e_threshold).count == hit.sum()
        _, ov = paint_overlay(r, plain.depth_m, tiny_intr, pose, cfg)
        moved = r.render(tiny_intr, pose.translated_cam(np.array([0.1, 0.0, 0.3])), ov)
        assert moved.painted.mean() > 0.5
        # paint is drawn unlit and flat: exactly the paint colour under the scene's lighting
        assert np.all(moved.rgb[moved.painted] == PAINT_RGB)
        assert delta_e(moved.rgb[moved.painted], PAINT_RGB).max() < cfg.delta_e_threshold
