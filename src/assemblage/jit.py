"""Compiled loops for the hot paths of large assemblies (numba), loaded on first use.

NumPy runs every array pass through memory; at a million objects the sampling, colour and
coverage passes are near NumPy's floor. The kernels here do the same arithmetic in one loop over
the points, with the same float32 operations in the same order, so their results are bit for bit
those of the NumPy paths they replace (the tests compare both on random inputs).

Importing numba and loading the first cached kernel costs a process one to two seconds here, more
than a kernel saves on one assembly below a million objects. So a process loads numba only when an
array of at least `JIT_LOAD_MIN` elements (a grid of 512 × 512) comes through; from then on kernels
take arrays from `JIT_MIN` elements. A one-shot command at n ≤ 511 never imports numba, and a
studio or notebook that has once assembled at n ≥ 512 uses the kernels from n = 256. Kernels never
run where numba is missing. `ASSEMBLAGE_JIT=off` turns the kernels off for a process,
`ASSEMBLAGE_JIT=on` uses them at any size (the tests use `forced`). Since the kernels' results are
the NumPy paths' to the bit, which path ran is visible only in the time taken.

    from assemblage import jit

    @jit.kernel
    def _scale(x, factor, out):  # plain Python on arrays and scalars: numba's nopython subset
        for i in range(x.shape[0]):
            out[i] = x[i] * factor

    if jit.wanted(x.size):
        _scale(x, np.float32(2), out)  # compiled (cached on disk) at its first call
    else:
        np.multiply(x, np.float32(2), out=out)

Arithmetic that several kernels share (one point's bilinear weights, say) is a `@jit.helper`
function: plain Python until the first kernel of its module compiles, which compiles it too.

In a kernel, write float32 constants as `np.float32(...)` module globals: a Python float literal
makes numba compute in float64, and the result would differ from NumPy's float32 pass.

Kernels release the GIL, so a pass whose points are independent can run in threads: `parts`
cuts its range into contiguous parts (a few per thread, at least `SPLIT_MIN` elements each),
and `split` runs a function on them at once, the calling thread and the pool's each taking the
next part as it finishes one (a thread the machine runs slower takes fewer). Each point is
computed as it would be in one pass, so the results do not depend on the number of threads.
`ASSEMBLAGE_THREADS` sets that number (default: the CPUs the process may run on, at most
`MAX_THREADS`; 1 runs every pass in the calling thread).

    def _half(start, stop):
        _scale(x[start:stop], np.float32(0.5), out[start:stop])

    jit.split(_half, jit.parts(len(x)))
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import functools
import itertools
import os
import threading

import numpy as np

__all__ = [
    "JIT_LOAD_MIN",
    "JIT_MIN",
    "MAX_THREADS",
    "PARTS_PER_THREAD",
    "SPLIT_MIN",
    "available",
    "forced",
    "helper",
    "kernel",
    "loaded",
    "parts",
    "preload",
    "preload_in_background",
    "split",
    "threads",
    "threads_forced",
    "wanted",
]

#: Smallest array (elements) that a kernel takes once numba is loaded; below it NumPy is as fast.
JIT_MIN = 1 << 16
#: Smallest array (elements) for which a process that has not loaded numba yet loads it.
JIT_LOAD_MIN = 1 << 18

#: Fewest elements of a part that `parts` cuts.
SPLIT_MIN = 1 << 15
#: Parts `parts` cuts for each thread (where the range is long enough).
PARTS_PER_THREAD = 4
#: Most threads that one pass is split over.
MAX_THREADS = 8

_lock = threading.Lock()
_available: bool | None = None
_forced: bool | None = None  # set by `forced`; else the environment decides
_preloading: threading.Thread | None = None
_threads_forced: int | None = None  # set by `threads_forced`; else the environment decides
_pool: concurrent.futures.ThreadPoolExecutor | None = None
_pool_pid: int | None = None  # the process that made `_pool` (a forked child makes its own)


def _setting() -> str:
    return os.environ.get("ASSEMBLAGE_JIT", "auto").strip().lower()


def available() -> bool:
    """Whether numba can be imported here (imports it at the first call)."""
    global _available
    if _available is None:
        with _lock:
            if _available is None:
                try:
                    import numba  # noqa: F401
                except Exception:  # missing, or broken against this NumPy: the NumPy paths
                    _available = False
                else:
                    _available = True
    return _available


def loaded() -> bool:
    """Whether this process has imported numba for the kernels already."""
    return bool(_available)


def wanted(size: int) -> bool:
    """Whether an array pass over `size` elements should use a kernel (see the module's text)."""
    mode = _forced if _forced is not None else _mode()
    if mode is False:
        return False
    if mode is None and size < (JIT_MIN if _available else JIT_LOAD_MIN):
        return False
    return available()


def _mode() -> bool | None:
    setting = _setting()
    if setting in ("0", "off", "no", "false"):
        return False
    if setting in ("1", "on", "yes", "true"):
        return True
    return None


@contextlib.contextmanager
def forced(on: bool):
    """Within the block, kernels run at every size (True) or never (False): for tests."""
    global _forced
    before, _forced = _forced, bool(on)
    try:
        yield
    finally:
        _forced = before


def threads() -> int:
    """How many threads a pass may be split over: `ASSEMBLAGE_THREADS` (a whole number ≥ 1),
    else the CPUs this process may run on; at most `MAX_THREADS`."""
    if _threads_forced is not None:
        return _threads_forced
    setting = os.environ.get("ASSEMBLAGE_THREADS", "").strip()
    if setting:
        try:
            wanted_threads = int(setting)
        except ValueError:
            wanted_threads = 0
        if wanted_threads >= 1:
            return min(wanted_threads, MAX_THREADS)
    try:
        cpus = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):  # not on Linux
        cpus = os.cpu_count() or 1
    return max(1, min(cpus, MAX_THREADS))


