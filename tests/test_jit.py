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


def test_parts_cover_the_range_in_order_a_few_per_thread():
    with jit.threads_forced(3):
        assert jit.parts(0) == []
        assert jit.parts(10, minimum=100) == [(0, 10)]
        assert jit.parts(250, minimum=100) == [(0, 125), (125, 250)]
        ranges = jit.parts(10**6, minimum=100)
        assert len(ranges) == 3 * jit.PARTS_PER_THREAD
        assert ranges[0][0] == 0 and ranges[-1][1] == 10**6
        assert all(a[1] == b[0] for a, b in zip(ranges, ranges[1:], strict=False))
        assert max(b - a for a, b in ranges) - min(b - a for a, b in ranges) <= 1
    with jit.threads_forced(1):
        assert jit.parts(10**7) == [(0, 10**7)]


def test_threads_from_the_environment(monkeypatch):
    monkeypatch.setenv("ASSEMBLAGE_THREADS", "3")
    assert jit.threads() == 3
    monkeypatch.setenv("ASSEMBLAGE_THREADS", "1000")
    assert jit.threads() == jit.MAX_THREADS
    for bad in ("0", "-2", "many", ""):
        monkeypatch.setenv("ASSEMBLAGE_THREADS", bad)
        assert 1 <= jit.threads() <= jit.MAX_THREADS  # the machine's own count
    with pytest.raises(ValueError, match="at least 1"):
        with jit.threads_forced(0):
            pass


def test_split_runs_every_part_at_once_and_keeps_their_order():
    import threading
    import time

    x = np.random.default_rng(1).random(300_001, dtype=np.float32)
    out = np.zeros_like(x)
    seen = set()

    def half(start, stop):
        seen.add(threading.get_ident())
        _scaled(x[start:stop], out[start:stop])
        time.sleep(0.01)  # long enough for the pool's threads to take parts too
        return start, stop

    with jit.threads_forced(4):
        ranges = jit.parts(x.size, minimum=1000)
        assert jit.split(half, ranges) == ranges
    np.testing.assert_array_equal(out, x * TWO)
    assert len(seen) > 1 and threading.get_ident() in seen  # the caller takes parts too


def test_split_raises_the_first_error_once_the_parts_under_way_are_done():
    import time

    started, finished = [], []

    def part(start, stop):
        started.append(start)
        if start in (0, 3):
            time.sleep(0.02)
            raise ValueError(f"part {start} failed")
        time.sleep(0.05)
        finished.append(start)

    with jit.threads_forced(2):
        with pytest.raises(ValueError, match="part 0 failed"):
            jit.split(part, [(i, i + 1) for i in range(40)])
    assert sorted(finished) == sorted(s for s in started if s not in (0, 3))
    assert len(started) < 40  # no new part once one has failed


def test_a_forked_child_splits_in_a_pool_of_its_own():
    """A process forked after the pool started (a render worker, say) must not wait on the
    parent's threads, which it does not have."""
    import multiprocessing

    jit.split(lambda a, b: None, [(0, 1), (1, 2)])  # the parent's pool exists
    context = multiprocessing.get_context("fork")
    with context.Pool(1) as pool:
        result = pool.apply_async(_split_in_child).get(timeout=60)
    assert result == [0, 1, 2]


def _split_in_child():
    return jit.split(lambda a, b: a, [(0, 1), (1, 2), (2, 3)])


def test_a_slow_thread_takes_fewer_parts():
    """Parts go to whichever thread is free: where one thread is held up, the others take the
    rest instead of waiting for it."""
    import threading
    import time

    taken: dict[int, int] = {}
    first = threading.Event()

    def part(start, stop):
        me = threading.get_ident()
        taken[me] = taken.get(me, 0) + 1
        if start == 0:
            first.set()
            time.sleep(0.5)  # held up
        else:
            first.wait()
        return start

    with jit.threads_forced(2):
        ranges = [(i, i + 1) for i in range(20)]
        assert jit.split(part, ranges) == list(range(20))
    assert sorted(taken.values()) == [1, 19]


def test_split_gives_each_thread_one_scratch():
    import threading

    def part(start, stop, scratch):
        scratch.append((start, threading.get_ident()))
        return start

    with jit.threads_forced(3):
        results, scratches = jit.split(part, [(i, i + 1) for i in range(30)], scratch=list)
    assert results == list(range(30))
    assert 1 <= len(scratches) <= 3
    assert sorted(s for scratch in scratches for s, _ in scratch) == list(range(30))
    for scratch in scratches:  # one thread's parts each
        assert len({thread for _, thread in scratch}) == 1


def test_a_split_does_not_wait_for_pool_threads_busy_elsewhere():
    """Where the pool's threads are all taken by other splits' long parts, a split whose own
    parts the caller has done returns before them."""
    import threading
    import time

    release, done = threading.Event(), []

    def hold(start, stop):
        release.wait(60)
        done.append(start)

    with jit.threads_forced(jit.MAX_THREADS):
        busy = threading.Thread(target=jit.split, args=(hold, [(i, i + 1) for i in range(40)]))
        busy.start()
        time.sleep(0.2)  # the pool's threads now wait in `hold`
        ours: list = []
        parts = [(0, 1), (1, 2), (2, 3)]
        mine = threading.Thread(target=lambda: ours.append(jit.split(lambda a, b: a, parts)))
        try:
            mine.start()
            mine.join(20)
            assert ours == [[0, 1, 2]]  # returned while the other split's parts hold the pool
            assert not done
        finally:
            release.set()
            busy.join()
            mine.join()
