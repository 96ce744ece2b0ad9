"""Every canvas test module prepares meshes into a cache folder of its own, never the user's;
meshes that the tests of several modules open."""

from __future__ import annotations

import numpy as np
import pytest

from tests.paths import MESHES


@pytest.fixture(scope="module", autouse=True)
def cache_folder(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(f"cache-{request.module.__name__.rsplit('.', 1)[-1]}")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ASSEMBLAGE_CACHE", str(folder))
        yield folder


@pytest.fixture(scope="module")
def coloured_mesh(tmp_path_factory):
    """The low-resolution hand as PLY with a colour per vertex (place's corner colours)."""
    import trimesh

    from assemblage.canvas.meshio import read_mesh

    m = read_mesh(MESHES / "hand_lowres.obj")
    rng = np.random.default_rng(5)
    colours = rng.integers(0, 256, (len(m.vertices), 4), dtype=np.uint8)
    colours[:, 3] = 255
    path = tmp_path_factory.mktemp("coloured") / "hand_coloured.ply"
    trimesh.Trimesh(m.vertices, m.faces, vertex_colors=colours, process=False).export(path)
    return path
