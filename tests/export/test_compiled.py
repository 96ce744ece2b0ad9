"""The compiled (numba) paths of the exports give bit for bit what the NumPy paths give."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assemblage import jit
from assemblage.assemble import Assemblage
from assemblage.export import common
from assemblage.export.gltf import gltf_document
from assemblage.export.palette import palette
from tests.export.conftest import general_assemblage

pytestmark = pytest.mark.skipif(not jit.available(), reason="numba is not installed")


def both(fn, *args, **kwargs):
    """fn's result with the kernels (at every size) and without them."""
    with jit.forced(True):
        compiled = fn(*args, **kwargs)
    with jit.forced(False):
        plain = fn(*args, **kwargs)
    return compiled, plain


def same_palette(colours, size):
    (p, index), (q, plain_index) = both(palette, colours, size)
    assert p.dtype == q.dtype == np.float32 and index.dtype == plain_index.dtype == np.int32
    assert p.tobytes() == q.tobytes() and p.shape == q.shape
    np.testing.assert_array_equal(index, plain_index)
    return p, index


def colour_sets():
    rng = np.random.default_rng(7)
    varied = rng.uniform(0, 1, (30000, 3)).astype(np.float32)
    few = rng.uniform(0, 1, (5, 3)).astype(np.float32)[rng.integers(0, 5, 3000)]
    borders = rng.choice(
        np.float32([-np.inf, -0.5, -0.0, 0.0, 1e-7, 0.04, 0.5, 1.0, 1.5, np.inf]), (2000, 3)
    )
    return {
        "varied": varied,
        "squared": varied**2,  # dark colours crowd the linear part of CIELAB
        "few": few,
        "one": varied[:1],
        "two": varied[:2],
        "borders": borders.astype(np.float32),
        "grey": np.repeat(np.linspace(0, 1, 700, dtype=np.float32)[:, None], 3, axis=1),
        "black": np.zeros((100, 3), np.float32),
        "view": varied[::3],  # a non-contiguous view
    }


@pytest.mark.parametrize("name", list(colour_sets()))
@pytest.mark.parametrize("size", [1, 4, 256])
def test_palette_is_the_same_compiled(name, size):
    same_palette(colour_sets()[name], size)


def test_palette_columns_of_a_wider_array_are_the_same_compiled():
    rgba = np.random.default_rng(2).uniform(0, 1, (4000, 4)).astype(np.float32)
    same_palette(rgba[:, :3], 16)


def test_palette_with_nan_fails_as_numpy_does():
    colours = np.random.default_rng(3).uniform(0, 1, (1000, 3)).astype(np.float32)
    colours[17, 1] = np.nan
    errors = []
    for on in (True, False):
        with jit.forced(on), pytest.raises(ValueError) as e:
            palette(colours, 8)
        errors.append(str(e.value))
    assert errors[0] == errors[1]


def test_flat_check_is_the_same_compiled():
    rng = np.random.default_rng(4)
    up = np.tile(np.float32([0, 0, 1]), (500, 1))
    assert both(common._near, up, (0, 0, 1)) == (True, True)
    tilted = up.copy()
    tilted[321, 0] = np.float32(2e-6)
    assert both(common._near, tilted, (0, 0, 1)) == (False, False)
    tilted[321, 0] = np.float32(5e-7)
    assert both(common._near, tilted, (0, 0, 1)) == (True, True)
    noisy = rng.normal(size=(300, 3)).astype(np.float32)
    assert both(common._near, noisy, (0, 0, 1)) == (False, False)
    assert both(common._near, up[:1], (0, 0, 1)) == (True, True)
    wide = np.concatenate([rng.normal(size=(500, 3)).astype(np.float32), up], axis=1)
    # non-contiguous views of its columns
    assert both(common._near, wide[:, :3], (0, 0, 1)) == (False, False)
    assert both(common._near, wide[:, 3:], (0, 0, 1)) == (True, True)
    assert both(common._near, wide[::7, 3:], (0, 0, 1)) == (True, True)


def test_quaternions_of_flat_objects_are_the_same_compiled():
    a = flat_assemblage(3000, rng=9)
    compiled, plain = both(common.instance_quaternions, a)
    assert compiled.tobytes() == plain.tobytes()


