"""Subtree crossover and subtree mutation within depth limits (standard GP, Koza 1992)."""

from __future__ import annotations

import numpy as np

from assemblage.gp.generate import DEFAULT_CONFIG, GPConfig, _build, generator
from assemblage.gp.tree import Tree

#: Probability of choosing an internal node as crossover point when the tree has one (Koza).
INTERNAL_BIAS = 0.9
_ATTEMPTS = 20


def _pick_node(tree: Tree, rng: np.random.Generator, internal_bias: float) -> int:
    ends = tree._subtree_ends()  # a node with children ends past its first child
    internal = [i for i, end in enumerate(ends) if end > i + 1]
    if internal and rng.random() < internal_bias:
        return internal[rng.integers(len(internal))]
    leaves = [i for i, end in enumerate(ends) if end == i + 1]
    return leaves[rng.integers(len(leaves))]


def cx_subtree(
    a: Tree,
    b: Tree,
    *,
    rng=None,
    max_depth: int = DEFAULT_CONFIG.max_depth,
    internal_bias: float = INTERNAL_BIAS,
) -> tuple[Tree, Tree]:
    """Exchange one random subtree of `a` with one of `b`: two offspring, each within `max_depth`.

    Crossover points are re-drawn (a few times) until both offspring respect the limit; an
    offspring that still exceeds it is replaced by a copy of its parent.
    """
    rng = generator(rng)
    for _ in range(_ATTEMPTS):
        i = _pick_node(a, rng, internal_bias)
        j = _pick_node(b, rng, internal_bias)
        c1 = a.replace(i, b.subtree(j))
        c2 = b.replace(j, a.subtree(i))
        if c1.depth <= max_depth and c2.depth <= max_depth:
            return c1, c2
    return (c1 if c1.depth <= max_depth else a), (c2 if c2.depth <= max_depth else b)


def mut_subtree(
    tree: Tree, *, rng=None, probability: float = 0.01, config: GPConfig = DEFAULT_CONFIG
) -> Tree:
    """Visit every node; with `probability` replace its subtree by a randomly grown one.

    Replacements are grown up to `config.mutation_depth` and never push the tree past
    `config.max_depth`. The nodes of a replaced subtree are not visited again.
    """
    rng = generator(rng)
    if probability <= 0:
        return tree
    hits = (rng.random(tree.size) < probability).nonzero()[0].tolist()
    if not hits:
        return tree
    depths = tree.node_depths()
    source = tree.tokens
    tokens: list = []
    i = 0  # the next node to copy or replace
    for hit in hits:
        if hit < i:  # inside a subtree replaced already: not visited again
            continue
        tokens.extend(source[i:hit])
        room = max(0, min(config.mutation_depth, config.max_depth - depths[hit]))
        tokens.extend(_build(rng, config, room, full=False))
        i = tree.subtree_end(hit)
    tokens.extend(source[i:])
    # copied runs of a checked tree and subtrees grown from a checked config (names, float
    # constants): one tree, as it is
    return Tree._spliced(tokens)


def mut_one(tree: Tree, *, rng=None, config: GPConfig = DEFAULT_CONFIG) -> Tree:
    """Replace a uniformly chosen non-root node's subtree by a new random one that differs from it.

    This is the guaranteed mutation that chromosome replication applies to every copy (a small
    variation of the copied expression, so the root is kept unless the tree is a single node),
    and what breeding uses to make a duplicate offspring distinct.
    """
    rng = generator(rng)
    depths = tree.node_depths()
    first = 1 if tree.size > 1 else 0
    for _ in range(_ATTEMPTS * 5):
        i = int(rng.integers(first, tree.size))
        room = max(0, min(config.mutation_depth, config.max_depth - depths[i]))
        new = Tree(_build(rng, config, room, full=False))
        if new != tree.subtree(i):
            return tree.replace(i, new)
    # Only reachable with a degenerate config (a single terminal and nothing else to draw).
    raise ValueError("mutation could not produce a different tree with this configuration")
