"""Scenes: procedural indoor floor plans and imported meshes, as one SceneMesh type."""

from datafactory.scenes.mesh import Materials, SceneMesh

__all__ = ["Materials", "SceneMesh"]
