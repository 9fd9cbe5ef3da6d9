"""open3d RaycastingScene backend (Embree BVH on the CPU).

Chosen over pybullet's TinyRenderer by measurement (see BENCHMARKS.md,
`datafactory bench --renderers`): TinyRenderer rasterises at a fixed cost per
triangle and pixel and returns a z-buffer that has to be linearised into ray
depth, whereas a BVH ray cast gives metric ray depth directly, exactly at pixel
centres, and handles the ~100k painted triangles of a sample in a few ms.

Painted geometry lives in a *second* BVH. A pixel shows paint when the painted
hit is no farther than the scene hit plus a tolerance, so paint never z-fights
with the surface it was lifted from (the tolerance is the design; it is a
manifest setting and it is tested).

:meth:`RaycastRenderer.unpainted_hits`, the labellers' batched paint query, finds the
rays that show the scene, not paint, with less work than compositing every ray:

1. one paint cast for every ray (``tp``);
2. where paint is hit, paint wins unless the scene is hit before
   ``L = (tp - tol_m) / (1 + tol_rel)``. An occlusion query (any hit, cheaper than
   the closest hit) over ``[0, L (1 + 1e-4) + 1e-5]`` -- the direction scaled so the
   segment is ``t in [0, 1]`` -- finds no scene at all in front of the paint for most
   rays: those are painted for certain (the margin is orders of magnitude above
   float32 rounding);
3. every other ray (paint missed, the scene is in front of the paint, or paint
   closer than ``tol_m``) gets the scene closest-hit cast on the *same* float32 ray
   as :meth:`~RaycastRenderer.render`, and :func:`~datafactory.render.base.paint_wins`.

The result equals :func:`~datafactory.testing.reference.unpainted_hits_reference` except for a
ray that grazes a triangle's edge so exactly that the scaled (occlusion) and unscaled
(closest-hit) ray disagree on whether it touches that triangle; none occurred in the
equality tests.

**Shading** is :mod:`datafactory.render.shading`'s, shared with every backend.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.render.base import Frame, Hits, PaintOverlay, Views, paint_wins
from datafactory.render.shading import (
    DEFAULT_CONE_RAD,
    Shader,
    compose_frame,
    face_planes,
    hits_of,
)
from datafactory.scenes.mesh import SceneMesh
from datafactory.types import F32, F64, I64, Bool

BVH_BYTES_PER_TRIANGLE = 96
"""Memory of the Embree BVH, its float32 copies and the face tables per triangle, measured
(RSS held after the build) on 2M- and 5M-triangle meshes (BENCHMARKS.md, "Big meshes");
the scene's own arrays come on top. The build itself peaks at about twice that."""
REL_MARGIN = 1e-4
ABS_MARGIN_M = 1e-5
MIN_PAINT_GAP_M = 1e-3
"""Below this ``L``, :meth:`RaycastRenderer.unpainted_hits` takes the exact path (paint
within ``tol_m`` of the camera)."""


def _copy(a: np.ndarray) -> o3d.core.Tensor:
    """A tensor holding a copy of ``a`` (open3d's stubs omit the ndarray constructor)."""
    return o3d.core.Tensor(np.ascontiguousarray(a))  # type: ignore[call-overload]


def _ray_array(origins: F64, dirs: F64) -> F32:
    origins = np.broadcast_to(np.asarray(origins, dtype=np.float32), np.shape(dirs))
    return np.concatenate([origins, np.asarray(dirs, dtype=np.float32)], axis=-1).reshape(-1, 6)


def _rays(origins: F64, dirs: F64) -> o3d.core.Tensor:
    return _copy(_ray_array(origins, dirs))


def _tensor(a: np.ndarray) -> o3d.core.Tensor:
    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(a, dtype=np.float32))


def _bvh(vertices: F64, faces: np.ndarray) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(
        _copy(np.asarray(vertices, dtype=np.float32)),
        _copy(np.asarray(faces, dtype=np.uint32)),
    )
    return scene


class RaycastOverlay:
    """Painted triangles in their own BVH."""

    def __init__(self, vertices: F64, faces: np.ndarray, threads: int = 0) -> None:
        self.n_faces = int(len(faces))
        self._threads = threads
        self._scene = _bvh(vertices, faces) if self.n_faces else None

    def cast_t(self, origins: F64, dirs: F64) -> F32:
        n = int(np.prod(np.shape(dirs)[:-1]))
        if self._scene is None:
            return np.full(n, np.inf, np.float32)
        out = self._scene.cast_rays(_rays(origins, dirs), nthreads=self._threads)
        return out["t_hit"].numpy()


