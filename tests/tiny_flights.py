"""The tiny flights manifest the flight, dynamics and environment tests share."""

from __future__ import annotations

TINY = {
    "run": {"seed": 1},
    "scenes": {"count": 1, "procedural": {"rooms_x": 1, "rooms_y": 2}},
    "camera": {"width": 64, "height": 48},
    "labels": {"method": "geometric"},
}
"""One small procedural scene (two rooms), a 64 x 48 camera, the geometric teacher."""


def tiny(**flights: object) -> dict:
    """:data:`TINY` with these ``[flights]`` settings (2,000 paint probes unless given)."""
    return {**TINY, "flights": {"painted_samples": 2000, **flights}}
