"""How objects are shaded, the same in every renderer and export: crease normals, sRGB, key light.

The preview rasteriser, the POV-Ray writer and the glTF / USD exports all take their per-vertex
normals from `shading_mesh`, their colour conversion from `srgb_to_linear` / `linear_to_srgb`
and (for the renderers) their key light from `key_light`, so one object looks alike in a
preview, a POV-Ray render and a viewer that opens the export.

Crease normals follow the rule of modelling tools (Blender's "auto smooth"): an edge between two
faces whose normals differ by more than `CREASE_DEGREES` is sharp; around each vertex the
corners between sharp edges (a "fan") share one normal, the area-weighted mean of their faces'
normals. The default of 50° keeps every edge of the cube (90°), pyramid (78°), tetrahedron and
octahedron (≥ 70°) and the hexagonal proxies (60°) sharp, and smooths the icosahedral sphere
proxy (42°), the 12- and 32-sided cylinders and cones (≤ 30°), the torus and scanned user meshes
(the bundled hand and cow scans have 2 % and 0.3 % of their edges above 50°, but 14 % and 2 %
above 35°: a lower angle shades a scan faceted). No primitive has a dihedral angle near 50°,
so rounding never flips an edge.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from assemblage import geometry

if TYPE_CHECKING:
    from assemblage.render.camera import Camera

#: Faces whose normals differ by more than this (degrees) meet at a sharp edge.
CREASE_DEGREES = 50.0

#: Colour values converted at a time (a million colours' whole-array temporaries stream through
#: memory at every step; 96k values' stay in a core's cache).
COLOUR_CHUNK = 98304

#: The linear → sRGB transfer function in GLSL (`c` linear in [0, 1]); see `linear_to_srgb`.
LINEAR_TO_SRGB_GLSL = "mix(c * 12.92, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(0.0031308, c))"


# -- colour ----------------------------------------------------------------------------------------
def srgb_to_linear(rgb) -> np.ndarray:
    """sRGB-encoded colours in [0, 1] → linear light (what glTF, USD and the shaders use).

    Parameters
    ----------
    rgb : (..., 3) float, clipped to [0, 1].

    Returns
    -------
    (..., 3) float32.
    """
    rgb = np.asarray(rgb, dtype=np.float32)
    flat = rgb.reshape(-1)
    out = np.empty(flat.shape, np.float32)
    for start in range(0, flat.size, COLOUR_CHUNK):  # each chunk's temporaries stay in cache
        part = slice(start, start + COLOUR_CHUNK)
        c = np.clip(flat[part], 0.0, 1.0)
        high = c + np.float32(0.055)
        high /= np.float32(1.055)
        high **= np.float32(2.4)
        low = c <= 0.04045
        np.divide(c, np.float32(12.92), out=high, where=low)
        out[part] = high
    return out.reshape(rgb.shape)


def linear_to_srgb(linear) -> np.ndarray:
    """Linear light in [0, 1] → sRGB encoding: (..., 3) float32 (the inverse of `srgb_to_linear`;
    the preview's fragment shader does the same, `LINEAR_TO_SRGB_GLSL`)."""
    c = np.clip(np.asarray(linear, dtype=np.float32), 0.0, 1.0)
    low = c * np.float32(12.92)
    high = np.float32(1.055) * c ** np.float32(1 / 2.4) - np.float32(0.055)
    return np.where(c < 0.0031308, low, high).astype(np.float32)


# -- normals ---------------------------------------------------------------------------------------
def _fans(faces: np.ndarray, unit: np.ndarray, n_vertices: int, crease_degrees: float):
    """Fan label of every corner (3F,) int: corners of one vertex joined across smooth edges."""
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components

    nf = len(faces)
    g = geometry.edge_graph(faces, n_vertices)
    h1, h2 = g.half_edge_pairs(manifold_only=True)
    smooth = np.einsum("ij,ij->i", unit[h1 // 3], unit[h2 // 3]) >= np.cos(
        np.radians(crease_degrees)
    )
    h1, h2 = h1[smooth], h2[smooth]

    def ends(h):
        """(corner at the edge's lower vertex id, corner at its higher) of half-edges h."""
        nxt = h - h % 3 + (h % 3 + 1) % 3  # h = 3·face + k runs from corner h to the next
        return np.where(g.forward[h], h, nxt), np.where(g.forward[h], nxt, h)

    # Across a smooth edge, the two faces' corners at the same vertex are joined.
    (lo1, hi1), (lo2, hi2) = ends(h1), ends(h2)
    a, b = np.r_[lo1, hi1], np.r_[lo2, hi2]
    graph = sparse.coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(3 * nf, 3 * nf))
    return connected_components(graph, directed=False)[1]


def shading_mesh(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    crease_degrees: float = CREASE_DEGREES,
    normals: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A mesh split along its sharp edges, with the vertex normals that shade it.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int, wound counter-clockwise seen from outside.
    crease_degrees : faces whose normals differ by more than this meet at a sharp edge.
    normals : (V, 3) float exact unit normals of the surface the mesh stands for (a sphere's are
        its positions); given, the mesh is not split and these are used.

    Returns
    -------
    vertices : (W, 3) float32 — a vertex per fan (corners of one vertex between sharp edges).
    normals : (W, 3) float32 unit — the area-weighted mean normal of the fan's faces (the face
        normal where they cancel out).
    faces : (F, 3) uint32 into the new vertices, in the order of `faces`.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    if normals is not None:
        n = geometry.unit(np.asarray(normals, dtype=np.float64))
        return v.astype(np.float32), n.astype(np.float32), f.astype(np.uint32)
    t = geometry.triangles(v, f)
    area_normal = geometry.cross(t)  # length 2 · area: only its direction and ratios matter
    unit = geometry.normals(t)
    label = _fans(f, unit, len(v), crease_degrees)
    # New vertex ids in first-seen order of the corners.
    _, first, new_id = np.unique(label, return_index=True, return_inverse=True)
    order = np.argsort(first, kind="stable")
    rank = np.zeros_like(order)
    rank[order] = np.arange(len(order))
    first, new_id = first[order], rank[new_id.reshape(-1)]
    summed = np.zeros((len(first), 3))
    np.add.at(summed, new_id, np.repeat(area_normal, 3, axis=0))
    out = geometry.unit(summed, unit[first // 3])
    return (
        v[f.reshape(-1)[first]].astype(np.float32),
        out.astype(np.float32),
        new_id.reshape(-1, 3).astype(np.uint32),
    )


def object_mesh(obj, vertices=None, faces=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The shading mesh (`shading_mesh`) of a library object, or of its proxy (`vertices`,
    `faces`): with the exact normals of a primitive that has them (a sphere), else creased."""
    v = obj.vertices if vertices is None else vertices
    f = obj.faces if faces is None else faces
    shape = obj.shape
    exact = shape.normals(v) if shape is not None and shape.normals is not None else None
    return shading_mesh(v, f, normals=exact)


def crease_normals(
    vertices: np.ndarray, faces: np.ndarray, *, crease_degrees: float = CREASE_DEGREES
) -> np.ndarray:
    """(F, 3, 3) float32 unit normal at each triangle corner (see `shading_mesh`): flat across the
    faces of a cube, round on a sphere."""
    _, n, f = shading_mesh(vertices, faces, crease_degrees=crease_degrees)
    return n[f]


# -- light -----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Lighting:
    """Lights of the scene: a key light near the camera, from above left, plus ambient.

    The key light's intensity is set so that surfaces facing the camera receive
    `ambient + key · cos θ = brightness`: at 1 their colours come out as in the source image.
    """

    ambient: float = 0.2
    brightness: float = 1.0
    #: (right, up) offset of the key light from the camera's line of sight, in view units.
    key_offset: tuple[float, float] = (-0.25, 0.3)
    shadows: bool = True


def key_light(camera: Camera, aspect: float, lighting: Lighting) -> tuple[np.ndarray, float]:
    """Where the key light stands and how bright it is, for a view of `aspect` (width / height).

    The light stands behind the camera at least one view span from the target, offset by
    `lighting.key_offset` (in spans) to the right and up, so its direction relative to the camera
    is the same whatever the scene's size.

    Returns
    -------
    position : (3,) float world coordinates;  intensity : float (linear).
    """
    r, u, fwd = camera.basis()
    target = np.asarray(camera.target)
    distance = float(np.linalg.norm(target - np.asarray(camera.position)))
    w, h = camera.view_size(aspect, distance)
    span = max(w, h)
    dx, dy = lighting.key_offset
    key = target - fwd * max(distance, span) + r * dx * span * 2 + u * dy * span * 2
    cos = float(np.dot(-fwd, (key - target) / np.linalg.norm(key - target)))
    intensity = max(lighting.brightness - lighting.ambient, 0.0) / max(cos, 0.1)
    return key, intensity
