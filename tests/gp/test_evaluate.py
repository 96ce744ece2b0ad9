"""Evaluation over the grid: exact semantics, finiteness, shared subtrees."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from assemblage.gp import Domain, evaluate, gen_ramped, parse
from tests.conftest import FIGURE_2, trees


def grid(n):
    c = (np.arange(n) + 0.5) / n
    x, y = np.meshgrid(c, c)  # x varies along columns, y along rows
    return x, y


@pytest.fixture
def image_domain():
    rng = np.random.default_rng(0)
    n = 16
    image = rng.random((n, n)).astype(np.float32)
    return Domain(n, {"image": image}), image


def test_grid_convention():
    d = Domain(4)
    x = evaluate(parse("x"), d)
    y = evaluate(parse("y"), d)
    assert x[0, 1] == pytest.approx(1.5 / 4) and x[3, 1] == pytest.approx(1.5 / 4)
    assert y[1, 0] == pytest.approx(1.5 / 4) and y[1, 3] == pytest.approx(1.5 / 4)


def test_figure_2_evaluates_to_the_maths(image_domain):
    d, image = image_domain
    x, y = grid(d.n)
    expected = {
        "type": np.maximum(1.79, image + x),
        "rotation": np.minimum(x, 1.8 - np.sin(np.maximum(y, 1.9))),
        "size": np.minimum(y, np.minimum(x, x) - np.sin(np.maximum(x, 1.9))),
        "x": np.abs(x),
        "y": np.sin(y) - x,
    }
    for name, text in FIGURE_2.items():
        got = evaluate(parse(text), d)
        assert got.dtype == np.float32 and got.shape == (d.n, d.n)
        np.testing.assert_allclose(got, expected[name], rtol=1e-5, atol=1e-6, err_msg=name)
    # Spot values by hand: rotation = min(x, 1.8 - sin 1.9) everywhere (y < 1.9).
    assert math.isclose(1.8 - math.sin(1.9), 0.853700, abs_tol=1e-6)


def test_protected_division():
    d = Domain(8)
    x, y = grid(8)
    np.testing.assert_allclose(evaluate(parse("%(x, y)"), d), x / y, rtol=1e-6)
    assert np.all(evaluate(parse("%(x, -(y, y))"), d) == 1.0)
    assert np.all(evaluate(parse("%(1, 0.0000001)"), d) == 1.0)
    got = evaluate(parse("%(1, -(x, 0.5625))"), d)  # zero exactly in column 4 (x = 0.5625)
    assert np.all(got[:, 4] == 1.0)
    np.testing.assert_allclose(got[:, 0], 1 / (x[:, 0] - 0.5625), rtol=1e-6)


def test_pow_exp_and_overflow_become_finite():
    d = Domain(8)
    x, y = grid(8)
    np.testing.assert_allclose(evaluate(parse("pow(-(x, 1), y)"), d), np.abs(x - 1) ** y, rtol=1e-5)
    assert np.all(evaluate(parse("pow(0, -(0.0, y))"), d) == 0.0)  # 0^negative = inf -> 0
    assert np.all(evaluate(parse("pow(0, 0)"), d) == 1.0)
    assert np.all(evaluate(parse("exp(1000)"), d) == 0.0)
    np.testing.assert_allclose(evaluate(parse("exp(x)"), d), np.exp(x), rtol=1e-6)
    big = evaluate(parse("*(exp(*(x, 100)), exp(80))"), d)  # overflows only where x > 0.08
    assert np.all(np.isfinite(big))
    assert big[0, 0] > 1e30 and np.all(big[:, 1:] == 0.0)
    inf_minus_inf = evaluate(
        parse("-(exp(*(x, 2000)), exp(*(y, 2000)))"), d
    )  # each exp overflows -> 0
    assert np.all(inf_minus_inf == 0.0)


def test_trigonometry_in_radians():
    d = Domain(8)
    x, _ = grid(8)
    np.testing.assert_allclose(
        evaluate(parse("cos(*(x, 3.14159265))"), d), np.cos(x * np.pi), atol=1e-6
    )
    np.testing.assert_allclose(
        evaluate(parse("atan(%(x, 0.01))"), d), np.arctan(x / 0.01), atol=1e-6
    )


@pytest.mark.parametrize("m", [1, 3, 4, 5])
def test_avg_is_the_window_mean_around_the_point(image_domain, m):
    _, image = image_domain
    n = image.shape[0]
    d = Domain(n, {"image": image}, avg_window=m)
    got = evaluate(parse("avg(y, -(1, x))"), d)  # the window centred at (a=y, b=1-x)
    x, y = grid(n)
    expected = np.zeros((n, n))
    for i in range(n):
        for j in range(n):
            a, b = y[i, j], 1 - x[i, j]
            col = min(int(a * n), n - 1)
            row = min(int(b * n), n - 1)
            r0, r1 = max(row - m // 2, 0), min(row - m // 2 + m, n)
            c0, c1 = max(col - m // 2, 0), min(col - m // 2 + m, n)
            expected[i, j] = image[r0:r1, c0:c1].mean()
    np.testing.assert_allclose(got, expected, rtol=1e-5)


def test_avg_clamps_points_outside_the_unit_square(image_domain):
    d, image = image_domain
    corner = evaluate(parse("avg(-5, 7)"), d)  # clamps to (0, 1): bottom-left corner window
    assert np.allclose(corner, image[-3:, :3].mean(), rtol=1e-5)


@given(trees, st.sampled_from([1, 2, 7]))
@settings(max_examples=200, deadline=None)
def test_any_tree_evaluates_finite_float32(tree, n):
    rng = np.random.default_rng(n)
    d = Domain(n, {"image": rng.random((n, n)), "getElliptical": rng.random((n, n))})
    out = evaluate(tree, d)
    assert out.shape == (n, n) and out.dtype == np.float32
    assert np.all(np.isfinite(out))


def test_population_evaluation_equals_separate_evaluation():
    rng = np.random.default_rng(3)
    d = Domain(32, {"image": rng.random((32, 32))})
    ts = gen_ramped(30, rng=4, depth=(2, 6))
    ts += [ts[0], ts[3].replace(1, ts[5])]  # repeats and shared subtrees
    together = evaluate(ts, d)
    for t, got in zip(ts, together, strict=True):
        np.testing.assert_array_equal(got, evaluate(t, d))
    # Each result is the caller's own array even when trees repeat.
    together[0][:] = -1
    assert not np.all(together[len(ts) - 2] == -1)


def test_identical_subtrees_are_computed_once():
    d = Domain(8)
    shared = "sin(*(x, y))"
    ts = [parse(f"+({shared}, {k})") for k in (0.1, 0.2, 0.3)]
    stats = {}
    evaluate(ts, d, stats=stats)
    assert stats["nodes"] == 18
    assert stats["computed"] == 2 + 3  # * and sin once, then three additions
    stats = {}
    evaluate(parse("+(sin(0.5), *(2, 3))"), d, stats=stats)
    assert stats["computed"] == 0  # constant subtrees fold to a scalar


def test_terminal_results_are_copies():
    d = Domain(4)
    out = evaluate(parse("x"), d)
    out[:] = 7
    assert evaluate(parse("x"), d)[0, 0] == pytest.approx(0.125)


def test_window_means_stay_in_range_on_black_areas():
    # Running sums of a large black-and-white map leave rounding residue in the black windows.
    n = 1024
    rng = np.random.default_rng(0)
    image = np.where(rng.random((n, n)) < 0.5, 0.0, 1.0).astype(np.float32)
    image[: n // 2] = 0.0
    d = Domain(n, {"image": image})
    assert d.window_means.min() >= 0.0 and d.window_means.max() <= 1.0
    out = evaluate(parse("pow(0, avg(x, y))"), d)  # 0 ** tiny negative would be inf
    assert np.all(np.isfinite(out))


@pytest.mark.parametrize("threads", [2, 3])
def test_row_blocks_run_at_once_give_the_values_of_one_run(threads, monkeypatch):
    """The grid's row blocks split into runs on several threads (each with buffers of its own,
    avg and protected operations included, a tight budget that leaves room for fewer runs):
    every value is the one-thread value."""
    import importlib

    from assemblage import jit

    evaluate_module = importlib.import_module("assemblage.gp.evaluate")
    monkeypatch.setattr(jit, "SPLIT_MIN", 64)
    monkeypatch.setattr(evaluate_module, "BLOCK_BYTES", 4096)  # many blocks at n = 96
    monkeypatch.setattr(evaluate_module, "MIN_BLOCK_CELLS", 96)
    rng = np.random.default_rng(11)
    n = 96
    d = Domain(n, {"image": rng.random((n, n)), "getElliptical": rng.random((n, n))})
    ts = gen_ramped(16, rng=5, depth=(2, 7))
    ts += [parse("avg(*(x, 3), sin(y))"), parse("/(x, -(y, y))"), parse("pow(x, *(y, 40))")]
    split, runs = jit.split, []

    def counted(fn, ranges, **options):
        runs.append(len(ranges))
        return split(fn, ranges, **options)

    monkeypatch.setattr(jit, "split", counted)
    with jit.threads_forced(1):
        want = evaluate(ts, d, clip=(0.0, 1.0))
    with jit.threads_forced(threads):
        got = evaluate(ts, d, clip=(0.0, 1.0))
        stats = {}
        evaluate(ts, d, stats=stats)
        tight = evaluate(ts, d, clip=(0.0, 1.0), memory_budget=stats["estimate"] + 1)
    assert runs[0] == runs[3] == 1  # one thread; no room in the budget for a second scratch
    assert runs[1] == runs[2] >= threads
    for a, b, c in zip(want, got, tight, strict=True):
        np.testing.assert_array_equal(a, b)
        np.testing.assert_array_equal(a, c)
