"""The object library: primitives and user meshes, in type order, each in a unit bounding box.

Every object is a triangle mesh normalised so that its bounding box is centred at the origin and
its longest side is 1; its up axis (+z) is aligned with the surface normal when placed. Objects
that POV-Ray has as native shapes say so (`primitive`), so scenes can use them instead of meshes.
"""

from __future__ import annotations

import functools
import hashlib
import json
import os
import re
import weakref
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assemblage import geometry
from assemblage.errors import InputError, LibraryError
from assemblage.fileio import read_text, toml

#: The paper's default library.
DEFAULT_NAMES = ("cube", "sphere", "pyramid")
#: Torus proportions inside its unit box: major radius + minor radius = 0.5.
TORUS_MAJOR, TORUS_MINOR = 0.35, 0.15

_HEX = re.compile(r"^#?([0-9a-fA-F]{6})$")


@dataclass(frozen=True, eq=False)
class LibraryObject:
    """One object of the library.

    name : a label for people (never written into scene files unescaped).
    vertices : (v, 3) float32, bounding box centred at the origin, longest side 1.
    faces : (f, 3) int32 triangles.
    primitive : the primitive's name, or None for a user mesh.
    colour : (3,) float in [0, 1], or None to take colours from the canvas.
    source : the mesh file a user object came from.
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    primitive: str | None = None
    colour: tuple[float, float, float] | None = None
    source: str | None = None
    sha256: str | None = None

    @property
    def shape(self) -> Primitive | None:
        """The primitive's entry in `SHAPES` (None for a user mesh)."""
        return SHAPES.get(self.primitive) if self.primitive else None

    @property
    def footprint(self) -> tuple[float, float, bool]:
        """Half extents (hx, hy) of the object seen along its up axis, and whether it is round."""
        lo, hi = self.vertices.min(0), self.vertices.max(0)
        round_ = self.shape is not None and self.shape.round
        return float(hi[0] - lo[0]) / 2, float(hi[1] - lo[1]) / 2, round_

    def to_dict(self) -> dict:
        d: dict[str, Any] = {"name": self.name}
        if self.primitive:
            d["primitive"] = self.primitive
        else:
            d["mesh"] = self.source
            d["sha256"] = self.sha256
        if self.colour is not None:
            d["colour"] = colour_to_hex(self.colour)
        return d


@dataclass(frozen=True, eq=False)
class ObjectLibrary:
    """The objects an assemblage is built from, in type order (type chromosome T picks
    `min(floor(T·K), K−1)` of K objects)."""

    objects: tuple[LibraryObject, ...] = field(default_factory=tuple)

    def __post_init__(self):
        object.__setattr__(self, "objects", tuple(self.objects))
        if not self.objects:
            raise LibraryError("an object library needs at least one object")

    def __len__(self) -> int:
        return len(self.objects)

    def __getitem__(self, i: int) -> LibraryObject:
        return self.objects[i]

    def __iter__(self):
        return iter(self.objects)

    @property
    def names(self) -> list[str]:
        return [o.name for o in self.objects]

    def colours(self) -> np.ndarray:
        """(K, 3) float32 fixed colours, NaN where an object takes the canvas colour."""
        out = np.full((len(self), 3), np.nan, dtype=np.float32)
        for i, o in enumerate(self.objects):
            if o.colour is not None:
                out[i] = o.colour
        return out

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def default(cls) -> ObjectLibrary:
        """The paper's library: cube, sphere, pyramid."""
        return cls.from_names(DEFAULT_NAMES)

    @classmethod
    def from_names(cls, names: Sequence[str]) -> ObjectLibrary:
        """Primitives by name, in that type order."""
        return cls(tuple(primitive(n) for n in names))

    @classmethod
    def load(cls, path: str | os.PathLike) -> ObjectLibrary:
        """Read a library file (TOML or JSON): a list `objects` of entries, in type order.

        Each entry has `primitive = "cube"` or `mesh = "file.obj"` (relative to the library file),
        and optionally `name` and `colour` (`"#rrggbb"` or `[r, g, b]` in [0, 1]).
        """
        path = Path(path)
        if not path.is_file():
            raise LibraryError(f"{path}: no such library file")
        text = read_text(path, "library file", error=LibraryError)
        suffix = path.suffix.lower()
        try:
            if suffix == ".toml":
                doc = toml().loads(text)
            elif suffix == ".json":
                doc = json.loads(text)
            else:
                raise LibraryError(
                    f"{path}: library files are .toml or .json, not {suffix or 'no extension'!r}"
                )
        except LibraryError:
            raise
        except json.JSONDecodeError as e:
            raise LibraryError(
                f"{path}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})"
            ) from None
        except Exception as e:  # tomllib.TOMLDecodeError
            raise LibraryError(f"{path}: not valid TOML ({str(e).splitlines()[0]})") from None
        entries = doc.get("objects") if isinstance(doc, dict) else None
        if not isinstance(entries, list) or not entries:
            raise LibraryError(
                f"{path}: expected a non-empty list 'objects' "
                '(e.g. [[objects]] primitive = "cube")'
            )
        objects = []
        for k, entry in enumerate(entries):
            try:
                objects.append(_entry(entry, path.parent))
            except LibraryError as e:
                raise LibraryError(f"{path}: object {k + 1}: {e}") from None
        return cls(tuple(objects))

    def to_dict(self) -> dict:
        return {"objects": [o.to_dict() for o in self.objects]}


