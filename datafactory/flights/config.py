"""``[flights]``: the settings of the paper's test flights (``datafactory fly``).

Every constant of the paper's protocol ("Experimental settings", "Comparison") is a
setting here with the paper's value as its default. This module imports nothing from
datafactory: :mod:`datafactory.manifest` imports it, so anything else would be a cycle.

The section configures work done *with* a dataset's scenes, not the dataset itself, so
it is in the manifest's ``HASH_EXCLUDED_SECTIONS``: changing it never invalidates shards.
Each flight's file records its own key (see :func:`datafactory.flights.fly.flight_key`).
"""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator

Mode = Literal["3d", "2d"]

BUILTIN_POLICIES: tuple[str, ...] = ("teacher", "nbv", "random", "forward")


class FlightsSection(BaseModel):
    """``[flights]``; lengths in metres, angles in degrees."""

    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    count: Annotated[int, Strict(), Field(ge=1, le=1_000_000)] = 1000
    """Flights per mode and policy (the paper: 1000 test runs). ``--flights`` overrides it."""
    policies: Annotated[
        list[Annotated[str, Strict(), Field(min_length=1, max_length=1000)]],
        Field(min_length=1, max_length=64),
    ] = list(BUILTIN_POLICIES)
    """Names of :data:`datafactory.flights.policies.POLICIES`, or ``model:PATH`` /
    ``model-gt-depth:PATH`` (a trained checkpoint). ``--policy`` (repeated) overrides it."""
    modes: Annotated[list[Mode], Field(min_length=1, max_length=2)] = ["3d", "2d"]
    """``3d``: move anywhere in the field of view (yaw turns only, the start pose's pitch
    and roll kept); ``2d``: a level camera that moves horizontally (the 1 x k grid)."""
    max_steps: Annotated[int, Strict(), Field(ge=1, le=100_000)] = 500
    step_m: Annotated[float, Strict(), Field(gt=0, le=100.0)] = 1.0
    """Distance flown along the Goto pixel's ray per step (the paper: 1.0 AirSim unit)."""
    stall_voxels: Annotated[int, Strict(), Field(ge=0, le=1_000_000_000)] = 30
    stall_steps: Annotated[int, Strict(), Field(ge=1, le=100_000)] = 20
    """A flight ends when fewer than ``stall_voxels`` new voxels are seen for
    ``stall_steps`` consecutive steps."""
    voxel_m: Annotated[float, Strict(), Field(ge=0.01, le=10.0)] = 0.2
    """Voxel edge of the exposure map. The paper gives none; 0.2 m is the octomap
    resolution of its baseline, Learn-to-Score."""
    ray_stride: Annotated[int, Strict(), Field(ge=1, le=64)] = 1
    """Every ``ray_stride``-th pixel row and column of a capture updates the voxel map
    (1 = every pixel)."""
    collision: Literal["bbox", "contact"] = "bbox"
    """What ends a flight: ``bbox``, a move that crosses an object's bounding box (the
    paper's test-time rule); ``contact``, a move that touches the mesh (its training-time
    rule). Both are counted either way."""
    collision_margin_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.0
    """Bounding boxes grow by this much on every side (the paper's drone is a point)."""
    nbv_yaw_deg: Annotated[float, Strict(), Field(gt=0, le=180.0)] = 25.0
    nbv_turn_deg: Annotated[float, Strict(), Field(gt=0, le=180.0)] = 180.0
    """The baseline's rotations in place: yaw by +-``nbv_yaw_deg`` and by ``nbv_turn_deg``."""
    painted_samples: Annotated[int, Strict(), Field(ge=0, le=10_000_000)] = 20000
    """Points on the scene surface (area-weighted) whose paint the pixel-based exposure
    metric tracks; 0 turns the metric off."""

    @model_validator(mode="after")
    def _unique(self) -> FlightsSection:
        named: tuple[tuple[str, list[str]], ...] = (
            ("policies", list(self.policies)),
            ("modes", [str(m) for m in self.modes]),
        )
        for key, items in named:
            dup = sorted({x for x in items if items.count(x) > 1})
            if dup:
                raise ValueError(f"{key} lists {', '.join(dup)} more than once")
        return self
