"""Placement modes on a mesh (uv, surface, cylindrical, spherical), the up axis, the project's
charts on scan-like meshes, tolerated layout overlaps, progress and cancel, bad meshes."""

from __future__ import annotations

import threading

import numpy as np
import pytest
from scipy.stats import spearmanr

from assemblage import Genome, InputError, MeshCanvas, ObjectLibrary, assemble
from assemblage.canvas import open_canvas
from assemblage.canvas import placement as placement_module
from assemblage.canvas.charts import chart_atlas, pack_charts
from assemblage.canvas.meshio import read_mesh
from assemblage.canvas.planar import normalise, overlapping_pairs, signed_areas
from assemblage.canvas.uvlayout import OVERLAP_AREA_LIMIT, parametrise
from assemblage.errors import PreparationCancelled
from assemblage.library import primitive
from tests.canvas.scans import open_sheet, punched_scan
from tests.paths import MESHES

MESH_FILES = [
    "spot_triangulated.obj",
    "hand_closed.obj",
    "hand_faceted.obj",
    "hand_lowres.obj",
    "demosthenes-low-res.obj",
    "plane_holes.obj",
]
PRIMITIVES = "cube sphere pyramid cylinder cone torus tetrahedron octahedron".split()


@pytest.fixture(scope="module")
def eight():
    return ObjectLibrary(tuple(primitive(p) for p in PRIMITIVES))


def _genome(type_: str) -> Genome:
    return Genome.from_texts({"type": type_, "rotation": "0", "size": "1", "x": "x", "y": "y"})


def _around(canvas: MeshCanvas, position: np.ndarray) -> tuple[np.ndarray, ...]:
    """(height, elevation, angle) of points around the canvas' axis, as the modes define them."""
    basis = placement_module.frame(canvas.up)
    lo, hi = canvas.bounds()
    d = position - (lo + hi) / 2
    x, y, z = d @ basis[0], d @ basis[1], d @ basis[2]
    return z, np.arctan2(z, np.hypot(x, y)), np.arctan2(y, x) % (2 * np.pi)


# -- modes -----------------------------------------------------------------------------------
@pytest.mark.parametrize("name", MESH_FILES)
def test_surface_placement_lands_every_point_for_random_genomes(name):
    from assemblage.sampling import Bilinear

    c = MeshCanvas.open(MESHES / name, placement="surface")
    rng = np.random.default_rng(3)
    u, v = rng.random(20_000), rng.random(20_000)
    placed = c.place(u, v)
    assert placed["valid"].mean() >= 0.95
    n = 64
    for seed in range(4):
        g = Genome.random(rng=seed)
        maps = g.evaluate(c, n)
        a = assemble(g, c, ObjectLibrary.default(), n, maps=maps, coverage=False)
        size = Bilinear((n, n), maps["x"].ravel(), maps["y"].ravel())(maps["size"])
        # objects of size 0 are still left out (paper); nothing else is
        assert len(a) >= 0.95 * int((size > 0).sum())


@pytest.mark.parametrize("name", MESH_FILES)
def test_surface_placement_is_area_uniform(name):
    """A uniform sample of the square lands on each side of a plane in proportion to the surface
    area on that side (for planes through the area median along x, y and z)."""
    c = MeshCanvas.open(MESHES / name, placement="surface")
    rng = np.random.default_rng(0)
    p = c.place(rng.random(100_000), rng.random(100_000))["position"]
    area = c._p["world_area"]
    centre = c.vertices[c.faces].mean(1)
    for axis in range(3):
        order = np.argsort(centre[:, axis])
        median = centre[order, axis][np.searchsorted(np.cumsum(area[order]), area.sum() / 2)]
        assert abs((p[:, axis] < median).mean() - 0.5) < 0.05


