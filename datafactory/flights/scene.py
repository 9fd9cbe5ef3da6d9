"""What a flight needs of its scene, computed once per scene and process.

Flights in one scene share its voxels, its obstacle boxes and its paint probe points.
:func:`datafactory.pipeline.renderer_for` keeps a scene's renderer (and so its
``SceneMesh``) alive across the flights a process makes; the cache here is keyed by that
object (held, so its id cannot be reused while cached): :func:`per_scene`, which lives in
:mod:`datafactory.stages.obstacles` with the boxes (the labels use them too).
"""

from __future__ import annotations

from datafactory.flights.voxels import SceneVoxels
from datafactory.scenes.mesh import SceneMesh
from datafactory.stages.obstacles import per_scene, scene_boxes


def scene_voxels(scene: SceneMesh, voxel_m: float) -> SceneVoxels:
    """The scene voxelised at ``voxel_m`` (:class:`SceneVoxels`)."""
    return per_scene(
        scene,
        ("voxels", float(voxel_m)),
        lambda: SceneVoxels.of(scene.vertices, scene.faces, scene.bounds, voxel_m),
    )


def warm_up() -> None:
    """Load (or, the first time on a machine, compile: ~20 s in all) the flights' numba
    kernels, the voxel walk and the paint metric's box culling, so that workers started
    after this find them cached instead of each compiling them at once."""
    from datafactory.flights import painted, voxels

    voxels.warm_up()
    painted.warm_up()


__all__ = ["per_scene", "scene_boxes", "scene_voxels", "warm_up"]
