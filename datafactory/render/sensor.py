"""A sensor like a drone's: depth noise and dropout, RGB sensor noise and motion blur
(``[camera.noise]``, :class:`~datafactory.manifest.CameraNoise`), applied to a rendered
view by :func:`observe`. Pure functions of arrays and an explicit generator.

Every model is off by default, and then :func:`observe` returns the renderer's own arrays
(the same objects, so the same bytes). The models, in the order they are applied:

**Motion blur** (``exposure_s`` > 0, and a moving body). The RGB image integrates the scene
over the exposure ``T``, centred on the capture pose (the pose is the exposure's midpoint),
while the body moves at world velocity ``v`` and yaw rate ``w`` (about world z). A
static point at pixel ``q`` with ray depth ``t`` along the unit ray ``d`` (camera frame)
moves in the image at the motion field of Longuet-Higgins and Prazdny (1980):
``Xdot = -v_cam / t - omega_cam x d`` (``v_cam = R^T v``, ``omega_cam = R^T (0, 0, w)``),
``xdot = fx (Xdot_x - x Xdot_z) / d_z``, ``ydot = fy (Xdot_y - y Xdot_z) / d_z`` with
``x = d_x / d_z``, ``y = d_y / d_z`` (px/s; a miss, t = 0, is at infinity and only turns).
The blurred pixel is the mean, in linear light, of the sharp image at ``q - u(q) tau`` for
``n`` times ``tau`` evenly spread over ``[-T/2, T/2]`` (bilinear, clamped at the border):
a directional kernel along each pixel's own flow line, as long as the flow over the
exposure, which is exact for a constant flow and cheap (``n`` = the streak's length in
pixels + 1, at most :data:`MAX_BLUR_SAMPLES`). A still body gives the sharp image itself.
Depth is not blurred.

**RGB noise** (``rgb``), the photon-transfer model of EMVA 1288: a pixel of linear value
``x`` (sRGB decoded, in [0, 1]) collects ``x FW`` electrons (``FW = rgb_full_well_e`` at
white), Poisson distributed (shot noise), plus Gaussian read noise of ``r =
rgb_read_noise_e`` electrons; the value read is ``x' = e / FW``, so ``std(x') = sqrt(x FW
+ r^2) / FW`` (:func:`rgb_sigma`); it is clipped to [0, 1], sRGB encoded and rounded to
8 bits.

**Depth noise** (``depth``), axial: the depth along the optical axis ``z = t d_z`` becomes
``z + e``, ``e ~ N(0, sigma(z)^2)``, ``sigma(z) = depth_sigma0_m + depth_sigma_k_per_m (z -
depth_z0_m)^2`` (:func:`depth_sigma_m`), the point moving along its own ray (``t' = t (z +
e) / z``). The defaults are Nguyen, Izadi and Lovell's Kinect v1 fit ("Modeling Kinect
sensor noise for improved 3D reconstruction and tracking", 3DIMPVT 2012: 1.2 mm + 1.9
mm/m^2 (z - 0.4 m)^2, about 1.4 cm at 3 m). A stereo camera's model is the same formula with
``depth_sigma0_m = depth_z0_m = 0`` and ``depth_sigma_k_per_m = subpixel / (f B)`` (f the
focal length in pixels, B the baseline in metres; Keselman et al., "Intel RealSense
Stereoscopic Depth Cameras", CVPR-W 2017: about 0.0025 /m for a D435).

**Depth dropout** (``depth``): no return (depth 0) where a structured-light or stereo
sensor gets none, decided on the exact depth: (a) on the far side of a discontinuity
(the projector's shadow, the band one camera of a pair cannot see), with probability
``edge_dropout``: a pixel with a 4-neighbour nearer than the surface through the pixel
predicts by more than ``edge_jump_rel`` in relative inverse depth (:func:`far_side_of_edge`:
inverse depth is affine on a plane, so a steep but smooth slope is no edge); (b) at grazing incidence, with probability ``clip((theta - theta0) / (90
deg - theta0), 0, 1)`` (:func:`grazing_dropout_p`), theta the angle between the ray and the
surface normal and ``theta0 = grazing_start_deg``. The normals come from the depth image
itself (:func:`depth_normals`: the cross product of the back-projected points' differences
to the neighbours, on each axis the side whose depth changes less, so a plane's normal is
exact up to float error and an edge does not bend its neighbour's). One uniform draw per
pixel decides: dropped when it falls below ``1 - (1 - p_edge)(1 - p_grazing)``.

**Randomness**: one generator per capture (the factory's ``rng_for(seed, Stage.CAPTURE,
shard, sample)``; a flight's ``rng_for(seed, Stage.FLIGHTS, flight, SENSOR_SLOT0 +
step)``), split by ``spawn(2)`` into the depth's and the RGB's, so turning one model on or
off never changes the other's noise.
"""

