"""Procedural floor plans, no triangles yet: rooms, corridors and doorways
(:func:`generate_layout`), drawn first from a scene's generator
(:mod:`datafactory.scenes.procedural` builds the geometry on them)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from datafactory.errors import SceneError
from datafactory.manifest import ProceduralConfig


@dataclass(frozen=True)
class Rect:
    """Axis-aligned rectangle in the floor plane, metres."""

    x0: float
    y0: float
    x1: float
    y1: float

    @property
    def centre(self) -> tuple[float, float]:
        return ((self.x0 + self.x1) / 2, (self.y0 + self.y1) / 2)

    def overlaps(self, o: Rect) -> bool:
        return self.x0 < o.x1 and o.x0 < self.x1 and self.y0 < o.y1 and o.y0 < self.y1

    def grow(self, d: float) -> Rect:
        return Rect(self.x0 - d, self.y0 - d, self.x1 + d, self.y1 + d)

    def inside(self, o: Rect) -> bool:
        e = 1e-9
        return (
            o.x0 - e <= self.x0
            and o.y0 - e <= self.y0
            and self.x1 <= o.x1 + e
            and self.y1 <= o.y1 + e
        )


@dataclass(frozen=True)
class Door:
    """A doorway in the wall line ``axis`` (0: wall at x = line_m, door spans y; 1: swapped)."""

    axis: int
    line_m: float
    centre_m: float
    width_m: float
    regions: tuple[int, int]


@dataclass(frozen=True)
class Layout:
    """A floor plan. Regions 0..R-1 are rooms, then corridors; boundary lines run through wall middles.

    rooms : room rectangles; corridors : corridor strips (vertical ones run the
    full building depth, horizontal ones the full width, and they overlap where
    they cross); doors : every doorway; open_edges : corridor pairs that cross.
    """

    rooms: tuple[Rect, ...]
    room_cells: tuple[tuple[int, int], ...]
    corridors: tuple[Rect, ...]
    corridor_axis: tuple[int, ...]  # 0: runs along y (vertical strip), 1: along x
    doors: tuple[Door, ...]
    open_edges: tuple[tuple[int, int], ...]
    height_m: float
    size_m: tuple[float, float]


def _intervals(
    sizes: list[float], gaps: list[bool], corridor_m: float
) -> tuple[list[tuple[float, float]], list[tuple[float, float]]]:
    """Room extents along one axis, and the corridor extents between them."""
    rooms, corridors, x = [], [], 0.0
    for i, s in enumerate(sizes):
        rooms.append((x, x + s))
        x += s
        if i < len(gaps) and gaps[i]:
            corridors.append((x, x + corridor_m))
            x += corridor_m
    return rooms, corridors


def generate_layout(cfg: ProceduralConfig, rng: np.random.Generator) -> Layout:
    """Draw a floor plan: room sizes, corridors, a spanning tree of doors plus extras."""
    nx, ny = cfg.rooms_x, cfg.rooms_y
    col_w = [float(w) for w in rng.uniform(*cfg.room_size_m, size=nx)]
    row_d = [float(d) for d in rng.uniform(*cfg.room_size_m, size=ny)]
    gap_x = [bool(g) for g in rng.random(nx - 1) < cfg.corridor_probability]
    gap_y = [bool(g) for g in rng.random(ny - 1) < cfg.corridor_probability]
    height = float(rng.uniform(*cfg.height_m))
    xs, cx = _intervals(col_w, gap_x, cfg.corridor_width_m)
    ys, cy = _intervals(row_d, gap_y, cfg.corridor_width_m)
    size = (xs[-1][1], ys[-1][1])

    rooms, cells = [], []
    for j in range(ny):
        for i in range(nx):
            rooms.append(Rect(xs[i][0], ys[j][0], xs[i][1], ys[j][1]))
            cells.append((i, j))
    room_id = {c: k for k, c in enumerate(cells)}
    corridors: list[Rect] = [Rect(a, 0.0, b, size[1]) for a, b in cx] + [
        Rect(0.0, a, size[0], b) for a, b in cy
    ]
    corridor_axis = [0] * len(cx) + [1] * len(cy)
    n_rooms = len(rooms)
    vcorr = {}  # column gap index -> region id
    k = n_rooms
    for gi, g in enumerate(gap_x):
        if g:
            vcorr[gi] = k
            k += 1
    hcorr = {}
    for gj, g in enumerate(gap_y):
        if g:
            hcorr[gj] = k
            k += 1
    open_edges = [(a, b) for a in vcorr.values() for b in hcorr.values()]

    # candidate doors: (region a, region b, axis, line, span lo, span hi)
    cands: list[tuple[int, int, int, float, float, float]] = []
    for j in range(ny):
        for i in range(nx - 1):
            a, b = room_id[(i, j)], room_id[(i + 1, j)]
            lo, hi = ys[j]
            if i in vcorr:
                cands.append((a, vcorr[i], 0, xs[i][1], lo, hi))
                cands.append((b, vcorr[i], 0, xs[i + 1][0], lo, hi))
            else:
                cands.append((a, b, 0, xs[i][1], lo, hi))
    for i in range(nx):
        for j in range(ny - 1):
            a, b = room_id[(i, j)], room_id[(i, j + 1)]
            lo, hi = xs[i]
            if j in hcorr:
                cands.append((a, hcorr[j], 1, ys[j][1], lo, hi))
                cands.append((b, hcorr[j], 1, ys[j + 1][0], lo, hi))
            else:
                cands.append((a, b, 1, ys[j][1], lo, hi))

    # random spanning tree (Kruskal over a random order), corridor crossings already joined
    parent = list(range(k))

    def find(q: int) -> int:
        while parent[q] != q:
            parent[q] = parent[parent[q]]
            q = parent[q]
        return q

    for a, b in open_edges:
        parent[find(a)] = find(b)
    order = rng.permutation(len(cands))
    chosen = np.zeros(len(cands), bool)
    for e in order:
        a, b = find(cands[e][0]), find(cands[e][1])
        if a != b:
            parent[a] = b
            chosen[e] = True
    extra = rng.random(len(cands))
    for e, (a, b, *_rest) in enumerate(cands):
        p_extra = (
            0.6 if max(a, b) >= n_rooms else 0.25
        )  # corridors have doors into most rooms they touch
        chosen[e] |= extra[e] < p_extra
    if len({find(q) for q in range(k)}) != 1:
        raise SceneError("internal: floor plan is not connected")  # pragma: no cover

    margin = cfg.door_width_m / 2 + cfg.wall_thickness_m + 0.3
    doors = []
    centres = rng.random(len(cands))
    for e in np.flatnonzero(chosen):
        a, b, axis, line, lo, hi = cands[e]
        c = lo + margin + float(centres[e]) * (hi - lo - 2 * margin)
        doors.append(Door(axis, line, c, cfg.door_width_m, (a, b)))
    return Layout(
        tuple(rooms),
        tuple(cells),
        tuple(corridors),
        tuple(corridor_axis),
        tuple(doors),
        tuple(open_edges),
        height,
        size,
    )


def door_zone(d: Door, depth: float) -> Rect:
    """The floor in front of doorway ``d`` on both sides, ``depth`` metres deep and 0.2 m
    wider than the door each way (kept clear of furniture and stairs)."""
    half = d.width_m / 2 + 0.2
    if d.axis == 0:
        return Rect(d.line_m - depth, d.centre_m - half, d.line_m + depth, d.centre_m + half)
    return Rect(d.centre_m - half, d.line_m - depth, d.centre_m + half, d.line_m + depth)
