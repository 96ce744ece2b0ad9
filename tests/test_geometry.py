"""Triangle-mesh geometry: invariants of normals, areas, vertex normals and the edge graph."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from assemblage import geometry
from assemblage.canvas.meshio import read_mesh
from assemblage.library import primitive
from tests.paths import MESHES

DTYPES = [np.float32, np.float64]


def unit_cube():
    m = trimesh.creation.box(extents=(1, 1, 1))
    return m.vertices, m.faces


def disk(rings: int = 4, sections: int = 12):
    """A flat triangulated disk of radius 1 in the z = 0 plane, wound to face +z."""
    m = trimesh.creation.annulus(r_min=0.0, r_max=1.0, height=1.0, sections=sections)
    top = m.vertices[:, 2] > 0
    faces = m.faces[top[m.faces].all(axis=1)]
    used, inverse = np.unique(faces, return_inverse=True)
    v = m.vertices[used].copy()
    v[:, 2] = 0
    f = inverse.reshape(-1, 3)
    n = geometry.normals(geometry.triangles(v, f))
    f[n[:, 2] < 0] = f[n[:, 2] < 0][:, ::-1]
    return v, f


@pytest.mark.parametrize("dtype", DTYPES)
def test_unit_cube_has_area_6_and_axis_normals(dtype):
    v, f = unit_cube()
    t = geometry.triangles(v.astype(dtype), f)
    assert t.shape == (12, 3, 3) and t.dtype == dtype
    assert geometry.areas(t).dtype == dtype
    assert geometry.areas(t).sum() == pytest.approx(6.0, rel=1e-6)
    n = geometry.normals(t)
    assert n.dtype == dtype
    np.testing.assert_allclose(np.abs(n).max(axis=1), 1, atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-6)
    # Outward: a face's normal points away from the centre.
    assert (np.einsum("ij,ij->i", n, t.mean(axis=1)) > 0).all()


@pytest.mark.parametrize("name", ["cube", "sphere", "torus", "cone"])
@pytest.mark.parametrize("dtype", DTYPES)
def test_area_weighted_normals_of_a_closed_mesh_sum_to_zero(name, dtype):
    obj = primitive(name)
    t = geometry.triangles(obj.vertices.astype(dtype), obj.faces)
    total = geometry.area_normals(t).sum(axis=0)
    assert np.abs(total).max() < 1e-5 * geometry.areas(t).sum()
    np.testing.assert_allclose(
        np.linalg.norm(geometry.area_normals(t), axis=1), geometry.areas(t), rtol=1e-5
    )


def test_sphere_vertex_normals_point_outwards_and_match_the_radius():
    m = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    n = geometry.vertex_normals(m.vertices, m.faces)
    radial = m.vertices / np.linalg.norm(m.vertices, axis=1, keepdims=True)
    assert n.shape == m.vertices.shape
    assert np.einsum("ij,ij->i", n, radial).min() > 0.999
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)


def test_degenerate_triangles_have_zero_normals_and_a_lone_vertex_the_fallback():
    v = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [5, 5, 5]], float)
    f = np.array([[0, 1, 2], [0, 1, 3]])
    n = geometry.normals(geometry.triangles(v, f))
    np.testing.assert_array_equal(n[0], 0)
    np.testing.assert_allclose(n[1], [0, 0, 1])
    vn = geometry.vertex_normals(v, f, fallback=(1.0, 0.0, 0.0))
    np.testing.assert_allclose(vn[4], [1, 0, 0])
    np.testing.assert_allclose(vn[3], [0, 0, 1])


def test_vertex_areas_add_up_to_the_surface_area():
    obj = primitive("torus")
    va = geometry.vertex_areas(obj.vertices, obj.faces)
    assert va.shape == (len(obj.vertices),)
    assert va.sum() == pytest.approx(
        geometry.areas(geometry.triangles(obj.vertices, obj.faces)).sum()
    )


def test_edge_graph_of_a_closed_mesh_is_manifold_with_euler_2():
    obj = primitive("sphere")
    g = geometry.edge_graph(obj.faces, len(obj.vertices))
    assert (g.counts == 2).all() and not g.boundary.any()
    assert len(obj.vertices) - len(g.edges) + len(obj.faces) == 2
    assert (g.edges[:, 0] < g.edges[:, 1]).all()
    # Every half-edge's edge is made of its own two vertices.
    f = obj.faces.astype(np.int64)
    ends = np.sort(np.stack([f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)], axis=1), axis=1)
    np.testing.assert_array_equal(g.edges[g.face_edges.reshape(-1)], ends)
    pairs, shared = g.face_adjacency()
    assert len(pairs) == len(g.edges) == 3 * len(f) // 2
    for (a, b), e in zip(pairs[:50], shared[:50], strict=True):
        assert set(g.edges[e]) <= set(f[a]) & set(f[b])
    assert (g.edge_faces() >= 0).all()
    assert g.boundary_loop_count() == 0


def test_boundary_edges_of_an_open_disk_form_one_loop():
    v, f = disk()
    g = geometry.edge_graph(f, len(v))
    b = g.boundary_edges()
    assert len(b) == 12
    # A loop: each boundary vertex starts one boundary edge and ends one, all on the rim.
    assert sorted(b[:, 0]) == sorted(b[:, 1])
    np.testing.assert_allclose(np.linalg.norm(v[b[:, 0]], axis=1), 1)
    assert g.boundary_loop_count() == 1 == geometry.boundary_loop_count(f, len(v))
    # Directed as wound by their faces: the rim runs counter-clockwise seen from +z.
    turn = np.cross(v[b[:, 0]], v[b[:, 1]])[:, 2]
    assert (turn > 0).all()
    rim = geometry.boundary_vertices(f, len(v))
    assert rim.sum() == 12 and not rim[np.linalg.norm(v, axis=1) < 0.5].any()
    assert (g.edge_faces()[g.boundary, 1] == -1).all()


def test_boundary_loops_and_components_of_test_meshes():
    m = read_mesh(MESHES / "cube_no_bottom.obj")  # merged by position (the loader trap)
    assert geometry.boundary_loop_count(m.faces, len(m.vertices)) == 1
    two = np.concatenate([m.faces, m.faces + len(m.vertices)])
    assert geometry.boundary_loop_count(two) == 2
    labels = geometry.face_components(two)
    assert len(np.unique(labels)) == 2
    assert (labels[: len(m.faces)] == labels[0]).all()


def test_face_components_split_where_labels_differ():
    v, f = unit_cube()
    n = geometry.normals(geometry.triangles(v, f))
    side = np.argmax(np.abs(n) * [1, 2, 3] + (n > 0) * 10, axis=1)
    labels = geometry.face_components(f, side)
    assert len(np.unique(labels)) == 6
    assert len(np.unique(geometry.face_components(f))) == 1


def test_nonmanifold_edges_are_counted():
    f = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])
    g = geometry.edge_graph(f)
    assert g.nonmanifold.sum() == 1
    pairs, _ = g.face_adjacency(manifold_only=True)
    assert len(pairs) == 0
    assert len(g.face_adjacency()[0]) == 2
