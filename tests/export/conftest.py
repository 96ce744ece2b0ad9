"""Assemblages to export: one assembled on the bundled image, one by hand with general frames."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage import Genome, ImageCanvas
from assemblage.assemble import Assemblage, assemble
from assemblage.defaults import bundled_image
from assemblage.library import ObjectLibrary, load_mesh, primitive
from tests.paths import MESHES

#: Type spread over the whole library, rotation and size varying over the image.
GENOME = {"type": "x", "rotation": "*(x, y)", "size": "max(0.3, image)", "x": "x", "y": "y"}


@pytest.fixture(scope="session")
def planar() -> Assemblage:
    """Assembled at n = 32 on the bundled astronaut with the default library (all three kinds)."""
    a = assemble(
        Genome.from_texts(GENOME), ImageCanvas.open(bundled_image()), ObjectLibrary.default(), n=32
    )
    assert set(np.unique(a.kind)) == {0, 1, 2}
    return a


@pytest.fixture(scope="session")
def spot_library() -> ObjectLibrary:
    """Cube, a user mesh (spot the cow, 5,856 triangles) with a fixed colour, and a torus."""
    path = MESHES / "spot_triangulated.obj"
    if not path.is_file():
        pytest.skip(f"{path} is not available")
    return ObjectLibrary((primitive("cube"), load_mesh(path, colour="#d04020"), primitive("torus")))


def general_assemblage(library: ObjectLibrary, k: int = 200, *, rng=0) -> Assemblage:
    """k objects with random normals, tangents and angles, plus the axis-aligned and half-turn
    frames that hit every branch of the quaternion conversion."""
    rng = np.random.default_rng(rng)
    normal = rng.normal(size=(k, 3))
    special = np.array([[0, 0, 1], [0, 0, -1], [1, 0, 0], [0, -1, 0], [0, 1, 0], [-1, 0, 0]], float)
    normal[: len(special)] = special
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    helper = np.where(np.abs(normal[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    tangent = np.cross(normal, helper)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    angle = rng.uniform(0, 2 * np.pi, k)
    angle[: len(special)] = [0, np.pi, np.pi / 2, 0, np.pi, -np.pi / 2]
    return Assemblage(
        kind=rng.integers(0, len(library), k),
        position=rng.uniform(-2, 2, (k, 3)),
        normal=normal,
        tangent=tangent,
        angle=angle,
        scale=rng.uniform(0.02, 0.3, k),
        colour=rng.uniform(0, 1, (k, 3)),
        uv=rng.uniform(0, 1, (k, 2)),
        library=library,
    )


@pytest.fixture(scope="session")
def general(spot_library) -> Assemblage:
    return general_assemblage(spot_library)
