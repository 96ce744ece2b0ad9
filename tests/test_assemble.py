"""Genotype → phenotype on the image plane: placement, types, sizes, colours, coverage, files."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from assemblage import Genome, ImageCanvas
from assemblage.assemble import ARRAYS, Assemblage, assemble, top_view
from assemblage.library import ObjectLibrary, primitive


def grid_genome(**texts) -> Genome:
    base = {"type": "0.5", "rotation": "0", "size": "0.5", "x": "x", "y": "y"}
    return Genome.from_texts({**base, **texts})


@pytest.fixture(scope="module")
def stripes(tmp_path_factory):
    """A 40×20 image: left half red, right half blue, with a green bottom row."""
    a = np.zeros((20, 40, 3), np.uint8)
    a[:, :20] = (255, 0, 0)
    a[:, 20:] = (0, 0, 255)
    a[-1] = (0, 255, 0)
    p = tmp_path_factory.mktemp("img") / "stripes.png"
    Image.fromarray(a).save(p)
    return ImageCanvas.open(p)


def test_identity_position_places_every_grid_centre(astronaut):
    n = 16
    a = assemble(grid_genome(), astronaut, None, n)
    assert a.count == n * n
    c = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(c, c)
    np.testing.assert_allclose(a.uv, np.c_[u.ravel(), v.ravel()], atol=1e-6)
    w, h = astronaut.extent
    np.testing.assert_allclose(a.position[:, 0], (u.ravel() - 0.5) * w, atol=1e-6)
    np.testing.assert_allclose(
        a.position[:, 1], (0.5 - v.ravel()) * h, atol=1e-6
    )  # canvas y → world −y
    assert np.all(a.position[:, 2] == 0) and np.all(a.normal == [0, 0, 1])
    # Coloured by the image at the grid centre (bilinear at pixel-centre positions).
    expected = astronaut.colour(u.ravel(), v.ravel())
    np.testing.assert_allclose(a.colour, expected, atol=1e-6)
    px = (u.ravel() * 512).astype(int), (v.ravel() * 512).astype(int)
    rgb = astronaut.rgb[px[1], px[0]]  # 512/16 = 32 px cells: centres fall between 4 pixels
    assert np.abs(a.colour - rgb).mean() < 0.05


def test_colour_follows_the_image_upright(stripes):
    a = assemble(grid_genome(), stripes, None, 20)
    left = a.position[:, 0] < 0
    bottom = a.uv[:, 1] > 0.96
    assert np.all(a.colour[left & ~bottom] == [1, 0, 0]) and np.all(
        a.colour[~left & ~bottom] == [0, 0, 1]
    )
    assert a.position[bottom, 1].max() < 0  # the bottom image row is at the bottom of the world
    assert np.all(a.colour[bottom][:, 1] > 0.4)
    w, h = stripes.extent
    assert (w, h) == (1.0, 0.5)  # aspect ratio kept, longer side 1


@pytest.mark.parametrize("k", [1, 2, 3, 5])
def test_type_thresholds(astronaut, k):
    lib = ObjectLibrary.from_names(["cube", "sphere", "pyramid", "cone", "torus"][:k])
    a = assemble(grid_genome(type="x"), astronaut, lib, 32)
    expected = np.minimum(np.floor(a.uv[:, 0] * k), k - 1).astype(int)
    np.testing.assert_array_equal(a.kind, expected)
    ones = assemble(grid_genome(type="1"), astronaut, lib, 4)
    assert np.all(ones.kind == k - 1)  # T = 1 is the last object, not out of range


def test_rotation_size_and_dropped_objects(astronaut):
    n = 16
    a = assemble(grid_genome(rotation="x", size="-(x, 0.5)"), astronaut, None, n)
    # size = x − 0.5 is ≤ 0 on the left half: those objects are dropped
    assert a.count == n * n // 2 and np.all(a.uv[:, 0] > 0.5)
    np.testing.assert_allclose(a.angle, 2 * math.pi * a.uv[:, 0], rtol=1e-6)
    np.testing.assert_allclose(a.scale, (a.uv[:, 0] - 0.5) * 2 / n, rtol=1e-5, atol=1e-7)


def test_type_rotation_size_are_read_at_the_placed_position(astronaut):
    # x-position is constant 0.25: every object sits in column 0.25, and its type is read there.
    lib = ObjectLibrary.from_names(["cube", "sphere"])
    a = assemble(grid_genome(type="x", x="0.25"), astronaut, lib, 8)
    assert np.all(a.kind == 0) and np.allclose(a.uv[:, 0], 0.25)


def test_library_colour_overrides_the_image(astronaut):
    lib = ObjectLibrary((primitive("cube", colour="#00ff00"), primitive("sphere")))
    a = assemble(grid_genome(type="x"), astronaut, lib, 8)
    assert np.all(a.colour[a.kind == 0] == [0, 1, 0])
    assert not np.all(a.colour[a.kind == 1] == [0, 1, 0])


def test_frames_turn_about_the_normal(astronaut):
    a = assemble(grid_genome(rotation="0.25"), astronaut, None, 4)  # a quarter turn
    f = a.frames()
    np.testing.assert_allclose(
        f[:, :, 0], np.tile([0, 1, 0], (16, 1)), atol=1e-6
    )  # local x → world y
    np.testing.assert_allclose(f[:, :, 2], np.tile([0, 0, 1], (16, 1)), atol=1e-6)
    assert np.allclose(np.linalg.det(f), 1.0)
    m = a.matrices()
    np.testing.assert_allclose(m[:, :, 3], a.position)
    np.testing.assert_allclose(np.linalg.norm(m[:, :, 0], axis=1), a.scale, rtol=1e-6)


def test_coverage(astronaut):
    assert assemble(
        grid_genome(type="0", size="0.5"), astronaut, None, 32
    ).coverage == pytest.approx(1.0)  # cubes tile
    quarter = assemble(grid_genome(type="0", size="0.25"), astronaut, None, 32).coverage
    assert quarter == pytest.approx(0.25, abs=0.02)
    spheres = assemble(grid_genome(type="0.5", size="0.5"), astronaut, None, 32).coverage
    assert spheres == pytest.approx(math.pi / 4, abs=0.03)  # discs inscribed in the cells
    one_spot = assemble(grid_genome(x="0.5", y="0.5"), astronaut, None, 32).coverage
    assert one_spot < 0.002  # the paper's sparse first generations
    assert assemble(grid_genome(size="0"), astronaut, None, 8).coverage == 0.0


def test_empty_and_save_load_round_trip(astronaut, tmp_path):
    empty = assemble(grid_genome(size="0"), astronaut, None, 8)
    assert empty.count == 0 and empty.position.shape == (0, 3)
    a = assemble(grid_genome(type="x", rotation="y"), astronaut, None, 16)
    path = a.save(tmp_path / "objects.npz")
    with np.load(path) as data:
        assert {"kind", "position", "normal", "angle", "scale", "colour", "uv"} <= set(data.files)
    b = Assemblage.load(path)
    for name in ("kind", "position", "normal", "tangent", "angle", "scale", "colour", "uv"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert b.library.names == a.library.names and b.meta["n"] == 16
    empty.save(tmp_path / "empty.npz")
    assert Assemblage.load(tmp_path / "empty.npz").count == 0


def test_an_images_normals_and_tangents_are_one_shared_row(astronaut, tmp_path):
    a = assemble(grid_genome(type="x", rotation="y"), astronaut, None, 16)
    for name, row in (("normal", (0, 0, 1)), ("tangent", (1, 0, 0))):
        values = getattr(a, name)
        assert values.shape == (len(a), 3) and values.dtype == np.float32
        assert values.strides[0] == 0 and not values.flags.writeable  # one row, no k copies
        assert (values == np.float32(row)).all()
        with pytest.raises(ValueError):
            values[0] = 0  # nothing writes into the row all objects share
    frames = a.frames()
    np.testing.assert_allclose(frames[:, :, 2], np.tile([0, 0, 1], (len(a), 1)))
    assert a.matrices().shape == (len(a), 3, 4)
    keep = a.kind == 0  # subsetting copies: the rows of the objects kept, writable
    part = Assemblage(**{name: getattr(a, name)[keep] for name in ARRAYS}, library=a.library)
    assert part.normal.flags.c_contiguous and part.normal.flags.writeable
    b = Assemblage.load(a.save(tmp_path / "a.npz"))
    np.testing.assert_array_equal(b.normal, a.normal)
    np.testing.assert_array_equal(b.tangent, a.tangent)
    writable = np.lib.stride_tricks.as_strided(np.zeros(3, np.float32), (len(a), 3), (0, 4))
    mine = Assemblage(**{**{name: getattr(a, name) for name in ARRAYS}, "normal": writable})
    assert mine.normal.flags.c_contiguous  # a writable stride-0 view is copied: rows of its own


def test_png_repr(astronaut):
    a = assemble(grid_genome(type="x"), astronaut, None, 16)
    png = a._repr_png_()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"
    view = top_view(a, 64)
    assert view.shape == (64, 64, 3) and view.dtype == np.uint8 and view.mean() > 10


def test_assemblage_is_data_with_its_canvas_and_coverage(astronaut, tmp_path):
    a = assemble(grid_genome(type="0", size="0.5"), astronaut, None, 16)
    assert a.canvas == astronaut.info and a.canvas.kind == "image"
    assert a.coverage == pytest.approx(1.0) and set(a.meta) == {"n", "size_max_cells", "genome"}
    quick = assemble(grid_genome(type="0", size="0.5"), astronaut, None, 16, coverage=False)
    assert quick.coverage is None and quick.canvas == a.canvas
    b = Assemblage.load(a.save(tmp_path / "a.npz"))
    assert b.canvas == a.canvas and b.coverage == a.coverage and b.meta == a.meta
    assert "coverage" in repr(a) and "unknown" in repr(quick)


def test_old_meta_becomes_canvas_info(astronaut):
    a = assemble(grid_genome(), astronaut, None, 4)
    old_meta = {
        "n": 4,
        "canvas": "MeshCanvas",
        "canvas_bounds": [[-1, -2, -3], [1, 2, 3]],
        "canvas_source": "hand.obj",
        "canvas_uv": "lscm",
        "uv_method": "lscm",
        "coverage": 0.25,
    }
    arrays = {name: getattr(a, name) for name in ARRAYS}
    b = Assemblage(**arrays, meta=old_meta)
    assert b.meta == {"n": 4} and b.coverage == 0.25
    assert b.canvas.kind == "mesh" and b.canvas.source == "hand.obj" and b.canvas.uv == "lscm"
    assert b.canvas.bounds == ((-1.0, -2.0, -3.0), (1.0, 2.0, 3.0))
    assert Assemblage(**arrays).canvas is None  # nothing recorded: unknown, not guessed
    bare = Assemblage(**arrays, meta={"canvas": "MeshCanvas"}).canvas
    assert bare.kind == "mesh" and bare.bounds is None and bare.box is None


def _rasterise_cell_by_cell(xy, half, round_, angle, rect, resolution, colour=None):
    """The rasteriser's cell test done the long way (the method before the tests were split
    into per-column and per-row parts): every footprint tests all cells of the largest box,
    each cell's offsets and rotated coordinates computed from scratch, footprints in order."""
    (x0, y0), (x1, y1) = rect
    cell = max(x1 - x0, y1 - y0) / resolution
    cols, rows = int(round((x1 - x0) / cell)), int(round((y1 - y0) / cell))
    width = cols + 2
    mask = np.zeros((rows + 2) * width, bool)
    painted = np.zeros(((rows + 2) * width, 3), np.float32)
    xy, angle = np.asarray(xy, np.float32), np.asarray(angle, np.float32)
    px = ((xy[:, 0] - np.float64(x0)) / cell).astype(np.float32)
    py = ((np.float64(y1) - xy[:, 1]) / cell).astype(np.float32)
    hx = (np.asarray(half[:, 0], np.float32) / np.float32(cell)).astype(np.float32)
    hy = (np.asarray(half[:, 1], np.float32) / np.float32(cell)).astype(np.float32)
    cos, sin = np.cos(angle), np.sin(angle)
    ex = np.abs(cos) * hx + np.abs(sin) * hy + np.float32(1e-3)
    ey = np.abs(sin) * hx + np.abs(cos) * hy + np.float32(1e-3)
    sx, sy = int((np.floor(2 * ex) + 1).max()), int((np.floor(2 * ey) + 1).max())
    oy, ox = (g.ravel() for g in np.meshgrid(np.arange(sy), np.arange(sx), indexing="ij"))
    fx, fy = np.floor(px), np.floor(py)
    rx = (np.ceil(px - ex - np.float32(0.5)) - fx).astype(np.int32)[:, None] + ox
    ry = (np.ceil(py - ey - np.float32(0.5)) - fy).astype(np.int32)[:, None] + oy
    dx = (fx - px + np.float32(0.5))[:, None] + rx.astype(np.float32)
    dy = (py - fy - np.float32(0.5))[:, None] - ry.astype(np.float32)
    lx = np.abs(cos[:, None] * dx + sin[:, None] * dy) / hx[:, None]
    ly = np.abs(cos[:, None] * dy - sin[:, None] * dx) / hy[:, None]
    inside = np.where(round_[:, None], lx**2 + ly**2 <= 1.0, np.maximum(lx, ly) <= 1.0)
    ci = np.clip(fx.astype(np.int32)[:, None] + rx, -1, cols)
    ri = np.clip(fy.astype(np.int32)[:, None] + ry, -1, rows)
    flat = (ri + 1) * width + ci + 1
    for i in range(len(px)):
        mask[flat[i][inside[i]]] = True
        if colour is not None:
            painted[flat[i][inside[i]]] = colour[i]
    grid = (rows + 2, width)
    return (
        mask.reshape(grid)[1:-1, 1:-1],
        painted.reshape(*grid, 3)[1:-1, 1:-1] if colour is not None else None,
    )


