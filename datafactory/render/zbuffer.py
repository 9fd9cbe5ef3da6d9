"""A z-buffer for pinhole views, compiled with numba: per pixel, the nearest triangle that
the pixel's ray passes through, its distance along the ray and its barycentrics.

Coverage is decided *in 3D, on the same float32 ray the ray caster casts* (origin and
direction rounded to float32, vertices rounded to float32 as the BVH holds them, all
arithmetic in float64): with ``a, b, c`` the vertices relative to the camera centre and
``d`` the pixel's ray, the ray passes through the triangle exactly when the three edge
functions ``e_a = (b x c) . d``, ``e_b = (c x a) . d``, ``e_c = (a x b) . d`` all have
the sign of ``det = a . (b x c)`` (the 3D form of homogeneous rasterisation, Olano and
Greer 1997: no near-plane clipping, and a triangle behind the camera gives the opposite
sign, so it is never drawn). Then ``t = det / (e_a + e_b + e_c)`` is the distance along
``d`` and ``e_b / sum``, ``e_c / sum`` are the barycentric weights of vertices b and c
(the ray caster's ``primitive_uvs`` convention).

**Fill rule.** A pixel whose ray lies exactly on an edge (``e = 0``) is given to the
triangle on one side only: it counts as inside when ``s n . (1, eps, eps^2) > 0`` for the
edge's normal ``n`` and ``s = sign(det)``, which is the symbolic perturbation of the ray
by an infinitesimal ``(1, eps, eps^2)``. Two triangles that share an edge compute its
normal as exact negatives of each other (``a x b = -(b x a)`` in IEEE arithmetic, and the
dot product with the same ``d`` is negated exactly), so a shared edge gives no crack and
no double hit, whichever way either triangle is wound (tested).

**Far sides.** A triangle on the far side of a closed, consistently wound solid that the
camera is outside of is never the nearest hit (a ray reaches it only through the solid's
near side), so it is skipped before its pixels are tested (``backface``,
:func:`closed_solids`): about half the pixel tests of a procedural view.

**Depth test.** The nearest ``t`` wins; of equal ``t`` the first-drawn (lowest index)
triangle. Each view is independent, so a batch of views runs over threads (``prange``)
and gives the same buffers on any number of threads.

The pixel's bounding box of a triangle comes from projecting its vertices (clipped to
``z >= NEAR_M`` in the camera frame, widened by :data:`BOX_MARGIN_PX`); the box only
bounds the exact 3D test above, so it never decides a pixel by itself. A triangle part
closer than :data:`NEAR_M` to the camera plane is not drawn (a micrometre).
"""

from __future__ import annotations

import numba
import numpy as np
from numba import njit, prange

# OpenMP (libgomp, a system package of `make setup`) or numba's own pool; never a TBB
# older than numba supports (it only warns, then falls back).
numba.config.THREADING_LAYER_PRIORITY = ["omp", "workqueue", "tbb"]  # type: ignore[attr-defined]

NEAR_M = 1e-6
"""Triangles (parts) closer than this to the camera plane are not drawn."""
SPAN_MIN_PIXELS = 16
"""Triangles whose pixel box is larger than this are drawn row by row over the columns the
camera-frame edge functions allow (widened by a pixel), not over the whole box."""
TILE = 8
"""Occlusion culling (``cull``): triangles are drawn nearest first, and one is skipped when
every tile (TILE x TILE pixels) of its box already holds only nearer distances than its
nearest vertex's camera depth (a lower bound of its distances along the rays)."""
DIR_NORM_MAX = 1.0 + 1e-6
"""Largest length of a float32 unit ray direction, for the lower bound above."""
SPAN_TOL = 1e-6
"""Relative slack of a row span's edge tests (the rays are float32: 6e-8)."""
BOX_MARGIN_PX = 0.01
"""Widening of a triangle's projected pixel box: far above the rounding of the float32
rays (1e-5 px), so every pixel whose ray can pass through the triangle is tested."""


@njit(cache=True, nogil=True, inline="always")
def _tie(nx: float, ny: float, nz: float) -> bool:
    """The fill rule's tie-break: n . (1, eps, eps^2) > 0."""
    if nx != 0.0:
        return nx > 0.0
    if ny != 0.0:
        return ny > 0.0
    return nz > 0.0


