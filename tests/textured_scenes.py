"""Tiny textured scenes and an independent texture lookup for the render and scene tests.

The expected colour of a pixel is computed here from the camera geometry alone (ray-plane
intersection, analytic UV, scipy's bilinear interpolation), never through the renderer."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.render.raycast import AMBIENT, LIGHT_DIR
from datafactory.scenes.mesh import Materials, Pattern, SceneMesh
from datafactory.scenes.textures import prepare_texture

QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]], np.int32)  # counter-clockwise seen from +z


def cool_texture(h: int, w: int, seed: int = 0) -> np.ndarray:
    """(h, w, 3) uint8 smooth greens and blues, far from the paint red."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((h // 4 + 2, w // 4 + 2, 3))
    yy, xx = np.mgrid[0:h, 0:w] / 4.0
    img = np.stack([map_coordinates(coarse[..., c], [yy, xx], order=1) for c in range(3)], -1)
    lo, hi = np.array([20, 70, 70]), np.array([110, 230, 230])
    return np.rint(lo + img * (hi - lo)).astype(np.uint8)


def surface_material(n: int = 1, texture: int = 0) -> Materials:
    white = np.full((n, 3), 255, np.uint8)
    return Materials(
        white,
        white.copy(),
        np.full(n, int(Pattern.SURFACE), np.int32),
        np.ones(n, np.float32),
        np.arange(n, dtype=np.int32),
        np.full(n, texture, np.int32),
    )


def textured_quad(image: np.ndarray, size_m: float = 2.0, uv_repeats: float = 1.0) -> SceneMesh:
    """A floor quad [0, size]^2 at z = 0 facing up, UV = xy / size * repeats."""
    s = size_m
    v = np.array([[0, 0, 0], [s, 0, 0], [s, s, 0], [0, s, 0]], np.float64)
    uv = (v[:, :2] / s * uv_repeats).astype(np.float32)
    tex, remapped = prepare_texture(image, np.ones(3), 65.0, "test")
    assert remapped == 0
    return SceneMesh(
        v,
        QUAD_FACES,
        np.zeros(2, np.int32),
        surface_material(),
        "quad",
        "imported",
        uv,
        None,
        (tex,),
    )


def looking_down(x: float, y: float, z: float) -> Pose:
    """A camera at (x, y, z) looking straight down (-z), image x along +x, image y along -y."""
    T = np.eye(4)
    T[:3, :3] = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]).T
    T[:3, 3] = (x, y, z)
    return Pose(T)


def floor_hits(intr: Intrinsics, pose: Pose, size_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(H, W) bool where a pixel's ray meets the floor quad, and (H, W, 2) the xy it meets."""
    d = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
    t = -pose.t[2] / d[:, 2]
    p = pose.t + d * t[:, None]
    inside = (p[:, 0] > 1e-6) & (p[:, 0] < size_m - 1e-6) & (p[:, 1] > 1e-6)
    inside &= p[:, 1] < size_m - 1e-6
    return inside.reshape(intr.shape), p[:, :2].reshape(*intr.shape, 2)


def bilinear_wrap(image: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """(..., 3) float in [0, 1]: image at UV (v up, repeating), bilinear -- scipy's, not ours."""
    h, w = image.shape[:2]
    rows = (1.0 - v) * h - 0.5
    cols = u * w - 0.5
    out = [
        map_coordinates(image[..., c].astype(np.float64), [rows, cols], order=1, mode="grid-wrap")
        for c in range(3)
    ]
    return np.stack(out, -1) / 255.0


def floor_shading() -> float:
    """The renderer's documented shading of an upward-facing surface."""
    return AMBIENT + (1.0 - AMBIENT) * abs(float(LIGHT_DIR[2]))
