"""The object library: primitives, user meshes, library files, colours."""

from __future__ import annotations

import json

import numpy as np
import pytest

from assemblage.library import (
    PRIMITIVES,
    LibraryError,
    ObjectLibrary,
    load_mesh,
    parse_colour,
    primitive,
)
from tests.paths import MESHES


@pytest.mark.parametrize("name", PRIMITIVES)
def test_primitives_fill_a_unit_box_centred_at_the_origin(name):
    o = primitive(name)
    lo, hi = o.vertices.min(0), o.vertices.max(0)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)
    assert float((hi - lo).max()) == pytest.approx(1.0)
    assert o.faces.dtype == np.int32 and o.vertices.dtype == np.float32
    assert o.primitive == name and o.colour is None


def test_default_library_is_the_papers():
    assert ObjectLibrary.default().names == ["cube", "sphere", "pyramid"]


def test_user_mesh_is_normalised(tmp_path):
    o = load_mesh(MESHES / "hand_faceted.obj")
    lo, hi = o.vertices.min(0), o.vertices.max(0)
    assert float((hi - lo).max()) == pytest.approx(1.0, abs=1e-6)
    np.testing.assert_allclose((lo + hi) / 2, 0, atol=1e-6)
    assert o.name == "hand_faceted" and o.sha256 and o.primitive is None
    assert len(o.vertices) == 3202  # split seam vertices merged back by position


def test_library_file_toml_and_json(tmp_path):
    (tmp_path / "shape.obj").write_bytes((MESHES / "cube_no_bottom.obj").read_bytes())
    toml = tmp_path / "lib.toml"
    toml.write_text(
        '[[objects]]\nprimitive = "torus"\ncolour = "#ff8000"\n\n'
        '[[objects]]\nmesh = "shape.obj"\nname = "open box"\n\n'
        '[[objects]]\nprimitive = "sphere"\ncolor = [0, 0.5, 1]\n'
    )
    lib = ObjectLibrary.load(toml)
    assert lib.names == ["torus", "open box", "sphere"]
    np.testing.assert_allclose(lib[0].colour, (1.0, 128 / 255, 0.0))
    assert lib[1].colour is None and lib[2].colour == (0.0, 0.5, 1.0)
    colours = lib.colours()
    assert np.isnan(colours[1]).all() and not np.isnan(colours[0]).any()
    js = tmp_path / "lib.json"
    js.write_text(
        json.dumps({"objects": [{"primitive": "cube"}, {"primitive": "cone", "colour": "#000000"}]})
    )
    assert ObjectLibrary.load(js).names == ["cube", "cone"]


@pytest.mark.parametrize(
    "content, suffix, words",
    [
        ("objects = []", ".toml", "non-empty list 'objects'"),
        ('[[objects]]\nprimitive = "dodecahedron"', ".toml", "unknown primitive 'dodecahedron'"),
        (
            '[[objects]]\nprimitive = "cube"\ncolour = "red"',
            ".toml",
            "colour 'red' is not '#rrggbb'",
        ),
        ('[[objects]]\nprimitive = "cube"\ncolour = [2, 0, 0]', ".toml", "values in [0, 1]"),
        ('[[objects]]\nmesh = "missing.obj"', ".toml", "missing.obj: no such file"),
        ('[[objects]]\nmesh = "notes.txt"', ".toml", "unsupported mesh type '.txt'"),
        ('[[objects]]\nprimitive = "cube"\nmesh = "a.obj"', ".toml", "exactly one of"),
        ('[[objects]]\nprimitive = "cube"\nshader = "x"', ".toml", "unknown key 'shader'"),
        ("[[objects]\n", ".toml", "not valid TOML"),
        ("{", ".json", "not valid JSON"),
        ("x", ".yaml", "library files are .toml or .json"),
    ],
)
def test_bad_library_files(tmp_path, content, suffix, words):
    p = tmp_path / f"lib{suffix}"
    p.write_text(content)
    with pytest.raises(LibraryError) as info:
        ObjectLibrary.load(p)
    assert words in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(
    "content, words",
    [
        (b"", "the file is empty"),
        (b"\x00\x01garbage\xff" * 10, "cannot read mesh|no triangles"),
        (b"v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "no usable triangles"),
    ],
)
def test_bad_user_meshes(tmp_path, content, words):
    p = tmp_path / "bad.obj"
    p.write_bytes(content)
    with pytest.raises(LibraryError, match=words):
        load_mesh(p)


def test_parse_colour():
    assert parse_colour("#FFFFFF") == (1.0, 1.0, 1.0)
    assert parse_colour([0.1, 0.2, 0.3]) == (0.1, 0.2, 0.3)
    with pytest.raises(LibraryError):
        parse_colour([True, 0, 0])


# -- the primitive registry ----------------------------------------------------------------------
def test_every_primitive_is_one_registry_entry():
    from assemblage.library import SHAPES
    from assemblage.render.povray import object_sdl

    assert PRIMITIVES == tuple(SHAPES)
    for name, shape in SHAPES.items():
        obj = primitive(name)
        assert obj.shape is shape
        sdl = object_sdl(obj)
        assert sdl == shape.sdl if shape.sdl else sdl.startswith("mesh2 {")
        assert obj.footprint[2] == shape.round


def test_adding_a_primitive_is_one_entry(monkeypatch):
    from assemblage import library
    from assemblage.render.povray import object_sdl
    from assemblage.render.preview import vertex_arrays

    def prism():
        v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [0, 1, 1]], float)
        f = [[0, 2, 1], [3, 4, 5], [0, 1, 4], [0, 4, 3], [1, 2, 5], [1, 5, 4], [2, 0, 3], [2, 3, 5]]
        return v, np.array(f)

    shapes = {**library.SHAPES, "prism": library.Primitive(prism)}
    monkeypatch.setattr(library, "SHAPES", shapes)
    obj = primitive("prism")
    assert obj.primitive == "prism" and np.ptp(obj.vertices, axis=0).max() == pytest.approx(1)
    assert object_sdl(obj).startswith("mesh2 {")
    assert library.proxy_mesh(obj)[1] is obj.faces
    data, index = vertex_arrays(obj)
    assert len(data) == 18 and index.shape == (8, 3)  # 3 + 3 + 4 vertices per flat side


def test_primitives_are_made_once_and_cannot_be_changed_through_a_library():
    from assemblage.library import _primitive_mesh, primitive

    a, b = primitive("cube"), primitive("cube", colour="#ff0000")
    np.testing.assert_array_equal(a.vertices, b.vertices)
    vertices, faces = _primitive_mesh("cube")
    assert not vertices.flags.writeable and not faces.flags.writeable
    with pytest.raises(ValueError):
        vertices[0, 0] = 5.0
