"""Exact visibility (`[labels] method = "geometric"`): seen or unseen from geometry alone.

(``geometric_stride`` > 1 samples it adaptively: see :func:`_adaptive_unseen`.)

A candidate pixel is SEEN from the capture pose when its world point (the candidate's
depth back-projected) projects into the capture image and its ray distance from the
capture centre agrees with the capture depth there, within ``tol_m + tol_rel * d``.
UNSEEN = the candidate ray hits geometry and the pixel is not seen. This replaces
paint, render and ΔE counting by one depth render per candidate; it is also the
reference the paint method is audited against (`datafactory audit visibility`).

Capture depth at a projected point (u, v), which lies between pixel centres:

- in frame means inside the capture image's pixel areas, -0.5 <= u < W - 0.5 (and v
  likewise); the half-pixel border takes its value from the edge pixels;
- bilinear interpolation of *inverse z* (z = depth along the optical axis) over the
  2x2 capture pixels around (u, v) when all four have depth: perspective-correct, so
  exact on a plane, at any slant;
- or nearest-of-four: the point is also seen when any one of those four pixels'
  depths agrees. At a depth discontinuity the bilinear value mixes foreground and
  background and matches neither; the point belongs to one of the sides, and is seen
  when that side is among the four. This makes an occlusion boundary fuzzy by at most
  one capture pixel, as the painted splats (``splat_radius_px``) do.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.manifest import Manifest
from datafactory.render.base import Renderer
from datafactory.stages.backproject import backproject_depth, camera_rays
from datafactory.stages.candidates import plan_candidates
from datafactory.types import F32, F64, Bool


@dataclass(frozen=True)
class Reprojection:
    """Candidate pixels mapped into the capture camera.

    uv : (H, W, 2) float64 capture pixel coordinates (NaN behind the capture camera).
    ray_dist_m : (H, W) float64 distance of each candidate point from the capture centre.
    hit : (H, W) bool, the candidate ray hit geometry.
    in_frame : (H, W) bool, hit and projected inside the capture image.
    seen : (H, W) bool, in frame and the capture depth agrees there.
    """

    uv: F64
    ray_dist_m: F64
    hit: Bool
    in_frame: Bool
    seen: Bool


def _as_pose(p: F64 | Pose) -> Pose:
    return p if isinstance(p, Pose) else Pose(p)


def reproject(cand_depth: F32, cand_pose: F64 | Pose, cap_depth: F32, cap_pose: F64 | Pose,
              intr: Intrinsics, tol_m: float, tol_rel: float) -> Reprojection:
    """Map a candidate view into the capture camera and decide which pixels are seen.

    Parameters
    ----------
    cand_depth, cap_depth : (H, W) float32, metres along the pixel ray, 0 = no hit.
    cand_pose, cap_pose : (4, 4) T_world_cam, or :class:`~datafactory.camera.Pose`.
    intr : the camera of both views.
    tol_m, tol_rel : a point is seen when |its ray distance - capture depth| <= tol_m + tol_rel * d.
    """
    cand_pose, cap_pose = _as_pose(cand_pose), _as_pose(cap_pose)
    h, w = intr.shape
    bp = backproject_depth(cand_depth, intr, cand_pose)
    p_cam = (bp.points - cap_pose.t) @ cap_pose.R
    z = p_cam[..., 2]
    dist = np.linalg.norm(p_cam, axis=-1)
    front = bp.valid & (z > 1e-9)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(front, intr.fx * p_cam[..., 0] / z + intr.cx, np.nan)
        v = np.where(front, intr.fy * p_cam[..., 1] / z + intr.cy, np.nan)
    in_frame = front & (u >= -0.5) & (u < w - 0.5) & (v >= -0.5) & (v < h - 0.5)

    cap = np.asarray(cap_depth, np.float64)
    cap_valid = np.isfinite(cap) & (cap > 0)
    cap = np.where(cap_valid, cap, 0.0)
    inv_z = np.where(cap_valid, 1.0 / np.maximum(cap * camera_rays(intr)[..., 2], 1e-12), 0.0)

    seen = np.zeros((h, w), bool)
    idx = np.flatnonzero(in_frame)
    if idx.size:
        uc = np.clip(u.ravel()[idx], 0.0, w - 1.0)
        vc = np.clip(v.ravel()[idx], 0.0, h - 1.0)
        c0 = np.minimum(np.floor(uc).astype(np.int64), max(w - 2, 0))
        r0 = np.minimum(np.floor(vc).astype(np.int64), max(h - 2, 0))
        c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
        fu, fv = uc - c0, vc - r0
        d = dist.ravel()[idx]
        tol = tol_m + tol_rel * d
        corners = [(r0, c0, (1 - fu) * (1 - fv)), (r0, c1, fu * (1 - fv)),
                   (r1, c0, (1 - fu) * fv), (r1, c1, fu * fv)]
        ok = np.zeros(idx.size, bool)
        all_valid = np.ones(idx.size, bool)
        iz = np.zeros(idx.size)
        for r, c, wt in corners:
            cv = cap_valid[r, c]
            all_valid &= cv
            iz += wt * inv_z[r, c]
            ok |= cv & (np.abs(d - cap[r, c]) <= tol)  # nearest-of-four
        zi = z.ravel()[idx]
        with np.errstate(divide="ignore", invalid="ignore"):
            pred = np.where(all_valid & (iz > 0), d / (iz * zi), np.inf)  # ray distance at (u, v)
        ok |= np.abs(d - pred) <= tol
        seen.ravel()[idx] = ok
    uv = np.stack([u, v], axis=-1)
    return Reprojection(uv, dist, bp.valid, in_frame, seen)


def geometric_unseen(cand_depth: F32, cand_pose: F64 | Pose, cap_depth: F32, cap_pose: F64 | Pose,
                     intr: Intrinsics, tol_m: float, tol_rel: float) -> Bool:
    """(H, W) bool: candidate pixels that hit geometry the capture did not see.

    See :func:`reproject` for the parameters and the module doc for the test.
    """
    r = reproject(cand_depth, cand_pose, cap_depth, cap_pose, intr, tol_m, tol_rel)
    return r.hit & ~r.seen


def render_depth(renderer: Renderer, intr: Intrinsics, pose: Pose) -> F32:
    """(H, W) float32 depth of a view; a depth-only path when the backend has one."""
    fast = getattr(renderer, "render_depth", None)
    return fast(intr, pose) if fast is not None else renderer.render(intr, pose).depth_m


def mask_count_centroid(mask: Bool) -> tuple[int, F32]:
    """Pixels in a mask and their centroid (x, y), NaN when empty (as count_unseen)."""
    n = int(mask.sum())
    if n == 0:
        return 0, np.full(2, np.nan, np.float32)
    rows, cols = np.nonzero(mask)
    return n, np.array([cols.mean(), rows.mean()], np.float32)


def label_sample_geometric_reference(renderer: Renderer, intr: Intrinsics, depth_m: F32,
                                     pose: F64 | Pose, man: Manifest):  # noqa: ANN201 - SampleLabels
    """Labels of one capture from exact visibility, one render and :func:`reproject` per
    candidate: the definition :func:`label_sample_geometric` reproduces bit for bit.

    Parameters
    ----------
    depth_m : (H, W) float32 capture depth, metres along the pixel ray, 0 = no hit.
    pose : (4, 4) T_world_cam of the capture, or a :class:`Pose`.
    man : ``[labels]`` grid, step, clearance and non-exposing fraction; the tolerance is
        ``[audit].visibility_tolerance_m`` / ``_rel``.

    Returns
    -------
    :class:`~datafactory.stages.label.SampleLabels`; the painter's counts are 0.
    """
    from datafactory.stages.label import SampleLabels, goto_lookat

    cfg, aud = man.labels, man.audit
    pose = _as_pose(pose)
    pixels, valid, poses = plan_candidates(depth_m, intr, pose, man)
    k = len(pixels)
    counts = np.zeros(k, np.int32)
    centroids = np.full((k, 2), np.nan, np.float32)
    cand_rgb = np.zeros((k, *intr.shape, 3), np.uint8) if cfg.store_candidate_rgb else None
    for i in np.flatnonzero(valid):
        cp = Pose(poses[i])
        if cand_rgb is not None:
            frame = renderer.render(intr, cp)
            cand_rgb[i], cd = frame.rgb, frame.depth_m
        else:
            cd = render_depth(renderer, intr, cp)
        mask = geometric_unseen(cd, cp, depth_m, pose, intr, aud.visibility_tolerance_m,
                                aud.visibility_tolerance_rel)
        counts[i], centroids[i] = mask_count_centroid(mask)
    goto, lookat, non_exp = goto_lookat(counts, centroids, pixels, depth_m, intr.shape,
                                        cfg.non_exposing_fraction)
    return SampleLabels(goto, lookat, non_exp, counts, centroids, valid, cand_rgb, 0, 0, 0)


MAX_RAYS_PER_CALL = 460_000
"""Candidate rays per backend cast: nine 224x224 candidates (one culled BVH per sample);
bounds memory at K = 81. Three per call measured the same within noise."""

CULL_FACES = True
"""Cast against the triangles some candidate ray can reach (``reachable_faces``), in a
BVH built per call: ~10% less traversal on the bench scenes."""


def _capture_tables(depth_m: F32, intr: Intrinsics) -> tuple[F64, Bool, F64]:
    """Flat (N,) capture depth (0 where invalid), validity and inverse z, as in :func:`reproject`."""
    cap = np.asarray(depth_m, np.float64)
    cap_valid = np.isfinite(cap) & (cap > 0)
    cap = np.where(cap_valid, cap, 0.0)
    inv_z = np.where(cap_valid, 1.0 / np.maximum(cap * camera_rays(intr)[..., 2], 1e-12), 0.0)
    return cap.ravel(), cap_valid.ravel(), inv_z.ravel()


@lru_cache(maxsize=8)
def _camera_rays_t(intr: Intrinsics) -> F64:
    """(3, N) float64 :func:`camera_rays`, transposed (read-only)."""
    rays = np.ascontiguousarray(camera_rays(intr).reshape(-1, 3).T)
    rays.flags.writeable = False
    return rays


def _unseen_pixels(t: F32, cand_t: F64, pose: Pose, intr: Intrinsics, tables: tuple[F64, Bool, F64],
                   tol_m: float, tol_rel: float) -> np.ndarray:
    """Flat indices (ascending) of ``geometric_unseen`` for a candidate at ``cand_t`` with the
    capture's orientation, from its (N,) float32 ray distances ``t`` (inf = miss)."""
    return np.flatnonzero(_unseen_at(t, None, cand_t, pose, intr, tables, tol_m, tol_rel))


