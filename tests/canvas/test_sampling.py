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
