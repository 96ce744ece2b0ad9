"""Vectorised float32 evaluation of expression trees over an n×n grid, in bounded memory.

All trees given to one `evaluate` call are merged into one DAG by hash-consing, so a subtree that
occurs many times across a population (crossover makes many) is computed once. Constant subtrees
fold to scalars, and interval bounds prove most nodes finite, so the non-finite check runs only
where an overflow is possible (they also let `abs`, `max`, `min`, `%`, `pow` and `avg` skip
work that cannot change a value). The DAG is compiled into a `Program`: its array operations in
order, each writing into a buffer that is reused once its value has been read for the last time.
Values of x alone or y alone are computed once on one row or column; the rest runs over blocks
of grid rows: a block's buffers stay in the processor's cache, and the peak memory, estimated
before evaluating, stays within a budget (`default_memory_budget()`, or
`$ASSEMBLAGE_GP_MEMORY_MB`): a genome that would need more is refused with a `GenomeError`.
Results are those of a plain walker (one NumPy call per node, non-finite values zeroed after
each): bit for bit on the tests' corpus of random, bred and edge-value trees.
"""

from __future__ import annotations

import math
import os
import threading
from collections import OrderedDict
from collections.abc import Mapping, Sequence

import numpy as np

from assemblage import jit
from assemblage.errors import GenomeError
from assemblage.gp.primitives import FUNCTIONS, TERMINALS, is_bounded_finite
from assemblage.gp.tree import Tree

#: What a value varies with: nothing (a constant), x alone, y alone, or both (the whole grid).
CONSTANT, COLUMN, ROW, FULL = range(4)

#: Values of the feature maps on a domain that was given none (no texture or curvature).
DEFAULT_MAP_VALUES = {"image": 0.5, "getelliptical": 0.0, "gethyperbolic": 0.0}

#: Memory one evaluation may allocate (results included) unless told otherwise, in bytes.
DEFAULT_MEMORY_BUDGET = 1024 * 2**20
#: Environment variable that overrides `DEFAULT_MEMORY_BUDGET`, in MiB.
BUDGET_VARIABLE = "ASSEMBLAGE_GP_MEMORY_MB"
#: Row blocks aim at buffers of about this many bytes in all (a processor cache)...
BLOCK_BYTES = 1 * 2**20
#: ...but at least this many cells per operation, so that a NumPy call's overhead stays small...
MIN_BLOCK_CELLS = 16384
#: ...and never more than this many bytes of buffers, however many values are live at once.
MAX_BLOCK_BYTES = 128 * 2**20
#: With more buffers than this live at once, shared one-operation values are recomputed instead.
REMATERIALISE_ABOVE = 64
#: Python objects per node of the compiled program and per buffer, in bytes (measured: ~600).
BOOKKEEPING_BYTES = 1024
#: avg computes flat table indices in float32 while they stay below this (exact integers).
EXACT_INDEX_LIMIT = 1 << 24
#: Domains kept by `shared_domain` (each holds a few n×n maps and the window-mean table).
DOMAIN_CACHE_SIZE = 4
#: Distinct constants whose float32 value `Program` keeps (trees draw constants of three
#: decimals, a thousand values; the limit bounds what parsed trees may add).
FOLDED_CONSTANTS = 1 << 16
_FOLDED: dict[float, np.float32] = {}


