"""Per-slice scenes: each slice holds only the objects that can touch its rows, and the merged
image is still bit-identical to one POV-Ray run of the whole scene (real `povray`, small scenes;
`povray.BSP_FROM` lowered so that they are culled)."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.library import ObjectLibrary
from assemblage.render import povray
from assemblage.render.camera import Camera
from assemblage.render.farm import InProcessBackend, plan_slices
from assemblage.render.farm.cull import object_rows, slice_members
from assemblage.render.final import render_final
from assemblage.render.povray import Lighting, bounding_switches
from assemblage.render.request import RenderRequest
from tests.paths import MESHES

SIZE = (160, 130)  # four full 32-row blocks and a short one


def pixels(path) -> np.ndarray:
    with Image.open(path) as image:
        return np.asarray(image).copy()


@pytest.fixture(scope="module")
def flat():
    """Dense, overlapping objects of equal sizes: their tops coincide everywhere."""
    g = Genome.from_texts(
        {
            "type": "x",
            "rotation": "0.1",
            "size": "max(0.6, image)",
            "x": "+(x, *(0.02, sin(*(40, y))))",
            "y": "y",
        }
    )
    library = ObjectLibrary.from_names(["cube", "sphere", "pyramid", "torus"])
    return assemble(g, ImageCanvas.open(bundled_image()), library, 48)


@pytest.fixture(scope="module")
def on_mesh(tmp_path_factory):
    import os

    from assemblage.canvas.mesh import MeshCanvas

    os.environ.setdefault("ASSEMBLAGE_CACHE", str(tmp_path_factory.mktemp("cache")))
    canvas = MeshCanvas.open(MESHES / "spot_triangulated.obj")
    g = Genome.from_texts({"type": "x", "rotation": "y", "size": "0.5", "x": "x", "y": "y"})
    return assemble(g, canvas, None, 40), (canvas.vertices, canvas.faces)


@pytest.fixture
def culled(monkeypatch):
    """Cull and bound with BSP from the first object, as large assemblages are."""
    monkeypatch.setattr(povray, "BSP_FROM", 1)


def test_object_rows_hold_the_object_and_its_shadow(flat):
    camera = Camera.for_assemblage(flat, SIZE[0] / SIZE[1])
    bare = object_rows(flat.position, flat.scale, camera, SIZE)
    shaded = object_rows(
        flat.position, flat.scale, camera, SIZE, lighting=Lighting(), scene_box=flat.bounds()
    )
    centre_rows = camera.project(flat.position, SIZE)[:, 1]
    seen = (centre_rows >= 0) & (centre_rows < SIZE[1])
    assert np.all(bare[seen, 0] <= np.floor(centre_rows[seen]))
    assert np.all(bare[seen, 1] >= np.floor(centre_rows[seen]))
    assert np.all(shaded[:, 0] <= bare[:, 0]) and np.all(shaded[:, 1] >= bare[:, 1])
    plan = plan_slices(SIZE[1], slices=4)
    members = slice_members(shaded, plan)
    assert all(len(m) < len(flat) for m in members)  # each slice parses its share only
    assert sum(len(m) for m in members) < 1.6 * len(flat)
    covered = np.zeros(len(flat), bool)
    for m in members:
        covered[m] = True
        assert np.all(np.diff(m) > 0)  # scene order kept
    assert covered[seen].all()


def test_small_scenes_keep_povrays_default_bounding():
    assert bounding_switches(100) == ()
    assert bounding_switches(povray.BSP_FROM) == ("+BM2",)


def _single_and_sliced(a, tmp_path, **fields):
    single = render_final(a, tmp_path / "single.png", RenderRequest(size=SIZE, **fields))
    sliced = render_final(
        a,
        tmp_path / "sliced.png",
        RenderRequest(size=SIZE, slices=4, **fields),
        backend=InProcessBackend(workers=2),
    )
    return pixels(single), pixels(sliced)


@pytest.mark.parametrize(
    "fields",
    [
        {"quality": "draft"},
        {"quality": "final"},
        {"quality": "final", "ini": {"Sampling_Method": "1"}},
        {"quality": "final", "lighting": Lighting(shadows=False)},
    ],
    ids=["draft", "final-AM2", "final-AM1", "shadowless"],
)
def test_culled_slices_merge_bit_identical(flat, tmp_path, culled, fields):
    single, sliced = _single_and_sliced(flat, tmp_path, **fields)
    assert single.any()
    np.testing.assert_array_equal(sliced, single)


def test_culled_slices_of_a_tilted_view_with_shadows(flat, tmp_path, culled):
    camera = Camera.for_assemblage(flat, SIZE[0] / SIZE[1], azimuth=-60, elevation=35)
    single, sliced = _single_and_sliced(flat, tmp_path, quality="final", camera=camera)
    np.testing.assert_array_equal(sliced, single)


def test_culled_slices_with_the_source_model_underneath(on_mesh, tmp_path, culled):
    a, model = on_mesh
    single, sliced = _single_and_sliced(a, tmp_path, quality="final", model=model)
    np.testing.assert_array_equal(sliced, single)
