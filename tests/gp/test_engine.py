"""The evaluation engine against a plain tree walker, its memory bound and its domain cache."""

from __future__ import annotations

import re
import sys
import tracemalloc

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from assemblage import CHROMOSOMES, Genome, Population
from assemblage.errors import GenomeError
from assemblage.genome import domain_for
from assemblage.gp import FUNCTIONS, Domain, Tree, evaluate, gen_ramped, parse
from assemblage.gp.evaluate import BUDGET_VARIABLE, default_memory_budget, shared_domain
from assemblage.gp.primitives import DIVISION_EPSILON
from tests.conftest import trees

ENGINE = sys.modules["assemblage.gp.evaluate"]


# -- a plain walker: one NumPy call per node, non-finite values zeroed after each ---------------
def _zeroed(v):
    v = np.asarray(v, dtype=np.float32)
    return (
        np.where(np.isfinite(v), v, np.float32(0.0))
        if v.ndim
        else np.float32(v if np.isfinite(v) else 0.0)
    )


def walk(tree: Tree, domain: Domain, terminals=None) -> np.ndarray:
    """Evaluate `tree` node by node (no sharing, no bounds), the semantics DESIGN.md states."""
    terminals = terminals or {}
    n, means = domain.n, domain.window_means

    def cell(v):
        if np.ndim(v) == 0:
            return domain.cell_index(v)
        return np.clip(np.multiply(v, np.float32(n)), 0, n - 1).astype(np.intp)

    def node(i):
        token = tree.tokens[i]
        if not isinstance(token, str):
            return _zeroed(np.float32(token))
        if token not in FUNCTIONS:
            return terminals.get(token, domain.terminal(token))
        a = [node(k) for k in tree.children(i)]
        if token == "%":
            small = np.abs(a[1]) < DIVISION_EPSILON
            value = np.where(small, np.float32(1.0), np.divide(a[0], a[1]))
            return _zeroed(value if np.ndim(value) else np.float32(value))
        if token == "pow":
            return _zeroed(np.power(np.abs(a[0]), a[1]))
        if token == "avg":
            return _zeroed(means[cell(a[1]), cell(a[0])])
        ufunc = {"sin": np.sin, "cos": np.cos, "atan": np.arctan, "abs": np.abs, "exp": np.exp}
        ufunc |= {"max": np.maximum, "min": np.minimum, "+": np.add, "-": np.subtract}
        ufunc |= {"*": np.multiply}
        return _zeroed(ufunc[token](*a))

    with np.errstate(all="ignore"):
        shape = next(iter(terminals.values())).shape if terminals else (n, n)
        return np.broadcast_to(node(0), shape)


def assert_same(got, want, label=""):
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6, err_msg=label)


@pytest.fixture(scope="module")
def photo_domain():
    from assemblage import ImageCanvas
    from assemblage.defaults import bundled_image

    return domain_for(ImageCanvas.open(bundled_image("astronaut")), 48)


EDGE_CASES = [
    "exp(1000)",
    "exp(*(x, 100))",
    "*(exp(*(x, 100)), exp(80))",  # overflows only where x > 0.08
    "-(exp(*(x, 2000)), exp(*(y, 2000)))",  # inf - inf
    "%(x, 0.0000001)",
    "%(1, -(x, 0.5625))",  # division by exactly 0 in one column
    "%(exp(*(x, 90)), -(y, y))",
    "%(x, -(y, 0.5))",
    "atan(%(1, -(x, 0.5625)))",
    "pow(-(x, 0.5), -3)",  # negative bases, negative exponent
    "pow(-(x, y), 0.5)",
    "pow(0, -(0.0, y))",  # 0 ** negative = inf -> 0
    "pow(-(0, exp(*(x, 50))), y)",
    "pow(x, exp(*(y, 90)))",
    "min(exp(*(x, 200)), 1)",  # a zeroed inf must not be taken for >= 1
    "max(exp(exp(x)), 0.5)",
    "abs(-(0, exp(*(x, 100))))",
    "avg(*(x, 1e30), -(0, exp(*(y, 100))))",
    "avg(sin(*(x, 50)), y)",
    "avg(0.3, y)",
    "avg(x, 2)",
    "avg(exp(*(x, 300)), -(1, y))",
    "sin(*(x, 1e30))",
    "cos(%(1, -(x, x)))",
    "+(3e38, *(x, 3e38))",  # float32 overflow from finite bounds
]


@pytest.mark.parametrize("text", EDGE_CASES)
def test_edge_values_match_the_plain_walker(photo_domain, text):
    tree = parse(text)
    got = evaluate(tree, photo_domain)
    assert np.all(np.isfinite(got))
    assert_same(got, walk(tree, photo_domain), text)


def test_random_genomes_match_the_plain_walker(photo_domain):
    for seed in range(30):
        g = Genome.random(rng=seed)
        got = evaluate([g.trees[c] for c in CHROMOSOMES], photo_domain)
        for c, value in zip(CHROMOSOMES, got, strict=True):
            assert_same(value, walk(g.trees[c], photo_domain), f"seed {seed} {c}")


