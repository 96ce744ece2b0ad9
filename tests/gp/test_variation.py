"""Generation and variation operators: valid trees within depth limits, reproducible."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from assemblage.gp import (
    GPConfig,
    cx_subtree,
    gen_full,
    gen_grow,
    gen_ramped,
    mut_one,
    mut_subtree,
    parse,
)
from assemblage.gp.primitives import FUNCTIONS, TERMINALS
from assemblage.gp.tree import Tree

seeds = st.integers(0, 2**32 - 1)


def _valid(tree: Tree) -> bool:
    rebuilt = Tree(tree.tokens)  # re-checks that the tokens form exactly one tree
    return rebuilt == tree and all(
        isinstance(t, float) or t in FUNCTIONS or t in TERMINALS for t in tree.tokens
    )


@given(seeds, st.integers(0, 7))
@settings(max_examples=100, deadline=None)
def test_full_and_grow_respect_depth(seed, depth):
    full = gen_full(depth, rng=seed)
    assert _valid(full) and full.depth == depth
    # every leaf of a full tree is at exactly `depth`
    assert all(d == depth for i, d in enumerate(full.node_depths()) if full.subtree_end(i) == i + 1)
    grown = gen_grow(depth, rng=seed)
    assert _valid(grown) and grown.depth <= depth


def test_ramped_half_and_half_covers_the_depths():
    trees = gen_ramped(40, rng=1, depth=(2, 8))
    assert {t.depth for t in trees[::2]} == set(range(2, 9))  # the full half hits each depth
    assert all(2 <= t.depth <= 8 for t in trees[::2]) and all(t.depth <= 8 for t in trees)
    assert gen_ramped(40, rng=1, depth=(2, 8)) == trees


def test_constants_are_uniform_in_the_configured_range():
    config = GPConfig(terminals=(), constant_range=(0.0, 1.0), constant_decimals=6)
    values = [
        t
        for tree in gen_ramped(200, rng=2, config=config)
        for t in tree.tokens
        if isinstance(t, float)
    ]
    assert len(values) > 500
    assert 0.0 <= min(values) and max(values) < 1.0
    assert 0.4 < float(np.mean(values)) < 0.6


@given(seeds, seeds, st.integers(2, 10))
@settings(max_examples=150, deadline=None)
def test_crossover_yields_valid_trees_within_the_limit(s1, s2, max_depth):
    config = GPConfig(init_depth=(0, min(6, max_depth)), max_depth=max_depth)
    rng = np.random.default_rng(s1)
    a = gen_grow(int(rng.integers(0, min(6, max_depth) + 1)), rng=rng, config=config)
    b = gen_full(int(rng.integers(0, min(6, max_depth) + 1)), rng=rng, config=config)
    c1, c2 = cx_subtree(a, b, rng=s2, max_depth=max_depth)
    assert _valid(c1) and _valid(c2)
    assert c1.depth <= max_depth and c2.depth <= max_depth
    # When both offspring are new, nothing was created or lost: they hold exactly the parents'
    # nodes.
    if c1 != a and c2 != b:
        assert sorted(map(repr, c1.tokens + c2.tokens)) == sorted(map(repr, a.tokens + b.tokens))


def test_crossover_exchanges_one_subtree_each_way():
    a = parse("+(sin(x), 0.25)")
    b = parse("*(y, cos(image))")
    c1, c2 = cx_subtree(a, b, rng=0, internal_bias=1.0)
    # With internal points only, a gives sin(x) or its root, b its root or cos(image).
    a_parts = {a.subtree(i) for i in range(a.size)}
    b_parts = {b.subtree(i) for i in range(b.size)}
    swapped_in_1 = [
        b.subtree(j)
        for j in range(b.size)
        if any(c1 == a.replace(i, b.subtree(j)) for i in range(a.size))
    ]
    assert swapped_in_1 and all(p in b_parts for p in swapped_in_1)
    assert any(c2 == b.replace(j, p) for j in range(b.size) for p in a_parts)


@given(seeds, st.floats(0.0, 1.0), st.integers(1, 12))
@settings(max_examples=150, deadline=None)
def test_mutation_yields_valid_trees_within_the_limit(seed, p, max_depth):
    config = GPConfig(init_depth=(0, min(5, max_depth)), max_depth=max_depth, mutation_depth=4)
    tree = gen_full(min(5, max_depth), rng=seed, config=config)
    m = mut_subtree(tree, rng=seed + 1, probability=p, config=config)
    assert _valid(m) and m.depth <= max_depth
    once = mut_one(tree, rng=seed + 2, config=config)
    assert _valid(once) and once.depth <= max_depth and once != tree


def test_mutation_probability_is_per_node():
    tree = gen_full(6, rng=0)  # many nodes
    assert mut_subtree(tree, rng=1, probability=0.0) is tree
    changed = sum(mut_subtree(tree, rng=s, probability=0.01) != tree for s in range(300))
    # P(no node chosen) = 0.99 ** size; the number of changed trees follows that closely.
    expected = 300 * (1 - 0.99**tree.size)
    assert abs(changed - expected) < 5 * np.sqrt(expected) + 5


def test_variation_is_reproducible():
    a, b = gen_ramped(2, rng=5)
    assert cx_subtree(a, b, rng=9) == cx_subtree(a, b, rng=9)
    assert mut_subtree(a, rng=9, probability=0.3) == mut_subtree(a, rng=9, probability=0.3)


def test_config_rejects_unknown_primitives():
    with pytest.raises(ValueError, match="unknown primitives"):
        GPConfig(functions=("sin", "tan"))


def _mutation_node_by_node(tree, rng, probability, config):
    """Per-node subtree mutation written as the plain walk over every node (the reference the
    faster copy-between-hits loop must equal, draws included)."""
    from assemblage.gp.generate import _build

    draws = rng.random(tree.size)
    if not (draws < probability).any():
        return tree
    depths, tokens, i = tree.node_depths(), [], 0
    while i < tree.size:
        if draws[i] < probability:
            room = max(0, min(config.mutation_depth, config.max_depth - depths[i]))
            tokens.extend(_build(rng, config, room, full=False))
            i = tree.subtree_end(i)
        else:
            tokens.append(tree.tokens[i])
            i += 1
    return Tree(tokens)


@given(seeds, st.sampled_from([0.02, 0.2, 0.9]))
@settings(max_examples=60, deadline=None)
def test_mutation_equals_the_node_by_node_walk(seed, p):
    config = GPConfig()
    tree = gen_grow(6, rng=seed)
    a, b = np.random.default_rng(seed + 1), np.random.default_rng(seed + 1)
    assert mut_subtree(tree, rng=a, probability=p, config=config) == _mutation_node_by_node(
        tree, b, p, config
    )
    assert a.random() == b.random()  # the same draws taken


def test_tree_tokens_of_str_subclasses_are_checked_names():
    tree = Tree([np.str_("+"), np.str_("x"), 1])
    assert tree == Tree(["+", "x", 1.0]) and all(type(t) in (str, float) for t in tree.tokens)
    assert tree.subtree_end(0) == 3 and tree.node_depths() == (0, 1, 1)
    with pytest.raises(ValueError, match="unknown primitive"):
        Tree([np.str_("nope")])
    with pytest.raises(ValueError, match="exactly one tree"):
        Tree(["+", "x"])


@given(seeds)
@settings(max_examples=40, deadline=None)
def test_cut_and_spliced_trees_equal_checked_ones(seed):
    # subtree and replace build their trees without walking them again: the same tokens,
    # subtree ends and depths as a tree built from the tokens and checked
    rng = np.random.default_rng(seed)
    a, b = gen_grow(5, rng=rng), gen_grow(4, rng=rng)
    i, j = int(rng.integers(a.size)), int(rng.integers(b.size))
    for t in (a.subtree(i), a.replace(i, b.subtree(j))):
        checked = Tree(t.tokens)
        assert t == checked and hash(t) == hash(checked)
        assert t._subtree_ends() == checked._subtree_ends()
        assert t.node_depths() == checked.node_depths()


@given(seeds, st.sampled_from([0.05, 0.3, 0.9]))
@settings(max_examples=40, deadline=None)
def test_mutated_trees_equal_checked_ones(seed, p):
    # mutation splices copied runs and grown subtrees without checking the tokens again: the
    # same tokens (names and float constants), hash, ends and depths as a checked tree
    tree = gen_grow(6, rng=seed)
    t = mut_subtree(tree, rng=seed + 1, probability=p)
    checked = Tree(t.tokens)
    assert t == checked and hash(t) == hash(checked)
    assert all(type(x) in (str, float) for x in t.tokens)
    assert t._subtree_ends() == checked._subtree_ends()
    assert t.node_depths() == checked.node_depths()