class RayCaster:
    """Closest hits of (M, 6) float32 rays (origin, direction) in one BVH.

    ``face_index`` maps the BVH's triangles to the scene's (None: the same)."""

    def __init__(
        self, bvh: o3d.t.geometry.RaycastingScene, face_index: np.ndarray | None, threads: int
    ) -> None:
        self._bvh, self._index, self._threads = bvh, face_index, threads

    def _cast(self, rays: F32) -> dict:
        return self._bvh.cast_rays(
            o3d.core.Tensor.from_numpy(np.ascontiguousarray(rays, np.float32)),
            nthreads=self._threads,
        )

    def cast_t(self, rays: F32) -> F32:
        """(M,) float32 distance, inf = miss."""
        return self._cast(rays)["t_hit"].numpy() if len(rays) else np.zeros(0, np.float32)

    def cast(self, rays: F32) -> tuple[F32, I64]:
        """(M,) float32 distance (inf = miss) and (M,) int64 scene triangle (-1 = miss)."""
        if len(rays) == 0:
            return np.zeros(0, np.float32), np.zeros(0, np.int64)
        out = self._cast(rays)
        t = out["t_hit"].numpy()
        prim = out["primitive_ids"].numpy().astype(np.int64)
        hit = np.isfinite(t)
        if self._index is not None:
            prim[hit] = self._index[prim[hit]]
        prim[~hit] = -1
        return t, prim


