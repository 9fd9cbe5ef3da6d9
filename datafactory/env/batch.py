"""The captures of many flights at once: their views rendered in one call per scene, and
their rays walked through the flights' voxel maps in one call.

Each function gives, per capture, exactly what the single flight computes for it (the
same bytes; ``tests/env/test_vector.py`` compares them with the renderer's
:meth:`~datafactory.render.base.Renderer.render` and with
:meth:`~datafactory.flights.voxels.VoxelMap.integrate`):

- :func:`render_many` draws the views of one scene. Under the ``raster`` backend the
  z-buffer kernel of :mod:`datafactory.render.zbuffer` runs over all views in one
  parallel loop (a view's own rotation each, which :func:`~datafactory.render.zbuffer.draw`
  cannot take: its views share one), and so does the barycentric resolve; under
  ``raycast`` every pixel ray of every view goes to one ``cast_rays``. Shading then runs
  view by view: it is elementwise numpy, and one view's arrays stay in cache where a
  batch of 32 views' run 1.5 times slower (measured at 128 x 96).
- :func:`integrate_many` walks every capture's rays with the map's own compiled
  traversal (:func:`~datafactory.flights.voxels._walk`, so the same voxels) in one
  parallel loop over captures, and marks them seen in each flight's map, returning the
  counts :meth:`VoxelMap.integrate` returns.

Any other backend (or a scene the raster backend shows by rays) renders view by view.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numba import njit, prange

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.flights.voxels import VoxelMap, _walk, capture_rays
from datafactory.render.base import Frame, Hits, Renderer, Views
from datafactory.render.raster import RasterRenderer, _as_f32_f64
from datafactory.render.raycast import RaycastRenderer
from datafactory.render.shading import compose_frame
from datafactory.render.zbuffer import _draw_view, _resolve
from datafactory.types import I64


@njit(cache=True, nogil=True, inline="always")
def _view(
    verts,
    faces,
    fnormals,
    origin,
    rot,
    dirs,
    w,
    h,
    fx,
    fy,
    cx,
    cy,
    ids,
    bf,
    t,
    bary,
    normal,
    cos_in,
):  # noqa: PLR0913
    """One view with its own rotation: ``_draw_view`` (occlusion culling on, as a capture
    draws) into ``ids``, ``_resolve`` into ``t`` and ``bary``, then what
    :func:`~datafactory.render.shading.hits_of` adds: the hit triangle's normal and
    ``|normal . d|``, in its float32 operations and order."""
    zbuf = np.full(ids.shape[0], np.inf)
    _draw_view(verts, faces, origin, rot, dirs, w, h, fx, fy, cx, cy, zbuf, ids, True, bf)
    _resolve(verts, faces, origin, dirs, ids, t, bary)
    for p in range(ids.shape[0]):
        f = ids[p]
        if f < 0:
            continue
        n0, n1, n2 = fnormals[f, 0], fnormals[f, 1], fnormals[f, 2]
        normal[p, 0], normal[p, 1], normal[p, 2] = n0, n1, n2
        d0 = np.float32(dirs[p, 0])
        d1 = np.float32(dirs[p, 1])
        d2 = np.float32(dirs[p, 2])
        cos_in[p] = abs(n0 * d0 + n1 * d1 + n2 * d2)


@njit(cache=True, nogil=True, parallel=True)
def _views_parallel(
    verts,
    faces,
    fnormals,
    origins,
    rots,
    dirs,
    w,
    h,
    fx,
    fy,
    cx,
    cy,
    ids,
    bf,
    t,
    bary,
    normal,
    cos_in,
):  # noqa: PLR0913
    """:func:`_view` of view ``g`` (``origins[g]``, ``rots[g]``, ``dirs[g]`` ...)."""
    for g in prange(origins.shape[0]):
        _view(
            verts, faces, fnormals, origins[g], rots[g], dirs[g], w, h, fx, fy, cx, cy, ids[g],
            bf[g], t[g], bary[g], normal[g], cos_in[g],
        )  # fmt: skip


@njit(cache=True, nogil=True)
def _views_serial(
    verts,
    faces,
    fnormals,
    origins,
    rots,
    dirs,
    w,
    h,
    fx,
    fy,
    cx,
    cy,
    ids,
    bf,
    t,
    bary,
    normal,
    cos_in,
):  # noqa: PLR0913
    for g in range(origins.shape[0]):
        _view(
            verts, faces, fnormals, origins[g], rots[g], dirs[g], w, h, fx, fy, cx, cy, ids[g],
            bf[g], t[g], bary[g], normal[g], cos_in[g],
        )  # fmt: skip


def _raster_many(
    r: RasterRenderer, intr: Intrinsics, poses: Sequence[Pose], threads: int
) -> list[Frame]:
    """What ``r.render(intr, pose)`` gives for each pose (no overlay), drawn in one call."""
    g, n = len(poses), intr.width * intr.height
    dirs = [pixel_rays(intr).reshape(-1, 3) @ p.R.T for p in poses]  # Views.dirs, per view
    dirs32 = np.stack([_as_f32_f64(d) for d in dirs])
    origins = np.stack([np.asarray(p.t, np.float64) for p in poses])
    origins32 = _as_f32_f64(origins)
    rots = np.ascontiguousarray(np.stack([p.R for p in poses]), np.float64)
    bf = np.concatenate(
        [r._backface(Views(intr, p.R, origins[k : k + 1])) for k, p in enumerate(poses)]
    )
    ids = np.full((g, n), -1, np.int64)
    t = np.full((g, n), np.inf, np.float32)
    bary = np.zeros((g, n, 2), np.float32)
    normal = np.zeros((g, n, 3), np.float32)
    cos_in = np.zeros((g, n), np.float32)
    if len(r._faces):
        fn = _views_serial if threads == 1 else _views_parallel
        cam = (float(intr.fx), float(intr.fy), float(intr.cx), float(intr.cy))
        fnormals = np.ascontiguousarray(r._face_normals, np.float32)
        w, h = intr.width, intr.height
        fn(
            r._verts,
            r._faces,
            fnormals,
            origins32,
            rots,
            dirs32,
            w,
            h,
            *cam,
            ids,
            bf,
            t,
            bary,
            normal,
            cos_in,
        )
    frames = []
    for k, pose in enumerate(poses):
        hits = Hits(t[k], ids[k], normal[k], bary[k], cos_in[k])
        frames.append(
            compose_frame(
                r._shader, intr, pose, dirs[k], hits, None, r.paint_tol_m, r.paint_tol_rel
            )
        )
    return frames


def _raycast_many(r: RaycastRenderer, intr: Intrinsics, poses: Sequence[Pose]) -> list[Frame]:
    """What ``r.render(intr, pose)`` gives for each pose (no overlay), in one ray cast."""
    n = intr.width * intr.height
    dirs = [pixel_rays(intr).reshape(-1, 3) @ p.R.T for p in poses]
    origins = np.repeat(np.stack([np.asarray(p.t, np.float64) for p in poses]), n, axis=0)
    hits = r.cast(origins, np.concatenate(dirs))
    frames = []
    for k, pose in enumerate(poses):
        h = hits.take(np.arange(k * n, (k + 1) * n))
        frames.append(
            compose_frame(r._shader, intr, pose, dirs[k], h, None, r.paint_tol_m, r.paint_tol_rel)
        )
    return frames


def render_many(
    renderer: Renderer, intr: Intrinsics, poses: Sequence[Pose], threads: int = 0
) -> list[Frame]:
    """``[renderer.render(intr, pose) for pose in poses]``, the same frames bit for bit, in
    one batched call where the backend allows it (the module doc); ``threads``: the
    z-buffer's views over threads (1 = serial, else numba's, one per core)."""
    if not poses:
        return []
    if isinstance(renderer, RasterRenderer) and not renderer._scene_by_rays:
        return _raster_many(renderer, intr, poses, threads)
    if isinstance(renderer, RaycastRenderer):
        return _raycast_many(renderer, intr, poses)
    return [renderer.render(intr, p) for p in poses]


@njit(cache=True, nogil=True, inline="always")
def _integrate_one(seen, surface, origin, dirs, t_end, grid_origin, voxel_m, nx, ny, nz, counts):  # noqa: PLR0913
    """One capture's rays walked through the grid (the map's own traversal); the voxels
    marked in ``seen``; ``counts`` = (new voxels, new surface voxels)."""
    stamp = np.zeros(nx * ny * nz, np.int32)
    out = np.empty(nx * ny * nz, np.int64)
    m = _walk(origin, dirs, t_end, grid_origin, voxel_m, nx, ny, nz, stamp, 1, out)
    nv = 0
    ns = 0
    for k in range(m):
        v = out[k]
        if not seen[v]:
            seen[v] = True
            nv += 1
            if surface[v]:
                ns += 1
    counts[0] = nv
    counts[1] = ns


@njit(cache=True, nogil=True, parallel=True)
def _integrate_parallel(
    seen, surface, origins, dirs, t_end, grid_origin, voxel_m, nx, ny, nz, counts
):  # noqa: PLR0913
    """:func:`_integrate_one` of capture ``c`` (``origins[c]`` (1, 3), ``dirs[c]`` (R, 3),
    ``t_end[c]`` (R,)) into ``seen[c]``, ``counts[c]``, on one grid and its ``surface``."""
    for c in prange(seen.shape[0]):
        _integrate_one(
            seen[c], surface, origins[c], dirs[c], t_end[c], grid_origin, voxel_m, nx, ny, nz,
            counts[c],
        )  # fmt: skip


@njit(cache=True, nogil=True)
def _integrate_serial(
    seen, surface, origins, dirs, t_end, grid_origin, voxel_m, nx, ny, nz, counts
):  # noqa: PLR0913
    for c in range(seen.shape[0]):
        _integrate_one(
            seen[c], surface, origins[c], dirs[c], t_end[c], grid_origin, voxel_m, nx, ny, nz,
            counts[c],
        )  # fmt: skip


def integrate_many(
    maps: Sequence[VoxelMap],
    depths: Sequence[np.ndarray],
    intr: Intrinsics,
    poses: Sequence[Pose],
    threads: int = 0,
) -> I64:
    """``[m.integrate(depth, intr, pose) ...]`` for each map, capture and pose: (C, 2) int64
    (new voxels, new surface voxels), the maps marked as ``integrate`` marks them; one call
    per scene (maps of one :class:`~datafactory.flights.voxels.SceneVoxels`), over
    ``threads`` threads (1 = serial, else numba's, one per core)."""
    counts = np.zeros((len(maps), 2), np.int64)
    groups: dict[int, list[int]] = {}
    for k, m in enumerate(maps):
        groups.setdefault(id(m.vox), []).append(k)
    fn = _integrate_serial if threads == 1 else _integrate_parallel
    for ks in groups.values():
        vox, stride = maps[ks[0]].vox, maps[ks[0]].stride
        assert all(maps[k].stride == stride for k in ks), "one ray stride per scene"
        rays = [capture_rays(depths[k], intr, poses[k], stride) for k in ks]
        seen = np.stack([maps[k].seen for k in ks])  # a copy in and out: a map owns its array
        got = np.zeros((len(ks), 2), np.int64)
        g = vox.grid
        fn(
            seen,
            vox.surface,
            np.stack([np.asarray(o, np.float64).reshape(1, 3) for o, _, _ in rays]),
            np.stack([np.asarray(d, np.float64) for _, d, _ in rays]),
            np.stack([np.asarray(t, np.float64) for _, _, t in rays]),
            np.asarray(g.origin, np.float64),
            float(g.voxel_m),
            *g.shape,
            got,
        )
        for j, k in enumerate(ks):
            maps[k].seen[:] = seen[j]
            counts[k] = got[j]
    return counts