@pytest.mark.parametrize("seed", range(8))
def test_rasterise_marks_the_cells_that_testing_each_cell_from_scratch_marks(seed):
    """The per-column/per-row split of the cell test, the grouping by box shape and the
    chunking change how much is computed, never which cells are marked or painted."""
    from assemblage.footprint import rasterise

    rng = np.random.default_rng(100 + seed)
    k, resolution = int(rng.integers(1, 400)), int(rng.integers(8, 120))
    xy = rng.uniform(-0.6, 0.6, (k, 2))
    scale = [0.002, 0.01, 0.05, 0.2][seed % 4]  # from mostly smaller than a cell to many cells
    half = rng.uniform(0.0, 1.0, (k, 2)) ** 2 * scale + 1e-6
    round_ = rng.random(k) < [0.0, 0.5, 1.0][seed % 3]
    angle = rng.uniform(-4, 4, k).astype(np.float32)
    colour = rng.random((k, 3)).astype(np.float32) if seed % 2 else None
    rect = ((-0.5, -0.3), (0.5, 0.4))
    want_mask, want_paint = _rasterise_cell_by_cell(
        xy, half, round_, angle, rect, resolution, colour
    )
    for chunk in (5, 65536):
        mask, paint = rasterise(
            xy, half, round_, angle, rect, resolution, colour=colour, chunk=chunk
        )
        assert np.array_equal(mask, want_mask)
        if colour is None:
            assert paint is None
        else:
            assert np.array_equal(paint, want_paint)


