"""The image canvas: modes, feature maps, colour lookup, bad files."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

from assemblage import ImageCanvas, InputError
from assemblage.canvas.image import height_field_curvature


def _save(tmp_path, im: Image.Image, name: str, **kw):
    p = tmp_path / name
    im.save(p, **kw)
    return p


RGB = np.random.default_rng(0).integers(0, 256, (12, 20, 3), dtype=np.uint8)


@pytest.mark.parametrize(
    "mode, suffix",
    [
        ("RGB", ".png"),
        ("L", ".png"),
        ("RGBA", ".png"),
        ("LA", ".png"),
        ("P", ".png"),
        ("CMYK", ".jpg"),
        ("RGB", ".jpg"),
        ("RGB", ".tiff"),
        ("RGB", ".webp"),
        ("RGB", ".bmp"),
        ("1", ".png"),
    ],
)
def test_every_mode_opens_as_rgb_and_luminance(tmp_path, mode, suffix):
    im = Image.fromarray(RGB, "RGB").convert(mode)
    kw = {"lossless": True} if suffix == ".webp" else {}
    c = ImageCanvas.open(_save(tmp_path, im, "img" + suffix, **kw))
    assert c.size == (20, 12)
    assert c.rgb.shape == (12, 20, 3) and c.rgb.dtype == np.float32
    assert 0 <= c.rgb.min() and c.rgb.max() <= 1
    assert c.luminance.shape == (12, 20)


def test_luminance_is_pillows_L_conversion(tmp_path):
    c = ImageCanvas.open(_save(tmp_path, Image.fromarray(RGB, "RGB"), "a.png"))
    expected = np.asarray(Image.fromarray(RGB, "RGB").convert("L"), dtype=np.float32) / 255
    np.testing.assert_array_equal(c.luminance, expected)
    np.testing.assert_allclose(c.rgb, RGB / 255.0, atol=1e-7)


def test_sixteen_bit_greyscale_keeps_its_range(tmp_path):
    a = np.array([[0, 65535], [32768, 1000]], dtype=np.uint16)
    c = ImageCanvas.open(_save(tmp_path, Image.fromarray(a), "g16.png"))
    np.testing.assert_allclose(c.luminance, a / 65535.0, atol=1e-6)


def test_transparency_composites_over_white(tmp_path):
    im = Image.new("RGBA", (4, 4), (0, 0, 0, 0))
    c = ImageCanvas.open(_save(tmp_path, im, "clear.png"))
    assert np.all(c.rgb == 1.0)


def test_image_map_samples_bilinearly_at_grid_centres(tmp_path):
    # A 2×2 image seen at n = 4: grid centres 1/8, 3/8, ... fall between pixel centres 1/4, 3/4.
    a = np.array([[0, 255], [255, 255]], dtype=np.uint8)
    c = ImageCanvas.open(_save(tmp_path, Image.fromarray(a, "L"), "tiny.png"))
    image = c.feature_maps(4)["image"]
    assert image.shape == (4, 4) and image.dtype == np.float32
    assert image[0, 0] == 0.0  # clamped to the top-left pixel
    assert image[1, 1] == pytest.approx(
        1 - 0.75 * 0.75
    )  # weights 0.75/0.25 each way; one dark corner
    assert np.all(image[3] == 1.0)


def test_colour_lookup_is_upright(tmp_path):
    a = np.zeros((10, 10, 3), np.uint8)
    a[0, :, 0] = 255  # red top row
    a[-1, :, 2] = 255  # blue bottom row
    c = ImageCanvas.open(_save(tmp_path, Image.fromarray(a), "rows.png"))
    np.testing.assert_allclose(c.colour(0.5, 0.01), [1, 0, 0])
    np.testing.assert_allclose(c.colour(0.5, 0.99), [0, 0, 1])


def test_curvature_of_a_height_field_has_the_right_signs():
    n = 64
    c = (np.arange(n) + 0.5) / n - 0.5
    x, y = np.meshgrid(c, c)
    bump = np.exp(-(x**2 + y**2) / 0.02)  # elliptical at the top of the bump
    saddle = 0.5 + x * y  # hyperbolic everywhere
    e, h = height_field_curvature(bump, sigma=1)
    assert e[n // 2, n // 2] == 1.0 and h[n // 2, n // 2] == 0.0
    e, h = height_field_curvature(saddle, sigma=1)
    assert np.all(e[4:-4, 4:-4] == 0.0) and h[4:-4, 4:-4].min() > 0.5
    for m in (e, h):
        assert m.dtype == np.float32 and 0 <= m.min() and m.max() <= 1
    flat = height_field_curvature(np.full((8, 8), 0.3), sigma=1)
    assert all(np.all(m == 0) for m in flat)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_tiny_grids(astronaut, n):
    maps = astronaut.feature_maps(n)
    assert all(m.shape == (n, n) and np.all(np.isfinite(m)) for m in maps.values())


def test_feature_maps_of_a_photo(astronaut):
    maps = astronaut.feature_maps(128)
    assert set(maps) == {"image", "getElliptical", "getHyperbolic"}
    for m in maps.values():
        assert m.shape == (128, 128) and m.dtype == np.float32 and 0 <= m.min() and m.max() <= 1
    assert maps["getElliptical"].max() == 1.0 and maps["getHyperbolic"].max() == 1.0
    assert astronaut.feature_maps(128) is maps  # cached per n


@pytest.mark.parametrize(
    "make, words",
    [
        (lambda p: p.write_bytes(b""), "not a readable image"),
        (lambda p: p.write_bytes(b"GIF89a not really"), "cannot read image"),
        (lambda p: p.write_text("hello"), "not a readable image"),
    ],
)
def test_unreadable_files(tmp_path, make, words):
    p = tmp_path / "bad.png"
    make(p)
    with pytest.raises(InputError) as info:
        ImageCanvas.open(p)
    assert str(p) in str(info.value) and "\n" not in str(info.value)
    assert "image" in str(info.value)


def test_truncated_image(tmp_path):
    p = _save(
        tmp_path, Image.fromarray(np.zeros((300, 300, 3), np.uint8) + 77), "t.jpg", quality=95
    )
    p.write_bytes(p.read_bytes()[:200])
    with pytest.raises(InputError, match="cannot read image|not a readable image"):
        ImageCanvas.open(p)


def test_wrong_extension_missing_file_and_folder(tmp_path):
    p = tmp_path / "notes.txt"
    p.write_text("x")
    with pytest.raises(InputError, match="unsupported image type '.txt'"):
        ImageCanvas.open(p)
    with pytest.raises(InputError, match="no such file"):
        ImageCanvas.open(tmp_path / "missing.png")
    with pytest.raises(InputError, match="is a folder"):
        ImageCanvas.open(tmp_path)


def test_huge_dimensions_are_refused_before_decoding(tmp_path):
    # A PNG header claiming 100000 × 100000 pixels (a decompression bomb), no pixel data.
    import struct
    import zlib

    def chunk(kind, data):
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    header = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    p = tmp_path / "bomb.png"
    p.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IEND", b""))
    with pytest.raises(InputError, match="10,000,000,000 pixels is larger than the limit"):
        ImageCanvas.open(p)


def test_feature_maps_are_made_on_first_use_and_kept(astronaut):
    from assemblage import Genome
    from assemblage.canvas.image import ImageCanvas
    from assemblage.sampling import bilinear

    fresh = ImageCanvas(astronaut.rgb, astronaut.luminance)
    maps = fresh.feature_maps(48)
    assert set(maps.deferred) == {"image", "getElliptical", "getHyperbolic"}
    # a genome without curvature terminals leaves the curvature maps unmade
    Genome.from_texts(
        {"type": "image", "rotation": "x", "size": "0.5", "x": "x", "y": "y"}
    ).evaluate(fresh, 48)
    assert set(maps.deferred) == {"getElliptical", "getHyperbolic"}
    c = ((np.arange(48, dtype=np.float64) + 0.5) / 48).astype(np.float32)
    np.testing.assert_array_equal(maps["image"], bilinear(fresh.luminance, *np.meshgrid(c, c)))
    elliptical = maps["getElliptical"]
    assert maps.deferred == ("getHyperbolic",) and maps["getElliptical"] is elliptical  # once
    want = height_field_curvature(maps["image"], sigma=1.0)
    np.testing.assert_array_equal(elliptical, want[0])
    np.testing.assert_array_equal(maps["getHyperbolic"], want[1])
    assert not elliptical.flags.writeable
    assert fresh.feature_maps(48) is maps and fresh.feature_maps(49) is not maps
