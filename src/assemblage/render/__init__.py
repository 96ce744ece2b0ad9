"""Renderers of assemblages: one shared camera, POV-Ray scenes and renders."""

from assemblage.render.camera import Camera
from assemblage.render.povray import RenderError, render_povray, write_scene

__all__ = ["Camera", "RenderError", "render_povray", "write_scene"]
