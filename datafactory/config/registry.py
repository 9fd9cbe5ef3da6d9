"""Registries: one shape for every seam that takes a new implementation by name.

A :class:`Registry` maps a name to what it builds, given as ``"module:attr"`` and imported
when first asked for (a backend's module may be heavy: open3d), so the registries sit down
here, beside the manifest, which builds its choices from their names
(:meth:`Registry.literal`) instead of repeating them. A new render backend, labeller, audit,
flight policy, flight dynamics or export format is one module plus one line below.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, MutableMapping
from typing import Any, Generic, Literal, TypeVar

T = TypeVar("T")


class Registry(MutableMapping[str, T], Generic[T]):
    """``name -> T``; an entry given as ``"module:attr"`` is imported on first use."""

    def __init__(self, entries: dict[str, str | T]) -> None:
        self._entries: dict[str, str | T] = dict(entries)

    def __getitem__(self, name: str) -> T:
        value = self._entries[name]
        if isinstance(value, str):
            module, attr = value.split(":")
            value = self._entries[name] = getattr(importlib.import_module(module), attr)
        return value

    def __setitem__(self, name: str, value: T) -> None:
        self._entries[name] = value

    def __delitem__(self, name: str) -> None:
        del self._entries[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __contains__(self, name: object) -> bool:
        return name in self._entries

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(self._entries)

    def literal(self) -> Any:
        """``Literal[name, ...]`` of the names: a manifest field's type."""
        return Literal[self.names]


BACKENDS: Registry[Any] = Registry(
    {
        "raycast": "datafactory.render.raycast:RaycastRenderer",  # open3d / Embree, exact
        "raster": "datafactory.render.raster:RasterRenderer",  # numba z-buffer, rays by raycast
    }
)
"""``[render] backend`` -> the renderer class (:class:`datafactory.render.base.Renderer`)."""

WARM_UP: Registry[Any] = Registry(
    {"raster": "datafactory.render.raster:warm_up"}  # numba kernels: compiled once, cached
)
"""Backends with compiled kernels -> the function that loads them (compiling them the first
time on a machine, ~10 s, then cached on disk)."""

LABELLERS: Registry[Any] = Registry(
    {
        "paint": "datafactory.labels:PAINT",  # the paper's: paint, render, ΔE > 65
        "geometric": "datafactory.labels:GEOMETRIC",  # exact visibility, adaptive by default
    }
)
"""``[labels] method`` -> :class:`datafactory.labels.base.Entry` (fast labeller, reference)."""

AUDITS: Registry[Any] = Registry(
    {
        # the paper's dense (9x9 argmax) vs sparse (3x3 weighted) labels
        "density": "datafactory.audits.density:Density",
        # paint-based unseen masks vs exact geometric visibility
        "visibility": "datafactory.audits.visibility:Visibility",
    }
)
"""``datafactory audit NAME`` -> the audit class (:class:`datafactory.audits.base.Audit`);
a run makes them all, in this order."""

POLICIES: Registry[Any] = Registry(
    {
        "teacher": "datafactory.flights.policies:_teacher",  # our labeller
        "nbv": "datafactory.flights.policies:_nbv",  # the paper's baseline, a voxel oracle
        "nbv-moves": "datafactory.flights.policies:_nbv_moves",  # nbv without turns in place
        "teacher-map": "datafactory.flights.policies:_teacher_map",  # teacher + nbv's turns
        "random": "datafactory.flights.policies:_random",
        "forward": "datafactory.flights.policies:_forward",  # checks moves by the flight's rule
        "forward-depth": "datafactory.flights.policies:_forward_depth",  # the depth camera alone
    }
)
"""Built-in flight policy name -> ``factory(man, renderer, rng, mode, parts) -> Pilot``."""

NAMED_ONLY_POLICIES: tuple[str, ...] = ("teacher-map", "forward-depth")
"""Built-in policies flown only when named (``--policy``, ``[flights] policies``):
references that are not part of the paper's comparison (``teacher-map`` costs an oracle's
step; ``forward-depth`` is ``forward`` without the flight's collision rule, the baseline a
camera-only pilot is compared with)."""

DYNAMICS: Registry[Any] = Registry(
    {
        "kinematic": "datafactory.flights.dynamics:Kinematic",  # the paper's: at the command
        "pybullet": "datafactory.flights.dynamics:PybulletDrone",  # a Crazyflie, PID-tracked
    }
)
"""``[flights] dynamics`` -> its model (:class:`datafactory.flights.dynamics.DynamicsModel`:
``model(renderer, fc) -> Dynamics``, ``model.sweep_m(fc)``)."""

FORMATS: Registry[Any] = Registry(
    {
        "kubric": "datafactory.export.kubric:EXPORTER",  # a folder per sample: PNGs + metadata.json
        "parquet": "datafactory.export.parquet:EXPORTER",  # HF datasets: images as Image features
        "webdataset": "datafactory.export.webdataset:EXPORTER",  # tar shards of key.ext files
    }
)
"""``datafactory export --to`` -> its :class:`datafactory.export.base.Exporter`."""
