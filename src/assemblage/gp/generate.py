"""Random expression trees: grow, full and ramped half-and-half, each with an explicit `rng`."""

from __future__ import annotations

import operator
from dataclasses import dataclass, field

import numpy as np

from assemblage.gp.primitives import FUNCTIONS, TERMINALS
from assemblage.gp.tree import Token, Tree

CONSTANT = "<constant>"
#: Largest `high - low - 1` that NumPy draws from one 32-bit output (Lemire's method).
_SPAN_32 = 0xFFFFFFFF


class FastGenerator:
    """A NumPy `Generator` on PCG64 whose scalar `integers` take the same draws without NumPy's
    per-call argument handling (~12 µs a call here, ~1 µs this way; building a tree draws one
    integer per node, breeding thousands a generation).

    NumPy draws an integer below 2**32 from a 32-bit output of the bit generator by Lemire's
    method, and PCG64 hands out each 64-bit output as two 32-bit halves, the low one first,
    keeping the high one for the next 32-bit draw. This class does the same on the raw 64-bit
    outputs and keeps the pending half itself, so its draws equal the generator's bit for bit.
    `random` and `uniform` are the generator's own (they take whole 64-bit outputs and leave
    the pending half alone). A wrapped generator must be drawn from through this class only
    while it is in use (the pending half lives here); larger ranges go to the generator, the
    half handed over and back.
    """

    __slots__ = ("generator", "random", "uniform", "_raw", "_has_half", "_half")

    def __init__(self, generator: np.random.Generator):
        self.generator = generator
        self.random = generator.random
        self.uniform = generator.uniform
        state = generator.bit_generator.state
        if state.get("bit_generator") != "PCG64":
            raise TypeError("FastGenerator draws as PCG64 does; got another bit generator")
        self._raw = generator.bit_generator.random_raw
        self._has_half = bool(state["has_uint32"])
        self._half = int(state["uinteger"])

    def _next32(self) -> int:
        if self._has_half:
            self._has_half = False
            return self._half
        word = self._raw()
        self._has_half = True
        self._half = word >> 32
        return word & 0xFFFFFFFF

    def integers(self, low, high=None) -> int:
        """One integer in [low, high) (or [0, low)), as `Generator.integers(low, high)`."""
        if high is None:
            low, high = 0, low
        if type(low) is not int or type(high) is not int:
            low, high = operator.index(low), operator.index(high)
        excl = high - low
        if not 1 < excl <= _SPAN_32:
            if excl == 1:
                return low  # NumPy takes no draw for a range of one
            if excl < 1:
                raise ValueError(f"high <= low ({high} <= {low})")
            return self._from_generator(low, high)
        if self._has_half:  # `_next32`, written out: this is the hot path
            self._has_half = False
            m = self._half * excl
        else:
            word = self._raw()
            self._has_half = True
            self._half = word >> 32
            m = (word & 0xFFFFFFFF) * excl
        leftover = m & 0xFFFFFFFF
        if leftover < excl:
            threshold = (_SPAN_32 + 1 - excl) % excl
            while leftover < threshold:
                m = self._next32() * excl
                leftover = m & 0xFFFFFFFF
        return low + (m >> 32)

    def _from_generator(self, low: int, high: int) -> int:
        bits = self.generator.bit_generator
        state = bits.state
        state["has_uint32"], state["uinteger"] = int(self._has_half), self._half
        bits.state = state
        value = int(self.generator.integers(low, high))
        state = bits.state
        self._has_half, self._half = bool(state["has_uint32"]), int(state["uinteger"])
        return value


def generator(rng=None):
    """The generator to draw from: a `FastGenerator` or a NumPy `Generator` given is used as it
    is (a Generator the caller keeps drawing from must not be wrapped); a seed or None makes a
    fresh one, wrapped (its draws are `np.random.default_rng(rng)`'s)."""
    if isinstance(rng, (FastGenerator, np.random.Generator)):
        return rng
    if isinstance(rng, np.random.BitGenerator):  # the caller may draw from it too
        return np.random.default_rng(rng)
    return fast(np.random.default_rng(rng))


def fast(rng: np.random.Generator) -> FastGenerator | np.random.Generator:
    """`rng` wrapped in a `FastGenerator` where it runs on PCG64 (else as it is). Wrap only a
    generator drawn from through the wrapper alone from then on (a local one)."""
    if isinstance(rng, FastGenerator):
        return rng
    if type(rng.bit_generator) is np.random.PCG64:
        return FastGenerator(rng)
    return rng


