"""Reading a mesh file for a mesh canvas: triangles merged by position, with the file's own UVs,
texture and vertex colours carried per face corner.

The loader trap (DESIGN.md): trimesh splits vertices along UV seams and per-face normals (the
bunny's 3,301 vertices load as 19,794), so a loaded mesh is never watertight. Here the file's
per-vertex attributes are first moved onto face corners, and the vertices are then merged by
exact position; topology, curvature and parametrisation all work on that merged copy, whose faces
are in the same order as the corner arrays.
"""

from __future__ import annotations

import hashlib
import logging
import os
import re
import stat
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from assemblage import geometry
from assemblage.errors import InputError

#: Mesh file types read by trimesh.
SUFFIXES = {".obj", ".ply", ".stl", ".off", ".glb", ".gltf"}
#: Largest mesh file accepted, bytes, and largest triangle count.
MAX_BYTES = 512 * 1024 * 1024
MAX_FACES = 2_000_000
#: Largest side file (material library, texture, glTF buffer) a mesh may name, bytes.
MAX_SIDE_BYTES = 256 * 1024 * 1024
#: Fewest usable triangles a canvas accepts (a tetrahedron's worth).
MIN_FACES = 4


@dataclass(eq=False)
class SurfaceMesh:
    """A mesh merged by position, with per-corner attributes in face order.

    vertices : (v, 3) float64 — positions in the file's own frame and units
    faces : (f, 3) int64 — triangles of the merged mesh, every vertex referenced
    tex_uv : (f, 3, 2) float64 or None — the file's own texture coordinates at each corner
    corner_colour : (f, 3, 3) float32 in [0, 1] or None — vertex (or face) colours at each corner
    texture : (H, W, 3) uint8 or None — the base colour image, row 0 at the top (v = 1)
    notes : what cleaning did, for the preparation report
    """

    vertices: np.ndarray
    faces: np.ndarray
    tex_uv: np.ndarray | None = None
    corner_colour: np.ndarray | None = None
    texture: np.ndarray | None = None
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class Topology:
    """Counts of a merged mesh: connected components, boundary loops, edges used by more than two
    triangles, and the Euler characteristic V − E + F."""

    components: int
    boundary_loops: int
    nonmanifold_edges: int
    euler: int

    @property
    def is_disk(self) -> bool:
        """One component, edge-manifold, one boundary loop, χ = 1: what free-boundary LSCM needs."""
        return (
            self.components == 1
            and self.nonmanifold_edges == 0
            and self.boundary_loops == 1
            and self.euler == 1
        )

    @property
    def is_closed(self) -> bool:
        return self.boundary_loops == 0

    def describe(self) -> str:
        kind = (
            "disk"
            if self.is_disk
            else ("closed" if self.is_closed else f"{self.boundary_loops} boundary loops")
        )
        return f"{kind}, {self.components} component(s), Euler characteristic {self.euler}"


def content_hash(path: Path) -> str:
    """sha256 of the mesh file and of the files it names (OBJ mtllib, texture maps, glTF URIs).

    Side files are read through `SideFiles`: only regular files inside the mesh's folder, each at
    most `MAX_SIDE_BYTES`; a missing one counts as missing, a refused one is an InputError.
    """
    data = path.read_bytes()
    digest = hashlib.sha256(data)
    side = SideFiles(path)
    for name in _sidecars(path, data, side):
        digest.update(Path(name.replace("\\", "/")).name.encode())
        content = side.read(name)
        digest.update(b"(missing)" if content is None else content)
    side.raise_refused()
    return digest.hexdigest()


