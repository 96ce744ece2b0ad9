"""The bundled default inputs (images from scikit-image's data, public domain / CC0)."""

from __future__ import annotations

from importlib import resources
from pathlib import Path

#: Name -> file of the bundled images; see data/SOURCES.md for their origin and licence.
IMAGES = {"astronaut": "astronaut.png", "coffee": "coffee.png", "chelsea": "chelsea.png"}
DEFAULT_IMAGE = "astronaut"


def bundled_image(name: str = DEFAULT_IMAGE) -> Path:
    """Path of a bundled image by name."""
    if name not in IMAGES:
        raise KeyError(f"no bundled image {name!r} (have {', '.join(IMAGES)})")
    return Path(str(resources.files("assemblage") / "data" / "images" / IMAGES[name]))
