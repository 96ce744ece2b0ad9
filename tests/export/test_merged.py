"""Merged meshes: every instance baked in, reloaded by trimesh; size warnings and refusals."""

from __future__ import annotations

import logging

import numpy as np
import pytest
import trimesh

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.export import ExportSizeWarning, MeshTooLargeError, export, merged
from assemblage.library import ObjectLibrary
from tests.export.conftest import GENOME, general_assemblage

logging.getLogger("trimesh").setLevel(logging.ERROR)


@pytest.fixture(scope="module")
def small(spot_library):
    """30 objects with general frames, a third of them the spot mesh (keeps file reloads fast)."""
    return general_assemblage(spot_library, 30, rng=1)


@pytest.fixture(scope="module")
def small_planar():
    return assemble(
        Genome.from_texts(GENOME), ImageCanvas.open(bundled_image()), ObjectLibrary.default(), n=12
    )


def expected_counts(a) -> tuple[int, int]:
    nv = np.array([len(o.vertices) for o in a.library])
    nf = np.array([len(o.faces) for o in a.library])
    return int(nv[a.kind].sum()), int(nf[a.kind].sum())


def test_merged_vertices_are_each_instance_transformed(general):
    vertices, faces, colours = merged.merged_mesh(general)
    assert (len(vertices), len(faces)) == expected_counts(general)
    m = general.matrices().astype(np.float64)
    start = 0
    for i, kind in enumerate(general.kind):
        local = general.library[kind].vertices.astype(np.float64)
        block = vertices[start : start + len(local)]
        np.testing.assert_allclose(block, local @ m[i, :, :3].T + m[i, :, 3], atol=1e-5)
        assert (colours[start : start + len(local)] == np.round(general.colour[i] * 255)).all()
        start += len(local)
    assert faces.min() == 0 and faces.max() == len(vertices) - 1


@pytest.mark.parametrize("suffix", [".ply", ".obj"])
def test_reloads_with_vertex_colours(suffix, small, tmp_path):
    path = export(small, tmp_path / f"a{suffix}")
    mesh = trimesh.load(path, process=False, force="mesh")
    v, f = expected_counts(small)
    assert (len(mesh.vertices), len(mesh.faces)) == (v, f)
    vertices, faces, colours = merged.merged_mesh(small)
    np.testing.assert_allclose(mesh.vertices, vertices, atol=1e-5)
    np.testing.assert_array_equal(mesh.faces, faces)
    got = np.asarray(mesh.visual.vertex_colors)[:, :3].astype(int)
    assert np.abs(got - colours).max() <= 1


def test_stl_reloads_with_every_triangle(small_planar, tmp_path):
    path = export(small_planar, tmp_path / "a.stl")
    mesh = trimesh.load(path, process=False, force="mesh")
    vertices, faces, _ = merged.merged_mesh(small_planar)
    assert len(mesh.faces) == len(faces) == expected_counts(small_planar)[1]
    np.testing.assert_allclose(mesh.triangles, vertices[faces], atol=1e-6)
    # The facet normals follow the winding.
    np.testing.assert_allclose(
        mesh.face_normals, trimesh.triangles.normals(vertices[faces])[0], atol=1e-5
    )


def test_warns_above_the_size_limit_and_refuses_far_above(small_planar, tmp_path, monkeypatch):
    planar = small_planar
    triangles = merged.triangle_count(planar)
    assert triangles == expected_counts(planar)[1]
    monkeypatch.setattr(merged, "WARN_TRIANGLES", triangles - 1)
    with pytest.warns(ExportSizeWarning, match=f"{triangles:,} triangles"):
        export(planar, tmp_path / "a.ply")
    monkeypatch.setattr(merged, "MAX_TRIANGLES", triangles - 1)
    with pytest.raises(MeshTooLargeError, match="--force"):
        export(planar, tmp_path / "b.ply")
    assert not (tmp_path / "b.ply").exists()
    with pytest.warns(ExportSizeWarning):
        export(planar, tmp_path / "b.ply", force=True)
    assert (tmp_path / "b.ply").stat().st_size > 0