class SideFiles:
    """The files a mesh file names beside itself, read safely and at most once each.

    A name is looked up inside the mesh's folder (after resolving links); a name that leads
    outside it is tried by its last component inside the folder, as trimesh does. Only regular
    files of at most `MAX_SIDE_BYTES` are read: a named pipe, a device (`/dev/zero`), a folder or
    a larger file is refused, and `raise_refused` reports the first refusal as one line.
    """

    def __init__(self, mesh_path: Path):
        self.mesh_path = Path(mesh_path)
        self.folder = self.mesh_path.resolve().parent
        self._read: dict[str, bytes | None] = {}
        self.refused: list[str] = []

    def read(self, name: str) -> bytes | None:
        """The bytes of side file `name`, or None where it is missing or refused."""
        name = name.strip()
        if name not in self._read:
            self._read[name] = self._read_once(name)
        return self._read[name]

    def _read_once(self, name: str) -> bytes | None:
        for candidate in (name, name.replace("\\", "/").rsplit("/", 1)[-1]):
            if not candidate or "\0" in candidate:
                continue
            try:
                target = (self.folder / candidate).resolve()
            except (OSError, RuntimeError, ValueError):
                continue
            if not target.is_relative_to(self.folder):
                continue
            try:
                info = os.stat(target)
            except (OSError, ValueError):
                continue
            if not stat.S_ISREG(info.st_mode):
                self.refused.append(f"{name!r} is not a regular file")
                return None
            if info.st_size > MAX_SIDE_BYTES:
                self.refused.append(
                    f"{name!r} has {info.st_size:,} bytes, more than the limit of "
                    f"{MAX_SIDE_BYTES:,}"
                )
                return None
            try:
                with open(target, "rb") as f:
                    data = f.read(MAX_SIDE_BYTES + 1)
            except OSError:
                return None
            if len(data) > MAX_SIDE_BYTES:
                self.refused.append(f"{name!r} is larger than the limit of {MAX_SIDE_BYTES:,}")
                return None
            return data
        return None

    def raise_refused(self) -> None:
        if self.refused:
            raise InputError(f"{self.mesh_path}: side file {self.refused[0]}")

    def resolver(self):
        """This reader as a trimesh resolver (missing and refused files raise FileNotFoundError)."""
        from trimesh.resolvers import Resolver

        side = self

        class _Resolver(Resolver):
            def __init__(self):
                self.file_name = side.mesh_path.name
                self.file_path = str(side.mesh_path)

            def get(self, key):
                data = side.read(str(key))
                if data is None:
                    raise FileNotFoundError(
                        f"side file {str(key)[:80]!r} is missing or outside the mesh's folder"
                    )
                return data

            def write(self, name, data):
                raise PermissionError("reading a mesh writes no files")

            def namespaced(self, namespace):
                return self

            def keys(self):
                return iter(())

        return _Resolver()


def check_file(path: Path) -> None:
    """Raise InputError unless `path` is an existing mesh file of a supported type and size."""
    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise InputError(
            f"{path}: unsupported mesh type {suffix or '(no extension)'!r} "
            f"(expected one of {', '.join(sorted(SUFFIXES))})"
        )
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a mesh file")
    if not path.is_file():
        raise InputError(f"{path}: not a regular file")
    size = path.stat().st_size
    if size == 0:
        raise InputError(f"{path}: the file is empty")
    if size > MAX_BYTES:
        raise InputError(f"{path}: {size:,} bytes is larger than the limit of {MAX_BYTES:,}")


def read_triangles(path: str | os.PathLike):
    """The triangles of a mesh file as trimesh reads them, checked for size and consistency:
    (the loaded trimesh object, vertices (v, 3) float64, faces (f, 3) int64)."""
    path = Path(path)
    check_file(path)
    loaded = _load(path)
    vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(loaded, "faces", np.zeros((0, 3))), dtype=np.int64)
    if faces.ndim != 2 or faces.shape[0] == 0 or faces.shape[1] != 3:
        raise InputError(f"{path}: the file has no triangles")
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise InputError(f"{path}: the vertices are not points of three coordinates")
    if faces.shape[0] > MAX_FACES:
        raise InputError(
            f"{path}: {faces.shape[0]:,} triangles is more than the limit of {MAX_FACES:,}"
        )
    if faces.min() < 0 or faces.max() >= len(vertices):
        raise InputError(f"{path}: faces refer to vertices that do not exist")
    return loaded, vertices, faces


