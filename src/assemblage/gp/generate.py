"""Random expression trees: grow, full and ramped half-and-half, each with an explicit `rng`."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from assemblage.gp.primitives import FUNCTIONS, TERMINALS
from assemblage.gp.tree import Token, Tree

CONSTANT = "<constant>"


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
    return Tree(_build(np.random.default_rng(rng), config, depth, full=True))


def gen_grow(depth: int, *, rng=None, config: GPConfig = DEFAULT_CONFIG) -> Tree:
    """A tree of depth at most `depth`; each node a function or a leaf by their counts."""
    return Tree(_build(np.random.default_rng(rng), config, depth, full=False))


def gen_ramped(
    count: int, *, rng=None, config: GPConfig = DEFAULT_CONFIG, depth: tuple[int, int] | None = None
) -> list[Tree]:
    """`count` trees by ramped half-and-half over the depths `depth` (default `config.init_depth`).

    Depths cycle through the range; alternate trees are full and grown.
    """
    rng = np.random.default_rng(rng)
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
    tokens: list[Token] = []
    n_leaves = len(config._leaves)
    n_functions = len(config.functions)
    leaf_probability = n_leaves / (n_leaves + n_functions)
    pending = [0]  # depths of nodes still to create, in prefix order (a stack)
    while pending:
        d = pending.pop()
        if d >= depth or (not full and d > 0 and rng.random() < leaf_probability):
            tokens.append(config.random_leaf(rng))
        else:
            name = config.random_function(rng)
            tokens.append(name)
            pending.extend([d + 1] * FUNCTIONS[name].arity)
    return tokens
