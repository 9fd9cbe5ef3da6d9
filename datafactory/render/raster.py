"""The ``raster`` backend: pinhole views by z-buffer (:mod:`datafactory.render.zbuffer`),
everything else by the exact ray caster.

A view's pixels get their triangle, distance and barycentrics from the z-buffer, which
decides coverage on the very float32 rays :class:`~datafactory.render.raycast.RaycastRenderer`
casts and solves the distance in float64; shading (:mod:`datafactory.render.shading`) and
paint compositing (:func:`~datafactory.render.base.paint_wins`) are the shared code, so
the two backends shade a pixel alike whenever they find the same triangle. Painted
geometry needs no BVH: it is drawn into each view's second z-buffer.

Queries that are not pixel grids (:meth:`RasterRenderer.cast` of arbitrary rays,
:meth:`~RasterRenderer.distance`, :meth:`~RasterRenderer.caster`, a paint overlay's
:meth:`~RasterOverlay.cast_t`) go to the ray caster, built when first needed: the ray
caster stays the exact reference and this backend only replaces the views.

Differences from the ray caster, measured by ``datafactory bench`` (its backend
agreement rows) and pinned by ``tests/render/test_raster.py``: the same triangle at
nearly every pixel (99.8%) and the same plane at all of them, depth within 1e-6 relative
where both find it; a pixel whose ray runs along an edge shared within a plane (or hits
coplanar faces) may go to the other triangle (the fill rule gives it to exactly one).
"""

from __future__ import annotations

import threading

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.render import zbuffer, zcover
from datafactory.render.base import Frame, Hits, PaintOverlay, RayCaster, Views, paint_wins
from datafactory.render.raycast import BVH_BYTES_PER_TRIANGLE, RaycastOverlay, RaycastRenderer
from datafactory.render.shading import (
    DEFAULT_CONE_RAD,
    Shader,
    compose_frame,
    face_planes,
    hits_of,
)
from datafactory.render.zbuffer import closed_solids, draw, resolve
from datafactory.render.zcover import cover, unpainted
from datafactory.scenes.mesh import SceneMesh
from datafactory.types import F32, F64, I64, Bool

SCENE_RAYS_ABOVE = 150_000
"""A scene of more triangles than this (a scan) shows in views by the ray caster: a z-buffer
draws every triangle of every view, which at 1M triangles costs 144 ms a 224x224 view
against 24 ms by Embree (at 100k: 20 against 15 ms; BENCHMARKS.md). Paint is z-buffered
whatever the scene. A pure function of the scene, so a run's bytes still are."""
OUTSIDE_SLACK_M = 1e-4
"""A camera closer than this to a closed solid's bounding box counts as inside it (its far
side is drawn)."""
RASTER_BYTES_PER_TRIANGLE = 24 + 24 // 2 + 8
"""The z-buffer's own copies: int64 faces, float64 vertices (about half a vertex per
triangle in a closed mesh) and the closed-solid part of every triangle."""


def warm_up() -> None:
    """Load (or compile, the first time on a machine) the raster backend's kernels: the
    z-buffer's and the paint cover's, which builds on them (``[render] backend = "raster"``'s
    entry in :data:`datafactory.config.registry.WARM_UP`)."""
    zbuffer.warm_up()
    zcover.warm_up()


def _as_f32_f64(a: np.ndarray) -> F64:
    """Float64 holding ``a``'s float32 values (what the ray caster's BVH and rays hold)."""
    return np.ascontiguousarray(np.asarray(a, np.float32), np.float64)


