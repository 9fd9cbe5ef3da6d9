"""Shading, shared by every backend: the colour of a hit from its triangle, its
barycentrics and its distance, so two backends that find the same hit shade it alike.

One model for procedural and imported scenes: a pixel's sRGB colour is its
albedo times ``s = AMBIENT + (1 - AMBIENT) * |n . L|``, ``n`` the hit triangle's normal and
``L`` = :data:`LIGHT_DIR`, one distant light from above (mostly +z, a little from +x and
+y), two-sided (the absolute value), with no shadows. The albedo is the material's: a
procedural pattern evaluated at the world hit point
(:func:`~datafactory.scenes.materials.albedo`), or for an imported
:attr:`~datafactory.scenes.mesh.Pattern.SURFACE` material ``color_a`` x the texel at the
hit's interpolated UV (trilinear, :mod:`datafactory.scenes.textures`) x the hit's
barycentrically interpolated vertex colour. The texture's level of detail comes from a ray
cone of ``texture_cone_rad`` per pixel (the run's camera: 1 / fx). Paint is drawn over
all of it, unlit, as exactly :data:`~datafactory.render.base.PAINT_RGB`.
"""

from __future__ import annotations

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.render.base import PAINT_RGB, Frame, Hits, paint_wins
from datafactory.scenes.materials import albedo, tri_planar_uv
from datafactory.scenes.mesh import PHOTO_PATTERNS, Pattern, SceneMesh, pack_textures
from datafactory.scenes.textures import (
    face_texel_density,
    level_of_detail,
    level_table,
    photo_texture,
    sample_trilinear,
)
from datafactory.types import F32, F64, I64

LIGHT_DIR = np.array([0.35, 0.45, 0.82]) / np.linalg.norm([0.35, 0.45, 0.82])
"""The one light: distant, from above (unit vector towards it, world z up)."""
AMBIENT = 0.35
"""Shading of a surface facing away from (or edge-on to) the light."""
DEFAULT_CONE_RAD = 1.0 / 112.0
"""Texture footprint of a pixel when none is given: the paper's camera (224 px, 90 deg)."""


def _interpolate(w: np.ndarray, corner_values: np.ndarray) -> np.ndarray:
    """(n, C) barycentric mix of (n, 3, C) corner values with (n, 3) weights, written out
    (elementwise, so a row's result never depends on the batch it is computed in)."""
    return (
        w[:, 0, None] * corner_values[:, 0]
        + w[:, 1, None] * corner_values[:, 1]
        + w[:, 2, None] * corner_values[:, 2]
    )


def hits_of(t: F32, prim: I64, bary: F32, dirs32: F32, face_normals: F32) -> Hits:
    """:class:`Hits` of closest-hit results: ``prim`` (-1 where ``t`` is inf) of the scene,
    ``bary`` open3d's primitive_uvs, ``dirs32`` the float32 ray directions as cast."""
    hit = prim >= 0
    # a gather of every row (a miss reads triangle 0), then the misses zeroed: the same
    # values as indexing by the hits, without the boolean indexing's copies
    normal = np.take(face_normals, np.maximum(prim, 0), axis=0)
    every = bool(hit.all())
    if not every:
        normal[~hit] = 0.0
    d = np.asarray(dirs32, np.float32)
    cos_in = np.abs(normal[:, 0] * d[:, 0] + normal[:, 1] * d[:, 1] + normal[:, 2] * d[:, 2])
    bary = np.asarray(bary, np.float32)
    bary = bary.copy() if every else np.where(hit[:, None], bary, np.float32(0.0))
    return Hits(t, prim, normal, bary.astype(np.float32), cos_in.astype(np.float32))


def face_normals(scene: SceneMesh) -> F32:
    """(F, 3) float32 unit normal of every triangle, as wound."""
    tri = scene.vertices[scene.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    return (n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)).astype(np.float32)


