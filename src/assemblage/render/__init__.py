"""Renderers of assemblages: one shared camera, fast previews, POV-Ray scenes and renders."""

from assemblage.render.camera import Camera
from assemblage.render.farm import BackendSpec, RenderCancelled, open_backend, render_population
from assemblage.render.final import render_final, render_povray
from assemblage.render.povray import RenderError, write_scene
from assemblage.render.preview import PreviewRenderer, PreviewUnavailable, render_preview
from assemblage.render.request import RenderRequest
from assemblage.render.sheet import contact_sheet, population_sheet

__all__ = [
    "BackendSpec",
    "Camera",
    "PreviewRenderer",
    "PreviewUnavailable",
    "RenderCancelled",
    "RenderError",
    "RenderRequest",
    "contact_sheet",
    "open_backend",
    "population_sheet",
    "render_final",
    "render_population",
    "render_povray",
    "render_preview",
    "write_scene",
]
