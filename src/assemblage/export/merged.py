"""Merged meshes (.obj, .ply, .stl): every instance baked into one triangle mesh, for fabrication.

The paper (§6) mills assemblages on a CNC machine; these files carry plain geometry that any
CAM or mesh tool opens. Each library object's vertices are transformed by all of its instances
at once (one einsum per object kind). Vertex colours go into PLY (`red green blue` uchar) and
OBJ (the common `v x y z r g b` extension, floats in [0, 1], read by Blender and MeshLab); STL
has no colours. Instances stay separate shells (no boolean union).

Merged meshes grow with objects × triangles per object (120k spheres of 1280 triangles would be
150M triangles), so sizes are checked before anything is built: above `WARN_TRIANGLES` an
`ExportSizeWarning` is issued; above `MAX_TRIANGLES` the export is refused unless `force=True`.
"""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import numpy as np

from assemblage import geometry
from assemblage.export.common import (
    ExportError,
    ExportSizeWarning,
    MeshTooLargeError,
    atomic_path,
    check_assemblage,
)

#: Above this many triangles a merged export warns (writing and opening the file gets slow).
WARN_TRIANGLES = 5_000_000
#: Above this many triangles a merged export is refused unless forced (memory: ~60 bytes each).
MAX_TRIANGLES = 20_000_000
#: Instances transformed per block (bounds the temporary memory of the einsum).
BLOCK_VERTICES = 4_000_000


def triangle_count(assemblage) -> int:
    """Triangles of the merged mesh: the sum over instances of their library object's faces."""
    per_kind = np.array([len(o.faces) for o in assemblage.library], dtype=np.int64)
    counts = np.bincount(assemblage.kind, minlength=len(per_kind))[: len(per_kind)]
    return int(counts @ per_kind)


def size_message(assemblage, *, force: bool = False) -> str | None:
    """The warning text for a large merged mesh (None when it is small).

    Raises
    ------
    MeshTooLargeError
        Above `MAX_TRIANGLES` unless `force`.
    """
    triangles = triangle_count(assemblage)
    if triangles > MAX_TRIANGLES and not force:
        raise MeshTooLargeError(
            f"the merged mesh would have {triangles:,} triangles, more than the limit of "
            f"{MAX_TRIANGLES:,} (use .glb or .usdc, fewer or simpler objects, "
            "or force it with --force)"
        )
    if triangles > WARN_TRIANGLES:
        return (
            f"the merged mesh has {triangles:,} triangles (over {WARN_TRIANGLES:,}): "
            "the file will be large and slow to open"
        )
    return None


