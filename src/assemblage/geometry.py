"""Triangle-mesh geometry: normals, areas, the edge graph, vertex normals — pure NumPy functions.

Every function takes plain arrays: `triangles : (n, 3, 3) float` corner positions, or a mesh as
`vertices : (V, 3) float` and `faces : (F, 3) int`. Results are computed in the floating dtype
of the input (float32 stays float32, float64 stays float64; integer input is computed in float64),
so a caller chooses its precision by the array it passes. Faces are wound counter-clockwise seen
from outside: a triangle's normal is (b − a) × (c − a).

The edge graph works on indices only: a mesh split along UV seams or per-face normals (what
loaders return) has boundaries along every seam, so build it on a copy merged by position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Vectors shorter than this are degenerate (no direction) in `unit`.
TINY = 1e-12


def _float(a) -> np.ndarray:
    a = np.asarray(a)
    return a if a.dtype in (np.float32, np.float64) else a.astype(np.float64)


def triangles(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Corner positions of each face.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int

    Returns
    -------
    (F, 3, 3) float, in the vertices' dtype (float64 for integer vertices).
    """
    return _float(vertices)[np.asarray(faces)]


def cross(triangles: np.ndarray) -> np.ndarray:
    """(b − a) × (c − a) of each triangle: its normal scaled to twice its area.

    Parameters
    ----------
    triangles : (n, 3, 3) float

    Returns
    -------
    (n, 3) float, in the input's dtype.
    """
    t = _float(triangles)
    return np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])


def area_normals(triangles: np.ndarray) -> np.ndarray:
    """Area-weighted normals: each triangle's normal scaled to its area, (n, 3) float.

    Their sum over a closed mesh is the zero vector (the divergence theorem).
    """
    return cross(triangles) / 2


def areas(triangles: np.ndarray) -> np.ndarray:
    """Area of each triangle: (n,) float, in the input's dtype."""
    return np.linalg.norm(cross(triangles), axis=1) / 2


def unit(vectors: np.ndarray, fallback: np.ndarray | None = None) -> np.ndarray:
    """Rows of `vectors` (n, 3) scaled to length 1; `fallback` rows (n, 3) or (3,), or zeros,
    where a row is shorter than `TINY` (degenerate)."""
    v = _float(vectors)
    length = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = length > TINY
    out = v / np.where(ok, length, 1.0)
    if fallback is None:
        return np.where(ok, out, 0.0).astype(v.dtype, copy=False)
    return np.where(ok, out, fallback).astype(v.dtype, copy=False)


def normals(triangles: np.ndarray) -> np.ndarray:
    """Unit normal of each triangle: (n, 3) float in the input's dtype; (0, 0, 0) for a triangle
    without area."""
    return unit(cross(triangles))


