"""Arrays carved out of one block: the shapes and dtypes asked for, C-contiguous, apart, aligned."""

from __future__ import annotations

import gc

import numpy as np
import pytest

from assemblage.blocks import HUGE_PAGE, LINE, MIN_BYTES, carve


@pytest.mark.parametrize("count", [0, 1, 1000, 1 << 20, (1 << 20) + 3])
def test_carved_arrays_have_their_shapes_and_do_not_overlap(count):
    specs = (((count,), np.int32), ((count, 3), np.float32), ((count, 2), np.float64))
    arrays = carve(*specs)
    for array, (shape, dtype) in zip(arrays, specs, strict=True):
        assert array.shape == shape and array.dtype == dtype and array.flags.c_contiguous
        assert array.flags.writeable
    for i, array in enumerate(arrays):
        array[...] = i + 1
    for i, array in enumerate(arrays):
        assert (array == i + 1).all()  # no array wrote over another


def test_large_totals_share_one_block_on_a_huge_page():
    k = MIN_BYTES // 12 + 1
    first, second = carve(((k, 3), np.float32), ((k,), np.int32))
    assert first.base is not None and first.base is second.base
    assert first.ctypes.data % HUGE_PAGE == 0
    assert second.ctypes.data % LINE == 0
    assert second.ctypes.data >= first.ctypes.data + first.nbytes


def test_small_totals_are_arrays_of_their_own():
    first, second = carve(((100, 3), np.float32), ((100,), np.int32))
    assert first.base is None and second.base is None


def test_an_array_keeps_its_block_alive():
    k = MIN_BYTES // 4
    first, second = carve(((k,), np.float32), ((k,), np.float32))
    second[:] = 7
    del first
    gc.collect()
    assert (second == 7).all()
