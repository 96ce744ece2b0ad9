"""Genotype → phenotype (paper §4.3): a genome on a canvas becomes an `Assemblage` of objects."""

from __future__ import annotations

import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assemblage import jit
from assemblage.blocks import carve
from assemblage.canvas.base import CanvasInfo
from assemblage.canvas.image import ImageCanvas, upright
from assemblage.errors import InputError
from assemblage.fileio import write_atomic
from assemblage.footprint import footprint_raster, planar_coverage, top_view
from assemblage.library import ObjectLibrary
from assemblage.sampling import Bilinear, point_corner, point_lerp

__all__ = ["Assemblage", "CanvasInfo", "assemble", "footprint_raster", "kind_palette", "top_view"]

#: Default largest object size, in grid cells (scale = S · size_max).
SIZE_MAX_CELLS = 2.0
ARRAYS = ("kind", "position", "normal", "tangent", "angle", "scale", "colour", "uv")


@dataclass(eq=False)
class Assemblage:
    """k placed objects as a struct of arrays, with what they were built on (plain data).

    kind : (k,) int32 — index into the library.
    position : (k, 3) float32 — centre of the object, world coordinates.
    normal : (k, 3) float32 unit — the object's up axis.
    tangent : (k, 3) float32 unit, ⟂ normal — the zero-angle direction.
        On an image canvas every object's normal is +z and its tangent +x: each is one
        read-only row seen k times (stride 0), not k rows in memory; copy before writing.
    angle : (k,) float32 radians about the normal, from the tangent.
    scale : (k,) float32 — the object's longest side, world units.
    colour : (k, 3) float32 RGB in [0, 1].
    uv : (k, 2) float32 — the (x-position, y-position) values that placed the object.
    library : the objects `kind` refers to.
    meta : free-form record of what made it: grid size n, size_max_cells, genome id, ...
    canvas : the canvas it was built on, as data (`CanvasInfo`); None when not known.
    coverage : fraction of the canvas covered by the footprints (computed by `assemble`,
        through the canvas); None when not computed.

    Older forms are read too: a `meta` with the canvas' class name and `canvas_bounds`,
    `canvas_source`, ... (and `coverage`) fills `canvas` (and `coverage`) instead.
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
    canvas: CanvasInfo | None = None
    coverage: float | None = None

    def __post_init__(self):
        k = len(self.kind)
        for name in ARRAYS:
            a = getattr(self, name)
            dtype = np.int32 if name == "kind" else np.float32
            if not _shared_rows(a, dtype):  # one read-only row seen k times stays so
                setattr(self, name, np.ascontiguousarray(a, dtype=dtype))
            if len(getattr(self, name)) != k:
                raise ValueError(f"array {name!r} has {len(a)} entries, expected {k}")
        meta = dict(self.meta)
        if self.canvas is None:
            self.canvas, meta = CanvasInfo.from_legacy_meta(meta)
        if "coverage" in meta:  # kept in meta by earlier versions
            legacy = meta.pop("coverage")
            if self.coverage is None and legacy is not None:
                self.coverage = float(legacy)
        self.meta = meta
        if self.coverage is not None:
            self.coverage = float(self.coverage)

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def count(self) -> int:
        """Number of objects."""
        return len(self.kind)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box around every object: ((3,), (3,)); the canvas' box when empty."""
        if not len(self):
            if self.canvas is not None and self.canvas.bounds is not None:
                return self.canvas.box
            return np.array([-0.5, -0.5, 0.0]), np.array([0.5, 0.5, 0.0])
        reach = np.float32(np.sqrt(3) / 2)
        lo, hi = np.zeros(3), np.zeros(3)
        position, scale = self.position, self.scale
        if (
            jit.wanted(len(self))
            and position.dtype == scale.dtype == np.float32
            and position.ndim == 2
            and position.shape[1] == 3
        ):  # one pass over the objects (the points in parts at once), where NumPy takes six
            ranges = jit.parts(len(self))
            boxes = jit.split(lambda i, j: _box_kernel(position[i:j], scale[i:j], reach), ranges)
            box = np.asarray(boxes, np.float32)  # (parts, 6): each part's lows, then highs
            for axis in range(3):
                low, high = box[:, axis], box[:, 3 + axis]
                lo[axis] = np.nan if np.isnan(low).any() else low.min()
                hi[axis] = np.nan if np.isnan(high).any() else high.max()
            return lo, hi
        # One axis at a time: NumPy reduces a (k, 3) array over its first axis ~9x slower than
        # its three columns (445 against 50 ms at a million objects).
        reach = scale * reach
        for axis in range(3):
            column = self.position[:, axis]
            lo[axis], hi[axis] = (column - reach).min(), (column + reach).max()
        return lo, hi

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
        """Write the arrays (and the library, canvas, coverage and metadata as JSON) to an `.npz`
        file."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        extra = {
            "library": np.array(json.dumps(self.library.to_dict())),
            "meta": np.array(json.dumps(self.meta, default=_json_default)),
        }
        if self.canvas is not None:
            extra["canvas"] = np.array(json.dumps(self.canvas.to_dict()))
        if self.coverage is not None:
            extra["coverage"] = np.array(self.coverage, dtype=np.float64)
        buffer = io.BytesIO()
        np.savez_compressed(buffer, **{name: getattr(self, name) for name in ARRAYS}, **extra)
        return write_atomic(path, buffer.getvalue())

    @classmethod
    def load(cls, path: str | os.PathLike, library: ObjectLibrary | None = None) -> Assemblage:
        """Read an `.npz` file written by `save`, or by earlier versions (their canvas description
        in `meta` becomes `canvas`); the library is rebuilt from its description unless given."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as data:
                arrays = {name: data[name] for name in ARRAYS}
                meta = json.loads(str(data["meta"])) if "meta" in data else {}
                lib_doc = json.loads(str(data["library"])) if "library" in data else None
                canvas_doc = json.loads(str(data["canvas"])) if "canvas" in data else None
                covered = float(data["coverage"]) if "coverage" in data else None
            canvas = CanvasInfo.from_dict(canvas_doc) if canvas_doc is not None else None
        except FileNotFoundError:
            raise InputError(f"{path}: no such file") from None
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise InputError(f"{path}: not an assemblage file ({e})") from None
        if library is None:
            library = _library_from_doc(lib_doc) if lib_doc else ObjectLibrary.default()
        a = cls(**arrays, library=library, meta=meta, canvas=canvas, coverage=covered)
        if a.coverage is None and a.canvas is not None and a.canvas.kind == "image":
            a.coverage = planar_coverage(a)  # older files: the image rectangle is all it takes
        return a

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
        covered = "unknown" if self.coverage is None else f"{self.coverage:.1%}"
        on = f" on {self.canvas.kind}" if self.canvas is not None else ""
        return f"<Assemblage of {self.count:,} objects{on}, coverage {covered}>"