def _unseen_at(t: F32, pix: np.ndarray | None, cand_t: F64, pose: Pose, intr: Intrinsics,
               tables: tuple[F64, Bool, F64], tol_m: float, tol_rel: float) -> Bool:
    """(M,) bool ``geometric_unseen`` of the candidate pixels ``pix`` (flat indices; None =
    all N), from their float32 ray distances ``t`` (inf = miss), for a candidate at
    ``cand_t`` (3,), or one per pixel (3, M), with the capture's orientation.

    Every value that decides a pixel is :func:`reproject`'s own expression on the same
    float64 inputs, evaluated on (3, M) coordinate rows and, after the frame test, only on
    the pixels in frame. The 3x3 products are the transposed BLAS products: each output
    is the same three-term dot product (equal bit for bit, which the equality test checks).
    """
    h, w = intr.shape
    cap, cap_valid, inv_z = tables
    depth = np.where(np.isfinite(t), t, np.float32(0.0))  # render_depth's float32 depth
    valid = depth > 0
    rays = _camera_rays_t(intr) if pix is None else _camera_rays_t(intr)[:, pix]
    p = rays * depth.astype(np.float64)  # backproject_depth, camera frame
    p = pose.R @ p  # world: p_cam @ R.T + t
    p += cand_t[:, None] if cand_t.ndim == 1 else cand_t  # (3,) or one per pixel (3, M)
    p -= pose.t[:, None]  # into the capture camera: (points - t_cap) @ R_cap
    p = pose.R.T @ p
    x, y, z = p[0], p[1], p[2]
    front = valid & (z > 1e-9)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        u = intr.fx * x
        u /= z
        u += intr.cx
        v = intr.fy * y
        v /= z
        v += intr.cy
    in_frame = front & (u >= -0.5)
    in_frame &= u < w - 0.5
    in_frame &= v >= -0.5
    in_frame &= v < h - 0.5
    idx = np.flatnonzero(in_frame)
    unseen = valid
    if idx.size:
        uc = np.clip(u[idx], 0.0, w - 1.0)
        vc = np.clip(v[idx], 0.0, h - 1.0)
        c0 = np.minimum(uc.astype(np.int64), max(w - 2, 0))  # uc >= 0: truncation is floor
        r0 = np.minimum(vc.astype(np.int64), max(h - 2, 0))
        xi, yi, zi = x[idx], y[idx], z[idx]
        d = xi * xi
        d += yi * yi
        d += zi * zi
        np.sqrt(d, out=d)  # np.linalg.norm's sqrt((x^2 + y^2) + z^2)
        tol = tol_m + tol_rel * d
        # seen by the first corner's nearest-of-four test: most points, and decided
        f00 = r0 * w
        f00 += c0
        diff = d - cap[f00]
        np.abs(diff, out=diff)
        ok = cap_valid[f00] & (diff <= tol)
        rest = np.flatnonzero(~ok)
        if rest.size:  # the full test on the others (the first corner again, for the bilinear)
            uc, vc, c0, r0, d, tol, zi = (a[rest] for a in (uc, vc, c0, r0, d, tol, zi))
            ok[rest] = _seen_in_frame(uc, vc, c0, r0, d, tol, zi, w, h, tables)
        unseen[idx[ok]] = False
    return unseen


