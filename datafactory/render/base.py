"""The renderer contract: the plain data a backend returns, the one paint-compositing rule,
and the protocols that list every method a stage, labeller or audit calls on a backend.

A backend implements :class:`Renderer` in full (mypy checks it); callers never probe a
backend with ``hasattr``/``getattr``. The plain definition of the one batched query,
which each backend's fast version is tested against, is
:func:`datafactory.testing.reference.unpainted_hits_reference`.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Protocol

import numpy as np

from datafactory.camera import Intrinsics, Pose, pixel_rays
from datafactory.types import F32, F64, I64, U8, Bool

if TYPE_CHECKING:
    from datafactory.scenes.mesh import SceneMesh

PAINT_RGB = (255, 0, 0)
"""The paint colour: pure red, drawn unlit and flat."""


@dataclass(frozen=True)
class Hits:
    """Ray-cast results.

    t_m : (N,) float32, metres along the (unit) ray, inf on a miss
    prim : (N,) int64, triangle index, -1 on a miss
    normal : (N, 3) float32, unit face normal of the hit triangle (as wound)
    bary : (N, 2) float32, barycentric weights (b1, b2) of the triangle's vertices 1 and 2
        at the hit (vertex 0 weighs 1 - b1 - b2); 0 on a miss
    cos_in : (N,) float32, |cos| of the angle between the ray (as cast, float32) and
        ``normal``; 0 on a miss

    ``bary`` and ``cos_in`` are what texturing needs (the UV and vertex colour at the hit,
    and the pixel footprint on the surface); they are computed from the same float32 ray by
    every query, so :meth:`Renderer.shade` of a hit never depends on which query made it.
    """

    t_m: F32
    prim: I64
    normal: F32
    bary: F32
    cos_in: F32

    @staticmethod
    def concat(parts: list[Hits]) -> Hits:
        """The hits of ``parts``, one after another (no hits for an empty list)."""
        if not parts:
            z = np.zeros(0, np.float32)
            return Hits(
                z,
                np.zeros(0, np.int64),
                np.zeros((0, 3), np.float32),
                np.zeros((0, 2), np.float32),
                z,
            )
        return Hits(
            np.concatenate([h.t_m for h in parts]),
            np.concatenate([h.prim for h in parts]),
            np.concatenate([h.normal for h in parts]),
            np.concatenate([h.bary for h in parts]),
            np.concatenate([h.cos_in for h in parts]),
        )

    def take(self, idx: np.ndarray) -> Hits:
        """The hits at ``idx`` (an index array or mask)."""
        return Hits(
            self.t_m[idx], self.prim[idx], self.normal[idx], self.bary[idx], self.cos_in[idx]
        )


@dataclass(frozen=True)
class Frame:
    """One rendered view.

    rgb : (H, W, 3) uint8 sRGB
    depth_m : (H, W) float32, metres along the pixel ray, 0 = no hit
    painted : (H, W) bool, where paint was drawn (None when no overlay)
    """

    rgb: U8
    depth_m: F32
    painted: Bool | None = None


@dataclass(frozen=True, eq=False)
class Views:
    """G pinhole views that share one camera and one orientation (a capture's candidates).

    intr : the camera; R : (3, 3) float64 rotation T_world_cam[:3, :3] of every view;
    origins : (G, 3) float64 world camera centres.
    """

    intr: Intrinsics
    R: F64  # noqa: N815 - the standard name
    origins: F64

    def __len__(self) -> int:
        return len(self.origins)

    @cached_property
    def dirs(self) -> F64:
        """(H*W, 3) float64 world ray directions, row-major: exactly
        :meth:`Renderer.render`'s, bit for bit."""
        return pixel_rays(self.intr).reshape(-1, 3) @ self.R.T

    def take(self, rows: slice) -> Views:
        """The views ``rows`` of these (sharing their ray directions once computed: the
        same camera and rotation, so the same table, and ~0.1 ms a 224x224 table)."""
        part = Views(self.intr, self.R, self.origins[rows])
        if "dirs" in self.__dict__:  # where cached_property keeps it
            part.__dict__["dirs"] = self.__dict__["dirs"]
        return part


def paint_wins(t_m: F32, t_paint_m: F32, tol_m: float, tol_rel: float) -> Bool:
    """Where a view shows paint: the painted hit is no farther than the scene hit plus
    ``tol_m + tol_rel * t`` (float32, as written), so paint never z-fights with the
    surface it was lifted from; where the scene is missed any painted hit wins.

    t_m, t_paint_m : (...) float32 closest scene and paint hit distances, inf = miss.
    """
    finite = np.isfinite(t_m)
    limit = np.where(finite, t_m + tol_m + tol_rel * t_m, np.inf)
    return np.isfinite(t_paint_m) & (t_paint_m <= limit)


class PaintOverlay(Protocol):
    """Painted geometry, added to a scene and drawn flat in :data:`PAINT_RGB`."""

    @property
    def n_faces(self) -> int: ...

    def cast_t(self, origins: F64, dirs: F64) -> F32:
        """(N,) float32 distance to the nearest painted triangle, inf on a miss."""
        ...


class RayCaster(Protocol):
    """Closest hits of (M, 6) float32 rays (origin, direction) in one prebuilt BVH."""

    def cast_t(self, rays: F32) -> F32:
        """(M,) float32 distance, inf = miss."""
        ...

    def cast(self, rays: F32) -> tuple[F32, I64]:
        """(M,) float32 distance (inf = miss) and (M,) int64 scene triangle (-1 = miss)."""
        ...


class Renderer(Protocol):
    """Everything the stages, labellers and audits call on a backend.

    ``paint_tol_m``, ``paint_tol_rel``: the compositing tolerances of :func:`paint_wins`.
    """

    @property
    def scene(self) -> SceneMesh: ...

    @property
    def paint_tol_m(self) -> float: ...

    @property
    def paint_tol_rel(self) -> float: ...

    @property
    def culls_overlay(self) -> bool:
        """Whether a paint overlay should hold only the triangles some candidate ray can
        reach (:func:`~datafactory.labels.frustum.reachable_faces`): true where an overlay
        costs per triangle up front (a BVH), false where each view rejects the rest for
        less than the cull costs (a z-buffer). Either way the labels are the same."""
        ...

    @property
    def nbytes(self) -> int:
        """Bytes this renderer holds (its scene, acceleration structure and tables), as
        estimated for a per-process cache bounded by memory: ``bytes_for(scene)``."""
        ...

    @staticmethod
    def bytes_for(scene: SceneMesh) -> int:
        """:attr:`nbytes` of a renderer of ``scene``, before it is built."""
        ...

    def cast(self, origins: F64, dirs: F64) -> Hits:
        """Closest hits of rays ``origins`` (broadcast) x ``dirs`` (..., 3), flattened."""
        ...

    def distance(self, points: F64) -> F64:
        """(N,) float64 unsigned distance to the nearest scene surface, metres."""
        ...

    def render(self, intr: Intrinsics, pose: Pose, overlay: PaintOverlay | None = None) -> Frame:
        """A shaded view, paint composited by :func:`paint_wins` when ``overlay`` is given."""
        ...

    def render_depth(self, intr: Intrinsics, pose: Pose) -> F32:
        """(H, W) float32 metres along the pixel ray, 0 = no hit: :meth:`render`'s depth."""
        ...

    def shade(self, points: F64, hits: Hits) -> F32:
        """(N, 3) float32 sRGB in [0, 1] of hit points, as :meth:`render` shades them: a
        pure function of ``points`` and ``hits``, row by row (a hit shades the same in any
        batch), so a labeller may shade a subset of a view's rays."""
        ...

    def make_overlay(self, vertices: F64, faces: np.ndarray) -> PaintOverlay: ...

    def unpainted_hits(self, overlay: PaintOverlay, views: Views) -> tuple[I64, Hits]:
        """The pixel rays of ``views`` (G views of N pixels) that hit the scene (t > 0)
        where paint does not win, as :meth:`render` composites them: (M,) int64 flat ray
        index ``g * N + j`` (ascending) and their hits. Reference:
        :func:`datafactory.testing.reference.unpainted_hits_reference`."""
        ...

    def face_planes(self) -> I64:
        """(F,) int64 plane label of every triangle: equal for coplanar triangles."""
        ...

    def caster(self, faces: Bool | None = None) -> RayCaster:
        """Closest-hit casts against every triangle, or those where ``faces`` is true."""
        ...

    def cast_t_shared(self, views: Views, faces: Bool | None = None) -> F32:
        """(G, N) float32 closest-hit distance (inf = miss) of the pixel rays of ``views``
        (against the triangles where ``faces`` is true, when given): the same t as
        :meth:`render_depth` of each view."""
        ...
