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