def _seen_in_frame(uc: F64, vc: F64, c0: np.ndarray, r0: np.ndarray, d: F64, tol: F64, zi: F64,
                   w: int, h: int, tables: tuple[F64, Bool, F64]) -> Bool:
    """:func:`reproject`'s bilinear and nearest-of-four test of in-frame points."""
    cap, cap_valid, inv_z = tables
    c1, r1 = np.minimum(c0 + 1, w - 1), np.minimum(r0 + 1, h - 1)
    fu, fv = uc - c0, vc - r0
    gu, gv = 1 - fu, 1 - fv
    r0 = r0 * w
    r1 *= w
    ok = np.zeros(d.size, bool)
    all_valid = np.ones(d.size, bool)
    iz = np.zeros(d.size)
    for rr, cc, wt in ((r0, c0, gu * gv), (r0, c1, fu * gv), (r1, c0, gu * fv), (r1, c1, fu * fv)):
        flat = rr + cc
        cv = cap_valid[flat]
        all_valid &= cv
        wt *= inv_z[flat]
        iz += wt
        diff = d - cap[flat]
        np.abs(diff, out=diff)
        ok |= cv & (diff <= tol)  # nearest-of-four
    with np.errstate(divide="ignore", invalid="ignore"):
        pred = np.where(all_valid & (iz > 0), d / (iz * zi), np.inf)  # ray distance at (u, v)
    pred = d - pred
    np.abs(pred, out=pred)
    ok |= pred <= tol
    return ok