@pytest.mark.parametrize("name", MESH_FILES)
@pytest.mark.parametrize("mode", ["cylindrical", "spherical"])
def test_canonical_modes_follow_height_elevation_and_angle(name, mode, eight):
    up = "z" if name == "plane_holes.obj" else "y"  # the airplane lies in the xy plane, Z-up
    c = MeshCanvas.open(MESHES / name, placement=mode, up=up)
    a = assemble(_genome("y"), c, eight, 128, coverage=False)
    assert len(a) == 128 * 128  # every point lands
    height, elevation, _ = _around(c, a.position.astype(np.float64))
    along = height if mode == "cylindrical" else elevation
    assert spearmanr(a.kind, along)[0] >= 0.9
    a = assemble(_genome("x"), c, eight, 128, coverage=False)
    _, _, angle = _around(c, a.position.astype(np.float64))
    assert spearmanr(a.kind, angle)[0] >= 0.9


@pytest.mark.parametrize("mode", ["uv", "surface", "cylindrical", "spherical"])
def test_terminals_are_sampled_where_each_grid_point_lands(mode):
    c = MeshCanvas.open(MESHES / "hand_closed.obj", placement=mode)
    n = 48
    maps = c.feature_maps(n)
    centres = (np.arange(n) + 0.5) / n
    u, v = np.meshgrid(centres, centres)
    face, bary = c.lookup(u, v)
    inside = face >= 0
    expected = np.einsum("kc,kc->k", bary, c._p["elliptical"][c.faces[np.maximum(face, 0)]])
    got = maps["getElliptical"].reshape(-1)
    assert np.allclose(got[inside], np.clip(expected[inside], 0, 1), atol=1e-5)
    if mode != "uv":
        assert inside.all()


def test_auto_placement_is_uv_with_own_uvs_else_surface():
    assert MeshCanvas.open(MESHES / "spot_triangulated.obj").placement == "uv"
    c = MeshCanvas.open(MESHES / "hand_closed.obj")
    assert c.placement == "surface"
    assert c.info.placement == "surface" and c.info.up == "y"


def test_placed_points_lie_on_their_faces_and_tangents_follow_the_angle():
    c = MeshCanvas.open(MESHES / "hand_closed.obj", placement="cylindrical")
    rng = np.random.default_rng(1)
    u, v = rng.random(5000), rng.random(5000)
    out = c.place(u, v)
    face, bary = c.lookup(u, v)
    p = np.einsum("kc,kcd->kd", bary, c.vertices[c.faces[face]])
    assert np.allclose(out["position"], p, atol=1e-5)
    assert np.allclose(np.linalg.norm(out["tangent"], axis=1), 1, atol=1e-5)
    assert np.abs((out["tangent"] * out["normal"]).sum(1)).max() < 1e-4


def test_up_axis_turns_the_cylinder_and_the_camera():
    from assemblage.render.camera import Camera

    y = MeshCanvas.open(MESHES / "hand_closed.obj", placement="cylindrical", up="y")
    z = MeshCanvas.open(MESHES / "hand_closed.obj", placement="cylindrical", up="z")
    assert (y.up, z.up) == ("y", "z")
    a = assemble(_genome("y"), z, ObjectLibrary.default(), 32, coverage=False)
    height = a.position[:, 2]
    assert spearmanr(a.kind, height)[0] >= 0.9
    assert Camera.for_assemblage(a, 4 / 3).up == (0.0, 0.0, 1.0)
    assert placement_module.resolve_up("auto", MESHES / "x.stl") == "z"
    assert placement_module.resolve_up("auto", MESHES / "x.glb") == "y"


def test_unknown_placement_and_up_are_refused_in_one_line():
    with pytest.raises(InputError, match="placement must be one of"):
        MeshCanvas.open(MESHES / "hand_lowres.obj", placement="planar")
    with pytest.raises(InputError, match="up must be one of"):
        open_canvas(MESHES / "hand_lowres.obj", up="x")


@pytest.mark.parametrize("mode", ["surface", "cylindrical", "spherical"])
def test_coverage_is_a_fraction_of_the_surface_in_every_mode(mode):
    c = MeshCanvas.open(MESHES / "hand_closed.obj", placement=mode)
    small = assemble(_genome("x"), c, ObjectLibrary.default(), 32)
    g = Genome.from_texts({"type": "x", "rotation": "0", "size": "1", "x": "x", "y": "y"})
    big = assemble(g, c, ObjectLibrary.default(), 32, size_max=6.0)
    assert 0 < small.coverage < big.coverage <= 1


