"""The mesh canvas: loading, parametrisation, curvature, placement on the surface, cache, CLI."""

from __future__ import annotations

import numpy as np
import pytest

from assemblage import Genome, InputError, MeshCanvas, ObjectLibrary, assemble
from assemblage.canvas import mesh as mesh_module
from assemblage.canvas.curvature import (
    angle_deficit,
    boundary_vertices,
    gaussian_curvature,
    vertex_areas,
)
from assemblage.canvas.meshio import read_mesh, topology
from assemblage.canvas.uvlayout import chart_layout, normalise, overlapping_pairs, signed_areas
from tests.paths import MESHES

#: A genome that puts one object at every grid centre, at full size.
EVERY_CELL = {"type": "x", "rotation": "y", "size": "1", "x": "x", "y": "y"}


@pytest.fixture(scope="module")
def canvas():
    opened: dict[str, MeshCanvas] = {}

    def open_(name: str, uv: str = "auto", placement: str = "uv") -> MeshCanvas:
        """The paper's placement unless told: these tests are about the layout."""
        if (name, uv, placement) not in opened:
            opened[name, uv, placement] = MeshCanvas.open(MESHES / name, uv=uv, placement=placement)
        return opened[name, uv, placement]

    return open_


def _point_triangle_distance(p, a, b, c):
    """Distance of points p (k, 3) to triangles (a, b, c) (k, 3 each), by projection and edges."""
    n = np.cross(b - a, c - a)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = ((p - a) * n).sum(1)
    q = p - d[:, None] * n
    inside = np.ones(len(p), dtype=bool)
    for s, t in ((a, b), (b, c), (c, a)):
        inside &= (np.cross(t - s, q - s) * n).sum(1) >= -1e-12
    best = np.where(inside, np.abs(d), np.inf)
    for s, t in ((a, b), (b, c), (c, a)):
        e = t - s
        w = np.clip(((p - s) * e).sum(1) / (e * e).sum(1), 0, 1)
        best = np.minimum(best, np.linalg.norm(p - (s + w[:, None] * e), axis=1))
    return best


def _uniform_points(k, seed=0):
    rng = np.random.default_rng(seed)
    return rng.random(k), rng.random(k)


# -- placement -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name", ["cube_no_bottom.obj", "spot_triangulated.obj", "hand_lowres.obj", "hand_faceted.obj"]
)
def test_placed_points_lie_on_the_surface_with_their_face_normal(canvas, name):
    c = canvas(name)
    u, v = _uniform_points(20000)
    placed = c.place(u, v)
    face, _ = c.locate(u, v)
    ok = placed["valid"]
    assert ok.sum() > 2000
    assert np.array_equal(ok, face >= 0)
    tri = c.vertices[c.faces[face[ok]]]
    lo, hi = c.bounds()
    distance = _point_triangle_distance(
        placed["position"][ok].astype(np.float64), tri[:, 0], tri[:, 1], tri[:, 2]
    )
    assert distance.max() < 1e-5 * np.linalg.norm(hi - lo)
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    assert np.allclose(np.linalg.norm(placed["normal"][ok], axis=1), 1, atol=1e-6)
    assert np.allclose(placed["normal"][ok], normal, atol=1e-5)
    t = placed["tangent"][ok]
    assert np.allclose(np.linalg.norm(t, axis=1), 1, atol=1e-6)
    assert np.abs((t * placed["normal"][ok]).sum(1)).max() < 1e-5


def test_tangent_follows_the_u_direction(canvas):
    """Moving a little along +u on the surface goes (mostly) along the tangent."""
    c = canvas("hand_lowres.obj")
    u, v = _uniform_points(4000, seed=1)
    du = 1e-4
    a, b = c.place(u, v), c.place(u + du, v)
    ok = a["valid"] & b["valid"] & (c.locate(u, v)[0] == c.locate(u + du, v)[0])
    step = (b["position"] - a["position"])[ok].astype(np.float64)
    step /= np.linalg.norm(step, axis=1, keepdims=True)
    assert np.median((step * a["tangent"][ok]).sum(1)) > 0.999


