"""The compiled loops of a mesh canvas give bit for bit what its NumPy paths give: the layout
locator, the surface table's lookup, the ray-table lookup and `place` (position, layout point,
normal, tangent, colour), on random points and on the edge cases (empty, one point, NaN and
infinite points, the borders of the square, −0.0, non-contiguous views), in every mode."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from assemblage import Genome, MeshCanvas, ObjectLibrary, assemble, jit
from tests.paths import MESHES

pytestmark = pytest.mark.skipif(not jit.available(), reason="numba is not installed")

MODES = ("uv", "surface", "cylindrical", "spherical")


def _same(a, b):
    """Equal values, bit for bit (NaN where NaN, the sign of zeros too)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes()


def _both(call):
    """call() with the kernels and without: (kernels' result, NumPy's result); an exception
    is a result too (its type)."""
    out = []
    for on in (True, False):
        with jit.forced(on), np.errstate(all="ignore"):
            try:
                out.append(call())
            except Exception as e:  # the same error either way
                out.append(type(e))
    return out


def _edges(rng, k=5000, dtype=np.float64):
    """Random canvas points and the borders of the square, −0.0, just inside and outside,
    beyond it and infinite (no NaN)."""
    u, v = rng.random(k).astype(dtype), rng.random(k).astype(dtype)
    edge = np.array(
        [0.0, -0.0, 1.0, np.nextafter(1.0, 0.0), np.nextafter(0.0, 1.0), 0.5, -0.25, 1.5]
        + [1e-300, -np.inf, np.inf],
        dtype=dtype,
    )
    eu, ev = np.meshgrid(edge, edge)
    return np.r_[u, eu.ravel()], np.r_[v, ev.ravel()]


def _check_lookup(c, u, v):
    got, want = _both(lambda: c.lookup(u, v))
    if isinstance(want, type):
        assert got is want
        return
    _same(got[0], want[0])
    _same(got[1], want[1])


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(
    "name", ["plane_holes.obj", "hand_closed.obj", "spot_triangulated.obj", "cube_no_bottom.obj"]
)
def test_the_compiled_lookup_lands_where_numpy_lands(name, mode):
    c = MeshCanvas.open(MESHES / name, placement=mode)
    for dtype in (np.float64, np.float32):  # (the surface kernel reads float32 as it comes)
        u, v = _edges(np.random.default_rng(1), dtype=dtype)
        _check_lookup(c, u, v)
        _check_lookup(c, u[::3], v[::3])  # non-contiguous views
        _check_lookup(c, u[:1], v[:1])  # one point
        _check_lookup(c, u[:0], v[:0])  # none
        nan = np.array([np.nan, 0.5], dtype=dtype)
        _check_lookup(c, np.r_[u, nan], np.r_[v, nan[::-1]])
    grid = np.arange(12).reshape(3, 4) / 11  # two-dimensional and integer-valued queries
    _check_lookup(c, grid, grid.T.reshape(3, 4))
    _check_lookup(c, np.arange(2), np.zeros(2, np.int64))


def test_the_compiled_locator_takes_the_same_triangle_where_they_overlap_or_touch():
    from assemblage.canvas.locate import TriangleLocator
    from tests.canvas.test_fast_paths import _hard_points

    rng = np.random.default_rng(3)
    base = np.array([[[0, 0], [1, 0], [0, 1]], [[1, 0], [1, 1], [0, 1]]], dtype=np.float64)
    tri = np.concatenate([(base + [i, j]) / 12 for i in range(12) for j in range(12)])
    sliver = np.array([[[0.2, 0.2], [0.8, 0.2 + 1e-9], [0.5, 0.2 + 5e-10]]])
    layout = np.concatenate([tri, tri[rng.choice(len(tri), 40, replace=False)] + 0.013, sliver])
    locator = TriangleLocator(layout)
    points = _hard_points(layout, rng)
    got, want = _both(lambda: locator.locate(points))
    _same(got[0], want[0])
    _same(got[1], want[1])
    assert (want[0] >= 0).any() and (want[0] < 0).any()


