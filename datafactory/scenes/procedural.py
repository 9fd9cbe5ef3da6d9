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
import trimesh

from datafactory.errors import SceneError
from datafactory.manifest import ProceduralConfig
from datafactory.scenes.materials import PHOTO_KINDS, photo_material, random_material
from datafactory.scenes.mesh import Materials, SceneMesh

CYLINDER_SECTIONS = 16
SLAB_M = 0.05  # floor / ceiling board thickness
DOOR_CLEAR_M = 1.0  # furniture-free depth in front of a doorway
CENTRE_CLEAR_M = 0.5  # furniture-free half-size square at each room centre (a free camera spot)
GAP_M = 0.05  # minimum gap between furniture and anything else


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


# -- layout ----------------------------------------------------------------------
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


# -- geometry helpers ---------------------------------------------------------------
class _Builder:
    """Collects trimesh parts per material, so a material is shared by many parts."""

    def __init__(
        self, rng: np.random.Generator, red_threshold: float, photo_probability: float = 0.0
    ) -> None:
        self.rng = rng
        self.red_threshold = red_threshold
        self.photo_probability = photo_probability
        self.materials: list[Materials] = []
        self.parts: list[list[trimesh.Trimesh]] = []
        self.kinds: list[str] = []

    def material(self, kind: str) -> int:
        mat = random_material(self.rng, kind, self.red_threshold)
        if self.photo_probability > 0 and kind in PHOTO_KINDS:
            # drawn only when photos are on, so the default draws what it always drew
            if self.rng.random() < self.photo_probability:
                mat = photo_material(self.rng, kind, mat)
        self.materials.append(mat)
        self.parts.append([])
        self.kinds.append(kind)
        return len(self.materials) - 1

    def mark(self) -> list[int]:
        """How many parts each material has now (for :meth:`shift_since`)."""
        return [len(p) for p in self.parts]

    def shift_since(self, mark: list[int], dz: float) -> None:
        """Move every part added since ``mark`` up by ``dz`` metres."""
        for i, parts in enumerate(self.parts):
            for part in parts[mark[i] if i < len(mark) else 0 :]:
                part.apply_translation((0.0, 0.0, dz))

    def box(
        self,
        mat: int,
        lo: tuple[float, float, float],
        hi: tuple[float, float, float],
        T: np.ndarray | None = None,
    ) -> None:
        lo_a, hi_a = np.asarray(lo, float), np.asarray(hi, float)
        if np.any(hi_a - lo_a <= 1e-6):
            return
        M = trimesh.transformations.translation_matrix((lo_a + hi_a) / 2)
        if T is not None:
            M = T @ M
        self.parts[mat].append(trimesh.creation.box(extents=hi_a - lo_a, transform=M))

    def cylinder(self, mat: int, radius: float, z0: float, z1: float, T: np.ndarray) -> None:
        M = T @ trimesh.transformations.translation_matrix((0, 0, (z0 + z1) / 2))
        self.parts[mat].append(
            trimesh.creation.cylinder(
                radius=radius, height=z1 - z0, sections=CYLINDER_SECTIONS, transform=M
            )
        )

    def scene(self, name: str) -> SceneMesh:
        out = []
        for mats, parts in zip(self.materials, self.parts, strict=True):
            if not parts:
                continue
            verts, faces, off = [], [], 0
            for p in parts:
                verts.append(np.asarray(p.vertices, np.float64))
                faces.append(np.asarray(p.faces, np.int64) + off)
                off += len(p.vertices)
            f = np.concatenate(faces).astype(np.int32)
            out.append(SceneMesh(np.concatenate(verts), f, np.zeros(len(f), np.int32), mats, name))
        return SceneMesh.merge(out, name=name, kind="procedural")


def _wall_line(
    b: _Builder,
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


def _door_zone(d: Door, depth: float) -> Rect:
    half = d.width_m / 2 + 0.2
    if d.axis == 0:
        return Rect(d.line_m - depth, d.centre_m - half, d.line_m + depth, d.centre_m + half)
    return Rect(d.centre_m - half, d.line_m - depth, d.centre_m + half, d.line_m + depth)


def _pose(x: float, y: float, yaw: float) -> np.ndarray:
    T = trimesh.transformations.rotation_matrix(yaw, (0, 0, 1))
    T[:2, 3] = (x, y)
    return T


def _footprint(x: float, y: float, hx: float, hy: float, yaw: float) -> Rect:
    c, s = abs(math.cos(yaw)), abs(math.sin(yaw))
    ex, ey = c * hx + s * hy, s * hx + c * hy
    return Rect(x - ex, y - ey, x + ex, y + ey)


# -- furniture -------------------------------------------------------------------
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
    b: _Builder, kind: str, free: Rect, blocked: list[Rect], height: float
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
    b: _Builder, T: np.ndarray, hx: float, hy: float, bottoms: list[float], tops: np.ndarray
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


def _furnish(
    b: _Builder,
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
    blocked += [_door_zone(d, DOOR_CLEAR_M + t) for d in doors]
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


# -- scene -----------------------------------------------------------------------
def _shell(b: _Builder, layout: Layout, cfg: ProceduralConfig, top: float) -> None:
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


def _slab(b: _Builder, mat: int, r: Rect, z0: float, z1: float, cut: Rect | None) -> None:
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
    b: _Builder,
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
    b = _Builder(rng, red_threshold, cfg.photo_texture_probability)
    H = layout.height_m
    door_h = min(cfg.door_height_m, H - 0.15)
    _shell(b, layout, cfg, H)
    _structure(b, layout, cfg, H, door_h)
    for k, r in enumerate(layout.rooms):
        _furnish(b, r, cfg, H, [d for d in layout.doors if k in d.regions])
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
        doors = [_door_zone(d, 0.6 + t) for d in layout.doors if int(k) in d.regions]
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


def _build_stair(b: _Builder, s: Stair, pitch_m: float) -> None:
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
    b = _Builder(rng, red_threshold, cfg.photo_texture_probability)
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
            _furnish(b, r, cfg, H, [d for d in layout.doors if k in d.regions], keep_out)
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
