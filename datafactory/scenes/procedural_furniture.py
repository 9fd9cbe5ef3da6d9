"""Furniture and clutter of a procedural room (:func:`furnish`): the basic kinds (boxes,
tables, shelves, columns, cylinders) and, with ``furniture_set = "home"``, chairs, sofas,
beds, lamps and plants, each a seeded composite of primitives, placed clear of the room's
doorways, its centre and one another."""

from __future__ import annotations

import math

import numpy as np
import trimesh

from datafactory.manifest import ProceduralConfig
from datafactory.scenes.procedural_builder import Builder
from datafactory.scenes.procedural_layout import Door, Rect, door_zone

DOOR_CLEAR_M = 1.0  # furniture-free depth in front of a doorway
CENTRE_CLEAR_M = 0.5  # furniture-free half-size square at each room centre (a free camera spot)
GAP_M = 0.05  # minimum gap between furniture and anything else


def _pose(x: float, y: float, yaw: float) -> np.ndarray:
    T = trimesh.transformations.rotation_matrix(yaw, (0, 0, 1))
    T[:2, 3] = (x, y)
    return T


def _footprint(x: float, y: float, hx: float, hy: float, yaw: float) -> Rect:
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    ex, ey = c * hx + s * hy, s * hx + c * hy
    return Rect(x - ex, y - ey, x + ex, y + ey)


FURNITURE_KINDS = ("box", "table", "shelf", "column", "cylinder")
_FURNITURE_P = (0.3, 0.2, 0.2, 0.1, 0.2)
HOME_ONLY = ("chair", "sofa", "bed", "lamp", "plant")
HOME_KINDS = FURNITURE_KINDS + HOME_ONLY
_HOME_P = (0.08, 0.16, 0.14, 0.04, 0.06, 0.16, 0.1, 0.08, 0.08, 0.1)
"""``furniture_set = "home"``: the basic kinds, fewer boxes and columns, and the home pieces."""


def _place(
    rng: np.random.Generator,
    free: Rect,
    blocked: list[Rect],
    hx: float,
    hy: float,
    against_wall: bool,
    any_yaw: bool,
    tries: int = 40,
) -> tuple[float, float, float, Rect] | None:
    """A collision-free (x, y, yaw, footprint) in ``free``, or None."""
    for _ in range(tries):
        if against_wall:
            side = int(
                rng.integers(4)
            )  # back (+y local) against wall: 0 bottom, 1 right, 2 top, 3 left
            yaw = (math.pi, -math.pi / 2, 0.0, math.pi / 2)[side]
            ex, ey = (hx, hy) if side in (0, 2) else (hy, hx)
            if free.x1 - free.x0 < 2 * ex or free.y1 - free.y0 < 2 * ey:
                return None
            along = float(rng.random())
            if side in (0, 2):
                x = free.x0 + ex + along * (free.x1 - free.x0 - 2 * ex)
                y = free.y0 + ey if side == 0 else free.y1 - ey
            else:
                y = free.y0 + ey + along * (free.y1 - free.y0 - 2 * ey)
                x = free.x1 - ex if side == 1 else free.x0 + ex
        else:
            yaw = (
                float(rng.uniform(0, 2 * math.pi))
                if any_yaw
                else float(rng.integers(4)) * math.pi / 2
            )
            x = float(rng.uniform(free.x0, free.x1))
            y = float(rng.uniform(free.y0, free.y1))
        fp = _footprint(x, y, hx, hy, yaw)
        if not fp.inside(free):
            continue
        g = fp.grow(GAP_M)
        if any(g.overlaps(o) for o in blocked):
            continue
        return x, y, yaw, fp
    return None


