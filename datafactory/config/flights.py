"""``[flights]``: the settings of the paper's test flights (``datafactory fly``).

Every constant of the paper's protocol ("Experimental settings", "Comparison") is a
setting here with the paper's value as its default. It lives below the manifest (which
holds every section's model) and imports nothing from datafactory above ``config``.

The section configures work done *with* a dataset's scenes, not the dataset itself, so
it is in the manifest's ``HASH_EXCLUDED_SECTIONS``: changing it never invalidates shards.
Each flight's file records its own key (see :func:`datafactory.flights.fly.flight_key`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator

from datafactory.config.registry import DYNAMICS, NAMED_ONLY_POLICIES, POLICIES

Mode = Literal["3d", "2d"]

if TYPE_CHECKING:
    DynamicsName = str
else:  # the registry's names, not restated
    DynamicsName = DYNAMICS.literal()

BUILTIN_POLICIES: tuple[str, ...] = tuple(p for p in POLICIES.names if p not in NAMED_ONLY_POLICIES)
"""The built-in policies (:data:`datafactory.config.registry.POLICIES`) flown by default:
all but :data:`~datafactory.config.registry.NAMED_ONLY_POLICIES`."""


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
    paper's test-time rule) *or* passes through the mesh (a wall of a room that encloses
    the start has no box that counts, yet a move through it is never flown); ``contact``,
    a move that touches the mesh (its training-time rule). Both are counted either way."""
    blocked: Literal["turn", "fallback"] = "turn"
    """What a pilot does when it is *blocked*: no move of the label grid is valid (the
    whole view is closer than ``[labels] step_m + [poses] clearance_m``). ``turn``: turn in
    place by ``blocked_turn_deg`` toward the deeper half of the view (what a drone should do
    rather than fly into a wall it can see); ``fallback``: the paper's plain fallback move
    toward the deepest pixel (which then usually collides). A flight that is still blocked
    after turning a full circle ends as ``blocked``. The teacher, ``forward`` and models
    with a blocked head say when they are blocked; ``random`` never does (it is blind)."""
    teacher_checks_moves: Annotated[bool, Strict()] = True
    """The teacher tests its move with the flight's collision rule (as ``nbv`` does) and
    takes its best safe candidate instead of a move that would end the flight
    (:class:`~datafactory.flights.policies.Teacher`); false: the plain labels."""
    model_goto: Literal["regressed", "best_candidate"] = "regressed"
    """Where a ``model:`` pilot flies. ``regressed``: the pixel net's Goto (the paper's;
    trained toward the labels' weighted mean of the candidates, so between two good moves
    it learns their mean, which may be the obstacle between them). ``best_candidate``:
    the candidate move its candidate head finds most likely to expose most (a model
    trained with ``[train] candidate_weight`` > 0), the Lookat still the regressed one."""
    model_checks_moves: Annotated[bool, Strict()] = False
    """True: a ``model:`` pilot tests its Goto on the depth it reads itself (its depth
    net's prediction from the RGB; the depth camera's for ``model-gt-depth:``) with the
    labeller's rule, as ``forward`` tests its centre pixel, and flies to its deepest
    pixel where the move fails (blocked where that fails too)
    (:class:`~datafactory.flights.policies.ModelPilot`). Off by default: on the RGB
    model of BENCHMARKS.md it changed nothing measurable (3D surface seen 14.3% with it,
    14.8% without; on the cosine-trained one 16.1% against 15.2%: 6 of its 8 crashes on
    seed 5 were into a surface 0.5-0.9 m along its Goto ray that its predicted depth put
    beyond step + clearance).
    False: the network's pixels as they come."""
    model_check_margin_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.0
    """With ``model_checks_moves``: how much more depth than ``step_m + [poses]
    clearance_m`` the model's check asks of its own (predicted) depth, for both its Goto
    and its deepest-pixel fallback (blocked where neither has it). A depth net from RGB
    errs most near obstacles: BENCHMARKS.md, "The RGB explorer, decayed", found its
    crashes into surfaces 0.5-0.9 m away that it put beyond 1.3 m."""
    model_check_radius_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.0
    """With ``model_checks_moves``: > 0 also sweeps a body of this radius along the
    model's move, which must keep clear of every surface point of the depth it reads
    (not only the one at its Goto pixel): a table top just above the ray, a door frame
    beside it. 0: the labeller's one-pixel rule alone."""
    model_safety: Literal["none", "depth-camera", "collider"] = "none"
    """A safety layer between a ``model:`` pilot and the drone: it vetoes a move after the
    model's own check; the model then flies to its deepest pixel where that passes both,
    and is blocked where it does not. The model still reads the RGB alone: the layer says
    where not to go, the model where to go (the paper's related work keeps the two apart).
    ``depth-camera``: the drone's depth camera, as ``forward-depth`` tests its moves (the
    labeller's rule at the pixel, the body's sweep through every point the image shows:
    a sensor a real drone carries; it cannot see a box's inside). ``collider``: the
    flight's one collision rule (:func:`~datafactory.flights.dynamics.flight_collider`:
    the swept body against the mesh and the objects' boxes, what the teacher, ``nbv`` and
    ``forward`` test their moves with: the simulator's knowledge of the scene). ``none``:
    no layer."""
    blocked_turn_deg: Annotated[float, Strict(), Field(gt=0, le=180.0)] = 90.0
    """The turn in place of ``blocked = "turn"``, toward the deeper half of the view. 90
    degrees (a quarter turn toward the freer side) explored more than 180 (back where the
    flight came from) on the smoke flights: BENCHMARKS.md, "Flights: the blocked case"."""
    start_height_m: tuple[
        Annotated[float, Strict(), Field(ge=0, le=100.0)],
        Annotated[float, Strict(), Field(ge=0, le=100.0)],
    ] = (0.5, 1.8)
    """Flights start at this height above the floor below them (the scene's floor levels:
    the heights that hold at least a tenth of its upward-facing area). The default lets a
    level (2D) flight pass the procedural scenes' 2.1 m door lintels with the 0.3 m
    clearance; both modes start from the same positions. ``[0, 100]`` keeps every free
    start."""
    coverage_steps: Annotated[
        list[Annotated[int, Strict(), Field(ge=1, le=100_000)]], Field(max_length=32)
    ] = [10, 25, 50, 100, 250, 500]
    """Steps at which the surface seen so far is reported (``surface_seen_pct_at``); a
    flight that ended earlier keeps its last value, so short flights cannot game it. Steps
    beyond ``max_steps`` are left out."""
    collision_margin_m: Annotated[float, Strict(), Field(ge=0, le=10.0)] = 0.0
    """Bounding boxes grow by this much on every side (the paper's drone is a point)."""
    nbv_yaw_deg: Annotated[float, Strict(), Field(gt=0, le=180.0)] = 25.0
    nbv_turn_deg: Annotated[float, Strict(), Field(gt=0, le=180.0)] = 180.0
    """The baseline's rotations in place: yaw by +-``nbv_yaw_deg`` and by ``nbv_turn_deg``."""
    painted_samples: Annotated[int, Strict(), Field(ge=0, le=10_000_000)] = 20000
    """Points on the scene surface (area-weighted) whose paint the pixel-based exposure
    metric tracks; 0 turns the metric off."""
    dynamics: DynamicsName = "kinematic"
    """How a command is flown: a key of :data:`datafactory.config.registry.DYNAMICS` (the
    choices are its names; :mod:`datafactory.flights.dynamics`). ``kinematic``: the
    camera jumps to the commanded pose and a move is tested as a segment (the paper's
    tables). ``pybullet``: a sphere body of ``drone_radius_m`` with a small quadrotor's mass
    and thrust limit is flown there by a PID controller at 240 Hz in a pybullet world of the
    scene mesh; the camera rides on the body (it shows the tilt of acceleration), and a
    pybullet contact with the mesh ends the flight as ``contact``. Starts then keep
    ``drone_radius_m`` from every surface (``[poses] body_radius_m``)."""
    drone_radius_m: Annotated[float, Strict(), Field(gt=0, le=5.0)] = 0.1
    """Radius of the drone's body under ``dynamics = "pybullet"`` (a Crazyflie's collision
    cylinder is 0.06 m; 0.1 m leaves room for a prop guard). Every pilot's move check and
    the flight's collision rule sweep a sphere of this radius plus the controller's
    tracking bound along each move (:func:`datafactory.flights.dynamics.sweep_radius_m`)."""
    max_speed_mps: Annotated[float, Strict(), Field(gt=0, le=50.0)] = 2.0
    max_accel_mps2: Annotated[float, Strict(), Field(gt=0, le=50.0)] = 3.0
    """Under ``dynamics = "pybullet"`` each command is flown as a minimum-jerk reference
    trajectory along the straight segment to the commanded pose (AirSim's
    ``moveToPositionAsync(..., velocity)`` in spirit), timed so that its peak speed and
    peak acceleration stay within these; the controller tracks it
    (:class:`datafactory.flights.dynamics.Quadrotor`)."""

    @model_validator(mode="after")
    def _unique(self) -> FlightsSection:
        named: tuple[tuple[str, list[str]], ...] = (
            ("policies", list(self.policies)),
            ("modes", [str(m) for m in self.modes]),
            ("coverage_steps", [str(k) for k in self.coverage_steps]),
        )
        for key, items in named:
            dup = sorted({x for x in items if items.count(x) > 1})
            if dup:
                raise ValueError(f"{key} lists {', '.join(dup)} more than once")
        lo, hi = self.start_height_m
        if lo > hi:
            raise ValueError(
                f"start_height_m = [{lo}, {hi}]: the minimum must not exceed the maximum"
            )
        return self

    @property
    def coverage_at(self) -> list[int]:
        """``coverage_steps`` up to ``max_steps``, ascending."""
        return sorted(k for k in self.coverage_steps if k <= self.max_steps)
