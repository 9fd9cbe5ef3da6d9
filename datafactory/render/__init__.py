"""Renderers behind a small protocol, so stages never import open3d or pybullet."""

from datafactory.render.base import Frame, Hits, PaintOverlay, Renderer

__all__ = ["Frame", "Hits", "PaintOverlay", "Renderer"]
