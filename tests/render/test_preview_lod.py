"""Level of detail in previews: objects below a pixel are points, drawn at the cost of pixels."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.render import Camera, render_preview
from assemblage.render.preview import (
    PreviewUnavailable,
    default_renderer,
    point_data,
    point_instances,
)

GENOME = {
    "type": "image",
    "rotation": "*(x, y)",
    "size": "+(0.3, *(0.7, image))",
    "x": "+(x, *(0.01, sin(*(30, y))))",
    "y": "+(y, *(0.01, cos(*(30, x))))",
}


@pytest.fixture(scope="module")
def renderer():
    try:
        return default_renderer()
    except PreviewUnavailable as e:
        pytest.skip(f"no OpenGL: {e}")


@pytest.fixture(scope="module")
def tiny():
    """~65k objects: below a pixel at 160×120, several pixels each at 1024×768."""
    return assemble(Genome.from_texts(GENOME), ImageCanvas.open(bundled_image()), None, 256)


def test_objects_below_a_pixel_are_points(tiny):
    small = Camera.for_assemblage(tiny, 4 / 3)
    assert point_instances(tiny, small, (160, 120)).all()
    assert not point_instances(tiny, small, (1024, 768)).any()


def test_normal_previews_are_unchanged_by_lod(renderer, tiny):
    size = (1024, 768)
    np.testing.assert_array_equal(render_preview(tiny, size), render_preview(tiny, size, lod=False))


def test_mixed_sizes_draw_points_and_proxies(renderer, tiny):
    """At a size where some objects are below a pixel and some not, both kinds are drawn."""
    size = (320, 240)
    camera = Camera.for_assemblage(tiny, size[0] / size[1])
    points = point_instances(tiny, camera, size)
    assert 0 < points.mean() < 1
    mixed = render_preview(tiny, size).astype(float)
    triangles = render_preview(tiny, size, lod=False).astype(float)
    assert np.abs(mixed - triangles).mean() < 12
    assert point_data(tiny, points)[0].shape == (int(points.sum()), 3)


def test_a_point_preview_looks_like_the_full_one_downsampled(renderer, tiny):
    from PIL import Image

    fast = render_preview(tiny, (160, 120)).astype(float)
    triangles = render_preview(tiny, (160, 120), lod=False).astype(float)
    full = render_preview(tiny, (640, 480), lod=False)
    down = np.asarray(Image.fromarray(full).resize((160, 120), Image.BOX)).astype(float)
    # Points sample one object per pixel, as the triangles they replace do: no farther off.
    assert np.abs(fast - down).mean() <= np.abs(triangles - down).mean() * 1.05
    assert np.corrcoef(fast.mean(-1).ravel(), down.mean(-1).ravel())[0, 1] > 0.9
