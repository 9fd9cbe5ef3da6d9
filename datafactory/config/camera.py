"""``[camera]`` and ``[camera.noise]``: the capture camera and its sensor's noise."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, Strict

from datafactory.config.fields import Bool, Fraction, StrictModel


class CameraNoise(StrictModel):
    """``[camera.noise]``: a sensor like a drone's (:mod:`datafactory.render.sensor`, whose
    docstring gives the formulas and their sources). Every model is off by default: the
    observation is then the renderer's exact depth and RGB, byte for byte, and the table
    stays out of the manifest hash. The factory's labels always read the exact depth; a
    dataset stores the noisy observation."""

    depth: Bool = False
    """Depth noise and dropout: axial noise of std ``sigma(z) = depth_sigma0_m +
    depth_sigma_k_per_m * (z - depth_z0_m)^2`` (z: depth along the optical axis, metres),
    and no return (depth 0) on the far side of a depth discontinuity and at grazing
    incidence. The defaults are Nguyen, Izadi and Lovell's (2012) Kinect model."""
    depth_sigma0_m: Annotated[float, Strict(), Field(ge=0, le=1.0)] = 0.0012
    depth_sigma_k_per_m: Annotated[float, Strict(), Field(ge=0, le=1.0)] = 0.0019
    depth_z0_m: Annotated[float, Strict(), Field(ge=0, le=100.0)] = 0.4
    edge_jump_rel: Annotated[float, Strict(), Field(gt=0, le=10.0)] = 0.05
    """A pixel lies on the far side of a discontinuity (the shadow of a structured-light
    projector, the band a stereo pair cannot match) when a 4-neighbour is nearer than the
    surface through the pixel predicts by more than this fraction, in inverse depth
    (:func:`datafactory.render.sensor.far_side_of_edge`)."""
    edge_dropout: Fraction = 1.0
    """The chance that such a pixel returns nothing."""
    grazing_start_deg: Annotated[float, Strict(), Field(ge=0, le=90.0)] = 70.0
    """The chance of no return grows linearly from 0 at this angle between the ray and the
    surface normal to 1 at 90 degrees (90 = no grazing dropout)."""
    rgb: Bool = False
    """RGB sensor noise, in linear light: shot noise (Poisson in electrons) plus Gaussian
    read noise, then the sRGB encoding and 8-bit rounding (the EMVA 1288 model)."""
    rgb_full_well_e: Annotated[float, Strict(), Field(ge=1, le=1e6)] = 1000.0
    """Electrons a white pixel (linear 1.0) collects in one exposure."""
    rgb_read_noise_e: Annotated[float, Strict(), Field(ge=0, le=1e4)] = 5.0
    """Standard deviation of the read noise, electrons."""
    exposure_s: Annotated[float, Strict(), Field(ge=0, le=1.0)] = 0.0
    """Motion blur: the RGB image integrates the scene over this exposure, centred on the
    capture pose, while the body moves at its velocity and yaw rate (``[flights] dynamics =
    "pybullet"``; a kinematic flight and the factory's captures do not move, so they are
    not blurred). 0 = no blur."""

    @property
    def on(self) -> bool:
        """Whether any model is on (otherwise the observation is the exact render)."""
        return self.depth or self.rgb or self.exposure_s > 0

    def hashed(self) -> dict | None:
        """The settings that change data (those of the models that are on), as resolved
        JSON; None when every model is off."""
        if not self.on:
            return None
        data = self.model_dump(mode="json")
        keep = {"depth": self.depth, "rgb": self.rgb, "exposure_s": self.exposure_s > 0}
        for key in list(data):
            model = next((m for m in ("depth", "rgb") if key.startswith(m + "_")), None)
            if key in ("edge_jump_rel", "edge_dropout", "grazing_start_deg"):
                model = "depth"
            if model is not None and not keep[model]:
                data.pop(key)
        return data


class CameraSection(StrictModel):
    width: Annotated[int, Strict(), Field(ge=2, le=4096)] = 224
    height: Annotated[int, Strict(), Field(ge=2, le=4096)] = 224
    fov_deg: Annotated[float, Strict(), Field(ge=1, le=170)] = 90.0
    noise: CameraNoise = Field(default_factory=CameraNoise)
    """``[camera.noise]``: depth and RGB sensor noise and motion blur (off by default)."""