def _home_piece(
    b: Builder, kind: str, free: Rect, blocked: list[Rect], height: float
) -> tuple[Rect, tuple[Rect, float] | None] | None:
    """One chair, sofa, bed, lamp or plant (a seeded composite of boxes and cylinders)
    placed clear of ``blocked``: its footprint, and a (top, height) others may stand on."""
    rng = b.rng
    if kind == "chair":
        hx = hy = float(rng.uniform(0.2, 0.26))
        seat, back = float(rng.uniform(0.42, 0.48)), float(rng.uniform(0.35, 0.5))
        spot = _place(rng, free, blocked, hx, hy, False, any_yaw=True)
        if spot is None:
            return None
        x, y, yaw, fp = spot
        m = b.material(str(rng.choice(["wood", "furniture", "metal"])))
        T = _pose(x, y, yaw)
        leg = 0.035
        b.box(m, (-hx, -hy, seat - 0.04), (hx, hy, seat), T)
        b.box(m, (-hx, hy - 0.04, seat), (hx, hy, seat + back), T)
        for sx in (-1, 1):
            for sy in (-1, 1):
                lx, ly = sx * (hx - leg), sy * (hy - leg)
                b.box(m, (lx - leg, ly - leg, 0.0), (lx + leg, ly + leg, seat - 0.04), T)
        return fp, None
    if kind in ("sofa", "bed"):
        if kind == "sofa":
            hx, hy = float(rng.uniform(0.7, 1.1)), float(rng.uniform(0.4, 0.5))
            base, top = float(rng.uniform(0.38, 0.45)), float(rng.uniform(0.75, 0.9))
        else:
            hx, hy = float(rng.uniform(0.45, 0.9)), float(rng.uniform(0.95, 1.05))
            base, top = float(rng.uniform(0.45, 0.6)), float(rng.uniform(0.9, 1.1))
        spot = _place(rng, free, blocked, hx, hy, True, any_yaw=False)
        if spot is None:
            return None
        x, y, yaw, fp = spot
        frame, cushion = (
            b.material("wood" if kind == "bed" else "furniture"),
            b.material("furniture"),
        )
        T = _pose(x, y, yaw)
        b.box(frame, (-hx, -hy, 0.0), (hx, hy, base - 0.12), T)
        b.box(cushion, (-hx + 0.03, -hy + 0.03, base - 0.12), (hx - 0.03, hy - 0.15, base), T)
        b.box(frame, (-hx, hy - 0.15, 0.0), (hx, hy, top), T)  # back or headboard
        if kind == "sofa":
            for sx in (-1, 1):  # arms
                x0, x1 = (hx - 0.15, hx) if sx > 0 else (-hx, -hx + 0.15)
                b.box(frame, (x0, -hy, base - 0.12), (x1, hy - 0.15, base + 0.18), T)
        else:  # a pillow
            b.box(cushion, (-hx * 0.6, hy - 0.45, base), (hx * 0.6, hy - 0.17, base + 0.12), T)
        return fp, None
    if kind == "lamp":
        r = float(rng.uniform(0.14, 0.22))
        h = float(rng.uniform(1.3, min(1.8, height - 0.3)))
        spot = _place(rng, free, blocked, r, r, False, any_yaw=False)
        if spot is None:
            return None
        x, y, _, fp = spot
        metal, shade = b.material("metal"), b.material("furniture")
        T = _pose(x, y, 0.0)
        b.cylinder(metal, r * 0.8, 0.0, 0.03, T)
        b.cylinder(metal, 0.015, 0.03, h - 0.25, T)
        b.cylinder(shade, r, h - 0.3, h, T)
        return fp, None
    # plant: a pot, a stem and a few leafy blocks
    r = float(rng.uniform(0.12, 0.22))
    spot = _place(rng, free, blocked, r * 1.6, r * 1.6, False, any_yaw=False)
    if spot is None:
        return None
    x, y, _, fp = spot
    pot, leaves = b.material(str(rng.choice(["metal", "furniture"]))), b.material("plant")
    T = _pose(x, y, 0.0)
    ph = float(rng.uniform(0.25, 0.4))
    b.cylinder(pot, r, 0.0, ph, T)
    top = ph + float(rng.uniform(0.3, 0.9))
    b.cylinder(leaves, 0.02, ph, top, T)
    for _ in range(int(rng.integers(3, 6))):
        cx, cy = rng.uniform(-r, r, 2)
        z = float(rng.uniform(ph + 0.15, top))
        s = float(rng.uniform(0.08, 0.16))
        b.box(leaves, (cx - s, cy - s, z - s), (cx + s, cy + s, z + s), T)
    return fp, None