def test_smooth_normals_are_unit_and_differ_from_face_normals(canvas):
    flat = canvas("hand_faceted.obj")
    smooth = MeshCanvas.open(MESHES / "hand_faceted.obj", smooth_normals=True)
    u, v = _uniform_points(5000, seed=2)
    a, b = flat.place(u, v), smooth.place(u, v)
    ok = a["valid"]
    assert np.allclose(np.linalg.norm(b["normal"][ok], axis=1), 1, atol=1e-5)
    assert np.abs((b["tangent"][ok] * b["normal"][ok]).sum(1)).max() < 1e-5
    angle = np.degrees(np.arccos(np.clip((a["normal"][ok] * b["normal"][ok]).sum(1), -1, 1)))
    assert 0.5 < np.median(angle) < 30


def test_assemble_places_nothing_outside_the_layout(canvas):
    c = canvas("hand_faceted.obj")
    a = assemble(Genome.from_texts(EVERY_CELL), c, ObjectLibrary.default(), n=64)
    assert 0 < len(a) < 64 * 64
    # brute force over every layout triangle, independent of the locator
    tri = c.layout
    p = a.uv.astype(np.float64)
    inside_any = np.zeros(len(p), dtype=bool)
    for s in range(0, len(tri), 2000):
        t = tri[s : s + 2000]
        e1, e2 = t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        good = np.abs(det) > 1e-18
        t, e1, e2, det = t[good], e1[good], e2[good], det[good]
        d = p[:, None, :] - t[None, :, 0]
        l1 = (d[..., 0] * e2[:, 1] - d[..., 1] * e2[:, 0]) / det
        l2 = (e1[:, 0] * d[..., 1] - e1[:, 1] * d[..., 0]) / det
        inside_any |= ((l1 >= -1e-9) & (l2 >= -1e-9) & (l1 + l2 <= 1 + 1e-9)).any(1)
    assert inside_any.all()
    assert a.canvas.kind == "mesh" and a.canvas.uv_method == "atlas"


def test_spot_kept_grid_points_equal_a_point_in_triangle_count_over_the_files_uvs(canvas):
    n = 96
    c = canvas("spot_triangulated.obj")
    assert c.report["method"] == "mesh"
    a = assemble(Genome.from_texts(EVERY_CELL), c, ObjectLibrary.default(), n=n)
    kept = np.zeros((n, n), dtype=bool)
    j = np.rint(a.uv[:, 0] * n - 0.5).astype(int)
    i = np.rint(a.uv[:, 1] * n - 0.5).astype(int)
    kept[i, j] = True
    # independent: the file's vt and f lines, the DESIGN.md uniform map into the unit square
    vt, faces = [], []
    for line in (MESHES / "spot_triangulated.obj").read_text().splitlines():
        if line.startswith("vt "):
            vt.append([float(x) for x in line.split()[1:3]])
        elif line.startswith("f "):
            faces.append([int(c.split("/")[1]) - 1 for c in line.split()[1:4]])
    uv = np.array(vt)
    lo = uv.min(0)
    uv = (uv - lo) / (uv.max(0) - lo).max()
    centres = (np.arange(n) + 0.5) / n
    expected = np.zeros((n, n), dtype=bool)
    for t in uv[np.array(faces)]:
        (x0, y0), (x1, y1) = t.min(0), t.max(0)
        cols = np.flatnonzero((centres >= x0) & (centres <= x1))
        rows = np.flatnonzero((centres >= y0) & (centres <= y1))
        if not len(cols) or not len(rows):
            continue
        px, py = np.meshgrid(centres[cols], centres[rows])
        sides = [
            (b[0] - a_[0]) * (py - a_[1]) - (b[1] - a_[1]) * (px - a_[0])
            for a_, b in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))
        ]
        inside = np.all([s >= 0 for s in sides], axis=0) | np.all([s <= 0 for s in sides], axis=0)
        expected[np.ix_(rows, cols)] |= inside
    assert expected.sum() > 0.3 * n * n
    assert np.array_equal(kept, expected)


