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
    monkeypatch.setattr(jit, "_available", None)  # a process that has not loaded numba yet
    assert not jit.wanted(jit.JIT_MIN)
    assert not jit.wanted(jit.JIT_LOAD_MIN - 1)
    assert not jit.loaded()
    assert jit.wanted(jit.JIT_LOAD_MIN) == jit.available()  # loads it
    assert jit.loaded() == jit.available()
    assert not jit.wanted(jit.JIT_MIN - 1)
    assert jit.wanted(jit.JIT_MIN) == jit.available()  # once loaded, from the smaller size
    with jit.forced(True):
        assert jit.wanted(1) == jit.available()
    with jit.forced(False):
        assert not jit.wanted(10 * jit.JIT_MIN)


@pytest.mark.parametrize(("setting", "small", "large"), [("off", False, False), ("on", True, True)])
def test_environment_turns_kernels_off_or_on(monkeypatch, setting, small, large):
    monkeypatch.setenv("ASSEMBLAGE_JIT", setting)
    assert jit.wanted(1) == (small and jit.available())
    assert jit.wanted(jit.JIT_LOAD_MIN) == (large and jit.available())


def test_kernel_computes_in_float32_like_numpy():
    x = np.random.default_rng(0).random(1000, dtype=np.float32)
    out = np.empty_like(x)
    _scaled(x, out)
    assert out.dtype == np.float32
    np.testing.assert_array_equal(out, x * TWO)
    _scaled.py_func(x, out)  # the plain function is kept for reading and debugging
    np.testing.assert_array_equal(out, x * TWO)


def test_a_small_one_shot_command_never_imports_numba(tmp_path):
    """An export at n = 256 in a fresh process stays in NumPy: numba's import would cost it more
    than the kernels save."""
    import subprocess
    import sys

    script = (
        "import sys\n"
        "from assemblage import Genome, ImageCanvas\n"
        "from assemblage.assemble import assemble\n"
        "from assemblage.defaults import bundled_image\n"
        "from assemblage.export import export\n"
        "g = Genome.from_texts({'type': 'x', 'rotation': 'y', 'size': '1', 'x': 'x', 'y': 'y'})\n"
        "a = assemble(g, ImageCanvas.open(bundled_image()), None, 256)\n"
        f"export(a, {str(tmp_path / 'a.glb')!r})\n"
        "assert len(a) == 65536, len(a)\n"
        "print('numba' in sys.modules)\n"
    )
    env = {k: v for k, v in __import__("os").environ.items() if k != "ASSEMBLAGE_JIT"}
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "False"


def test_preload_makes_kernels_ready_and_runs_once(monkeypatch):
    monkeypatch.delenv("ASSEMBLAGE_JIT", raising=False)
    assert jit.preload() == jit.available()
    jit.preload_in_background()
    first = jit._preloading
    jit.preload_in_background()  # a second call starts nothing new
    assert jit._preloading is first
    if first is not None:
        first.join(timeout=120)
        assert not first.is_alive()


def test_preload_does_nothing_with_kernels_off(monkeypatch):
    monkeypatch.setenv("ASSEMBLAGE_JIT", "off")
    assert jit.preload() is False