def default_memory_budget() -> int:
    """Bytes one evaluation may allocate: `$ASSEMBLAGE_GP_MEMORY_MB` MiB, else 1 GiB."""
    value = os.environ.get(BUDGET_VARIABLE, "").strip()
    if not value:
        return DEFAULT_MEMORY_BUDGET
    try:
        mib = float(value)
    except ValueError:
        mib = -1.0
    if not mib > 0:
        raise GenomeError(f"${BUDGET_VARIABLE} must be a positive number of MiB, got {value!r}")
    return int(mib * 2**20)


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
        maps = maps if maps is not None else {}
        keys = {k.lower(): k for k in maps}
        unknown = set(keys) - set(DEFAULT_MAP_VALUES)
        if unknown:
            raise ValueError(f"unknown feature maps: {', '.join(sorted(unknown))}")
        # maps a lazy mapping has not made yet (`canvas.base.FeatureMaps.deferred`) are read
        # when a tree first reads their terminal; the others are checked now
        deferred = {k.lower() for k in getattr(maps, "deferred", ())}
        self._pending = {name: (maps, keys[name]) for name in deferred if name in keys}
        self._lock = threading.Lock()
        for name, default in DEFAULT_MAP_VALUES.items():
            if name in self._pending:
                continue
            if name in keys:
                arrays[name] = self._checked(name, maps[keys[name]])
            else:
                arrays[name] = np.full((n, n), default, dtype=np.float32)
        for a in arrays.values():
            if a.flags.writeable:
                a.flags.writeable = False
        self._arrays = arrays
        self._window_means: np.ndarray | None = None
        self._padded_means: np.ndarray | None = None

    def _checked(self, name: str, value) -> np.ndarray:
        """A given map as the domain keeps it: (n, n) float32 in [0, 1], read-only."""
        n = self.n
        m = np.asarray(value, dtype=np.float32)
        if m.shape != (n, n):
            raise ValueError(f"feature map {name!r} has shape {m.shape}, expected {(n, n)}")
        if m.flags.writeable or not (m.min() >= 0.0 and m.max() <= 1.0):  # else: as is
            m = np.clip(np.nan_to_num(m, nan=0.0, posinf=1.0, neginf=0.0), 0.0, 1.0)
        if m.flags.writeable:
            m.flags.writeable = False
        return m

    def terminal(self, name: str) -> np.ndarray:
        """The (n, n) float32 array of a named terminal (read-only; a map the canvas makes on
        first use is made now)."""
        a = self._arrays.get(name)
        if a is None and name in self._pending:
            with self._lock:
                a = self._arrays.get(name)
                if a is None:
                    maps, key = self._pending[name]
                    a = self._arrays[name] = self._checked(name, maps[key])
        if a is None:
            raise KeyError(name)
        return a

    @property
    def window_means(self) -> np.ndarray:
        """(n, n) float32: mean of `image` over the m×m window centred on each cell, clipped."""
        if self._window_means is None:
            n, m = self.n, self.avg_window
            sat = np.zeros((n + 1, n + 1), dtype=np.float64)
            np.cumsum(
                np.cumsum(self.terminal("image"), axis=0, dtype=np.float64), axis=1, out=sat[1:, 1:]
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

    @property
    def padded_window_means(self) -> np.ndarray:
        """(n + 1, n + 1) float32: `window_means` with its last row and column repeated once."""
        if self._padded_means is None:
            self._padded_means = np.pad(self.window_means, ((0, 1), (0, 1)), mode="edge")
            self._padded_means.flags.writeable = False
        return self._padded_means

    def cell_index(self, v):
        """Grid cell index of coordinate(s) `v`, clamped into the square: floor(v·n) in [0, n−1]."""
        if np.ndim(v) == 0:  # the same float32 arithmetic as the array path below
            return int(min(max(float(np.float32(v) * np.float32(self.n)), 0.0), self.n - 1))
        return np.clip(np.multiply(v, np.float32(self.n)), 0, self.n - 1).astype(np.intp)

    def window_mean(self, a, b, out=None):
        """`avg(a, b)`: the window mean of `image` around the point (x = a, y = b).

        Scalars give a float32 scalar, arrays an array of their shape (written into `out`, which
        may alias `a` or `b`, when given). The evaluator's own kernel does the same in its blocks.
        """
        value = self.window_means[self.cell_index(b), self.cell_index(a)]
        if out is None:
            return np.float32(value) if np.ndim(value) == 0 else value
        out[...] = value
        return out


_domains: OrderedDict[tuple, tuple[tuple, Domain]] = OrderedDict()
_domains_lock = threading.Lock()


def shared_domain(
    n: int, maps: Mapping[str, np.ndarray] | None = None, *, avg_window: int = 5
) -> Domain:
    """`Domain(n, maps, avg_window=...)`, reused while the same map arrays are given again.

    A canvas hands out the same arrays for the same n, so the domain and its window-mean table are
    built once per canvas, grid size and window, not once per genome. The last
    `DOMAIN_CACHE_SIZE` domains are kept (they hold references to their maps).
    """
    if getattr(maps, "deferred", None) is not None:
        given = (("", maps),)  # a lazy mapping (`FeatureMaps`) is its own identity
    else:
        given = tuple(sorted((k.lower(), v) for k, v in (maps or {}).items()))
    key = (int(n), int(avg_window), tuple((k, id(v)) for k, v in given))
    with _domains_lock:
        hit = _domains.get(key)
        if hit is not None and all(a is b for (_, a), (_, b) in zip(hit[0], given, strict=True)):
            _domains.move_to_end(key)
            return hit[1]
    domain = Domain(n, maps, avg_window=avg_window)  # its window means: when avg first runs
    with _domains_lock:
        _domains[key] = (given, domain)
        _domains.move_to_end(key)
        while len(_domains) > DOMAIN_CACHE_SIZE:
            _domains.popitem(last=False)
    return domain


def evaluate(
    trees: Tree | Sequence[Tree],
    domain: Domain,
    *,
    memory_budget: int | None = None,
    clip: tuple[float, float] | None = None,
    stats: dict | None = None,
):
    """Evaluate one tree or many over `domain`.

    The trees are compiled into one program (shared subtrees once, constants folded, a buffer
    plan), whose peak memory is estimated before anything is computed; the program then runs
    over row blocks of the grid small enough to stay in the processor's cache and to keep that
    peak within `memory_budget`.

    Parameters
    ----------
    trees : one Tree, or a sequence of them.
    domain : the grid and its feature maps.
    memory_budget : bytes this call may allocate (results included); default
        `default_memory_budget()`. A genome that would need more even one grid row at a time
        raises a `GenomeError` naming the estimate and the budget, before any work is done.
    clip : (low, high) to clip every result into, or None.
    stats : if a dict, it receives `nodes` (total nodes of all trees), `unique` (distinct
        subtrees after merging), `computed` (array operations, each over the whole grid),
        `buffers` (row-block buffers live at once), `block_rows` (rows per block) and
        `estimate` (bytes).

    Returns
    -------
    (n, n) float32 array for one tree, or a list of them (one per tree, each a fresh array the
    caller owns). Every value is finite.
    """
    single = isinstance(trees, Tree)
    tree_list = [trees] if single else list(trees)
    with np.errstate(all="ignore"):
        program = Program(tree_list, domain)
        budget = default_memory_budget() if memory_budget is None else int(memory_budget)
        rows = program.block_rows(budget)
        results = program.run(rows, clip, budget=budget)
    if stats is not None:
        stats["nodes"] = sum(t.size for t in tree_list)
        stats["unique"] = program.unique
        stats["computed"] = len(program.steps) + len(program.vector_steps)
        stats["buffers"] = program.buffers
        stats["block_rows"] = rows
        stats["estimate"] = program.estimate(rows)
    return results[0] if single else results


class Work:
    """Scratch of one row block, lent to the primitives' kernels.

    Attributes: `domain`; `n`; `means` — the domain's window means, flat (n², ) float32;
    `padded_means` — the same padded by a copy of the last row and column, flat ((n + 1)², );
    `exact_index` — whether flat cell indices are exact in float32; and (h, n) buffers `mask`
    (bool), `index`, `column` (intp) and `tmp` (float32).
    """

    __slots__ = (
        "domain",
        "n",
        "means",
        "padded_means",
        "exact_index",
        "mask",
        "index",
        "column",
        "tmp",
    )

    def __init__(self, domain: Domain, shape: tuple[int, int], *, means: bool = True):
        n = domain.n
        self.domain = domain
        self.n = n
        self.exact_index = (n + 1) ** 2 <= EXACT_INDEX_LIMIT
        self.means = self.padded_means = None  # built only for programs that use avg
        if means:
            self.means = domain.window_means.ravel()
            if self.exact_index:
                self.padded_means = domain.padded_window_means.ravel()
        self.mask = np.zeros(shape, dtype=bool)
        self.index = np.zeros(shape, dtype=np.intp)
        self.column = np.zeros(shape if not self.exact_index else (0, shape[1]), dtype=np.intp)
        self.tmp = np.zeros(shape, dtype=np.float32)

    def head(self, h: int) -> Work:
        """The same scratch cut to the first `h` rows."""
        w = object.__new__(Work)
        w.domain, w.n, w.means, w.exact_index = self.domain, self.n, self.means, self.exact_index
        w.padded_means = self.padded_means
        w.mask, w.index, w.column, w.tmp = (
            self.mask[:h],
            self.index[:h],
            self.column[:h],
            self.tmp[:h],
        )
        return w

    @staticmethod
    def bytes_per_row(n: int) -> int:
        """Bytes of scratch per grid row."""
        per_cell = 1 + 8 + 4 + (8 if (n + 1) ** 2 > EXACT_INDEX_LIMIT else 0)
        return per_cell * n


class Program:
    """Trees compiled for one domain: the array operations in order, and where each value lives.

    Every value has a location: a float32 constant, a terminal map of the domain, a vector (a
    value of x alone, (1, n), or of y alone, (n, 1), computed by `vector_steps` before the
    blocks), a result array (for the trees' roots) or one of `buffers` row-block buffers, which
    is reused as soon as the value in it has been read for the last time. A location of `steps`
    is an index into the list that `locations` builds for each row block: buffers, results,
    terminals, constants, then the vectors the blocks read.
    """

    def __init__(self, trees: list[Tree], domain: Domain):
        self.domain = domain
        self.n = domain.n
        tokens, children, roots = _merge(trees)
        self.unique = len(tokens)
        count = len(tokens)
        constant: list = [None] * count  # float32 value of a folded node
        bounds: list = [None] * count
        uses = [0] * count
        array_nodes = []
        checked: set[int] = set()  # nodes whose non-finite values must be zeroed
        kernels: dict[int, tuple] = {}  # node -> (kernel, in_place) where specialised
        children = list(children)
        alias: dict[int, int] = {}  # node -> the argument node it always equals
        kind = [FULL] * count  # CONSTANT, COLUMN (of x alone), ROW (of y alone) or FULL
        vector_kind = {"x": COLUMN, "y": ROW}
        xy_nodes = []  # the terminals x and y (vectors)
        folded_constants = _FOLDED
        functions = FUNCTIONS
        # One pass in topological order; loops written out (a node's arguments are one to
        # three: generator expressions cost more than the work here).
        for i, token in enumerate(tokens):
            kids = children[i]
            if type(token) is not str:  # a constant
                v = folded_constants.get(token) if token else None
                if v is None:
                    v = np.float32(token)  # beyond float32's range -> inf -> 0, as any non-finite
                    v = v if np.isfinite(v) else np.float32(0.0)
                    if token and len(folded_constants) < FOLDED_CONSTANTS:
                        folded_constants[token] = v  # (zeros of either sign are not kept)
                constant[i] = v
                bounds[i] = (float(v), float(v))
                kind[i] = CONSTANT
                continue
            f = functions.get(token)
            if f is None:  # a terminal map
                bounds[i] = (0.0, 1.0)
                k = vector_kind.get(token, FULL)
                kind[i] = k
                if k != FULL:
                    xy_nodes.append(i)
                continue
            if alias and kids:
                kids = children[i] = tuple([alias.get(k, k) for k in kids])
            intervals = [bounds[k] for k in kids]
            if f.identity is not None:
                same = f.identity(intervals)
                if same is not None:
                    alias[i] = at = kids[same]
                    constant[i], bounds[i], kind[i] = constant[at], bounds[at], kind[at]
                    continue
            folded = True
            for k in kids:
                if constant[k] is None:
                    folded = False
                    break
            if folded:
                v = np.float32(f.apply([constant[k] for k in kids], domain))
                v = v if np.isfinite(v) else np.float32(0.0)
                constant[i] = v
                bounds[i] = (float(v), float(v))
                kind[i] = CONSTANT
                continue
            b = f.bounds(intervals)
            if not is_bounded_finite(b):
                checked.add(i)  # non-finite values become 0, which may lie outside
                b = (-math.inf, math.inf)
            bounds[i] = b
            special = f.specialise(intervals) if f.specialise is not None else None
            kernels[i] = special or (f.kernel, f.in_place)
            varies = CONSTANT  # x alone, y alone, or the whole grid (two kinds: FULL)
            for k in kids:
                uses[k] += 1
                kk = kind[k]
                if kk != CONSTANT and kk != varies:
                    varies = kk if varies == CONSTANT else FULL
            kind[i] = varies
            array_nodes.append(i)

        # Values of x alone or y alone are one row or column, computed once before the blocks.
        vector_nodes = [i for i in array_nodes if kind[i] != FULL]
        array_nodes = [i for i in array_nodes if kind[i] == FULL]

        # Buffer plan, in evaluation order: a value's buffer is free after its last reader.
        self.roots = roots = [alias.get(r, r) for r in roots]
        computed = set(array_nodes)
        results = {r: None for r in roots if r in computed}  # distinct, in order
        self.result_nodes = list(results)
        order = array_nodes
        buffer_of, buffers = _plan_buffers(order, children, kernels, results)
        if buffers > REMATERIALISE_ABOVE:
            # Many values live at once: recompute each shared one-operation value (its arguments
            # are terminals and constants) at every use rather than keep it, if that helps.
            cheap = {
                i
                for i in array_nodes
                if uses[i] > 1 and i not in results and not any(k in computed for k in children[i])
            }
            if cheap:
                kept = tokens, children, len(bounds)
                tokens, children = list(tokens), list(children)
                order = []
                for i in array_nodes:
                    if i in cheap:
                        continue
                    kids = list(children[i])
                    for p, k in enumerate(kids):
                        if k in cheap:
                            kids[p] = len(tokens)
                            tokens.append(tokens[k])
                            children.append(children[k])
                            bounds.append(bounds[k])
                            kind.append(kind[k])
                            kernels[kids[p]] = kernels[k]
                            if k in checked:
                                checked.add(kids[p])
                            order.append(kids[p])
                    children[i] = tuple(kids)
                    order.append(i)
                again, fewer = _plan_buffers(order, children, kernels, results)
                if fewer < buffers:
                    buffer_of, buffers = again, fewer
                else:  # back to the plan without copies
                    tokens, children, _ = kept
                    del bounds[kept[2] :]
                    order = array_nodes
        self.buffers = buffers
        plan = [(kernels[i][0], children[i], i, i in checked) for i in order]
        # Clipping of results: only the sides their bounds do not already satisfy.
        self.result_bounds = [bounds[r] for r in self.result_nodes]
        count = len(tokens)
        constant += [None] * (count - len(constant))

        # Locations: buffers, results, terminals, constants, then the vectors that blocks read.
        vectors = sorted(vector_nodes + xy_nodes)  # array nodes are never aliases
        self.vectors = [(i, kind[i], tokens[i]) for i in vectors]
        read = {k for i in order for k in children[i]}
        #: terminal maps the row blocks read (the others are not fetched, nor made)
        self.terminals_read = {
            tokens[k] for k in read if isinstance(tokens[k], str) and tokens[k] in TERMINALS
        }
        frontier = [j for j, i in enumerate(vectors) if i in read]
        self.frontier = [(j, kind[vectors[j]]) for j in frontier]
        location: dict[int, int] = dict(buffer_of)
        for j, r in enumerate(self.result_nodes):
            location[r] = buffers + j
        self.constants: list[np.float32] = []
        for i in range(count):
            if i in location:
                continue
            if constant[i] is not None:
                location[i] = buffers + len(results) + len(TERMINALS) + len(self.constants)
                self.constants.append(constant[i])
            elif tokens[i] in TERMINALS:
                location[i] = buffers + len(results) + TERMINALS.index(tokens[i])
        start = buffers + len(results) + len(TERMINALS) + len(self.constants)
        for f, j in enumerate(frontier):
            location[vectors[j]] = start + f
        self.tokens = tokens
        self.constant = constant
        self.kind = kind
        self.uses_avg = any(tokens[i] == "avg" for i in order + vector_nodes)
        self.steps = [
            (kernel, tuple([location[k] for k in kids]), location[i], check)
            for kernel, kids, i, check in plan
        ]
        # The vector pass: its locations are the constants, then the vectors.
        at = {i: location[i] - (buffers + len(results) + len(TERMINALS)) for i in location}
        at = {i: v for i, v in at.items() if constant[i] is not None}
        at |= {i: len(self.constants) + j for j, i in enumerate(vectors)}
        self.vector_steps = [
            (kernels[i][0], tuple(at[k] for k in children[i]), at[i], i in checked, kind[i])
            for i in vector_nodes
        ]

    def locations(self, blocks, results, vectors, r0: int, r1: int) -> list:
        """The values of every location for rows r0:r1 (views; constants as scalars)."""
        terminals = [
            self.domain.terminal(t)[r0:r1] if t in self.terminals_read else None for t in TERMINALS
        ]
        read = [vectors[j] if k == COLUMN else vectors[j][r0:r1] for j, k in self.frontier]
        return [*blocks, *(r[r0:r1] for r in results), *terminals, *self.constants, *read]

    # -- memory --------------------------------------------------------------------------------
    def estimate(self, rows: int) -> int:
        """Peak bytes of a run in blocks of `rows` rows: results, block buffers and scratch, and
        the program's own bookkeeping (about `BOOKKEEPING_BYTES` per node and buffer)."""
        n = self.n
        results = len(self.roots) * n * n * 4
        bookkeeping = BOOKKEEPING_BYTES * (len(self.tokens) + self.buffers)
        vectors = len(self.vectors) * n * 4 + 2 * Work.bytes_per_row(n)
        blocks = rows * (self.buffers * n * 4 + Work.bytes_per_row(n))
        return results + bookkeeping + vectors + blocks

    def block_rows(self, budget: int) -> int:
        """Rows per block: enough cells per operation to amortise its call, buffers about the
        size of a cache, and the peak within `budget`.

        Raises GenomeError when even one row at a time would exceed `budget`.
        """
        n = self.n
        per_row = self.buffers * n * 4 + Work.bytes_per_row(n)
        rows = max(BLOCK_BYTES // per_row, -(-MIN_BLOCK_CELLS // n))
        rows = min(rows, max(1, MAX_BLOCK_BYTES // per_row), n)
        if self.estimate(rows) > budget:
            rows = max(1, (budget - self.estimate(0)) // per_row)
            if self.estimate(rows) > budget:
                raise GenomeError(
                    f"evaluating {len(self.roots)} tree(s) at n = {n} needs about "
                    f"{_mib(self.estimate(1))} ({self.buffers} intermediate values live at "
                    f"once), over the memory budget of {_mib(budget)} "
                    f"(memory_budget, or ${BUDGET_VARIABLE} in MiB)"
                )
        return int(rows)

    # -- running -------------------------------------------------------------------------------
    def run(
        self, rows: int, clip: tuple[float, float] | None = None, *, budget: int | None = None
    ) -> list[np.ndarray]:
        """Evaluate in blocks of `rows` rows; one fresh (n, n) float32 array per tree.

        Large grids run their row blocks in runs at once (`jit.split`), each thread with block
        buffers and scratch of its own where `budget` (bytes, if given) has room for them all;
        every cell is computed as in one run, so the values are the same.
        """
        n, domain = self.n, self.domain
        results = [np.zeros((n, n), dtype=np.float32) for _ in self.result_nodes]
        vectors = self.run_vectors()
        if self.steps:
            starts = list(range(0, n, rows))
            least = -(-jit.SPLIT_MIN // (rows * n))  # blocks of a run, at the least
            runs = jit.parts(len(starts), minimum=least)
            threads = min(jit.threads(), len(runs))
            if budget is not None and threads > 1:
                spare = budget - self.estimate(rows)
                if spare < (threads - 1) * self._block_bytes(rows):
                    runs = [(0, len(starts))]  # no room for a scratch per thread
            if self.uses_avg:
                Work(domain, (1, n), means=True)  # the domain's window means, made once here

            def run_blocks(first: int, last: int, scratch) -> None:
                with np.errstate(all="ignore"):  # a thread's own error state
                    self._run_blocks(starts[first:last], *scratch, rows, results, vectors, clip)

            jit.split(run_blocks, runs, scratch=lambda: self._scratch(rows))

        out = []
        claimed: set[int] = set()
        for r in self.roots:
            if r in claimed:
                a = results[self.result_nodes.index(r)].copy()
            elif r in self.result_nodes:
                claimed.add(r)
                out.append(results[self.result_nodes.index(r)])
                continue
            elif self.constant[r] is not None:
                a = np.full((n, n), self.constant[r], dtype=np.float32)
            elif self.tokens[r] in TERMINALS:
                a = np.array(domain.terminal(self.tokens[r]), dtype=np.float32, copy=True)
            else:
                j = next(j for j, (i, _, _) in enumerate(self.vectors) if i == r)
                a = np.array(np.broadcast_to(vectors[j], (n, n)), dtype=np.float32)
            if clip is not None and r not in self.result_nodes:
                np.clip(a, clip[0], clip[1], out=a)
            out.append(a)
        return out

    def _block_bytes(self, rows: int) -> int:
        """Bytes of one thread's block buffers and scratch."""
        return rows * (self.buffers * self.n * 4 + Work.bytes_per_row(self.n))

    def _scratch(self, rows: int) -> tuple[list[np.ndarray], Work]:
        """One thread's block buffers and scratch."""
        n = self.n
        blocks = [np.zeros((rows, n), dtype=np.float32) for _ in range(self.buffers)]
        return blocks, Work(self.domain, (rows, n), means=self.uses_avg)

    def _run_blocks(self, starts, blocks, work, rows: int, results, vectors, clip) -> None:
        """The steps over the row blocks that begin at `starts`, in `blocks` and `work`."""
        n = self.n
        for r0 in starts:
            r1 = min(n, r0 + rows)
            if r1 - r0 == rows:
                loc = self.locations(blocks, results, vectors, r0, r1)
                tile = work
            else:
                loc = self.locations([b[: r1 - r0] for b in blocks], results, vectors, r0, r1)
                tile = work.head(r1 - r0)
            for kernel, args, out, check in self.steps:
                target = loc[out]
                kernel([loc[a] for a in args], target, tile)
                if check:
                    _zero_non_finite(target, tile.mask)
            if clip is not None:
                for res, (lo, hi) in zip(results, self.result_bounds, strict=True):
                    if lo < clip[0]:
                        np.maximum(res[r0:r1], clip[0], out=res[r0:r1])
                    if hi > clip[1]:
                        np.minimum(res[r0:r1], clip[1], out=res[r0:r1])

    def run_vectors(self) -> list[np.ndarray]:
        """The values of x alone ((1, n) float32) or y alone ((n, 1) float32), once."""
        n, domain = self.n, self.domain
        vectors = []
        for _, k, token in self.vectors:
            if token in TERMINALS:
                grid = domain.terminal(token)
                vectors.append(grid[:1] if k == COLUMN else grid[:, :1])
            else:
                vectors.append(np.zeros((1, n) if k == COLUMN else (n, 1), dtype=np.float32))
        if self.vector_steps:
            loc = [*self.constants, *vectors]
            work = {
                COLUMN: Work(domain, (1, n), means=self.uses_avg),
                ROW: Work(domain, (n, 1), means=self.uses_avg),
            }
            for kernel, args, out, check, k in self.vector_steps:
                target = loc[out]
                kernel([loc[a] for a in args], target, work[k])
                if check:
                    _zero_non_finite(target, work[k].mask)
        return vectors


def _plan_buffers(
    order: list[int], children: list, kernels: dict, results
) -> tuple[dict[int, int], int]:
    """Buffers for the array operations `order` (node ids, each after its arguments): a value
    not in `results` gets a buffer, reused once every reader of the value has run; a kernel that
    works in place may write over an argument read for the last time.

    Returns (buffer_of: node -> buffer, number of buffers).
    """
    computed = set(order)
    uses = dict.fromkeys(order, 0)
    for i in order:
        for k in children[i]:
            if k in computed:
                uses[k] += 1
    buffer_of: dict[int, int] = {}
    free: list[int] = []
    buffers = 0
    for i in order:
        kids = children[i]
        if i not in results:
            reuse = None
            if kernels[i][1]:  # (kernel, in_place)
                for k in kids:
                    if k in buffer_of and uses[k] == kids.count(k):
                        reuse = buffer_of[k]
                        break
            if reuse is None:
                if free:
                    reuse = free.pop()
                else:
                    reuse, buffers = buffers, buffers + 1
            buffer_of[i] = reuse
        for k in set(kids):
            if k in computed:
                uses[k] -= kids.count(k)
                if uses[k] == 0 and k in buffer_of and buffer_of[k] != buffer_of.get(i):
                    free.append(buffer_of[k])
    return buffer_of, buffers


def _zero_non_finite(values: np.ndarray, mask: np.ndarray) -> None:
    np.isfinite(values, out=mask)
    if not mask.all():
        np.logical_not(mask, out=mask)
        np.copyto(values, np.float32(0.0), where=mask)


def _merge(trees: list[Tree]) -> tuple[list, list[tuple[int, ...]], list[int]]:
    """All trees as one DAG of unique subtrees: (tokens, children, roots); ids are topological."""
    index: dict[tuple, int] = {}
    tokens: list = []
    children: list[tuple[int, ...]] = []
    roots: list[int] = []
    arity = _ARITY.get
    for tree in trees:
        stack: list[int] = []
        pop = stack.pop
        for token in reversed(tree.tokens):
            k = arity(token, 0) if type(token) is str else 0
            if k == 0:
                key = (token, ())
            elif k == 1:
                key = (token, (pop(),))
            elif k == 2:
                first = pop()
                key = (token, (first, pop()))
            else:
                key = (token, tuple(pop() for _ in range(k)))
            node = index.get(key)
            if node is None:
                node = index[key] = len(tokens)
                tokens.append(token)
                children.append(key[1])
            stack.append(node)
        roots.append(pop())
    return tokens, children, roots


#: Children of each function name (terminals and constants have none).
_ARITY: dict[str, int] = {name: f.arity for name, f in FUNCTIONS.items()}


def _mib(nbytes: int) -> str:
    mib = nbytes / 2**20
    return f"{mib:.1f} MiB" if mib < 10 else f"{mib:,.0f} MiB"


__all__ = ["Domain", "Program", "evaluate", "TERMINALS"]