def flat_assemblage(k: int, *, colour=None, rng=0) -> Assemblage:
    """k objects lying flat on the image plane, turned by random angles (both signs of cos)."""
    rng = np.random.default_rng(rng)
    return Assemblage(
        kind=rng.integers(0, 3, k),
        position=rng.uniform(-1, 1, (k, 3)) * [1, 1, 0],
        normal=np.tile([0, 0, 1.0], (k, 1)),
        tangent=np.tile([1.0, 0, 0], (k, 1)),
        angle=rng.uniform(-7, 7, k),
        scale=rng.uniform(0.01, 0.1, k),
        colour=rng.uniform(0, 1, (k, 3)) if colour is None else colour,
        uv=rng.uniform(0, 1, (k, 2)),
    )


def same_document(a, palette_size):
    (doc, chunks), (plain_doc, plain_chunks) = both(gltf_document, a, palette=palette_size)
    assert json.dumps(doc) == json.dumps(plain_doc)
    assert b"".join(chunks) == b"".join(plain_chunks)
    assert len(chunks) == 1  # the compiled path writes one buffer
    return doc


@pytest.mark.parametrize("palette_size", [None, 1, 8, 256])
def test_gltf_of_flat_objects_is_the_same_compiled(palette_size):
    doc = same_document(flat_assemblage(5000), palette_size)
    assert doc["asset"]["extras"]["objects"] == 5000


@pytest.mark.parametrize("palette_size", [None, 3, 256])
def test_gltf_of_general_frames_and_library_meshes_is_the_same_compiled(spot_library, palette_size):
    same_document(general_assemblage(spot_library, 3000, rng=5), palette_size)


def test_gltf_with_black_channels_in_the_palette_is_the_same_compiled():
    rng = np.random.default_rng(6)
    colours = np.float32([[0, 0, 0], [1, 0, 0.5], [0, 1, 0], [0.3, 0.3, 0.3]])
    a = flat_assemblage(2000, colour=colours[rng.integers(0, 4, 2000)])
    same_document(a, 256)


def test_gltf_of_one_object_is_the_same_compiled():
    same_document(flat_assemblage(1), 256)


def test_gltf_of_no_objects_is_the_same_compiled():
    (doc, chunks), (plain_doc, plain_chunks) = both(gltf_document, flat_assemblage(0), palette=256)
    assert doc == plain_doc and b"".join(chunks) == b"".join(plain_chunks) == b""


@pytest.mark.parametrize("hint", ["none", "nearest", "random", "first"])
@pytest.mark.parametrize("case", ["varied", "lattice", "duplicates", "one", "two", "far", "close"])
def test_nearest_means_by_the_search_are_the_trees(case, hint):
    """The compiled search finds the k-d tree's nearest centre for every point, also where
    centres tie exactly (a lattice, repeated centres: the tree decides those), whatever centre
    it starts from (the right one, a random one, the same for all, or none given)."""
    from assemblage.export.palette import _nearest_compiled, _nearest_tree

    rng = np.random.default_rng(11)
    points = rng.uniform(-60, 90, (4000, 3))
    lattice = rng.integers(0, 12, (4000, 3)).astype(np.float64)
    centres = {
        "varied": rng.uniform(-60, 90, (256, 3)),
        "lattice": lattice[:100],
        "duplicates": np.repeat(points[:40], 2, axis=0),
        "one": points[:1],
        "two": points[:2],
        "far": rng.uniform(1e3, 2e3, (30, 3)),
        # centres a few ulps apart, points on and between them
        "close": np.float64([[1, 2, 3]]) + np.arange(20)[:, None] * np.float64([1e-14, 0, 3e-15]),
    }[case]
    if case == "lattice":
        points = lattice
    if case == "close":
        points = np.concatenate([centres, (centres[:-1] + centres[1:]) / 2, points[:50]])
    expected = _nearest_tree(centres, points)
    start = {
        "none": None,
        "nearest": expected,
        "random": rng.integers(0, len(centres), len(points)),
        "first": np.zeros(len(points), np.intp),
    }[hint]
    np.testing.assert_array_equal(_nearest_compiled(centres, points, start), expected)


@pytest.mark.parametrize("case", ["varied", "ties", "flat", "tiny"])
def test_median_cut_splits_are_the_same_compiled(case):
    """Each split compiled (widest axis, stable sort, weighted median) gives NumPy's boxes, also
    where points share coordinates (the stable order decides) or lie on a plane."""
    from assemblage.export.palette import _median_cut

    rng = np.random.default_rng(13)
    points = {
        "varied": rng.normal(size=(3000, 3)) * [40, 20, 20],
        "ties": rng.integers(0, 6, (3000, 3)).astype(np.float64),
        "flat": np.column_stack([rng.normal(size=(800, 2)), np.zeros(800)]),
        "tiny": rng.normal(size=(3, 3)),
    }[case]
    weights = rng.integers(1, 20, len(points)).astype(np.float64)
    for size in (1, 2, 64, 256):
        np.testing.assert_array_equal(
            _median_cut(points, weights, size, compiled=True), _median_cut(points, weights, size)
        )