def _check_place(c, u, v):
    def placed(only):
        rows = c.place(u, v, valid_only=only)
        kept = c._placed
        if kept is None:
            return rows, None, None
        return rows, kept, c.landed(np.stack([kept[0], kept[1]], axis=1))

    for only in (False, True):
        got, want = _both(lambda only=only: placed(only))
        if isinstance(want, type):  # infinite angles: the same error either way
            assert got is want
            continue
        (got, got_placed, got_landed), (want, want_placed, want_landed) = got, want
        assert set(got) == set(want)
        for name in want:
            _same(got[name], want[name])
        if want_placed is not None:
            for mine, theirs in zip(got_placed, want_placed, strict=True):
                if mine is not None:  # (a compiled "surface" placement keeps no barycentrics)
                    _same(mine, theirs)
            # what `landed` answers for them, kept or looked up again
            _same(got_landed[0], want_landed[0])
            _same(got_landed[1], want_landed[1])


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize(
    "name", ["hand_lowres.obj", "spot_triangulated.obj", "demosthenes-low-res.obj", "coloured"]
)
def test_compiled_placement_places_as_numpy_places(name, mode, coloured_mesh):
    path = coloured_mesh if name == "coloured" else MESHES / name
    c = MeshCanvas.open(path, placement=mode)
    if name == "coloured":
        assert c._has_corner_colours() and c._texture is None
    for dtype in (np.float32, np.float64):
        u, v = _edges(np.random.default_rng(2), dtype=dtype)
        c._placed = None
        _check_place(c, u, v)
        _check_place(c, u[1::2], v[1::2])
        _check_place(c, u[:1], v[:1])
        _check_place(c, u[:0], v[:0])


@pytest.mark.parametrize("smooth", [False, True])
@pytest.mark.parametrize("name", ["spot_triangulated.obj", "coloured"])
def test_compiled_surface_placement_in_blocks_places_as_numpy_places(
    name, smooth, coloured_mesh, monkeypatch
):
    from assemblage.canvas import mesh as mesh_module

    path = coloured_mesh if name == "coloured" else MESHES / name
    c = MeshCanvas.open(path, placement="surface", smooth_normals=smooth)
    monkeypatch.setattr(mesh_module, "LOOKUP_CHUNK", 777)  # many blocks, the last one short
    u, v = _edges(np.random.default_rng(9), dtype=np.float32)
    _check_place(c, u, v)
    _check_place(c, u[::2], v[::2])
    _check_place(c, u[:777], v[:777])  # one whole block


@pytest.mark.parametrize("mode", MODES)
def test_compiled_smooth_normals_are_numpys(mode, coloured_mesh):
    c = MeshCanvas.open(coloured_mesh, placement=mode, smooth_normals=True)
    u, v = _edges(np.random.default_rng(6), dtype=np.float32)
    _check_place(c, u, v)
    _check_place(c, u[::2], v[::2])


@pytest.mark.parametrize("up", ["y", "z"])
@pytest.mark.parametrize("mode", ["surface", "cylindrical", "spherical"])
def test_compiled_assemblies_are_numpy_assemblies(mode, up, coloured_mesh):
    c = MeshCanvas.open(coloured_mesh, placement=mode, up=up)
    library = ObjectLibrary.default()
    every = Genome.from_texts({"type": "x", "rotation": "y", "size": "1", "x": "x", "y": "y"})
    for genome in (every, Genome.random(11), Genome.random(12)):
        got, want = _both(lambda genome=genome: assemble(genome, c, library, 96))
        for name in ("kind", "position", "normal", "tangent", "angle", "scale", "colour", "uv"):
            _same(getattr(got, name), getattr(want, name))
        assert got.coverage == want.coverage


def test_large_queries_take_the_kernels_and_small_ones_stay_in_numpy(monkeypatch):
    from assemblage.canvas import locate, mesh, placement

    c = MeshCanvas.open(MESHES / "hand_lowres.obj", placement="cylindrical")
    calls = []
    for module, name in ((placement, "_ray_kernel"), (mesh, "_place_kernel")):
        real = getattr(module, name)
        monkeypatch.setattr(
            module, name, lambda *a, real=real, name=name: calls.append(name) or real(*a)
        )
    monkeypatch.delenv("ASSEMBLAGE_JIT", raising=False)
    rng = np.random.default_rng(4)
    c.place(rng.random(100, dtype=np.float32), rng.random(100, dtype=np.float32))
    assert calls == []
    k = jit.JIT_MIN
    with jit.threads_forced(1):  # one part each (in threads, a call per part)
        c.place(rng.random(k, dtype=np.float32), rng.random(k, dtype=np.float32))
    assert calls == ["_ray_kernel", "_place_kernel"]
    assert locate.TriangleLocator is not None