def test_objects_without_any_colour_get_the_palette_colour_of_their_kind(canvas):
    from assemblage.assemble import kind_palette

    c = canvas("hand_faceted.obj")
    assert np.isnan(c.place([0.5], [0.5])["colour"]).all() or not c.place([0.5], [0.5])["valid"][0]
    a = assemble(Genome.from_texts(EVERY_CELL), c, ObjectLibrary.default(), n=48)
    assert np.isfinite(a.colour).all()
    assert np.allclose(a.colour, kind_palette(3)[a.kind])


def test_coverage_is_a_fraction_of_the_surface_that_grows_with_size(canvas):
    c = canvas("hand_faceted.obj")
    small = assemble(
        Genome.from_texts({**EVERY_CELL, "size": "0.2"}), c, ObjectLibrary.default(), n=64
    )
    large = assemble(Genome.from_texts(EVERY_CELL), c, ObjectLibrary.default(), n=64)
    assert 0 < small.coverage < large.coverage <= 1
    assert large.coverage > 0.5  # objects two cells wide on every cell cover most of the surface


# -- layouts ---------------------------------------------------------------------------------
def _assert_valid_layout(c: MeshCanvas):
    assert c.layout.min() >= 0 and c.layout.max() <= 1
    pairs = overlapping_pairs(c.layout)
    assert len(pairs) == 0 or c.report["method"] == "mesh"
    assert 0 < c.used_fraction <= 1
    assert np.isclose(c.used_fraction, np.abs(signed_areas(c.layout)).sum())


@pytest.mark.parametrize(
    "name, method",
    [
        ("hand_faceted.obj", "atlas"),
        ("hand_closed.obj", "atlas"),
        ("plane_holes.obj", "atlas"),
        ("hand_lowres.obj", "lscm"),
        ("cube_no_bottom.obj", "mesh"),
        ("spot_triangulated.obj", "mesh"),
    ],
)
def test_auto_parametrisation_gives_a_valid_layout(canvas, name, method):
    c = canvas(name)
    assert c.report["method"] == method
    _assert_valid_layout(c)


def test_the_fallback_atlas_is_valid_when_xatlas_cannot_finish(tmp_path):
    c = MeshCanvas.open(MESHES / "hand_lowres.obj", uv="atlas", cache=False, atlas_timeout=0.001)
    assert c.report["method"] == "charts"
    assert any("timeout" in note for note in c.report["notes"])
    _assert_valid_layout(c)


def test_the_fallback_atlas_on_its_own_has_no_overlaps():
    m = read_mesh(MESHES / "hand_faceted.obj")
    layout = normalise(chart_layout(m.vertices, m.faces))
    assert len(overlapping_pairs(layout)) == 0
    assert layout.min() >= 0 and layout.max() <= 1


def test_overlap_check_finds_overlaps_and_accepts_touching_triangles():
    square = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 1], [0, 1]]], dtype=float)
    assert len(overlapping_pairs(square)) == 0
    corner = np.array([[[0, 0], [1, 0], [0, 1]], [[1, 0], [2, 0], [1, 1]]], dtype=float)
    assert len(overlapping_pairs(corner)) == 0
    folded = np.array([[[0, 0], [1, 0], [0, 1]], [[0.2, 0.2], [0.6, 0.2], [0.2, 0.6]]], dtype=float)
    assert overlapping_pairs(folded).tolist() == [[0, 1]]
    flipped = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 0], [0.5, 0.5]]], dtype=float)
    assert len(overlapping_pairs(flipped)) == 1


def test_requested_methods_that_do_not_fit_the_mesh_are_refused(canvas):
    with pytest.raises(InputError, match="no texture coordinates"):
        MeshCanvas.open(MESHES / "hand_faceted.obj", uv="mesh")
    with pytest.raises(InputError, match="LSCM needs a disk"):
        MeshCanvas.open(MESHES / "plane_holes.obj", uv="lscm")
    with pytest.raises(InputError, match="uv must be one of"):
        MeshCanvas.open(MESHES / "hand_faceted.obj", uv="planar")
    assert canvas("cube_no_bottom.obj", "lscm").report["method"] == "lscm"


