"""The per-call shortcuts of a prepared mesh give exactly what the general computations give:
the bucketed sorted-table search, the point locator's kept triangle per cell, the surface
table's lookup, the ray placement's wrap of the angle, the azimuthal tangent, and the layout
point that `place` hands to `coverage`."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage import Genome, MeshCanvas, ObjectLibrary, assemble
from assemblage.canvas import locate as locate_module
from assemblage.canvas import mesh as mesh_module
from assemblage.canvas import placement as placement_module
from assemblage.canvas.locate import FAST_MARGIN, TriangleLocator
from assemblage.canvas.search import BucketSearch
from tests.paths import MESHES

EVERY_CELL = {"type": "x", "rotation": "y", "size": "1", "x": "x", "y": "y"}


def _same(a, b):
    """Equal values, bit for bit (NaN where NaN, the sign of zeros too)."""
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape
    assert a.tobytes() == b.tobytes()


# -- BucketSearch ----------------------------------------------------------------------------
def test_bucket_search_answers_as_searchsorted_does():
    rng = np.random.default_rng(1)
    # ties, runs of equal values, clusters of many values inside one bucket, integers
    table = np.sort(
        np.concatenate(
            [
                rng.random(3000) * 7,
                np.repeat(rng.random(40) * 7, 25),
                3.0 + rng.random(500) * 1e-4,
                np.arange(8.0),
            ]
        )
    )
    search = BucketSearch(table, 7.0, 64)
    queries = np.concatenate(
        [
            rng.random(20000) * 7,
            table,  # every table value exactly
            np.nextafter(table, -np.inf),
            np.nextafter(table, np.inf),
            np.arange(0, 7 * 64 + 1) / 64,  # every bucket edge
            [-1.0, -0.0, 0.0, 7.0, 7.5, 1e300, -np.inf, np.inf, np.nan],
        ]
    )
    np.testing.assert_array_equal(search.right(queries), np.searchsorted(table, queries, "right"))
    assert search.right(np.zeros(0)).shape == (0,)
    with pytest.raises(ValueError, match="non-decreasing"):
        BucketSearch([0.0, 2.0, 1.0], 2.0, 8)


def _bucket_tables(values, top, per_unit):
    """BucketSearch's per-bucket tables by their definition: `np.unique` and `np.searchsorted`
    at every bucket edge."""
    values = np.asarray(values, np.float64)
    scale = float(2.0 ** int(np.ceil(np.log2(max(per_unit, 1.0)))))
    buckets = int(np.ceil(max(float(top), 0.0) * scale)) + 1
    distinct = np.unique(values)
    edges = np.arange(buckets + 1, dtype=np.float64) / scale
    first = np.searchsorted(distinct, edges, "left")
    held = first[1:] - first[:-1]
    at = np.minimum(first[:-1], max(len(distinct) - 1, 0))
    value = distinct[at] if len(distinct) else np.zeros(buckets)
    threshold = np.where(held == 0, np.inf, np.where(held == 1, value, np.nan))
    below = np.searchsorted(values, edges[:-1], "left").astype(np.int64)
    above = np.searchsorted(values, value, "right").astype(np.int64)
    return threshold, below, above


@pytest.mark.parametrize("seed", range(6))
def test_bucket_search_builds_the_tables_of_the_searches_it_stands_for(seed):
    # built in one pass over the sorted table (where it steps, and a count per bucket): the
    # same tables as the unique values and the searches at every bucket edge
    rng = np.random.default_rng(seed)
    tables = [
        (np.zeros(0), 3.0, 8),
        (np.zeros(1), 3.0, 8),
        (np.array([0.5]), 0.0, 1),
        (np.array([-np.inf, -3.0, 0.0, 0.0, 2.0, 2.0, np.inf, np.inf]), 7.0, 8),
        (np.array([-1e300, 5e-324, 1e-310, 1.0, 1e300]), 1.0, 8192),
        (np.arange(9.0) / 8, 1.0, 8),  # every value on a bucket edge
    ]
    for _ in range(40):
        m = int(rng.integers(0, 600))
        top = float(rng.choice([0.0, 0.7, 1.0, 7.0, 513.0]))
        grain = float(rng.choice([4, 64, 1e6]))  # coarse: many ties and values on edges
        v = np.sort(np.round(rng.uniform(-1.0, top + 1.0, m) * grain) / grain)
        tables.append((v, top, float(rng.choice([1, 3, 8, 64, 512, 8192]))))
    for values, top, per_unit in tables:
        search = BucketSearch(values, top, per_unit)
        for got, want in zip(
            (search.threshold, search.below, search.above),
            _bucket_tables(values, top, per_unit),
            strict=True,
        ):
            assert got.dtype == want.dtype and got.shape == want.shape
            np.testing.assert_array_equal(got, want)  # (a zero threshold may be −0.0 or 0.0)
        queries = np.concatenate([values, np.nextafter(values, np.inf), rng.uniform(-2, 9, 300)])
        queries = queries[~(np.abs(queries) > 1e290)]  # (`right` scales its queries)
        np.testing.assert_array_equal(
            search.right(queries), np.searchsorted(values, queries, "right")
        )


def test_the_surface_tables_searches_are_built_as_before():
    # the two searches of a surface table (its columns, its rows end to end)
    c = MeshCanvas.open(MESHES / "spot_triangulated.obj", placement="surface")
    t = c._tables
    r = t["surface_face"].shape[0]
    flat = (np.asarray(t["surface_row_cdf"]) + np.arange(r)[:, None]).ravel()
    for values, top, per_unit in (
        (flat, r + 1, placement_module.ROW_BUCKETS),
        (t["surface_column_cdf"], 1.0, placement_module.COLUMN_BUCKETS),
    ):
        search = BucketSearch(values, top, per_unit)
        for got, want in zip(
            (search.threshold, search.below, search.above),
            _bucket_tables(values, top, per_unit),
            strict=True,
        ):
            _same(got, want)


# -- the locator's kept triangles ------------------------------------------------------------
def _general(locator, points):
    """The locator without its shortcut: every point tested against every candidate."""
    slow = TriangleLocator.from_arrays(locator.to_arrays())
    slow.cell_face = None
    return slow.locate(points)


def _hard_points(tri, rng):
    """Random points, and those where the answer is closest to a tie: corners, edge midpoints,
    points a hair inside and outside edges, the far edges of the square, non-finite ones."""
    a, b = tri[:, 0], tri[:, 1]
    mid = (a + b) / 2
    inward = mid + (tri.mean(1) - mid) * FAST_MARGIN
    return np.concatenate(
        [
            rng.uniform(-0.05, 1.05, (20000, 2)),
            tri.reshape(-1, 2),
            mid,
            inward,
            mid - (tri.mean(1) - mid) * 1e-12,
            tri.mean(1),
            [[1.0, 1.0], [0.0, 1.0], [1.0, 0.5], [np.nan, 0.5], [np.inf, -np.inf], [0.3, np.inf]],
        ]
    )


@pytest.mark.parametrize("name", ["plane_holes.obj", "spot_triangulated.obj", "hand_closed.obj"])
def test_the_locator_shortcut_finds_what_testing_every_candidate_finds(name):
    c = MeshCanvas.open(MESHES / name, placement="uv")
    locator = TriangleLocator(c.layout)
    assert (locator.cell_face >= 0).mean() > 0.2  # the shortcut is taken
    points = _hard_points(c.layout, np.random.default_rng(2))
    got, want = locator.locate(points), _general(locator, points)
    _same(got[0], want[0])
    _same(got[1], want[1])


@pytest.mark.parametrize("compact", [0.0, 2.0])
def test_the_shortcut_finds_the_same_whether_it_sets_the_empty_cells_aside_or_not(
    compact, monkeypatch
):
    # forced either way: every point tested, or those of cells without candidates set aside
    monkeypatch.setattr(locate_module, "SHORTCUT_COMPACT", compact)
    c = MeshCanvas.open(MESHES / "plane_holes.obj", placement="uv")
    locator = TriangleLocator(c.layout)
    points = _hard_points(c.layout, np.random.default_rng(8))
    got, want = locator.locate(points), _general(locator, points)
    _same(got[0], want[0])
    _same(got[1], want[1])
    assert 0 < (got[0] >= 0).mean() < 1  # points in the layout and outside it


def test_the_locator_shortcut_leaves_overlapping_and_sliver_triangles_to_the_full_test():
    rng = np.random.default_rng(3)
    # a grid of triangles, a second copy of some of them shifted (overlaps), duplicates and
    # slivers: wherever the kept triangle is not the only one there, the full test decides
    base = np.array([[[0, 0], [1, 0], [0, 1]], [[1, 0], [1, 1], [0, 1]]], dtype=np.float64)
    cells = [(base + [i, j]) / 12 for i in range(12) for j in range(12)]
    tri = np.concatenate(cells)
    shifted = tri[rng.choice(len(tri), 40, replace=False)] + 0.013
    duplicate = tri[:20].copy()
    sliver = np.array([[[0.2, 0.2], [0.8, 0.2 + 1e-9], [0.5, 0.2 + 5e-10]]])
    layout = np.concatenate([tri, shifted, duplicate, sliver])
    locator = TriangleLocator(layout)
    points = _hard_points(layout, rng)
    got, want = locator.locate(points), _general(locator, points)
    _same(got[0], want[0])
    _same(got[1], want[1])
    # the full test picks between overlapping triangles, and some cells are not kept
    assert (locator.cell_face == -2).any() and (locator.cell_face >= 0).any()


def test_a_preparation_cached_before_the_shortcut_still_opens_and_locates_alike():
    c = MeshCanvas.open(MESHES / "spot_triangulated.obj", placement="uv")
    old = {k: v for k, v in c._p.items() if k != "locator_cell_face"}
    before = MeshCanvas(old, path=c.path, placement="uv")
    assert before.locator.cell_face is None
    rng = np.random.default_rng(4)
    u, v = rng.random(5000), rng.random(5000)
    got = before.locate(u, v)
    assert before.locator.cell_face is not None  # built on first use
    want = c.locate(u, v)
    _same(got[0], want[0])
    _same(got[1], want[1])


# -- the surface table -----------------------------------------------------------------------
def _surface_reference(tables, layout, u, v):
    """`locate_surface` as it was written first: two np.searchsorted per point."""
    face_map = tables["surface_face"]
    col_cdf = tables["surface_column_cdf"]
    row_cdf = tables["surface_row_cdf"]
    r = face_map.shape[0]
    flat = (row_cdf + np.arange(r)[:, None]).ravel()
    rows = np.ascontiguousarray(row_cdf).reshape(-1)
    column = col_cdf[1:] - col_cdf[:-1]
    cells = row_cdf[:, 1:] - row_cdf[:, :-1]
    last_row = r - 1 - np.argmax(cells[:, ::-1] > 0, axis=1)

    def fraction(q, lo, hi):
        return np.clip((q - lo) / np.where(hi > lo, hi - lo, 1.0), 0.0, 1.0)

    u = np.clip(np.asarray(u, np.float64), 0.0, 1.0)
    v = np.clip(np.asarray(v, np.float64), 0.0, 1.0)
    j = np.searchsorted(col_cdf, u, "right") - 1
    j = np.minimum(j, np.flatnonzero(column > 0)[-1])
    tu = fraction(u, col_cdf[j], col_cdf[j + 1])
    i = np.searchsorted(flat, j + v, "right") - 1 - j * (r + 1)
    i = np.clip(i, 0, last_row[j])
    at = j * (r + 1) + i
    tv = fraction(v, rows[at], rows[at + 1])
    lu, lv = (j + tu) / r, (i + tv) / r
    face = face_map.reshape(-1)[i * r + j].astype(np.int64)
    tri = np.asarray(tables.get("surface_layout", layout), np.float64)[face]
    return face, placement_module._clamped(
        placement_module._planar_bary(tri, np.stack([lu, lv], axis=1))
    )


@pytest.mark.parametrize("name", ["plane_holes.obj", "hand_lowres.obj", "spot_triangulated.obj"])
def test_the_surface_lookup_is_the_searchsorted_lookup(name):
    c = MeshCanvas.open(MESHES / name, placement="surface")
    rng = np.random.default_rng(5)
    table_values = c._tables["surface_column_cdf"][:300]
    u = np.concatenate([rng.random(30000), [0.0, 1.0, -0.5, 2.0], table_values, [0.5] * 513])
    row_values = c._tables["surface_row_cdf"][rng.integers(0, 512, 300), rng.integers(0, 513, 300)]
    v = np.concatenate([rng.random(30000), [1.0, 0.0, 0.5, -1.0], row_values, np.arange(513) / 512])
    got = c.lookup(u, v)
    want = _surface_reference(c._tables, c.layout, u, v)
    _same(got[0], want[0])
    _same(got[1], want[1])


# -- rays, tangents, coverage ----------------------------------------------------------------
def test_the_angle_wraps_as_np_mod_does():
    u = np.array([0.0, -0.0, 0.25, 1.0, np.nextafter(1.0, 0.0), 5e-324, 0.5])
    _same(placement_module._wrapped(u), u % 1.0)
    w = np.array([-0.25, 1.5, 0.5, 3.0])  # outside [0, 1]: np.mod itself
    _same(placement_module._wrapped(w), w % 1.0)


def _azimuthal_reference(position, normal, centre, basis):
    """The azimuthal tangent as it was first written, on (k, 3) arrays."""
    up = basis[2]
    radial = position - centre
    rx, ry, rz = radial[:, 0], radial[:, 1], radial[:, 2]
    t = np.empty_like(radial)
    np.subtract(up[1] * rz, up[2] * ry, out=t[:, 0])
    np.subtract(up[2] * rx, up[0] * rz, out=t[:, 1])
    np.subtract(up[0] * ry, up[1] * rx, out=t[:, 2])
    t = t - np.einsum("kd,kd->k", t, normal)[:, None] * normal
    length = np.sqrt(np.einsum("kd,kd->k", t, t))
    ok = length > 1e-12
    return t / np.where(ok, length, 1.0)[:, None], ok


@pytest.mark.parametrize("up", ["y", "z"])
def test_the_azimuthal_tangent_is_computed_as_before(up):
    rng = np.random.default_rng(6)
    position, normal = rng.normal(size=(5000, 3)), rng.normal(size=(5000, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    basis = placement_module.frame(up)
    normal[:10] = basis[2]  # facing along the axis
    centre = np.array([0.1, 0.5, -0.2])
    position[10:20] = centre + 3.0 * basis[2]  # on the axis
    got, ok = placement_module.azimuthal_tangent(position, normal, centre, basis)
    want, want_ok = _azimuthal_reference(position, normal, centre, basis)
    _same(ok, want_ok)
    _same(got, want)
    assert not ok[10:20].any() and ok[20:].all()  # undefined on the axis only


@pytest.mark.parametrize("mode", ["uv", "surface", "cylindrical"])
def test_coverage_from_the_last_placement_is_the_coverage_looked_up_again(mode):
    c = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    a = assemble(Genome.from_texts(EVERY_CELL), c, ObjectLibrary.default(), 48)
    assert c._landing(a.uv)[2] is not None  # the layout points came with the placement
    c._placed = None  # as if something else had been placed since
    assert c._landing(a.uv)[2] is None
    assert mesh_module.surface_coverage(a, c) == a.coverage


# -- blocks of points ------------------------------------------------------------------------
@pytest.mark.parametrize(
    "mode, smooth",
    [("uv", False), ("uv", True), ("surface", False), ("cylindrical", False), ("spherical", True)],
)
def test_placing_in_blocks_places_as_all_points_at_once(mode, smooth, monkeypatch):
    c = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode, smooth_normals=smooth)
    rng = np.random.default_rng(7)
    u, v = rng.random(6000, dtype=np.float32), rng.random(6000, dtype=np.float32)
    u[:4], v[:4] = [0.0, 1.0, 1.0, 0.5], [0.0, 1.0, 0.0, 0.5]
    monkeypatch.setattr(mesh_module, "PLACE_CHUNK", 1 << 30)  # one block: the general path
    whole = {only: c.place(u, v, valid_only=only) for only in (False, True)}
    landing = c._placed
    want = c.lookup(u, v)
    monkeypatch.setattr(mesh_module, "PLACE_CHUNK", 777)
    for only in (False, True):
        got = c.place(u, v, valid_only=only)
        assert set(got) == set(whole[only])
        for name in got:
            _same(got[name], whole[only][name])
    for mine, theirs in zip(c._placed, landing, strict=True):
        _same(mine, theirs)
    got = c.lookup(u, v)
    _same(got[0], want[0])
    _same(got[1], want[1])
    if mode == "uv":  # points dropped in several blocks, rows of the others kept in order
        assert 0 < whole[False]["valid"].sum() < len(u)


@pytest.mark.parametrize("mode", ["uv", "surface", "cylindrical"])
def test_the_image_map_of_a_mesh_without_colours_is_its_landed_luminance(mode):
    fast = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    assert fast._texture_luminance is None and not fast._has_corner_colours()
    general = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    general._has_corner_colours = lambda: True  # as if it had colours: the grid is landed
    for n in (17, 64):
        _same(fast.feature_maps(n)["image"], general.feature_maps(n)["image"])
        _same(fast.feature_maps(n)["getElliptical"], general.feature_maps(n)["getElliptical"])


# -- ray placements --------------------------------------------------------------------------
@pytest.mark.parametrize("mode", ["cylindrical", "spherical"])
def test_ray_queries_in_blocks_give_the_rows_of_all_points_at_once(mode, monkeypatch):
    c = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    rng = np.random.default_rng(8)
    # inside and outside the unit square, the seam of the angle and the poles
    u = np.r_[rng.uniform(-0.2, 1.2, 5000), 0.0, 1.0, -0.0, 0.5, 1.0]
    v = np.r_[rng.uniform(-0.2, 1.2, 5000), 0.0, 1.0, 0.5, 1.0, 0.0]
    monkeypatch.setattr(placement_module, "RAY_CHUNK", 1 << 30)  # one block
    whole = c.lookup(u, v)
    placed = c.place(u.astype(np.float32), v.astype(np.float32))
    monkeypatch.setattr(placement_module, "RAY_CHUNK", 333)
    got = c.lookup(u, v)
    _same(got[0], whole[0])
    _same(got[1], whole[1])
    again = c.place(u.astype(np.float32), v.astype(np.float32))
    for name in placed:
        _same(again[name], placed[name])


@pytest.mark.parametrize("mode", ["cylindrical", "spherical"])
def test_placing_with_the_planes_normals_places_as_with_the_face_normals(mode):
    fast = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    general = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    assert fast._ray_queries()["plane_normals"]  # the planes' normals are the face normals
    general._ray_queries()["plane_normals"] = False  # as for a mesh where they are not
    rng = np.random.default_rng(9)
    u = rng.random(6000, dtype=np.float32)
    v = rng.random(6000, dtype=np.float32)
    v[:200] = 1.0  # straight up from the centre: on the axis, no azimuthal tangent there
    got, want = fast.place(u, v), general.place(u, v)
    for name in want:
        _same(got[name], want[name])
    face = fast.lookup(u, v)[0]
    took_face = (got["tangent"] == fast._face_tables()["tangent32"][face]).all(1)
    if mode == "spherical":
        assert took_face[:200].any()  # rows of the face tangent where the azimuthal is undefined