@jit.kernel
def _box_kernel(position, scale, reach):
    """`Assemblage.bounds` of (k, 3) float32 positions and (k,) scales in one loop: the
    smallest position − scale·reach and largest position + scale·reach per axis, float32 as
    NumPy's (NaN where any is NaN, as NumPy's min and max); a tuple of the three lows, then the
    three highs (±inf for no objects)."""
    lo = np.full(3, np.inf, np.float32)
    hi = np.full(3, -np.inf, np.float32)
    nan = np.zeros(6, np.bool_)
    for i in range(position.shape[0]):
        r = scale[i] * reach
        for axis in range(3):
            low = position[i, axis] - r
            high = position[i, axis] + r
            if low < lo[axis]:
                lo[axis] = low
            elif low != low:
                nan[axis] = True
            if high > hi[axis]:
                hi[axis] = high
            elif high != high:
                nan[3 + axis] = True
    for axis in range(3):
        if nan[axis]:
            lo[axis] = np.nan
        if nan[3 + axis]:
            hi[axis] = np.nan
    return lo[0], lo[1], lo[2], hi[0], hi[1], hi[2]


def _shared_rows(a, dtype) -> bool:
    """Whether an array is one read-only row seen along its first axis (stride 0) of `dtype`,
    with contiguous rows: kept as it is by `Assemblage` (a canvas' constant normal, tangent)."""
    return (
        isinstance(a, np.ndarray)
        and a.dtype == dtype
        and a.ndim == 2
        and a.strides[0] == 0
        and a.strides[1] == a.itemsize
        and not a.flags.writeable
    )


