"""The closed function and terminal sets of the paper (§4.1), with exact NumPy semantics.

Every primitive maps finite float32 inputs to finite float32 outputs: where a result would be
non-finite the evaluator replaces it by 0. Each function also knows how to bound its output from
bounds on its inputs (interval arithmetic), so the evaluator skips the finiteness check wherever
the bounds prove it cannot fail.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

#: |b| below this makes protected division return 1.
DIVISION_EPSILON = 1e-6
#: Largest magnitude treated as safely finite in float32 (a margin below 3.4028235e38).
FLOAT32_SAFE = 1e38

Interval = tuple[float, float]


@dataclass(frozen=True)
class Function:
    """A primitive of arity >= 1.

    `apply(args, domain)` computes the result for scalar arguments (constant folding) as a
    float32 scalar. `kernel(args, out, work)` writes the result for one tile of the grid into
    `out`, an (h, n) float32 buffer; at least one argument is an (h, n) float32 array, the others
    are float32 scalars, and `work` (the evaluator's `Work`) lends scratch buffers of the tile's
    shape and the domain's window-mean table. `out` may alias an argument only when `in_place`.
    `bounds(intervals)` returns an interval enclosing every possible output.
    Two optional rules let the evaluator do less where the arguments' intervals allow it, with
    the same results: `identity(intervals)` is the index of an argument the result always equals
    (None if none), and `specialise(intervals)` a cheaper `(kernel, in_place)` (or None).
    """

    name: str
    arity: int
    apply: Callable
    kernel: Callable
    bounds: Callable[[list[Interval]], Interval]
    in_place: bool = True
    identity: Callable[[list[Interval]], int | None] | None = None
    specialise: Callable[[list[Interval]], tuple[Callable, bool] | None] | None = None


def _ufunc1(ufunc):
    def apply(args, domain):
        return ufunc(np.float32(args[0]))

    def kernel(args, out, work):
        ufunc(args[0], out=out)

    return apply, kernel


def _ufunc2(ufunc):
    def apply(args, domain):
        return ufunc(np.float32(args[0]), np.float32(args[1]))

    def kernel(args, out, work):
        ufunc(args[0], args[1], out=out)

    return apply, kernel


def _protected_div(args, domain):
    a, b = np.float32(args[0]), np.float32(args[1])
    return np.float32(1.0) if abs(b) < DIVISION_EPSILON else np.divide(a, b)


def _protected_div_kernel(args, out, work):
    a, b = args
    if np.ndim(b) == 0:
        if abs(b) < DIVISION_EPSILON:
            out.fill(1.0)
        else:
            np.divide(a, b, out=out)
        return
    small = work.mask
    np.less(np.abs(b, out=out), DIVISION_EPSILON, out=small)
    np.divide(a, b, out=out)
    if small.any():
        np.copyto(out, np.float32(1.0), where=small)


def _divide_kernel(args, out, work):
    np.divide(args[0], args[1], out=out)


def _div_specialise(intervals):
    """No |b| < DIVISION_EPSILON possible: a plain division."""
    lo, hi = intervals[1]
    return (_divide_kernel, True) if lo >= DIVISION_EPSILON or hi <= -DIVISION_EPSILON else None


def _pow(args, domain):
    return np.power(np.abs(np.float32(args[0])), np.float32(args[1]))


def _pow_kernel(args, out, work):
    a, b = args
    base = np.abs(a) if np.ndim(a) == 0 else np.abs(a, out=out)
    np.power(base, b, out=out)


def _power_kernel(args, out, work):
    np.power(args[0], args[1], out=out)


def _pow_specialise(intervals):
    """A base that is never negative needs no abs."""
    return (_power_kernel, True) if intervals[0][0] >= 0.0 else None


def _abs_identity(intervals):
    return 0 if intervals[0][0] >= 0.0 else None


def _max_identity(intervals):
    (alo, ahi), (blo, bhi) = intervals
    return 0 if alo >= bhi else 1 if blo >= ahi else None


def _min_identity(intervals):
    (alo, ahi), (blo, bhi) = intervals
    return 0 if ahi <= blo else 1 if bhi <= alo else None


def _avg(args, domain):
    return domain.window_mean(args[0], args[1])


def _avg_kernel_for(clamp_a: tuple[bool, bool], clamp_b: tuple[bool, bool]):
    """The `avg` kernel, clamping each coordinate only on the sides (low, high) where it needs.

    The window means are looked up at cell(b) · (n + 1) + cell(a) in the domain's table padded
    by a copy of its last row and column, with cell(v) = floor(clip(v · n, 0, n − 1)) in float32
    as `Domain.cell_index`; a coordinate that never exceeds 1 may skip the upper clamp, since
    floor(v · n) = n then reads the padding, equal to cell n − 1.
    """

    def kernel(args, out, work):
        a, b = args
        n = np.float32(work.n)
        index = work.index
        if work.exact_index:  # the flat index is an exact float32 integer
            if np.ndim(b) == 0:
                out.fill(work.domain.cell_index(b) * (work.n + 1))
            else:
                _cells(b, n, out, clamp_b)
                np.multiply(out, n + 1, out=out)
            if np.ndim(a) == 0:
                np.add(out, np.float32(work.domain.cell_index(a)), out=out)
            else:
                np.add(out, _cells(a, n, work.tmp, clamp_a), out=out)
            np.copyto(index, out, casting="unsafe")
            np.take(work.padded_means, index, out=out, mode="wrap")
            return
        column = work.column
        for v, idx in ((b, index), (a, column)):
            if np.ndim(v) == 0:
                idx.fill(work.domain.cell_index(v))
            else:
                np.copyto(idx, _cells(v, n, work.tmp, (True, True)), casting="unsafe")
        index *= work.n
        index += column
        np.take(work.means, index, out=out, mode="wrap")

    return kernel


_avg_kernel = _avg_kernel_for((True, True), (True, True))


def _avg_specialise(intervals):
    """Clamp a coordinate below only if it can be negative, above only if it can exceed 1."""
    (alo, ahi), (blo, bhi) = intervals
    clamps = (alo < 0.0, ahi > 1.0), (blo < 0.0, bhi > 1.0)
    return None if clamps == ((True, True), (True, True)) else (_avg_kernel_for(*clamps), False)


def _cells(v, n, out, clamp):
    """floor(clip(v * n, 0, n - 1)) into `out` (float32), clamping the sides `clamp` names."""
    np.multiply(v, n, out=out)
    if clamp[0]:
        np.maximum(out, 0, out=out)
    if clamp[1]:
        np.minimum(out, n - 1, out=out)
    return np.floor(out, out=out)


def _mul_bounds(p: Interval, q: Interval) -> Interval:
    corners = [_times(x, y) for x in p for y in q]
    return min(corners), max(corners)


def _times(x: float, y: float) -> float:
    if x == 0.0 or y == 0.0:
        return 0.0
    return x * y


def _abs_bounds(p: Interval) -> Interval:
    lo, hi = p
    if lo >= 0:
        return lo, hi
    if hi <= 0:
        return -hi, -lo
    return 0.0, max(-lo, hi)


def _div_bounds(p: Interval, q: Interval) -> Interval:
    blo, bhi = q
    amax = max(abs(p[0]), abs(p[1]))
    if blo >= DIVISION_EPSILON or bhi <= -DIVISION_EPSILON:
        bmin = min(abs(blo), abs(bhi))
        m = amax / bmin
    else:
        m = max(amax / DIVISION_EPSILON, 1.0)
    return -m, m


def _pow_bounds(p: Interval, q: Interval) -> Interval:
    alo, ahi = _abs_bounds(p)
    blo, bhi = q
    if alo == 0.0 and blo < 0:
        return 0.0, math.inf
    values = []
    for base in (alo, ahi):
        for e in (blo, bhi):
            try:
                values.append(math.pow(base, e))
            except (OverflowError, ValueError):
                values.append(math.inf)
    if alo <= 1.0 <= ahi:
        values.append(1.0)
    if blo <= 0.0 <= bhi:
        values.append(1.0)
    return 0.0, max(values)


def _exp_bounds(p: Interval) -> Interval:
    lo, hi = p
    return (math.exp(lo) if lo < 700 else math.inf), (math.exp(hi) if hi < 700 else math.inf)


def _add(p, q):
    return p[0] + q[0], p[1] + q[1]


def _sub(p, q):
    return p[0] - q[1], p[1] - q[0]


FUNCTIONS: dict[str, Function] = {
    f.name: f
    for f in (
        Function("sin", 1, *_ufunc1(np.sin), lambda i: (-1.0, 1.0)),
        Function("cos", 1, *_ufunc1(np.cos), lambda i: (-1.0, 1.0)),
        Function("atan", 1, *_ufunc1(np.arctan), lambda i: (-math.pi / 2, math.pi / 2)),
        Function(
            "max",
            2,
            *_ufunc2(np.maximum),
            lambda i: (max(i[0][0], i[1][0]), max(i[0][1], i[1][1])),
            identity=_max_identity,
        ),
        Function(
            "min",
            2,
            *_ufunc2(np.minimum),
            lambda i: (min(i[0][0], i[1][0]), min(i[0][1], i[1][1])),
            identity=_min_identity,
        ),
        Function("abs", 1, *_ufunc1(np.abs), lambda i: _abs_bounds(i[0]), identity=_abs_identity),
        Function("+", 2, *_ufunc2(np.add), lambda i: _add(i[0], i[1])),
        Function("-", 2, *_ufunc2(np.subtract), lambda i: _sub(i[0], i[1])),
        Function("*", 2, *_ufunc2(np.multiply), lambda i: _mul_bounds(i[0], i[1])),
        Function(
            "%",
            2,
            _protected_div,
            _protected_div_kernel,
            lambda i: _div_bounds(*i),
            False,
            specialise=_div_specialise,
        ),
        Function(
            "pow",
            2,
            _pow,
            _pow_kernel,
            lambda i: _pow_bounds(*i),
            False,
            specialise=_pow_specialise,
        ),
        Function("exp", 1, *_ufunc1(np.exp), lambda i: _exp_bounds(i[0])),
        Function(
            "avg", 2, _avg, _avg_kernel, lambda i: (0.0, 1.0), False, specialise=_avg_specialise
        ),
    )
}

#: Named terminals: the grid coordinates and the canvas' feature maps, all with values in [0, 1].
TERMINALS: tuple[str, ...] = ("x", "y", "image", "getelliptical", "gethyperbolic")

#: Alternative spellings accepted on input (the paper's typography), mapped to canonical names.
ALIASES: dict[str, str] = {"×": "*", "–": "-", "−": "-", "/": "%"}


def arity(token: str | float) -> int:
    """Number of children of a tree token (0 for terminals and constants)."""
    if isinstance(token, str):
        f = FUNCTIONS.get(token)
        return f.arity if f is not None else 0
    return 0


def is_bounded_finite(interval: Interval) -> bool:
    """True when every value in `interval` is a safely finite float32."""
    lo, hi = interval
    return -FLOAT32_SAFE < lo and hi < FLOAT32_SAFE
