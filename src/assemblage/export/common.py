"""What every exporter shares: errors, quaternions from frames, colour encoding, shading normals."""

from __future__ import annotations

import os

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from assemblage import fileio
from assemblage.errors import ExportError
from assemblage.errors import ExportSizeWarning as ExportSizeWarning  # re-exported
from assemblage.errors import MeshTooLargeError as MeshTooLargeError  # re-exported

#: Faces whose normals differ by more than this are shaded with a sharp edge between them.
CREASE_DEGREES = 35.0


def check_assemblage(assemblage) -> None:
    """Refuse what no format can hold: kinds outside the library, non-finite numbers.

    Raises
    ------
    ExportError
        Naming the array and how many objects are affected.
    """
    a = assemblage
    k = len(a.library)
    if len(a) and (a.kind.min() < 0 or a.kind.max() >= k):
        raise ExportError(
            f"the assemblage refers to object kinds outside its library of {k} objects"
        )
    for name in ("position", "normal", "tangent", "angle", "scale", "colour"):
        values = getattr(a, name)
        bad = ~np.isfinite(values).all(axis=tuple(range(1, values.ndim)))
        if bad.any():
            raise ExportError(
                f"{int(bad.sum()):,} of {len(a):,} objects have a non-finite {name} "
                f"(first: object {int(np.flatnonzero(bad)[0])}); nothing was written"
            )


def quaternions(frames: np.ndarray) -> np.ndarray:
    """Unit quaternions (x, y, z, w) of rotation matrices, vectorised (Shepperd's method).

    Parameters
    ----------
    frames : (k, 3, 3) float — rotations whose columns are the local axes in the world.

    Returns
    -------
    (k, 4) float32, w >= 0 (the sign is a free choice; this one is reproducible).
    """
    m = np.asarray(frames, dtype=np.float64)
    m00, m11, m22 = m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]
    # Four candidates 4·q_i², one per component; take the largest for numerical stability.
    cand = np.stack(
        [1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], axis=1
    )
    best = np.argmax(cand, axis=1)
    big = cand[np.arange(len(m)), best]  # 4·q_best²; each row below is 4·q_best·q, normalised after
    zy, yz = m[:, 2, 1], m[:, 1, 2]
    xz, zx = m[:, 0, 2], m[:, 2, 0]
    yx, xy = m[:, 1, 0], m[:, 0, 1]
    q = np.zeros((len(m), 4))
    rows = [
        (big, yx + xy, xz + zx, zy - yz),  # x largest
        (yx + xy, big, zy + yz, xz - zx),  # y largest
        (xz + zx, zy + yz, big, yx - xy),  # z largest
        (zy - yz, xz - zx, yx - xy, big),  # w largest
    ]
    for i, comps in enumerate(rows):
        sel = best == i
        if sel.any():
            q[sel] = np.stack([c[sel] for c in comps], axis=1)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[q[:, 3] < 0] *= -1
    return q.astype(np.float32)


def srgb_to_linear(rgb: np.ndarray) -> np.ndarray:
    """(…, 3) sRGB-encoded colours in [0, 1] → linear light (what glTF and USD colours are)."""
    c = np.clip(np.asarray(rgb, dtype=np.float32), 0.0, 1.0)
    low = c / np.float32(12.92)
    high = ((c + np.float32(0.055)) / np.float32(1.055)) ** np.float32(2.4)
    return np.where(c <= 0.04045, low, high).astype(np.float32)


def shading_geometry(
    vertices: np.ndarray, faces: np.ndarray, crease_degrees: float = CREASE_DEGREES
):
    """A mesh split along its sharp edges, with vertex normals that shade it as it is meant to look.

    Corners of one vertex share a normal when their faces are joined, around that vertex, by edges
    whose dihedral angle is at most `crease_degrees` (a cube keeps its hard edges; a sphere is
    smooth). The normal is the area-weighted mean of those faces' normals.

    Parameters
    ----------
    vertices : (v, 3) float
    faces : (f, 3) int

    Returns
    -------
    vertices : (w, 3) float32, normals : (w, 3) float32 unit, faces : (f, 3) uint32
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    nf = len(f)
    cross = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])  # length = 2 · area
    unit = cross / np.maximum(np.linalg.norm(cross, axis=1, keepdims=True), 1e-30)
    # Half-edges: corner c = 3·face + k runs to corner 3·face + (k+1) % 3.
    corner = np.arange(3 * nf).reshape(nf, 3)
    c0 = corner.reshape(-1)
    c1 = corner[:, [1, 2, 0]].reshape(-1)
    va, vb = f.reshape(-1)[c0], f.reshape(-1)[c1]
    lo_first = va < vb
    lo_corner = np.where(lo_first, c0, c1)  # the half-edge's corner at its lower vertex id
    hi_corner = np.where(lo_first, c1, c0)
    key = np.minimum(va, vb) * (len(v) + 1) + np.maximum(va, vb)
    order = np.argsort(key, kind="stable")
    key_sorted = key[order]
    # Manifold edges: exactly two half-edges share the key.
    starts = np.flatnonzero(np.r_[True, key_sorted[1:] != key_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(key_sorted)])
    pair = starts[counts == 2]
    h1, h2 = order[pair], order[pair + 1]
    f1, f2 = h1 // 3, h2 // 3
    cos_limit = np.cos(np.radians(crease_degrees))
    smooth = np.einsum("ij,ij->i", unit[f1], unit[f2]) >= cos_limit
    h1, h2 = h1[smooth], h2[smooth]
    a = np.r_[lo_corner[h1], hi_corner[h1]]
    b = np.r_[lo_corner[h2], hi_corner[h2]]
    graph = sparse.coo_matrix((np.ones(len(a), dtype=np.int8), (a, b)), shape=(3 * nf, 3 * nf))
    _, label = connected_components(graph, directed=False)
    # Compact labels to new vertex ids in first-seen order.
    _, first, new_id = np.unique(label, return_index=True, return_inverse=True)
    source_vertex = f.reshape(-1)[first]
    normals = np.zeros((len(first), 3))
    np.add.at(normals, new_id, np.repeat(cross, 3, axis=0))
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    fallback = unit[first // 3]
    normals = np.where(length > 1e-20, normals / np.maximum(length, 1e-30), fallback)
    return (
        v[source_vertex].astype(np.float32),
        normals.astype(np.float32),
        new_id.reshape(nf, 3).astype(np.uint32),
    )


def instance_order(kind: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Instances grouped by kind: (order (n,) int, starts (k + 1,) int) with kind[order] sorted and
    kind j's instances at order[starts[j]:starts[j + 1]]."""
    order = np.argsort(kind, kind="stable")
    starts = np.zeros(k + 1, dtype=np.int64)
    np.cumsum(np.bincount(kind, minlength=k), out=starts[1:])
    return order, starts


def atomic_path(path: str | os.PathLike):
    """Yield a temporary path beside `path` (same suffix) that replaces `path` on success."""
    return fileio.atomic_path(path, error=ExportError)
