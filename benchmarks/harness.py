"""Shared helpers of the benchmarks: wall-clock timing, robust statistics and target checks.

Each `bench_*.py` module exposes `main()`, which prints its tables and returns the list of
`Check`s it made; `run.py` counts them. Timings use `time.perf_counter` with a garbage collection
before every measured call, and are summarised by medians (the machine may be noisy).
"""

from __future__ import annotations

import gc
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TypeVar

T = TypeVar("T")


@dataclass(frozen=True)
class Check:
    """One benchmark target: a one-line description and whether it was met."""

    label: str
    passed: bool

    @property
    def verdict(self) -> str:
        return "PASS" if self.passed else "FAIL"

    def line(self) -> str:
        return f"  {self.verdict}  {self.label}"


def timed(fn: Callable[[], T]) -> tuple[T, float]:
    """(result, wall-clock seconds) of one call of `fn`, after a garbage collection."""
    gc.collect()
    start = time.perf_counter()
    result = fn()
    return result, time.perf_counter() - start


def seconds(fn: Callable[[], object]) -> float:
    """Wall-clock seconds of one call of `fn` (its result is released after the clock stops)."""
    return timed(fn)[1]


def median(values: Sequence[float]) -> float:
    return statistics.median(values)


def percentile(values: Sequence[float], q: float) -> float:
    """The q-th percentile (0-100) of `values`, linearly interpolated."""
    ordered = sorted(values)
    if len(ordered) == 1:
        return ordered[0]
    pos = (len(ordered) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(ordered) - 1)
    return ordered[lo] + (ordered[hi] - ordered[lo]) * (pos - lo)


def table(
    headers: Sequence[str], rows: Sequence[Sequence[object]], *, left: int = 0, indent: str = "  "
) -> str:
    """A plain-text table: the first `left` columns left-aligned, the others right-aligned."""
    cells = [[str(h) for h in headers]] + [[str(c) for c in row] for row in rows]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]

    def cell(i: int, text: str) -> str:
        return text.ljust(widths[i]) if i < left else text.rjust(widths[i])

    lines = [indent + "  ".join(cell(i, c) for i, c in enumerate(r)) for r in cells]
    lines.insert(1, indent + "  ".join("-" * w for w in widths))
    return "\n".join(lines)