def read_mesh(path: str | os.PathLike) -> SurfaceMesh:
    """Read a mesh file (OBJ, PLY, STL, OFF, GLB, glTF) into a `SurfaceMesh`.

    Polygons are triangulated by trimesh; faces with a repeated vertex, zero area, or the same
    three vertices as an earlier face are dropped, as are unreferenced vertices (noted in
    `notes`). Vertices that faces use must be finite.

    Raises
    ------
    InputError
        One line naming the file and what is wrong with it.
    """
    path = Path(path)
    loaded, vertices, faces = read_triangles(path)
    bad = ~np.isfinite(vertices).all(axis=1)
    used_bad = np.flatnonzero(bad & (np.bincount(faces.ravel(), minlength=len(vertices)) > 0))
    if used_bad.size:
        raise InputError(
            f"{path}: vertex {used_bad[0] + 1} has a non-finite coordinate "
            f"({', '.join(str(c) for c in vertices[used_bad[0]])}); "
            f"{used_bad.size} such vertices in all"
        )
    notes: list[str] = []
    tex_uv, texture = _texture(loaded, len(vertices), faces, notes)
    colour = _colours(loaded, len(vertices), faces)
    return clean(
        vertices,
        faces,
        tex_uv=tex_uv,
        corner_colour=colour,
        texture=texture,
        label=str(path),
        notes=notes,
    )


def clean(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    tex_uv=None,
    corner_colour=None,
    texture=None,
    label: str = "mesh",
    notes: list[str] | None = None,
) -> SurfaceMesh:
    """Merge vertices by exact position and drop degenerate, duplicate and unused elements.

    `tex_uv` (f, 3, 2) and `corner_colour` (f, 3, 3) are per corner of `faces` and are kept in
    step with the faces that remain.
    """
    notes = [] if notes is None else notes
    v = np.asarray(vertices, dtype=np.float64) + 0.0  # -0.0 → 0.0, so equal positions merge
    f = np.asarray(faces, dtype=np.int64)
    merged_v, inverse = np.unique(v, axis=0, return_inverse=True)
    f = inverse.reshape(-1)[f]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    keep &= geometry.areas(geometry.triangles(merged_v, f)) > 0
    degenerate = int((~keep).sum())
    _, first = np.unique(np.sort(f, axis=1), axis=0, return_index=True)
    unique = np.zeros(len(f), dtype=bool)
    unique[first] = True
    duplicate = int((keep & ~unique).sum())
    keep &= unique
    if degenerate:
        notes.append(f"dropped {degenerate:,} degenerate triangle(s)")
    if duplicate:
        notes.append(f"dropped {duplicate:,} duplicate triangle(s)")
    f = f[keep]
    if tex_uv is not None:
        tex_uv = tex_uv[keep]
    if corner_colour is not None:
        corner_colour = corner_colour[keep]
    if len(f) < MIN_FACES:
        have = f"{len(f)} usable triangle" + ("" if len(f) == 1 else "s")
        raise InputError(f"{label}: the mesh has {have}; a mesh canvas needs at least {MIN_FACES}")
    used, reindex = np.unique(f, return_inverse=True)
    unused = len(merged_v) - len(used)
    if unused:
        notes.append(f"dropped {unused:,} unreferenced vertex(es) after merging by position")
    merged_v = merged_v[used]
    f = reindex.reshape(-1, 3)
    extent = merged_v.max(0) - merged_v.min(0)
    if not float(extent.max()) > 0:
        raise InputError(f"{label}: the mesh has no extent")
    return SurfaceMesh(merged_v, f, tex_uv, corner_colour, texture, notes)