def test_neighbour_tables_never_reach_beyond_the_distances():
    """Each centre's neighbours in order of distance, the distances rounded down (never above the
    true ones: the search stops on them), itself among the coincident first."""
    from assemblage.export.palette import _neighbours

    rng = np.random.default_rng(12)
    centres = rng.uniform(-60, 90, (300, 3))
    centres[7] = centres[3]  # coincident centres
    neighbours, reach = _neighbours(centres)
    exact = np.linalg.norm(centres[neighbours] - centres[:, None, :], axis=2)
    assert (np.diff(reach, axis=1) >= 0).all() and (reach <= exact).all()
    np.testing.assert_allclose(reach, exact, rtol=1e-12)
    for c in range(len(centres)):
        assert sorted(neighbours[c]) == list(range(len(centres)))
        assert c in neighbours[c, : 1 + (c in (3, 7))]


def test_nearest_of_many_centres_is_the_trees():
    """Beyond the neighbour tables' size the tree itself answers."""
    from assemblage.export.palette import _NEIGHBOURS_MAX, _nearest_compiled, _nearest_tree

    rng = np.random.default_rng(14)
    centres = rng.uniform(0, 1, (_NEIGHBOURS_MAX + 1, 3))
    points = rng.uniform(0, 1, (500, 3))
    np.testing.assert_array_equal(
        _nearest_compiled(centres, points), _nearest_tree(centres, points)
    )


@pytest.mark.parametrize("chunk", [1, 7, 1000])
def test_gltf_filled_a_chunk_at_a_time_is_the_same(monkeypatch, spot_library, chunk):
    """The compiled fill in chunks (their half-turns computed per chunk) gives the NumPy bytes,
    for flat objects and general frames, whatever the chunk size."""
    from assemblage.export import gltf

    monkeypatch.setattr(gltf, "FILL_CHUNK", chunk)
    same_document(flat_assemblage(2500, rng=3), 256)
    same_document(general_assemblage(spot_library, 1500, rng=4), 8)


def test_half_turns_of_runs_are_the_wholes():
    """cos and sin of half angles are per element: runs of any length and alignment give the
    whole array's values (the chunked fill relies on it)."""
    rng = np.random.default_rng(15)
    angle = np.concatenate(
        [rng.uniform(-7, 7, 5000), rng.uniform(-1e5, 1e5, 500), [0, -0.0, np.pi, 1e30]]
    ).astype(np.float32)
    cos, sin = common.half_turns(angle)
    for start, stop in [(0, 1), (3, 4000), (17, 5501), (5000, len(angle))]:
        out = np.empty(stop - start, np.float32), np.empty(stop - start, np.float32)
        c, s = common.half_turns(angle[start:stop], out)
        assert c.tobytes() == cos[start:stop].tobytes() and s.tobytes() == sin[start:stop].tobytes()


@pytest.mark.parametrize("chunk", [1, 7, 1000])
def test_palette_in_chunks_is_the_same_compiled(monkeypatch, chunk):
    """CIELAB computed a chunk of colours at a time (the last one partial) gives the palette
    and labels of the NumPy path, NaN found in any chunk included."""
    from assemblage.export import palette as module

    monkeypatch.setattr(module, "LAB_CHUNK", chunk)
    for name in ("varied", "squared", "borders", "one", "view"):
        same_palette(colour_sets()[name][:4001], 16)
    colours = colour_sets()["varied"][:3000].copy()
    colours[2999, 2] = np.nan
    with jit.forced(True), pytest.raises(ValueError):
        palette(colours, 8)