class RaycastRenderer:
    """Renders a :class:`SceneMesh` with its materials and one light (module doc, Shading).

    Parameters
    ----------
    scene : the static scene.
    threads : ray-cast threads, 0 = all cores (1 inside a multi-worker cluster).
    paint_tol_m, paint_tol_rel : paint wins where t_paint <= t_scene + tol_m + tol_rel * t_scene.
    texture_cone_rad : the angle one pixel subtends (radians), for texture filtering; every
        view of this renderer (captures and candidates alike) is filtered with it.
    shader : this scene's :class:`Shader`, when another backend built it already.
    """

    def __init__(
        self,
        scene: SceneMesh,
        threads: int = 0,
        paint_tol_m: float = 0.02,
        paint_tol_rel: float = 0.01,
        texture_cone_rad: float = DEFAULT_CONE_RAD,
        shader: Shader | None = None,
    ) -> None:
        self.scene = scene
        self.threads = threads
        self.paint_tol_m = paint_tol_m
        self.paint_tol_rel = paint_tol_rel
        self.texture_cone_rad = float(texture_cone_rad)
        self._bvh = _bvh(scene.vertices, scene.faces)
        self._planes: np.ndarray | None = None
        self._shader = shader if shader is not None else Shader(scene, texture_cone_rad)
        self._face_normals = self._shader.face_normals

    culls_overlay = True  # the paint BVH is built per sample: fewer triangles, less work

    @property
    def nbytes(self) -> int:
        return self.bytes_for(self.scene)

    @staticmethod
    def bytes_for(scene: SceneMesh) -> int:
        """The scene's arrays plus :data:`BVH_BYTES_PER_TRIANGLE` per triangle."""
        return scene.nbytes + BVH_BYTES_PER_TRIANGLE * len(scene.faces)

    # -- queries -----------------------------------------------------------------
    def face_planes(self) -> I64:
        """(F,) int64 plane label of every triangle: equal for coplanar triangles (unit
        normal and offset rounded to 1e-4), computed once."""
        if self._planes is None:
            self._planes = face_planes(self.scene)
        return self._planes

    def caster(self, faces: Bool | None = None) -> RayCaster:
        """Closest-hit casts of arbitrary float32 rays against every triangle, or against
        the triangles where ``faces`` (bool per triangle) is true, in a BVH built once."""
        if faces is None:
            return RayCaster(self._bvh, None, self.threads)
        idx = np.flatnonzero(faces)
        return RayCaster(_bvh(self.scene.vertices, self.scene.faces[idx]), idx, self.threads)

    def cast(self, origins: F64, dirs: F64) -> Hits:
        rays = _ray_array(origins, dirs)
        out = self._bvh.cast_rays(_copy(rays), nthreads=self.threads)
        t = out["t_hit"].numpy()
        prim = np.where(np.isfinite(t), out["primitive_ids"].numpy().astype(np.int64), -1)
        return hits_of(t, prim, out["primitive_uvs"].numpy(), rays[:, 3:], self._face_normals)

    def distance(self, points: F64) -> F64:
        q = _copy(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return self._bvh.compute_distance(q, nthreads=self.threads).numpy().astype(np.float64)

    def make_overlay(self, vertices: F64, faces: np.ndarray) -> RaycastOverlay:
        return RaycastOverlay(vertices, faces, self.threads)

    def unpainted_hits(self, overlay: PaintOverlay, views: Views) -> tuple[I64, Hits]:
        """Pixel rays of ``views`` that hit the scene where paint does not win, as
        :meth:`render` composites them (see the module doc for how).

        Returns
        -------
        index : (M,) int64 flat ray index ``g * N + j``, ascending; hits : their scene hits.
        """
        assert isinstance(overlay, RaycastOverlay), "an overlay of this backend"
        origins, dirs = views.origins, views.dirs
        g, n = len(origins), len(dirs)
        grid = np.empty((g, n, 6), np.float32)
        grid[..., :3] = np.asarray(origins, np.float32)[:, None, :]
        grid[..., 3:] = np.asarray(dirs, np.float32)[None, :, :]
        rays = grid.reshape(-1, 6)
        th = self.threads
        if overlay._scene is None:
            tp = np.full(g * n, np.inf, np.float32)
        else:
            tp = overlay._scene.cast_rays(_tensor(rays), nthreads=th)["t_hit"].numpy()
        tol_m, tol_rel = self.paint_tol_m, self.paint_tol_rel
        gap = (tp.astype(np.float64) - tol_m) / (1.0 + tol_rel)
        exact = np.ones(g * n, bool)
        probe = np.flatnonzero(np.isfinite(gap) & (gap > MIN_PAINT_GAP_M))
        if probe.size:
            seg = gap[probe] * (1.0 + REL_MARGIN) + ABS_MARGIN_M
            occ = np.empty((probe.size, 6), np.float32)
            occ[:, :3] = rays[probe, :3]
            occ[:, 3:] = np.asarray(dirs, np.float64)[probe % n] * seg[:, None]
            blocked = self._bvh.test_occlusions(
                _tensor(occ), tnear=0.0, tfar=1.0, nthreads=th
            ).numpy()
            exact[probe[~blocked]] = False  # nothing in front of the paint: painted
        idx = np.flatnonzero(exact)
        out = self._bvh.cast_rays(_tensor(rays[idx]), nthreads=th)
        t = out["t_hit"].numpy()
        painted = paint_wins(t, tp[idx], tol_m, tol_rel)  # render's compositing, same float32 rays
        keep = np.flatnonzero(np.isfinite(t) & (t > 0) & ~painted)
        prim = out["primitive_ids"].numpy()[keep].astype(np.int64)
        bary = out["primitive_uvs"].numpy()[keep]
        return idx[keep], hits_of(t[keep], prim, bary, rays[idx[keep], 3:], self._face_normals)

    # -- images ------------------------------------------------------------------
    def shade(self, points: F64, hits: Hits) -> F32:
        """(N, 3) float32 sRGB in [0, 1] of hit points (:class:`Shader`); black where
        nothing was hit."""
        return self._shader.shade(points, hits)

    def render_depth(self, intr: Intrinsics, pose: Pose) -> F32:
        """(H, W) float32 metres along the pixel ray, 0 = no hit: one ray cast, no shading."""
        dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
        t = self._bvh.cast_rays(_rays(pose.t, dirs), nthreads=self.threads)["t_hit"].numpy()
        return np.where(np.isfinite(t), t, 0.0).astype(np.float32).reshape(intr.shape)

    def cast_t_shared(self, views: Views, faces: Bool | None = None) -> F32:
        """(G, N) float32 closest-hit distance (inf = miss) of every pixel ray of ``views``,
        in one cast: the same float32 rays, so the same t, as :meth:`render_depth` of each
        view. ``faces`` (bool per triangle): cast against those triangles only, in a BVH
        built for the call."""
        origins, dirs = views.origins, views.dirs
        g, n = len(origins), len(dirs)
        rays = np.empty((g, n, 6), np.float32)
        rays[..., :3] = np.asarray(origins, np.float32)[:, None, :]
        rays[..., 3:] = np.asarray(dirs, np.float32)[None, :, :]
        return self.caster(faces).cast_t(rays.reshape(-1, 6)).reshape(g, n)

    def render(self, intr: Intrinsics, pose: Pose, overlay: PaintOverlay | None = None) -> Frame:
        dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
        hits = self.cast(pose.t, dirs)
        t_paint = None if overlay is None else overlay.cast_t(pose.t, dirs)
        return compose_frame(
            self._shader, intr, pose, dirs, hits, t_paint, self.paint_tol_m, self.paint_tol_rel
        )