def assemble(
    genome,
    canvas,
    library: ObjectLibrary | None = None,
    n: int = 256,
    *,
    size_max: float = SIZE_MAX_CELLS,
    avg_window: int = 5,
    maps: dict[str, np.ndarray] | None = None,
    coverage: bool = True,
) -> Assemblage:
    """Place one object per grid entry where the genome says (vectorised; no per-object loop).

    For grid entry [i, j], (X[i, j], Y[i, j]) is the object's canvas position (u, v); type,
    rotation and size are read from their matrices at (u, v) bilinearly. With K library objects
    `kind = min(floor(T·K), K−1)`, `angle = 2π·R`, `scale = S · size_max` grid cells; objects of
    scale 0 and points the canvas cannot place (outside a mesh's layout) are dropped.

    Parameters
    ----------
    canvas : any `Canvas` (`ImageCanvas`, `MeshCanvas`); its `info` is kept in the result.
    maps : the genome's evaluated matrices at this n, if already computed (e.g. for a population).
    coverage : also compute `Assemblage.coverage` through `canvas.coverage` (False leaves it
        None, for hot loops that do not show it).
    """
    library = library if library is not None else ObjectLibrary.default()
    if maps is None:
        maps = genome.evaluate(canvas, n, avg_window=avg_window)
    n = maps["x"].shape[0]
    cell = canvas.unit / n
    k = len(library)
    fixed = library.colours()
    size = np.float32(size_max * cell)
    on_plane = _objects_on_plane(maps, k, size, canvas, fixed)
    sampled = None if on_plane is not None else _sampled_objects(maps, k, size)
    if on_plane is not None:  # one loop from the maps to the objects placed and coloured
        kind, angle, scale, uv, placed = on_plane
        colour = placed["colour"]
        missing = placed["missing"]
    elif sampled is not None:  # one loop from the maps to the kept objects' kind, angle, ...
        kind, angle, scale, uv = sampled
        placed = canvas.place(uv[:, 0], uv[:, 1], valid_only=True)
        valid = placed["valid"]
        if not valid.all():
            kind, angle, scale, uv = kind[valid], angle[valid], scale[valid], uv[valid]
        colour = _colour_by_kind(kind, fixed, placed["colour"], kind_palette(k))
        missing = None  # every object coloured: the library's, the canvas' or its kind's
    else:
        u = maps["x"].reshape(-1)
        v = maps["y"].reshape(-1)
        s, t, r = Bilinear((n, n), u, v).sample(maps["size"], maps["type"], maps["rotation"])
        keep = s > 0
        if not keep.all():
            u, v, s, t, r = u[keep], v[keep], s[keep], t[keep], r[keep]
        placed = canvas.place(u, v, valid_only=True)  # the rows of the points placed
        valid = placed["valid"]
        if not valid.all():
            u, v, s, t, r = u[valid], v[valid], s[valid], t[valid], r[valid]
        colour = placed["colour"]
        kind = np.minimum((t * np.float32(k)).astype(np.int32), k - 1)
        has_fixed = ~np.isnan(fixed[:, 0])
        if has_fixed.any():
            use = has_fixed[kind]
            colour[use] = fixed[kind[use]]
        missing = np.isnan(colour[:, 0])  # a canvas without colour there (a bare mesh)
        angle, scale = np.float32(2 * np.pi) * r, s * np.float32(size_max * cell)
        uv = np.stack([u, v], axis=1)
    if missing is None:
        pass
    elif missing.all():  # a mesh without any colour: every object its kind's
        colour = np.take(kind_palette(k), kind, axis=0)
    elif missing.any():
        colour[missing] = kind_palette(k)[kind[missing]]
    a = Assemblage(
        kind=kind,
        position=placed["position"],
        normal=placed["normal"],
        tangent=placed["tangent"],
        angle=angle,
        scale=scale,
        colour=colour,
        uv=uv,
        library=library,
        meta={"n": n, "size_max_cells": size_max, "genome": getattr(genome, "id", None)},
        canvas=canvas.info,
    )
    if coverage:
        a.coverage = float(canvas.coverage(a))
    return a


