"""The function visualiser: value·255 greyscale maps and the labelled sheet."""

from __future__ import annotations

import numpy as np
from PIL import Image

from assemblage import Genome
from assemblage.visualiser import chromosome_images, sheet, to_grey, write_visualisation
from tests.conftest import FIGURE_2


def test_grey_is_value_times_255():
    a = np.array([[0.0, 0.5], [1.0, 0.25]], dtype=np.float32)
    assert np.asarray(to_grey(a)).tolist() == [[0, 128], [255, 64]]


def test_maps_show_the_values_with_row_zero_on_top(astronaut):
    g = Genome.from_texts({**FIGURE_2, "x": "x", "y": "y"})
    images = chromosome_images(g, astronaut, 32)
    x = np.asarray(images["x"], dtype=float)
    y = np.asarray(images["y"], dtype=float)
    assert x[0, 0] < x[0, -1] and np.all(x[0] == x[-1])  # x grows to the right
    assert y[0, 0] < y[-1, 0] and np.all(y[:, 0] == y[:, -1])  # y grows downward
    assert np.all(np.asarray(images["type"]) == 255)


def test_sheet_has_five_panels_and_the_texts(astronaut, tmp_path):
    g = Genome.from_texts(FIGURE_2)
    im = sheet(g, astronaut, 32, panel=100, title="figure 2")
    assert im.mode == "RGB" and im.width >= 5 * 100
    paths = write_visualisation(g, astronaut, tmp_path, 32)
    assert [p.name for p in paths] == [
        "type.png",
        "rotation.png",
        "size.png",
        "x.png",
        "y.png",
        "sheet.png",
    ]
    assert Image.open(paths[0]).size == (32, 32) and Image.open(paths[0]).mode == "L"