@pytest.mark.parametrize("seed", range(6))
def test_rasterise_marks_exactly_the_cells_whose_centre_is_in_a_footprint(seed):
    from assemblage.footprint import rasterise

    rng = np.random.default_rng(seed)
    k, resolution = 40, 48
    xy = rng.uniform(-0.6, 0.6, (k, 2))
    half = rng.uniform(0.0, 0.12, (k, 2))
    round_ = rng.random(k) < 0.5
    angle = rng.uniform(-4, 4, k)
    rect = ((-0.5, -0.3), (0.5, 0.3))
    mask, _ = rasterise(xy, half, round_, angle, rect, resolution)
    cell = 1.0 / resolution
    assert mask.shape == (29, 48)
    cx = -0.5 + (np.arange(48) + 0.5) * cell
    cy = 0.3 - (np.arange(29) + 0.5) * cell  # row 0 at the top
    X, Y = np.meshgrid(cx, cy)
    want = np.zeros_like(mask)
    for (x, y), (hx, hy), r, t in zip(xy, half, round_, angle, strict=True):
        dx, dy = X - x, Y - y
        lx = np.abs(np.cos(t) * dx + np.sin(t) * dy) / max(hx, 1e-12)
        ly = np.abs(np.cos(t) * dy - np.sin(t) * dx) / max(hy, 1e-12)
        want |= (lx**2 + ly**2 <= 1) if r else (np.maximum(lx, ly) <= 1)
    # float32 in the raster: a centre within a hair of an edge may fall either way
    assert (mask != want).sum() <= 2


