"""The `Canvas` protocol that `assemble` and the renderers use; `CanvasInfo`, a canvas as data."""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator, Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any, Literal, Protocol, runtime_checkable

import numpy as np

Box = tuple[tuple[float, float, float], tuple[float, float, float]]

#: The canvas' kind as `Assemblage.canvas.kind`, by the class name older files recorded.
KIND_OF_CLASS = {"ImageCanvas": "image", "MeshCanvas": "mesh"}
#: `meta` keys of files written before `CanvasInfo`, by the field they became.
LEGACY_META = {
    "canvas_bounds": "bounds",
    "canvas_extent": "extent",
    "canvas_source": "source",
    "canvas_uv": "uv",
    "uv_method": "uv_method",
    "uv_used_fraction": "uv_used_fraction",
    "smooth_normals": "smooth_normals",
}


@dataclass(frozen=True)
class CanvasInfo:
    """What an assemblage records about the canvas it was built on (plain, frozen data).

    kind : "image" (the plane z = 0) or "mesh" (the surface of a 3D model).
    bounds : ((3,), (3,)) world axis-aligned box of the canvas (None: not recorded, in files of
        older versions that did not write it).
    extent : world (width, height) of an image plane; (1, 1) for a mesh.
    unit : world length that sizes are relative to (scale = S · size_max · unit / n).
    source : the input file it was read from, if any; sha256 : that file's content hash
        (for a mesh, with the files it names).
    uv : the parametrisation asked for ("auto", "mesh", "lscm", "atlas"); uv_method : the one
        used; uv_used_fraction : the fraction of the unit square the layout covers.
    smooth_normals : objects stand on interpolated vertex normals rather than face normals.
    placement : where a mesh's grid points landed ("uv", "surface", "cylindrical",
        "spherical"); up : the mesh's up axis ("y" or "z"; the camera orbits about it).
        None in files of older versions: "uv" and "y".
    """

    kind: Literal["image", "mesh"]
    bounds: Box | None = None
    extent: tuple[float, float] = (1.0, 1.0)
    unit: float = 1.0
    source: str | None = None
    sha256: str | None = None
    uv: str | None = None
    uv_method: str | None = None
    uv_used_fraction: float | None = None
    smooth_normals: bool = False
    placement: str | None = None
    up: str | None = None

    def __post_init__(self):
        if self.kind not in ("image", "mesh"):
            raise ValueError(f"canvas kind must be 'image' or 'mesh', not {self.kind!r}")
        if self.bounds is not None:
            lo, hi = self.bounds
            object.__setattr__(
                self, "bounds", (tuple(float(x) for x in lo), tuple(float(x) for x in hi))
            )
        object.__setattr__(self, "extent", tuple(float(x) for x in self.extent))
        object.__setattr__(self, "unit", float(self.unit))

    @property
    def box(self) -> tuple[np.ndarray, np.ndarray] | None:
        """`bounds` as two (3,) float arrays (None where not recorded)."""
        if self.bounds is None:
            return None
        return np.asarray(self.bounds[0], float), np.asarray(self.bounds[1], float)

    def to_dict(self) -> dict[str, Any]:
        """JSON-compatible form (what `Assemblage.save` writes)."""
        d = asdict(self)
        d["bounds"] = [list(b) for b in self.bounds] if self.bounds is not None else None
        d["extent"] = list(self.extent)
        return d

    @classmethod
    def from_dict(cls, doc: dict[str, Any]) -> CanvasInfo:
        """Read `to_dict`'s form; unknown keys (from a newer version) are ignored."""
        names = {f.name for f in fields(cls)}
        return cls(**{k: v for k, v in doc.items() if k in names})

    @classmethod
    def from_legacy_meta(cls, meta: dict[str, Any]) -> tuple[CanvasInfo | None, dict[str, Any]]:
        """Split the `meta` of a file written before `CanvasInfo` (`canvas`: the class name,
        `canvas_bounds`, `canvas_source`, ...) into (CanvasInfo or None, the rest of `meta`)."""
        if "canvas" not in meta and "canvas_bounds" not in meta:
            return None, dict(meta)
        rest = dict(meta)
        name = rest.pop("canvas", "ImageCanvas")
        values = {field: rest.pop(key) for key, field in LEGACY_META.items() if key in rest}
        values = {k: v for k, v in values.items() if v is not None}
        kind = KIND_OF_CLASS.get(name, "mesh" if values.get("source") else "image")
        return cls(kind=kind, **values), rest