@njit(cache=True, nogil=True)
def _draw_view(  # noqa: PLR0913, C901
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
    zbuf: np.ndarray,
    ids: np.ndarray,
    cull: bool,
    backface: np.ndarray,
) -> None:
    """Draw ``faces`` of ``verts`` (float64 holding float32 values) into one view's
    ``zbuf`` (float64, inf = empty) and ``ids`` (int64, -1 = empty), pixel ``y * width + x``.

    origin : (3,) float64 (float32 values) camera centre; rot : (3, 3) T_world_cam[:3, :3];
    dirs : (H*W, 3) float64 (float32 values) the pixels' world ray directions.
    """
    nv = verts.shape[0]
    rel = np.empty((nv, 3))
    cam = np.empty((nv, 3))
    pu = np.empty(nv)  # projected pixel coordinates, where z > NEAR_M
    pv = np.empty(nv)
    for i in range(nv):
        x = verts[i, 0] - origin[0]
        y = verts[i, 1] - origin[1]
        z = verts[i, 2] - origin[2]
        rel[i, 0], rel[i, 1], rel[i, 2] = x, y, z
        for k in range(3):
            cam[i, k] = x * rot[0, k] + y * rot[1, k] + z * rot[2, k]
        if cam[i, 2] > NEAR_M:
            pu[i] = fx * cam[i, 0] / cam[i, 2] + cx
            pv[i] = fy * cam[i, 1] / cam[i, 2] + cy
    xmax_img = width - 1.0
    q_norm = np.sqrt(
        1.0 + (max(cx, width - 1.0 - cx) / fx) ** 2 + (max(cy, height - 1.0 - cy) / fy) ** 2
    )
    ymax_img = height - 1.0
    us = np.empty(6)
    vs = np.empty(6)
    nf = faces.shape[0]
    tiles_x = (width + TILE - 1) // TILE
    tiles_y = (height + TILE - 1) // TILE
    tile_far = np.full(tiles_y * tiles_x, np.inf)  # farthest zbuf value in the tile
    tile_dirty = np.zeros(tiles_y * tiles_x, np.bool_)
    if cull:  # nearest first, so that hidden triangles meet full tiles
        znear = np.empty(nf)
        for f in range(nf):
            znear[f] = min(cam[faces[f, 0], 2], cam[faces[f, 1], 2], cam[faces[f, 2], 2])
        order = stable_order(znear)
    else:
        order = np.arange(nf)
    for j in range(nf):
        f = order[j]
        ia, ib, ic = faces[f, 0], faces[f, 1], faces[f, 2]
        za, zb, zc = cam[ia, 2], cam[ib, 2], cam[ic, 2]
        if za > NEAR_M and zb > NEAR_M and zc > NEAR_M:
            umin = min(pu[ia], pu[ib], pu[ic])
            umax = max(pu[ia], pu[ib], pu[ic])
            vmin = min(pv[ia], pv[ib], pv[ic])
            vmax = max(pv[ia], pv[ib], pv[ic])
        elif za <= NEAR_M and zb <= NEAR_M and zc <= NEAR_M:
            continue
        else:  # the projected box of the part in front of the near plane
            m = 0
            for e in range(3):
                ip = ia if e == 0 else (ib if e == 1 else ic)
                iq = ib if e == 0 else (ic if e == 1 else ia)
                zp, zq = cam[ip, 2], cam[iq, 2]
                if zp > NEAR_M:
                    us[m] = pu[ip]
                    vs[m] = pv[ip]
                    m += 1
                if (zp > NEAR_M) != (zq > NEAR_M):
                    s = (NEAR_M - zp) / (zq - zp)
                    px = cam[ip, 0] + s * (cam[iq, 0] - cam[ip, 0])
                    py = cam[ip, 1] + s * (cam[iq, 1] - cam[ip, 1])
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
        if cull and _hidden(
            min(za, zb, zc) * (1.0 - 1e-6) / DIR_NORM_MAX,
            x0,
            x1,
            y0,
            y1,
            width,
            height,
            tiles_x,
            tile_far,
            tile_dirty,
            zbuf,
        ):
            continue
        ax, ay, az = rel[ia, 0], rel[ia, 1], rel[ia, 2]
        bx, by, bz = rel[ib, 0], rel[ib, 1], rel[ib, 2]
        cx_, cy_, cz_ = rel[ic, 0], rel[ic, 1], rel[ic, 2]
        # edge normals: opposite vertex a <- b x c, b <- c x a, c <- a x b
        n0x, n0y, n0z = by * cz_ - bz * cy_, bz * cx_ - bx * cz_, bx * cy_ - by * cx_
        n1x, n1y, n1z = cy_ * az - cz_ * ay, cz_ * ax - cx_ * az, cx_ * ay - cy_ * ax
        n2x, n2y, n2z = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        det = ax * n0x + ay * n0y + az * n0z
        if det == 0.0 or not np.isfinite(det):
            continue
        side = backface[f] if backface.shape[0] else 0
        if side != 0 and (det > 0.0) == (side > 0):
            continue  # the far side of a closed solid the camera is outside of
        if det < 0.0:
            det = -det
            n0x, n0y, n0z = -n0x, -n0y, -n0z
            n1x, n1y, n1z = -n1x, -n1y, -n1z
            n2x, n2y, n2z = -n2x, -n2y, -n2z
        t0 = _tie(n0x, n0y, n0z)
        t1 = _tie(n1x, n1y, n1z)
        t2 = _tie(n2x, n2y, n2z)
        spans = (x1 - x0 + 1) * (y1 - y0 + 1) > SPAN_MIN_PIXELS
        if spans:
            # the edge functions in the camera frame, linear along a row (module doc)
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
                t = det / total
                if t < zbuf[p]:
                    zbuf[p] = t
                    ids[p] = f
                    if cull:
                        tile_dirty[(y // TILE) * tiles_x + x // TILE] = True


@njit(cache=True, nogil=True)
def stable_order(keys: np.ndarray) -> np.ndarray:
    """``np.argsort(keys, kind="mergesort")`` of (N,) float64 ``keys``, by an LSD radix
    sort of their bit patterns: a stable sort's permutation is unique (ties in index
    order), so it is the same one, in ~0.03 ms for a procedural scene's ~4,000 triangles
    where numba's merge sort took ~0.15 ms, once per view drawn with ``cull``. As the
    merge sort does, -0.0 ties with 0.0 and NaNs go last (tests/render/test_zbuffer.py)."""
    n = keys.shape[0]
    canon = np.empty(n)
    for i in range(n):
        k = keys[i]
        canon[i] = 0.0 if k == 0.0 else k  # -0.0 -> 0.0: equal keys, equal bits
    u = canon.view(np.uint64)
    top = np.uint64(1) << np.uint64(63)
    for i in range(n):
        if canon[i] != canon[i]:  # NaN
            u[i] = np.uint64(0xFFFFFFFFFFFFFFFF)
        elif u[i] & top:  # negative: order reversed, below every positive
            u[i] = ~u[i]
        else:
            u[i] = u[i] | top
    hist = np.zeros((8, 256), np.int64)
    byte = np.uint64(255)
    for i in range(n):
        v = u[i]
        for d in range(8):
            hist[d, int((v >> np.uint64(8 * d)) & byte)] += 1
    idx = np.arange(n)
    tmp = np.empty(n, np.int64)
    pos = np.empty(256, np.int64)
    for d in range(8):
        shift = np.uint64(8 * d)
        if n == 0 or hist[d, int((u[0] >> shift) & byte)] == n:
            continue  # every key has this digit: the pass would keep the order
        acc = 0
        for b in range(256):
            pos[b] = acc
            acc += hist[d, b]
        for i in range(n):
            j = idx[i]
            b = int((u[j] >> shift) & byte)
            tmp[pos[b]] = j
            pos[b] += 1
        idx, tmp = tmp, idx
    return idx


@njit(cache=True, nogil=True)
def _hidden(
    t_low: float,
    x0: int,
    x1: int,
    y0: int,
    y1: int,
    width: int,
    height: int,
    tiles_x: int,
    tile_far: np.ndarray,
    tile_dirty: np.ndarray,
    zbuf: np.ndarray,
) -> bool:
    """Whether every pixel of the box ``[x0, x1] x [y0, y1]`` already holds a distance no
    farther than ``t_low`` (a lower bound of the triangle's distances), so the triangle
    cannot win a pixel: by the tiles' farthest values, refreshed where a pixel changed."""
    if t_low <= 0.0:
        return False
    for ty in range(y0 // TILE, y1 // TILE + 1):
        for tx in range(x0 // TILE, x1 // TILE + 1):
            k = ty * tiles_x + tx
            if tile_dirty[k]:
                far = 0.0
                for y in range(ty * TILE, min((ty + 1) * TILE, height)):
                    for x in range(tx * TILE, min((tx + 1) * TILE, width)):
                        far = max(far, zbuf[y * width + x])
                tile_far[k] = far
                tile_dirty[k] = False
            if tile_far[k] > t_low:
                return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _cam_edge(
    nx: float, ny: float, nz: float, rot: np.ndarray
) -> tuple[float, float, float, float]:
    """An edge normal in the camera frame, with its length: R^T n, |n|."""
    return (
        nx * rot[0, 0] + ny * rot[1, 0] + nz * rot[2, 0],
        nx * rot[0, 1] + ny * rot[1, 1] + nz * rot[2, 1],
        nx * rot[0, 2] + ny * rot[1, 2] + nz * rot[2, 2],
        np.sqrt(nx * nx + ny * ny + nz * nz),
    )


@njit(cache=True, nogil=True, inline="always")
def _span(
    m: tuple[float, float, float, float],
    qy: float,
    fx: float,
    cx: float,
    q_norm: float,
    xs: int,
    xe: int,
) -> tuple[int, int]:
    """The columns ``[xs, xe]`` narrowed to where one edge function can be >= 0 on this
    row: ``m . ((x - cx) / fx, qy, 1) >= -tol``, ``tol`` = :data:`SPAN_TOL` x |n| x the
    longest pixel ray (far above the float32 rounding of the rays), less one pixel more."""
    a = m[0] / fx
    b = m[1] * qy + m[2] - m[0] * cx / fx
    tol = SPAN_TOL * m[3] * q_norm
    if a > 0.0:
        lo = (-b - tol) / a - 1.0
        if lo > xs:
            xs = int(np.ceil(min(lo, 1e9)))
    elif a < 0.0:
        hi = (-b - tol) / a + 1.0
        if hi < xe:
            xe = int(np.floor(max(hi, -1e9)))
    elif b < -tol:
        xe = xs - 1
    return xs, xe


@njit(cache=True, nogil=True)
def _resolve(
    verts: np.ndarray,
    faces: np.ndarray,
    origin: np.ndarray,
    dirs: np.ndarray,
    ids: np.ndarray,
    t_out: np.ndarray,
    bary_out: np.ndarray,
) -> None:
    """Distance (float32) and barycentrics (b, c weights, float32) of each pixel's triangle
    from the same expressions :func:`_draw_view` decided it with."""
    for p in range(ids.shape[0]):
        f = ids[p]
        if f < 0:
            continue
        ia, ib, ic = faces[f, 0], faces[f, 1], faces[f, 2]
        ax, ay, az = verts[ia, 0] - origin[0], verts[ia, 1] - origin[1], verts[ia, 2] - origin[2]
        bx, by, bz = verts[ib, 0] - origin[0], verts[ib, 1] - origin[1], verts[ib, 2] - origin[2]
        cx_, cy_, cz_ = (
            verts[ic, 0] - origin[0],
            verts[ic, 1] - origin[1],
            verts[ic, 2] - origin[2],
        )
        dx, dy, dz = dirs[p, 0], dirs[p, 1], dirs[p, 2]
        e0 = (by * cz_ - bz * cy_) * dx + (bz * cx_ - bx * cz_) * dy + (bx * cy_ - by * cx_) * dz
        e1 = (cy_ * az - cz_ * ay) * dx + (cz_ * ax - cx_ * az) * dy + (cx_ * ay - cy_ * ax) * dz
        e2 = (ay * bz - az * by) * dx + (az * bx - ax * bz) * dy + (ax * by - ay * bx) * dz
        total = e0 + e1 + e2
        t_out[p] = np.float32(
            abs(
                ax * (by * cz_ - bz * cy_) + ay * (bz * cx_ - bx * cz_) + az * (bx * cy_ - by * cx_)
            )
            / abs(total)
        )
        bary_out[p, 0] = np.float32(e1 / total)
        bary_out[p, 1] = np.float32(e2 / total)


@njit(cache=True, nogil=True, parallel=True)
def _draw_views_parallel(
    verts, faces, origins, rot, dirs, w, h, fx, fy, cx, cy, zbuf, ids, cull, bf
):
    for g in prange(origins.shape[0]):
        zbuf[g, :] = np.inf  # emptied here, a view at a time, while it is in cache
        ids[g, :] = -1
        _draw_view(
            verts, faces, origins[g], rot, dirs, w, h, fx, fy, cx, cy, zbuf[g], ids[g], cull, bf[g]
        )


@njit(cache=True, nogil=True)
def _draw_views_serial(verts, faces, origins, rot, dirs, w, h, fx, fy, cx, cy, zbuf, ids, cull, bf):
    for g in range(origins.shape[0]):
        zbuf[g, :] = np.inf
        ids[g, :] = -1
        _draw_view(
            verts, faces, origins[g], rot, dirs, w, h, fx, fy, cx, cy, zbuf[g], ids[g], cull, bf[g]
        )


def draw(
    verts: np.ndarray,
    faces: np.ndarray,
    origins: np.ndarray,
    rot: np.ndarray,
    dirs: np.ndarray,
    width: int,
    height: int,
    k: tuple[float, float, float, float],
    threads: int,
    cull: bool = False,
    backface: np.ndarray | None = None,
    out: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(G, H*W) float64 distance (inf = empty) and int64 triangle (-1 = empty) of
    ``faces`` drawn into G views centred at ``origins`` (G, 3), all with rotation ``rot``
    and the pixel ray directions ``dirs`` (H*W, 3); ``k`` = (fx, fy, cx, cy); ``threads``:
    views drawn at once (1 = serial, 0 = numba's default, one per core); ``cull``:
    occlusion culling (:data:`TILE`), for meshes of many layers; ``backface``: (G, F) int8
    per view and triangle, +1 / -1 skip it where ``det`` > 0 / < 0 (the far side of a
    closed solid, :func:`closed_solids`), 0 never; ``out``: (G, H*W) float64 and int64
    buffers to draw into (reset here), instead of new ones. Arrays as :func:`_draw_view`
    takes them."""
    g, n = len(origins), width * height
    drawn = bool(len(faces) and g)  # the kernels empty each view's buffers themselves
    if out is None:
        zbuf = np.empty((g, n)) if drawn else np.full((g, n), np.inf)
        ids = np.empty((g, n), np.int64) if drawn else np.full((g, n), -1, np.int64)
    else:
        zbuf, ids = out
        assert zbuf.shape == ids.shape == (g, n) and zbuf.dtype == np.float64
        assert ids.dtype == np.int64 and zbuf.flags.c_contiguous and ids.flags.c_contiguous
        if not drawn:
            zbuf.fill(np.inf)
            ids.fill(-1)
    if drawn:
        fx, fy, cx, cy = (float(v) for v in k)
        fn = _draw_views_serial
        if threads != 1 and g > 1:
            fn = _draw_views_parallel
            most = int(numba.config.NUMBA_NUM_THREADS)  # type: ignore[attr-defined]
            numba.set_num_threads(most if threads == 0 else min(threads, most))
        bf = np.zeros((g, 0), np.int8) if backface is None else backface
        fn(verts, faces, origins, rot, dirs, width, height, fx, fy, cx, cy, zbuf, ids, cull, bf)
    return zbuf, ids


def resolve(
    verts: np.ndarray, faces: np.ndarray, origin: np.ndarray, dirs: np.ndarray, ids: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(N,) float32 distance (inf = empty) and (N, 2) float32 barycentrics (0 = empty) of
    one view's ``ids`` (:func:`draw`)."""
    t = np.full(len(ids), np.inf, np.float32)
    bary = np.zeros((len(ids), 2), np.float32)
    if len(faces):
        _resolve(verts, faces, origin, dirs, ids, t, bary)
    return t, bary


def warm_up() -> None:
    """Load (or, the first time on a machine, compile) every kernel: one triangle drawn
    into one and two views of 2x2 pixels."""
    verts = np.array([[-1.0, -1.0, 1.0], [1.0, -1.0, 1.0], [0.0, 1.0, 1.0]])
    faces = np.array([[0, 1, 2]], np.int64)
    dirs = np.array([[0.0, 0.0, 1.0]] * 4)
    for g, threads in ((1, 1), (2, 0)):
        origins = np.zeros((g, 3))
        for cull in (False, True):
            _, ids = draw(
                verts, faces, origins, np.eye(3), dirs, 2, 2, (1.0, 1.0, 0.5, 0.5), threads, cull
            )
        k = (1.0, 1.0, 0.5, 0.5)  # a paint overlay's int32 faces (RasterOverlay.draw_t)
        draw(verts, faces.astype(np.int32), origins, np.eye(3), dirs, 2, 2, k, threads)
    resolve(verts, faces, np.zeros(3), dirs, ids[0])


def closed_solids(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The closed, consistently wound solids of a mesh, for back-face culling.

    Triangles are joined through shared edges (vertices merged by exact position); a part
    is a closed solid when every one of its directed edges ``a -> b`` occurs exactly once
    and ``b -> a`` exactly once (closed, manifold, consistently wound). Seen from outside a
    closed solid, a ray that meets one of its far-side triangles has entered the solid
    through a near-side one first, so the far side is never the nearest hit (with the fill
    rule a ray along a silhouette edge goes to both sides or neither, so this holds on
    edges too).

    Returns
    -------
    part : (F,) int64 part of every triangle; side : (P,) int8 per part, +1 a closed solid
    wound outwards (its far side has ``det`` > 0 from outside), -1 wound inwards, 0 not
    closed; box : (P, 2, 3) float64 its bounding box.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    nf = len(f)
    if nf == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int8), np.zeros((0, 2, 3))
    _, vid = np.unique(v, axis=0, return_inverse=True)
    vid = vid.reshape(-1)
    fv = vid[f]
    a = fv.reshape(-1)
    b = np.roll(fv, -1, axis=1).reshape(-1)  # directed edges a -> b of every face
    face_of = np.repeat(np.arange(nf), 3)
    nv = int(vid.max()) + 1
    directed = a * nv + b
    undirected = np.minimum(a, b) * nv + np.maximum(a, b)
    uniq, inv, counts = np.unique(directed, return_inverse=True, return_counts=True)
    once = counts[inv] == 1
    rev = b * nv + a
    pos = np.searchsorted(uniq, rev)
    pos = np.minimum(pos, len(uniq) - 1)
    rev_once = (uniq[pos] == rev) & (counts[pos] == 1)
    good_edge = once & rev_once & (a != b)
    # faces sharing an undirected edge are one part
    _, uinv = np.unique(undirected, return_inverse=True)
    order = np.argsort(uinv, kind="stable")
    e_sorted, f_sorted = uinv[order], face_of[order]
    same = e_sorted[1:] == e_sorted[:-1]
    rows, cols = f_sorted[1:][same], f_sorted[:-1][same]
    adj = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(nf, nf))
    n_parts, part = connected_components(adj, directed=False)
    part = part.astype(np.int64)
    good_face = good_edge.reshape(nf, 3).all(axis=1)
    closed = np.ones(n_parts, bool)
    np.logical_and.at(closed, part, good_face)
    tri = v[f]
    vol = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2]))
    signed = np.zeros(n_parts)
    np.add.at(signed, part, vol)
    side = np.where(closed & (signed > 0), 1, np.where(closed & (signed < 0), -1, 0))
    box = np.empty((n_parts, 2, 3))
    box[:, 0] = np.inf
    box[:, 1] = -np.inf
    np.minimum.at(box[:, 0], part, tri.min(axis=1))
    np.maximum.at(box[:, 1], part, tri.max(axis=1))
    return part, side.astype(np.int8), box