_TWO_PI, _MINUS_ONE, _INT32_END = np.float32(2 * np.pi), np.float32(-1), np.float32(2**31)
_ZERO = np.float32(0)


def _sampled_objects(maps: dict, k: int, size):
    """`assemble`'s kept objects by one kernel (`_sample_objects`): (kind, angle, scale, uv) of
    the grid points whose sampled size is positive, in grid order; None where the kernels are
    not wanted, or a point is NaN or a kind would fall outside the library (NumPy's path
    decides, and reports what is wrong)."""
    flats = _flat_maps(maps)
    if flats is None:
        return None
    n = maps["x"].shape[0]
    count = n * n
    kind, angle, scale, uv = carve(
        ((count,), np.int32),
        ((count,), np.float32),
        ((count,), np.float32),
        ((count, 2), np.float32),
    )

    def part(start, stop):
        u, v = flats[0][start:stop], flats[1][start:stop]
        out = (kind[start:], angle[start:], scale[start:], uv[start:])
        return (_sample_objects(n, n, u, v, *flats[2:], k, size, *out),)

    kept, _ = _kept_in_parts(count, part, (kind, angle, scale, uv))
    if kept < 0:
        return None
    if kept < count:  # only the kept objects' rows, in arrays of their own (memory ∝ objects)
        return kind[:kept].copy(), angle[:kept].copy(), scale[:kept].copy(), uv[:kept].copy()
    return kind, angle, scale, uv


def _kept_in_parts(count: int, run, arrays) -> tuple[int, list]:
    """A kernel that keeps some of `count` points, in order, run on parts of them at once
    (`jit.split`): `run(start, stop)` writes the objects it keeps of points start:stop from row
    `start` of `arrays` on and returns (kept, ...), kept −1 where its points are left to NumPy's
    path. The parts' rows then close up in order, so `arrays` hold what one pass over all the
    points writes. Returns (how many kept, or −1, each part's result)."""
    ranges = jit.parts(count)
    results = jit.split(run, ranges)
    if any(r[0] < 0 for r in results):
        return -1, results
    at = 0
    for (start, _), result in zip(ranges, results, strict=True):
        kept = int(result[0])
        if kept and at != start:
            for a in arrays:
                a[at : at + kept] = a[start : start + kept]
        at += kept
    return at, results


@jit.helper
def _map_sample(size_map, type_map, rotation_map, i00, i10, dx, tx, ty, k):
    """One grid point's sample of the size, type and rotation maps at its corner i00 (the row
    below: i10, the next column: + dx) and weights (tx, ty), in `assemble`'s NumPy path's
    float32 operations: (state, kind, size, rotation), state 1 where the point is kept, 0 where
    its size is not positive (NaN too, as `s > 0` drops it), −1 where type·K is NaN or outside
    (−1, 2³¹) or the library is empty (NumPy's cast is not defined: its path decides)."""
    s = point_lerp(size_map[i00], size_map[i00 + dx], size_map[i10], size_map[i10 + dx], tx, ty)
    if not s > _ZERO:
        return 0, np.int32(0), s, s
    t = point_lerp(type_map[i00], type_map[i00 + dx], type_map[i10], type_map[i10 + dx], tx, ty)
    x = t * np.float32(k)
    if not (x > _MINUS_ONE and x < _INT32_END):
        return -1, np.int32(0), s, s
    at = min(np.int32(x), np.int32(k - 1))
    if at < 0:
        return -1, at, s, s
    r = point_lerp(
        rotation_map[i00], rotation_map[i00 + dx], rotation_map[i10], rotation_map[i10 + dx], tx, ty
    )
    return 1, at, s, r


