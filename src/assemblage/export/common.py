"""What every exporter shares: errors, checks, quaternions from frames, instance order.

Shading normals and colour encoding come from `assemblage.render.shading`, as for the renderers.
"""

from __future__ import annotations

import os

import numpy as np

from assemblage import fileio, jit
from assemblage.errors import ExportError
from assemblage.errors import ExportSizeWarning as ExportSizeWarning  # re-exported
from assemblage.errors import MeshTooLargeError as MeshTooLargeError  # re-exported
from assemblage.render.shading import COLOUR_CHUNK, srgb_to_linear


def check_assemblage(assemblage) -> None:
    """Refuse what no format can hold: kinds outside the library, non-finite numbers.

    Raises
    ------
    ExportError
        Naming the array and how many objects are affected.
    """
    a = assemblage
    k = len(a.library)
    if len(a) and (a.kind.min() < 0 or a.kind.max() >= k):
        raise ExportError(
            f"the assemblage refers to object kinds outside its library of {k} objects"
        )
    names = ("position", "normal", "tangent", "angle", "scale", "colour")
    for name, finite in zip(names, _finite_sums([getattr(a, n) for n in names]), strict=True):
        if finite:
            continue
        values = getattr(a, name)
        bad = ~np.isfinite(values).all(axis=tuple(range(1, values.ndim)))
        if bad.any():
            raise ExportError(
                f"{int(bad.sum()):,} of {len(a):,} objects have a non-finite {name} "
                f"(first: object {int(np.flatnonzero(bad)[0])}); nothing was written"
            )


def _finite_sums(arrays: list[np.ndarray]) -> list[bool]:
    """Whether each array's sum is finite: one pass in the arrays' own float32 (a NaN or
    infinity makes it non-finite; so may an overflow, which only costs `check_assemblage` its
    exact search), over the distinct values of a broadcast array (an image's normals: one row
    for every object); the rows in parts, in threads at once (NumPy's sums release the GIL)."""
    arrays = [distinct(values) for values in arrays]
    size = max((len(values) for values in arrays), default=0)

    def finite(start: int, stop: int) -> list[bool]:
        found = []
        with np.errstate(over="ignore", invalid="ignore"):
            for values in arrays:
                if len(values) < size:  # a broadcast row cut to one: the first part checks it
                    values = values if start == 0 else values[:0]
                else:
                    values = values[start:stop]
                found.append(bool(np.isfinite(values.sum())))
        return found

    results = jit.split(finite, jit.parts(size, CHECK_SPLIT_MIN))
    return [all(result[i] for result in results) for i in range(len(arrays))]


#: Fewest objects a thread of the checks' sums is given.
CHECK_SPLIT_MIN = jit.SPLIT_MIN


