"""What a flight needs of its scene, computed once per scene and process.

Flights in one scene share its voxels, its obstacle boxes and its paint probe points.
:func:`datafactory.pipeline.renderer_for` keeps a scene's renderer (and so its
``SceneMesh``) alive across the flights a process makes; the cache here is keyed by that
object (held, so its id cannot be reused while cached).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Callable
from typing import TypeVar

from datafactory.flights.motion import object_boxes
from datafactory.flights.voxels import SceneVoxels
from datafactory.scenes.mesh import SceneMesh
from datafactory.types import F64

T = TypeVar("T")

_CACHE: OrderedDict[tuple, tuple[SceneMesh, object]] = OrderedDict()
CACHE_SIZE = 16


def per_scene(scene: SceneMesh, what: tuple, make: Callable[[], T]) -> T:
    """``make()`` once per (scene object, ``what``) in this process (a small LRU)."""
    key = (id(scene), *what)
    hit = _CACHE.get(key)
    if hit is not None and hit[0] is scene:
        _CACHE.move_to_end(key)
        value: T = hit[1]  # type: ignore[assignment]  # stored by this function as T
        return value
    value = make()
    _CACHE[key] = (scene, value)
    while len(_CACHE) > CACHE_SIZE:
        _CACHE.popitem(last=False)
    return value


def scene_voxels(scene: SceneMesh, voxel_m: float) -> SceneVoxels:
    """The scene voxelised at ``voxel_m`` (:class:`SceneVoxels`)."""
    return per_scene(
        scene,
        ("voxels", float(voxel_m)),
        lambda: SceneVoxels.of(scene.vertices, scene.faces, scene.bounds, voxel_m),
    )


def scene_boxes(scene: SceneMesh) -> F64:
    """(B, 2, 3) float64 bounding boxes of the scene's objects (:func:`object_boxes`)."""
    return per_scene(scene, ("boxes",), lambda: object_boxes(scene.vertices, scene.faces))


def warm_up() -> None:
    """Load (or, the first time on a machine, compile: ~20 s in all) the flights' numba
    kernels, the voxel walk and the paint metric's box culling, so that workers started
    after this find them cached instead of each compiling them at once."""
    from datafactory.flights import painted, voxels

    voxels.warm_up()
    painted.warm_up()
