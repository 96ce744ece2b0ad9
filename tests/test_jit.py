"""The compiled-kernel switch: which sizes take a kernel, and a kernel's result."""

import numpy as np
import pytest

from assemblage import jit

TWO = np.float32(2.5)


@jit.kernel
def _scaled(x, out):
    for i in range(x.shape[0]):
        out[i] = x[i] * TWO


def test_small_arrays_stay_in_numpy_and_large_ones_take_kernels(monkeypatch):
    monkeypatch.delenv("ASSEMBLAGE_JIT", raising=False)
    assert not jit.wanted(jit.JIT_MIN - 1)
    assert jit.wanted(jit.JIT_MIN) == jit.available()
    with jit.forced(True):
        assert jit.wanted(1) == jit.available()
    with jit.forced(False):
        assert not jit.wanted(10 * jit.JIT_MIN)


@pytest.mark.parametrize(("setting", "small", "large"), [("off", False, False), ("on", True, True)])
def test_environment_turns_kernels_off_or_on(monkeypatch, setting, small, large):
    monkeypatch.setenv("ASSEMBLAGE_JIT", setting)
    assert jit.wanted(1) == (small and jit.available())
    assert jit.wanted(jit.JIT_MIN) == (large and jit.available())


def test_kernel_computes_in_float32_like_numpy():
    x = np.random.default_rng(0).random(1000, dtype=np.float32)
    out = np.empty_like(x)
    _scaled(x, out)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, x * TWO)
    _scaled.py_func(x, out)  # the plain function is kept for reading and debugging
    np.testing.assert_array_equal(out, x * TWO)
