"""Previews seen from straight above (an image in the studio's view) draw only the faces that
point up, and decide level of detail from the smallest and largest object: the same pictures."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.library import ObjectLibrary, load_mesh, primitive
from assemblage.render import Camera, render_preview
from assemblage.render import preview as preview_module
from assemblage.render.preview import (
    point_instances,
    seen_from_above,
    top_faces,
)
from tests.paths import MESHES

GENOME = {
    "type": "image",
    "rotation": "*(x, *(7, y))",
    "size": "+(0.4, *(0.9, image))",
    "x": "+(x, *(0.01, sin(*(30, y))))",
    "y": "+(y, *(0.01, cos(*(30, x))))",
}
PRIMITIVES = ("cube", "sphere", "pyramid", "cylinder", "cone", "torus")


@pytest.fixture(scope="module")
def canvas():
    return ImageCanvas.open(bundled_image())


def flat(canvas, n, library=None):
    return assemble(Genome.from_texts(GENOME), canvas, library, n)


def every_face(a, monkeypatch, size, **kw):
    """The preview drawn with every face (as before `top_faces`)."""
    monkeypatch.setattr(preview_module, "seen_from_above", lambda a, camera: False)
    try:
        return render_preview(a, size, **kw)
    finally:
        monkeypatch.undo()


@pytest.mark.parametrize(
    "n, size, options",
    [
        (96, (320, 240), {}),
        (173, (320, 240), {}),  # objects of a pixel or two (the studio at ~30k)
        (64, (1024, 768), {"msaa": 4}),  # large, antialiased (the lightbox)
        (48, (640, 480), {"proxy": False, "lod": False}),  # the full meshes
    ],
)
def test_top_faces_draw_the_same_picture(renderer, canvas, monkeypatch, n, size, options):
    library = ObjectLibrary(tuple(primitive(p) for p in PRIMITIVES))
    a = flat(canvas, n, library)
    assert seen_from_above(a, Camera.for_assemblage(a, size[0] / size[1]))
    fast = render_preview(a, size, **options)
    np.testing.assert_array_equal(fast, every_face(a, monkeypatch, size, **options))
    assert (fast.max(-1) > 0).mean() > 0.2


def test_open_user_meshes_keep_every_face(renderer, canvas, monkeypatch):
    """A user mesh may be open (both sides drawn): all its faces stay; primitives lose theirs."""
    library = ObjectLibrary(
        (primitive("cube"), load_mesh(MESHES / "hand_faceted.obj"), primitive("pyramid"))
    )
    a = flat(canvas, 40, library)
    assert set(np.unique(a.kind)) == {0, 1, 2}
    for size in ((320, 240), (800, 600)):
        np.testing.assert_array_equal(render_preview(a, size), every_face(a, monkeypatch, size))


def test_only_a_view_straight_down_on_flat_objects(canvas):
    from tests.render.test_preview import sphere_shell

    a = flat(canvas, 32)
    above = Camera.for_assemblage(a, 4 / 3)
    assert seen_from_above(a, above)
    assert not seen_from_above(a, Camera.for_assemblage(a, 4 / 3, azimuth=-90, elevation=89))
    tilted = Camera((0.1, 0.1, 3), (0, 0, 0), (0, 1, 0), extent=2.0)  # orthographic, oblique
    assert not seen_from_above(a, tilted)
    shell = sphere_shell(200)
    assert not seen_from_above(shell, Camera((0, 0, 5), (0, 0, 0), (0, 1, 0), extent=3.0))
    mirrored = dataclasses.replace(a, scale=np.where(np.arange(len(a)) == 3, -a.scale, a.scale))
    assert not seen_from_above(mirrored, above)
    assert not seen_from_above(dataclasses.replace(a, **_none(a)), above)  # no objects


def _none(a):
    keep = np.zeros(0, int)
    return {
        k: getattr(a, k)[keep]
        for k in ("kind", "position", "normal", "tangent", "angle", "scale", "colour", "uv")
    }


def test_top_faces_of_the_primitives():
    from assemblage.render.preview import vertex_arrays

    for name, up in (("cube", 2), ("pyramid", 4), ("sphere", None)):
        obj = primitive(name)
        data, index = vertex_arrays(obj)
        top = top_faces(data[:, :3], index)
        if up is not None:
            assert len(top) == up
        v = data[:, :3].astype(float)
        normal = np.cross(v[top[:, 1]] - v[top[:, 0]], v[top[:, 2]] - v[top[:, 0]])
        assert (normal[:, 2] > 0).all()
        rest = np.cross(v[index[:, 1]] - v[index[:, 0]], v[index[:, 2]] - v[index[:, 0]])
        assert (rest[:, 2] > 0).sum() == len(top)  # every face pointing up, in order
    assert top_faces(np.zeros((3, 3)), np.array([[0, 1, 2]])).shape == (0, 3)


def test_level_of_detail_from_the_extremes_is_the_whole_pass(canvas):
    """`_points` (smallest and largest object) equals `point_instances` (every object), at the
    threshold's edge, with NaN scales and where the two disagree about nothing."""
    a = flat(canvas, 64)
    camera = Camera.for_assemblage(a, 4 / 3)
    factor = np.float32(preview_module.pixels_per_unit(camera, 240))
    edge = np.float32(preview_module.POINT_PIXELS) / factor
    cases = {
        "as made": a.scale,
        "all small": a.scale * np.float32(1e-3),
        "all large": a.scale + edge,
        "at the edge": np.full(len(a), edge, np.float32),
        "just below": np.full(len(a), np.nextafter(edge, np.float32(0)), np.float32),
        "mixed": np.where(np.arange(len(a)) % 2 == 0, edge * 0.5, edge * 2).astype(np.float32),
        "one NaN": np.where(np.arange(len(a)) == 5, np.nan, a.scale * 1e-3).astype(np.float32),
        "one NaN, large": np.where(np.arange(len(a)) == 5, np.nan, a.scale + edge).astype(
            np.float32
        ),
    }
    for name, scale in cases.items():
        b = dataclasses.replace(a, scale=scale)
        for size in ((320, 240), (40, 30)):
            with np.errstate(invalid="ignore"):
                fast = preview_module._points(b, camera, size)
                whole = point_instances(b, camera, size)
            np.testing.assert_array_equal(fast, whole, err_msg=name)
