"""Bilinear sampling from a table of each cell's four corners equals the four-gather form."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage.sampling import Bilinear, corner_table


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