def test_palette_reads_no_buffer_past_a_short_chunk(monkeypatch):
    """A fresh buffer holds whatever its memory held, perhaps a signalling NaN, which raises
    in any ufunc under np.errstate(invalid="raise"): the CIELAB chunks compute only their own
    colours, so a short last chunk raises nothing and the palette is NumPy's."""
    from assemblage.export import palette as module

    empty = np.empty
    signalling = {
        np.dtype(np.float32): np.uint32(0x7FA00000),
        np.dtype(np.float64): np.uint64(0x7FF4 << 48),
    }

    def poisoned(shape, dtype=float, *args, **kwargs):
        out = empty(shape, dtype, *args, **kwargs)
        if out.dtype in signalling:
            out.view(signalling[out.dtype].dtype).fill(signalling[out.dtype])
        return out

    colours = colour_sets()["varied"][: module.LAB_CHUNK // 2 + 7]  # one chunk, short
    with jit.forced(False):
        expected = palette(colours, 16)
    monkeypatch.setattr(module.np, "empty", poisoned)
    with jit.forced(True), np.errstate(all="raise"):
        p, index = palette(colours, 16)
    assert p.tobytes() == expected[0].tobytes()
    np.testing.assert_array_equal(index, expected[1])


def test_nearest_refuses_hints_outside_the_centres():
    from assemblage.export.palette import _nearest_compiled

    centres, points = np.eye(3), np.zeros((4, 3))
    for hint in ([0, 1, 2, 3], [0, -1, 0, 0], [0, 1]):
        with pytest.raises(ValueError, match="hints"):
            _nearest_compiled(centres, points, np.array(hint))


def test_palette_of_every_gamut_cell_is_the_same_compiled():
    """Colours spread over the whole RGB cube (its corners and edges: the gamut's extreme cells)
    and crowded in one cell: the cells numbered as first used, put in key order, are NumPy's."""
    grid = np.linspace(0, 1, 33, dtype=np.float32)
    cube = np.stack(np.meshgrid(grid, grid, grid, indexing="ij"), axis=-1).reshape(-1, 3)
    rng = np.random.default_rng(11)
    same_palette(cube[rng.permutation(len(cube))], 256)
    same_palette(cube[::-1].copy(), 64)
    crowded = np.float32(0.5) + rng.uniform(0, 1e-4, (5000, 3)).astype(np.float32)
    same_palette(crowded, 8)


def test_palette_beyond_the_cells_range_falls_back_to_numpy(monkeypatch):
    """A cell outside the range the compiled path numbers (none for clipped colours: here the
    range is narrowed) sends the colours to the NumPy path, the same palette."""
    from assemblage.export import palette as module

    monkeypatch.setattr(module, "_CELL_LOW", np.array([10, -89, -110], np.int64))
    calls = []
    numpy_path = module._palette_numpy
    monkeypatch.setattr(module, "_palette_numpy", lambda *a: calls.append(1) or numpy_path(*a))
    same_palette(colour_sets()["varied"], 16)
    assert calls  # the compiled call went to the NumPy path


@pytest.mark.parametrize(
    "shape", [(0, 3), (1, 3), (3,), (2001, 3), (common.COLOUR_CHUNK // 3 + 5, 3)]
)
def test_linear_colours_are_srgb_to_linear(shape):
    from assemblage.render.shading import srgb_to_linear

    rng = np.random.default_rng(12)
    knee = np.float32(0.04045)
    edges = np.float32(
        [-0.0, 0.0, np.nan, -np.nan, -1, 2, np.inf, -np.inf, 5e-45, 1.0, 0.04045, 1e-3]
        + [np.nextafter(knee, 0), knee, np.nextafter(knee, 1), np.nextafter(1, 0)]
    )
    values = rng.uniform(-0.2, 1.2, shape).astype(np.float32)
    values.reshape(-1)[: len(edges)] = edges[: values.size]
    for rgb in (values, np.repeat(values, 2, axis=-1)[..., ::2]):  # contiguous and a view
        (compiled, plain), expected = both(common.linear_colours, rgb), srgb_to_linear(rgb)
        assert compiled.dtype == plain.dtype == np.float32 and compiled.shape == rgb.shape
        assert compiled.tobytes() == plain.tobytes() == expected.tobytes()


def test_broadcast_rows_are_checked_once():
    """An image assemblage's normals and tangents are one row broadcast to every object: the
    checks read that row; a non-finite one is still refused, with the count of objects."""
    row = np.broadcast_to(np.float32([0, 0, 1]), (100_000, 3))
    assert common.distinct(row).shape == (1, 3)
    assert common.distinct(np.zeros((4, 3), np.float32)).shape == (4, 3)
    assert both(common._near, row, (0, 0, 1)) == (True, True)
    assert both(common._near, row, (1, 0, 0)) == (False, False)
    a = flat_assemblage(10)
    a.normal = np.broadcast_to(np.float32([0, np.nan, 1]), (10, 3))
    with pytest.raises(common.ExportError, match="10 of 10 objects have a non-finite normal"):
        common.check_assemblage(a)


# -- passes split over threads (`jit.split`): the same bytes for every thread count -------------
THREAD_COUNTS = (1, 2, 3)


def for_each_thread_count(fn, *args, **kwargs) -> list:
    """fn's result with the kernels on, its passes split over 1, 2 and 3 threads."""
    results = []
    for count in THREAD_COUNTS:
        with jit.forced(True), jit.threads_forced(count):
            results.append(fn(*args, **kwargs))
    return results


@pytest.mark.parametrize("chunk", [5, 1 << 14])
def test_gltf_filled_in_threads_is_the_same(monkeypatch, spot_library, chunk):
    """The count and fill split over threads (parts of 97 instances and more, cut inside and
    across chunks, nodes whose instances span parts) give the NumPy bytes for any thread count."""
    from assemblage.export import gltf

    monkeypatch.setattr(gltf, "FILL_SPLIT_MIN", 97)
    monkeypatch.setattr(gltf, "FILL_CHUNK", chunk)
    for a, size in (
        (flat_assemblage(2500, rng=21), 256),
        (general_assemblage(spot_library, 700, rng=22), 8),
        (flat_assemblage(300, rng=23), None),
    ):
        with jit.forced(False):
            plain_doc, plain_chunks = gltf_document(a, palette=size)
        for doc, chunks in for_each_thread_count(gltf_document, a, palette=size):
            assert json.dumps(doc) == json.dumps(plain_doc)
            assert b"".join(chunks) == b"".join(plain_chunks)


def test_linear_colours_in_threads_are_srgb_to_linear(monkeypatch):
    from assemblage.render.shading import srgb_to_linear

    monkeypatch.setattr(common, "COLOUR_CHUNK", 1000)
    monkeypatch.setattr(common, "COLOUR_SPLIT_MIN", 2500)
    rgb = np.random.default_rng(24).uniform(-0.2, 1.2, (7001, 3)).astype(np.float32)
    rgb[4321] = np.nan
    for view in (rgb, rgb[::2]):
        expected = srgb_to_linear(view).tobytes()
        for result in for_each_thread_count(common.linear_colours, view):
            assert result.tobytes() == expected


@pytest.mark.parametrize("name", ["varied", "squared", "borders", "view", "one"])
def test_palette_in_threads_is_the_same_compiled(monkeypatch, name):
    """CIELAB and cells split over threads (and the k-means searches) give the NumPy path's
    palette and labels, a NaN or a cell beyond the range in any part included."""
    from assemblage.export import palette as module

    monkeypatch.setattr(module, "LAB_SPLIT_MIN", 1000)
    monkeypatch.setattr(module, "LAB_CHUNK", 300)
    monkeypatch.setattr(module, "NEAREST_SPLIT_MIN", 50)
    colours = colour_sets()[name]
    with jit.forced(False):
        expected = palette(colours, 16)
    for p, index in for_each_thread_count(palette, colours, 16):
        assert p.tobytes() == expected[0].tobytes()
        np.testing.assert_array_equal(index, expected[1])
    broken = colour_sets()["varied"][:5000].copy()
    broken[4999, 0] = np.nan
    for count in THREAD_COUNTS:
        with jit.forced(True), jit.threads_forced(count), pytest.raises(ValueError):
            palette(broken, 8)


def test_nearest_in_threads_is_the_trees(monkeypatch):
    """The search split over threads finds the tree's nearest centres, the unsure points of
    every part decided by the tree (a lattice of ties)."""
    from assemblage.export import palette as module

    monkeypatch.setattr(module, "NEAREST_SPLIT_MIN", 40)
    grid = np.arange(4.0)
    centres = np.stack(np.meshgrid(grid, grid, grid, indexing="ij"), axis=-1).reshape(-1, 3)
    points = np.concatenate([centres + 0.5, np.random.default_rng(25).uniform(0, 3, (300, 3))])
    expected = module._nearest_tree(centres, points)
    for label in for_each_thread_count(module._nearest_compiled, centres, points):
        np.testing.assert_array_equal(label, expected)


def test_checks_in_threads_find_every_non_finite_value(monkeypatch):
    """The checks' sums in parts: a NaN in any part, or in a broadcast row, is still refused,
    with the count of objects."""
    monkeypatch.setattr(common, "CHECK_SPLIT_MIN", 30)
    for count in THREAD_COUNTS:
        with jit.threads_forced(count):
            common.check_assemblage(flat_assemblage(100))
            for at in (0, 49, 99):
                a = flat_assemblage(100)
                a.scale[at] = np.inf
                with pytest.raises(
                    common.ExportError, match="1 of 100 objects have a non-finite scale"
                ):
                    common.check_assemblage(a)
            a = flat_assemblage(100)
            a.tangent = np.broadcast_to(np.float32([np.nan, 0, 0]), (100, 3))
            with pytest.raises(
                common.ExportError, match="100 of 100 objects have a non-finite tangent"
            ):
                common.check_assemblage(a)
