"""Renderers of assemblages: one shared camera, fast previews, POV-Ray scenes and renders.

The names below are loaded on first use (PEP 562), so `import assemblage.render.preview` does not
import the farm (Dask) and the final renderer, and threads that import different renderers for the
first time at once never meet a half-initialised package.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "BackendSpec": "assemblage.render.farm",
    "Camera": "assemblage.render.camera",
    "PreviewRenderer": "assemblage.render.preview",
    "PreviewUnavailable": "assemblage.render.preview",
    "RenderCancelled": "assemblage.render.farm",
    "RenderError": "assemblage.render.povray",
    "RenderRequest": "assemblage.render.request",
    "contact_sheet": "assemblage.render.sheet",
    "open_backend": "assemblage.render.farm",
    "population_sheet": "assemblage.render.sheet",
    "render_final": "assemblage.render.final",
    "render_population": "assemblage.render.farm",
    "render_povray": "assemblage.render.final",
    "render_preview": "assemblage.render.preview",
    "write_scene": "assemblage.render.povray",
}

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

if TYPE_CHECKING:
    from assemblage.render.camera import Camera
    from assemblage.render.farm import (
        BackendSpec,
        RenderCancelled,
        open_backend,
        render_population,
    )
    from assemblage.render.final import render_final, render_povray
    from assemblage.render.povray import RenderError, write_scene
    from assemblage.render.preview import PreviewRenderer, PreviewUnavailable, render_preview
    from assemblage.render.request import RenderRequest
    from assemblage.render.sheet import contact_sheet, population_sheet


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