def primitive(name: str, *, colour=None) -> LibraryObject:
    """A primitive by name (see SHAPES), normalised to the unit box."""
    key = str(name).strip().lower()
    if key not in SHAPES:
        raise LibraryError(f"unknown primitive {name!r} (expected one of {', '.join(SHAPES)})")
    vertices, faces = _primitive_mesh(key)
    return LibraryObject(
        key,
        vertices,
        faces,
        primitive=key,
        colour=parse_colour(colour) if colour is not None else None,
    )


@functools.cache
def _primitive_mesh(key: str) -> tuple[np.ndarray, np.ndarray]:
    """A primitive's normalised (vertices, faces), made once per process (read-only arrays):
    trimesh's processing and winding fix cost 35–100 ms per shape, paid by every library."""
    import trimesh

    vertices, faces = SHAPES[key].mesh()
    mesh = trimesh.Trimesh(vertices, faces, process=True)
    mesh.fix_normals()  # consistent outward winding
    vertices, faces = normalise(mesh.vertices, mesh.faces)
    vertices, faces = np.array(vertices), np.array(faces)
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return vertices, faces


def load_mesh(path: str | os.PathLike, *, name: str | None = None, colour=None) -> LibraryObject:
    """A user mesh (OBJ, PLY, STL, GLB/glTF, OFF) as a library object, scaled into the unit box."""
    from assemblage.canvas.meshio import read_triangles

    path = Path(path)
    try:
        _, vertices, faces = read_triangles(path)
    except InputError as e:
        raise LibraryError(str(e)) from None
    vertices, faces = normalise(vertices, faces, source=str(path))
    return LibraryObject(
        name or path.stem,
        vertices,
        faces,
        colour=parse_colour(colour) if colour is not None else None,
        source=str(path),
        sha256=hashlib.sha256(path.read_bytes()).hexdigest(),
    )