def test_quads_are_triangulated_and_seams_merged():
    m = read_mesh(MESHES / "spot_control_mesh.obj")
    assert len(m.faces) == 372 and len(m.vertices) == 188
    assert topology(m.faces, len(m.vertices)).is_closed
    faceted = read_mesh(
        MESHES / "hand_faceted.obj"
    )  # one normal per face: 19,200 vertices as loaded
    t = topology(faceted.faces, len(faceted.vertices))
    assert len(faceted.vertices) == 3202 and t.is_closed and t.components == 1 and t.euler == 2


def test_other_formats_and_several_components(tmp_path):
    import trimesh

    a = trimesh.creation.icosphere(subdivisions=2)
    b = trimesh.creation.icosphere(subdivisions=2)
    b.apply_translation([3, 0, 0])
    both = trimesh.util.concatenate([a, b])
    for suffix in (".ply", ".stl", ".off", ".glb"):
        path = tmp_path / f"two{suffix}"
        both.export(path)
        c = MeshCanvas.open(path, cache=False)
        assert len(c.faces) == len(both.faces)
        assert c.report["components"] == 2
        assert np.isclose(c.area, both.area)
        _assert_valid_layout(c)


def test_vertex_colours_and_textures_colour_the_objects(tmp_path):
    import trimesh
    from PIL import Image

    grid = trimesh.creation.box().subdivide().subdivide()
    colours = np.zeros((len(grid.vertices), 4), dtype=np.uint8)
    colours[:, 3] = 255
    colours[grid.vertices[:, 2] > 0, 0] = 255  # red on top, black below
    grid.visual.vertex_colors = colours
    grid.export(tmp_path / "box.ply")
    c = MeshCanvas.open(tmp_path / "box.ply", cache=False)
    u, v = _uniform_points(3000, seed=4)
    placed = c.place(u, v)
    ok = placed["valid"]
    top = ok & (placed["position"][:, 2] > 0.49)
    assert top.any() and np.allclose(placed["colour"][top], [1, 0, 0], atol=1e-5)
    assert c.feature_maps(32)["image"].max() > 0.29  # red's luminance is 0.299

    # a textured square: the top half of the image (v > 0.5) is white, the bottom black
    image = np.zeros((64, 64, 3), dtype=np.uint8)
    image[:32] = 255
    Image.fromarray(image).save(tmp_path / "tex.png")
    (tmp_path / "sq.mtl").write_text("newmtl m\nmap_Kd tex.png\n")
    lines = ["mtllib sq.mtl", "usemtl m"]
    k = 4
    for y in range(k + 1):
        for x in range(k + 1):
            lines.append(f"v {x / k} {y / k} 0")
            lines.append(f"vt {x / k} {y / k}")
    for y in range(k):
        for x in range(k):
            i = y * (k + 1) + x + 1
            lines.append(
                f"f {i}/{i} {i + 1}/{i + 1} {i + k + 2}/{i + k + 2} {i + k + 1}/{i + k + 1}"
            )
    (tmp_path / "sq.obj").write_text("\n".join(lines) + "\n")
    c = MeshCanvas.open(tmp_path / "sq.obj", cache=False)
    assert c.report["texture"] and c.report["method"] == "mesh"
    placed = c.place([0.5, 0.5], [0.9, 0.1])
    assert np.allclose(placed["colour"], [[1, 1, 1], [0, 0, 0]], atol=0.05)
    assert np.allclose(
        placed["position"][:, :2], [[0.5, 0.9], [0.5, 0.1]], atol=1e-6
    )  # u, v as stored
    img = c.feature_maps(16)["image"]
    assert img[14, 8] > 0.95 and img[1, 8] < 0.05  # row i is v = (i + 0.5)/n


