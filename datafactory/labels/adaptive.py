"""Adaptive sampling of the exact visibility test (``[labels] geometric_stride`` > 1).

Every ``stride``-th pixel of a candidate view is ray cast and tested exactly; a cell whose
four cast corners hit the same plane with the same seen state takes their state, any
other cell is split in four, down to single pixels (:func:`adaptive_unseen`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from datafactory.render.base import RayCaster
from datafactory.types import F32, F64, Bool

ExactTest = Callable[[F32, np.ndarray, F64], Bool]
"""``exact(t, pix, origins)``: the exact unseen test of flat pixels ``pix`` from their float32
ray distances ``t``, for candidates at (3, M) ``origins``."""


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


def adaptive_unseen(
    caster: RayCaster,
    planes: np.ndarray,
    origins: F64,
    dirs32: F32,
    h: int,
    w: int,
    stride: int,
    exact_unseen: ExactTest,
    stats: dict | None,
) -> tuple[Bool, Bool]:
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
