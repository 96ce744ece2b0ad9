"""Sorted-table search with a bucket index: `np.searchsorted(values, x, "right")`, exactly, at a
few array operations per query instead of a binary search through the whole table.

The query range is cut into buckets of width 1 / `scale` (a power of two, so that `x · scale`
and every bucket edge are exact). A bucket that holds at most one distinct table value keeps
that value and the two answers on either side of it, so its queries need one comparison; the
queries of the few buckets that hold more (and any outside the range) are answered by
`np.searchsorted` itself. Placement's surface table asks two such searches per grid point
(`placement.locate_surface`).
"""

from __future__ import annotations

import numpy as np


class BucketSearch:
    """`right(x)` ≡ `np.searchsorted(values, x, "right")` for a fixed non-decreasing table.

    Parameters
    ----------
    values : (m,) float, non-decreasing (ValueError otherwise: a binary search over an unsorted
        table has no order-independent answer to reproduce).
    top : queries are expected in [0, top]; others (below 0, above, NaN) are answered by
        `np.searchsorted`, as are those of buckets with several distinct values.
    per_unit : buckets per unit of x (rounded up to a power of two).
    """

    def __init__(self, values, top: float, per_unit: float):
        values = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
        if len(values) > 1 and not (values[1:] >= values[:-1]).all():
            raise ValueError("BucketSearch needs a non-decreasing table")
        if np.isnan(values).any():
            raise ValueError("BucketSearch needs a table without NaN")
        self.values = values
        self.scale = float(2.0 ** int(np.ceil(np.log2(max(per_unit, 1.0)))))
        self.buckets = int(np.ceil(max(float(top), 0.0) * self.scale)) + 1
        # the table is sorted: its distinct values are where it steps (as `np.unique` finds
        # them), and how many table values are ≤ each is where the next one starts
        m = len(values)
        step = np.ones(m, dtype=bool)
        np.not_equal(values[1:], values[:-1], out=step[1:])
        starts = np.flatnonzero(step)
        distinct = values[starts]
        # the distinct values below each bucket edge b / scale (`np.searchsorted(distinct,
        # edges, "left")`): the bucket of a value is floor(value · scale), exact for a power of
        # two, and value < b / scale where it is below b (−1 before the first bucket,
        # `buckets` past the last; clipped first, so that no product overflows)
        near = np.clip(distinct, -1.0, self.buckets / self.scale)
        bucket = np.clip(np.floor(near * self.scale), -1, self.buckets).astype(np.int64)
        first = np.cumsum(np.bincount(bucket + 1, minlength=self.buckets + 2))[: self.buckets + 1]
        held = first[1:] - first[:-1]  # distinct values in each bucket
        at = np.minimum(first[:-1], max(len(distinct) - 1, 0))
        value = distinct[at] if len(distinct) else np.zeros(self.buckets)
        #: per bucket: its one distinct value (+inf where it holds none, NaN where several), and
        #: how many table values are ≤ any query of the bucket below / at or above that value
        self.threshold = np.where(held == 0, np.inf, np.where(held == 1, value, np.nan))
        self.below = np.append(starts, m)[first[:-1]]
        self.above = (
            np.append(starts[1:], m)[at] if len(distinct) else np.zeros(self.buckets, np.int64)
        )

    def arrays(self) -> tuple:
        """What a compiled search reads: (scale, buckets, threshold, below, above, values)."""
        return (self.scale, self.buckets, self.threshold, self.below, self.above, self.values)

    def right(self, x: np.ndarray) -> np.ndarray:
        """(k,) int64: for each query, how many table values are ≤ it."""
        x = np.asarray(x, dtype=np.float64).reshape(-1)
        if not len(x):
            return np.zeros(0, dtype=np.int64)
        b = np.floor(x * self.scale)
        lo, hi = b.min(), b.max()  # NaN: neither comparison holds
        inside = None if lo >= 0 and hi < self.buckets else (b >= 0) & (b < self.buckets)
        bucket = (b if inside is None else np.where(inside, b, 0)).astype(np.int64)
        t = np.take(self.threshold, bucket)
        out = np.where(x >= t, np.take(self.above, bucket), np.take(self.below, bucket))
        rest = np.isnan(t) if inside is None else np.isnan(t) | ~inside
        if rest.any():
            at = np.flatnonzero(rest)
            out[at] = np.searchsorted(self.values, x[at], "right")
        return out