# -- curvature -------------------------------------------------------------------------------
def test_gaussian_curvature_of_a_sphere_integrates_to_4_pi():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    k, boundary = gaussian_curvature(s.vertices, s.faces)
    assert not boundary.any()
    assert np.isclose((k * vertex_areas(s.vertices, s.faces)).sum(), 4 * np.pi)
    assert np.isclose(np.median(k), 1 / 4, rtol=0.02) and np.allclose(
        k, 1 / 4, rtol=0.2
    )  # K = 1/r²


def test_a_torus_has_both_signs_of_curvature():
    import trimesh

    t = trimesh.creation.torus(
        major_radius=1.0, minor_radius=0.3, major_sections=48, minor_sections=24
    )
    k, _ = gaussian_curvature(t.vertices, t.faces)
    assert 0.3 < (k < 0).mean() < 0.7 and (k > 0).any()
    assert abs(angle_deficit(t.vertices, t.faces).sum()) < 1e-8  # χ = 0


def test_cube_corners_carry_a_quarter_turn(canvas):
    m = read_mesh(MESHES / "cube_no_bottom.obj")
    deficit = angle_deficit(m.vertices, m.faces)
    interior = ~boundary_vertices(m.faces, len(m.vertices))
    corner = interior & np.isclose(deficit, np.pi / 2)
    assert corner.sum() == 4
    assert np.allclose(deficit[interior & ~corner], 0, atol=1e-9)
    lo, hi = m.vertices.min(0), m.vertices.max(0)
    assert np.all(np.isclose(m.vertices[corner], lo) | np.isclose(m.vertices[corner], hi))
    maps = canvas("cube_no_bottom.obj").feature_maps(64)
    assert maps["getHyperbolic"].max() == 0 and maps["getElliptical"].max() > 0.5


def test_curvature_maps_are_in_range_and_zero_outside_the_layout(canvas):
    c = canvas("hand_faceted.obj")
    maps = c.feature_maps(64)
    outside = ~c.layout_mask(64)
    assert outside.any()
    for name in ("getElliptical", "getHyperbolic"):
        m = maps[name]
        assert m.shape == (64, 64) and m.dtype == np.float32
        assert 0 <= m.min() and m.max() <= 1 and m.max() > 0.5
        assert (m[outside] == 0).all()
    assert (maps["image"] == 0.5).all()


# -- bad input -------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, content, message",
    [
        ("empty.obj", b"", "empty"),
        ("one.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", "1 usable triangle"),
        (
            "nan.obj",
            b"v 0 0 0\nv 1 0 0\nv nan 1 0\nv 0 0 1\nf 1 2 3\nf 1 3 4\nf 1 2 4\nf 2 3 4\n",
            "non-finite",
        ),
        ("garbage.ply", bytes(range(256)) * 8, ""),
        ("garbage.obj", bytes(range(256)) * 8, ""),
        ("points.obj", b"v 0 0 0\nv 1 0 0\n", "no triangles"),
        ("model.xyz", b"0 0 0\n", "unsupported mesh type"),
        ("missing.obj", None, "no such file"),
    ],
)
def test_bad_meshes_give_one_clear_line(tmp_path, name, content, message):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    with pytest.raises(InputError) as e:
        MeshCanvas.open(path, cache=False)
    text = str(e.value)
    assert "\n" not in text and str(path) in text and message in text


# -- cache -----------------------------------------------------------------------------------
def test_second_open_reads_the_cache_and_gives_identical_maps(tmp_path, monkeypatch):
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    mesh_module._memory.clear()
    first = MeshCanvas.open(MESHES / "plane_holes.obj")
    assert list((tmp_path / "cache" / "meshes").glob("*.npz"))
    mesh_module._memory.clear()  # as in a new process

    def no_preparation(*args, **kwargs):
        raise AssertionError("the second open prepared the mesh again instead of reading the cache")

    monkeypatch.setattr(mesh_module, "prepare", no_preparation)
    second = MeshCanvas.open(MESHES / "plane_holes.obj")
    for name, m in first.feature_maps(64).items():
        assert np.array_equal(m, second.feature_maps(64)[name])
    assert np.array_equal(first.layout, second.layout)
    assert first.report == second.report


