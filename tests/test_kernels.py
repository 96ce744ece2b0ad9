"""The compiled kernels of large assemblies give bit for bit what the NumPy paths give: sampling
(`Bilinear.sample`, `from_table`), the image canvas' placement and the footprint raster, each
compared with `jit.forced(True)` against `jit.forced(False)` on random and edge-case inputs."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage import Genome, ImageCanvas, jit
from assemblage.assemble import ARRAYS, Assemblage, assemble
from assemblage.footprint import rasterise
from assemblage.library import ObjectLibrary, primitive
from assemblage.sampling import Bilinear, corner_table

pytestmark = pytest.mark.skipif(not jit.available(), reason="numba is not installed")


def both(fn):
    """fn() with the kernels (at every size) and without: (kernel's, NumPy's)."""
    with jit.forced(True):
        got = fn()
    with jit.forced(False):
        want = fn()
    return got, want


def assert_laid_out(name, got, want):
    """Both paths lay an image's arrays out alike: C-contiguous, but the normal and tangent,
    one read-only row seen for every object."""
    if name in ("normal", "tangent"):
        assert got.strides[0] == want.strides[0] == 0
        assert not got.flags.writeable and not want.flags.writeable
    else:
        assert got.flags.c_contiguous and want.flags.c_contiguous


def points(rng, count, spread=1.4):
    """Canvas points, some beyond the square and on its corners and cell centres."""
    u = rng.random(count, dtype=np.float32) * np.float32(spread) - np.float32((spread - 1) / 2)
    v = rng.random(count, dtype=np.float32) * np.float32(spread) - np.float32((spread - 1) / 2)
    edge = np.array([0, 1, 0, 1, 0.5, -0.0, np.inf, -np.inf], np.float32)
    if count >= len(edge):
        u[: len(edge)], v[: len(edge)] = edge, edge[::-1]
    return u, v


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (6, 1), (2, 2), (37, 52), (256, 256)])
@pytest.mark.parametrize("count", [0, 1, 9, 5000])
def test_sampling_kernels_are_bit_identical(shape, count):
    rng = np.random.default_rng(count + sum(shape))
    u, v = points(rng, count)
    maps = [rng.random(shape, dtype=np.float32) for _ in range(3)]
    maps[1] = maps[1].astype(np.float64)  # converted to float32 first, as NumPy's path does
    maps[2] = np.asfortranarray(maps[2])  # not C-contiguous
    table = corner_table(rng.random((*shape, 3), dtype=np.float32))

    def sample():
        at = Bilinear(shape, u, v)
        return [*at.sample(*maps), *at.sample(maps[0]), at.from_table(table)]

    for got, want in zip(*both(sample), strict=True):
        assert got.shape == want.shape and got.dtype == want.dtype == np.float32
        np.testing.assert_array_equal(got, want)


def test_sampling_kernels_take_strided_points_and_keep_their_shape():
    rng = np.random.default_rng(3)
    uv = rng.random((4000, 2), dtype=np.float32)
    maps = [rng.random((40, 30), dtype=np.float32)]
    table = corner_table(rng.random((40, 30, 3), dtype=np.float32))
    for u, v in ((uv[:, 0], uv[:, 1]), (uv[::2, 0].reshape(40, 50), uv[::2, 1].reshape(40, 50))):
        got, want = both(lambda u=u, v=v: [*Bilinear((40, 30), u, v).sample(*maps)])
        np.testing.assert_array_equal(got[0], want[0])
        assert got[0].shape == np.shape(u)
        got, want = both(lambda u=u, v=v: Bilinear((40, 30), u, v).from_table(table))
        np.testing.assert_array_equal(got, want)


def test_sampling_a_nan_point_fails_as_numpy_does():
    u = np.array([0.5, np.nan, 0.2], np.float32)
    v = np.array([0.5, 0.5, 0.2], np.float32)
    values = np.ones((8, 8), np.float32)
    errors = []
    for on in (True, False):
        with jit.forced(on):
            try:
                Bilinear((8, 8), u, v).sample(values)
            except Exception as e:  # whatever NumPy's path raises, the kernel's path raises too
                errors.append(type(e))
    assert len(errors) == 2 and errors[0] is errors[1]


@pytest.mark.parametrize("count", [0, 1, 777])
def test_image_placement_kernel_is_bit_identical(astronaut, count):
    rng = np.random.default_rng(count)
    u, v = points(rng, count)
    u, v = np.nan_to_num(u, posinf=1.3, neginf=-0.3), np.nan_to_num(v, posinf=1.3, neginf=-0.3)
    wide = ImageCanvas(rng.random((30, 70, 3), dtype=np.float32))
    for canvas in (astronaut, wide):
        got, want = both(lambda canvas=canvas: canvas.place(u, v, valid_only=True))
        assert got.keys() == want.keys()
        for name in want:
            assert got[name].shape == want[name].shape and got[name].dtype == want[name].dtype
            np.testing.assert_array_equal(got[name], want[name])
            assert_laid_out(name, got[name], want[name])


def _footprints(rng, k, scale):
    xy = rng.uniform(-0.6, 0.6, (k, 2))
    half = rng.uniform(0.0, 1.0, (k, 2)) ** 2 * scale + 1e-6
    round_ = rng.random(k) < 0.5
    angle = rng.uniform(-4, 4, k).astype(np.float32)
    return xy, half, round_, angle


@pytest.mark.parametrize("seed", range(8))
def test_footprint_kernel_marks_and_paints_the_same_cells(seed):
    rng = np.random.default_rng(200 + seed)
    k, resolution = int(rng.integers(1, 3000)), int(rng.integers(8, 400))
    scale = [0.0005, 0.002, 0.01, 0.05, 0.2, 2.0, 0.002, 0.01][seed]
    xy, half, round_, angle = _footprints(rng, k, scale)
    if seed == 6:  # float32 centres and halves, strided views
        xy, half = xy.astype(np.float32)[::2], half.astype(np.float32)[::2]
        round_, angle = round_[::2], angle[::2]
    if seed == 7:  # NaN and zero-sized footprints, all round
        xy[:2] = [[np.nan, 0], [0.1, 0.1]]
        half[2:4] = [[0, 0], [np.nan, 0.1]]
        angle[4] = np.nan
        round_[:] = True
    rect = ((-0.5, -0.3), (0.5, 0.4))
    colour = rng.random((len(xy), 3))  # float64: painted in float32
    for paint in (None, colour):
        got, want = both(
            lambda paint=paint: rasterise(xy, half, round_, angle, rect, resolution, colour=paint)
        )
        assert np.array_equal(got[0], want[0])
        assert want[0].any() or seed == 7
        if paint is None:
            assert got[1] is None and want[1] is None
        else:
            assert got[1].dtype == want[1].dtype == np.float32
            assert np.array_equal(got[1], want[1])


def test_footprint_kernel_leaves_far_centres_to_numpy():
    rng = np.random.default_rng(5)
    xy, half, round_, angle = _footprints(rng, 50, 0.05)
    xy[7] = [3e7, 0]  # far beyond the raster, and a box reaching back over it
    half[7] = [3e7, 0.1]
    rect = ((-0.5, -0.5), (0.5, 0.5))
    got, want = both(lambda: rasterise(xy, half, round_, angle, rect, 64)[0])
    assert np.array_equal(got, want)


def test_empty_and_single_footprints():
    rect = ((-0.5, -0.5), (0.5, 0.5))
    empty = (np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, bool), np.zeros(0, np.float32))
    got, want = both(lambda: rasterise(*empty, rect, 32)[0])
    assert np.array_equal(got, want) and not got.any()
    one = (np.zeros((1, 2)), np.full((1, 2), 0.2), np.ones(1, bool), np.ones(1, np.float32))
    got, want = both(lambda: rasterise(*one, rect, 32)[0])
    assert np.array_equal(got, want) and got.any()


GENOMES = {
    "dense": {
        "type": "image",
        "rotation": "*(x, y)",
        "size": "+(0.3, *(0.7, image))",
        "x": "+(x, *(0.01, sin(*(30, y))))",
        "y": "+(y, *(0.01, cos(*(30, x))))",
    },
    "sparse": {"type": "x", "rotation": "0", "size": "-(image, 0.5)", "x": "x", "y": "y"},
    "varied": {
        "type": "*(x, y)",
        "rotation": "sin(*(7, x))",
        "size": "*(4, *(x, x))",
        "x": "+(*(1.3, x), -0.15)",
        "y": "+(y, *(0.2, sin(*(9, x))))",
    },
}


@pytest.mark.parametrize("name", sorted(GENOMES))
def test_assemblies_are_bit_identical_with_and_without_kernels(astronaut, name):
    genome = Genome.from_texts(GENOMES[name])
    lib = ObjectLibrary.from_names(["cube", "sphere", "pyramid", "cone", "torus"])
    got, want = both(lambda: assemble(genome, astronaut, lib, 96))
    assert len(got) == len(want) > 0
    for array in ARRAYS:
        np.testing.assert_array_equal(getattr(got, array), getattr(want, array))
    assert got.coverage == want.coverage


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (6, 1), (5, 8), (300, 200)])
def test_grid_sampling_kernel_is_bit_identical(shape):
    from assemblage.sampling import bilinear_grid

    rng = np.random.default_rng(sum(shape))
    values = rng.random(shape, dtype=np.float32)
    for n in (1, 3, 64, 301):
        c = ((np.arange(n, dtype=np.float64) + 0.5) / n).astype(np.float32)
        got, want = both(lambda c=c: bilinear_grid(values, c, c))
        assert got.shape == want.shape == (n, n) and got.dtype == np.float32
        np.testing.assert_array_equal(got, want)
    u = np.concatenate([rng.random(40, dtype=np.float32) * 1.4 - 0.2, [0, 1]]).astype(np.float32)
    v = np.concatenate([rng.random(25, dtype=np.float32), [0, 1]]).astype(np.float32)
    got, want = both(lambda: bilinear_grid(values.astype(np.float64)[:, ::-1], u, v))
    np.testing.assert_array_equal(got, want)


def test_grid_sampling_at_a_nan_point_fails_as_numpy_does():
    from assemblage.sampling import bilinear_grid

    values = np.ones((300, 300), np.float32)
    u = np.linspace(0, 1, 300, dtype=np.float32)
    u[7] = np.nan
    errors = []
    for on in (True, False):
        with jit.forced(on):
            try:
                bilinear_grid(values, u, u)
            except Exception as e:
                errors.append(type(e))
    assert len(errors) == 2 and errors[0] is errors[1]


class _Maps:
    """A genome stand-in whose maps are given: `assemble` reads them as a genome's."""

    id = "given"

    def __init__(self, maps):
        self.maps = maps

    def evaluate(self, canvas, n, avg_window=5):
        return self.maps