@contextlib.contextmanager
def threads_forced(count: int):
    """Within the block, passes are split over at most `count` threads: for tests."""
    global _threads_forced
    if count < 1:
        raise ValueError(f"threads_forced needs a count of at least 1, not {count}")
    before, _threads_forced = _threads_forced, int(count)
    try:
        yield
    finally:
        _threads_forced = before


def parts(size: int, minimum: int | None = None) -> list[tuple[int, int]]:
    """`range(size)` cut into contiguous (start, stop) parts, in order, for `split`: with more
    than one thread (`threads`), `PARTS_PER_THREAD` a thread, as few as leave each at least
    `minimum` elements (default `SPLIT_MIN`); one part (or none, for an empty range) otherwise.
    Several parts a thread let a thread that the machine runs slower take fewer of them."""
    if size <= 0:
        return []
    minimum = SPLIT_MIN if minimum is None else minimum
    count = threads()
    if count > 1:
        count = max(1, min(count * PARTS_PER_THREAD, size // max(1, minimum)))
    bounds = [size * i // count for i in range(count + 1)]
    return [(bounds[i], bounds[i + 1]) for i in range(count)]


def split(fn, ranges, *, scratch=None) -> list:
    """`fn(start, stop)` for each of `ranges` (from `parts`), at once: the calling thread and up
    to `threads() − 1` threads of a shared pool take the next part as each finishes one (`fn`
    should spend its time in kernels, which release the GIL). Returns their results in the
    parts' order; the exception of the first part that raised one is raised here, after the
    parts under way have finished (no new part starts once one has failed).

    With `scratch` (a function of no arguments), each thread makes one scratch with it at its
    first part and calls `fn(start, stop, its scratch)` for every part it takes; the result is
    then (the parts' results, the scratches made, in no particular order). A part must not
    depend on which thread, or which scratch's earlier parts, it runs after."""
    ranges = list(ranges)
    scratches: list = []
    made = threading.local()

    def run(i: int):
        if scratch is None:
            return fn(*ranges[i])
        own = getattr(made, "scratch", None)
        if own is None:
            own = made.scratch = scratch()
            scratches.append(own)
        return fn(*ranges[i], own)

    results: list = [None] * len(ranges)
    errors: list = []
    taken = itertools.count()  # next() on it is atomic: each part is taken once

    def work() -> None:
        while not errors:
            i = next(taken)
            if i >= len(ranges):
                return
            try:
                results[i] = run(i)
            except BaseException as exc:  # noqa: BLE001 - raised in the caller
                errors.append((i, exc))
                return

    helpers = min(threads(), len(ranges)) - 1
    futures = []
    if helpers > 0:
        pool = _the_pool()
        try:
            futures = [pool.submit(work) for _ in range(helpers)]
        except RuntimeError:  # the interpreter is shutting down: no new threads
            futures = []
    try:
        work()
    finally:
        for future in futures:  # one not started yet has no part left: it need not run
            if not future.cancel():
                future.result()
    if errors:
        raise min(errors, key=lambda e: e[0])[1]
    return results if scratch is None else (results, scratches)


def _the_pool() -> concurrent.futures.ThreadPoolExecutor:
    global _pool, _pool_pid
    pid = os.getpid()
    if _pool is None or _pool_pid != pid:
        with _lock:
            if _pool is None or _pool_pid != pid:
                _pool = concurrent.futures.ThreadPoolExecutor(
                    max_workers=MAX_THREADS - 1, thread_name_prefix="assemblage-split"
                )
                _pool_pid = pid
    return _pool


def kernel(fn):
    """Decorate a loop function as a kernel: compiled by numba (nopython, no GIL, cached on disk,
    NumPy's error model, no bounds checks) at its first call, which must come after `wanted`."""
    compiled = None

    @functools.wraps(fn)
    def call(*args):
        nonlocal compiled
        if compiled is None:
            with _lock:
                if compiled is None:
                    import numba

                    _compile_helpers(numba, fn.__globals__)
                    compiled = _njit(numba, fn)
        return compiled(*args)

    call.py_func = fn
    return call


def helper(fn):
    """Decorate a function that kernels of its module call (one point's arithmetic that several
    kernels share): it stays plain Python until the first of them compiles, which compiles it
    too, in its module's namespace (numba resolves a kernel's globals when it compiles it)."""
    fn._jit_helper = True
    return fn


def _compile_helpers(numba, namespace: dict) -> None:
    for name, value in list(namespace.items()):
        if getattr(value, "_jit_helper", False) and not hasattr(value, "py_func"):
            namespace[name] = _njit(numba, value)


def _njit(numba, fn):
    options = dict(nogil=True, error_model="numpy", boundscheck=False)
    try:
        return numba.njit(cache=True, **options)(fn)
    except RuntimeError:  # no writable cache folder: compile in memory only
        return numba.njit(cache=False, **options)(fn)


def preload() -> bool:
    """Import numba and load one cached kernel now (most of a process' one-time cost: the
    kernels loaded after the first take tens of milliseconds each); whether kernels are usable.
    Nothing happens where the kernels are off (`ASSEMBLAGE_JIT=off`) or numba is missing."""
    if _mode() is False or not available():
        return False
    out = np.empty(1, np.float32)
    _first(np.ones(1, np.float32), out)
    return True


def preload_in_background() -> None:
    """`preload` in a daemon thread, once per process: for a long-lived process (the studio)
    about to work at n ≥ 512, so that its first large assembly does not wait for numba."""
    global _preloading
    with _lock:
        if _preloading is not None or _mode() is False:
            return
        _preloading = threading.Thread(target=_quiet_preload, name="assemblage-jit", daemon=True)
    _preloading.start()


def _quiet_preload() -> None:
    try:
        preload()
    except Exception:  # noqa: BLE001 - a failed warm-up leaves the first real call to report it
        pass


@kernel
def _first(x, out):
    for i in range(x.shape[0]):
        out[i] = x[i]