@dataclass(frozen=True)
class GPConfig:
    """Which primitives trees are built from, and the limits that apply to them.

    Parameters
    ----------
    functions : names of the functions to use (default: the paper's full set).
    terminals : named terminals to use; constants are added when `constants` is true.
    constants : whether random constants are terminals.
    constant_range : (low, high) of generated constants (uniform, high excluded).
    constant_decimals : generated constants are rounded to this many decimals (readable text).
    init_depth : (min, max) depth of trees in a random population (ramped half-and-half).
    mutation_depth : maximum depth of a subtree that mutation grows.
    max_depth : no variation produces a tree deeper than this.
    """

    functions: tuple[str, ...] = tuple(FUNCTIONS)
    terminals: tuple[str, ...] = TERMINALS
    constants: bool = True
    constant_range: tuple[float, float] = (0.0, 1.0)
    constant_decimals: int = 3
    init_depth: tuple[int, int] = (2, 6)
    mutation_depth: int = 4
    max_depth: int = 12
    _leaves: tuple[str, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        unknown = [f for f in self.functions if f not in FUNCTIONS]
        unknown += [t for t in self.terminals if t not in TERMINALS]
        if unknown:
            raise ValueError(f"unknown primitives: {', '.join(unknown)}")
        if not self.functions:
            raise ValueError("GPConfig needs at least one function")
        leaves = tuple(self.terminals) + ((CONSTANT,) if self.constants else ())
        if not leaves:
            raise ValueError("GPConfig needs at least one terminal or constants=True")
        lo, hi = self.init_depth
        if not 0 <= lo <= hi <= self.max_depth:
            raise ValueError(
                f"init_depth {self.init_depth} must satisfy 0 <= min <= max <= max_depth"
            )
        object.__setattr__(self, "_leaves", leaves)

    def random_leaf(self, rng: np.random.Generator) -> Token:
        leaf = self._leaves[rng.integers(len(self._leaves))]
        if leaf == CONSTANT:
            lo, hi = self.constant_range
            value = round(float(rng.uniform(lo, hi)), self.constant_decimals)
            return value
        return leaf

    def random_function(self, rng: np.random.Generator) -> str:
        return self.functions[rng.integers(len(self.functions))]


DEFAULT_CONFIG = GPConfig()


def gen_full(depth: int, *, rng=None, config: GPConfig = DEFAULT_CONFIG) -> Tree:
    """A tree whose every leaf lies at exactly `depth`."""
    return Tree(_build(generator(rng), config, depth, full=True))


def gen_grow(depth: int, *, rng=None, config: GPConfig = DEFAULT_CONFIG) -> Tree:
    """A tree of depth at most `depth`; each node a function or a leaf by their counts."""
    return Tree(_build(generator(rng), config, depth, full=False))


def gen_ramped(
    count: int, *, rng=None, config: GPConfig = DEFAULT_CONFIG, depth: tuple[int, int] | None = None
) -> list[Tree]:
    """`count` trees by ramped half-and-half over the depths `depth` (default `config.init_depth`).

    Depths cycle through the range; alternate trees are full and grown.
    """
    rng = generator(rng)
    lo, hi = depth if depth is not None else config.init_depth
    trees = []
    for i in range(count):
        d = lo + (i // 2) % (hi - lo + 1)
        trees.append(Tree(_build(rng, config, d, full=(i % 2 == 0))))
    return trees


def random_tree(
    rng: np.random.Generator, config: GPConfig = DEFAULT_CONFIG, depth: int | None = None
) -> Tree:
    """One tree by half-and-half, at a depth drawn uniformly from `config.init_depth` or `depth`."""
    lo, hi = config.init_depth
    d = int(rng.integers(lo, hi + 1)) if depth is None else depth
    return Tree(_build(rng, config, d, full=bool(rng.integers(2))))


def _build(rng: np.random.Generator, config: GPConfig, depth: int, *, full: bool) -> list[Token]:
    """Prefix tokens of a grown (or full) tree of depth at most `depth`: each node below the
    root a leaf with the leaves' share of the primitives (grow), then a leaf or function drawn
    uniformly (`GPConfig.random_leaf`, `random_function`, written out here: one draw a node)."""
    tokens: list[Token] = []
    leaves, functions = config._leaves, config.functions
    n_leaves = len(leaves)
    n_functions = len(functions)
    leaf_probability = n_leaves / (n_leaves + n_functions)
    draw, random, uniform = rng.integers, rng.random, rng.uniform
    lo, hi = config.constant_range
    decimals = config.constant_decimals
    arity = _ARITY
    pending = [0]  # depths of nodes still to create, in prefix order (a stack)
    while pending:
        d = pending.pop()
        if d >= depth or (not full and d > 0 and random() < leaf_probability):
            leaf = leaves[draw(n_leaves)]
            if leaf == CONSTANT:
                leaf = round(float(uniform(lo, hi)), decimals)
            tokens.append(leaf)
        else:
            name = functions[draw(n_functions)]
            tokens.append(name)
            pending.extend([d + 1] * arity[name])
    return tokens


#: Children of each function name.
_ARITY: dict[str, int] = {name: f.arity for name, f in FUNCTIONS.items()}
