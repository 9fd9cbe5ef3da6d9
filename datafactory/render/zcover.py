"""Where paint wins, without a paint z-buffer: per pixel, whether *some* painted triangle
passes the pixel's ray no farther than the pixel's compositing limit.

:func:`~datafactory.render.base.paint_wins` asks whether the *nearest* painted hit is at
most ``limit = t + tol_m + tol_rel * t`` (float32) from the camera, which holds exactly when
any painted hit is: the nearest distance in float64, rounded to float32, is the smallest
of the rounded distances (rounding is monotonic). So the paint's z-buffer
(:func:`~datafactory.render.zbuffer.draw`) is not needed to decide a pixel, only a
yes/no per pixel, which lets a triangle skip

- pixels already painted, and pixels whose ray hits no scene (``limit = -inf``: the
  labeller never asks about them), and a small triangle's set-up where every pixel of
  its box is one of those;
- pixels whose limit is nearer than a lower bound of the triangle's distances (its
  nearest vertex's camera depth, as :func:`~datafactory.render.zbuffer._hidden` bounds
  it), and so the whole triangle where that holds for every tile of its box (the tile
  maxima of the limits, taken once per view): paint hidden behind the scene.

Every pixel that is tested is decided by :func:`~datafactory.render.zbuffer._draw_view`'s
own expressions (edge functions, fill rule, ``t = det / total``), so the answer is the
z-buffer's bit for bit (tests/render/test_raster.py). Painted triangles have no closed-solid
rule and no draw order: neither changes a yes/no.
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

from datafactory.render.zbuffer import (
    BOX_MARGIN_PX,
    DIR_NORM_MAX,
    NEAR_M,
    SPAN_MIN_PIXELS,
    TILE,
    _cam_edge,
    _span,
    _tie,
)


@njit(cache=True, nogil=True)
def _tile_limits(limit: np.ndarray, width: int, height: int) -> np.ndarray:
    """(tiles,) float64 the largest ``limit`` in every TILE x TILE tile."""
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    out = np.full(tiles_y * tiles_x, -np.inf)
    for y in range(height):
        row = (y // TILE) * tiles_x
        for x in range(width):
            k = row + x // TILE
            v = limit[y * width + x]
            if v > out[k]:
                out[k] = v
    return out


@njit(cache=True, nogil=True)
def _cover_view(  # noqa: PLR0913, C901
    verts: np.ndarray,
    faces: np.ndarray,
    origin: np.ndarray,
    rot: np.ndarray,
    dirs: np.ndarray,
    width: int,
    height: int,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    limit: np.ndarray,
    painted: np.ndarray,
) -> None:
    """Set ``painted[p]`` (bool, H*W) where some triangle of ``faces`` covers pixel ``p``
    at a finite float32 distance <= ``limit[p]`` (float32, -inf = never). Arrays as
    :func:`~datafactory.render.zbuffer._draw_view` takes them."""
    nv = verts.shape[0]
    rel = np.empty((nv, 3))
    # per vertex, side by side for the triangle loop's gathers: projected pixel
    # coordinates (where z > NEAR_M) and the camera-frame depth
    puvz = np.empty((nv, 3))
    for i in range(nv):
        x = verts[i, 0] - origin[0]
        y = verts[i, 1] - origin[1]
        z = verts[i, 2] - origin[2]
        rel[i, 0], rel[i, 1], rel[i, 2] = x, y, z
        c2 = x * rot[0, 2] + y * rot[1, 2] + z * rot[2, 2]
        puvz[i, 2] = c2
        if c2 > NEAR_M:
            c0 = x * rot[0, 0] + y * rot[1, 0] + z * rot[2, 0]
            c1 = x * rot[0, 1] + y * rot[1, 1] + z * rot[2, 1]
            puvz[i, 0] = fx * c0 / c2 + cx
            puvz[i, 1] = fy * c1 / c2 + cy
    xmax_img = width - 1.0
    ymax_img = height - 1.0
    q_norm = np.sqrt(
        1.0 + (max(cx, width - 1.0 - cx) / fx) ** 2 + (max(cy, height - 1.0 - cy) / fy) ** 2
    )
    tiles_x = (width + TILE - 1) // TILE
    tile_lim = _tile_limits(limit, width, height)
    us = np.empty(6)
    vs = np.empty(6)
    for f in range(faces.shape[0]):
        ia, ib, ic = faces[f, 0], faces[f, 1], faces[f, 2]
        za, zb, zc = puvz[ia, 2], puvz[ib, 2], puvz[ic, 2]
        if za > NEAR_M and zb > NEAR_M and zc > NEAR_M:
            ua, ub, uc = puvz[ia, 0], puvz[ib, 0], puvz[ic, 0]
            va, vb, vc = puvz[ia, 1], puvz[ib, 1], puvz[ic, 1]
            umin = min(ua, ub, uc)
            umax = max(ua, ub, uc)
            vmin = min(va, vb, vc)
            vmax = max(va, vb, vc)
        elif za <= NEAR_M and zb <= NEAR_M and zc <= NEAR_M:
            continue
        else:  # the projected box of the part in front of the near plane
            m = 0
            for e in range(3):
                ip = ia if e == 0 else (ib if e == 1 else ic)
                iq = ib if e == 0 else (ic if e == 1 else ia)
                zp, zq = puvz[ip, 2], puvz[iq, 2]
                if zp > NEAR_M:
                    us[m] = puvz[ip, 0]
                    vs[m] = puvz[ip, 1]
                    m += 1
                if (zp > NEAR_M) != (zq > NEAR_M):
                    s = (NEAR_M - zp) / (zq - zp)
                    # the camera frame's x and y of both ends, as the vertex pass has them
                    xp, yp, zp_ = rel[ip, 0], rel[ip, 1], rel[ip, 2]
                    xq, yq, zq_ = rel[iq, 0], rel[iq, 1], rel[iq, 2]
                    cxp = xp * rot[0, 0] + yp * rot[1, 0] + zp_ * rot[2, 0]
                    cyp = xp * rot[0, 1] + yp * rot[1, 1] + zp_ * rot[2, 1]
                    cxq = xq * rot[0, 0] + yq * rot[1, 0] + zq_ * rot[2, 0]
                    cyq = xq * rot[0, 1] + yq * rot[1, 1] + zq_ * rot[2, 1]
                    px = cxp + s * (cxq - cxp)
                    py = cyp + s * (cyq - cyp)
                    us[m] = fx * px / NEAR_M + cx
                    vs[m] = fy * py / NEAR_M + cy
                    m += 1
            umin, umax, vmin, vmax = us[0], us[0], vs[0], vs[0]
            for q in range(1, m):
                umin = min(umin, us[q])
                umax = max(umax, us[q])
                vmin = min(vmin, vs[q])
                vmax = max(vmax, vs[q])
        umin -= BOX_MARGIN_PX
        vmin -= BOX_MARGIN_PX
        umax += BOX_MARGIN_PX
        vmax += BOX_MARGIN_PX
        if umax < 0.0 or vmax < 0.0 or umin > xmax_img or vmin > ymax_img:
            continue
        x0 = int(np.ceil(max(umin, 0.0)))
        x1 = int(np.floor(min(umax, xmax_img)))
        y0 = int(np.ceil(max(vmin, 0.0)))
        y1 = int(np.floor(min(vmax, ymax_img)))
        if x0 > x1 or y0 > y1:
            continue
        # a lower bound of the triangle's float32 distances (zbuffer._hidden's), or -inf
        # where a vertex is not in front of the camera
        t_low = min(za, zb, zc) * (1.0 - 1e-6) / DIR_NORM_MAX
        if t_low <= 0.0:
            t_low = -np.inf
        else:
            reach = False
            for ty in range(y0 // TILE, y1 // TILE + 1):
                for tx in range(x0 // TILE, x1 // TILE + 1):
                    if tile_lim[ty * tiles_x + tx] >= t_low:
                        reach = True
                        break
                if reach:
                    break
            if not reach:
                continue  # behind the scene at every pixel of its box
        small = (x1 - x0 + 1) * (y1 - y0 + 1) <= SPAN_MIN_PIXELS
        if small:  # most painted triangles: skip the set-up where no pixel is open
            open_ = False
            for y in range(y0, y1 + 1):
                for x in range(x0, x1 + 1):
                    p = y * width + x
                    if not painted[p] and limit[p] >= t_low:
                        open_ = True
                        break
                if open_:
                    break
            if not open_:
                continue
        ax, ay, az = rel[ia, 0], rel[ia, 1], rel[ia, 2]
        bx, by, bz = rel[ib, 0], rel[ib, 1], rel[ib, 2]
        cx_, cy_, cz_ = rel[ic, 0], rel[ic, 1], rel[ic, 2]
        n0x, n0y, n0z = by * cz_ - bz * cy_, bz * cx_ - bx * cz_, bx * cy_ - by * cx_
        n1x, n1y, n1z = cy_ * az - cz_ * ay, cz_ * ax - cx_ * az, cx_ * ay - cy_ * ax
        n2x, n2y, n2z = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        det = ax * n0x + ay * n0y + az * n0z
        if det == 0.0 or not np.isfinite(det):
            continue
        if det < 0.0:
            det = -det
            n0x, n0y, n0z = -n0x, -n0y, -n0z
            n1x, n1y, n1z = -n1x, -n1y, -n1z
            n2x, n2y, n2z = -n2x, -n2y, -n2z
        t0 = _tie(n0x, n0y, n0z)
        t1 = _tie(n1x, n1y, n1z)
        t2 = _tie(n2x, n2y, n2z)
        spans = not small
        if spans:
            m0 = _cam_edge(n0x, n0y, n0z, rot)
            m1 = _cam_edge(n1x, n1y, n1z, rot)
            m2 = _cam_edge(n2x, n2y, n2z, rot)
        for y in range(y0, y1 + 1):
            row = y * width
            xs, xe = x0, x1
            if spans:
                qy = (y - cy) / fy
                xs, xe = _span(m0, qy, fx, cx, q_norm, xs, xe)
                xs, xe = _span(m1, qy, fx, cx, q_norm, xs, xe)
                xs, xe = _span(m2, qy, fx, cx, q_norm, xs, xe)
            for x in range(xs, xe + 1):
                p = row + x
                if painted[p] or limit[p] < t_low:
                    continue  # decided already, or no hit of this triangle can win
                dx, dy, dz = dirs[p, 0], dirs[p, 1], dirs[p, 2]
                e0 = n0x * dx + n0y * dy + n0z * dz
                if e0 < 0.0 or (e0 == 0.0 and not t0):
                    continue
                e1 = n1x * dx + n1y * dy + n1z * dz
                if e1 < 0.0 or (e1 == 0.0 and not t1):
                    continue
                e2 = n2x * dx + n2y * dy + n2z * dz
                if e2 < 0.0 or (e2 == 0.0 and not t2):
                    continue
                total = e0 + e1 + e2
                if total <= 0.0:
                    continue
                tf = np.float32(det / total)
                if tf <= limit[p] and tf < np.inf:
                    painted[p] = True


@njit(cache=True, nogil=True, inline="always")
def compositing_limit(t: np.float32, tol_m: np.float32, tol_rel: np.float32) -> np.float32:
    """:func:`~datafactory.render.base.paint_wins`'s limit of one float32 scene distance,
    in its float32 arithmetic (numpy's ``t + tol_m + tol_rel * t`` on a float32 array)."""
    return (t + tol_m) + (tol_rel * t)


@njit(cache=True, nogil=True)
def _unpainted_view(  # noqa: PLR0913
    verts, faces, origin, rot, dirs, w, h, fx, fy, cx, cy, zbuf, tol_m, tol_rel, keep
):
    """``keep[p]``: the scene z-buffer ``zbuf`` (float64) has a hit (float32 t > 0,
    finite) at pixel ``p`` and paint does not win there."""
    n = zbuf.shape[0]
    limit = np.empty(n, np.float32)
    painted = np.empty(n, np.bool_)
    for p in range(n):
        t = np.float32(zbuf[p])
        if t > 0 and t < np.inf:
            limit[p] = compositing_limit(t, tol_m, tol_rel)
            painted[p] = False
        else:  # not asked: skipped as if decided
            limit[p] = -np.inf
            painted[p] = True
    _cover_view(verts, faces, origin, rot, dirs, w, h, fx, fy, cx, cy, limit, painted)
    for p in range(n):
        keep[p] = limit[p] > -np.inf and not painted[p]


@njit(cache=True, nogil=True, parallel=True)
def _unpainted_views_parallel(  # noqa: PLR0913
    verts, faces, origins, rot, dirs, w, h, fx, fy, cx, cy, zbuf, tol_m, tol_rel, keep
):
    for g in prange(origins.shape[0]):
        _unpainted_view(
            verts,
            faces,
            origins[g],
            rot,
            dirs,
            w,
            h,
            fx,
            fy,
            cx,
            cy,
            zbuf[g],
            tol_m,
            tol_rel,
            keep[g],
        )


@njit(cache=True, nogil=True)
def _unpainted_views_serial(  # noqa: PLR0913
    verts, faces, origins, rot, dirs, w, h, fx, fy, cx, cy, zbuf, tol_m, tol_rel, keep
):
    for g in range(origins.shape[0]):
        _unpainted_view(
            verts,
            faces,
            origins[g],
            rot,
            dirs,
            w,
            h,
            fx,
            fy,
            cx,
            cy,
            zbuf[g],
            tol_m,
            tol_rel,
            keep[g],
        )


def unpainted(
    verts: np.ndarray,
    faces: np.ndarray,
    origins: np.ndarray,
    rot: np.ndarray,
    dirs: np.ndarray,
    width: int,
    height: int,
    k: tuple[float, float, float, float],
    zbuf: np.ndarray,
    tol_m: float,
    tol_rel: float,
    threads: int,
) -> np.ndarray:
    """(G, H*W) bool: pixels whose scene distance ``t = float32(zbuf)`` ((G, H*W) float64,
    the scene's :func:`~datafactory.render.zbuffer.draw`) is finite and > 0 and where paint
    (``faces``) does not win: ``hit & ~cover(limit)`` with ``limit = t + tol_m + tol_rel *
    t`` (float32), in one pass per view. The other arguments are :func:`cover`'s."""
    g, n = len(origins), width * height
    assert zbuf.shape == (g, n) and zbuf.dtype == np.float64
    keep = np.empty((g, n), np.bool_)
    if g == 0:
        return keep
    fx, fy, cx, cy = (float(v) for v in k)
    fn = _unpainted_views_serial
    if threads != 1 and g > 1:
        fn = _unpainted_views_parallel
        most = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
        numba.set_num_threads(most if threads == 0 else min(threads, most))
    z = np.ascontiguousarray(zbuf)
    fn(
        verts,
        faces,
        origins,
        rot,
        dirs,
        width,
        height,
        fx,
        fy,
        cx,
        cy,
        z,
        np.float32(tol_m),
        np.float32(tol_rel),
        keep,
    )
    return keep


@njit(cache=True, nogil=True, parallel=True)
def _cover_views_parallel(verts, faces, origins, rot, dirs, w, h, fx, fy, cx, cy, limit, out):
    for g in prange(origins.shape[0]):
        _cover_view(verts, faces, origins[g], rot, dirs, w, h, fx, fy, cx, cy, limit[g], out[g])


@njit(cache=True, nogil=True)
def _cover_views_serial(verts, faces, origins, rot, dirs, w, h, fx, fy, cx, cy, limit, out):
    for g in range(origins.shape[0]):
        _cover_view(verts, faces, origins[g], rot, dirs, w, h, fx, fy, cx, cy, limit[g], out[g])


def cover(
    verts: np.ndarray,
    faces: np.ndarray,
    origins: np.ndarray,
    rot: np.ndarray,
    dirs: np.ndarray,
    width: int,
    height: int,
    k: tuple[float, float, float, float],
    limit: np.ndarray,
    threads: int,
) -> np.ndarray:
    """(G, H*W) bool: where some triangle of ``faces`` covers the pixel of view ``g`` no
    farther than ``limit[g, p]`` ((G, H*W) float32, -inf = not asked). Equal to
    ``isfinite(t) & (t <= limit)`` for ``t = float32(draw(...)[0])``
    (:func:`~datafactory.render.zbuffer.draw` without culling), as
    :func:`~datafactory.render.base.paint_wins` reads it; the other arguments are
    :func:`~datafactory.render.zbuffer.draw`'s."""
    g, n = len(origins), width * height
    assert limit.shape == (g, n) and limit.dtype == np.float32
    lim = np.ascontiguousarray(limit)
    asked = lim > -np.inf
    out = ~asked  # a pixel not asked is skipped as if decided, then cleared
    if len(faces) and g:
        fx, fy, cx, cy = (float(v) for v in k)
        fn = _cover_views_serial
        if threads != 1 and g > 1:
            fn = _cover_views_parallel
            most = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
            numba.set_num_threads(most if threads == 0 else min(threads, most))
        fn(verts, faces, origins, rot, dirs, width, height, fx, fy, cx, cy, lim, out)
    out &= asked
    return out


def warm_up() -> None:
    """Load (or compile) the kernels: one triangle over one and two views of 2x2 pixels."""
    verts = np.array([[-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [0.0, 1.0, 1.0]])
    dirs = np.array([[0.0, 0.0, 1.0]] * 4)
    for g, threads, faces in (
        (1, 1, np.array([[0, 1, 2]], np.int64)),
        (2, 0, np.array([[0, 1, 2]], np.int64)),
        (1, 1, np.array([[0, 1, 2]], np.int32)),  # the painter's faces
        (2, 0, np.array([[0, 1, 2]], np.int32)),
    ):
        z = np.full((g, 4), 2.0)
        unpainted(
            verts,
            faces,
            np.zeros((g, 3)),
            np.eye(3),
            dirs,
            2,
            2,
            (1.0, 1.0, 0.5, 0.5),
            z,
            0.02,
            0.01,
            threads,
        )
        lim = np.full((g, 4), 2.0, np.float32)
        cover(
            verts,
            faces,
            np.zeros((g, 3)),
            np.eye(3),
            dirs,
            2,
            2,
            (1.0, 1.0, 0.5, 0.5),
            lim,
            threads,
        )
