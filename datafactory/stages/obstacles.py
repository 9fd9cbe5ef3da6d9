"""Obstacles: what a move may not cross, shared by the labels and the flights.

At test time a flight ends when a move *crosses an object's bounding box* (the paper,
"Experimental settings"), stricter than touching the mesh (the rule the paper's dataset
was made with). A scene here is one triangle soup, so an *object* is a connected
component of its mesh (triangles sharing vertices): in a procedural scene every box,
slab and cylinder it was built from. A box that contains the start position is an
enclosure (the room of an imported single-mesh scene), not an obstacle, and is left out.
Touching the mesh is tested by a ray cast along the move. The labels use the same test
with ``[labels] move_rule = "bbox"`` (:func:`datafactory.labels.base.plan`), the flights
for every move (:mod:`datafactory.flights.motion`).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from datafactory.render.base import Renderer
from datafactory.scenes.mesh import SceneMesh
from datafactory.types import F64, Bool

T = TypeVar("T")

_CACHE: OrderedDict[tuple, tuple[SceneMesh, object]] = OrderedDict()
CACHE_SIZE = 16


def per_scene(scene: SceneMesh, what: tuple, make: Callable[[], T]) -> T:
    """``make()`` once per (scene object, ``what``) in this process (a small LRU)."""
    key = (id(scene), *what)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is scene:
        _CACHE.move_to_end(key)
        value: T = hit[1]  # type: ignore[assignment]  # stored by this function as T
        return value
    value = make()
    _CACHE[key] = (scene, value)
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return value


def object_boxes(vertices: F64, faces: np.ndarray) -> F64:
    """(B, 2, 3) float64 axis-aligned bounding boxes (min, max corners, metres) of the
    connected components of a mesh: triangles that share a vertex index belong together.

    Vertices are not welded by position: a procedural scene keeps each box, slab and
    cylinder it was built from as its own vertices, so walls that touch stay separate
    objects (welded, a room's walls would be one box the size of the room). An imported
    mesh is welded by its loader.
    """
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    n = len(v)
    rows = np.concatenate([f[:, 0], f[:, 1]])
    cols = np.concatenate([f[:, 1], f[:, 2]])
    graph = coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(n, n))
    k, label = connected_components(graph, directed=False)
    used = np.zeros(n, bool)
    used[f.ravel()] = True
    lo = np.full((k, 3), np.inf)
    hi = np.full((k, 3), -np.inf)
    np.minimum.at(lo, label[used], v[used])
    np.maximum.at(hi, label[used], v[used])
    keep = np.isfinite(lo).all(axis=1)
    return np.stack([lo[keep], hi[keep]], axis=1)


def boxes_containing(boxes: F64, point: F64) -> Bool:
    """(B,) bool: the boxes (B, 2, 3) that contain ``point`` (3,) (closed)."""
    p = np.asarray(point, np.float64)
    return np.all((boxes[:, 0] <= p) & (p <= boxes[:, 1]), axis=1)


def segment_crosses_boxes(p0: F64, p1: F64, boxes: F64) -> Bool:
    """(B,) bool: the segment p0 -> p1 meets the closed box (slab test)."""
    p0 = np.asarray(p0, np.float64)
    d = np.asarray(p1, np.float64) - p0
    lo, hi = boxes[:, 0] - p0, boxes[:, 1] - p0  # (B, 3), relative to p0
    with np.errstate(divide="ignore", invalid="ignore"):
        ta, tb = lo / d, hi / d
    moving = d != 0
    t_near = np.where(moving, np.minimum(ta, tb), np.where((lo <= 0) & (hi >= 0), -np.inf, np.inf))
    t_far = np.where(moving, np.maximum(ta, tb), np.where((lo <= 0) & (hi >= 0), np.inf, -np.inf))
    enter, leave = t_near.max(axis=1), t_far.min(axis=1)
    return (enter <= leave) & (leave >= 0.0) & (enter <= 1.0)


def scene_boxes(scene: SceneMesh) -> F64:
    """(B, 2, 3) float64 bounding boxes of the scene's objects (:func:`object_boxes`),
    once per scene and process."""
    return per_scene(scene, ("boxes",), lambda: object_boxes(scene.vertices, scene.faces))


SWEEP_STEP_M = 0.01
"""Spacing of the points at which :meth:`Collider.check` measures a swept body's clearance.
The distance to a mesh changes by at most the distance moved (it is 1-Lipschitz), so a
point that keeps ``radius + SWEEP_STEP_M / 2`` clears every point within half a step of
it: the test is exact up to half a centimetre, and never lets a touching path through."""


def grown_boxes(boxes: F64, by_m: float) -> F64:
    """(B, 2, 3) ``boxes`` grown by ``by_m`` on every side (a sphere of that radius meets a
    box only if its centre lies in the box grown by it: conservative at edges and corners)."""
    out = np.array(boxes, np.float64, copy=True)
    out[:, 0] -= by_m
    out[:, 1] += by_m
    return out


@dataclass(frozen=True)
class Collider:
    """The collision rule of one flight: what every pilot's move check and the flight
    itself ask of a move. One place decides it.

    boxes : (B, 2, 3) float64 obstacle boxes (enclosures of the start left out, margin
    added); rule : ``"bbox"`` or ``"contact"`` (which one ends a flight); radius_m : the
    swept body's radius (the drone's body plus its controller's tracking bound,
    :func:`datafactory.flights.dynamics.sweep_radius_m`; 0 for the paper's point camera).

    A move from ``p0`` to ``p1`` is the sphere of ``radius_m`` swept along the segment, the
    path the drone's reference trajectory follows. It *touches the mesh* when the sweep
    comes within ``radius_m`` of a surface (radius 0: the segment's ray cast meets the mesh
    within its length) and *crosses a box* when the segment meets a box grown by
    ``radius_m`` (:func:`grown_boxes`).
    """

    renderer: Renderer
    boxes: F64
    rule: str
    radius_m: float = 0.0

    @staticmethod
    def for_start(
        renderer: Renderer,
        boxes: F64,
        start: F64,
        rule: str,
        margin_m: float,
        radius_m: float = 0.0,
    ) -> Collider:
        keep = boxes[~boxes_containing(boxes, start)].copy()
        keep[:, 0] -= margin_m
        keep[:, 1] += margin_m
        return Collider(renderer, keep, rule, float(radius_m))

    def check(self, p0: F64, p1: F64) -> tuple[bool, bool]:
        """(the move crosses an obstacle's bounding box, the move touches the mesh)."""
        bbox, contact = self.check_many(p0, np.asarray(p1, np.float64)[None])
        return bool(bbox[0]), bool(contact[0])

    def check_many(self, p0: F64, ends: F64) -> tuple[Bool, Bool]:
        """:meth:`check` of the moves ``p0`` (3,) -> ``ends[k]`` (K, 3), batched: (K,) bool
        box crossings, (K,) bool contacts. Each move's answer is the one it gets alone."""
        p0 = np.asarray(p0, np.float64)
        ends = np.asarray(ends, np.float64).reshape(-1, 3)
        k = len(ends)
        boxes = grown_boxes(self.boxes, self.radius_m) if self.radius_m > 0 else self.boxes
        bbox = np.zeros(k, bool)
        if len(boxes):
            bbox = np.array([bool(segment_crosses_boxes(p0, e, boxes).any()) for e in ends], bool)
        d = ends - p0
        # per move, as a move alone computes it (a batched norm may round differently)
        length = np.array([float(np.linalg.norm(x)) for x in d], np.float64)
        contact = np.zeros(k, bool)
        moving = np.flatnonzero(length > 0)
        if not len(moving):
            return bbox, contact
        if self.radius_m <= 0:
            dirs = np.stack([d[i] / length[i] for i in moving])
            hits = self.renderer.cast(p0[None], dirs)
            contact[moving] = [bool(t <= length[i]) for t, i in zip(hits.t_m, moving, strict=True)]
            return bbox, contact
        return bbox, self._sweep_contacts(p0, ends, length)

    def _sweep_contacts(self, p0: F64, ends: F64, length: F64) -> Bool:
        """(K,) bool: the sphere of ``radius_m`` swept from ``p0`` to each end comes within
        ``radius_m`` of the mesh. Measured at points ``SWEEP_STEP_M`` apart along each move
        (the last at its end; the body's own position, ``p0``, is not asked: the body is
        there), each of which must keep ``radius_m + SWEEP_STEP_M / 2`` from every surface."""
        n = np.maximum(np.ceil(length / SWEEP_STEP_M).astype(np.int64), 1)
        owner = np.repeat(np.arange(len(ends)), n)
        start = np.concatenate([[0], np.cumsum(n)[:-1]])
        frac = (np.arange(int(n.sum())) - np.repeat(start, n) + 1) / np.repeat(n, n)
        pts = p0[None] + frac[:, None] * (ends - p0)[owner]
        close = self.renderer.distance(pts) < self.radius_m + SWEEP_STEP_M / 2
        touch = np.zeros(len(ends), bool)
        np.logical_or.at(touch, owner, close)
        touch[length <= 0] = False
        return touch

    def end_reason(self, bbox: bool, contact: bool) -> str | None:
        """Why the move ends the flight (``"bbox"`` or ``"contact"``), or None. A move
        through the mesh ends it under either rule: under ``bbox`` a wall of an enclosing
        room has no box that counts, and flying through it is never allowed."""
        if bbox and self.rule == "bbox":
            return "bbox"
        return "contact" if contact else None

    def ends_flight(self, bbox: bool, contact: bool) -> bool:
        return self.end_reason(bbox, contact) is not None


def moves_cross_boxes(renderer: Renderer, start: F64, ends: F64) -> Bool:
    """(K,) bool: the move ``start`` (3,) -> ``ends[k]`` (K, 3) crosses the bounding box of
    an object of ``renderer``'s scene, the boxes that hold ``start`` left out (the test
    flights' rule at margin 0; :class:`Collider`)."""
    boxes = scene_boxes(renderer.scene)
    keep = boxes[~boxes_containing(boxes, start)]
    ends = np.asarray(ends, np.float64).reshape(-1, 3)
    if not len(keep):
        return np.zeros(len(ends), bool)
    return np.array([bool(segment_crosses_boxes(start, e, keep).any()) for e in ends], bool)
