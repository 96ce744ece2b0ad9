"""The studio's PNG writer: what it writes decodes to the image, at every level and size."""

from __future__ import annotations

import io

import numpy as np
import pytest
from PIL import Image

from assemblage.studio.session import _png_bytes


def decoded(data: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        assert im.mode == "RGB" and im.format == "PNG"
        return np.asarray(im).copy()


@pytest.mark.parametrize("level", [0, 1, 6, 9])
@pytest.mark.parametrize("size", [(1, 1), (240, 320), (3, 1000), (961, 7)])
def test_png_bytes_decode_to_the_image(level, size):
    rng = np.random.default_rng(level * 7 + size[1])
    image = rng.integers(0, 256, (*size, 3), dtype=np.uint8)
    image[: size[0] // 2] = 0  # a black half, as a preview's background
    np.testing.assert_array_equal(decoded(_png_bytes(image, level=level)), image)


def test_png_bytes_of_views_and_the_fast_setting():
    """A flipped or strided view (a readback's rows turned over) and `fast` (level 1)."""
    image = np.random.default_rng(1).integers(0, 256, (60, 80, 3), dtype=np.uint8)
    for view in (image[::-1], image[:, ::2], image[5:40, 3:70]):
        np.testing.assert_array_equal(decoded(_png_bytes(view, fast=True)), view)
    stored = _png_bytes(image, level=0)
    assert len(stored) > image.size  # stored: no smaller than the pixels
    smooth = np.zeros((240, 320, 3), np.uint8)
    assert len(_png_bytes(smooth, fast=True)) < 2_000  # compressed at level 1