from __future__ import annotations

import math

import numpy as np

from datafactory.camera import Intrinsics, pixel_rays
from datafactory.manifest import CameraNoise
from datafactory.scenes.textures import linear_to_srgb, srgb_to_linear
from datafactory.types import F32, F64, U8, Bool

MAX_BLUR_SAMPLES = 32
"""The most images a motion blur averages (a streak longer than this many pixels is drawn
from this many samples)."""

_LIN = srgb_to_linear(np.arange(256) / 255.0)


# -- depth -------------------------------------------------------------------------------


def depth_sigma_m(z_m: np.ndarray, cfg: CameraNoise) -> F64:
    """Axial noise std (metres) at depth ``z_m`` along the optical axis:
    ``depth_sigma0_m + depth_sigma_k_per_m * (z - depth_z0_m)^2``."""
    z = np.asarray(z_m, np.float64)
    return cfg.depth_sigma0_m + cfg.depth_sigma_k_per_m * (z - cfg.depth_z0_m) ** 2


def grazing_dropout_p(cos_in: np.ndarray, start_deg: float) -> F64:
    """Chance of no return at incidence ``theta = arccos(cos_in)``: 0 up to ``start_deg``,
    rising linearly to 1 at 90 degrees (0 everywhere for ``start_deg = 90``)."""
    theta = np.degrees(np.arccos(np.clip(np.asarray(cos_in, np.float64), 0.0, 1.0)))
    if start_deg >= 90.0:
        return np.zeros_like(theta)
    return np.clip((theta - start_deg) / (90.0 - start_deg), 0.0, 1.0)


def _side_diff(p: F64, valid: Bool, axis: int) -> F64:
    """(H, W, 3) difference of the points ``p`` to their neighbours along ``axis`` (1 = x,
    0 = y): forward or backward, whichever's depth (camera z) changes less; NaN where
    neither neighbour is a hit."""
    n = p.shape[axis]
    fwd = np.full_like(p, np.nan)
    bwd = np.full_like(p, np.nan)
    lo, hi = [slice(None)] * 3, [slice(None)] * 3
    lo[axis], hi[axis] = slice(0, n - 1), slice(1, n)
    d = p[tuple(hi)] - p[tuple(lo)]
    ok = (valid[tuple(hi[:2])] & valid[tuple(lo[:2])])[..., None]
    d = np.where(ok, d, np.nan)
    fwd[tuple(lo)] = d
    bwd[tuple(hi)] = d
    use_bwd = np.isnan(fwd[..., 2]) | (np.abs(bwd[..., 2]) < np.abs(fwd[..., 2]))
    return np.where(use_bwd[..., None], bwd, fwd)


def depth_normals(depth_m: F32, intr: Intrinsics) -> F64:
    """(H, W, 3) float64 unit surface normals in the camera frame, facing the camera, from
    the depth image alone (:func:`_side_diff` on each axis); NaN where a pixel is a miss or
    has no hit neighbour on an axis.

    depth_m : (H, W) float32, metres along the pixel ray, 0 = no hit.
    """
    rays = pixel_rays(intr)
    t = np.asarray(depth_m, np.float64)
    valid = t > 0
    p = rays * t[..., None]
    n = np.cross(_side_diff(p, valid, 1), _side_diff(p, valid, 0))
    with np.errstate(invalid="ignore", divide="ignore"):
        n = n / np.linalg.norm(n, axis=-1, keepdims=True)
    flip = np.sum(n * rays, axis=-1) > 0  # face the camera: n . d < 0
    n = np.where(flip[..., None], -n, n)
    return np.where(valid[..., None], n, np.nan)


def cos_incidence(depth_m: F32, intr: Intrinsics) -> F64:
    """(H, W) float64 |cos| of the angle between each pixel's ray and the surface normal
    (:func:`depth_normals`); 1 where no normal can be estimated (no grazing dropout)."""
    c = np.abs(np.sum(depth_normals(depth_m, intr) * pixel_rays(intr), axis=-1))
    return np.where(np.isnan(c), 1.0, c)