class _Objects(SimpleNamespace):
    """An assemblage's objects as coverage reads them: library, kind, scale, angle."""

    def __len__(self) -> int:
        return len(self.kind)


@pytest.mark.parametrize(
    ("count", "size"), [(0, 0.01), (1, 2.0), (7, 0.3), (3000, 0.002), (3000, 0.03)]
)
@pytest.mark.parametrize("scale_type", [np.float32, np.float64])
def test_the_compiled_coverage_mask_is_the_rasterised_one(count, size, scale_type):
    """`_coverage_mask` (footprints from kinds, scales and face stretches, one loop) marks the
    cells `rasterise` marks for `surface_coverage`'s half sizes, faces outside (−1) included."""
    from assemblage.canvas.mesh import UNIT_SQUARE, _coverage_mask
    from assemblage.footprint import footprints, rasterise

    library = ObjectLibrary.default()
    rng = np.random.default_rng(count)
    where = rng.uniform(-0.1, 1.1, (count, 2))  # some beyond the square, cut to the raster
    face = rng.integers(-1, 40, count)
    stretch = rng.uniform(0.2, 3.0, 40)
    kind = rng.integers(0, len(library), count).astype(np.int32)
    scale = rng.uniform(0, size, count).astype(scale_type)
    angle = rng.uniform(-7, 7, count).astype(np.float32)
    if count > 3:
        where[:4] = [[0.0, 0.0], [1.0, 1.0], [0.5, np.nan], [-0.0, 0.5]]
    for at in (slice(None), slice(None, None, 2)):  # and non-contiguous views
        a = _Objects(library=library, kind=kind[at], scale=scale[at], angle=angle[at])
        half, round_ = footprints(a)
        st = np.where(face[at] >= 0, stretch[np.maximum(face[at], 0)], 0.0)
        scaled = half * st[:, None]  # float32 · float64: the products `surface_coverage` takes
        with np.errstate(all="ignore"):
            want, _ = rasterise(where[at], scaled, round_, a.angle, UNIT_SQUARE, 96)
            _same(_coverage_mask(where[at], face[at], stretch, a, 96), want)
    if count > 100:
        assert 0 < want.sum() < want.size
    bad = _Objects(library=library, kind=kind + len(library), scale=scale, angle=angle)
    if count:  # a kind outside the library: left to the NumPy path
        assert _coverage_mask(where, face, stretch, bad, 96) is None


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("name", ["spot_triangulated.obj", "plane_holes.obj"])
def test_the_compiled_curvature_maps_are_numpys(name, mode):
    c = MeshCanvas.open(MESHES / name, placement=mode)
    for n in (1, 37, 130):
        got, want = _both(
            lambda n=n: (
                c._maps.clear()
                or [c.feature_maps(n)[m].copy() for m in ("getElliptical", "getHyperbolic")]
            )
        )
        for mine, theirs in zip(got, want, strict=True):
            _same(mine, theirs)
    assert want[0].any() or want[1].any()  # (at n = 130: a point or two lands with curvature)


def test_the_vertex_map_kernel_sums_and_clips_as_numpy():
    from assemblage.canvas.mesh import _vertex_map_kernel

    rng = np.random.default_rng(8)
    k, vertices = 20000, 50
    faces = rng.integers(0, vertices, (30, 3))
    values = rng.normal(0.5, 0.6, vertices)
    values[:3] = [np.nan, -0.0, 1.0]
    face = rng.integers(0, 30, k)
    bary = rng.dirichlet([1, 1, 1], k) * rng.choice([1.0, -1.0, 0.0], (k, 1))
    inside = rng.random(k) < 0.9
    for at in (slice(None), slice(None, None, 3), slice(0, 1), slice(0, 0)):
        with np.errstate(all="ignore"):
            summed = np.einsum("kc,kc->k", bary[at], values[faces[face[at]]])
            want = np.where(inside[at], np.clip(summed, 0.0, 1.0), 0.0).astype(np.float32)
        got = np.empty(len(want), np.float32)
        _vertex_map_kernel(inside[at], face[at], bary[at], faces, values, got)
        _same(got, want)