def test_bred_population_matches_the_plain_walker(photo_domain):
    pop = Population.random(9, seed=1)
    for k in range(4):
        pop = pop.breed([0, 1], seed=k)
    ts = [g.trees[c] for g in pop for c in CHROMOSOMES] + gen_ramped(20, rng=2, depth=(6, 10))
    for t, got in zip(ts, evaluate(ts, photo_domain), strict=True):
        assert_same(got, walk(t, photo_domain), str(t))


@given(st.lists(trees, min_size=1, max_size=4))
@settings(max_examples=150, deadline=None)
def test_any_trees_match_the_plain_walker(ts):
    rng = np.random.default_rng(5)
    n = 6
    d = Domain(n, {"image": rng.random((n, n)), "getHyperbolic": rng.random((n, n)) < 0.5})
    for t, got in zip(ts, evaluate(ts, d), strict=True):
        assert_same(got, walk(t, d), str(t))


def test_results_do_not_depend_on_the_row_blocks(photo_domain, monkeypatch):
    ts = [g.trees[c] for g in Population.random(9, seed=3) for c in CHROMOSOMES]
    whole = evaluate(ts, photo_domain)
    monkeypatch.setattr(ENGINE, "BLOCK_BYTES", 1)
    monkeypatch.setattr(ENGINE, "MIN_BLOCK_CELLS", 5 * photo_domain.n)  # 48 = 9 blocks of 5, 3
    stats = {}
    blocked = evaluate(ts, photo_domain, stats=stats)
    assert stats["block_rows"] == 5
    for a, b in zip(whole, blocked, strict=True):
        np.testing.assert_array_equal(a, b)


def test_avg_without_float32_indices_gives_the_same(photo_domain, monkeypatch):
    ts = [parse(t) for t in ("avg(x, y)", "avg(sin(*(x, 9)), 0.7)", "avg(0.2, -(y, 2))")]
    fast = evaluate(ts, photo_domain)
    monkeypatch.setattr(ENGINE, "EXACT_INDEX_LIMIT", 0)  # the integer-index path of large n
    for a, b in zip(fast, evaluate(ts, photo_domain), strict=True):
        np.testing.assert_array_equal(a, b)


# -- memory ------------------------------------------------------------------------------------
def shared_subtree_bomb(k: int = 5000, leaf: str = "+(x, {c})") -> str:
    """k distinct subtrees each used twice (the second half in reverse), under a balanced `+`."""
    leaves = [leaf.format(c=f"{(j + 1) / 10_000:.4f}") for j in range(k)]
    level = leaves + leaves[::-1]
    while len(level) > 1:
        pairs = [f"+({a}, {b})" for a, b in zip(level[::2], level[1::2], strict=False)]
        level = pairs + ([level[-1]] if len(level) % 2 else [])
    return level[0]


def _peak(fn):
    tracemalloc.start()
    try:
        result = fn()
        return result, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_shared_subtree_bomb_evaluates_in_bounded_memory():
    text = shared_subtree_bomb()
    assert 150_000 < len(text) < 200_000
    tree = parse(text)
    n = 256  # keeping all 5,000 shared values whole would take 5,000 * 256 KiB = 1.25 GiB
    d = Domain(n)
    stats = {}
    got, peak = _peak(lambda: evaluate(tree, d, stats=stats))
    assert peak < 48 * 2**20, f"peak {peak / 2**20:.0f} MiB"
    assert stats["buffers"] == 0  # a function of x alone: computed on one row
    row = {"x": d.terminal("x")[:1]}  # the value depends on x only: check one row
    np.testing.assert_array_equal(got, np.broadcast_to(got[:1], got.shape))
    assert_same(got[:1], walk(tree, d, row))


def test_many_live_values_stay_within_the_budget():
    # sin(+(image, c)) leaves are two operations deep: all 500 stay live until the second half.
    tree = parse(shared_subtree_bomb(500, "sin(+(image, {c}))"))
    n, budget = 256, 8 * 2**20
    d = Domain(n, {"image": np.random.default_rng(0).random((n, n))})
    d.window_means, d.padded_window_means  # noqa: B018 - the domain's tables, built once
    stats = {}
    got, peak = _peak(lambda: evaluate(tree, d, memory_budget=budget, stats=stats))
    assert stats["buffers"] >= 500 and stats["block_rows"] < n
    assert stats["estimate"] <= budget
    assert peak <= stats["estimate"], f"peak {peak} > estimate {stats['estimate']}"
    assert_same(got, walk(tree, d))


def test_the_image_bomb_recomputes_its_one_operation_leaves():
    tree = parse(shared_subtree_bomb(2000, "+(image, {c})"))
    d = Domain(64, {"image": np.random.default_rng(1).random((64, 64))})
    stats = {}
    got = evaluate(tree, d, stats=stats)
    assert stats["buffers"] < ENGINE.REMATERIALISE_ABOVE
    assert_same(got, walk(tree, d))


