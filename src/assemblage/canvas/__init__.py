"""Inputs that assemblages are built on: images (and, later, meshes)."""

from assemblage.canvas.image import ImageCanvas

__all__ = ["ImageCanvas"]