def normalise(
    vertices: np.ndarray, faces: np.ndarray, *, source: str = "mesh"
) -> tuple[np.ndarray, np.ndarray]:
    """Centre the bounding box at the origin and scale its longest side to 1; drop degenerate and
    non-finite triangles and unreferenced vertices."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    finite = np.isfinite(v).all(axis=1)
    f = f[finite[f].all(axis=1)]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    if len(f):
        f = f[geometry.areas(geometry.triangles(v, f)) > 0]
    if not len(f):
        raise LibraryError(
            f"{source}: the mesh has no usable triangles (all degenerate or not finite)"
        )
    used, inverse = np.unique(f, return_inverse=True)
    v = v[used]
    f = inverse.reshape(-1, 3)
    # Merge vertices that share a position (loaders split them along seams and normals).
    v, merged = np.unique(v, axis=0, return_inverse=True)
    f = merged.reshape(-1)[f]
    lo, hi = v.min(0), v.max(0)
    extent = float((hi - lo).max())
    if not extent > 0:
        raise LibraryError(f"{source}: the mesh has no extent")
    v = (v - (lo + hi) / 2) / extent
    return v.astype(np.float32), f.astype(np.int32)


def parse_colour(value) -> tuple[float, float, float]:
    """`"#rrggbb"` or `[r, g, b]` in [0, 1] -> (r, g, b) floats."""
    if isinstance(value, str):
        m = _HEX.match(value.strip())
        if not m:
            raise LibraryError(f"colour {value!r} is not '#rrggbb'")
        h = m.group(1)
        return tuple(int(h[i : i + 2], 16) / 255.0 for i in (0, 2, 4))  # type: ignore[return-value]
    if (
        isinstance(value, (list, tuple))
        and len(value) == 3
        and all(isinstance(c, (int, float)) and not isinstance(c, bool) for c in value)
    ):
        if all(0.0 <= float(c) <= 1.0 for c in value):
            return tuple(float(c) for c in value)  # type: ignore[return-value]
    raise LibraryError(f"colour {value!r} must be '#rrggbb' or [r, g, b] with values in [0, 1]")


def colour_to_hex(colour) -> str:
    return "#" + "".join(f"{int(round(float(c) * 255)):02x}" for c in colour)


def _entry(entry: Any, base: Path) -> LibraryObject:
    if not isinstance(entry, dict):
        raise LibraryError("expected a table with 'primitive' or 'mesh'")
    unknown = set(entry) - {"primitive", "mesh", "name", "colour", "color"}
    if unknown:
        raise LibraryError(
            f"unknown key {sorted(unknown)[0]!r} (expected primitive, mesh, name, colour)"
        )
    colour = entry.get("colour", entry.get("color"))
    name = entry.get("name")
    if name is not None and not isinstance(name, str):
        raise LibraryError("'name' must be text")
    if ("primitive" in entry) == ("mesh" in entry):
        raise LibraryError("give exactly one of 'primitive' or 'mesh'")
    if "primitive" in entry:
        obj = primitive(entry["primitive"], colour=colour)
        return (
            obj
            if name is None
            else LibraryObject(name, obj.vertices, obj.faces, obj.primitive, obj.colour)
        )
    mesh = entry["mesh"]
    if not isinstance(mesh, str) or not mesh:
        raise LibraryError("'mesh' must be a file name")
    return load_mesh(mesh_path(base, mesh), name=name, colour=colour)


def mesh_path(base: Path, name: str) -> Path:
    """The file a library entry's `mesh = name` means: a path relative to the library file's
    folder `base` that stays inside it (after resolving links), else a LibraryError."""
    if Path(name).is_absolute() or "\0" in name:
        raise LibraryError(f"mesh {name[:80]!r} must be relative to the library file's folder")
    root = Path(base).resolve()
    path = (root / name).resolve()
    if not path.is_relative_to(root):
        raise LibraryError(f"mesh {name[:80]!r} leads outside the library file's folder")
    return base / name


# -- primitive meshes (before normalisation; +z is up) ----------------------------------------
def _cube():
    import trimesh.creation

    m = trimesh.creation.box(extents=(1, 1, 1))
    return m.vertices, m.faces


def _sphere():
    import trimesh.creation

    m = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    return m.vertices, m.faces


def _pyramid():
    v = np.array(
        [[-0.5, -0.5, -0.5], [0.5, -0.5, -0.5], [0.5, 0.5, -0.5], [-0.5, 0.5, -0.5], [0, 0, 0.5]]
    )
    f = np.array([[0, 2, 1], [0, 3, 2], [0, 1, 4], [1, 2, 4], [2, 3, 4], [3, 0, 4]])
    return v, f


def _cylinder():
    import trimesh.creation

    m = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=32)
    return m.vertices, m.faces


def _cone():
    import trimesh.creation

    m = trimesh.creation.cone(radius=0.5, height=1.0, sections=32)
    return m.vertices - [0, 0, 0.5], m.faces


def _torus():
    import trimesh.creation

    m = trimesh.creation.torus(
        major_radius=TORUS_MAJOR, minor_radius=TORUS_MINOR, major_sections=48, minor_sections=16
    )
    return m.vertices, m.faces


def _tetrahedron():
    v = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=float)
    f = np.array([[0, 1, 2], [0, 3, 1], [0, 2, 3], [1, 3, 2]])
    return v, f


def _octahedron():
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=float)
    f = np.array(
        [[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]]
    )
    return v, f


# Low-polygon proxies of the round primitives (previews), for a triangle budget.
def _sphere_proxy(faces: int):
    """An icosahedron of 20 triangles, or an octahedron of 8 below that budget, sized to the
    sphere's mean silhouette."""
    import trimesh.creation

    if faces >= 20:
        m = trimesh.creation.icosahedron()
        v, f = m.vertices, m.faces
    else:
        v, f = _octahedron()
    v = v / np.linalg.norm(v, axis=1, keepdims=True)
    # Equal mean silhouette to the r = 0.5 sphere (Cauchy: mean projected area = area / 4).
    v = v * np.sqrt(np.pi * 0.25 / (geometry.areas(geometry.triangles(v, f)).sum() / 4))
    return v, f


def _cylinder_proxy(faces: int):
    import trimesh.creation

    m = trimesh.creation.cylinder(radius=0.5, height=1.0, sections=12 if faces >= 48 else 6)
    return m.vertices, m.faces


def _cone_proxy(faces: int):
    import trimesh.creation

    m = trimesh.creation.cone(radius=0.5, height=1.0, sections=12 if faces >= 48 else 6)
    return m.vertices - [0, 0, 0.5], m.faces


def _torus_proxy(faces: int):
    import trimesh.creation

    major, minor = (16, 6) if faces >= 192 else (8, 4)
    m = trimesh.creation.torus(
        major_radius=TORUS_MAJOR,
        minor_radius=TORUS_MINOR,
        major_sections=major,
        minor_sections=minor,
    )
    return m.vertices, m.faces