def face_planes(scene: SceneMesh) -> I64:
    """(F,) int64 plane label of every triangle: equal for coplanar triangles (unit
    normal and offset rounded to 1e-4)."""
    tri = np.asarray(scene.vertices, np.float64)[scene.faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    off = np.einsum("ij,ij->i", n, tri[:, 0])
    key = np.round(np.column_stack([n, off]) * 1e4).astype(np.int64)
    return np.unique(key, axis=0, return_inverse=True)[1].reshape(-1).astype(np.int64)


class Shader:
    """The colours of hits on one scene (module doc): material tables and texture
    pyramids, built once per scene.

    texture_cone_rad : the angle one pixel subtends (radians), for texture filtering.
    """

    def __init__(self, scene: SceneMesh, texture_cone_rad: float = DEFAULT_CONE_RAD) -> None:
        self.scene = scene
        self.texture_cone_rad = float(texture_cone_rad)
        self.face_normals = face_normals(scene)
        mats = scene.materials
        photo = np.isin(mats.pattern, [int(p) for p in PHOTO_PATTERNS])
        self._surface = bool(np.any(mats.pattern == int(Pattern.SURFACE)) or photo.any())
        self._photos: tuple | None = None
        if photo.any():  # photographic procedural materials: their pyramids, one buffer
            codes = [int(p) for p in PHOTO_PATTERNS]
            photos = tuple(photo_texture(c) for c in codes)
            pixels, _ = pack_textures(photos)
            table, levels = level_table(photos)
            index = np.full(len(mats), -1, np.int32)
            for k, c in enumerate(codes):
                index[mats.pattern == c] = k
            width = np.array([t.shape[1] for t in photos], np.float32)
            inv = (1.0 / np.maximum(mats.scale_m.astype(np.float64), 1e-4)).astype(np.float32)
            density = np.where(index >= 0, width[np.maximum(index, 0)] * inv, 0.0)
            self._photos = (pixels, table, levels, index, inv, density.astype(np.float32))
        self._face_tex = np.zeros(0, np.int32)
        if self._surface and scene.textures and scene.vertex_uv is not None:
            self._tex_pixels, _ = pack_textures(scene.textures)
            self._tex_table, self._tex_levels = level_table(scene.textures)
            tex = np.where(mats.pattern == int(Pattern.SURFACE), mats.texture_index, -1)[
                scene.face_material
            ]
            self._face_tex = tex.astype(np.int32)
            sizes = np.array([t.shape for t in scene.textures], np.int64)
            hw = sizes[np.maximum(tex, 0)]
            density = face_texel_density(scene.vertices, scene.faces, scene.vertex_uv, hw)
            self._face_density = np.where(tex >= 0, density, 0.0).astype(np.float32)

    def shade(self, points: F64, hits: Hits) -> F32:
        """(N, 3) float32 sRGB in [0, 1] of hit points; black where nothing was hit."""
        hit = hits.prim >= 0
        every = bool(hit.all())  # a closed room: no copies of the hits for a mask
        rgb = np.zeros((len(hits.prim), 3), np.float32)
        if every or hit.any():
            n = hits.normal if every else hits.normal[hit]
            mid = self.scene.face_material[hits.prim if every else hits.prim[hit]]
            pts = points if every else points[hit]
            if self._surface:
                a = self._albedo_mixed(pts, hits if every else hits.take(hit), mid)
            else:
                a = albedo(self.scene.materials, mid, pts, n)
            s = AMBIENT + (1.0 - AMBIENT) * np.abs(n @ LIGHT_DIR.astype(np.float32))
            if every:
                np.multiply(a, s[:, None], out=rgb)
            else:
                rgb[hit] = a * s[:, None]
        return rgb

    def _albedo_mixed(self, points: F64, hits: Hits, mid: np.ndarray) -> F32:
        """(N, 3) float32 sRGB albedo of hits (all hit something) on procedural-pattern and
        :attr:`Pattern.SURFACE` materials."""
        mats, scene = self.scene.materials, self.scene
        surf = mats.pattern[mid] == int(Pattern.SURFACE)
        photo = self._photos[3][mid] >= 0 if self._photos is not None else np.zeros_like(surf)
        a = np.empty((len(mid), 3), np.float32)
        rest = np.flatnonzero(~surf & ~photo)
        if rest.size:
            a[rest] = albedo(mats, mid[rest], points[rest], hits.normal[rest])
        if self._photos is not None and photo.any():
            k = np.flatnonzero(photo)
            a[k] = self._photo_albedo(points[k], hits.take(k), mid[k])
        idx = np.flatnonzero(surf)
        if idx.size == 0:
            return a
        prim = hits.prim[idx]
        b = hits.bary[idx]
        w = np.stack([1.0 - b[:, 0] - b[:, 1], b[:, 0], b[:, 1]], axis=1).astype(np.float32)
        corners = scene.faces[prim]
        c = mats.color_a[mid[idx]].astype(np.float32) * np.float32(1.0 / 255.0)
        if scene.vertex_color is not None:
            c *= _interpolate(w, scene.vertex_color[corners].astype(np.float32)) * np.float32(
                1.0 / 255.0
            )
        if self._face_tex.size:
            tex = self._face_tex[prim]
            sel = np.flatnonzero(tex >= 0)
            if sel.size:
                assert scene.vertex_uv is not None  # a textured face has UVs
                uv = _interpolate(
                    w[sel].astype(np.float64), scene.vertex_uv[corners[sel]].astype(np.float64)
                )
                lod = level_of_detail(
                    self._face_density[prim[sel]],
                    hits.t_m[idx[sel]],
                    hits.cos_in[idx[sel]],
                    self.texture_cone_rad,
                )
                c[sel] *= sample_trilinear(
                    self._tex_pixels,
                    self._tex_table,
                    self._tex_levels,
                    tex[sel],
                    uv[:, 0],
                    uv[:, 1],
                    lod,
                )
        a[idx] = c
        return a

    def _photo_albedo(self, points: F64, hits: Hits, mid: np.ndarray) -> F32:
        """(N, 3) float32 sRGB of hits on photographic materials: ``color_a`` mixed towards
        ``color_b`` by the photo's value at the tri-planar UV, filtered by the footprint."""
        assert self._photos is not None
        pixels, table, levels, index, inv, density = self._photos
        mats = self.scene.materials
        u, v = tri_planar_uv(points, hits.normal, inv[mid])
        lod = level_of_detail(density[mid], hits.t_m, hits.cos_in, self.texture_cone_rad)
        t = sample_trilinear(
            pixels, table, levels, index[mid], u.astype(np.float64), v.astype(np.float64), lod
        )[:, :1]
        ca = mats.color_a[mid].astype(np.float32) * np.float32(1.0 / 255.0)
        cb = mats.color_b[mid].astype(np.float32) * np.float32(1.0 / 255.0)
        return ca + (cb - ca) * t


def compose_frame(
    shader: Shader,
    intr: Intrinsics,
    pose: Pose,
    dirs: F64,
    hits: Hits,
    t_paint: F32 | None,
    tol_m: float,
    tol_rel: float,
) -> Frame:
    """A view from its pixels' hits (``dirs`` its (H*W, 3) ray directions): depth, the
    shaded colours, and paint composited by :func:`~datafactory.render.base.paint_wins`
    where ``t_paint`` (the pixels' painted hit distances) is given."""
    t = hits.t_m
    finite = np.isfinite(t)
    depth = np.where(finite, t, 0.0).astype(np.float32)
    points = pose.t + dirs * depth[:, None].astype(np.float64)
    rgb = np.clip(np.rint(shader.shade(points, hits) * 255.0), 0, 255).astype(np.uint8)
    painted = None
    if t_paint is not None:
        painted = paint_wins(t, t_paint, tol_m, tol_rel)
        rgb[painted] = PAINT_RGB
        painted = painted.reshape(intr.shape)
    return Frame(rgb.reshape(intr.height, intr.width, 3), depth.reshape(intr.shape), painted)
