"""Level of detail in previews: objects below a pixel are points, drawn at the cost of pixels."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.render import Camera, render_preview
from assemblage.render.camera import object_bounds
from assemblage.render.preview import (
    impostors,
    point_data,
    point_instances,
    splat_points,
)
from assemblage.render.shading import Lighting, key_light, linear_to_srgb, srgb_to_linear
from tests.render.scenes import DOTS as GENOME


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


def reference_splat(a, camera, size, lighting=Lighting()):
    """`splat_points` written plainly, object by object in whole arrays (what it must equal)."""
    width, height = size
    top = a.position + (0.5 * a.scale)[:, None] * a.normal
    r, u, f = camera.basis()
    rel = top - np.asarray(camera.position)
    if camera.projection == "orthographic":
        w, h = camera.view_size(width / height)
        x, y = (0.5 + rel @ r / w) * width, (0.5 - rel @ u / h) * height
        ok, px = np.ones(len(a), bool), np.full(len(a), height / camera.extent)
    else:
        depth = rel @ f
        t = 2 * np.tan(np.radians(camera.fov) / 2)
        ok, safe = depth > 0, np.where(depth > 0, depth, 1)
        x = (0.5 + rel @ r / (safe * t * width / height)) * width
        y = (0.5 - rel @ u / (safe * t)) * height
        px = height / t / np.maximum(depth, 1e-9)
    ok &= (x >= 0) & (x < width) & (y >= 0) & (y < height)
    kinds = impostors(a.library)[a.kind]
    share = np.where(ok, (a.scale * px) ** 2 * kinds[:, 0], 0)
    light, key = key_light(camera, width / height, lighting)
    to_light = light - top
    to_light /= np.linalg.norm(to_light, axis=1, keepdims=True)
    lambert = np.maximum((a.normal * to_light).sum(1), 0) * kinds[:, 1]
    lit = srgb_to_linear(a.colour) * (lighting.ambient + key * lambert)[:, None]
    shown = linear_to_srgb(lit) * share[:, None]
    pixel = np.where(ok, y.astype(int) * width + x.astype(int), 0)
    cover = np.bincount(pixel, share, width * height)
    total = np.stack([np.bincount(pixel, shown[:, c], width * height) for c in range(3)], 1)
    total /= np.where(cover == 0, 1, cover)[:, None]
    return np.round(np.clip(total, 0, 1) * 255).astype(np.uint8).reshape(height, width, 3)


def shell(k=40_000):
    """Small objects on a sphere: normals in every direction, three kinds."""
    from tests.render.test_preview import sphere_shell

    a = sphere_shell(k)
    a.scale[:] = 0.004
    return a


@pytest.mark.parametrize(
    "case",
    ["image from above", "image in perspective", "image cut by the frame", "sphere", "tilted"],
)
def test_splat_points_is_the_plain_sum_over_objects(tiny, case):
    """The column-wise splat (zero terms skipped, axis-aligned views) equals the plain formula."""
    size = (160, 120)
    a = shell() if case in ("sphere", "tilted") else tiny
    camera = {
        "image from above": Camera.for_assemblage(tiny, 4 / 3),
        "image in perspective": Camera.for_assemblage(tiny, 4 / 3, azimuth=-60, elevation=50),
        "image cut by the frame": Camera((0.3, 0.2, 2), (0.3, 0.2, 0), (0, 1, 0), extent=0.4),
        "sphere": Camera.for_assemblage(a, 4 / 3),
        "tilted": Camera((0.5, -1.5, 1.0), (0, 0, 0), (0, 0, 1), extent=3.0),
    }[case]
    fast = splat_points(a, camera, size).astype(int)
    plain = reference_splat(a, camera, size).astype(int)
    # The transfer functions' tables round some pixels a level off the exact functions; float32
    # against float64 moves the odd object that sits on a pixel's edge into its neighbour.
    off = np.abs(fast - plain).max(-1)
    assert (off > 0).mean() < 0.08
    assert (off > 1).mean() < 0.002
    assert (fast.max(-1) > 0).mean() > 0.05  # something is drawn


def test_object_bounds_are_the_whole_array_box(tiny):
    """The box reduced axis by axis is the box of the whole (k, 3) arrays: every object's centre
    plus and minus its reach (half the diagonal of its unit cube, scaled)."""
    lo, hi = object_bounds(tiny)
    reach = tiny.scale[:, None] * np.float32(np.sqrt(3) / 2)
    np.testing.assert_array_equal(lo, (tiny.position - reach).min(0).astype(float))
    np.testing.assert_array_equal(hi, (tiny.position + reach).max(0).astype(float))
    empty = shell(0)
    np.testing.assert_array_equal(np.array(object_bounds(empty)), np.array(empty.bounds()))


def test_splat_in_batches_is_the_same_picture(tiny, monkeypatch):
    """Objects splatted a batch at a time (uneven last batch, one cut off by the frame) add up
    to the picture of all of them at once."""
    from assemblage.render import preview

    for camera in (
        Camera.for_assemblage(tiny, 4 / 3),
        Camera((0.3, 0.2, 2), (0.3, 0.2, 0), (0, 1, 0), extent=0.4),
    ):
        whole = splat_points(tiny, camera, (160, 120)).astype(int)
        monkeypatch.setattr(preview, "SPLAT_BATCH", 10_007)
        batched = splat_points(tiny, camera, (160, 120)).astype(int)
        monkeypatch.undo()
        assert np.abs(whole - batched).max() <= 1
        assert (whole != batched).any(-1).mean() < 0.001