def far_side_of_edge(z_m: F64, jump_rel: float) -> Bool:
    """(H, W) bool: hits on the far side of a depth discontinuity. A hit p is, when a
    4-neighbour q is nearer than the surface through p predicts by more than ``jump_rel``:
    in inverse depth ``w = 1 / z``, which is affine in the pixel coordinates on any plane,
    ``w_q - (2 w_p - w_q') > jump_rel w_p`` with q' the neighbour on p's other side (``w_p``
    itself where q' is a miss or off the image). A slanted plane, whose neighbours differ a
    lot but predictably, has no edge; an occluding contour's far side has."""
    z = np.asarray(z_m, np.float64)
    hit = z > 0
    w = np.where(hit, 1.0 / np.where(hit, z, 1.0), np.nan)
    edge = np.zeros(z.shape, bool)
    for axis in (0, 1):
        for step in (1, -1):
            q = _shifted(w, step, axis)  # the neighbour on one side
            q2 = _shifted(w, -step, axis)  # the other side's
            pred = np.where(np.isnan(q2), w, 2.0 * w - q2)
            with np.errstate(invalid="ignore"):
                edge |= (q > w) & (q - pred > jump_rel * w)
    return edge & hit


def _shifted(a: F64, step: int, axis: int) -> F64:
    """``a`` at the neighbour ``step`` pixels along ``axis`` (NaN off the image)."""
    out = np.full_like(a, np.nan)
    n = a.shape[axis]
    src, dst = [slice(None)] * 2, [slice(None)] * 2
    if step > 0:
        src[axis], dst[axis] = slice(step, n), slice(0, n - step)
    else:
        src[axis], dst[axis] = slice(0, n + step), slice(-step, n)
    out[tuple(dst)] = a[tuple(src)]
    return out


def dropout_p(depth_m: F32, intr: Intrinsics, cfg: CameraNoise) -> F64:
    """(H, W) float64 chance of no return at each hit: ``1 - (1 - p_edge)(1 - p_grazing)``."""
    z = np.asarray(depth_m, np.float64) * pixel_rays(intr)[..., 2]
    p_edge = np.where(far_side_of_edge(z, cfg.edge_jump_rel), cfg.edge_dropout, 0.0)
    p_graze = grazing_dropout_p(cos_incidence(depth_m, intr), cfg.grazing_start_deg)
    return 1.0 - (1.0 - p_edge) * (1.0 - p_graze)


def noisy_depth(depth_m: F32, intr: Intrinsics, cfg: CameraNoise, rng: np.random.Generator) -> F32:
    """(H, W) float32 depth with axial noise and dropout (the module doc), metres along the
    pixel ray, 0 = no return. Draws an (H, W) normal and an (H, W) uniform from ``rng``."""
    t = np.asarray(depth_m, np.float64)
    dz = pixel_rays(intr)[..., 2]
    z = t * dz
    e = rng.standard_normal(t.shape) * depth_sigma_m(z, cfg)
    u = rng.random(t.shape)
    hit = t > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(hit, t * (z + e) / np.where(hit, z, 1.0), 0.0)
    out[(u < dropout_p(depth_m, intr, cfg)) | ~hit | (out <= 0)] = 0.0
    return out.astype(np.float32)


# -- RGB ---------------------------------------------------------------------------------


def rgb_sigma(x_lin: np.ndarray, cfg: CameraNoise) -> F64:
    """Std of the linear value read at linear value ``x_lin``: ``sqrt(x FW + r^2) / FW``."""
    fw = cfg.rgb_full_well_e
    return np.sqrt(np.asarray(x_lin, np.float64) * fw + cfg.rgb_read_noise_e**2) / fw


def encode_srgb8(x_lin: np.ndarray) -> U8:
    """Linear light (clipped to [0, 1]) as 8-bit sRGB, rounded."""
    return np.round(linear_to_srgb(x_lin) * 255.0).astype(np.uint8)


def add_rgb_noise(x_lin: F64, cfg: CameraNoise, rng: np.random.Generator) -> F64:
    """Linear values with shot and read noise (the module doc): Poisson electrons of mean
    ``x FW`` plus N(0, r^2), over FW. Draws a Poisson and a normal of ``x_lin``'s shape."""
    fw = cfg.rgb_full_well_e
    lam = np.clip(np.asarray(x_lin, np.float64), 0.0, 1.0) * fw
    e = rng.poisson(lam).astype(np.float64) + cfg.rgb_read_noise_e * rng.standard_normal(lam.shape)
    return e / fw


# -- motion blur -------------------------------------------------------------------------


def motion_flow_px(
    depth_m: F32, intr: Intrinsics, R_world_cam: F64, velocity_mps: F64, yaw_rate_rps: float
) -> F64:
    """(H, W, 2) float64 image motion (px/s, x right and y down) of the static scene seen by
    a camera moving at world velocity ``velocity_mps`` (3,) and yaw rate ``yaw_rate_rps``
    (rad/s about world z, + = left), the motion field of the module doc."""
    d = pixel_rays(intr)
    R = np.asarray(R_world_cam, np.float64)
    v_cam = R.T @ np.asarray(velocity_mps, np.float64)
    w_cam = R.T @ np.array([0.0, 0.0, float(yaw_rate_rps)])
    t = np.asarray(depth_m, np.float64)
    inv_t = np.where(t > 0, 1.0 / np.where(t > 0, t, 1.0), 0.0)
    xd = -v_cam * inv_t[..., None] - np.cross(w_cam, d)
    x, y = d[..., 0] / d[..., 2], d[..., 1] / d[..., 2]
    fu = intr.fx * (xd[..., 0] - x * xd[..., 2]) / d[..., 2]
    fv = intr.fy * (xd[..., 1] - y * xd[..., 2]) / d[..., 2]
    return np.stack([fu, fv], axis=-1)