def _given_maps(rng, n, *, layout="C"):
    """Maps with sizes ≤ 0 and NaN (dropped), types beyond [0, 1) that clamp to the last kind,
    points beyond the square; float64 or Fortran-ordered where asked."""
    grid = (np.arange(n, dtype=np.float32) + np.float32(0.5)) / np.float32(n)
    x, y = np.meshgrid(grid, grid)
    maps = {
        "x": x + rng.normal(0, 0.2, x.shape).astype(np.float32),
        "y": y + rng.normal(0, 0.2, y.shape).astype(np.float32),
        "size": rng.uniform(-0.5, 1.5, (n, n)).astype(np.float32),
        "type": rng.uniform(0, 1.3, (n, n)).astype(np.float32),
        "rotation": rng.uniform(-3, 3, (n, n)).astype(np.float32),
    }
    maps["size"].reshape(-1)[: min(3, n * n)] = [np.nan, 0.0, -0.0][: n * n]
    if layout == "F":
        maps = {name: np.asfortranarray(m) for name, m in maps.items()}
    elif layout == "f8":
        maps = {name: m.astype(np.float64) for name, m in maps.items()}
    return maps


@pytest.mark.parametrize("layout", ["C", "F", "f8"])
@pytest.mark.parametrize("n", [1, 2, 3, 33])
def test_sampled_objects_kernel_is_bit_identical(astronaut, layout, n):
    rng = np.random.default_rng(n)
    genome = _Maps(_given_maps(rng, n, layout=layout))
    canvas_coloured = ObjectLibrary.from_names(["cube", "sphere", "torus"])
    fixed = ObjectLibrary(
        (primitive("cube"), primitive("sphere", colour=(0.2, 0.4, 0.6)), primitive("torus"))
    )
    for library in (canvas_coloured, fixed):
        got, want = both(lambda library=library: assemble(genome, astronaut, library, n))
        assert len(got) == len(want)
        for array in ARRAYS:
            assert getattr(got, array).dtype == getattr(want, array).dtype
            np.testing.assert_array_equal(getattr(got, array), getattr(want, array))
            assert_laid_out(array, getattr(got, array), getattr(want, array))
        assert got.coverage == want.coverage


