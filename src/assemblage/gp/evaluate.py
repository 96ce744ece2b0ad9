"""Vectorised float32 evaluation of expression trees over an n×n grid, sharing identical subtrees.

All trees given to one `evaluate` call are merged into one DAG by hash-consing, so a subtree that
occurs many times across a population (crossover makes many) is computed once. Constant subtrees
fold to scalars; buffers are recycled as soon as their last reader has run; and interval bounds
prove most nodes finite, so the non-finite check runs only where an overflow is possible.
"""

from __future__ import annotations

import threading
from collections.abc import Mapping, Sequence

import numpy as np

from assemblage.gp.primitives import FUNCTIONS, TERMINALS, is_bounded_finite
from assemblage.gp.tree import Tree

#: Values of the feature maps on a domain that was given none (no texture or curvature).
DEFAULT_MAP_VALUES = {"image": 0.5, "getelliptical": 0.0, "gethyperbolic": 0.0}


class Domain:
    """The n×n grid trees are evaluated on, with the canvas' feature maps.

    Entry `[i, j]` lies at `x = (j + 0.5) / n`, `y = (i + 0.5) / n`.

    Parameters
    ----------
    n : grid size.
    maps : mapping of terminal name (case-insensitive: `image`, `getElliptical`,
        `getHyperbolic`) to an (n, n) array with values in [0, 1]. Missing maps take
        `DEFAULT_MAP_VALUES`.
    avg_window : side `m` of the square window, in grid cells, that `avg` averages `image` over.
    """

    def __init__(
        self, n: int, maps: Mapping[str, np.ndarray] | None = None, *, avg_window: int = 5
    ):
        if int(n) != n or n < 1:
            raise ValueError(f"grid size n must be a positive integer, got {n!r}")
        if int(avg_window) != avg_window or avg_window < 1:
            raise ValueError(f"avg window must be a positive integer, got {avg_window!r}")
        self.n = n = int(n)
        self.avg_window = int(avg_window)
        centres = ((np.arange(n, dtype=np.float64) + 0.5) / n).astype(np.float32)
        arrays = {
            "x": np.ascontiguousarray(np.broadcast_to(centres[None, :], (n, n))),
            "y": np.ascontiguousarray(np.broadcast_to(centres[:, None], (n, n))),
        }
        given = {k.lower(): v for k, v in (maps or {}).items()}
        unknown = set(given) - set(DEFAULT_MAP_VALUES)
        if unknown:
            raise ValueError(f"unknown feature maps: {', '.join(sorted(unknown))}")
        for name, default in DEFAULT_MAP_VALUES.items():
            if name in given:
                m = np.asarray(given[name], dtype=np.float32)
                if m.shape != (n, n):
                    raise ValueError(f"feature map {name!r} has shape {m.shape}, expected {(n, n)}")
                arrays[name] = np.clip(np.nan_to_num(m, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
            else:
                arrays[name] = np.full((n, n), default, dtype=np.float32)
        for a in arrays.values():
            a.flags.writeable = False
        self._arrays = arrays
        self._window_means: np.ndarray | None = None
        self._scratch = threading.local()

    def terminal(self, name: str) -> np.ndarray:
        """The (n, n) float32 array of a named terminal (read-only)."""
        return self._arrays[name]

    @property
    def window_means(self) -> np.ndarray:
        """(n, n) float32: mean of `image` over the m×m window centred on each cell, clipped."""
        if self._window_means is None:
            n, m = self.n, self.avg_window
            sat = np.zeros((n + 1, n + 1), dtype=np.float64)
            np.cumsum(
                np.cumsum(self._arrays["image"], axis=0, dtype=np.float64), axis=1, out=sat[1:, 1:]
            )
            idx = np.arange(n)
            lo = np.clip(idx - m // 2, 0, n)
            hi = np.clip(idx - m // 2 + m, 0, n)
            total = sat[hi][:, hi] - sat[lo][:, hi] - sat[hi][:, lo] + sat[lo][:, lo]
            count = np.outer(hi - lo, hi - lo)
            # Differences of running sums leave tiny negative means on black areas (-6e-12 seen
            # at n = 1024), which `pow(0, avg)` would turn into inf: clip to the map's range.
            self._window_means = np.clip(total / count, 0.0, 1.0).astype(np.float32)
            self._window_means.flags.writeable = False
        return self._window_means

    def cell_index(self, v):
        """Grid cell index of coordinate(s) `v`, clamped into the square: floor(v·n) in [0, n−1]."""
        if np.ndim(v) == 0:  # the same float32 arithmetic as the array path below
            return int(min(max(float(np.float32(v) * np.float32(self.n)), 0.0), self.n - 1))
        return np.clip(np.multiply(v, np.float32(self.n)), 0, self.n - 1).astype(np.intp)

    def window_mean(self, a, b, out=None):
        """`avg(a, b)`: the window mean of `image` around the point (x = a, y = b).

        With `out` (an (n, n) float32 buffer that may alias `a` or `b`) the result is written there.
        """
        means = self.window_means
        if out is None:
            return np.float32(means[self.cell_index(b), self.cell_index(a)])
        if np.ndim(a) == 0 and np.ndim(b) == 0:
            out.fill(means[self.cell_index(b), self.cell_index(a)])
            return out
        # Persistent per-thread scratch: fresh multi-megabyte temporaries cost more in page
        # faults than the arithmetic itself.
        scratch = getattr(self._scratch, "buffers", None)
        if scratch is None:
            scratch = self._scratch.buffers = (
                np.zeros(out.shape, np.float32),
                np.zeros(out.shape, np.intp),
                np.zeros(out.shape, np.intp),
            )
        f, flat, col = scratch
        top = np.float32(self.n - 1)
        for v, idx in ((a, col), (b, flat)):
            np.multiply(v, np.float32(self.n), out=f)
            np.maximum(f, 0, out=f)
            np.minimum(f, top, out=f)
            np.copyto(idx, f, casting="unsafe")  # truncation = floor for non-negative values
        flat *= self.n
        flat += col
        np.take(means.ravel(), flat, out=out, mode="wrap")
        return out


def evaluate(trees: Tree | Sequence[Tree], domain: Domain, *, stats: dict | None = None):
    """Evaluate one tree or many over `domain`.

    Returns
    -------
    (n, n) float32 array for one tree, or a list of them (one per tree, each a fresh array the
    caller owns). Every value is finite.

    If `stats` is a dict it receives `nodes` (total nodes of all trees), `unique` (distinct
    subtrees after merging) and `computed` (array operations actually run).
    """
    single = isinstance(trees, Tree)
    tree_list = [trees] if single else list(trees)
    with np.errstate(all="ignore"):
        results = _evaluate_dag(tree_list, domain, stats)
    return results[0] if single else results


def _evaluate_dag(trees: list[Tree], domain: Domain, stats: dict | None) -> list[np.ndarray]:
    # 1. Merge all trees into one DAG of unique subtrees; ids are in topological order.
    index: dict[tuple, int] = {}
    tokens: list = []
    children: list[tuple[int, ...]] = []
    roots: list[int] = []
    for tree in trees:
        stack: list[int] = []
        for token in reversed(tree.tokens):
            f = FUNCTIONS.get(token) if isinstance(token, str) else None
            if f is None:
                key = (token, ())
            else:
                kids = tuple(stack.pop() for _ in range(f.arity))
                key = (token, kids)
            node = index.get(key)
            if node is None:
                node = index[key] = len(tokens)
                tokens.append(token)
                children.append(key[1])
            stack.append(node)
        roots.append(stack.pop())

    count = len(tokens)
    refs = [0] * count
    for kids in children:
        for k in kids:
            refs[k] += 1
    for r in roots:
        refs[r] += 1 << 30  # roots are never released

    # 2. Compute each node once, folding constants and recycling buffers.
    n = domain.n
    values: list = [None] * count
    bounds: list = [None] * count
    owned = [False] * count  # whether values[i] is a buffer this call may recycle
    pool: list[np.ndarray] = []
    computed = 0
    for i in range(count):
        token = tokens[i]
        kids = children[i]
        if not isinstance(token, str):
            v = np.float32(token)  # beyond float32's range -> inf -> 0, as any non-finite value
            v = v if np.isfinite(v) else np.float32(0.0)
            values[i], bounds[i] = v, (float(v), float(v))
            continue
        f = FUNCTIONS.get(token)
        if f is None:
            values[i], bounds[i] = domain.terminal(token), (0.0, 1.0)
            continue
        args = [values[k] for k in kids]
        interval = f.bounds([bounds[k] for k in kids])
        if all(np.ndim(a) == 0 for a in args):
            v = np.float32(f.apply(args, None, domain))
            if not np.isfinite(v):
                v = np.float32(0.0)
            values[i], bounds[i] = v, (float(v), float(v))
        else:
            out = None
            for k in kids:
                if owned[k] and refs[k] == kids.count(k):
                    out = values[k]
                    owned[k] = False
                    break
            if out is None:
                out = pool.pop() if pool else np.zeros((n, n), dtype=np.float32)
            v = f.apply(args, out, domain)
            computed += 1
            if not is_bounded_finite(interval):
                finite = np.isfinite(v)
                if not finite.all():
                    v[~finite] = 0.0
                interval = (-np.inf, np.inf)
            values[i], bounds[i], owned[i] = v, interval, True
        for k in kids:
            refs[k] -= 1
            if refs[k] == 0:
                if owned[k]:
                    pool.append(values[k])
                    owned[k] = False
                values[k] = None

    # 3. Hand each tree its own array.
    results = []
    claimed: set[int] = set()
    for r in roots:
        v = values[r]
        if np.ndim(v) == 0:
            results.append(np.full((n, n), v, dtype=np.float32))
        elif owned[r] and r not in claimed:
            claimed.add(r)
            results.append(v)
        else:
            results.append(np.array(v, dtype=np.float32, copy=True))
    if stats is not None:
        stats["nodes"] = sum(t.size for t in trees)
        stats["unique"] = count
        stats["computed"] = computed
    return results


__all__ = ["Domain", "evaluate", "TERMINALS"]
