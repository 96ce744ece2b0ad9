"""Bilinear sampling from a table of each cell's four corners equals the four-gather form."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage.sampling import CHUNK, Bilinear, corner_table


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (6, 1), (5, 8), (64, 33)])
@pytest.mark.parametrize("channels", [(), (3,)])
def test_corner_table_samples_bit_identical(shape, channels):
    rng = np.random.default_rng(sum(shape))
    values = rng.random((*shape, *channels), dtype=np.float32)
    u = np.concatenate([rng.random(500, dtype=np.float32), [0, 1, 0, 1]]).astype(np.float32)
    v = np.concatenate([rng.random(500, dtype=np.float32), [0, 0, 1, 1]]).astype(np.float32)
    at = Bilinear(shape, u, v)
    table = corner_table(values)
    np.testing.assert_array_equal(at.from_table(table).reshape(at(values).shape), at(values))


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (6, 1), (2, 2), (5, 8), (64, 33)])
@pytest.mark.parametrize("channels", [(), (3,)])
def test_grid_sampling_is_bit_identical_to_sampling_each_point(shape, channels):
    from assemblage.sampling import bilinear, bilinear_grid

    rng = np.random.default_rng(sum(shape) + len(channels))
    values = rng.random((*shape, *channels), dtype=np.float32)
    for n in (1, 3, 17, 128):
        c = ((np.arange(n, dtype=np.float64) + 0.5) / n).astype(np.float32)
        got = bilinear_grid(values, c, c)
        want = bilinear(values, *np.meshgrid(c, c))
        assert got.shape == want.shape == (n, n, *channels) and got.dtype == np.float32
        np.testing.assert_array_equal(got, want)
    # columns and rows of different lengths, beyond the square too (clamped to the border)
    u = np.concatenate([rng.random(40, dtype=np.float32) * 1.4 - 0.2, [0, 1]]).astype(np.float32)
    v = np.concatenate([rng.random(25, dtype=np.float32), [0, 1]]).astype(np.float32)
    np.testing.assert_array_equal(bilinear_grid(values, u, v), bilinear(values, *np.meshgrid(u, v)))


def _reference(values, u, v):
    """Bilinear sampling of every point at once: the formula `Bilinear` computes chunk by chunk."""
    h, w = values.shape[:2]
    fx = np.clip(u * np.float32(w) - np.float32(0.5), 0, w - 1).astype(np.float32)
    fy = np.clip(v * np.float32(h) - np.float32(0.5), 0, h - 1).astype(np.float32)
    x0 = np.minimum(fx.astype(np.int32), max(w - 2, 0))
    y0 = np.minimum(fy.astype(np.int32), max(h - 2, 0))
    x1, y1 = x0 + (1 if w > 1 else 0), y0 + (1 if h > 1 else 0)
    tx, ty = fx - x0.astype(np.float32), fy - y0.astype(np.float32)
    if values.ndim == 3:
        tx, ty = tx[:, None], ty[:, None]
    values = values.astype(np.float32)
    top = values[y0, x0] + (values[y0, x1] - values[y0, x0]) * tx
    bottom = values[y1, x0] + (values[y1, x1] - values[y1, x0]) * tx
    return top + (bottom - top) * ty


@pytest.mark.parametrize("count", [0, 1, CHUNK - 1, CHUNK, 2 * CHUNK + 17])
def test_chunked_sampling_equals_sampling_all_points_at_once(count):
    rng = np.random.default_rng(count)
    shape = (37, 52)
    u = (rng.random(count, dtype=np.float32) * 1.3 - 0.15).astype(np.float32)
    v = (rng.random(count, dtype=np.float32) * 1.3 - 0.15).astype(np.float32)
    maps = [rng.random(shape, dtype=np.float32) for _ in range(3)]
    rgb = rng.random((*shape, 3), dtype=np.float32)
    at = Bilinear(shape, u, v)
    for got, values in zip(at.sample(*maps), maps, strict=True):
        np.testing.assert_array_equal(got, _reference(values, u, v))
        np.testing.assert_array_equal(at(values), got)
    np.testing.assert_array_equal(at(rgb), _reference(rgb, u, v))
    np.testing.assert_array_equal(at.from_table(corner_table(rgb)), _reference(rgb, u, v))
    # the points' own shape is kept
    grid = Bilinear(shape, u[: count // 2 * 2].reshape(2, -1), v[: count // 2 * 2].reshape(2, -1))
    assert grid(rgb).shape == (2, count // 2, 3)
    with pytest.raises(ValueError, match="does not match"):
        at.sample(maps[0][:-1])