def quaternions(frames: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotation matrices, vectorised (Shepperd's method).

    Parameters
    ----------
    frames : (k, 3, 3) float — rotations whose columns are the local axes in the world.

    Returns
    -------
    (k, 4) float32, w >= 0 (the sign is a free choice; this one is reproducible).
    """
    m = np.asarray(frames, dtype=np.float64)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    # Four candidates 4·q_i², one per component; take the largest for numerical stability.
    cand = np.stack(
        [1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], axis=1
    )
    best = np.argmax(cand, axis=1)
    big = cand[np.arange(len(m)), best]  # 4·q_best²; each row below is 4·q_best·q, normalised after
    zy, yz = m[:, 2, 1], m[:, 1, 2]
    xz, zx = m[:, 0, 2], m[:, 2, 0]
    yx, xy = m[:, 1, 0], m[:, 0, 1]
    q = np.zeros((len(m), 4))
    rows = [
        (big, yx + xy, xz + zx, zy - yz),  # x largest
        (yx + xy, big, zy + yz, xz - zx),  # y largest
        (xz + zx, zy + yz, big, yx - xy),  # z largest
        (zy - yz, xz - zx, yx - xy, big),  # w largest
    ]
    for i, comps in enumerate(rows):
        sel = best == i
        if sel.any():
            q[sel] = np.stack([c[sel] for c in comps], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q.astype(np.float32)


def instance_quaternions(assemblage) -> np.ndarray:
    """`quaternions(assemblage.frames())`, straight from the angles when every object lies flat
    on the image plane (normal +z, zero direction +x: a turn about z), which is 10× faster.

    Returns
    -------
    (k, 4) float32 unit quaternions (x, y, z, w), w >= 0.
    """
    a = assemblage
    half = flat_half_turns(a)
    if half is None:
        return quaternions(a.frames())
    cos, sin = half
    q = np.zeros((len(a), 4), np.float32)
    q[:, 2] = np.copysign(sin, cos)  # w = |cos| >= 0: (z, w) negated together where cos < 0
    q[:, 3] = np.abs(cos)
    return q


def flat_half_turns(assemblage) -> tuple[np.ndarray, np.ndarray] | None:
    """(cos, sin) of half of every object's angle, (k,) float32 each, where every object lies
    flat on the image plane (its quaternion is (0, 0, sin, cos), made w >= 0); None where some
    object does not (or there are none)."""
    a = assemblage
    if not lies_flat(a):
        return None
    return half_turns(a.angle)


def lies_flat(assemblage) -> bool:
    """Whether there are objects and every one lies flat on the image plane: normal +z, zero
    direction +x (its rotation a turn about z)."""
    a = assemblage
    return bool(len(a) and _near(a.normal, (0, 0, 1)) and _near(a.tangent, (1, 0, 0)))


def half_turns(angle: np.ndarray, out: tuple[np.ndarray, np.ndarray] | None = None):
    """(cos, sin) of half of each angle, float32 (into `out`, two arrays of its length, if
    given): per element, so a run of the angles gives that run of the whole's values."""
    half = np.asarray(angle, np.float32) * np.float32(0.5)
    if out is None:
        return np.cos(half), np.sin(half)
    return np.cos(half, out=out[0]), np.sin(half, out=out[1])


@jit.kernel
def _extremes_kernel(vectors, out):  # pragma: no cover - compiled
    """out[axis] = (min, max) of each column of (k, 3) vectors (k >= 1), in one pass."""
    for axis in range(3):
        out[axis, 0] = vectors[0, axis]
        out[axis, 1] = vectors[0, axis]
    for i in range(1, vectors.shape[0]):
        for axis in range(3):
            v = vectors[i, axis]
            if v < out[axis, 0]:
                out[axis, 0] = v
            if v > out[axis, 1]:
                out[axis, 1] = v


def distinct(values: np.ndarray) -> np.ndarray:
    """`values` with each axis along which it repeats itself (stride 0: a broadcast array, as an
    image assemblage's normals and tangents) cut to its first element: a view holding every
    distinct element of `values`, so that a check of each element checks it once."""
    values = np.asarray(values)
    cut = tuple(
        slice(0, 1) if stride == 0 and length > 1 else slice(None)
        for stride, length in zip(values.strides, values.shape, strict=True)
    )
    return values[cut]


def _near(vectors: np.ndarray, target, tolerance: float = 1e-6) -> bool:
    """Whether every (k, 3) row is within `tolerance` of `target` in each coordinate: from each
    column's extremes (float32 subtraction is monotonic, so the extremes' differences are the
    largest), without a (k, 3) temporary; of a broadcast row (stride 0), that row alone."""
    if len(vectors) > 1 and vectors.strides[0] == 0:
        vectors = vectors[:1]
    if len(vectors) and vectors.dtype == np.float32 and jit.wanted(len(vectors)):
        extremes = np.empty((3, 2), np.float32)  # finite values (`check_assemblage`)
        _extremes_kernel(vectors, extremes)
    else:
        extremes = None
    for axis, value in enumerate(target):
        if extremes is None:
            column = vectors[:, axis]
            low, high = column.min(), column.max()
        else:
            low, high = extremes[axis]
        value = np.float32(value)
        if not (high - value < tolerance and value - low < tolerance):
            return False
    return True


#: Fewest colour values (three a colour) a thread of `linear_colours` is given.
COLOUR_SPLIT_MIN = 3 * jit.SPLIT_MIN


def linear_colours(rgb) -> np.ndarray:
    """`render.shading.srgb_to_linear` of the objects' colours, bit for bit: from `jit.JIT_MIN`
    values on, the clip, the offset and the choice of the linear part in two compiled passes
    per chunk of `COLOUR_CHUNK` values around NumPy's power (its SIMD power rounds as it rounds;
    the chunks are `srgb_to_linear`'s), instead of seven NumPy passes; runs of chunks in threads
    at once (`jit.split`, from `COLOUR_SPLIT_MIN` values a thread).

    Returns
    -------
    (..., 3) float32 linear colours.
    """
    rgb = np.asarray(rgb, np.float32)
    if not jit.wanted(rgb.size):
        return srgb_to_linear(rgb)
    flat = np.ascontiguousarray(rgb).reshape(-1)
    out = np.empty(flat.shape, np.float32)

    def convert(first: int, last: int) -> None:  # chunks first … last - 1
        high = np.empty(min(COLOUR_CHUNK, flat.size), np.float32)
        for start in range(first * COLOUR_CHUNK, min(last * COLOUR_CHUNK, flat.size), COLOUR_CHUNK):
            part = flat[start : start + COLOUR_CHUNK]
            run = high[: len(part)]
            _srgb_high_kernel(part, run)
            np.power(run, _GAMMA, out=run)
            _srgb_choose_kernel(part, run, out[start : start + COLOUR_CHUNK])

    # Runs of whole chunks in threads at once (each value converted as in one pass).
    chunks = -(-flat.size // COLOUR_CHUNK)
    jit.split(convert, jit.parts(chunks, max(1, -(-COLOUR_SPLIT_MIN // COLOUR_CHUNK))))
    return out.reshape(rgb.shape)


_ZERO, _ONE = np.float32(0), np.float32(1)
_SRGB_OFFSET, _SRGB_SCALE = np.float32(0.055), np.float32(1.055)
_SRGB_KNEE, _SRGB_SLOPE, _GAMMA = np.float32(0.04045), np.float32(12.92), np.float32(2.4)


@jit.helper
def _clip01(x):  # pragma: no cover - compiled
    """np.clip(x, 0, 1) of a float32: NaN kept, -0 made +0 (as NumPy's clip makes it)."""
    if x != x:
        return x
    c = x if x > _ZERO else _ZERO
    return c if c < _ONE else _ONE


@jit.kernel
def _srgb_high_kernel(x, high):  # pragma: no cover - compiled
    """high[i] = (clip(x[i]) + 0.055) / 1.055, the power's base (float32, as NumPy's passes)."""
    for i in range(x.shape[0]):
        v = _clip01(x[i]) + _SRGB_OFFSET
        v /= _SRGB_SCALE
        high[i] = v


@jit.kernel
def _srgb_choose_kernel(x, high, out):  # pragma: no cover - compiled
    """out[i] = clip(x[i]) / 12.92 where that is <= 0.04045 (the linear part), else high[i]."""
    for i in range(x.shape[0]):
        c = _clip01(x[i])
        out[i] = c / _SRGB_SLOPE if c <= _SRGB_KNEE else high[i]


def instance_order(kind: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Instances grouped by kind: (order (n,) int, starts (k + 1,) int) with kind[order] sorted and
    kind j's instances at order[starts[j]:starts[j + 1]]."""
    small = np.uint8 if k <= 256 else np.uint16 if k <= 65536 else None
    # A stable sort of small integers is a radix sort in NumPy (linear time).
    order = np.argsort(kind.astype(small) if small else kind, kind="stable")
    starts = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(np.bincount(kind, minlength=k), out=starts[1:])
    return order, starts


def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path` (same suffix) that replaces `path` on success."""
    return fileio.atomic_path(path, error=ExportError)
