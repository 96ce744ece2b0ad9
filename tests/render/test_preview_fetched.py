"""Objects of few corners drawn in one plain draw call per kind, each vertex fetching its
instance from a texture (`FETCH_CORNERS`), make the pictures the instanced draws make, bit for
bit: the same arithmetic on the same numbers, in the same order of objects."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.library import ObjectLibrary, load_mesh, primitive
from assemblage.render import Camera, render_preview
from assemblage.render import preview as preview_module
from tests.paths import MESHES
from tests.render.scenes import DOTS

PRIMITIVES = ("cube", "sphere", "pyramid", "cylinder", "cone", "torus")


@pytest.fixture(scope="module")
def canvas():
    return ImageCanvas.open(bundled_image())


def both(monkeypatch, a, size, **kw):
    """(the picture drawn fetched, how many draws were fetched, the picture drawn instanced)."""
    calls = []
    original = preview_module.PreviewRenderer._draw_fetched

    def counting(self, *args):
        calls.append(args[-1])
        return original(self, *args)

    monkeypatch.setattr(preview_module.PreviewRenderer, "_draw_fetched", counting)
    fetched = render_preview(a, size, **kw)
    monkeypatch.setattr(preview_module, "FETCH_CORNERS", 0)
    instanced = render_preview(a, size, **kw)
    monkeypatch.undo()
    return fetched, len(calls), instanced


@pytest.mark.parametrize(
    "n, size, options",
    [
        (173, (320, 240), {}),  # the studio at ~30k: objects of a pixel or two, seen from above
        (20, (320, 240), {}),  # fewer instances than a texture row
        (64, (1024, 768), {"msaa": 4}),  # large, antialiased (the lightbox)
        (96, (320, 240), {"lod": False}),  # no points: every object a proxy
    ],
)
def test_fetched_draws_make_the_instanced_picture(renderer, canvas, monkeypatch, n, size, options):
    library = ObjectLibrary(tuple(primitive(p) for p in PRIMITIVES))
    a = assemble(Genome.from_texts(DOTS), canvas, library, n)
    fetched, draws, instanced = both(monkeypatch, a, size, **options)
    assert draws >= 3
    np.testing.assert_array_equal(fetched, instanced)
    assert (fetched.max(-1) > 0).mean() > 0.05


def test_perspective_open_meshes_and_full_meshes(renderer, canvas, monkeypatch):
    """Every face of a proxy in perspective, an open user mesh (both sides, each lit from its
    side) and full meshes of many corners (instanced beside the fetched ones): the same."""
    library = ObjectLibrary(
        (primitive("cube"), load_mesh(MESHES / "hand_faceted.obj"), primitive("pyramid"))
    )
    a = assemble(Genome.from_texts(DOTS), canvas, library, 40)
    assert set(np.unique(a.kind)) == {0, 1, 2}
    camera = Camera.for_assemblage(a, 4 / 3, azimuth=-60, elevation=50)
    for options in ({"camera": camera}, {"camera": camera, "proxy": False}, {}):
        fetched, draws, instanced = both(monkeypatch, a, (400, 300), **options)
        assert draws >= (1 if "proxy" in options else 2)
        np.testing.assert_array_equal(fetched, instanced)


def test_a_source_model_under_fetched_objects(renderer, monkeypatch):
    """A mesh assemblage with its model drawn underneath: the same picture."""
    from assemblage import MeshCanvas

    mesh = MeshCanvas.open(MESHES / "hand_lowres.obj")
    a = assemble(Genome.from_texts(DOTS), mesh, None, 48)
    assert len(a)
    fetched, draws, instanced = both(monkeypatch, a, (320, 240), model=mesh)
    assert draws >= 1
    np.testing.assert_array_equal(fetched, instanced)


def test_instance_data_keeps_its_rows(canvas):
    """`instance_data` gives 15 floats an instance (transform rows, linear RGB), as before; the
    16th of the uploaded rows is padding."""
    a = assemble(Genome.from_texts(DOTS), canvas, None, 24)
    data, counts, _ = preview_module.instance_data(a)
    rows, _, _ = preview_module._instance_rows(a)
    assert data.shape == (len(a), 15) and counts.sum() == len(a)
    assert rows.shape == (len(a), 16) and not rows[:, 15].any()
    np.testing.assert_array_equal(rows[:, :15], data)


def test_lies_flat_reads_a_shared_row_once(canvas):
    """An image canvas' normal and tangent are one row broadcast to every object: `lies_flat`
    decides from that row, as from a copy of every row."""
    import dataclasses

    a = assemble(Genome.from_texts(DOTS), canvas, None, 24)
    assert a.normal.strides[0] == 0 and preview_module.lies_flat(a)
    copied = dataclasses.replace(a, normal=a.normal.copy(), tangent=a.tangent.copy())
    assert preview_module.lies_flat(copied)
    tilted = a.normal.copy()
    tilted[-1] = (0.0, 0.6, 0.8)
    assert not preview_module.lies_flat(dataclasses.replace(a, normal=tilted))
    shared = np.broadcast_to(np.float32([0, 0.6, 0.8]), a.normal.shape)
    assert not preview_module.lies_flat(dataclasses.replace(a, normal=shared))