def merged_mesh(assemblage, *, force: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All instances as one mesh, instances in the assemblage's order.

    Returns
    -------
    vertices : (V, 3) float32 world coordinates, V = Σ over instances of its object's vertices
    faces : (F, 3) int32 (int64 past 2³¹ vertices, reachable only with `force`)
    colours : (V, 3) uint8 sRGB, each instance's colour on all of its vertices
    """
    a = assemblage
    check_assemblage(a)
    message = size_message(a, force=force)
    if message:
        warnings.warn(message, ExportSizeWarning, stacklevel=3)
    library = a.library
    nv = np.array([len(o.vertices) for o in library], dtype=np.int64)
    nf = np.array([len(o.faces) for o in library], dtype=np.int64)
    # Each instance's first vertex and first face in the merged mesh, in instance order.
    v_start = np.zeros(len(a) + 1, dtype=np.int64)
    np.cumsum(nv[a.kind], out=v_start[1:])
    f_start = np.zeros(len(a) + 1, dtype=np.int64)
    np.cumsum(nf[a.kind], out=f_start[1:])
    vertices = np.zeros((int(v_start[-1]), 3), dtype=np.float32)
    index = np.int32 if v_start[-1] <= np.iinfo(np.int32).max else np.int64
    faces = np.zeros((int(f_start[-1]), 3), dtype=index)
    colours = np.zeros((int(v_start[-1]), 3), dtype=np.uint8)
    matrices = a.matrices()
    rgb = np.round(np.clip(a.colour, 0, 1) * 255).astype(np.uint8)
    for j, obj in enumerate(library):
        which = np.flatnonzero(a.kind == j)
        if not len(which):
            continue
        local = obj.vertices.astype(np.float32)
        offsets = np.arange(nv[j], dtype=np.int64)
        block = max(1, BLOCK_VERTICES // max(1, int(nv[j])))
        for s in range(0, len(which), block):
            idx = which[s : s + block]
            m = matrices[idx]
            world = np.einsum("kij,vj->kvi", m[:, :, :3], local) + m[:, None, :, 3]
            rows = (v_start[idx, None] + offsets).reshape(-1)
            vertices[rows] = world.reshape(-1, 3)
            colours[rows] = np.repeat(rgb[idx], nv[j], axis=0)
            frows = (f_start[idx, None] + np.arange(nf[j])).reshape(-1)
            faces[frows] = (obj.faces[None, :, :] + v_start[idx, None, None]).reshape(-1, 3)
    return vertices, faces, colours


def write_ply(assemblage, path: str | os.PathLike, *, force: bool = False) -> Path:
    """Binary little-endian PLY with per-vertex colours."""
    vertices, faces, colours = merged_mesh(assemblage, force=force)
    vertex = np.zeros(len(vertices), dtype=[("p", "<f4", 3), ("c", "u1", 3)])
    vertex["p"], vertex["c"] = vertices, colours
    face = np.zeros(len(faces), dtype=[("n", "u1"), ("i", "<i4", 3)])
    face["n"] = 3
    face["i"] = _int32(faces)
    header = (
        "ply\nformat binary_little_endian 1.0\ncomment made by assemblage\n"
        f"element vertex {len(vertices)}\nproperty float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        f"element face {len(faces)}\nproperty list uchar int vertex_indices\nend_header\n"
    ).encode("ascii")
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header)
        vertex.tofile(f)
        face.tofile(f)
    return path


def write_stl(assemblage, path: str | os.PathLike, *, force: bool = False) -> Path:
    """Binary STL (facet normals from the winding; no colours)."""
    vertices, faces, _ = merged_mesh(assemblage, force=force)
    tri = np.zeros(len(faces), dtype=[("n", "<f4", 3), ("v", "<f4", (3, 3)), ("attr", "<u2")])
    corners = geometry.triangles(vertices, faces)
    tri["n"] = geometry.normals(corners)
    tri["v"] = corners
    header = b"assemblage merged mesh".ljust(80, b" ")
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        f.write(header)
        f.write(np.uint32(len(faces)).tobytes())
        tri.tofile(f)
    return path


def write_obj(
    assemblage,
    path: str | os.PathLike,
    *,
    force: bool = False,
    colours: bool = True,
    chunk: int = 200_000,
) -> Path:
    """Wavefront OBJ, `v x y z r g b` (vertex colours, floats) unless `colours=False`."""
    vertices, faces, rgb = merged_mesh(assemblage, force=force)
    path = Path(path)
    with (
        atomic_path(path) as tmp,
        open(tmp, "w", encoding="ascii", newline="\n", buffering=1 << 20) as f,
    ):
        f.write(
            f"# assemblage merged mesh: {len(assemblage)} objects, "
            f"{len(vertices)} vertices, {len(faces)} faces\n"
        )
        if colours:
            data = np.concatenate([vertices.astype(np.float64), rgb / 255.0], axis=1)
            line = "v %.7g %.7g %.7g %.4g %.4g %.4g\n"
        else:
            data = vertices.astype(np.float64)
            line = "v %.7g %.7g %.7g\n"
        _write_rows(f, data, line, chunk)
        _write_rows(f, faces + 1, "f %d %d %d\n", chunk)
    return path


def _write_rows(f, data: np.ndarray, line: str, chunk: int) -> None:
    """Rows of `data` formatted by `line`, a block at a time (one C-level format call per block)."""
    for s in range(0, len(data), chunk):
        block = data[s : s + chunk]
        f.write((line * len(block)) % tuple(block.ravel().tolist()))


def _int32(faces: np.ndarray) -> np.ndarray:
    if len(faces) and faces.max() > np.iinfo(np.int32).max:
        raise ExportError("the merged mesh has more vertices than PLY's 32-bit indices can address")
    return faces.astype(np.int32)
