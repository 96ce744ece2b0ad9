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


def test_sheet_shows_each_map_in_its_panel_with_text_below(astronaut, tmp_path):
    g = Genome.from_texts(FIGURE_2)
    images = chromosome_images(g, astronaut, 32)
    im = sheet(g, astronaut, 32, panel=96, title="figure 2")
    assert im.mode == "RGB" and im.width == 12 + 5 * (96 + 12)
    pixels = np.asarray(im, dtype=np.int16)
    top = 12 + 26 + 22  # padding, title, label
    for k, c in enumerate(images):
        x0 = 12 + k * (96 + 12)
        # Inside the frame line, the panel is the 32×32 map scaled 3× (nearest), grey as RGB.
        panel = pixels[top + 3 : top + 93, x0 + 3 : x0 + 93]
        want = np.asarray(images[c].resize((96, 96), Image.Resampling.NEAREST), dtype=np.int16)
        want = want[3:93, 3:93]
        assert np.array_equal(panel[..., 0], want), c
        assert np.array_equal(panel[..., 0], panel[..., 2]), c
        # The expression text is drawn (dark pixels) under the panel and its label above it.
        below = pixels[top + 96 + 6 : top + 96 + 6 + 16, x0 : x0 + 96]
        above = pixels[12 + 26 : top, x0 : x0 + 96]
        assert (below < 128).any() and (above < 128).any(), c
    title = pixels[12 : 12 + 20, 12 : 12 + 100]
    assert (title < 128).any()
    paths = write_visualisation(g, astronaut, tmp_path, 32)
    images = chromosome_images(g, astronaut, 32)
    assert [p.name for p in paths] == [
        "type.png",
        "rotation.png",
        "size.png",
        "x.png",
        "y.png",
        "sheet.png",
    ]
    for path, c in zip(paths[:5], images, strict=True):
        written = Image.open(path)
        assert written.size == (32, 32) and written.mode == "L"
        assert np.array_equal(np.asarray(written), np.asarray(images[c])), c