def _shelf_contents(
    b: Builder, T: np.ndarray, hx: float, hy: float, bottoms: list[float], tops: np.ndarray
) -> None:
    """Books and boxes standing on each shelf board (local frame of the shelf)."""
    rng = b.rng
    for z0, z1 in zip(bottoms, tops, strict=True):
        room = float(z1) - 0.02 - z0
        if room < 0.12:
            continue
        m = b.material(str(rng.choice(["furniture", "wood"])))
        x = -hx + 0.02
        while x < hx - 0.08:
            w = (
                float(rng.uniform(0.02, 0.06))
                if rng.random() < 0.7
                else float(rng.uniform(0.1, 0.2))
            )
            if x + w > hx - 0.02:
                break
            if rng.random() < 0.8:
                hgt = float(rng.uniform(0.5, 0.92)) * room
                d = float(rng.uniform(0.6, 0.95)) * (2 * hy - 0.04)
                b.box(m, (x, -hy + 0.02, z0), (x + w, -hy + 0.02 + d, z0 + hgt), T)
            x += w + float(rng.uniform(0.0, 0.03))


def furnish(
    b: Builder,
    room: Rect,
    cfg: ProceduralConfig,
    height: float,
    doors: list[Door],
    keep_out: tuple[Rect, ...] = (),
) -> list[str]:
    """Furniture and clutter in ``room``, clear of its doorways, its centre and ``keep_out``."""
    rng = b.rng
    t = cfg.wall_thickness_m / 2
    free = Rect(room.x0 + t + 0.02, room.y0 + t + 0.02, room.x1 - t - 0.02, room.y1 - t - 0.02)
    cx, cy = room.centre
    blocked = [
        Rect(cx - CENTRE_CLEAR_M, cy - CENTRE_CLEAR_M, cx + CENTRE_CLEAR_M, cy + CENTRE_CLEAR_M)
    ]
    blocked += [door_zone(d, DOOR_CLEAR_M + t) for d in doors]
    blocked += list(keep_out)
    placed: list[str] = []
    supports: list[tuple[Rect, float]] = []
    home = cfg.furniture_set == "home"

    n_furn = int(rng.integers(cfg.furniture_per_room[0], cfg.furniture_per_room[1] + 1))
    for _ in range(n_furn):
        if home:
            kind = HOME_KINDS[int(rng.choice(len(HOME_KINDS), p=_HOME_P))]
        else:
            kind = FURNITURE_KINDS[int(rng.choice(len(FURNITURE_KINDS), p=_FURNITURE_P))]
        if kind in HOME_ONLY:
            got = _home_piece(b, kind, free, blocked, height)
            if got is None:
                continue
            fp, support = got
            if support is not None:
                supports.append(support)
            blocked.append(fp)
            placed.append(kind)
            continue
        if kind == "box":
            hx, hy, h = rng.uniform(0.15, 0.6), rng.uniform(0.15, 0.5), rng.uniform(0.3, 1.8)
            wall = bool(rng.random() < 0.5)
            spot = _place(rng, free, blocked, hx, hy, wall, any_yaw=True)
            if spot is None:
                continue
            x, y, yaw, fp = spot
            m = b.material(str(rng.choice(["furniture", "wood", "metal"])))
            b.box(m, (-hx, -hy, 0.0), (hx, hy, h), _pose(x, y, yaw))
            if abs(math.sin(2 * yaw)) < 1e-9 and h < 1.3:
                supports.append((fp, h))
        elif kind == "table":
            hx, hy, h = rng.uniform(0.4, 0.9), rng.uniform(0.3, 0.5), rng.uniform(0.7, 0.78)
            spot = _place(rng, free, blocked, hx, hy, False, any_yaw=False)
            if spot is None:
                continue
            x, y, yaw, fp = spot
            m = b.material(str(rng.choice(["wood", "furniture", "metal"])))
            T = _pose(x, y, yaw)
            top, leg = 0.04, rng.uniform(0.04, 0.07)
            b.box(m, (-hx, -hy, h - top), (hx, hy, h), T)
            for sx in (-1, 1):
                for sy in (-1, 1):
                    lx, ly = sx * (hx - 0.05 - leg / 2), sy * (hy - 0.05 - leg / 2)
                    b.box(
                        m,
                        (lx - leg / 2, ly - leg / 2, 0.0),
                        (lx + leg / 2, ly + leg / 2, h - top),
                        T,
                    )
            supports.append((fp, h))
        elif kind == "shelf":
            hx, hy, h = (
                rng.uniform(0.3, 0.8),
                rng.uniform(0.12, 0.22),
                rng.uniform(1.2, min(2.2, height - 0.2)),
            )
            spot = _place(rng, free, blocked, hx, hy, True, any_yaw=False)
            if spot is None:
                continue
            x, y, yaw, fp = spot
            m = b.material(str(rng.choice(["wood", "furniture", "metal"])))
            T = _pose(x, y, yaw)
            side = 0.025
            for sx in (-1, 1):  # side panels
                b.box(
                    m,
                    (sx * hx - side if sx > 0 else -hx, -hy, 0.0),
                    (hx if sx > 0 else -hx + side, hy, h),
                    T,
                )
            b.box(m, (-hx + side, hy - 0.01, 0.0), (hx - side, hy, h), T)  # back panel
            b.box(m, (-hx + side, -hy, 0.0), (hx - side, hy - 0.01, 0.08), T)  # plinth
            n_boards = int(rng.integers(2, 6))
            boards = np.linspace(0.08, h, n_boards + 2)[1:]
            for zb in boards:
                b.box(m, (-hx + side, -hy, zb - 0.02), (hx - side, hy - 0.01, zb), T)
            if home:  # books and boxes on every board but the top
                _shelf_contents(b, T, hx - side, hy - 0.01, [0.08, *boards[:-1]], boards)
        elif kind == "column":
            round_ = bool(rng.random() < 0.5)
            r = rng.uniform(0.12, 0.3)
            spot = _place(rng, free, blocked, r, r, False, any_yaw=not round_)
            if spot is None:
                continue
            x, y, yaw, fp = spot
            m = b.material(str(rng.choice(["wall", "metal", "furniture"])))
            if round_:
                b.cylinder(m, r, 0.0, height, _pose(x, y, 0.0))
            else:
                b.box(m, (-r, -r, 0.0), (r, r, height), _pose(x, y, yaw))
        else:  # cylinder: barrels, bins, planters
            r, h = rng.uniform(0.15, 0.4), rng.uniform(0.3, 1.1)
            spot = _place(rng, free, blocked, r, r, False, any_yaw=False)
            if spot is None:
                continue
            x, y, yaw, fp = spot
            m = b.material(str(rng.choice(["metal", "furniture", "wood"])))
            b.cylinder(m, r, 0.0, h, _pose(x, y, 0.0))
        blocked.append(fp)
        placed.append(kind)

    n_clutter = int(rng.integers(cfg.clutter_per_room[0], cfg.clutter_per_room[1] + 1))
    on_top: dict[int, list[Rect]] = {}
    for _ in range(n_clutter):
        round_ = bool(rng.random() < 0.4)
        hx, hy, h = rng.uniform(0.05, 0.2), rng.uniform(0.05, 0.2), rng.uniform(0.08, 0.45)
        if round_:
            hy = hx
        if supports and rng.random() < 0.35:  # on a table or low box
            si = int(rng.integers(len(supports)))
            area, z0 = supports[si]
            spot = _place(
                rng,
                area.grow(-0.03),
                on_top.setdefault(si, []),
                hx,
                hy,
                False,
                any_yaw=not round_,
                tries=10,
            )
            target = on_top[si]
        else:
            z0 = 0.0
            spot = _place(rng, free, blocked, hx, hy, False, any_yaw=not round_)
            target = blocked
        if spot is None:
            continue
        x, y, yaw, fp = spot
        m = b.material(str(rng.choice(["furniture", "metal", "wood"])))
        if round_:
            b.cylinder(m, hx, z0, z0 + h, _pose(x, y, 0.0))
        else:
            b.box(m, (-hx, -hy, z0), (hx, hy, z0 + h), _pose(x, y, yaw))
        target.append(fp)
        placed.append("clutter")
    return placed