def vertex_normals(
    vertices: np.ndarray, faces: np.ndarray, *, fallback=(0.0, 0.0, 1.0)
) -> np.ndarray:
    """Unit vertex normals: the area-weighted mean of the normals of the faces around a vertex.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    fallback : (3,) the normal of a vertex whose faces cancel out or that has none.

    Returns
    -------
    (V, 3) float, in the vertices' dtype; on a closed convex mesh they point outwards.
    """
    v = _float(vertices)
    f = np.asarray(faces)
    c = cross(v[f])
    out = np.zeros_like(v)
    for k in range(3):
        np.add.at(out, f[:, k], c)
    return unit(out, np.broadcast_to(np.asarray(fallback, v.dtype), out.shape))


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Barycentric area of each vertex (a third of each adjacent triangle): (V,) float64."""
    third = np.repeat(areas(triangles(vertices, faces)).astype(np.float64) / 3.0, 3)
    return np.bincount(np.asarray(faces).reshape(-1), weights=third, minlength=len(vertices))


# -- the edge graph ------------------------------------------------------------------------------
@dataclass(frozen=True)
class EdgeGraph:
    """The edges of a triangle mesh and the faces on them.

    Half-edge `h = 3·face + k` runs from corner k of the face to corner (k + 1) mod 3.

    edges : (E, 2) int64 unique undirected edges, lower vertex id first, sorted.
    face_edges : (F, 3) int64 — the edge of each half-edge (`edges[face_edges[f, k]]`).
    counts : (E,) int64 — how many faces use each edge (1: boundary, 2: manifold, > 2: not).
    order : (3F,) int64 — half-edges sorted by edge: those of edge e are
        `order[starts[e]:starts[e] + counts[e]]`, in face order.
    starts : (E,) int64
    forward : (3F,) bool — the half-edge runs from the edge's lower vertex id to its higher.
    """

    edges: np.ndarray
    face_edges: np.ndarray
    counts: np.ndarray
    order: np.ndarray
    starts: np.ndarray
    forward: np.ndarray

    @property
    def boundary(self) -> np.ndarray:
        """(E,) bool: edges used by exactly one face."""
        return self.counts == 1

    @property
    def nonmanifold(self) -> np.ndarray:
        """(E,) bool: edges used by more than two faces."""
        return self.counts > 2

    def edge_faces(self) -> np.ndarray:
        """(E, 2) int64: the first two faces on each edge, −1 where an edge has only one."""
        first = self.order[self.starts] // 3
        second = np.where(
            self.counts > 1, self.order[np.minimum(self.starts + 1, len(self.order) - 1)] // 3, -1
        )
        return np.stack([first, second], axis=1)

    def face_adjacency(self, *, manifold_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Pairs of faces that share an edge: ((m, 2) int64 faces, (m,) int64 the shared edge).
        An edge used by more than two faces joins them in a chain (enough for
        connectivity) unless `manifold_only`, which keeps only edges of exactly two faces."""
        h1, h2 = self.half_edge_pairs(manifold_only=manifold_only)
        return np.stack([h1 // 3, h2 // 3], axis=1), self.face_edges.reshape(-1)[h1]

    def half_edge_pairs(self, *, manifold_only: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Consecutive half-edges (h1, h2) (m,) int64 of one edge (see `face_adjacency`)."""
        key = self.face_edges.reshape(-1)[self.order]
        same = key[1:] == key[:-1]
        if manifold_only:
            same &= self.counts[key[1:]] == 2
        return self.order[:-1][same], self.order[1:][same]

    def boundary_loop_count(self) -> int:
        """Connected pieces of the graph of boundary edges (0 for a closed mesh)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        ends = self.edges[self.boundary]
        if not len(ends):
            return 0
        nodes, idx = np.unique(ends.reshape(-1), return_inverse=True)
        idx = idx.reshape(-1, 2)
        m = len(nodes)
        graph = coo_matrix((np.ones(len(idx)), (idx[:, 0], idx[:, 1])), shape=(m, m))
        return int(connected_components(graph, directed=False)[0])

    def boundary_edges(self) -> np.ndarray:
        """(b, 2) int64 boundary edges, directed as their face winds them."""
        h = self.order[self.starts[self.boundary]]
        lo_hi = self.edges[self.face_edges.reshape(-1)[h]]
        return np.where(self.forward[h, None], lo_hi, lo_hi[:, ::-1])


def edge_graph(faces: np.ndarray, n_vertices: int | None = None) -> EdgeGraph:
    """The edge graph of a triangle mesh.

    Parameters
    ----------
    faces : (F, 3) int
    n_vertices : V (default: the largest index + 1).

    Returns
    -------
    EdgeGraph
    """
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    nv = int(n_vertices) if n_vertices is not None else (int(f.max()) + 1 if f.size else 0)
    a = f.reshape(-1)
    b = f[:, [1, 2, 0]].reshape(-1)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (nv + 1) + hi
    unique, first, inverse, counts = np.unique(
        key, return_index=True, return_inverse=True, return_counts=True
    )
    order = np.argsort(inverse, kind="stable")
    starts = np.zeros(len(unique), dtype=np.int64)
    np.cumsum(counts[:-1], out=starts[1:])
    edges = np.stack([lo[first], hi[first]], axis=1)
    return EdgeGraph(edges, inverse.reshape(-1, 3), counts.astype(np.int64), order, starts, a < b)


def boundary_vertices(faces: np.ndarray, n_vertices: int) -> np.ndarray:
    """(V,) bool: vertices on an edge used by exactly one triangle."""
    g = edge_graph(faces, n_vertices)
    out = np.zeros(n_vertices, dtype=bool)
    out[g.edges[g.boundary].reshape(-1)] = True
    return out


def boundary_loop_count(faces: np.ndarray, n_vertices: int | None = None) -> int:
    """Number of boundary loops: connected pieces of the graph of boundary edges (0: closed)."""
    return edge_graph(faces, n_vertices).boundary_loop_count()


def face_components(faces: np.ndarray, joined: np.ndarray | None = None) -> np.ndarray:
    """Connected component of each face through shared edges: (F,) int labels.

    joined : optional (F,) labels; two faces are joined only where their labels are equal.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    nf = len(faces)
    pairs, _ = edge_graph(faces).face_adjacency()
    a, b = pairs[:, 0], pairs[:, 1]
    if joined is not None:
        keep = joined[a] == joined[b]
        a, b = a[keep], b[keep]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(nf, nf))
    return connected_components(graph, directed=False)[1]
