"""Render backends behind one contract (:mod:`datafactory.render.base`), so stages never
import open3d or pybullet, and a registry keyed by ``[render] backend``.

A new backend is one module implementing :class:`~datafactory.render.base.Renderer`
plus one line in :data:`BACKENDS`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from datafactory.config.registry import BACKENDS, WARM_UP
from datafactory.render.base import Frame, Hits, PaintOverlay, Renderer

if TYPE_CHECKING:
    from datafactory.scenes.mesh import SceneMesh


def prepare_backend(backend: str) -> None:
    """Load ``backend``'s compiled kernels in this process (a no-op for the others): a run
    calls it before its workers start, so they find the kernels cached instead of each
    compiling them at once."""
    if backend in WARM_UP:
        WARM_UP[backend]()


def estimate_bytes(backend: str, scene: SceneMesh) -> int:
    """Bytes a ``backend`` renderer of ``scene`` will hold (:attr:`Renderer.nbytes`), before
    it is built."""
    cls: type[Renderer] = BACKENDS[backend]
    return cls.bytes_for(scene)


def make_renderer(
    backend: str,
    scene: SceneMesh,
    threads: int = 0,
    paint_tol_m: float = 0.02,
    paint_tol_rel: float = 0.01,
    texture_cone_rad: float = 1.0 / 112.0,
) -> Renderer:
    """A renderer of ``scene`` from the backend named ``backend`` (a key of :data:`BACKENDS`).

    ``texture_cone_rad``: the angle one pixel subtends, for texture filtering (the run's
    camera; the default is the paper's 224 px, 90 degree camera)."""
    cls = BACKENDS[backend]
    renderer: Renderer = cls(
        scene,
        threads=threads,
        paint_tol_m=paint_tol_m,
        paint_tol_rel=paint_tol_rel,
        texture_cone_rad=texture_cone_rad,
    )
    return renderer


__all__ = [
    "BACKENDS",
    "WARM_UP",
    "Frame",
    "Hits",
    "PaintOverlay",
    "Renderer",
    "estimate_bytes",
    "make_renderer",
    "prepare_backend",
]