@pytest.mark.parametrize("bad", ["nan point", "nan type", "negative type"])
def test_sampled_objects_kernel_leaves_bad_maps_to_numpy(astronaut, bad):
    rng = np.random.default_rng(9)
    maps = _given_maps(rng, 16)
    maps["size"][4, 4] = 1.0
    if bad == "nan point":
        maps["x"][4, 4] = np.nan
    elif bad == "nan type":
        maps["type"][:] = np.nan
    else:
        maps["type"][:] = -5.0
    outcomes = []
    for on in (True, False):
        with jit.forced(on):
            try:
                a = assemble(_Maps(maps), astronaut, None, 16)
            except Exception as e:  # whatever NumPy's path raises, the kernel's path raises too
                outcomes.append(type(e))
            else:
                outcomes.append([getattr(a, name).tobytes() for name in ARRAYS])
    assert outcomes[0] == outcomes[1]


def test_image_placement_takes_strided_columns(astronaut):
    rng = np.random.default_rng(4)
    uv = rng.random((3000, 2), dtype=np.float32)
    got, want = both(lambda: astronaut.place(uv[:, 0], uv[:, 1], valid_only=True))
    for name in want:
        np.testing.assert_array_equal(got[name], want[name])
        assert_laid_out(name, got[name], want[name])