@dataclass(frozen=True)
class _CSR:
    """Items grouped by key: ``items[start[k]:start[k] + count[k]]`` belong to key ``k``."""

    start: np.ndarray
    count: np.ndarray
    items: np.ndarray

    @staticmethod
    def build(keys: np.ndarray, items: np.ndarray, n_keys: int) -> _CSR:
        order = np.argsort(keys, kind="stable")
        count = np.bincount(keys, minlength=n_keys)
        start = np.concatenate([[0], np.cumsum(count)[:-1]])
        return _CSR(start, count, items[order])

    def expand(self, keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(which, item): the items of every key in ``keys``, ``which`` indexing ``keys``."""
        cnt = self.count[keys]
        total = int(cnt.sum())
        which = np.repeat(np.arange(len(keys)), cnt)
        first = np.repeat(self.start[keys] - (np.cumsum(cnt) - cnt), cnt)
        return which, self.items[first + np.arange(total)]


def _grid_lines(n: int, stride: int) -> np.ndarray:
    return np.unique(np.r_[np.arange(0, n, stride), n - 1])


@dataclass(frozen=True)
class _Level:
    """Cells of the grid at one stride and their links to the next, finer, stride.

    ``corners``: (4, C) flat pixel index of every cell's corners; ``cell``: (N,) the cell
    of each pixel (the one starting at its row and column when it lies on a grid line, so
    a pixel's cells at successive levels are parent and child); ``new``: the finer
    grid's points in each closed cell that are not its corners; ``children``: the finer
    cells inside each cell.
    """

    corners: np.ndarray
    cell: np.ndarray
    new: _CSR
    children: _CSR


def _cells_of(x: np.ndarray, lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Both cells (equal when one) along one axis that contain coordinates ``x``."""
    a = np.clip(np.searchsorted(lines, x, side="right") - 1, 0, len(lines) - 2)
    b = np.clip(np.searchsorted(lines, x, side="left") - 1, 0, len(lines) - 2)
    return a, b


def _rect_csr(pix: np.ndarray, w: int, rows: np.ndarray, cols: np.ndarray) -> _CSR:
    """``pix`` grouped by every closed cell of the grid (rows x cols) that contains it."""
    r, c = np.divmod(pix, w)
    ra, rb = _cells_of(r, rows)
    ca, cb = _cells_of(c, cols)
    nc = len(cols) - 1
    keys = np.concatenate([a * nc + b for a, b in ((ra, ca), (ra, cb), (rb, ca), (rb, cb))])
    items = np.tile(pix, 4)
    span = np.int64(pix.max()) + 1 if pix.size else np.int64(1)
    pairs, first = np.unique(keys * span + items, return_index=True)  # (cell, pixel) once each
    return _CSR.build(pairs // span, items[first], (len(rows) - 1) * nc)


@lru_cache(maxsize=8)
def adaptive_levels(h: int, w: int, stride: int) -> tuple[np.ndarray, tuple[_Level, ...]]:
    """The first cast pixels and the levels of adaptive sampling from ``stride`` (a power
    of two) down to 1, for an (h, w) image with h, w >= 2."""
    levels = []
    s = stride
    pr_all, pc_all = np.divmod(np.arange(h * w), w)
    while s > 1:
        rows, cols = _grid_lines(h, s), _grid_lines(w, s)
        frows, fcols = _grid_lines(h, s // 2), _grid_lines(w, s // 2)
        nr, nc = len(rows) - 1, len(cols) - 1
        r0, c0 = np.meshgrid(rows[:-1], cols[:-1], indexing="ij")
        r1, c1 = np.meshgrid(rows[1:], cols[1:], indexing="ij")
        corners = np.stack([r0 * w + c0, r0 * w + c1, r1 * w + c0, r1 * w + c1]).reshape(4, -1)
        on = np.zeros((h, w), bool)
        on[np.ix_(frows, fcols)] = True
        on[np.ix_(rows, cols)] = False
        new = _rect_csr(np.flatnonzero(on), w, rows, cols)
        fr = (frows[:-1] + frows[1:]) / 2.0  # a finer cell's centre lies in one coarser cell
        fc = (fcols[:-1] + fcols[1:]) / 2.0
        pr, pc = _cells_of(fr, rows)[0], _cells_of(fc, cols)[0]
        parent = (pr[:, None] * nc + pc[None, :]).ravel()
        children = _CSR.build(parent, np.arange(parent.size), nr * nc)
        cell = _cells_of(pr_all, rows)[0] * nc + _cells_of(pc_all, cols)[0]
        levels.append(_Level(corners, cell, new, children))
        s //= 2
    first = (_grid_lines(h, stride)[:, None] * w + _grid_lines(w, stride)[None, :]).ravel()
    return first, tuple(levels)


def _adaptive_unseen(caster, planes: np.ndarray, origins: F64, dirs32: F32, h: int, w: int,  # noqa: ANN001
                     stride: int, exact_unseen, stats: dict | None) -> tuple[Bool, Bool]:  # noqa: ANN001
    """(G, N) bool unseen masks of the candidates at ``origins`` by adaptive sampling, and
    (G, N) bool: the pixels that were ray cast.

    ``exact_unseen(t, pix, origins)`` ((3, M) origins) is the exact test of pixels ``pix`` from their
    ray distances. Every ``stride``-th pixel is cast first; then, level by level, a cell
    whose four corners share seen state and plane (a miss is plane -1) takes their state
    for all its pixels, and any other cell has the next finer grid's points in it cast
    and is split in four, down to single pixels. A cell's rays lie in the cone of its
    corner rays, so they meet the corners' plane inside the corners' quadrilateral: only
    geometry that fits between two cast rays, and holes in a plane, can be missed. Every
    cast pixel's state is the exact test's.
    """
    n = h * w
    g = len(origins)
    o32 = np.asarray(origins, np.float32)
    o64 = np.asarray(origins, np.float64)
    state = np.zeros(g * n, bool)
    exact = np.zeros(g * n, bool)
    plane = np.full(g * n, -1, np.int32)
    rays_cast = 0

    planes_or_miss = np.append(planes, -1).astype(np.int32)  # prim -1 (a miss) reads the last: -1
    o64t = np.ascontiguousarray(o64.T)

    def cast(cand: np.ndarray, pix: np.ndarray) -> None:  # ``cand`` ascending
        nonlocal rays_cast
        per = np.bincount(cand, minlength=g)
        rays = np.empty((len(pix), 6), np.float32)
        rays[:, :3] = np.repeat(o32, per, axis=0)
        rays[:, 3:] = dirs32[pix]
        t, prim = caster.cast(rays)
        flat = cand * n + pix
        state[flat] = exact_unseen(t, pix, np.repeat(o64t, per, axis=1))
        exact[flat] = True
        plane[flat] = planes_or_miss[prim]
        rays_cast += len(pix)

    first, levels = adaptive_levels(h, w, stride)
    cast(np.repeat(np.arange(g), len(first)), np.tile(first, g))
    filled = np.full((g, n), -1, np.int8)  # the state of the uniform cell a pixel is in
    n_cells = levels[0].corners.shape[1]
    active = np.arange(g * n_cells)  # candidate * cells + cell
    slot = np.zeros(g * n, np.int32)  # scratch for dropping repeated pixels
    for li, lev in enumerate(levels):
        cand, cell = np.divmod(active, n_cells)
        base = cand * n
        c = lev.corners[:, cell] + base
        s0, p0 = state[c[0]], plane[c[0]]
        uniform = np.ones(len(active), bool)
        for k in (1, 2, 3):
            uniform &= (state[c[k]] == s0) & (plane[c[k]] == p0)
        vals = np.full(g * n_cells, -1, np.int8)
        vals[active[uniform]] = s0[uniform]
        v = vals.reshape(g, n_cells).take(lev.cell, axis=1)
        np.copyto(filled, v, where=v >= 0)
        bad = np.flatnonzero(~uniform)
        if not bad.size:
            break
        which, pix = lev.new.expand(cell[bad])
        flat = base[bad][which] + pix  # candidate-major: bad cells are, and expand keeps order
        flat = flat[~exact[flat]]
        slot[flat] = np.arange(len(flat), dtype=np.int32)  # the last copy of a pixel wins
        flat = flat[slot[flat] == np.arange(len(flat), dtype=np.int32)]
        cast(*np.divmod(flat, n))
        if li + 1 < len(levels):
            which, child = lev.children.expand(cell[bad])
            n_cells = levels[li + 1].corners.shape[1]
            active = cand[bad][which] * n_cells + child
    state = np.where(exact, state, filled.ravel() == 1)
    if stats is not None:
        stats["rays"] = stats.get("rays", 0) + rays_cast
        stats["pixels"] = stats.get("pixels", 0) + g * n
    return state.reshape(g, n), exact.reshape(g, n)


def _count_into(pix: np.ndarray, i: int, w: int, counts: np.ndarray, centroids: np.ndarray) -> None:
    """Count and centroid (x, y) of candidate ``i``'s unseen flat pixel indices."""
    if pix.size:
        rows, cols = np.divmod(pix, w)
        counts[i] = pix.size
        centroids[i] = np.array([cols.mean(), rows.mean()], np.float32)


def label_sample_geometric(renderer: Renderer, intr: Intrinsics, depth_m: F32, pose: F64 | Pose,
                           man: Manifest, stats: dict | None = None):  # noqa: ANN201 - SampleLabels
    """Labels of one capture from exact visibility; counting and weighting as the paint method.

    Identical to :func:`label_sample_geometric_reference` (tests/stages/test_visibility.py),
    with less work: the candidates share the capture's orientation, so their rays are one
    direction table and go to the backend in few casts (``cast_t_shared``, distances
    only, in chunks of :data:`MAX_RAYS_PER_CALL`), against only the triangles a candidate
    ray can reach (:data:`CULL_FACES`; as in the fast paint labeller, dropping triangles
    no ray can hit leaves every ray's closest hit, and its float32 distance, unchanged);
    the capture's side of the depth test is computed once per sample; the reprojection
    runs on coordinate rows, without the unused outputs, and the full corner test only
    on the points the first corner does not already show seen. Falls back to the
    reference for stored candidate images or a backend without ``cast_t_shared``.

    ``[labels] geometric_stride`` > 1 (the default is 4) casts far fewer rays by adaptive
    sampling (:func:`_adaptive_unseen`): every cast pixel still gets the exact test, but
    pixels inside a cell whose corners agree are filled, so labels are within a measured
    tolerance of stride 1's, not equal (tests/stages/test_visibility.py, BENCHMARKS.md).

    Parameters
    ----------
    depth_m : (H, W) float32 capture depth, metres along the pixel ray, 0 = no hit.
    pose : (4, 4) T_world_cam of the capture, or a :class:`Pose`.
    man : ``[labels]`` grid, step, clearance and non-exposing fraction; the tolerance is
        ``[audit].visibility_tolerance_m`` / ``_rel``.

    Returns
    -------
    :class:`~datafactory.stages.label.SampleLabels`; the painter's counts are 0.
    """
    from datafactory.stages.label import SampleLabels, goto_lookat

    cfg, aud = man.labels, man.audit
    cast = getattr(renderer, "cast_t_shared", None)
    if cast is None or cfg.store_candidate_rgb:
        return label_sample_geometric_reference(renderer, intr, depth_m, pose, man)
    pose = _as_pose(pose)
    h, w = intr.shape
    n = h * w
    pixels, valid, poses = plan_candidates(depth_m, intr, pose, man)
    k = len(pixels)
    counts = np.zeros(k, np.int32)
    centroids = np.full((k, 2), np.nan, np.float32)
    todo = np.flatnonzero(valid)
    if todo.size:
        # render_depth's directions: every candidate has the capture's rotation, bit for bit
        dirs = pixel_rays(intr).reshape(-1, 3) @ pose.R.T
        tables = _capture_tables(depth_m, intr)
        faces = None
        if CULL_FACES and hasattr(renderer, "scene"):
            from datafactory.stages.label_fast import reachable_faces

            faces = reachable_faces(renderer.scene.vertices, renderer.scene.faces, intr, pose,
                                    poses[todo, :3, 3])
            faces = None if faces.all() else faces
        tol_m, tol_rel = aud.visibility_tolerance_m, aud.visibility_tolerance_rel
        stride = cfg.geometric_stride
        if stride > 1 and h >= 2 and w >= 2 and hasattr(renderer, "caster"):
            def exact(t_j: F32, pix: np.ndarray, origin_rows: F64) -> Bool:
                return _unseen_at(t_j, pix, origin_rows, pose, intr, tables, tol_m, tol_rel)

            masks, _ = _adaptive_unseen(renderer.caster(faces), renderer.face_planes(), poses[todo, :3, 3],
                                     dirs.astype(np.float32), h, w, stride, exact, stats)
            for i, mask in zip(todo, masks, strict=True):
                _count_into(np.flatnonzero(mask), i, w, counts, centroids)
        else:
            per_call = max(1, MAX_RAYS_PER_CALL // n)
            for g0 in range(0, todo.size, per_call):
                group = todo[g0:g0 + per_call]
                origins = poses[group, :3, 3]
                t = cast(origins, dirs) if faces is None else cast(origins, dirs, faces)
                for j, i in enumerate(group):
                    pix = _unseen_pixels(t[j], origins[j], pose, intr, tables, tol_m, tol_rel)
                    _count_into(pix, i, w, counts, centroids)
            if stats is not None:
                stats["rays"] = stats.get("rays", 0) + todo.size * n
                stats["pixels"] = stats.get("pixels", 0) + todo.size * n
    goto, lookat, non_exp = goto_lookat(counts, centroids, pixels, depth_m, intr.shape,
                                        cfg.non_exposing_fraction)
    return SampleLabels(goto, lookat, non_exp, counts, centroids, valid, None, 0, 0, 0)