class RasterOverlay:
    """Painted triangles, drawn per view; :meth:`cast_t` of arbitrary rays by a BVH built
    when first asked."""

    def __init__(self, vertices: F64, faces: np.ndarray, threads: int = 0) -> None:
        self.n_faces = int(len(faces))
        self._source = (vertices, faces)
        self._threads = threads
        self._verts = _as_f32_f64(vertices)
        # the painter's int32 faces as they are (the kernels take either): no 2 MB copy
        f = np.asarray(faces)
        self._faces = np.ascontiguousarray(f if f.dtype == np.int32 else f.astype(np.int64))
        self._exact: RaycastOverlay | None = None

    def cast_t(self, origins: F64, dirs: F64) -> F32:
        if self._exact is None:
            self._exact = RaycastOverlay(*self._source, threads=self._threads)
        return self._exact.cast_t(origins, dirs)

    def draw_t(self, views: Views, dirs32: F64, threads: int) -> F32:
        """(G, H*W) float32 distance to the nearest painted triangle, inf = none."""
        z, _ = _draw(self._verts, self._faces, views, dirs32, threads)
        return z.astype(np.float32)

    def unpainted(
        self, views: Views, dirs32: F64, zbuf: F64, tol_m: float, tol_rel: float, threads: int
    ) -> Bool:
        """(G, H*W) bool: the scene's z-buffer ``zbuf`` has a hit there and paint does not
        win (:func:`~datafactory.render.zcover.unpainted`: ``hit & ~covers(limit)``)."""
        intr = views.intr
        return unpainted(
            self._verts,
            self._faces,
            _as_f32_f64(views.origins),
            np.ascontiguousarray(views.R, np.float64),
            dirs32,
            intr.width,
            intr.height,
            (intr.fx, intr.fy, intr.cx, intr.cy),
            zbuf,
            tol_m,
            tol_rel,
            threads,
        )

    def covers(self, views: Views, dirs32: F64, limit: F32, threads: int) -> Bool:
        """(G, H*W) bool: ``draw_t(...) <= limit`` ((G, H*W) float32, -inf = not asked),
        without the paint's z-buffer (:func:`~datafactory.render.zcover.cover`)."""
        intr = views.intr
        return cover(
            self._verts,
            self._faces,
            _as_f32_f64(views.origins),
            np.ascontiguousarray(views.R, np.float64),
            dirs32,
            intr.width,
            intr.height,
            (intr.fx, intr.fy, intr.cx, intr.cy),
            limit,
            threads,
        )


def _draw(
    verts: F64,
    faces: I64,
    views: Views,
    dirs32: F64,
    threads: int,
    cull: bool = False,
    backface: np.ndarray | None = None,
    out: tuple[F64, I64] | None = None,
) -> tuple[F64, I64]:
    intr = views.intr
    return draw(
        verts,
        faces,
        _as_f32_f64(views.origins),
        np.ascontiguousarray(views.R, np.float64),
        dirs32,
        intr.width,
        intr.height,
        (intr.fx, intr.fy, intr.cx, intr.cy),
        threads,
        cull,
        backface,
        out,
    )


class _Scratch(threading.local):
    """Per-thread z-buffers a query draws into and reads back before it returns, shared
    by every renderer of the process (a labeller asks for nine 224x224 views a sample:
    7 MB not allocated and faulted in again each time)."""

    def __init__(self) -> None:
        self.bufs: tuple[F64, I64] | None = None

    def get(self, g: int, n: int) -> tuple[F64, I64]:
        b = self.bufs
        if b is None or b[0].shape != (g, n):
            b = (np.empty((g, n)), np.empty((g, n), np.int64))
            self.bufs = b
        return b


_SCRATCH = _Scratch()


