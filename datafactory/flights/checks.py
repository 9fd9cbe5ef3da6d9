"""A pilot's move checks on a depth image: the labeller's validity rule and the body's sweep
(:class:`DepthCheck`), the paper's deepest-pixel fallback (:func:`deepest`), and a model
pilot's safety layers (:class:`Veto`; :class:`CameraVeto` reads the depth camera, and the
flight's collision rule, :class:`~datafactory.flights.policies.MoveCheck`, is the other).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Protocol

import numpy as np

from datafactory.camera import Intrinsics, Pose
from datafactory.flights.motion import Command, move_direction, sweep_clear
from datafactory.labels.weighting import fallback_pixel
from datafactory.stages.candidates import candidate_valid
from datafactory.types import F32

if TYPE_CHECKING:
    from datafactory.flights.policies import Observation


@dataclass(frozen=True)
class DepthCheck:
    """A move tested on a depth image, the labeller's validity rule: the depth at its
    pixel is at least ``step_m`` plus ``clearance_m``. ``level``: the 2D mode, whose
    fallback is on the centre row. ``radius_m`` > 0 (``[flights] model_check_radius_m``)
    also sweeps a body of that radius along the move: it must keep clear of every surface
    point the depth shows (:func:`~datafactory.flights.motion.sweep_clear`), which
    catches a table top just above the Goto ray or a door frame beside it."""

    step_m: float
    clearance_m: float
    level: bool
    radius_m: float = 0.0

    def ok(self, depth_m: F32, px: np.ndarray) -> bool:
        p = np.asarray(px, np.float32)[None]
        return bool(candidate_valid(depth_m, p, self.step_m, self.clearance_m)[0])

    def clear(self, depth_m: F32, px: np.ndarray, intr: Intrinsics, pose: Pose) -> bool:
        """:meth:`ok`, and with ``radius_m`` > 0 the move's sweep is clear too."""
        if not self.ok(depth_m, px):
            return False
        if self.radius_m <= 0:
            return True
        u = move_direction(pose, intr, np.asarray(px, np.float32), self.level)
        if not u.any():  # a vertical ray in the 2D mode: no level move
            return False
        return sweep_clear(depth_m, intr, pose.R.T @ u, self.step_m, self.radius_m)


def deepest(depth_m: F32, intr: Intrinsics, level: bool) -> Command:
    """Goto and Lookat at the deepest pixel (of the centre row with ``level``, the 2D
    mode): the paper's fallback move."""
    p = fallback_pixel(depth_m, intr.cy if level else None)
    return Command(p, p.copy())


class Veto(Protocol):
    """A model pilot's safety layer (``[flights] model_safety``): whether it refuses the
    move toward ``px`` from ``pose``; ``level``: the 2D mode's level moves."""

    @property
    def level(self) -> bool: ...

    def vetoes(self, obs: Observation, pose: Pose, px: np.ndarray) -> bool: ...


@dataclass(frozen=True)
class CameraVeto:
    """``model_safety = "depth-camera"``: the drone's depth camera refuses a move its image
    does not clear (:class:`DepthCheck` on the camera's depth: the labeller's rule at the
    pixel and the body's sweep through every point it shows), as ``forward-depth`` tests
    its own moves. What no depth shows (a box's inside, a surface beside the body outside
    the view) it cannot refuse."""

    check: DepthCheck

    @property
    def level(self) -> bool:
        return self.check.level

    def vetoes(self, obs: Observation, pose: Pose, px: np.ndarray) -> bool:
        return not self.check.clear(obs.depth_m, px, obs.intr, pose)
