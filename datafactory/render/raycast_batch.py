"""Batched candidate queries on the open3d backend: which rays show unpainted scene.

:meth:`RaycastRenderer.render` composites a view as: scene closest hit ``t``; paint
closest hit ``tp``; paint wins where ``tp <= t + tol_m + tol_rel * t`` (float32). A
labeller only needs the rays where the scene is hit and paint does not win, and
their hits. :func:`unpainted_hits` finds exactly those with less work:

1. one paint cast for every ray (``tp``);
2. where paint is hit, paint wins unless the scene is hit before
   ``L = (tp - tol_m) / (1 + tol_rel)``. An occlusion query (any hit, cheaper than
   the closest hit) over ``[0, L (1 + 1e-4) + 1e-5]`` -- the direction scaled so the
   segment is ``t in [0, 1]`` -- finds no scene at all in front of the paint for most
   rays: those are painted for certain (the margin is orders of magnitude above
   float32 rounding);
3. every other ray (paint missed, the scene is in front of the paint, or paint
   closer than ``tol_m``) gets the scene closest-hit cast on the *same* float32 ray
   as the reference, and the reference's float32 paint test.

The result equals the reference's compositing except for a ray that grazes a
triangle's edge so exactly that the scaled (occlusion) and unscaled (closest-hit)
ray disagree on whether it touches that triangle; none occurred in the equality tests.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from datafactory.types import F32, F64, I64

REL_MARGIN = 1e-4
ABS_MARGIN_M = 1e-5
MIN_PAINT_GAP_M = 1e-3
"""Below this ``L``, the ray goes to the exact path (paint within ``tol_m`` of the camera)."""


def _tensor(a: np.ndarray) -> o3d.core.Tensor:
    return o3d.core.Tensor.from_numpy(np.ascontiguousarray(a, dtype=np.float32))


def unpainted_hits(renderer, overlay, origins: F64, dirs: F64) -> tuple[I64, F32, I64, F32]:  # noqa: ANN001
    """Rays that hit the scene where paint does not win, as the reference composites them.

    Parameters
    ----------
    renderer : :class:`~datafactory.render.raycast.RaycastRenderer`.
    overlay : its :class:`~datafactory.render.raycast.RaycastOverlay` of the sample's paint.
    origins : (G, 3) float64 camera centres, world metres.
    dirs : (N, 3) float64 unit ray directions shared by every origin.

    Returns
    -------
    index : (M,) int64 flat ray index ``g * N + j``, ascending.
    t_m : (M,) float32 scene hit distance; prim : (M,) int64 triangle;
    normal : (M, 3) float32 its unit face normal.
    """
    g, n = len(origins), len(dirs)
    rays = np.empty((g, n, 6), np.float32)
    rays[..., :3] = np.asarray(origins, np.float32)[:, None, :]
    rays[..., 3:] = np.asarray(dirs, np.float32)[None, :, :]
    rays = rays.reshape(-1, 6)
    th = renderer.threads
    scene = overlay._scene  # noqa: SLF001 - same backend
    if scene is None:
        tp = np.full(g * n, np.inf, np.float32)
    else:
        tp = scene.cast_rays(_tensor(rays), nthreads=th)["t_hit"].numpy()
    tol_m, tol_rel = renderer.paint_tol_m, renderer.paint_tol_rel
    gap = (tp.astype(np.float64) - tol_m) / (1.0 + tol_rel)
    exact = np.ones(g * n, bool)
    probe = np.flatnonzero(np.isfinite(gap) & (gap > MIN_PAINT_GAP_M))
    if probe.size:
        seg = gap[probe] * (1.0 + REL_MARGIN) + ABS_MARGIN_M
        occ = np.empty((probe.size, 6), np.float32)
        occ[:, :3] = rays[probe, :3]
        occ[:, 3:] = np.asarray(dirs, np.float64)[probe % n] * seg[:, None]
        blocked = renderer._bvh.test_occlusions(_tensor(occ), tnear=0.0, tfar=1.0,  # noqa: SLF001
                                                nthreads=th).numpy()
        exact[probe[~blocked]] = False  # nothing in front of the paint: painted
    idx = np.flatnonzero(exact)
    out = renderer._bvh.cast_rays(_tensor(rays[idx]), nthreads=th)  # noqa: SLF001
    t = out["t_hit"].numpy()
    finite = np.isfinite(t)
    # the reference's float32 compositing, on the same float32 rays
    limit = np.where(finite, t + tol_m + tol_rel * t, np.inf)
    tpi = tp[idx]
    painted = np.isfinite(tpi) & (tpi <= limit)
    keep = np.flatnonzero(finite & (t > 0) & ~painted)
    prim = out["primitive_ids"].numpy()[keep].astype(np.int64)
    return idx[keep], t[keep], prim, renderer._face_normals[prim]  # noqa: SLF001