def _bilinear(img: F64, x: F64, y: F64) -> F64:
    """``img`` (H, W, C) sampled at pixel coordinates (x, y) (H, W), clamped to the border."""
    h, w = img.shape[:2]
    x = np.clip(x, 0.0, w - 1.0)
    y = np.clip(y, 0.0, h - 1.0)
    x0 = np.minimum(np.floor(x).astype(np.int64), w - 2) if w > 1 else np.zeros(x.shape, int)
    y0 = np.minimum(np.floor(y).astype(np.int64), h - 2) if h > 1 else np.zeros(y.shape, int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    ax, ay = (x - x0)[..., None], (y - y0)[..., None]
    top = img[y0, x0] * (1 - ax) + img[y0, x1] * ax
    bot = img[y1, x0] * (1 - ax) + img[y1, x1] * ax
    return top * (1 - ay) + bot * ay


def blur_samples(flow_px: F64, exposure_s: float) -> int:
    """How many images a blur of ``flow_px`` over ``exposure_s`` averages: the longest
    streak in pixels, rounded up, plus one (at least 2, at most :data:`MAX_BLUR_SAMPLES`)."""
    streak = float(np.max(np.hypot(flow_px[..., 0], flow_px[..., 1]))) * exposure_s
    return int(min(MAX_BLUR_SAMPLES, max(2, math.ceil(streak) + 1)))


def motion_blur_linear(x_lin: F64, flow_px: F64, exposure_s: float) -> F64:
    """(H, W, 3) linear image blurred along ``flow_px`` (H, W, 2) over ``exposure_s``: the mean
    of the image at ``q - flow(q) tau``, ``tau`` at :func:`blur_samples` midpoints of
    ``[-T/2, T/2]``."""
    n = blur_samples(flow_px, exposure_s)
    h, w = x_lin.shape[:2]
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    acc = np.zeros_like(x_lin, dtype=np.float64)
    for j in range(n):
        tau = exposure_s * ((j + 0.5) / n - 0.5)
        acc += _bilinear(x_lin, u - flow_px[..., 0] * tau, v - flow_px[..., 1] * tau)
    return acc / n


# -- the observation ---------------------------------------------------------------------


def observe(
    rgb: U8,
    depth_m: F32,
    intr: Intrinsics,
    R_world_cam: F64,
    cfg: CameraNoise,
    rng: np.random.Generator,
    velocity_mps: F64 | None = None,
    yaw_rate_rps: float = 0.0,
) -> tuple[U8, F32]:
    """What the sensor reads of a rendered view: (rgb (H, W, 3) uint8 sRGB, depth (H, W)
    float32 metres along the pixel ray, 0 = no return), the module doc's models in order.

    rgb, depth_m : the exact render (:class:`~datafactory.render.base.Frame`).
    R_world_cam : (3, 3) the camera's rotation (``T_world_cam[:3, :3]``): the motion field.
    rng : this capture's generator (split by ``spawn(2)``: depth, then RGB).
    velocity_mps, yaw_rate_rps : the body's world velocity (3,) m/s and yaw rate rad/s
        during the exposure (None / 0: still).

    With every model off this returns ``rgb`` and ``depth_m`` themselves; a model that
    changes nothing (a blur of a still body) leaves its array as given.
    """
    if not cfg.on:
        return rgb, depth_m
    depth_rng, rgb_rng = rng.spawn(2)
    out_depth = noisy_depth(depth_m, intr, cfg, depth_rng) if cfg.depth else depth_m
    vel = np.zeros(3) if velocity_mps is None else np.asarray(velocity_mps, np.float64)
    moving = cfg.exposure_s > 0 and (bool(np.any(vel != 0)) or yaw_rate_rps != 0)
    if not (moving or cfg.rgb):
        return rgb, out_depth
    x = _LIN[np.asarray(rgb)]
    if moving:
        flow = motion_flow_px(depth_m, intr, R_world_cam, vel, yaw_rate_rps)
        x = motion_blur_linear(x, flow, cfg.exposure_s)
    if cfg.rgb:
        x = add_rgb_noise(x, cfg, rgb_rng)
    return encode_srgb8(x), out_depth