class FeatureMaps(Mapping):
    """A canvas' feature maps at one grid size, each made on first use: name → (n, n) float32
    array (read-only), from name → a function of no arguments that makes it.

    A genome that reads no curvature terminal then never pays for the curvature maps; what is
    made once is kept (one maker runs at a time, so threads sharing the maps make each once).
    `deferred` names the maps not made yet (evaluation domains read them only when a tree does).
    """

    def __init__(self, makers: Mapping[str, Callable[[], np.ndarray]]):
        self._makers = dict(makers)
        self._made: dict[str, np.ndarray] = {}
        self._lock = threading.RLock()  # a maker may read another map

    def __getitem__(self, name: str) -> np.ndarray:
        made = self._made.get(name)
        if made is not None:
            return made
        if name not in self._makers:
            raise KeyError(name)
        with self._lock:
            made = self._made.get(name)
            if made is None:
                made = np.asarray(self._makers[name](), dtype=np.float32)
                made.flags.writeable = False
                self._made[name] = made
        return made

    def __iter__(self) -> Iterator[str]:
        return iter(self._makers)

    def __len__(self) -> int:
        return len(self._makers)

    @property
    def deferred(self) -> tuple[str, ...]:
        """Names of the maps not made yet."""
        return tuple(k for k in self._makers if k not in self._made)


@runtime_checkable
class Canvas(Protocol):
    """An input that assemblages are built on: an image (`ImageCanvas`) or a mesh (`MeshCanvas`).

    Canvas coordinates (u, v) span the unit square; the grid's x- and y-position values are (u, v).
    Colour: a row of NaN from `place` means the canvas has no colour at that point (a mesh
    without texture or vertex colours); `assemble` then gives the object its library colour, or
    else the per-kind palette colour `assemblage.assemble.kind_palette(K)[kind]`.
    """

    @property
    def unit(self) -> float:
        """World length that sizes are relative to (scale = S · size_max · unit / n)."""
        ...

    @property
    def info(self) -> CanvasInfo:
        """This canvas as data, recorded in every assemblage built on it."""
        ...

    def feature_maps(self, n: int) -> Mapping[str, np.ndarray]:
        """{"image", "getElliptical", "getHyperbolic": (n, n) float32 in [0, 1]}; entry [i, j]
        at u = (j + 0.5)/n, v = (i + 0.5)/n (a dict, or a `FeatureMaps` that makes each map
        on first use)."""
        ...

    def place(
        self, u: np.ndarray, v: np.ndarray, *, valid_only: bool = False
    ) -> dict[str, np.ndarray]:
        """For canvas points (u, v), each (k,) float32 in [0, 1]: "position" (k, 3), "normal"
        (k, 3) unit, "tangent" (k, 3) unit ⟂ normal (the zero-angle direction), "colour" (k, 3)
        in [0, 1] or NaN, "valid" (k,) bool (False where the canvas cannot place a point).
        With `valid_only` the four arrays hold only the valid points' rows, in order."""
        ...

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """((3,), (3,)) world box of the canvas."""
        ...

    def coverage(self, assemblage, resolution: int = 384) -> float:
        """Fraction of the canvas covered by the assemblage's footprints, in [0, 1]."""
        ...


__all__ = ["Canvas", "CanvasInfo", "FeatureMaps"]
