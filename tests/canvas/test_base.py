"""The Canvas protocol, `CanvasInfo` and the one opener `open_canvas`."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from assemblage import InputError
from assemblage.canvas import Canvas, CanvasInfo, ImageCanvas, MeshCanvas, open_canvas
from assemblage.defaults import bundled_image
from tests.paths import MESHES


def test_open_canvas_picks_the_canvas_by_extension():
    image = open_canvas(bundled_image())
    mesh = open_canvas(MESHES / "spot_triangulated.obj", uv="mesh")
    assert isinstance(image, ImageCanvas) and isinstance(mesh, MeshCanvas)
    assert mesh.uv == "mesh" and mesh.report["method"] == "mesh"
    assert isinstance(image, Canvas) and isinstance(mesh, Canvas)  # both implement the protocol


@pytest.mark.parametrize(
    ("name", "words"),
    [
        ("missing.png", "no such file"),
        ("notes.txt", "unsupported image type"),
        ("gone.obj", "no such"),
    ],
)
def test_open_canvas_errors_name_the_file(tmp_path, name, words):
    if name == "notes.txt":
        (tmp_path / name).write_text("not an image")
    with pytest.raises(InputError, match=words) as caught:
        open_canvas(tmp_path / name)
    assert name in str(caught.value) and "\n" not in str(caught.value)


def test_open_canvas_refuses_a_bad_uv_option():
    with pytest.raises(InputError, match="uv must be one of"):
        open_canvas(MESHES / "spot_triangulated.obj", uv="sideways")


def test_info_describes_the_input_as_frozen_data():
    path = bundled_image()
    info = open_canvas(path).info
    assert info.kind == "image" and info.unit == 1.0 and info.source == str(path)
    assert info.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    w, h = info.extent
    assert max(w, h) == 1.0 and info.bounds == ((-w / 2, -h / 2, 0.0), (w / 2, h / 2, 0.0))
    with pytest.raises(AttributeError):
        info.kind = "mesh"  # frozen
    mesh = open_canvas(MESHES / "spot_triangulated.obj")
    m = mesh.info
    assert m.kind == "mesh" and m.uv == "auto" and m.uv_method == mesh.report["method"]
    assert m.unit == pytest.approx(mesh.unit) and len(m.sha256) == 64
    np.testing.assert_allclose(m.box[0], mesh.vertices.min(0))
    assert CanvasInfo.from_dict(m.to_dict()) == m


def test_a_canvas_from_arrays_has_no_source():
    info = ImageCanvas(np.zeros((4, 8, 3), np.float32)).info
    assert info.source is None and info.sha256 is None and info.extent == (1.0, 0.5)


def test_mesh_model_is_the_source_model():
    mesh = open_canvas(MESHES / "spot_triangulated.obj")
    vertices, faces = mesh.model()
    assert vertices.shape == (len(mesh.vertices), 3) and faces.shape == (len(mesh.faces), 3)
    assert faces.max() < len(vertices)