class _NotAnImage:
    """An image canvas seen through another class: `assemble` places its objects through
    `place`, as on any canvas (the kernel `_sample_objects`, not the image's one loop)."""

    def __init__(self, canvas):
        self._canvas = canvas

    def __getattr__(self, name):
        return getattr(self._canvas, name)


@pytest.mark.parametrize("n", [1, 2, 33])
def test_sampled_objects_kernel_on_other_canvases_is_bit_identical(astronaut, n):
    import importlib

    assemble_module = importlib.import_module("assemblage.assemble")
    rng = np.random.default_rng(40 + n)
    genome = _Maps(_given_maps(rng, n))
    canvas = _NotAnImage(astronaut)
    calls = []
    kernel = assemble_module._sample_objects

    def counted(*args):
        calls.append(True)
        return kernel(*args)

    lib = ObjectLibrary((primitive("cube"), primitive("sphere", colour=(0.2, 0.4, 0.6))))
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(assemble_module, "_sample_objects", counted)
        got, want = both(lambda: assemble(genome, canvas, lib, n))
    assert calls  # the kernel ran, for the canvas that is not an ImageCanvas
    on_image = assemble(genome, astronaut, lib, n)
    for array in ARRAYS:
        np.testing.assert_array_equal(getattr(got, array), getattr(want, array))
        np.testing.assert_array_equal(getattr(got, array), getattr(on_image, array))


@pytest.mark.parametrize("shape", [(1, 1), (1, 7), (6, 1), (5, 8)])
def test_objects_on_an_image_are_bit_identical(shape):
    """The image's one loop (maps → placed, coloured objects) on small and one-pixel images,
    with pixels of NaN colour (their objects take the palette's), a library with and without
    colours, as NumPy's path places them."""
    rng = np.random.default_rng(sum(shape))
    rgb = rng.random((*shape, 3), dtype=np.float32)
    rgb.reshape(-1, 3)[::3] = np.nan
    canvas = ImageCanvas(rgb, rng.random(shape, dtype=np.float32))
    genome = _Maps(_given_maps(rng, 24))
    libraries = (
        ObjectLibrary.from_names(["cube", "sphere", "torus"]),
        ObjectLibrary((primitive("cube", colour=(1.0, 0.5, 0.0)), primitive("cylinder"))),
    )
    for library in libraries:
        got, want = both(lambda library=library: assemble(genome, canvas, library, 24))
        assert len(got) == len(want) > 0
        for array in ARRAYS:
            assert getattr(got, array).dtype == getattr(want, array).dtype
            np.testing.assert_array_equal(getattr(got, array), getattr(want, array))
            assert_laid_out(array, getattr(got, array), getattr(want, array))
        assert got.coverage == want.coverage
        assert not np.isnan(got.colour).any()  # NaN pixels: the palette's colour


def test_objects_on_an_image_keep_every_point_in_order(astronaut):
    """A grid whose every point is kept gives arrays of every point, in grid order, with the
    image's `kernel_plane` placing them as `place` does."""
    n = 40
    grid = (np.arange(n, dtype=np.float32) + np.float32(0.5)) / np.float32(n)
    x, y = np.meshgrid(grid, grid)
    ones = np.ones((n, n), np.float32)
    maps = {"x": x, "y": y, "size": ones, "type": ones * 0.5, "rotation": ones * 0.25}
    with jit.forced(True):
        a = assemble(_Maps(maps), astronaut, None, n)
        placed = astronaut.place(x.reshape(-1), y.reshape(-1))
    assert len(a) == n * n
    np.testing.assert_array_equal(a.uv, np.stack([x.reshape(-1), y.reshape(-1)], axis=1))
    np.testing.assert_array_equal(a.position, placed["position"])
    np.testing.assert_array_equal(a.colour, placed["colour"])
    assert (a.kind == 1).all()