# -- charts ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def scans(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scans")
    return {
        "scan": punched_scan(folder, subdivisions=1, holes=30),
        "sheet": open_sheet(folder, rows=80, columns=160, holes=6),
    }


@pytest.mark.parametrize("which", ["scan", "sheet"])
def test_charts_of_scans_are_few_dense_and_without_overlap(scans, which):
    m = read_mesh(scans[which])
    tri, charts = chart_atlas(m.vertices, m.faces)
    tri = normalise(tri)
    assert len(np.unique(charts)) <= 500
    assert len(overlapping_pairs(tri)) == 0
    assert (signed_areas(tri) > 0).all()
    assert np.abs(signed_areas(tri)).sum() >= 0.45


def _square(x, y):
    return [[(x, y), (x + 1, y), (x + 1, y + 1)], [(x, y), (x + 1, y + 1), (x, y + 1)]]


def _rigid(before, after, charts):
    """Whether each chart of `after` is `before`'s moved and turned (distances kept)."""
    for c in np.unique(charts):
        a, b = before[charts == c].reshape(-1, 2), after[charts == c].reshape(-1, 2)
        da = np.linalg.norm(a[:, None] - a[None], axis=-1)
        db = np.linalg.norm(b[:, None] - b[None], axis=-1)
        if not np.allclose(da, db, atol=1e-9):
            return False
    return True


def test_charts_are_packed_by_their_outlines_not_their_boxes():
    # L-shaped charts (three unit squares in a 2×2 box): packed as boxes they could fill at
    # most 3/4 of the square; by their outlines they nest into each other
    ell = _square(0, 0) + _square(1, 0) + _square(0, 1)
    tri = np.array(ell * 40, dtype=np.float64)
    charts = np.repeat(np.arange(40), len(ell))
    packed = pack_charts(tri, charts)
    assert _rigid(tri, packed, charts)
    square = normalise(packed)
    assert len(overlapping_pairs(square)) == 0
    assert (signed_areas(square) > 0).all()  # turned, never mirrored
    assert np.abs(signed_areas(square)).sum() > 0.75


@pytest.mark.parametrize("thorough", [True, False])
def test_packed_charts_of_any_shape_never_overlap(monkeypatch, thorough):
    from assemblage.canvas import charts as charts_module

    if not thorough:  # as for thousands of charts: two turns, no refined widths
        monkeypatch.setattr(charts_module, "PACK_THOROUGH", 10)
    rng = np.random.default_rng(5)
    tri, charts = [], []
    for c in range(60):  # charts of random size, shape and holes: some of the grid's squares
        w, h = rng.integers(1, 7, 2)
        scale = rng.uniform(0.05, 3.0)
        cells = [(x, y) for x in range(w) for y in range(h) if rng.random() < 0.7] or [(0, 0)]
        for x, y in cells:
            tri += (np.array(_square(x, y)) * scale).tolist()
            charts += [c] * 2
    tri, charts = np.array(tri), np.array(charts)
    packed = pack_charts(tri, charts)
    assert _rigid(tri, packed, charts)
    square = normalise(packed)
    assert len(overlapping_pairs(square)) == 0
    assert (signed_areas(square) > 0).all()


@pytest.mark.filterwarnings("error")
@pytest.mark.parametrize(
    "tri",
    [
        np.zeros((5, 3, 2)),  # every triangle a point
        np.array([[[0, 0], [10, 0], [20, 0]]] * 3, float),  # flat on a line: no area
        np.array([[[0, 0], [100, 0], [100, 0.1]], [[0, 0], [1, 0], [1, 1]]]),  # a long sliver
        np.array([[[0, 0], [1e6, 0], [0, 1e6]], [[0, 0], [1e-6, 0], [0, 1e-6]]]),
    ],
)
def test_degenerate_charts_are_packed_without_warnings(tri):
    charts = np.arange(len(tri))
    packed = pack_charts(tri, charts)
    assert np.isfinite(packed).all()
    assert _rigid(tri, packed, charts)


def test_a_scan_opens_with_charts_and_reports_its_holes(scans):
    c = MeshCanvas.open(scans["scan"], placement="surface")
    assert c.report["boundary_loops"] >= 20
    assert c.report["charts"] <= 500
    assert c.layout_mask(32).all()


