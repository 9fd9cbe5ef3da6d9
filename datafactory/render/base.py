"""The renderer protocol and the plain data it returns."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from datafactory.camera import Intrinsics, Pose
from datafactory.types import F32, F64, I64, U8, Bool

PAINT_RGB = (255, 0, 0)
"""The paint colour: pure red, drawn unlit and flat."""


@dataclass(frozen=True)
class Hits:
    """Ray-cast results.

    t_m : (N,) float32, metres along the (unit) ray, inf on a miss
    prim : (N,) int64, triangle index, -1 on a miss
    normal : (N, 3) float32, unit face normal of the hit triangle (as wound)
    """

    t_m: F32
    prim: I64
    normal: F32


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


class PaintOverlay(Protocol):
    """Painted geometry, added to a scene and drawn flat in :data:`PAINT_RGB`."""

    def cast_t(self, origins: F64, dirs: F64) -> F32:
        """(N,) float32 distance to the nearest painted triangle, inf on a miss."""
        ...


class Renderer(Protocol):
    """What stages need from a backend."""

    def cast(self, origins: F64, dirs: F64) -> Hits: ...

    def distance(self, points: F64) -> F64:
        """(N,) float64 unsigned distance to the nearest scene surface, metres."""
        ...

    def render(self, intr: Intrinsics, pose: Pose, overlay: PaintOverlay | None = None) -> Frame: ...

    def make_overlay(self, vertices: F64, faces: F64) -> PaintOverlay: ...