def test_a_changed_file_is_prepared_again(tmp_path, monkeypatch):
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    path = tmp_path / "m.obj"
    path.write_bytes((MESHES / "cube_no_bottom.obj").read_bytes())
    a = MeshCanvas.open(path)
    path.write_bytes((MESHES / "hand_lowres.obj").read_bytes())
    b = MeshCanvas.open(path)
    assert len(a.faces) == 40 and len(b.faces) == 1602
    assert len(list((tmp_path / "cache" / "meshes").glob("*.npz"))) == 2


@pytest.mark.parametrize("mode", ["surface", "spherical"])
def test_a_canvas_reopened_from_memory_finds_what_the_one_before_derived(
    tmp_path, monkeypatch, mode
):
    # the search structures and per-face rows are made once per prepared mesh (for every n);
    # a canvas whose arrays the memory cache no longer holds (or never did) makes its own
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    mesh_module._memory.clear()
    rng = np.random.default_rng(3)
    u, v = rng.random(3000), rng.random(3000)
    first = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    placed = first.place(u.astype(np.float32), v.astype(np.float32))
    again = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    got = again.place(u.astype(np.float32), v.astype(np.float32))
    assert again._face_tables() is first._face_tables()
    if mode == "surface":
        assert again._surface_queries is first._surface_queries
    else:  # the same arrays in a dict of its own (what a canvas notes in it stays its own)
        mine, theirs = again._ray_queries(), first._ray_queries()
        assert mine is not theirs and mine["face"] is theirs["face"]
        assert again._planes is first._planes
    for name in placed:
        assert np.array_equal(got[name], placed[name], equal_nan=True)
    mesh_module._memory.clear()  # as in a new process
    fresh = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode)
    alone = MeshCanvas.open(MESHES / "hand_lowres.obj", placement=mode, cache=False)
    for c in (fresh, alone):
        again_placed = c.place(u.astype(np.float32), v.astype(np.float32))
        assert c._face_tables() is not first._face_tables()
        for name in placed:
            assert np.array_equal(again_placed[name], placed[name], equal_nan=True)
    assert not any(held is first._p for held, _ in mesh_module._derived.values())
    assert len(mesh_module._derived) <= mesh_module.DERIVED_CACHE


def test_cache_folder_defaults(monkeypatch, tmp_path):
    monkeypatch.delenv("ASSEMBLAGE_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert mesh_module.cache_dir() == tmp_path / "assemblage"
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "x"))
    assert mesh_module.cache_dir() == tmp_path / "x"


# -- command line ----------------------------------------------------------------------------
def test_cli_takes_a_mesh_input(tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    g = Genome.from_texts(EVERY_CELL).save(tmp_path / "g.json")
    runner = CliRunner()
    r = runner.invoke(
        app,
        [
            "visualize",
            str(g),
            "--input",
            str(MESHES / "hand_lowres.obj"),
            "--uv",
            "lscm",
            "--n",
            "32",
            "--out",
            str(tmp_path / "vis"),
        ],
    )
    assert r.exit_code == 0, r.output
    assert (tmp_path / "vis" / "sheet.png").exists()
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"solid x\nendsolid x\n")
    r = runner.invoke(
        app, ["visualize", str(g), "--input", str(bad), "--n", "32", "--out", str(tmp_path / "v2")]
    )
    assert r.exit_code == 1
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and "bad.stl" in r.output and "Traceback" not in r.output
    r = runner.invoke(
        app,
        [
            "visualize",
            str(g),
            "--input",
            str(MESHES / "hand_faceted.obj"),
            "--uv",
            "lscm",
            "--n",
            "32",
            "--out",
            str(tmp_path / "v3"),
        ],
    )
    assert r.exit_code == 1 and "LSCM needs a disk" in r.output