def test_small_layout_overlaps_are_dropped_and_large_ones_refused():
    m = read_mesh(MESHES / "hand_lowres.obj")
    tri, charts = chart_atlas(m.vertices, m.faces)
    tri = normalise(tri)
    area = np.abs(signed_areas(tri))
    # move the second largest triangle onto the middle of the largest: a small overlap (above
    # the 1e-4 accepted as it is, below the 0.5 % limit)
    small, large = (int(i) for i in np.argsort(area)[[-2, -1]])
    assert 1e-4 < area[small] / area.sum() < OVERLAP_AREA_LIMIT
    moved = tri.copy()
    moved[small] += tri[large].mean(0) - tri[small].mean(0)
    layout = parametrise(m.vertices, m.faces, tex_uv=moved, uv="mesh")
    assert any("dropped" in note for note in layout.notes)
    assert len(overlapping_pairs(layout.uv)) == 0
    # a layout folded onto itself is refused for the file's own UVs
    folded = tri.copy()
    folded[: len(tri) // 2] = tri[len(tri) // 2 : 2 * (len(tri) // 2)]
    with pytest.raises(InputError, match="overlapping"):
        parametrise(m.vertices, m.faces, tex_uv=folded, uv="mesh")
    assert OVERLAP_AREA_LIMIT == 5e-3


# -- progress, cancel ------------------------------------------------------------------------
def test_preparation_reports_progress_and_can_be_cancelled(tmp_path, monkeypatch):
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    seen = []
    MeshCanvas.open(
        MESHES / "hand_faceted.obj",
        placement="cylindrical",
        progress=lambda f, what: seen.append((f, what)),
    )
    fractions = [f for f, _ in seen]
    assert fractions[0] == 0 and fractions[-1] == 1 and fractions == sorted(fractions)
    from assemblage.canvas import mesh as mesh_module

    mesh_module._memory.clear()
    stop = threading.Event()
    stop.set()
    with pytest.raises(PreparationCancelled):
        MeshCanvas.open(MESHES / "hand_closed.obj", cancel=stop)
    # only the faceted hand's preparation was cached, not the cancelled one
    assert len(list((tmp_path / "cache" / "meshes").glob("*.npz"))) == 1


def test_a_cancelled_xatlas_child_is_killed(tmp_path):
    from assemblage.canvas.uvlayout import xatlas_layout

    m = read_mesh(MESHES / "hand_closed.obj")
    calls = []

    def cancelled():
        calls.append(1)
        return len(calls) > 2

    with pytest.raises(PreparationCancelled):
        xatlas_layout(m.vertices, m.faces, timeout=60, cancelled=cancelled)


# -- bad meshes ------------------------------------------------------------------------------
def test_bad_meshes_are_prepared_with_a_note(tmp_path):
    two = tmp_path / "two.obj"
    tet = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n"
    shifted = "v 3 0 0\nv 4 0 0\nv 3 1 0\nv 3 0 1\nf 5 7 6\nf 5 6 8\nf 5 8 7\nf 6 7 8\n"
    two.write_text(tet + shifted + "f 1 3 2\nf 1 1 2\nv nan 0 0\nf 9 1 2\n")
    c = MeshCanvas.open(two, placement="surface")
    notes = " ".join(c.report["notes"])
    assert "2 connected components" in notes
    assert "duplicate" in notes and "degenerate" in notes and "non-finite" in notes
    fin = tmp_path / "fin.obj"
    fin.write_text(tet + "v 0 0 -1\nf 1 2 5\n")  # edge 1-2 shared by three triangles
    c = MeshCanvas.open(fin, placement="spherical")
    assert "non-manifold" in " ".join(c.report["notes"])
    assert c.place(np.array([0.3]), np.array([0.6]))["valid"].all()


def test_too_many_faces_are_refused_in_one_line(tmp_path, monkeypatch):
    from assemblage.canvas import meshio

    monkeypatch.setattr(meshio, "MAX_FACES", 100)
    with pytest.raises(InputError, match="more than the limit of 100"):
        MeshCanvas.open(MESHES / "hand_lowres.obj", cache=False)


# -- the model in the picture ----------------------------------------------------------------
def test_previews_draw_the_source_model_under_the_objects():
    from assemblage.errors import PreviewUnavailable
    from assemblage.render.preview import render_preview

    c = MeshCanvas.open(MESHES / "hand_closed.obj", placement="surface")
    g = Genome.from_texts({"type": "x", "rotation": "0", "size": "0", "x": "x", "y": "y"})
    a = assemble(g, c, ObjectLibrary.default(), 16)
    assert len(a) == 0
    try:
        bare = render_preview(a, (64, 48), fallback="raise")
    except PreviewUnavailable:
        pytest.skip("no OpenGL context here")
    drawn = render_preview(a, (64, 48), model=c, fallback="raise")
    assert bare.max() == 0
    grey = drawn[drawn.max(2) > 0]
    assert len(grey) > 100
    assert np.abs(grey.astype(int) - grey.mean(1, keepdims=True)).max() <= 2  # grey, no tint


# -- the command line ------------------------------------------------------------------------
def test_cli_takes_placement_and_up(tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    g = _genome("y").save(tmp_path / "g.json")
    runner = CliRunner()
    common = ["--input", str(MESHES / "hand_lowres.obj"), "--n", "16"]
    r = runner.invoke(
        app,
        ["assemble", str(g), *common, "--placement", "cylindrical", "--up", "z"]
        + ["--out", str(tmp_path / "a.npz")],
    )
    assert r.exit_code == 0, r.output
    from assemblage.assemble import Assemblage

    a = Assemblage.load(tmp_path / "a.npz")
    assert len(a) == 256 and a.canvas.placement == "cylindrical" and a.canvas.up == "z"
    r = runner.invoke(
        app, ["assemble", str(g), *common, "--placement", "flat", "--out", str(tmp_path / "b.npz")]
    )
    assert r.exit_code == 1
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "placement must be one of" in r.output


@pytest.mark.parametrize("mode", ["cylindrical", "spherical"])
def test_ray_queries_clamp_their_own_point_as_clamping_row_by_row_does(mode):
    c = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    rng = np.random.default_rng(4)
    u, v = rng.random(20000), rng.random(20000)
    u[:50], v[:50] = 0.0, 1.0  # the pole: rays along the axis
    face, bary = c.lookup(u, v)
    # the same query with the barycentrics of each ray's own point clamped as a (k, 3) array
    tables, planes = c._tables, c._planes
    r = tables["ray_face"].shape[0]
    cell = np.minimum((v * r).astype(np.int64), r - 1) * r + np.minimum(
        (u % 1.0 * r).astype(np.int64), r - 1
    )
    np.testing.assert_array_equal(face, tables["ray_face"].reshape(-1)[cell])
    (ox, oy, oz), (dx, dy, dz) = placement_module._ray_components(
        mode, u % 1.0, v, tables["ray_centre"], tables["ray_basis"], tuple(tables["ray_height"])
    )
    q = planes[:, face].T
    denom = q[:, 3] * dx + q[:, 4] * dy + q[:, 5] * dz
    ok = np.abs(denom) > 1e-9
    t = (q[:, 3] * (q[:, 0] - ox) + q[:, 4] * (q[:, 1] - oy) + q[:, 5] * (q[:, 2] - oz)) / (
        np.where(ok, denom, 1.0)
    )
    px, py, pz = ox + t * dx - q[:, 0], oy + t * dy - q[:, 1], oz + t * dz - q[:, 2]
    l1 = q[:, 6] * px + q[:, 7] * py + q[:, 8] * pz
    l2 = q[:, 9] * px + q[:, 10] * py + q[:, 11] * pz
    l0 = 1.0 - l1 - l2
    own = ok & (t > 0) & (np.minimum(np.minimum(l0, l1), l2) > -0.5)
    own &= tables["ray_hit"].reshape(-1)[cell]
    want = tables["ray_bary"].reshape(-1, 3)[cell].astype(np.float64)
    want[own] = placement_module._clamped(np.stack([l0, l1, l2], axis=1)[own])
    np.testing.assert_array_equal(bary, want)
    assert own.any() and not own.all()