@pytest.mark.parametrize("seed", range(4))
def test_footprints_far_larger_than_the_raster_test_only_its_cells(seed):
    """Objects thousands of canvas widths across (a large --size-max) test the raster's cells,
    not their own boxes (which would need terabytes): the same cells as the definition."""
    from assemblage.footprint import rasterise

    rng = np.random.default_rng(9 + seed)
    k, resolution = 4, 40
    half = rng.uniform(500, 5000, (k, 2))
    angle = rng.uniform(-4, 4, k)
    # huge footprints whose edge along their own x axis crosses the raster, near its centre
    edge = half[:, 0] - rng.uniform(-0.3, 0.3, k)
    xy = -edge[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    half[:3] = [[0.01, 0.01], [4000, 0.05], [0.05, 4000]]  # small, a long bar, a tall bar
    xy[:3] = 0.0
    round_ = rng.random(k) < 0.5
    rect = ((-0.5, -0.3), (0.5, 0.3))
    colour = rng.random((k, 3)).astype(np.float32) if seed % 2 else None
    mask, _ = rasterise(xy, half, round_, angle, rect, resolution, colour=colour)
    cell = 1.0 / resolution
    cx = -0.5 + (np.arange(40) + 0.5) * cell
    cy = 0.3 - (np.arange(24) + 0.5) * cell
    X, Y = np.meshgrid(cx, cy)
    want = np.zeros_like(mask)
    for (x, y), (hx, hy), r, t in zip(xy, half, round_, angle, strict=True):
        dx, dy = X - x, Y - y
        lx = np.abs(np.cos(t) * dx + np.sin(t) * dy) / hx
        ly = np.abs(np.cos(t) * dy - np.sin(t) * dx) / hy
        want |= (lx**2 + ly**2 <= 1) if r else (np.maximum(lx, ly) <= 1)
    assert want.any() and not want.all()
    assert (mask != want).sum() <= 2  # float32 in the raster: a hair from an edge either way
