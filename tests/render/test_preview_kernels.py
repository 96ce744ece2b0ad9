"""The compiled splat (`preview._splat_kernel`) gives `splat_points`' NumPy picture to the bit."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from assemblage import Genome, ImageCanvas, jit
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.render import Camera, preview
from assemblage.render.preview import splat_points
from assemblage.render.shading import Lighting
from tests.render.scenes import DOTS as GENOME

pytestmark = pytest.mark.skipif(not jit.available(), reason="numba is not installed")


@pytest.fixture(scope="module")
def tiny():
    """~16k objects on the bundled image: below a pixel at 160×120."""
    return assemble(Genome.from_texts(GENOME), ImageCanvas.open(bundled_image()), None, 128)


def shell(k=20_000, seed=0):
    from tests.render.test_preview import sphere_shell

    a = sphere_shell(k, seed=seed)
    a.scale[:] = 0.004
    return a


def both(a, camera, size=(160, 120), **kw):
    """(NumPy's picture, the kernel's picture), or the error each raised."""
    out = []
    for on in (False, True):
        with jit.forced(on):
            try:
                out.append(splat_points(a, camera, size, **kw))
            except Exception as e:  # noqa: BLE001 - compared below
                out.append(f"{type(e).__name__}: {e}")
    return out


def same(a, camera, size=(160, 120), **kw):
    numpy_, kernel = both(a, camera, size, **kw)
    if isinstance(numpy_, str) or isinstance(kernel, str):
        assert str(numpy_) == str(kernel), (numpy_, kernel)
    else:
        np.testing.assert_array_equal(kernel, numpy_)
    return kernel


CAMERAS = {
    "image from above": lambda a: Camera.for_assemblage(a, 4 / 3),
    "image in perspective": lambda a: Camera.for_assemblage(a, 4 / 3, azimuth=-60, elevation=50),
    "image cut by the frame": lambda a: Camera((0.3, 0.2, 2), (0.3, 0.2, 0), extent=0.4),
    "oblique": lambda a: Camera((0.5, -1.5, 1.0), (0, 0, 0), (0, 0, 1), extent=3.0),
    "oblique perspective": lambda a: Camera(
        (0.7, -1.9, 1.3), (0.1, 0, 0), (0, 0, 1), projection="perspective", fov=40
    ),
    "camera inside": lambda a: Camera(
        (0.0, 0.0, 0.2), (0, 0, 1), (0, 1, 0), projection="perspective", fov=90
    ),
}


@pytest.mark.parametrize("view", list(CAMERAS))
@pytest.mark.parametrize("scene", ["image", "sphere"])
def test_kernel_is_numpy_to_the_bit(tiny, view, scene):
    a = tiny if scene == "image" else shell()
    image = same(a, CAMERAS[view](a))
    if view != "camera inside":
        assert (image.max(-1) > 0).mean() > 0.02  # something is drawn


def test_batches_uneven_and_lighting(tiny, monkeypatch):
    monkeypatch.setattr(preview, "SPLAT_BATCH", 1_001)
    camera = CAMERAS["image cut by the frame"](tiny)
    same(tiny, camera, (97, 61), background=(0.2, 0.4, 0.1), lighting=Lighting(ambient=0.0))
    same(shell(5_000, seed=3), CAMERAS["oblique"](None), (64, 64))


def test_empty_and_one_object(tiny):
    camera = CAMERAS["image from above"](tiny)
    for keep in (np.zeros(0, int), np.array([7]), np.array([len(tiny) - 1])):
        same(subset(tiny, keep), camera)


def subset(a, keep):
    return dataclasses.replace(
        a,
        **{k: getattr(a, k)[keep] for k in ("kind", "position", "normal", "tangent")},
        angle=a.angle[keep],
        scale=a.scale[keep],
        colour=a.colour[keep],
        uv=a.uv[keep],
    )


def test_nan_and_inf_inputs(tiny):
    """NaN or infinite positions, scales and normals drop out or spread NaN as in NumPy; a NaN
    colour is left to NumPy's path (which then gives its own result or error)."""
    camera = CAMERAS["image in perspective"](tiny)
    for name, rows, value in (
        ("position", [0, 5, 9000], np.nan),
        ("position", [3, 4], np.inf),
        ("scale", [10, 11], np.nan),
        ("scale", [12], np.inf),
        ("normal", [20], np.nan),
        ("colour", [30], np.nan),
        ("colour", [31], 2.5),
        ("colour", [32], -1.0),
    ):
        a = dataclasses.replace(tiny)
        array = getattr(a, name).copy()
        array[rows] = value
        object.__setattr__(a, name, array)
        with np.errstate(all="ignore"):  # NumPy's default (warnings) in the studio, not raising
            same(a, camera)
            same(a, CAMERAS["image from above"](tiny))


def test_strided_views(tiny):
    """Arrays that are views into larger ones (not contiguous) give the same picture."""
    a = dataclasses.replace(tiny)
    for name in ("position", "normal", "colour"):
        wide = np.zeros((len(a), 7), np.float32)
        wide[:, 1:7:2] = getattr(a, name)
        object.__setattr__(a, name, wide[:, 1:7:2])
    wide = np.zeros((len(a), 2), np.float32)
    wide[:, 1] = a.scale
    a.scale = wide[:, 1]
    assert not a.position.flags.c_contiguous
    expected = same(tiny, CAMERAS["oblique"](tiny))
    np.testing.assert_array_equal(same(a, CAMERAS["oblique"](tiny)), expected)


def test_kinds_outside_the_library_are_numpys(tiny):
    a = dataclasses.replace(tiny)
    kind = a.kind.copy()
    kind[5] = len(a.library) + 2
    a.kind = kind
    same(a, CAMERAS["image from above"](tiny))


def test_warm_splat_loads_the_kernel_unless_kernels_are_off():
    with jit.forced(False):
        assert not preview.warm_splat()
    with jit.forced(True):
        assert preview.warm_splat()
