"""Genotype → phenotype (paper §4.3): a genome on a canvas becomes an `Assemblage` of objects."""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assemblage.errors import InputError
from assemblage.fileio import write_atomic
from assemblage.footprint import footprint_raster, planar_coverage, top_view
from assemblage.library import ObjectLibrary
from assemblage.sampling import Bilinear

__all__ = ["Assemblage", "assemble", "coverage", "footprint_raster", "kind_palette", "top_view"]

#: Default largest object size, in grid cells (scale = S · size_max).
SIZE_MAX_CELLS = 2.0
ARRAYS = ("kind", "position", "normal", "tangent", "angle", "scale", "colour", "uv")


@dataclass(eq=False)
class Assemblage:
    """k placed objects as a struct of arrays.

    kind : (k,) int32 — index into the library.
    position : (k, 3) float32 — centre of the object, world coordinates.
    normal : (k, 3) float32 unit — the object's up axis.
    tangent : (k, 3) float32 unit, ⟂ normal — the zero-angle direction.
    angle : (k,) float32 radians about the normal, from the tangent.
    scale : (k,) float32 — the object's longest side, world units.
    colour : (k, 3) float32 RGB in [0, 1].
    uv : (k, 2) float32 — the (x-position, y-position) values that placed the object.
    library : the objects `kind` refers to.
    meta : what made it: grid size n, canvas kind and bounds, genome id, ...
    """

    kind: np.ndarray
    position: np.ndarray
    normal: np.ndarray
    tangent: np.ndarray
    angle: np.ndarray
    scale: np.ndarray
    colour: np.ndarray
    uv: np.ndarray
    library: ObjectLibrary = field(default_factory=ObjectLibrary.default)
    meta: dict = field(default_factory=dict)

    def __post_init__(self):
        k = len(self.kind)
        for name in ARRAYS:
            a = getattr(self, name)
            dtype = np.int32 if name == "kind" else np.float32
            setattr(self, name, np.ascontiguousarray(a, dtype=dtype))
            if len(getattr(self, name)) != k:
                raise ValueError(f"array {name!r} has {len(a)} entries, expected {k}")

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def count(self) -> int:
        """Number of objects."""
        return len(self.kind)

    @property
    def coverage(self) -> float:
        """Fraction of the canvas area covered by object footprints seen from above (computed on
        first use, then kept in `meta`)."""
        if "coverage" not in self.meta:
            self.meta["coverage"] = coverage(self)
        return float(self.meta["coverage"])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box around every object: ((3,), (3,)); the canvas' box when empty."""
        if not len(self):
            lo, hi = self.meta.get("canvas_bounds", ([-0.5, -0.5, 0], [0.5, 0.5, 0]))
            return np.asarray(lo, float), np.asarray(hi, float)
        r = self.scale[:, None] * (np.sqrt(3) / 2)
        return (self.position - r).min(0).astype(float), (self.position + r).max(0).astype(float)

    def frames(self) -> np.ndarray:
        """(k, 3, 3) float32 rotations: columns are the object's local x, y, z axes in the world.

        Local +z goes to the normal, local +x to the tangent turned by `angle` about the normal.
        """
        n = self.normal
        t = self.tangent
        b = np.cross(n, t)
        c = np.cos(self.angle)[:, None]
        s = np.sin(self.angle)[:, None]
        x = c * t + s * b
        y = np.cross(n, x)
        return np.stack([x, y, n], axis=2).astype(np.float32)

    def matrices(self) -> np.ndarray:
        """(k, 3, 4) float32 affine transforms local → world: [scale · frame | position]."""
        m = np.zeros((len(self), 3, 4), dtype=np.float32)
        m[:, :, :3] = self.frames() * self.scale[:, None, None]
        m[:, :, 3] = self.position
        return m

    # -- files -------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the arrays (and the library and metadata as JSON) to an `.npz` file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        extra = {
            "library": np.array(json.dumps(self.library.to_dict())),
            "meta": np.array(json.dumps(self.meta, default=_json_default)),
        }
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **{name: getattr(self, name) for name in ARRAYS}, **extra)
        return write_atomic(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike, library: ObjectLibrary | None = None) -> Assemblage:
        """Read an `.npz` file written by `save` (the library is rebuilt from its description
        unless given)."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in ARRAYS}
                meta = json.loads(str(data["meta"])) if "meta" in data else {}
                lib_doc = json.loads(str(data["library"])) if "library" in data else None
        except FileNotFoundError:
            raise InputError(f"{path}: no such file") from None
        except (OSError, ValueError, KeyError) as e:
            raise InputError(f"{path}: not an assemblage file ({e})") from None
        if library is None:
            library = _library_from_doc(lib_doc) if lib_doc else ObjectLibrary.default()
        return cls(**arrays, library=library, meta=meta)

    def _repr_png_(self) -> bytes:
        """Jupyter shows an assemblage as a fast preview (480×360, 4× MSAA); as the top view of
        its footprints where no OpenGL context can be made."""
        from PIL import Image

        from assemblage.render.preview import render_preview

        image = render_preview(self, (480, 360), msaa=4, fallback="footprint")
        buffer = io.BytesIO()
        Image.fromarray(image).save(buffer, format="PNG")
        return buffer.getvalue()

    def __repr__(self) -> str:
        return f"<Assemblage of {self.count:,} objects, coverage {self.coverage:.1%}>"


def assemble(
    genome,
    canvas,
    library: ObjectLibrary | None = None,
    n: int = 256,
    *,
    size_max: float = SIZE_MAX_CELLS,
    avg_window: int = 5,
    maps: dict[str, np.ndarray] | None = None,
) -> Assemblage:
    """Place one object per grid entry where the genome says (vectorised; no per-object loop).

    For grid entry [i, j], (X[i, j], Y[i, j]) is the object's canvas position (u, v); type,
    rotation and size are read from their matrices at (u, v) bilinearly. With K library objects
    `kind = min(floor(T·K), K−1)`, `angle = 2π·R`, `scale = S · size_max` grid cells; objects of
    scale 0 and points the canvas cannot place (outside a mesh's layout) are dropped.

    Parameters
    ----------
    maps : the genome's evaluated matrices at this n, if already computed (e.g. for a population).
    """
    library = library if library is not None else ObjectLibrary.default()
    if maps is None:
        maps = genome.evaluate(canvas, n, avg_window=avg_window)
    n = maps["x"].shape[0]
    u = maps["x"].reshape(-1)
    v = maps["y"].reshape(-1)
    at = Bilinear((n, n), u, v)
    s = at(maps["size"])
    keep = s > 0
    t = at(maps["type"])[keep]
    r = at(maps["rotation"])[keep]
    u, v, s = u[keep], v[keep], s[keep]
    placed = canvas.place(u, v)
    valid = placed["valid"]
    if not valid.all():
        u, v, s, t, r = u[valid], v[valid], s[valid], t[valid], r[valid]
        placed = {k: a[valid] for k, a in placed.items()}
    cell = canvas.unit / n
    k = len(library)
    kind = np.minimum((t * np.float32(k)).astype(np.int32), k - 1)
    colour = placed["colour"]
    fixed = library.colours()
    has_fixed = ~np.isnan(fixed[:, 0])
    if has_fixed.any():
        use = has_fixed[kind]
        colour[use] = fixed[kind[use]]
    missing = np.isnan(colour[:, 0])  # a canvas without colour there (a bare mesh)
    if missing.any():
        colour[missing] = kind_palette(k)[kind[missing]]
    a = Assemblage(
        kind=kind,
        position=placed["position"],
        normal=placed["normal"],
        tangent=placed["tangent"],
        angle=(np.float32(2 * np.pi) * r),
        scale=s * np.float32(size_max * cell),
        colour=colour,
        uv=np.stack([u, v], axis=1),
        library=library,
        meta={
            "n": n,
            "size_max_cells": size_max,
            "canvas": type(canvas).__name__,
            "canvas_bounds": [b.tolist() for b in canvas.bounds()],
            "canvas_extent": list(getattr(canvas, "extent", (1.0, 1.0))),
            "genome": getattr(genome, "id", None),
        },
    )
    describe = getattr(canvas, "describe", None)
    if describe is not None:
        a.meta.update(describe())
    return a


#: Colours of the per-kind palette (used where neither the library nor the canvas has a colour).
PALETTE = (
    (0.90, 0.36, 0.25),
    (0.20, 0.55, 0.85),
    (0.95, 0.78, 0.25),
    (0.35, 0.70, 0.40),
    (0.60, 0.40, 0.75),
    (0.95, 0.55, 0.70),
    (0.45, 0.80, 0.85),
    (0.75, 0.75, 0.72),
)


def kind_palette(k: int) -> np.ndarray:
    """(k, 3) float32: the palette colour of each of k kinds (the palette repeats beyond 8)."""
    return np.asarray([PALETTE[i % len(PALETTE)] for i in range(k)], dtype=np.float32)


def coverage(a: Assemblage, resolution: int = 384) -> float:
    """Fraction of the canvas rectangle covered by the objects' footprints seen from above; on a
    mesh canvas, the fraction of the surface area covered (`canvas.mesh.surface_coverage`)."""
    if a.meta.get("canvas") == "MeshCanvas":
        from assemblage.canvas.mesh import surface_coverage

        return surface_coverage(a, resolution=resolution)
    return planar_coverage(a, resolution)


def _library_from_doc(doc: dict[str, Any]) -> ObjectLibrary:
    from assemblage.library import LibraryError, load_mesh, primitive

    objects = []
    for entry in doc.get("objects", []):
        if "primitive" in entry:
            objects.append(primitive(entry["primitive"], colour=entry.get("colour")))
        else:
            try:
                objects.append(
                    load_mesh(entry["mesh"], name=entry.get("name"), colour=entry.get("colour"))
                )
            except LibraryError as e:
                raise InputError(f"the assemblage's library mesh is not available: {e}") from None
    return ObjectLibrary(tuple(objects))


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