class RasterRenderer:
    """Renders a :class:`SceneMesh` by z-buffer (module doc); the parameters are
    :class:`~datafactory.render.raycast.RaycastRenderer`'s. ``threads``: views of one call
    are drawn on this many threads (0 = all cores, 1 = serial)."""

    def __init__(
        self,
        scene: SceneMesh,
        threads: int = 0,
        paint_tol_m: float = 0.02,
        paint_tol_rel: float = 0.01,
        texture_cone_rad: float = DEFAULT_CONE_RAD,
    ) -> None:
        self.scene = scene
        self.threads = threads
        self.paint_tol_m = paint_tol_m
        self.paint_tol_rel = paint_tol_rel
        self.texture_cone_rad = float(texture_cone_rad)
        self._shader = Shader(scene, texture_cone_rad)
        self._face_normals = self._shader.face_normals
        self._verts = _as_f32_f64(scene.vertices)
        self._faces = np.ascontiguousarray(scene.faces, np.int64)
        self._planes: I64 | None = None
        self._exact_renderer: RaycastRenderer | None = None
        self._scene_by_rays = len(scene.faces) > SCENE_RAYS_ABOVE
        solids: tuple[I64, np.ndarray, F64] = (
            closed_solids(scene.vertices, scene.faces)
            if not self._scene_by_rays
            else (np.zeros(0, np.int64), np.zeros(0, np.int8), np.zeros((0, 2, 3)))
        )
        self._part, self._side, self._box = solids

    @property
    def _exact(self) -> RaycastRenderer:
        """The ray caster for queries that are not pixel grids, built when first needed."""
        if self._exact_renderer is None:
            self._exact_renderer = RaycastRenderer(
                self.scene,
                threads=self.threads,
                paint_tol_m=self.paint_tol_m,
                paint_tol_rel=self.paint_tol_rel,
                texture_cone_rad=self.texture_cone_rad,
                shader=self._shader,
            )
        return self._exact_renderer

    culls_overlay = False  # a view rejects off-screen paint for less than the cull costs

    @property
    def nbytes(self) -> int:
        return self.bytes_for(self.scene)

    @staticmethod
    def bytes_for(scene: SceneMesh) -> int:
        """The scene's arrays, the ray caster's BVH (every run casts poses with it) and the
        z-buffer's copies."""
        per_tri = BVH_BYTES_PER_TRIANGLE + RASTER_BYTES_PER_TRIANGLE
        return scene.nbytes + per_tri * len(scene.faces)

    # -- pinhole views ------------------------------------------------------------
    def _backface(self, views: Views, faces: I64 | None = None) -> np.ndarray:
        """(G, F) int8 back-face rule per view and triangle (of ``faces``, indices, when
        given): a closed solid's far side is skipped from a camera outside its bounding box
        (:func:`~datafactory.render.zbuffer.closed_solids`; 0.1 mm of slack)."""
        o = np.asarray(views.origins, np.float32).astype(np.float64)[:, None, :]
        lo, hi = self._box[None, :, 0] - OUTSIDE_SLACK_M, self._box[None, :, 1] + OUTSIDE_SLACK_M
        outside = ((o < lo) | (o > hi)).any(axis=2)  # (G, P)
        side = np.where(outside, self._side[None, :], np.int8(0)).astype(np.int8)
        part = self._part if faces is None else self._part[faces]
        return np.ascontiguousarray(side[:, part])

    def _view_hits(self, views: Views, dirs32: F64) -> list[Hits]:
        """Per view, the scene hits of every pixel."""
        if self._scene_by_rays:
            return [self._exact.cast(o, views.dirs) for o in views.origins]
        bf = self._backface(views)
        z, ids = _draw(self._verts, self._faces, views, dirs32, self.threads, True, bf)
        return [self._resolved(views, dirs32, g, ids[g]) for g in range(len(views))]

    def _resolved(
        self, views: Views, dirs32: F64, g: int, prim: I64, pix: I64 | None = None
    ) -> Hits:
        """View ``g``'s hits of the z-buffer's triangles ``prim`` (-1 = none) per pixel, at
        the pixels ``pix`` only when given."""
        t, bary = resolve(self._verts, self._faces, _as_f32_f64(views.origins[g]), dirs32, prim)
        if pix is None:
            return hits_of(t, prim, bary, dirs32.astype(np.float32), self._face_normals)
        d32 = dirs32[pix].astype(np.float32)
        return hits_of(t[pix], prim[pix], bary[pix], d32, self._face_normals)

    def render(self, intr: Intrinsics, pose: Pose, overlay: PaintOverlay | None = None) -> Frame:
        views = Views(intr, pose.R, np.asarray(pose.t, np.float64)[None])
        dirs = views.dirs
        dirs32 = _as_f32_f64(dirs)
        hits = self._view_hits(views, dirs32)[0]
        t_paint = None if overlay is None else self._paint_t(overlay, views, dirs32)[0]
        return compose_frame(
            self._shader, intr, pose, dirs, hits, t_paint, self.paint_tol_m, self.paint_tol_rel
        )

    def _paint_t(self, overlay: PaintOverlay, views: Views, dirs32: F64) -> F32:
        assert isinstance(overlay, RasterOverlay), "an overlay of this backend"
        return overlay.draw_t(views, dirs32, self.threads)

    def render_depth(self, intr: Intrinsics, pose: Pose) -> F32:
        views = Views(intr, pose.R, np.asarray(pose.t, np.float64)[None])
        t = self.cast_t_shared(views)[0]
        return np.where(np.isfinite(t), t, np.float32(0.0)).astype(np.float32).reshape(intr.shape)

    def cast_t_shared(self, views: Views, faces: Bool | None = None) -> F32:
        """(G, N) float32 distance (inf = miss) of the pixel rays of ``views``; ``faces``:
        draw those triangles only."""
        if self._scene_by_rays:
            return self._exact.cast_t_shared(views, faces)
        idx = None if faces is None else np.flatnonzero(np.asarray(faces, bool))
        tri = self._faces if idx is None else self._faces[idx]
        bf = self._backface(views, idx)
        z, _ = _draw(self._verts, tri, views, _as_f32_f64(views.dirs), self.threads, True, bf)
        return z.astype(np.float32)

    def unpainted_hits(self, overlay: PaintOverlay, views: Views) -> tuple[I64, Hits]:
        """Pixel rays of ``views`` that hit the scene where paint does not win, composited
        exactly as :meth:`render` does: the scene's z-buffer (or the scene by the ray
        caster, :data:`SCENE_RAYS_ABOVE`) of every view, then where some painted triangle
        is within :func:`~datafactory.render.base.paint_wins`'s limit
        (:meth:`RasterOverlay.covers`, the paint's z-buffer's answer)."""
        assert isinstance(overlay, RasterOverlay), "an overlay of this backend"
        dirs32 = _as_f32_f64(views.dirs)
        n = len(dirs32)
        tol_m, tol_rel = self.paint_tol_m, self.paint_tol_rel
        index, parts = [], []
        if self._scene_by_rays:
            tp = self._paint_t(overlay, views, dirs32)
            for g, o in enumerate(views.origins):
                h = self._exact.cast(o, views.dirs)
                t = h.t_m
                pix = np.flatnonzero(
                    np.isfinite(t) & (t > 0) & ~paint_wins(t, tp[g], tol_m, tol_rel)
                )
                index.append(g * n + pix)
                parts.append(h.take(pix))
        else:
            bf = self._backface(views)
            bufs = _SCRATCH.get(len(views), n)  # read back before this returns
            z, ids = _draw(self._verts, self._faces, views, dirs32, self.threads, True, bf, bufs)
            keep = overlay.unpainted(views, dirs32, z, tol_m, tol_rel, self.threads)
            d32 = dirs32.astype(np.float32)
            for g in range(len(views)):
                pix = np.flatnonzero(keep[g])
                prim = ids[g, pix]
                tg, bary = resolve(
                    self._verts, self._faces, _as_f32_f64(views.origins[g]), dirs32[pix], prim
                )
                index.append(g * n + pix)
                parts.append(hits_of(tg, prim, bary, d32[pix], self._face_normals))
        if not parts:
            return np.zeros(0, np.int64), Hits.concat([])
        return np.concatenate(index), Hits.concat(parts)

    # -- everything else: the exact ray caster -----------------------------------
    def shade(self, points: F64, hits: Hits) -> F32:
        return self._shader.shade(points, hits)

    def make_overlay(self, vertices: F64, faces: np.ndarray) -> RasterOverlay:
        return RasterOverlay(vertices, faces, self.threads)

    def cast(self, origins: F64, dirs: F64) -> Hits:
        return self._exact.cast(origins, dirs)

    def distance(self, points: F64) -> F64:
        return self._exact.distance(points)

    def caster(self, faces: Bool | None = None) -> RayCaster:
        return self._exact.caster(faces)

    def face_planes(self) -> I64:
        if self._planes is None:
            self._planes = face_planes(self.scene)
        return self._planes
