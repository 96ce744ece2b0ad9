"""The bounded palette of the exports: at most `size` colours, each the mean of its members."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage.export.palette import delta_e, linear_to_lab, palette


@pytest.mark.parametrize("size", [1, 7, 64, 256])
def test_palette_is_bounded_and_each_colour_is_the_mean_of_its_members(size):
    rng = np.random.default_rng(size)
    colours = rng.uniform(0, 1, (5000, 3)).astype(np.float32)
    p, index = palette(colours, size)
    assert len(p) <= size and index.shape == (5000,)
    assert set(np.unique(index)) == set(range(len(p)))  # none unused
    for c in range(len(p)):
        np.testing.assert_allclose(p[c], colours[index == c].mean(0), atol=1e-5)


def test_few_colours_are_kept_exactly():
    colours = np.repeat(np.array([[0, 0, 0], [1, 0.5, 0.25], [0.2, 0.4, 0.6]], np.float32), 10, 0)
    p, index = palette(colours, 256)
    np.testing.assert_allclose(p[index], colours, atol=1e-6)


def test_error_falls_as_the_palette_grows():
    colours = np.random.default_rng(1).uniform(0, 1, (20000, 3))
    errors = [delta_e(colours, p[i]).mean() for p, i in (palette(colours, s) for s in (8, 64, 512))]
    assert errors[0] > errors[1] > errors[2]


def test_lab_of_white_and_black():
    np.testing.assert_allclose(linear_to_lab([1.0, 1.0, 1.0]), [100, 0, 0], atol=1e-4)
    np.testing.assert_allclose(linear_to_lab([0.0, 0.0, 0.0]), [0, 0, 0], atol=1e-9)
    assert palette(np.zeros((0, 3)), 4)[0].shape == (0, 3)


def test_many_cells_start_from_coarse_cells_at_about_the_same_error(monkeypatch):
    """Colours filling many cells: the median cut on COARSE cells, then a step on the fine ones,
    comes within a few per cent of running everything on the fine cells."""
    from assemblage.export import palette as module

    colours = np.random.default_rng(3).uniform(0, 1, (60000, 3)) ** 2
    p, index = palette(colours, 64)
    coarse = delta_e(colours, p[index]).mean()
    monkeypatch.setattr(module, "COARSE", module.BIN)  # every step on the fine cells
    q, fine_index = palette(colours, 64)
    fine = delta_e(colours, q[fine_index]).mean()
    assert not np.array_equal(index, fine_index)  # the coarse path was taken
    assert coarse <= fine * 1.03
    for c in range(len(p)):
        np.testing.assert_allclose(p[c], colours[index == c].mean(0), atol=1e-5)


@pytest.mark.parametrize("spread", [3.0, 1e6])  # a dense table of cells, and a sparse range
def test_cells_are_the_unique_keys(spread):
    from assemblage.export.palette import _cells

    lab = np.random.default_rng(0).normal(0, spread, (20000, 3))
    inverse, counts = _cells(lab, 1.0)
    key = [tuple(k) for k in np.floor(lab).astype(np.int64)]
    _, expected, expected_counts = np.unique(
        np.array(key), axis=0, return_inverse=True, return_counts=True
    )
    np.testing.assert_array_equal(inverse, expected.reshape(-1))
    np.testing.assert_array_equal(counts, expected_counts)


def test_fast_lab_agrees_with_linear_to_lab():
    from assemblage.export.palette import _lab_columns

    colours = np.random.default_rng(2).uniform(0, 1, (5000, 3)) ** 3  # many dark colours
    np.testing.assert_allclose(_lab_columns(colours), linear_to_lab(colours), atol=2e-3)


def _median_cut_by_index_lists(points, weights, size):
    """The median cut as defined: each box a list of point indices, split at the weighted median
    of its widest axis, the box with the largest weighted squared spread first."""
    import heapq

    label = np.zeros(len(points), np.int64)

    def entry(members):
        w, p = weights[members], points[members].T
        spread = np.square(p - (p @ w / w.sum())[:, None]) @ w
        return (-float(spread.max()), int(members[0]), members)

    heap, boxes = [entry(np.arange(len(points)))], 1
    while boxes < size and heap:
        score, _, members = heapq.heappop(heap)
        if score == 0 or len(members) < 2:
            continue
        p = points[members].T
        order = members[np.argsort(p[int(np.argmax(p.max(1) - p.min(1)))], kind="stable")]
        cumulative = np.cumsum(weights[order])
        cut = min(max(int(np.searchsorted(cumulative, cumulative[-1] / 2)), 1), len(order) - 1)
        label[order[cut:]] = boxes
        boxes += 1
        heapq.heappush(heap, entry(order[:cut]))
        heapq.heappush(heap, entry(order[cut:]))
    return label


@pytest.mark.parametrize("case", ["spread", "ties", "few"])
def test_median_cut_on_runs_splits_as_the_index_list_definition(case):
    """The median cut keeps each box as a run of one reordered array; its boxes are those of
    the definition (index lists), ties and tiny boxes included."""
    from assemblage.export.palette import _median_cut

    rng = np.random.default_rng(len(case))
    m = {"spread": 6000, "ties": 3000, "few": 5}[case]
    points = rng.uniform(0, 100, (m, 3))
    if case == "ties":
        points = np.round(points / 25) * 25  # many equal coordinates and equal spreads
    weights = rng.integers(1, 50, m).astype(np.float64)
    for size in (1, 2, 17, 256):
        expected = _median_cut_by_index_lists(points, weights, size)
        np.testing.assert_array_equal(_median_cut(points, weights, size), expected)