# -- coverage tables -------------------------------------------------------------------------
def _coverage_from_scratch(a, c, resolution=mesh_module.COVERAGE_RESOLUTION) -> float:
    """Surface coverage computed without any of the canvas' tables (the definition)."""
    from assemblage.footprint import footprints, rasterise

    world, uv_area = c._p["world_area"], c._p["uv_area"]
    density = np.where(uv_area > 0, world / np.where(uv_area > 0, uv_area, 1.0), 0.0)
    g = (np.arange(resolution) + 0.5) / resolution
    u, v = np.meshgrid(g, 1.0 - g)
    face, _ = c.locate(u, v)
    weight = np.where(face >= 0, density[np.maximum(face, 0)], 0.0)
    where, obj = c.layout_point(a.uv[:, 0], a.uv[:, 1])
    stretch = np.sqrt(uv_area[np.maximum(obj, 0)] / world[np.maximum(obj, 0)])
    half, round_ = footprints(a)
    mask, _ = rasterise(
        where, half * stretch[:, None], round_, a.angle, ((0, 0), (1, 1)), resolution
    )
    return float((mask.reshape(-1) * weight).sum() / weight.sum())


@pytest.mark.parametrize("placement", ["uv", "surface"])
def test_coverage_tables_are_prepared_and_give_the_coverage_of_the_definition(
    tmp_path, monkeypatch, placement
):
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    mesh_module._memory.clear()
    c = MeshCanvas.open(MESHES / "hand_closed.obj", placement=placement)
    assert "coverage_weight" in c._p  # part of the preparation, in the cache file too
    (cached,) = (tmp_path / "cache" / "meshes").glob("*.npz")
    with np.load(cached) as data:
        np.testing.assert_array_equal(data["coverage_weight"], c.coverage_weights())
    g = Genome.from_texts({**EVERY_CELL, "size": "+(0.2, *(0.6, x))", "x": "*(x, 0.9)"})
    a = assemble(g, c, ObjectLibrary.default(), n=40)
    b = assemble(Genome.from_texts(EVERY_CELL), c, ObjectLibrary.default(), n=24)
    assert a.coverage == pytest.approx(_coverage_from_scratch(a, c), abs=1e-12)
    # `a` was placed before `b`: its points are looked up again, to the same coverage
    assert c.coverage(a) == a.coverage and c.coverage(b) == b.coverage
    moved = assemble(g, c, ObjectLibrary.default(), n=40)
    moved.uv[:, 0] *= 0.5  # what `place` found no longer applies
    assert c.coverage(moved) == pytest.approx(_coverage_from_scratch(moved, c), abs=1e-12)
    assert c.coverage(a, 100) == pytest.approx(_coverage_from_scratch(a, c, 100), abs=1e-12)
    assert c.coverage_weights(100) is c.coverage_weights(100)


def test_a_cache_file_without_coverage_weights_still_gives_the_same_coverage(tmp_path, monkeypatch):
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    mesh_module._memory.clear()
    c = MeshCanvas.open(MESHES / "hand_closed.obj", placement="uv")
    a = assemble(Genome.from_texts(EVERY_CELL), c, ObjectLibrary.default(), n=32)
    (cached,) = (tmp_path / "cache" / "meshes").glob("*.npz")
    with np.load(cached) as data:
        older = {k: data[k] for k in data.files if k != "coverage_weight"}
    np.savez(cached, **older)  # as written before the weights were prepared
    mesh_module._memory.clear()
    again = MeshCanvas.open(MESHES / "hand_closed.obj", placement="uv")
    assert "coverage_weight" not in again._p or again._p is not c._p
    b = assemble(Genome.from_texts(EVERY_CELL), again, ObjectLibrary.default(), n=32)
    assert b.coverage == a.coverage
    np.testing.assert_array_equal(again.coverage_weights(), c.coverage_weights())


def test_locator_grids_of_any_fineness_locate_alike():
    from assemblage.canvas.locate import TriangleLocator

    c = MeshCanvas.open(MESHES / "spot_triangulated.obj", placement="uv")
    rng = np.random.default_rng(5)
    points = np.concatenate([rng.random((20000, 2)), c.layout[:500].mean(1), c.layout[:500, 0]])
    want = c.locator.locate(points)
    for cells in (1, 7, 64, 900):
        got = TriangleLocator(c.layout, cells=cells).locate(points)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])


