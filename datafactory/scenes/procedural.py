"""Procedural indoor floor plans: a grid of rooms, corridors, doorways and furniture.

Layout first (:func:`generate_layout`: rectangles and doors, no triangles), then
geometry (:func:`build_scene`). Every wall is built as two half-thickness
slabs, one owned by each side, so each room shows its own wall material; an
outer shell, a base slab and a roof slab close the building.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np

from datafactory.errors import SceneError
from datafactory.manifest import ProceduralConfig
from datafactory.scenes.mesh import SceneMesh
from datafactory.scenes.procedural_builder import CYLINDER_SECTIONS, Builder
from datafactory.scenes.procedural_furniture import (
    CENTRE_CLEAR_M,
    DOOR_CLEAR_M,
    FURNITURE_KINDS,
    GAP_M,
    HOME_KINDS,
    HOME_ONLY,
    furnish,
)
from datafactory.scenes.procedural_layout import Door, Layout, Rect, door_zone, generate_layout

__all__ = [
    "CENTRE_CLEAR_M",
    "CYLINDER_SECTIONS",
    "DOOR_CLEAR_M",
    "FURNITURE_KINDS",
    "GAP_M",
    "HOME_KINDS",
    "HOME_ONLY",
    "MIN_GOING_M",
    "OPEN",
    "SLAB_M",
    "STEP_GOING_M",
    "STEP_RISE_M",
    "Door",
    "Layout",
    "ProceduralConfig",
    "Rect",
    "Stair",
    "build_scene",
    "build_storeys",
    "generate_layout",
    "generate_scene",
]

SLAB_M = 0.05  # floor / ceiling board thickness


def _wall_line(
    b: Builder,
    mat: int,
    axis: int,
    line: float,
    lo: float,
    hi: float,
    inward: float,
    thick: float,
    height: float,
    doors: tuple[Door, ...],
    door_h: float,
) -> None:
    """Half-wall slab on one side of a boundary line, with doorway gaps and lintels."""
    gaps = sorted(
        (d.centre_m - d.width_m / 2, d.centre_m + d.width_m / 2)
        for d in doors
        if d.axis == axis and abs(d.line_m - line) < 1e-6 and lo < d.centre_m < hi
    )
    w0, w1 = sorted((line, line + inward * thick))
    pieces, s = [], lo
    for g0, g1 in gaps:
        pieces.append((s, g0))
        s = g1
    pieces.append((s, hi))

    def put(a: float, c: float, z0: float, z1: float) -> None:
        if axis == 0:
            b.box(mat, (w0, a, z0), (w1, c, z1))
        else:
            b.box(mat, (a, w0, z0), (c, w1, z1))

    for a, c in pieces:
        put(a, c, 0.0, height)
    for g0, g1 in gaps:
        put(g0, g1, door_h, height)


def _shell(b: Builder, layout: Layout, cfg: ProceduralConfig, top: float) -> None:
    """The outer walls, a base slab under every floor seam and a roof slab over ``top``."""
    X, Y = layout.size_m
    shell = b.material("wall")
    T = cfg.wall_thickness_m
    b.box(shell, (-T, -T, -3 * SLAB_M), (X + T, Y + T, -SLAB_M))  # base slab under every floor seam
    b.box(shell, (-T, -T, top + SLAB_M), (X + T, Y + T, top + 3 * SLAB_M))  # roof slab
    for corner_lo, corner_hi in (
        ((-T, -T, -SLAB_M), (0.0, Y + T, top + SLAB_M)),
        ((X, -T, -SLAB_M), (X + T, Y + T, top + SLAB_M)),
        ((0.0, -T, -SLAB_M), (X, 0.0, top + SLAB_M)),
        ((0.0, Y, -SLAB_M), (X, Y + T, top + SLAB_M)),
    ):
        b.box(shell, corner_lo, corner_hi)


OPEN = Rect(0.0, 0.0, 0.0, 0.0)
"""A floor or ceiling cut of :data:`OPEN`: no slab at all (a double-height room)."""


def _slab(b: Builder, mat: int, r: Rect, z0: float, z1: float, cut: Rect | None) -> None:
    """A slab over ``r`` from ``z0`` to ``z1``, less the rectangle ``cut`` (inside ``r``)."""
    if cut is None:
        b.box(mat, (r.x0, r.y0, z0), (r.x1, r.y1, z1))
        return
    if cut is OPEN:
        return
    b.box(mat, (r.x0, r.y0, z0), (cut.x0, r.y1, z1))
    b.box(mat, (cut.x1, r.y0, z0), (r.x1, r.y1, z1))
    b.box(mat, (cut.x0, r.y0, z0), (cut.x1, cut.y0, z1))
    b.box(mat, (cut.x0, cut.y1, z0), (cut.x1, r.y1, z1))


def _structure(
    b: Builder,
    layout: Layout,
    cfg: ProceduralConfig,
    H: float,
    door_h: float,
    floor_cut: dict[int, Rect] | None = None,
    ceil_cut: dict[int, Rect] | None = None,
) -> None:
    """One storey's rooms and corridors: floors, ceilings and walls (``floor_cut`` and
    ``ceil_cut``: per room, a hole in its slab or :data:`OPEN`)."""
    floor_cut, ceil_cut = floor_cut or {}, ceil_cut or {}
    t = cfg.wall_thickness_m / 2
    X, Y = layout.size_m
    for k, r in enumerate(layout.rooms):
        wall, floor, ceil = b.material("wall"), b.material("floor"), b.material("ceiling")
        _slab(b, floor, r, -SLAB_M, 0.0, floor_cut.get(k))
        _slab(b, ceil, r, H, H + SLAB_M, ceil_cut.get(k))
        _wall_line(b, wall, 0, r.x0, r.y0, r.y1, +1, t, H, layout.doors, door_h)
        _wall_line(b, wall, 0, r.x1, r.y0, r.y1, -1, t, H, layout.doors, door_h)
        _wall_line(b, wall, 1, r.y0, r.x0, r.x1, +1, t, H, layout.doors, door_h)
        _wall_line(b, wall, 1, r.y1, r.x0, r.x1, -1, t, H, layout.doors, door_h)

    rows = sorted({(r.y0, r.y1) for r in layout.rooms})
    cols = sorted({(r.x0, r.x1) for r in layout.rooms})
    vert = [c for c, a in zip(layout.corridors, layout.corridor_axis, strict=True) if a == 0]
    for c, axis in zip(layout.corridors, layout.corridor_axis, strict=True):
        wall, floor, ceil = b.material("wall"), b.material("floor"), b.material("ceiling")
        if axis == 0:
            pieces = [c]
            spans, lines = rows, ((0, c.x0, +1), (0, c.x1, -1))
            ends: tuple[tuple[int, float, int, float, float], ...] = (
                (1, 0.0, +1, c.x0, c.x1),
                (1, Y, -1, c.x0, c.x1),
            )
        else:
            # floor pieces between vertical corridors (which own the crossing squares)
            xs = sorted([0.0, X] + [v for vc in vert for v in (vc.x0, vc.x1)])
            pieces = [
                Rect(xs[k], c.y0, xs[k + 1], c.y1)
                for k in range(0, len(xs), 2)
                if xs[k + 1] > xs[k]
            ]
            spans, lines = cols, ((1, c.y0, +1), (1, c.y1, -1))
            ends = tuple(
                e
                for e in ((0, 0.0, +1, c.y0, c.y1), (0, X, -1, c.y0, c.y1))
                if any(abs(p.x0 - e[1]) < 1e-9 or abs(p.x1 - e[1]) < 1e-9 for p in pieces)
            )
        for p in pieces:
            b.box(floor, (p.x0, p.y0, -SLAB_M), (p.x1, p.y1, 0.0))
            b.box(ceil, (p.x0, p.y0, H), (p.x1, p.y1, H + SLAB_M))
        for ax, line, inward in lines:
            for (
                lo,
                hi,
            ) in spans:  # one slab per room it faces; overlap the ends to fill crossing corners
                _wall_line(b, wall, ax, line, lo - t, hi + t, inward, t, H, layout.doors, door_h)
        for ax, line, inward, lo, hi in ends:
            _wall_line(b, wall, ax, line, lo, hi, inward, t, H, layout.doors, door_h)


def build_scene(
    layout: Layout,
    cfg: ProceduralConfig,
    rng: np.random.Generator,
    name: str = "scene",
    red_threshold: float = 65.0,
) -> SceneMesh:
    """Triangles and materials for ``layout`` (one storey); furniture and colours drawn
    from ``rng``."""
    b = Builder(rng, red_threshold, cfg.photo_texture_probability)
    H = layout.height_m
    door_h = min(cfg.door_height_m, H - 0.15)
    _shell(b, layout, cfg, H)
    _structure(b, layout, cfg, H, door_h)
    for k, r in enumerate(layout.rooms):
        furnish(b, r, cfg, H, [d for d in layout.doors if k in d.regions])
    return b.scene(name)


# -- storeys and stairs ------------------------------------------------------------
STEP_RISE_M = 0.19
"""Largest riser of a stair step; the going (tread) is :data:`STEP_GOING_M` or less to fit."""
STEP_GOING_M = 0.26
MIN_GOING_M = 0.16


@dataclass(frozen=True)
class Stair:
    """A U-shaped stair in a room: flight 1 rises along ``axis`` from the corner in band 1,
    a landing at the far end spans both bands, flight 2 comes back in band 2 and arrives
    at the next floor by the corner. ``hole`` is the opening in the slab above (band 2 and
    its half of the landing); ``footprint`` is everything the stair stands on."""

    room: int
    axis: int  # 0: flights run along x, 1: along y
    corner: tuple[float, float]  # the (x, y) the stair starts from
    sign: tuple[int, int]  # direction of the run (along axis) and of band 2 (across it)
    steps: int  # per flight
    going_m: float
    width_m: float  # per flight
    footprint: Rect
    hole: Rect


def _world_rect(
    corner: tuple[float, float],
    axis: int,
    sign: tuple[int, int],
    a: tuple[float, float],
    c: tuple[float, float],
) -> Rect:
    """The world rectangle of local ranges ``a`` (along the run) and ``c`` (across it)."""
    xs = sorted(corner[axis] + sign[0] * v for v in a)
    ys = sorted(corner[1 - axis] + sign[1] * v for v in c)
    if axis == 0:
        return Rect(xs[0], ys[0], xs[1], ys[1])
    return Rect(ys[0], xs[0], ys[1], xs[1])


def _plan_stair(
    rng: np.random.Generator,
    layout: Layout,
    cfg: ProceduralConfig,
    pitch_m: float,
    below: Stair | None = None,
) -> Stair:
    """Where one storey's stair goes: the first room (in a random order), corner and
    direction where it fits and keeps clear of the room's doorways; failing that, the
    first place it fits at all. Never over ``below``'s opening (it would stand on air)."""
    t = cfg.wall_thickness_m / 2 + 0.02
    w = cfg.stair_width_m
    steps = int(math.ceil(pitch_m / 2 / STEP_RISE_M))
    fallback: Stair | None = None
    for k in rng.permutation(len(layout.rooms)):
        r = layout.rooms[int(k)]
        inner = Rect(r.x0 + t, r.y0 + t, r.x1 - t, r.y1 - t)
        doors = [door_zone(d, 0.6 + t) for d in layout.doors if int(k) in d.regions]
        for axis in rng.permutation(2):
            along = (inner.x1 - inner.x0, inner.y1 - inner.y0)[int(axis)]
            across = (inner.y1 - inner.y0, inner.x1 - inner.x0)[int(axis)]
            going = min(STEP_GOING_M, (along - w - 0.05) / steps)
            if going < MIN_GOING_M or across < 2 * w + 0.05:
                continue
            for corner_i in rng.permutation(4):
                cx = inner.x0 if corner_i & 1 == 0 else inner.x1
                cy = inner.y0 if corner_i & 2 == 0 else inner.y1
                corner = (cx, cy)
                sx = 1 if corner_i & 1 == 0 else -1
                sy = 1 if corner_i & 2 == 0 else -1
                sign = (sx, sy) if axis == 0 else (sy, sx)
                run = steps * going
                foot = _world_rect(corner, int(axis), sign, (0.0, run + w), (0.0, 2 * w))
                hole = _world_rect(corner, int(axis), sign, (0.0, run + w), (w, 2 * w))
                stair = Stair(int(k), int(axis), corner, sign, steps, going, w, foot, hole)
                if (
                    below is not None
                    and below.room == int(k)
                    and foot.overlaps(below.hole.grow(GAP_M))
                ):
                    continue
                if not any(foot.overlaps(d) for d in doors):
                    return stair
                fallback = fallback or stair
    if fallback is None:  # the manifest checks room_size_m against the stair; a config made
        # in code may still ask for one that fits nowhere
        raise SceneError(
            f"no room of this floor plan holds a stair of stair_width_m = {cfg.stair_width_m} "
            f"for storeys {pitch_m:.2f} m apart; use bigger rooms or a narrower stair"
        )
    return fallback