@jit.kernel
def _sample_objects(h, w, u, v, size_map, type_map, rotation_map, k, size, kind, angle, scale, uv):
    """One loop over the grid points: the size, type and rotation maps sampled bilinearly at
    each point (u, v) (`Bilinear.sample`: `point_corner`, `point_lerp`); a point whose size is
    positive is kept, in order, with kind = min(⌊type·K⌋, K − 1), angle = 2π·rotation,
    scale = size·`size` and uv = (u, v) — the float32 operations of `assemble`'s NumPy path.
    Returns how many were kept; −1 (nothing to trust) where a point is NaN or type·K is NaN or
    outside (−1, 2³¹) or the library is empty: NumPy's path decides there."""
    dx = 1 if w > 1 else 0
    dy = w if h > 1 else 0
    kept = 0
    for i in range(u.shape[0]):
        i00, tx, ty = point_corner(u[i], v[i], w, h)
        if i00 < 0:
            return -1
        i10 = i00 + dy
        state, at, s, r = _map_sample(size_map, type_map, rotation_map, i00, i10, dx, tx, ty, k)
        if state < 0:
            return -1
        if state == 0:
            continue
        kind[kept] = at
        angle[kept] = _TWO_PI * r
        scale[kept] = s * size
        uv[kept, 0] = u[i]
        uv[kept, 1] = v[i]
        kept += 1
    return kept


def _objects_on_plane(maps: dict, k: int, size, canvas, fixed):
    """`assemble`'s objects on an image canvas by one kernel (`_plane_objects`), from the maps
    to each kept object's kind, angle, scale, uv and its placement (position, normal, tangent,
    colour: the library's where its kind has one, else the image's, and `missing`, which have
    none): what `_sampled_objects`, `ImageCanvas.place` and `_colour_by_kind` give, in one pass
    over the points instead of three. None where the canvas is not an image or the kernels are
    not wanted or leave the points to NumPy's path (see `_sampled_objects`)."""
    if not isinstance(canvas, ImageCanvas):
        return None
    flats = _flat_maps(maps)
    if flats is None:
        return None
    n = maps["x"].shape[0]
    count = n * n
    plane = canvas.kernel_plane()
    kind, angle, scale, uv, position, colour = carve(
        ((count,), np.int32),
        ((count,), np.float32),
        ((count,), np.float32),
        ((count, 2), np.float32),
        ((count, 3), np.float32),
        ((count, 3), np.float32),
    )
    fixed = np.ascontiguousarray(fixed, dtype=np.float32).reshape(-1)

    def part(start, stop):
        return _plane_objects(
            n,
            n,
            flats[0][start:stop],
            flats[1][start:stop],
            *flats[2:],
            k,
            size,
            fixed,
            *plane,
            kind[start:],
            angle[start:],
            scale[start:],
            uv[start:].reshape(-1),
            position[start:].reshape(-1),
            colour[start:].reshape(-1),
        )

    kept, results = _kept_in_parts(count, part, (kind, angle, scale, uv, position, colour))
    if kept < 0:
        return None
    unfilled = sum(r[1] for r in results)
    arrays = [kind, angle, scale, uv, position, colour]
    if kept < count:  # only the kept objects' rows, in arrays of their own (memory ∝ objects)
        arrays = [a[:kept].copy() for a in arrays]
    kind, angle, scale, uv, position, colour = arrays
    missing = np.isnan(colour[:, 0]) if unfilled else np.zeros(kept, bool)
    normal, tangent = upright(kept)
    placed = {
        "position": position,
        "normal": normal,
        "tangent": tangent,
        "colour": colour,
        "missing": missing,
    }
    return kind, angle, scale, uv, placed