def test_values_of_x_or_y_alone_are_computed_once_per_column_or_row(photo_domain):
    ts = [
        parse(t) for t in ("sin(*(x, 7))", "avg(0.3, exp(y))", "+(sin(*(x, 7)), avg(0.3, exp(y)))")
    ]
    stats = {}
    got = evaluate(ts, photo_domain, stats=stats)
    assert stats["buffers"] == 0 and stats["computed"] == 5
    for t, value in zip(ts, got, strict=True):
        assert_same(value, walk(t, photo_domain), str(t))
    assert np.all(got[0] == got[0][:1]) and np.all(got[1] == got[1][:, :1])


def test_recomputing_is_dropped_where_it_does_not_help(photo_domain):
    # Many live two-operation values, and one shared one-operation value that recomputing
    # would not make fewer.
    tree = parse(
        f"+({shared_subtree_bomb(80, 'sin(+(image, {c}))')}, +(*(image, 0.5), *(image, 0.5)))"
    )
    stats = {}
    got = evaluate(tree, photo_domain, stats=stats)
    assert stats["buffers"] > ENGINE.REMATERIALISE_ABOVE
    assert_same(got, walk(tree, photo_domain))


def test_a_genome_over_the_budget_is_refused_before_evaluating():
    tree = parse(shared_subtree_bomb(500, "sin(+(image, {c}))"))
    with pytest.raises(GenomeError) as e:
        evaluate(tree, Domain(256), memory_budget=2**21)
    message = str(e.value)
    assert "\n" not in message
    assert re.search(r"needs about 3\.\d MiB \(50\d intermediate values live at once\)", message)
    assert "over the memory budget of 2.0 MiB" in message and BUDGET_VARIABLE in message


def test_the_budget_is_a_setting(monkeypatch):
    g = Genome.from_texts({c: "x" for c in CHROMOSOMES})
    monkeypatch.setenv(BUDGET_VARIABLE, "0.5")
    assert default_memory_budget() == 2**19
    with pytest.raises(GenomeError, match="memory budget of 0.5 MiB"):
        g.evaluate(None, 256)  # five 256 KiB results
    assert g.evaluate(None, 256, memory_budget=2**21)["x"].shape == (256, 256)
    monkeypatch.setenv(BUDGET_VARIABLE, "lots")
    with pytest.raises(GenomeError, match=BUDGET_VARIABLE):
        default_memory_budget()
    monkeypatch.delenv(BUDGET_VARIABLE)
    assert default_memory_budget() == ENGINE.DEFAULT_MEMORY_BUDGET


# -- the domain cache --------------------------------------------------------------------------
def test_a_canvas_domain_is_built_once_per_n_and_window(astronaut):
    d = domain_for(astronaut, 40)
    assert domain_for(astronaut, 40) is d
    assert domain_for(astronaut, 40).window_means is d.window_means
    assert domain_for(astronaut, 40, avg_window=3) is not d
    assert domain_for(astronaut, 41) is not d


def test_shared_domains_follow_the_arrays_not_their_values():
    image = np.full((8, 8), 0.25, dtype=np.float32)
    image.flags.writeable = False
    d = shared_domain(8, {"image": image})
    assert shared_domain(8, {"image": image}) is d
    other = image.copy()
    assert shared_domain(8, {"image": other}) is not d
    for k in range(ENGINE.DOMAIN_CACHE_SIZE + 1):
        shared_domain(8, {"image": image}, avg_window=k + 1)
    assert len(ENGINE._domains) <= ENGINE.DOMAIN_CACHE_SIZE


def test_a_domain_reads_lazy_maps_only_for_the_terminals_its_trees_read():
    from assemblage.canvas.base import FeatureMaps

    rng = np.random.default_rng(3)
    arrays = {name: rng.random((16, 16)).astype(np.float32) for name in ("image", "getHyperbolic")}
    made: list[str] = []

    def maker(name):
        def make():
            made.append(name)
            return arrays[name]

        return make

    lazy = FeatureMaps({name: maker(name) for name in arrays})
    d = shared_domain(16, lazy)
    assert shared_domain(16, lazy) is d and made == []
    eager = Domain(16, {name: a.copy() for name, a in arrays.items()})
    first = parse("+(x, *(y, 2))")
    assert np.array_equal(evaluate(first, d), evaluate(first, eager)) and made == []
    second = parse("+(getHyperbolic, avg(x, y))")
    assert np.array_equal(evaluate(second, d), evaluate(second, eager))
    assert made == ["image", "getHyperbolic"]  # avg's window means read the image
    evaluate(second, d)
    assert made == ["image", "getHyperbolic"]  # made once
    assert np.array_equal(d.terminal("getelliptical"), eager.terminal("getelliptical"))