def _build_stair(b: Builder, s: Stair, pitch_m: float) -> None:
    """Solid steps (each a box from the floor) of both flights and the landing."""
    mat = b.material(str(b.rng.choice(["wood", "floor", "metal"])))
    rise = pitch_m / (2 * s.steps)
    w, g, n = s.width_m, s.going_m, s.steps
    run = n * g

    def put(a: tuple[float, float], c: tuple[float, float], z1: float) -> None:
        r = _world_rect(s.corner, s.axis, s.sign, a, c)
        b.box(mat, (r.x0, r.y0, 0.0), (r.x1, r.y1, z1))

    for i in range(n):  # flight 1, up and away from the corner
        put((i * g, (i + 1) * g), (0.0, w), (i + 1) * rise)
    put((run, run + w), (0.0, 2 * w), n * rise)  # landing
    for j in range(n - 1):  # flight 2, back towards the corner; its last step is the floor above
        put((run - (j + 1) * g, run - j * g), (w, 2 * w), (n + j + 1) * rise)


def build_storeys(
    layout: Layout,
    cfg: ProceduralConfig,
    rng: np.random.Generator,
    storeys: int,
    name: str = "scene",
    red_threshold: float = 65.0,
) -> SceneMesh:
    """``storeys`` copies of ``layout`` stacked floor on floor (each with its own materials
    and furniture), a stair from each storey to the next under an opening in the slab
    above, and double-height rooms (``atrium_probability``) with an empty room over them."""
    b = Builder(rng, red_threshold, cfg.photo_texture_probability)
    H = layout.height_m
    door_h = min(cfg.door_height_m, H - 0.15)
    pitch = H + 2 * SLAB_M  # floor to floor
    _shell(b, layout, cfg, (storeys - 1) * pitch + H)
    stairs: list[Stair] = []
    for _ in range(storeys - 1):
        stairs.append(_plan_stair(rng, layout, cfg, pitch, stairs[-1] if stairs else None))
    atria = [
        {
            k
            for k in range(len(layout.rooms))
            if k != stairs[s].room
            and (s + 1 >= len(stairs) or k != stairs[s + 1].room)
            and rng.random() < cfg.atrium_probability
        }
        for s in range(storeys - 1)
    ]
    for s in range(storeys):
        mark = b.mark()
        below = stairs[s - 1] if s > 0 else None
        above = stairs[s] if s < storeys - 1 else None
        floor_cut: dict[int, Rect] = {k: OPEN for k in (atria[s - 1] if s > 0 else ())}
        ceil_cut: dict[int, Rect] = {k: OPEN for k in (atria[s] if above else ())}
        if below is not None:
            floor_cut[below.room] = below.hole
        if above is not None:
            ceil_cut[above.room] = above.hole
        _structure(b, layout, cfg, H, door_h, floor_cut, ceil_cut)
        for k, r in enumerate(layout.rooms):
            if floor_cut.get(k) is OPEN:
                continue  # the upper half of a double-height room
            keep_out = tuple(
                st.footprint.grow(GAP_M) for st in (below, above) if st is not None and st.room == k
            )
            furnish(b, r, cfg, H, [d for d in layout.doors if k in d.regions], keep_out)
        if above is not None:
            _build_stair(b, above, pitch)
        b.shift_since(mark, s * pitch)
    scene = b.scene(name)
    info = {
        "storeys": storeys,
        "storey_pitch_m": pitch,
        "stairs": [
            {
                "storey": s,
                "room": st.room,
                "footprint": [st.footprint.x0, st.footprint.y0, st.footprint.x1, st.footprint.y1],
                "opening": [st.hole.x0, st.hole.y0, st.hole.x1, st.hole.y1],
                "steps": 2 * st.steps,
                "rise_m": pitch / (2 * st.steps),
                "going_m": st.going_m,
            }
            for s, st in enumerate(stairs)
        ],
        "double_height_rooms": [sorted(a) for a in atria],
    }
    return replace(scene, info=info)


def generate_scene(
    cfg: ProceduralConfig,
    rng: np.random.Generator,
    name: str = "scene",
    red_threshold: float = 65.0,
) -> SceneMesh:
    """A closed multi-room indoor scene: metres, z up, the ground floor at z = 0; one storey
    or, with ``cfg.storeys``, several joined by stairs (:func:`build_storeys`).

    Same ``rng`` state, same arrays. The first draws are :func:`generate_layout`'s,
    so ``generate_layout(cfg, copy_of_rng)`` recovers the floor plan of a scene.
    """
    layout = generate_layout(cfg, rng)
    if cfg.storeys[1] > 1:  # drawn only then: one storey draws what it always drew
        n = int(rng.integers(cfg.storeys[0], cfg.storeys[1] + 1))
        if n > 1:
            return build_storeys(layout, cfg, rng, n, name, red_threshold)
    return build_scene(layout, cfg, rng, name, red_threshold)