_ONE, _NONE = np.uint64(1), np.uint64(0)
_HALF = np.float32(0.5)


@jit.kernel
def _plane_objects(
    h,
    w,
    u,
    v,
    size_map,
    type_map,
    rotation_map,
    k,
    size,
    fixed,
    pixels,
    rows,
    cols,
    width,
    height,
    kind,
    angle,
    scale,
    uv,
    position,
    colour,
):
    """`_sample_objects`, `ImageCanvas.place` (`_place_kernel`) and `_fix_colours` in one loop
    over the grid points, their float32 operations in their order: each point's corner and
    weights on the (H, W) maps and on the (rows, cols) image (`point_corner`), the maps' and
    the pixels' bilinear samples (`point_lerp`), written out here with unsigned indices (numba
    then emits no code for negative ones). `fixed` is the (K · 3,) library colours (NaN: the
    image's), `pixels` the image's (rows · cols · 3,) RGB; `uv`, `position` and `colour` are
    the flat (k · 2,), (k · 3,), (k · 3,) outputs. Returns (kept, how many kept objects have a
    NaN colour); kept = −1 (nothing to trust) where `_sample_objects` returns −1."""
    dx = _ONE if w > 1 else _NONE
    dy = np.uint64(w) if h > 1 else _NONE
    map_w, map_h = np.float32(w), np.float32(h)
    map_x1, map_y1 = np.float32(w - 1), np.float32(h - 1)
    map_x2, map_y2 = max(w - 2, 0), max(h - 2, 0)
    px = np.uint64(3) if cols > 1 else _NONE
    py = np.uint64(3 * cols) if rows > 1 else _NONE
    image_w, image_h = np.float32(cols), np.float32(rows)
    image_x1, image_y1 = np.float32(cols - 1), np.float32(rows - 1)
    image_x2, image_y2 = max(cols - 2, 0), max(rows - 2, 0)
    kept = _NONE
    unfilled = 0
    for i in range(u.shape[0]):
        ui, vi = u[i], v[i]
        fx = ui * map_w - _HALF
        fy = vi * map_h - _HALF
        if fx != fx or fy != fy:
            return -1, 0
        x0, y0, tx, ty = _clamped_corner(fx, fy, map_x1, map_y1, map_x2, map_y2)
        i00 = np.uint64(y0) * np.uint64(w) + np.uint64(x0)
        i10 = i00 + dy
        state, at, s, r = _map_sample(size_map, type_map, rotation_map, i00, i10, dx, tx, ty, k)
        if state < 0:
            return -1, 0
        if state == 0:
            continue
        kind[kept] = at
        angle[kept] = _TWO_PI * r
        scale[kept] = s * size
        at2, at3 = kept * np.uint64(2), kept * np.uint64(3)
        uv[at2] = ui
        uv[at2 + _ONE] = vi
        position[at3] = (ui - _HALF) * width
        position[at3 + _ONE] = (_HALF - vi) * height
        position[at3 + np.uint64(2)] = _ZERO
        kept += _ONE
        own = np.uint64(at) * np.uint64(3)
        if fixed[own] == fixed[own]:  # not NaN: the library's colour
            for ch in range(3):
                colour[at3 + np.uint64(ch)] = fixed[own + np.uint64(ch)]
            continue
        fx = ui * image_w - _HALF
        fy = vi * image_h - _HALF
        x0, y0, tx, ty = _clamped_corner(fx, fy, image_x1, image_y1, image_x2, image_y2)
        j00 = (np.uint64(y0) * np.uint64(cols) + np.uint64(x0)) * np.uint64(3)
        j10 = j00 + py
        for ch in range(3):
            c = np.uint64(ch)
            colour[at3 + c] = point_lerp(
                pixels[j00 + c],
                pixels[j00 + px + c],
                pixels[j10 + c],
                pixels[j10 + px + c],
                tx,
                ty,
            )
        if colour[at3] != colour[at3]:
            unfilled += 1
    return np.int64(kept), unfilled