def _radial(vertices: np.ndarray) -> np.ndarray:
    """Normals of a sphere about the origin at `vertices` (v, 3): the directions of the points."""
    return geometry.unit(np.asarray(vertices, np.float64))


@dataclass(frozen=True)
class Primitive:
    """Everything that makes one primitive what it is; adding a primitive is one `SHAPES` entry.

    mesh : () -> ((v, 3) float, (f, 3) int) its triangle mesh, +z up (normalised to the unit box
        by `primitive`).
    sdl : its POV-Ray shape in the unit box, or None to write the mesh as `mesh2`.
    proxy : (budget) -> ((v, 3), (f, 3)) a low-polygon stand-in for previews, or None to use the
        mesh itself.
    round : its footprint seen along +z is a disc (else a rectangle).
    normals : (vertices (v, 3)) -> (v, 3) the exact unit normals of the surface the mesh stands
        for (shading uses them instead of creasing), or None.
    """

    mesh: Callable[[], tuple[np.ndarray, np.ndarray]]
    sdl: str | None = None
    proxy: Callable[[int], tuple[np.ndarray, np.ndarray]] | None = None
    round: bool = False
    normals: Callable[[np.ndarray], np.ndarray] | None = None


#: The primitives by name, in the order the studio offers them.
SHAPES: dict[str, Primitive] = {
    "cube": Primitive(_cube, sdl="box { <-0.5,-0.5,-0.5>, <0.5,0.5,0.5> }"),
    "sphere": Primitive(
        _sphere, sdl="sphere { <0,0,0>, 0.5 }", proxy=_sphere_proxy, round=True, normals=_radial
    ),
    "pyramid": Primitive(_pyramid),
    "cylinder": Primitive(
        _cylinder, sdl="cylinder { <0,0,-0.5>, <0,0,0.5>, 0.5 }", proxy=_cylinder_proxy, round=True
    ),
    "cone": Primitive(
        _cone, sdl="cone { <0,0,-0.5>, 0.5, <0,0,0.5>, 0 }", proxy=_cone_proxy, round=True
    ),
    "torus": Primitive(  # POV-Ray's torus lies in the xz plane; turn it into xy
        _torus,
        sdl=f"torus {{ {TORUS_MAJOR:.6g}, {TORUS_MINOR:.6g} rotate x*90 }}",
        proxy=_torus_proxy,
        round=True,
    ),
    "tetrahedron": Primitive(_tetrahedron),
    "octahedron": Primitive(_octahedron),
}
#: Primitive names; the first three are the paper's default library.
PRIMITIVES = tuple(SHAPES)


# -- low-polygon proxies (previews) ------------------------------------------------------------
#: Triangle budget of a user mesh's proxy, unless a caller asks for fewer.
PROXY_FACES = 256
_PROXIES: weakref.WeakKeyDictionary[LibraryObject, dict[int, tuple[np.ndarray, np.ndarray]]] = (
    weakref.WeakKeyDictionary()
)


def proxy_mesh(obj: LibraryObject, faces: int = PROXY_FACES) -> tuple[np.ndarray, np.ndarray]:
    """A low-polygon stand-in of `obj` for previews: ((v, 3) float32, (f, 3) int32).

    Primitives have hand-made proxies (sphere: an icosahedron of 20 triangles, or an octahedron
    of 8 when `faces` < 20, sized to the sphere's mean silhouette area; cylinder, cone and torus
    with few sections, fewer for small budgets); a user mesh with more than `faces` triangles is
    decimated (quadric error, `fast-simplification`) to about `faces`. Objects already within the
    budget are their own proxy. Results are cached per object and budget (the cache forgets
    objects that are no longer used).
    """
    faces = max(4, int(faces))
    cache = _PROXIES.setdefault(obj, {})
    if faces not in cache:
        cache[faces] = _make_proxy(obj, faces)
    return cache[faces]


def _make_proxy(obj: LibraryObject, faces: int) -> tuple[np.ndarray, np.ndarray]:
    shape = obj.shape
    if shape is not None and shape.proxy is not None:
        v, f = shape.proxy(faces)
        return np.asarray(v, np.float32), np.asarray(f, np.int32)
    if len(obj.faces) <= faces:
        return obj.vertices, obj.faces
    import fast_simplification

    v, f = fast_simplification.simplify(
        np.asarray(obj.vertices, np.float64), np.asarray(obj.faces, np.int32), target_count=faces
    )
    if len(f) == 0 or len(f) >= len(obj.faces):
        return obj.vertices, obj.faces
    return np.asarray(v, np.float32), np.asarray(f, np.int32)
