"""Camera conventions as types.

One convention everywhere: OpenCV camera frame (x right, y down, z forward),
pixel centres at integer coordinates, poses as ``T_world_cam`` (maps camera
coordinates to world coordinates). Depth is metres *along the pixel ray*: the
length that the unit ray is multiplied by in :func:`backproject`; 0 = no hit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from datafactory.types import F32, F64


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics; pixel (u, v) centre sits at integer coordinates."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(
        cls, width: int, height: int, fov_x_deg: float, fov_y_deg: float | None = None
    ) -> Intrinsics:
        """Intrinsics whose image edges (pixel borders, not centres) span the FOV."""
        fov_y_deg = fov_x_deg if fov_y_deg is None else fov_y_deg
        fx = (width / 2.0) / math.tan(math.radians(fov_x_deg) / 2.0)
        fy = (height / 2.0) / math.tan(math.radians(fov_y_deg) / 2.0)
        return cls(width, height, fx, fy, (width - 1) / 2.0, (height - 1) / 2.0)

    @property
    def K(self) -> F64:  # noqa: N802 - the standard name
        """(3, 3) float64 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)


def pixel_grid(intr: Intrinsics) -> tuple[F64, F64]:
    """(H, W) float64 arrays u (x right) and v (y down) of pixel centres."""
    v, u = np.mgrid[0 : intr.height, 0 : intr.width].astype(np.float64)
    return u, v


@lru_cache(maxsize=16)
def _image_rays(intr: Intrinsics) -> F64:
    u, v = pixel_grid(intr)
    rays = _unit_rays(intr, u, v)
    rays.setflags(write=False)  # shared by every caller
    return rays


def _unit_rays(intr: Intrinsics, u: F64, v: F64) -> F64:
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def pixel_rays(intr: Intrinsics, u: F64 | None = None, v: F64 | None = None) -> F64:
    """Unit ray directions in the camera frame.

    Returns
    -------
    rays : (..., 3) float64, unit vectors; (H, W, 3) read-only (cached) when u, v are omitted.
    """
    if u is None or v is None:
        return _image_rays(intr)
    return _unit_rays(intr, np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))


@dataclass(frozen=True)
class Pose:
    """A rigid transform named for what it maps: camera coordinates -> world."""

    T_world_cam: F64  # (4, 4)

    def __post_init__(self) -> None:
        T = np.asarray(self.T_world_cam, dtype=np.float64)
        assert T.shape == (4, 4)
        object.__setattr__(self, "T_world_cam", T)

    @property
    def R(self) -> F64:  # noqa: N802
        return self.T_world_cam[:3, :3]

    @property
    def t(self) -> F64:
        """(3,) camera centre in the world frame, metres."""
        return self.T_world_cam[:3, 3]

    def inverse_matrix(self) -> F64:
        """(4, 4) T_cam_world."""
        T = np.eye(4)
        T[:3, :3] = self.R.T
        T[:3, 3] = -self.R.T @ self.t
        return T

    def translated_cam(self, offset_cam: F64) -> Pose:
        """The same orientation, moved by ``offset_cam`` (3,) metres in the camera frame."""
        T = self.T_world_cam.copy()
        T[:3, 3] = self.t + self.R @ np.asarray(offset_cam, dtype=np.float64)
        return Pose(T)


def rotation_from_ypr(yaw_rad: float, pitch_rad: float, roll_rad: float, up_axis: str = "z") -> F64:
    """World-from-camera rotation for a camera of given yaw, pitch (up positive) and roll.

    With all angles zero the camera looks along world +x, image x right is world -y,
    image y down is world -z (for a z-up world).
    """
    # Base: cam z (forward) -> world +x, cam x (right) -> world -y, cam y (down) -> world -z.
    base = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])  # yaw about world up
    Ry = np.array(
        [[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]]
    )  # pitch: nose up about body y(left)
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])  # roll about body x(forward)
    R = Rz @ Ry @ Rx @ base
    if up_axis == "y":
        # A y-up world: map z-up world into y-up (x stays, z-up -> y-up).
        zup_to_yup = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [0.0, -1.0, 0.0]])
        R = zup_to_yup @ R
    return R


def backproject(depth_m: F32, intr: Intrinsics, pose: Pose) -> F64:
    """World points of every pixel: unit ray times depth, mapped by T_world_cam.

    Parameters
    ----------
    depth_m : (H, W) float32, metres along the pixel ray, 0 = no hit.

    Returns
    -------
    points : (H, W, 3) float64 world coordinates (garbage where depth is 0).
    """
    rays = pixel_rays(intr)
    p_cam = rays * depth_m[..., None].astype(np.float64)
    return p_cam @ pose.R.T + pose.t


def project(points_world: F64, intr: Intrinsics, pose: Pose) -> tuple[F64, F64]:
    """Project world points into a camera.

    Returns
    -------
    uv : (..., 2) float64 pixel coordinates; ray_dist : (...,) float64 metres from the
    camera centre (comparable to depth); points behind the camera get NaN uv.
    """
    p_cam = (np.asarray(points_world) - pose.t) @ pose.R
    z = p_cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = intr.fx * p_cam[..., 0] / z + intr.cx
        v = intr.fy * p_cam[..., 1] / z + intr.cy
    uv = np.stack([u, v], axis=-1)
    uv[z <= 1e-9] = np.nan
    return uv, np.linalg.norm(p_cam, axis=-1)
