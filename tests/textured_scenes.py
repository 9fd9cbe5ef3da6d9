"""Tiny textured scenes and an independent texture lookup for the render and scene tests.

The expected colour of a pixel is computed here from the camera geometry alone (ray-plane
intersection, analytic UV, scipy's bilinear interpolation), never through the renderer."""

from __future__ import annotations

import numpy as np
from scipy.ndimage import map_coordinates

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.render.shading import AMBIENT, LIGHT_DIR
from datafactory.scenes.mesh import Materials, Pattern, SceneMesh
from datafactory.scenes.textures import prepare_texture

QUAD_FACES = np.array([[0, 1, 2], [0, 2, 3]], np.int32)  # counter-clockwise seen from +z


def cool_texture(h: int, w: int, seed: int = 0, cell: int = 4) -> np.ndarray:
    """(h, w, 3) uint8 smooth greens and blues (features ``cell`` texels wide), far from
    the paint red."""
    rng = np.random.default_rng(seed)
    coarse = rng.random((h // cell + 2, w // cell + 2, 3))
    yy, xx = np.mgrid[0:h, 0:w] / float(cell)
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


# -- a textured interior, written as a GLB (y-up) and as an OBJ + MTL + PNGs (z-up) ------
ROOM = (4.0, 3.0, 2.5)
BOX = ((1.5, 1.0), (2.5, 2.0), 0.8)  # (x0, y0), (x1, y1), height


def interior_surfaces() -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(origin, edge 1, edge 2) of every quad, world z-up metres; the normal e1 x e2 points
    into free space and UV = (metres along e1, metres along e2): one repeat a metre."""
    X, Y, H = ROOM
    (x0, y0), (x1, y1), h = BOX
    dx, dy = x1 - x0, y1 - y0
    q = [
        ((0, 0, 0), (X, 0, 0), (0, Y, 0)),  # floor
        ((0, 0, H), (0, Y, 0), (X, 0, 0)),  # ceiling
        ((0, 0, 0), (0, Y, 0), (0, 0, H)),  # walls
        ((X, 0, 0), (0, 0, H), (0, Y, 0)),
        ((0, 0, 0), (0, 0, H), (X, 0, 0)),
        ((0, Y, 0), (X, 0, 0), (0, 0, H)),
        ((x0, y0, h), (dx, 0, 0), (0, dy, 0)),  # the box: top and four sides
        ((x0, y0, 0), (0, 0, h), (0, dy, 0)),
        ((x1, y0, 0), (0, dy, 0), (0, 0, h)),
        ((x0, y0, 0), (dx, 0, 0), (0, 0, h)),
        ((x0, y1, 0), (0, 0, h), (dx, 0, 0)),
    ]
    return [tuple(np.array(a, np.float64) for a in quad) for quad in q]  # type: ignore[misc]


def _quad(o: np.ndarray, e1: np.ndarray, e2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.stack([o, o + e1, o + e1 + e2, o + e2])
    l1, l2 = np.linalg.norm(e1), np.linalg.norm(e2)
    return v, np.array([[0, 0], [l1, 0], [l1, l2], [0, l2]], np.float64)


def interior_textures() -> list[np.ndarray]:
    return [cool_texture(64, 64, seed=10 + k, cell=8) for k in range(len(interior_surfaces()))]


def write_interior_glb(path) -> None:
    """The interior as a glTF binary: one node per surface, y-up (glTF's axes), PNGs inside."""
    import trimesh
    from PIL import Image

    to_yup = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # z-up (x, y, z) -> (x, z, -y)
    scene = trimesh.Scene()
    for k, ((o, e1, e2), img) in enumerate(
        zip(interior_surfaces(), interior_textures(), strict=True)
    ):
        v, uv = _quad(o, e1, e2)
        mat = trimesh.visual.material.PBRMaterial(
            baseColorTexture=Image.fromarray(img), name=f"m{k}"
        )
        mesh = trimesh.Trimesh(
            v @ to_yup.T,
            QUAD_FACES,
            visual=trimesh.visual.TextureVisuals(uv=uv, material=mat),
            process=False,
        )
        scene.add_geometry(mesh, node_name=f"surface{k:02d}")
    scene.export(path)


def write_interior_obj(folder) -> object:
    """The interior as room.obj + room.mtl + one PNG per surface (z-up, Kd 1 1 1)."""
    from PIL import Image

    obj, mtl, n = ["mtllib room.mtl"], [], 0
    for k, ((o, e1, e2), img) in enumerate(
        zip(interior_surfaces(), interior_textures(), strict=True)
    ):
        v, uv = _quad(o, e1, e2)
        Image.fromarray(img).save(folder / f"s{k}.png")
        mtl += [f"newmtl m{k}", "Kd 1 1 1", f"map_Kd s{k}.png"]
        obj.append(f"usemtl m{k}")
        obj += [f"v {a} {b} {c}" for a, b, c in v] + [f"vt {a} {b}" for a, b in uv]
        obj += [
            f"f {n + 1}/{n + 1} {n + 2}/{n + 2} {n + 3}/{n + 3}",
            f"f {n + 1}/{n + 1} {n + 3}/{n + 3} {n + 4}/{n + 4}",
        ]
        n += 4
    (folder / "room.mtl").write_text("\n".join(mtl) + "\n")
    (folder / "room.obj").write_text("\n".join(obj) + "\n")
    return folder / "room.obj"


def _lum(rgb: np.ndarray) -> np.ndarray:
    rgb = np.asarray(rgb, np.float64)
    return 0.299 * rgb[..., 0] + 0.587 * rgb[..., 1] + 0.114 * rgb[..., 2]


def surface_correlations(rgb, depth_m, pose, intr, min_pixels: int = 30) -> list[float]:
    """Pearson correlation, per interior surface seen by >= ``min_pixels`` pixels, of a
    capture's luminance with its texture's level-0 luminance at each pixel's UV (from the
    back-projected point, the surface's plane and its UV axes: no renderer involved)."""
    d = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
    depth = np.asarray(depth_m, np.float64).reshape(-1)
    p = pose.t + d * depth[:, None]
    lum = _lum(np.asarray(rgb).reshape(-1, 3))
    out = []
    for (o, e1, e2), img in zip(interior_surfaces(), interior_textures(), strict=True):
        n = np.cross(e1, e2)
        n /= np.linalg.norm(n)
        a = (p - o) @ (e1 / np.linalg.norm(e1))
        b = (p - o) @ (e2 / np.linalg.norm(e2))
        on = (depth > 0) & (np.abs((p - o) @ n) < 2e-3)
        on &= (
            (a > 0.01)
            & (a < np.linalg.norm(e1) - 0.01)
            & (b > 0.01)
            & (b < np.linalg.norm(e2) - 0.01)
        )
        if on.sum() < min_pixels:
            continue
        tex = _lum(bilinear_wrap(img, a[on], b[on]))
        if tex.std() < 1e-3:
            continue
        out.append(float(np.corrcoef(lum[on], tex)[0, 1]))
    return out
