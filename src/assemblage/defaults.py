"""The bundled default inputs: images from scikit-image's data (public domain / CC0) and Keenan
Crane's Spot mesh (public domain); see data/SOURCES.md."""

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


#: Name -> file of the bundled meshes.
MESHES = {"spot": "spot.obj"}
DEFAULT_MESH = "spot"


def bundled_mesh(name: str = DEFAULT_MESH) -> Path:
    """Path of a bundled mesh by name."""
    if name not in MESHES:
        raise KeyError(f"no bundled mesh {name!r} (have {', '.join(MESHES)})")
    return Path(str(resources.files("assemblage") / "data" / "meshes" / MESHES[name]))