def test_mesh_feature_maps_are_made_on_first_use_and_once(canvas):
    c = canvas("plane_holes.obj")
    maps = c.feature_maps(24)
    assert set(maps.deferred) == {"image", "getElliptical", "getHyperbolic"}
    image = maps["image"]
    assert set(maps.deferred) == {"getElliptical", "getHyperbolic"} and maps["image"] is image
    face, bary = c.lookup(*np.meshgrid((np.arange(24) + 0.5) / 24, (np.arange(24) + 0.5) / 24))
    inside = face >= 0
    want = np.einsum("kc,kc->k", bary, c._p["elliptical"][c.faces[np.maximum(face, 0)]])
    want = np.where(inside, np.clip(want, 0, 1), 0).astype(np.float32).reshape(24, 24)
    np.testing.assert_array_equal(maps["getElliptical"], want)
    assert maps["getHyperbolic"].shape == (24, 24) and maps.deferred == ()
    assert c.feature_maps(24) is maps


def _locate_one_by_one(locator, points):
    """The locator's choice made the long way: per point, every candidate of its cell tested,
    the deepest one containing it (within the tolerance) kept, the first of equals."""
    from assemblage.canvas.locate import TOLERANCE

    g, coefficients = locator.cells, locator._coefficients()
    face = np.full(len(points), -1)
    bary = np.zeros((len(points), 3))
    hits = np.zeros(len(points), dtype=np.int64)
    for k, p in enumerate(points):
        q = (p - locator.origin) / locator.extent * g
        if not np.isfinite(q).all():
            continue
        ix, iy = (min(int(np.floor(x)), g - 1) if np.floor(x) == g else np.floor(x) for x in q)
        if not (0 <= ix < g and 0 <= iy < g):
            continue
        cell = int(iy) * g + int(ix)
        best = None
        for t in locator.cell_tri[locator.cell_start[cell] : locator.cell_start[cell + 1]]:
            c = coefficients[:, t]
            dx, dy = p[0] - c[0], p[1] - c[1]
            l1, l2 = c[2] * dx + c[3] * dy, c[4] * dx + c[5] * dy
            l0 = 1.0 - l1 - l2
            depth = min(min(l0, l1), l2)
            if depth >= -TOLERANCE:
                hits[k] += 1
                if best is None or depth > best[0]:
                    best = (depth, t, (l0, l1, l2))
        if best is not None:
            face[k], bary[k] = best[1], best[2]
    return face, bary, hits


def test_the_locator_keeps_the_deepest_candidate_as_testing_each_point_alone_does():
    c = MeshCanvas.open(MESHES / "plane_holes.obj", placement="uv")
    rng = np.random.default_rng(8)
    tri = c.layout
    points = np.concatenate(
        [
            rng.uniform(-0.05, 1.05, (3000, 2)),
            tri[:300].reshape(-1, 2),  # corners: shared by several triangles (ties)
            (tri[:300, 0] + tri[:300, 1]) / 2,  # edge midpoints: two triangles at depth ~0
            [[np.nan, 0.5], [np.inf, 0.2], [1.0, 1.0], [0.0, 0.0]],
        ]
    )
    got = c.locator.locate(points, count=True)
    want = _locate_one_by_one(c.locator, points)
    for g, w in zip(got, want, strict=True):
        np.testing.assert_array_equal(g, w)
    assert (want[2] > 1).any() and (want[0] < 0).any()  # ties and misses were both tested


@pytest.mark.parametrize("mode", ["uv", "surface", "spherical"])
def test_place_valid_only_gives_the_rows_of_the_valid_points(mode):
    c = MeshCanvas.open(MESHES / "plane_holes.obj", placement=mode)
    rng = np.random.default_rng(3)
    u, v = rng.random(5000, dtype=np.float32), rng.random(5000, dtype=np.float32)
    every = c.place(u, v)
    only = c.place(u, v, valid_only=True)
    valid = every["valid"]
    np.testing.assert_array_equal(only["valid"], valid)
    assert mode != "uv" or not valid.all()
    for name in ("position", "normal", "tangent", "colour"):
        np.testing.assert_array_equal(only[name], every[name][valid])