def topology(faces: np.ndarray, n_vertices: int) -> Topology:
    """Components, boundary loops, non-manifold edges and Euler characteristic of a merged mesh."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    g = geometry.edge_graph(faces, n_vertices)
    a, b = g.edges[:, 0], g.edges[:, 1]
    graph = coo_matrix((np.ones(len(a)), (a, b)), shape=(n_vertices, n_vertices))
    components = connected_components(graph, directed=False)[0]
    return Topology(
        int(components),
        g.boundary_loop_count(),
        int(g.nonmanifold.sum()),
        int(n_vertices - len(g.edges) + len(faces)),
    )


# -- trimesh ---------------------------------------------------------------------------------
def _load(path: Path):
    import trimesh

    logging.getLogger("trimesh").setLevel(logging.ERROR)
    side = SideFiles(path)
    try:
        loaded = trimesh.load(
            str(path),
            file_type=path.suffix.lower().lstrip("."),
            force="mesh",
            process=False,
            resolver=side.resolver(),
        )
    except (ImportError, UnicodeError):  # trimesh's text decoding of binary garbage
        raise InputError(
            f"{path}: cannot read mesh (not a valid {path.suffix.lower()} file: "
            "its bytes are not text)"
        ) from None
    except Exception as e:  # trimesh raises many kinds on malformed files
        reason = str(e).splitlines()[0].strip() if str(e).strip() else type(e).__name__
        if len(reason) > 120:
            reason = reason[:117] + "..."
        raise InputError(f"{path}: cannot read mesh ({reason})") from None
    side.raise_refused()
    return loaded


def _texture(loaded, n_vertices: int, faces: np.ndarray, notes: list[str]):
    """(tex_uv (f, 3, 2) or None, texture (H, W, 3) uint8 or None) from trimesh's TextureVisuals."""
    visual = getattr(loaded, "visual", None)
    if getattr(visual, "kind", None) != "texture":
        return None, None
    uv = getattr(visual, "uv", None)
    if uv is None or len(uv) != n_vertices:
        return None, None
    uv = np.asarray(uv, dtype=np.float64)[:, :2]
    corner = uv[faces]
    if not np.isfinite(corner).all():
        notes.append("ignored the file's texture coordinates (some are not finite)")
        return None, None
    texture = None
    material = getattr(visual, "material", None)
    image = getattr(material, "image", None) or getattr(material, "baseColorTexture", None)
    if image is not None:
        try:
            rgb = np.asarray(image.convert("RGB"), dtype=np.uint8)
        except Exception:
            rgb = None
        # trimesh gives a material without a texture a 2×2 image of one colour: not a texture
        if rgb is not None and not (
            rgb.shape[0] <= 2 and rgb.shape[1] <= 2 and (rgb == rgb[0, 0]).all()
        ):
            texture = np.ascontiguousarray(rgb)
    return corner, texture


def _colours(loaded, n_vertices: int, faces: np.ndarray):
    """(f, 3, 3) float32 corner colours from vertex or face colours, or None."""
    visual = getattr(loaded, "visual", None)
    kind = getattr(visual, "kind", None)
    if kind == "vertex":
        c = np.asarray(visual.vertex_colors, dtype=np.float32)[:, :3] / 255.0
        if len(c) == n_vertices:
            return c[faces]
    if kind == "face":
        c = np.asarray(visual.face_colors, dtype=np.float32)[:, :3] / 255.0
        if len(c) == len(faces):
            return np.repeat(c[:, None, :], 3, axis=1)
    return None


_MTLLIB = re.compile(rb"^\s*mtllib\s+(.+?)\s*$", re.M)
_MAP = re.compile(rb"^\s*map_\w+\s+(?:-\S+\s+\S+\s+)*(.+?)\s*$", re.M)
_URI = re.compile(rb'"uri"\s*:\s*"([^"]+)"')


def _sidecars(path: Path, data: bytes, side: SideFiles) -> list[str]:
    """Names of the files a mesh file refers to (their content is part of the cache key)."""
    out: list[str] = []
    suffix = path.suffix.lower()
    if suffix == ".obj":
        for m in _MTLLIB.finditer(data):
            mtl = m.group(1).decode("utf-8", "replace")
            out.append(mtl)
            text = side.read(mtl)
            if text is None:
                continue
            folder = mtl.replace("\\", "/").rpartition("/")[0]
            base = folder + "/" if folder else ""
            out += [base + t.group(1).decode("utf-8", "replace") for t in _MAP.finditer(text)]
    elif suffix == ".gltf":
        out += [
            u.group(1).decode("utf-8", "replace")
            for u in _URI.finditer(data)
            if not u.group(1).startswith(b"data:")
        ]
    return out