@pytest.mark.parametrize("threads", [2, 3])
@pytest.mark.parametrize("name", sorted(GENOMES))
def test_assemblies_split_over_threads_are_those_of_one(astronaut, name, threads, monkeypatch):
    """The image's one loop, `_sample_objects` (another canvas) and the coverage raster, cut into
    parts that run at once: each part's kept rows close up in order and the marks are a union,
    so every array and the coverage are those of one thread."""
    monkeypatch.setattr(jit, "SPLIT_MIN", 300)
    genome = Genome.from_texts(GENOMES[name])
    lib = ObjectLibrary((primitive("cube"), primitive("sphere", colour=(0.2, 0.4, 0.6))))
    for canvas in (astronaut, _NotAnImage(astronaut)):
        with jit.forced(True):
            with jit.threads_forced(1):
                want = assemble(genome, canvas, lib, 61)
            with jit.threads_forced(threads):
                assert len(jit.parts(61 * 61)) == threads * jit.PARTS_PER_THREAD
                got = assemble(genome, canvas, lib, 61)
        assert len(got) == len(want) > 0
        for array in ARRAYS:
            np.testing.assert_array_equal(getattr(got, array), getattr(want, array))
            assert_laid_out(array, getattr(got, array), getattr(want, array))
        assert got.coverage == want.coverage


@pytest.mark.parametrize("bad", [None, "nan point", "nan type"])
def test_a_part_that_leaves_its_points_to_numpy_leaves_them_all(astronaut, bad, monkeypatch):
    """Dropped points in every part, and a bad point only in the last part: the whole pass
    goes to NumPy's path, as one thread's does."""
    monkeypatch.setattr(jit, "SPLIT_MIN", 100)
    rng = np.random.default_rng(12)
    maps = _given_maps(rng, 30)
    if bad == "nan point":
        maps["x"][-1, -1], maps["size"][-1, -1] = np.nan, 1.0
    elif bad == "nan type":
        maps["type"][-1, -1], maps["size"][-1, -1] = np.nan, 1.0
    outcomes = []
    for canvas in (astronaut, _NotAnImage(astronaut)):
        for threads in (1, 3):
            with jit.forced(True), jit.threads_forced(threads):
                try:
                    a = assemble(_Maps(maps), canvas, None, 30)
                except Exception as e:  # noqa: BLE001 - compared below
                    outcomes.append(type(e))
                else:
                    outcomes.append([getattr(a, name).tobytes() for name in ARRAYS])
    with jit.forced(False):
        try:
            a = assemble(_Maps(maps), astronaut, None, 30)
        except Exception as e:  # noqa: BLE001
            outcomes.append(type(e))
        else:
            outcomes.append([getattr(a, name).tobytes() for name in ARRAYS])
    assert all(o == outcomes[-1] for o in outcomes)


@pytest.mark.parametrize("threads", [1, 3])
@pytest.mark.parametrize("case", ["random", "nan", "one", "strided"])
def test_bounds_kernel_is_bit_identical(astronaut, case, threads, monkeypatch):
    """`Assemblage.bounds` in one loop (in parts at once): NumPy's float32 box, NaN where a
    position or scale is NaN (on that axis' side only), for strided positions too."""
    monkeypatch.setattr(jit, "SPLIT_MIN", 100)
    rng = np.random.default_rng(len(case))
    a = assemble(Genome.from_texts(GENOMES["varied"]), astronaut, None, 40)
    k = 1 if case == "one" else len(a)
    position = rng.normal(0, 3, (k, 3)).astype(np.float32)
    scale = rng.random(k, dtype=np.float32)
    if case == "nan":
        position[k // 2, 1] = np.nan
        scale[-1] = np.nan
    if case == "strided":
        position = rng.normal(0, 3, (k, 6)).astype(np.float32)[:, ::2]
    fields = {name: getattr(a, name)[:k] for name in ARRAYS}
    fields.update(position=position, scale=scale)
    b = Assemblage(**fields, library=a.library, meta=dict(a.meta), canvas=a.canvas)
    with jit.threads_forced(threads):
        got, want = both(b.bounds)
    for g, w in zip(got, want, strict=True):
        assert g.dtype == w.dtype
        np.testing.assert_array_equal(g, w)
    if case == "nan":
        assert np.isnan(got[0]).all() and np.isnan(got[1]).all()