@jit.helper
def _clamped_corner(fx, fy, x1, y1, x2, y2):
    """`point_corner`'s corner and weights of a grid position (fx, fy) (not NaN): clamped to
    [0, x1] × [0, y1], the corner (x0, y0) at most (x2, y2), and the weights (tx, ty) from it,
    in its float32 operations."""
    fx = min(max(fx, _ZERO), x1)
    fy = min(max(fy, _ZERO), y1)
    x0 = min(np.int32(fx), x2)
    y0 = min(np.int32(fy), y2)
    return x0, y0, fx - np.float32(x0), fy - np.float32(y0)


def _flat_maps(maps: dict):
    """The five (n, n) maps `_sample_objects` reads, flat, C-contiguous float32; None where the
    kernels are not wanted or a map is not (n, n)."""
    n = maps["x"].shape[0]
    names = ("x", "y", "size", "type", "rotation")
    if not jit.wanted(n * n) or any(maps[name].shape != (n, n) for name in names):
        return None
    return [np.ascontiguousarray(maps[name].reshape(-1), dtype=np.float32) for name in names]


def _colour_by_kind(kind, fixed, colour, palette) -> np.ndarray:
    """The objects' colours: each one's library colour where its kind has one, else the
    canvas' `colour`, else (NaN: a bare mesh) its kind's `palette` colour; written into
    `colour` (copied first if it is read-only) in one loop (`_fix_colours`) where the kernels
    are wanted, and returned."""
    fixed = np.ascontiguousarray(fixed, dtype=np.float32).reshape(-1, 3)
    palette = np.ascontiguousarray(palette, dtype=np.float32).reshape(-1, 3)
    if not colour.flags.writeable:
        colour = colour.copy()
    if jit.wanted(len(kind)) and colour.dtype == np.float32 and colour.shape == (len(kind), 3):
        _fix_colours(kind, fixed, palette, colour)
        return colour
    has_fixed = ~np.isnan(fixed[:, 0])
    if has_fixed.any():
        use = has_fixed[kind]
        colour[use] = fixed[kind[use]]
    missing = np.isnan(colour[:, 0])
    if missing.any():
        colour[missing] = palette[kind[missing]]
    return colour


@jit.kernel
def _fix_colours(kind, fixed, palette, colour):
    """`_colour_by_kind` in one loop (kinds are in the library: `_sample_objects` made them)."""
    for i in range(kind.shape[0]):
        at = kind[i]
        if fixed[at, 0] == fixed[at, 0]:  # not NaN: the library's colour
            colour[i, 0] = fixed[at, 0]
            colour[i, 1] = fixed[at, 1]
            colour[i, 2] = fixed[at, 2]
        elif colour[i, 0] != colour[i, 0]:  # NaN: no colour on the canvas there
            colour[i, 0] = palette[at, 0]
            colour[i, 1] = palette[at, 1]
            colour[i, 2] = palette[at, 2]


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


def _library_from_doc(doc: dict[str, Any]) -> ObjectLibrary:
    from assemblage.library import LibraryError, load_mesh, primitive

    objects = []
    for entry in doc.get("objects", []):
        if not isinstance(entry, dict) or ("primitive" in entry) == ("mesh" in entry):
            raise InputError("the assemblage's library has an entry without primitive or mesh")
        try:
            if "primitive" in entry:
                objects.append(primitive(entry["primitive"], colour=entry.get("colour")))
                continue
            obj = load_mesh(str(entry["mesh"]), name=entry.get("name"), colour=entry.get("colour"))
        except LibraryError as e:
            raise InputError(f"the assemblage's library mesh is not available: {e}") from None
        recorded = entry.get("sha256")
        if recorded is not None and recorded != obj.sha256:
            raise InputError(
                f"the assemblage's library mesh {Path(str(entry['mesh'])).name!r} has changed "
                "since the assemblage was made (its sha256 differs from the recorded one)"
            )
        objects.append(obj)
    return ObjectLibrary(tuple(objects))


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"{type(value).__name__} is not JSON serialisable")
