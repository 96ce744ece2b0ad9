"""A 3D model as canvas: its parametrisation, curvature maps and the surface lookup (u, v) → point.

`MeshCanvas.open(path, uv=..., placement=..., up=...)` reads the mesh (`meshio`), lays it out in
the unit square (`uvlayout`), computes per-vertex Gaussian curvature (`curvature`), builds the
point locator (`locate`) and the lookup tables of the placement mode (`placement`); all of that
is the *preparation*, kept on disk keyed by the content hash of the file and the options, so a
second open is a file read. Under `placement="uv"` canvas (u, v) is the layout's coordinate: for
a file's own texture coordinates exactly u and v as stored (OBJ `vt`), no flip, mapped uniformly
into the unit square only when they leave it; the other modes map (u, v) onto the surface
without dropping points (see `placement`). The terminals are sampled where each grid point lands.
"""

from __future__ import annotations

import contextlib
import json
import os
import time
from collections import OrderedDict
from pathlib import Path

import numpy as np

from assemblage import geometry, jit
from assemblage.blocks import carve
from assemblage.canvas import curvature as _curvature
from assemblage.canvas import placement as _placement
from assemblage.canvas.base import CanvasInfo, FeatureMaps
from assemblage.canvas.locate import TriangleLocator
from assemblage.canvas.meshio import SUFFIXES, content_hash, read_mesh, topology
from assemblage.canvas.uvlayout import METHODS, parametrise, signed_areas
from assemblage.errors import InputError, PreparationCancelled
from assemblage.footprint import footprints, raster_grid, rasterise
from assemblage.sampling import bilinear

#: Version of the prepared arrays; bump it when their meaning, or what makes them, changes (old
#: cache files are ignored). 3: the project's charts are packed by their outlines.
PREPARATION_VERSION = 3
#: Prepared meshes kept in memory per process (re-opening one of them costs a hash of the file).
MEMORY_CACHE = 8
#: Raster side of `coverage` whose cell weights are part of the preparation (other sides are
#: built on first use and kept with the canvas).
COVERAGE_RESOLUTION = 384
#: Points `place` places at a time once they are looked up: each block's corner gather, sums and
#: the azimuthal tangent's temporaries stay small (the (k, 3, 5) corner gather of 262,144 points
#: at once is 31 MB).
PLACE_CHUNK = 16384
#: Points the compiled "surface" placement looks up and places at a time (its barycentrics
#: are a scratch block of this many rows, 1.5 MB, reused block after block).
LOOKUP_CHUNK = 1 << 16
#: Shortest vector `geometry.unit` scales to length 1 (the place kernel's smooth normals).
TINY = geometry.TINY
#: The colour `place` gives a point where the mesh has none (`assemble` then colours it by kind).
NAN32 = np.float32(np.nan)
#: Luminance weights of Pillow's "L" conversion.
LUMA = np.array([0.299, 0.587, 0.114], dtype=np.float32)

_memory: OrderedDict[str, dict] = OrderedDict()
#: What canvases derive on first use from the arrays that `_memory` holds (`_shared`): by the id
#: of those arrays' dict, (that dict, {name: what was derived from it}), the last used last.
_derived: OrderedDict[int, tuple[dict, dict]] = OrderedDict()
#: Dicts of arrays whose derived structures are kept (a mesh's prepared arrays and its placement
#: table are two): search structures and per-face rows are ~250 bytes per face, so they are kept
#: for the meshes in use, not for all `MEMORY_CACHE`.
DERIVED_CACHE = 4


def cache_dir() -> Path:
    """Folder of the preparation cache: `$ASSEMBLAGE_CACHE`, else `$XDG_CACHE_HOME/assemblage`,
    else `~/.cache/assemblage`."""
    if os.environ.get("ASSEMBLAGE_CACHE"):
        return Path(os.environ["ASSEMBLAGE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "assemblage"


class MeshCanvas:
    """A triangle mesh seen as the canvas of a 3D assemblage (paper §4.3, Fig. 4, 7).

    Attributes
    ----------
    vertices : (v, 3) float64 — the mesh merged by position, in the file's frame and units
    faces : (f, 3) int64
    layout : (f, 3, 2) float64 — each face corner's (u, v) in the unit square
    face_normal : (f, 3) float64 unit;  vertex_normal : (v, 3) float64 unit (area weighted)
    face_tangent : (f, 3) float64 unit ⟂ face normal — ∂p/∂u projected onto the face
    curvature : (v,) float64 Gaussian curvature (0 on the boundary);  boundary : (v,) bool
    report : how the mesh was prepared: uv method, used fraction, charts, topology, notes, seconds
    smooth_normals : place() returns interpolated vertex normals instead of face normals
    placement : where grid points land: "uv", "surface", "cylindrical" or "spherical" (resolved
        from "auto": the file's own UVs → "uv", else "surface")
    up : the model's up axis, "y" or "z" (cylindrical and spherical modes, the camera's orbit)
    """

    def __init__(
        self,
        prepared: dict,
        *,
        path: Path | None = None,
        uv: str = "auto",
        smooth_normals: bool = False,
        sha256: str | None = None,
        placement: str = "auto",
        up: str = "auto",
        tables: dict | None = None,
    ):
        self._p = prepared
        self.path = path
        self.uv = uv
        self.sha256 = sha256
        self.smooth_normals = bool(smooth_normals)
        self.report = json.loads(str(prepared["report"]))
        self.placement = _placement.resolve_placement(placement, self.report["method"] == "mesh")
        self.up = _placement.resolve_up(up, path)
        self.report["placement"] = self.placement
        self.report["up"] = self.up
        if tables is None:
            tables = _placement.build(self.placement, self.up, **_table_inputs(prepared))
        self._tables = tables
        if "ray_missed" in tables and float(tables["ray_missed"]) > 0:
            self.report["notes"] = list(self.report["notes"]) + [
                f"{float(tables['ray_missed']):.1%} of the {self.placement} rays miss the model "
                "(they take the nearest surface that a ray meets)"
            ]
        self.vertices = prepared["vertices"]
        self.faces = prepared["faces"]
        self.layout = prepared["layout"]
        self.face_normal = prepared["face_normal"]
        self.vertex_normal = prepared["vertex_normal"]
        self.face_tangent = prepared["face_tangent"]
        self.curvature = prepared["curvature"]
        self.boundary = prepared["boundary"]
        self.locator = TriangleLocator.from_arrays(prepared)
        self._maps: dict[int, FeatureMaps] = {}
        # coverage's raster cell weights by raster side; where the last placed points landed
        self._weights: dict[int, np.ndarray] = {}
        self._placed: tuple | None = None
        tex = prepared.get("texture")
        self._texture = None if tex is None or tex.size == 0 else tex.astype(np.float32) / 255.0
        lum = prepared.get("texture_luminance")
        self._texture_luminance = (
            None if lum is None or lum.size == 0 else lum.astype(np.float32) / 255.0
        )

    # -- opening -----------------------------------------------------------------------------
    @classmethod
    def open(
        cls,
        path: str | os.PathLike,
        uv: str = "auto",
        *,
        placement: str = "auto",
        up: str = "auto",
        smooth_normals: bool = False,
        cache: bool = True,
        atlas_timeout: float | None = None,
        progress=None,
        cancel=None,
    ) -> MeshCanvas:
        """Read and prepare a mesh file (OBJ, PLY, STL, OFF, GLB, glTF).

        Parameters
        ----------
        uv : "auto" — the file's own UVs, else LSCM for a disk, else an atlas (xatlas up to
            30k triangles, else the project's charts); or one of "mesh", "lscm", "atlas" to
            require that method.
        placement : where grid points land (`canvas.placement`): "uv" (the paper's: points
            outside the layout are dropped), "surface" (area-uniform over the layout, none
            dropped), "cylindrical" / "spherical" (angle and height / elevation around the up
            axis, independent of the layout), or "auto": "uv" where the file's own UVs are used,
            else "surface".
        up : the model's up axis: "y", "z" or "auto" (z for STL, else y).
        smooth_normals : orient objects by the interpolated vertex normal, not the face normal.
        cache : read and write the preparation cache (see `cache_dir`).
        atlas_timeout : seconds xatlas may run (default 60, env ASSEMBLAGE_ATLAS_TIMEOUT).
        progress : called as `progress(fraction, what)` while a preparation runs (fraction in
            [0, 1]); not called when the cache has it.
        cancel : a `threading.Event` (or a callable returning True) that stops a running
            preparation with `PreparationCancelled`; xatlas's child process is killed.

        Raises
        ------
        InputError
            One line naming the file and what is wrong with it.
        PreparationCancelled
            When `cancel` was set (nothing is cached).
        """
        path = Path(path)
        if uv not in METHODS:
            raise InputError(f"uv must be one of {', '.join(METHODS)}, not {uv!r}")
        _placement.check(placement, up)
        from assemblage.canvas.meshio import check_file

        check_file(path)
        try:
            sha256 = content_hash(path)
        except PermissionError:
            raise InputError(f"{path}: permission denied") from None
        cancelled = _cancel_hook(cancel)
        key = f"{sha256[:40]}-{uv}-v{PREPARATION_VERSION}"
        prepared = _cached(key, cache)
        if prepared is None:
            prepared = prepare(
                path, uv=uv, atlas_timeout=atlas_timeout, progress=progress, cancelled=cancelled
            )
            if cache:
                _write_cache(cache_dir() / "meshes" / f"{key}.npz", prepared)
        _remember(key, prepared, cache)
        report = json.loads(str(prepared["report"]))
        kind = _placement.resolve_placement(placement, report["method"] == "mesh")
        axis = _placement.resolve_up(up, path)
        tables = {}
        if kind != "uv":
            table_key = f"{key}-{kind}" + (f"-{axis}" if kind != "surface" else "")
            tables = _cached(table_key, cache, folder="placements")
            if tables is None:
                if cancelled is not None and cancelled():
                    raise PreparationCancelled("mesh preparation cancelled")
                if progress is not None:
                    progress(0.95, f"{kind} placement")
                tables = _placement.build(kind, axis, **_table_inputs(prepared))
                if cache:
                    _write_cache(cache_dir() / "placements" / f"{table_key}.npz", tables)
            _remember(table_key, tables, cache)
            if progress is not None:
                progress(1.0, "ready")
        return cls(
            prepared,
            path=path,
            uv=uv,
            smooth_normals=smooth_normals,
            sha256=sha256,
            placement=kind,
            up=axis,
            tables=tables,
        )

    # -- geometry ----------------------------------------------------------------------------
    @property
    def used_fraction(self) -> float:
        """Fraction of the unit square that the layout covers (objects elsewhere are discarded)."""
        return float(self.report["used_fraction"])

    @property
    def area(self) -> float:
        """Surface area of the mesh, in the file's units squared."""
        return float(self.report["area"])

    @property
    def unit(self) -> float:
        """World length of the canvas' unit extent: sqrt(surface area / used fraction) under
        "uv" placement, sqrt(surface area) under the others (where every point lands).

        One unit square of (u, v) then holds, on average, as much world area as a square of this
        side, so a grid cell at size n is about `unit / n` across on the surface — the same
        relation as on the image plane, where the unit is the image's longer side.
        """
        used = self.used_fraction if self.placement == "uv" else 1.0
        return float(np.sqrt(self.area / max(used, 1e-12)))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """World axis-aligned box of the mesh: ((3,) min, (3,) max)."""
        return self.vertices.min(0).astype(float), self.vertices.max(0).astype(float)

    @property
    def info(self) -> CanvasInfo:
        """This canvas as data: kind "mesh", bounds, unit, source file and its sha256, uv option
        and method, used fraction, normals."""
        lo, hi = self.bounds()
        return CanvasInfo(
            kind="mesh",
            bounds=(tuple(lo), tuple(hi)),
            extent=(1.0, 1.0),
            unit=self.unit,
            source=str(self.path) if self.path is not None else None,
            sha256=self.sha256,
            uv=self.uv,
            uv_method=self.report["method"],
            uv_used_fraction=self.used_fraction,
            smooth_normals=self.smooth_normals,
            placement=self.placement,
            up=self.up,
        )

    def model(self) -> tuple[np.ndarray, np.ndarray]:
        """The source model in its own frame and units: vertices (v, 3) float64, faces (f, 3)
        int64 (merged by position) — what a renderer draws under the objects."""
        return self.vertices, self.faces

    def model_colours(self) -> np.ndarray | None:
        """The source model's own colour at each face corner, (f, 3, 3) float32 sRGB in [0, 1]
        (its texture sampled at the corners, or its vertex colours); None where it has neither
        (renderers then draw it light grey)."""
        if getattr(self, "_model_colours", None) is None:
            f = np.repeat(np.arange(len(self.faces)), 3)
            bary = np.tile(np.eye(3), (len(self.faces), 1))
            colour = self._colour(f, bary).reshape(-1, 3, 3)
            self._model_colours = (
                None if np.isnan(colour).any() else np.ascontiguousarray(colour, np.float32)
            )
        return self._model_colours

    def coverage(self, assemblage, resolution: int = COVERAGE_RESOLUTION) -> float:
        """Fraction of the surface area covered by the assemblage's footprints
        (`surface_coverage`)."""
        return surface_coverage(assemblage, self, resolution)

    def coverage_weights(self, resolution: int = COVERAGE_RESOLUTION) -> np.ndarray:
        """(resolution², ) float64, read-only: the surface area per layout area of the face under
        each cell centre of coverage's raster over the unit square (row 0 at v = 1), 0 outside
        the layout. Part of the preparation at `COVERAGE_RESOLUTION` (a cache file written
        before it had them computes them on first use); other sides are built on first use."""
        resolution = int(resolution)
        w = self._weights.get(resolution)
        if w is None:
            if resolution == COVERAGE_RESOLUTION:
                w = self._p.get("coverage_weight")
            if w is None or w.size != resolution * resolution:
                w = coverage_weights(
                    self.locator, self._p["world_area"], self._p["uv_area"], resolution
                )
                if resolution == COVERAGE_RESOLUTION:
                    self._p["coverage_weight"] = w  # kept with the prepared arrays in memory
            w = np.asarray(w, dtype=np.float64)
            w.flags.writeable = False
            self._weights[resolution] = w
        return w

    def landed(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Face (k,) and barycentrics (k, 3) where canvas points uv (k, 2) land, as `lookup`,
        taken from the last `place` call when it placed exactly these float32 points (as
        `assemble` does just before it computes the coverage); else looked up."""
        uv = np.asarray(uv)
        face, bary, _ = self._landing(uv)
        if bary is None:  # the last `place` kept no barycentrics: the same lookup again
            return self.lookup(uv[:, 0], uv[:, 1])
        return face, bary

    def _landing(self, uv: np.ndarray):
        """`landed`, and the layout point of each (k, 2) float32 (the float64 sum rounded,
        as coverage rasterises it) where the last `place` call computed it for these points
        (else None); the barycentrics are None where the last `place` did not keep them."""
        uv = np.asarray(uv)
        last = self._placed
        if (
            last is not None
            and uv.dtype == np.float32
            and uv.shape == (len(last[0]), 2)
            and _same_points(uv, last[0], last[1])
        ):
            return last[2], last[3], last[4]
        face, bary = self.lookup(uv[:, 0], uv[:, 1])
        return face, bary, None

    def locate(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """Face (k,) int64 (-1 outside the layout) and barycentrics (k, 3) of layout points."""
        u = np.asarray(u, dtype=np.float64).ravel()
        v = np.asarray(v, dtype=np.float64).ravel()
        if self.locator.cell_face is None:  # a preparation cached before the locator's shortcut
            self.locator.certify(self.layout)
            self._p["locator_cell_face"] = self.locator.cell_face  # kept in memory with it
        return self.locator.locate(np.stack([u, v], axis=1))

    def lookup(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """Face (k,) int64 and barycentrics (k, 3) where canvas points land under this canvas'
        placement (face -1: dropped, which only "uv" placement does, outside the layout)."""
        if self.placement == "surface":  # (a large query is read as it comes, not copied)
            u, v = np.asarray(u).ravel(), np.asarray(v).ravel()
            return _placement.locate_surface(self._tables, self.layout, u, v, self._surface())
        u = np.asarray(u, dtype=np.float64).ravel()
        v = np.asarray(v, dtype=np.float64).ravel()
        if self.placement == "uv":
            return self.locate(u, v)
        d = self._ray_queries()
        return _placement.locate_rays(self.placement, self._tables, self._planes, u, v, d)

    def _surface(self) -> dict:
        """`placement.surface_queries` of this canvas ("surface" placement): the search
        structures of its table, derived on first use (once per prepared mesh, `_shared`)."""
        d = getattr(self, "_surface_queries", None)
        if d is None:
            d = self._surface_queries = _shared(
                self._tables,
                "surface queries",
                lambda: _placement.surface_queries(self._tables, self.layout),
            )
        return d

    def _ray_queries(self) -> dict:
        """`placement.ray_queries` of this canvas (ray placements), derived on first use (once
        per prepared mesh, `_shared`; the dict is this canvas' own)."""
        d = getattr(self, "_rays", None)
        if d is None:
            if getattr(self, "_planes", None) is None:
                self._planes = _shared(
                    self._p, "planes", lambda: _placement.face_planes(self.vertices, self.faces)
                )

            def make() -> dict:
                made = _placement.ray_queries(self.placement, self._tables, self._planes)
                # whether the planes' unit normals are the face normals, value for value
                # (`place` then takes the normals gathered with the planes)
                made["plane_normals"] = bool(
                    np.array_equal(self._planes[3:6], self.face_normal.T.astype(np.float64))
                )
                return made

            d = self._rays = dict(_shared(self._tables, "ray queries", make))
        return d

    def layout_point(self, u, v) -> tuple[np.ndarray, np.ndarray]:
        """Where canvas points land, in the layout: ((k, 2) float64 layout (u, v), (k,) face,
        -1 where dropped)."""
        face, bary = self.lookup(u, v)
        at = np.maximum(face, 0)
        return np.einsum("kc,kcd->kd", bary, self.layout[at]), face

    def place(
        self, u: np.ndarray, v: np.ndarray, *, valid_only: bool = False
    ) -> dict[str, np.ndarray]:
        """Surface placement of canvas points (u, v), each (k,) in [0, 1].

        Returns `position` (k, 3) — the barycentric point on the face, in the model's frame;
        `normal` (k, 3) unit — the face normal (or the interpolated vertex normal);
        `tangent` (k, 3) unit ⟂ normal — ∂p/∂u of the face projected onto the tangent plane;
        `colour` (k, 3) — the texture or vertex colour, NaN where the mesh has neither (then
        `assemble` uses a palette colour per kind); `valid` (k,) bool — False outside the layout.
        With `valid_only` the four arrays hold only the rows of the valid points (what
        `assemble` keeps), not zeros where the others were.

        The points are looked up at once, then placed `PLACE_CHUNK` at a time, each block from
        its faces and barycentrics to its rows (every step is a function of the point alone,
        so the rows are those of placing all points at once): the block's gathers and sums
        stay in the processor's cache. Large calls (`jit.wanted`) take compiled loops instead,
        a pass per point for the lookup and one for the rest (`_place_kernel`), with the same
        operations: the same rows, bit for bit, on any number of threads (`jit.split`).
        """
        u, v = np.asarray(u), np.asarray(v)
        uf, vf = u.reshape(-1), v.reshape(-1)
        k = len(uf)
        tables = self._face_tables()
        around_axis = self.placement in ("cylindrical", "spherical")
        coloured = self._texture is not None or self._has_corner_colours()
        if k and jit.wanted(k):
            return self._place_compiled(u, v, uf, vf, tables, around_axis, coloured, valid_only)
        # the lookup at once (its table gathers keep one table in cache at a time), the rest
        # in blocks
        planes = None
        if around_axis:
            rays = self._ray_queries()
            face, bary, planes = _placement.ray_landing(
                self.placement, self._tables, self._planes, uf, vf, rays
            )
            if not rays["plane_normals"]:
                planes = None  # the face normals are not the planes' (degenerate faces)
        else:
            face, bary = self.lookup(uf, vf)
        valid, face, bary, at = _landed(face, bary)
        m = len(face)
        where = np.empty((m, 2), np.float32)  # as coverage rasterises them
        position = np.empty((m, 3), np.float32)
        if self.smooth_normals or planes is not None:
            normal = np.empty((m, 3), np.float32)
            tangent = np.empty((m, 3), np.float32)
        else:  # float32 copies of the face tables: the same values as a cast of the gather
            normal = _rows(tables["normal32"], face)
            tangent = _rows(tables["tangent32"], face)
        # NaN: no colour there (a bare mesh), for every point at once
        colour = np.empty((m, 3), np.float32) if coloured else np.full((m, 3), np.nan, np.float32)
        if around_axis:
            centre, basis = self._tables["ray_centre"], self._tables["ray_basis"]
            around = np.empty((3, min(m, PLACE_CHUNK)))
            scratch = np.empty((3, min(m, PLACE_CHUNK)))
        for start in range(0, m, PLACE_CHUNK):
            rows = slice(start, start + PLACE_CHUNK)
            fc, bc = face[rows], bary[rows]
            # the point in the model and in the layout (what coverage rasterises) in one
            # gather and one sum: einsum adds each output column's three products alike
            landing = np.einsum("kc,kcd->kd", bc, _rows(tables["corners"], fc))
            position[rows] = landing[:, :3]  # float64 → float32 as astype casts
            where[rows] = landing[:, 3:]
            if self.smooth_normals:
                corners = _rows(self.faces, fc)
                nrm = geometry.unit(
                    np.einsum("kc,kcd->kd", bc, _rows(self.vertex_normal, corners)),
                    _rows(self.face_normal, fc),
                )
                t = _rows(self.face_tangent, fc)
                tan = geometry.unit(
                    t - (t * nrm).sum(1, keepdims=True) * nrm, _any_perpendicular(nrm)
                )
                normal[rows] = nrm
                tangent[rows] = tan
            elif planes is not None:
                # the face normals as the lookup gathered them with the planes (the same
                # values, checked once per canvas); float32 as the face table's copy
                nrm = planes[3:6, rows].T
                normal[rows] = nrm
            elif around_axis:
                nrm = _rows(self.face_normal, fc)  # float64: the azimuthal tangent uses it
            if around_axis:
                # the zero-angle direction follows x: growing angle around the up axis, into
                # scratch reused block after block
                n = len(fc)
                ok = _placement.azimuthal_components(
                    landing[:, :3].T, nrm.T, centre, basis, around[:, :n], scratch[:, :n]
                )
                if planes is None or self.smooth_normals:
                    np.copyto(tangent[rows], around[:, :n].T, where=ok[:, None])
                else:  # the face tangent only where the azimuthal one is not defined
                    tangent[rows] = around[:, :n].T
                    if not ok.all():
                        off = np.flatnonzero(~ok)
                        tangent[start + off] = _rows(tables["tangent32"], fc[off])
            if coloured:
                colour[rows] = self._colour(fc, bc)
        return self._placed_rows(
            u, v, uf, vf, valid, face, bary, where, valid_only, (position, normal, tangent, colour)
        )

    def _placed_rows(self, u, v, uf, vf, valid, face, bary, where, valid_only, placed):
        """`place`'s result from the rows of the placed points (and where they landed, kept
        for `coverage`)."""
        position, normal, tangent, colour = placed
        k, m = len(uf), len(face)
        everywhere = m == k  # every mode but "uv" places every point
        if u.dtype == np.float32 and v.dtype == np.float32 and u.shape == v.shape == (k,):
            kept = (uf, vf) if everywhere else (uf[valid], vf[valid])
            # one assignment: safe beside other threads
            self._placed = (*kept, face, bary, where)
        if everywhere or valid_only:
            return {
                "position": position,
                "normal": normal,
                "tangent": tangent,
                "colour": colour,
                "valid": valid,
            }
        out = {
            "position": np.zeros((k, 3), np.float32),
            "normal": np.tile(np.float32([0, 0, 1]), (k, 1)),
            "tangent": np.tile(np.float32([1, 0, 0]), (k, 1)),
            "colour": np.full((k, 3), np.nan, np.float32),
        }
        at = np.flatnonzero(valid)
        for name, values in (
            ("position", position),
            ("normal", normal),
            ("tangent", tangent),
            ("colour", colour),
        ):
            out[name][at] = values
        out["valid"] = valid
        return out

    def _place_compiled(self, u, v, uf, vf, tables, around_axis, coloured, valid_only):
        """`place` by the compiled loops: the lookup's kernel, then `_place_kernel` for every
        point placed (position, layout point, normal, tangent and corner colours), the same
        operations as the blocks of `place` — under "surface" placement both a block of
        `LOOKUP_CHUNK` points at a time; a texture's colours are sampled afterwards, as `place`
        samples them. Each pass is split over the threads (`jit.split`), a contiguous run of
        points (of blocks) per thread with its own scratch: every point is placed as in one
        pass, so the rows do not depend on the number of threads."""
        corner = self._p.get("corner_colour")
        by_corner = coloured and self._texture is None
        if around_axis:
            centre = np.asarray(self._tables["ray_centre"], np.float64)
            basis = np.asarray(self._tables["ray_basis"], np.float64)
        else:
            centre, basis = np.zeros(3), np.eye(3)
        no_corners = np.zeros((1, 3, 3), np.float32)

        def place(face, bary, position, where, normal, tangent, colour):
            _place_kernel(
                face,
                bary,
                tables["corners"],
                tables["normal32"],
                tables["tangent32"],
                self.face_normal,
                self.smooth_normals,
                self.faces,
                self.vertex_normal,
                self.face_tangent,
                around_axis,
                centre,
                basis,
                by_corner,
                not coloured,  # NaN: no colour there (a bare mesh)
                corner if by_corner else no_corners,
                position,
                where,
                normal,
                tangent,
                colour,
            )

        if self.placement == "surface" and not (coloured and not by_corner):
            # looked up and placed a block at a time, the block's barycentrics in one scratch
            # array per thread (kept in cache, not 24 bytes a point of fresh memory; `landed`
            # looks them up again where asked)
            k = len(uf)
            *rows, face = _place_rows(k, ((k,), np.int64))
            search = _placement.surface_kernel_arguments(self._surface())
            uq, vq = _placement._flat(uf), _placement._flat(vf)

            def run(first, last, scratch):  # a part's blocks, in its thread's scratch
                for start in range(first, last, LOOKUP_CHUNK):
                    block = slice(start, min(start + LOOKUP_CHUNK, last))
                    b = scratch[: block.stop - start]
                    _placement._surface_kernel(uq[block], vq[block], search, face[block], b)
                    place(face[block], b, *(out[block] for out in rows))

            jit.split(run, jit.parts(k), scratch=lambda: np.empty((LOOKUP_CHUNK, 3)))
            valid, face, bary, at = _landed(face, None)
            if at is not None:  # points the table does not place (none, on a sound table)
                rows = tuple(out[at] for out in rows)
        else:
            valid, face, bary, _ = _landed(*self.lookup(uf, vf))
            rows = _place_rows(len(face))

            def run(first, last):
                block = slice(first, last)
                place(face[block], bary[block], *(out[block] for out in rows))

            jit.split(run, jit.parts(len(face)))
        position, where, normal, tangent, colour = rows
        if coloured and not by_corner:

            def sample(first, last):  # a texture's colours, a block at a time (NumPy's)
                for start in range(first, last, PLACE_CHUNK):
                    block = slice(start, min(start + PLACE_CHUNK, last))
                    colour[block] = self._colour(face[block], bary[block])

            jit.split(sample, jit.parts(len(face)))
        return self._placed_rows(
            u, v, uf, vf, valid, face, bary, where, valid_only, (position, normal, tangent, colour)
        )

    def _face_tables(self) -> dict[str, np.ndarray]:
        """Per-face rows that `place` and `coverage` gather, built on first use: "corners"
        (f, 3, 5) each corner's position and layout (u, v), "normal32" and "tangent32" (f, 3)
        float32 face normal and tangent, "stretch" (f,) the layout's scale per surface length,
        sqrt(layout area / surface area); once per prepared mesh (`_shared`)."""
        tables = getattr(self, "_per_face", None)
        if tables is None:

            def make() -> dict:
                corners = np.empty((len(self.faces), 3, 5))
                corners[:, :, :3] = self.vertices[self.faces]
                corners[:, :, 3:] = self.layout
                return {
                    "corners": corners,
                    "normal32": self.face_normal.astype(np.float32),
                    "tangent32": self.face_tangent.astype(np.float32),
                    "stretch": np.sqrt(self._p["uv_area"] / self._p["world_area"]),
                }

            tables = self._per_face = _shared(self._p, "face tables", make)
        return tables

    # -- maps --------------------------------------------------------------------------------
    def feature_maps(self, n: int) -> FeatureMaps:
        """The terminals' maps at grid size n, each (n, n) float32 in [0, 1]; entry [i, j] is at
        u = (j + 0.5)/n, v = (i + 0.5)/n and samples the surface point that canvas point lands
        on under this canvas' placement.

        `getElliptical` / `getHyperbolic`: the positive / negative part of the per-vertex Gaussian
        curvature, each divided by the 95th percentile of its non-zero values and clipped, then
        interpolated barycentrically over the layout; 0 outside it. `image`: the luminance of the
        texture or vertex colours, 0.5 where the mesh has neither; outside the layout each cell
        takes the value of the nearest cell inside it (so window averages see no false edge).
        """
        maps = self._maps.get(n)
        if maps is None:
            grid: list = []  # where the grid centres land, found once for all three maps

            def landing():
                if not grid:
                    c = (np.arange(n, dtype=np.float64) + 0.5) / n
                    face, bary = self.lookup(*np.meshgrid(c, c))
                    inside = face >= 0
                    f = np.where(inside, face, 0)
                    grid.extend((inside, f, bary))
                return grid

            def made(value: np.ndarray) -> np.ndarray:
                if len(maps.deferred) <= 1:  # the last of the three: the landing is not needed
                    grid.clear()
                return value

            def vertex_map(name: str):
                def make() -> np.ndarray:
                    inside, f, bary = landing()
                    if jit.wanted(len(f)):
                        out = np.empty(len(f), np.float32)
                        values = self._p[name]

                        def run(start, stop):  # a part of the grid per thread
                            at = slice(start, stop)
                            _vertex_map_kernel(
                                inside[at], f[at], bary[at], self.faces, values, out[at]
                            )

                        jit.split(run, jit.parts(len(f)))
                        return made(out.reshape(n, n))
                    values = self._p[name][self.faces[f]].astype(np.float64)
                    out = np.einsum("kc,kc->k", bary, values)
                    clipped = np.where(inside, np.clip(out, 0.0, 1.0), 0.0)
                    return made(clipped.astype(np.float32).reshape(n, n))

                return make

            def image() -> np.ndarray:
                if self._texture_luminance is None and not self._has_corner_colours():
                    # neither texture nor colours: 0.5 wherever the points land, and the
                    # cells outside the layout take a neighbour's 0.5 (the landing is not
                    # needed for it)
                    return made(np.full((n, n), 0.5, np.float32))
                inside, f, bary = landing()
                lum = self._luminance(f, bary)
                if inside.any() and not inside.all():
                    from scipy import ndimage

                    _, (ri, ci) = ndimage.distance_transform_edt(
                        ~inside.reshape(n, n), return_indices=True
                    )
                    lum = lum.reshape(n, n)[ri, ci].reshape(-1)
                return made(np.clip(lum, 0.0, 1.0).astype(np.float32).reshape(n, n))

            maps = FeatureMaps(
                {
                    "image": image,
                    "getElliptical": vertex_map("elliptical"),
                    "getHyperbolic": vertex_map("hyperbolic"),
                }
            )
            maps = self._maps.setdefault(n, maps)  # another thread's, where it came first
        return maps

    def layout_mask(self, n: int) -> np.ndarray:
        """(n, n) bool: grid cells whose centre lands on the surface (row i at v = (i + 0.5)/n):
        those inside the layout under "uv" placement, every cell under the others."""
        c = (np.arange(n, dtype=np.float64) + 0.5) / n
        u, v = np.meshgrid(c, c)
        return (self.lookup(u, v)[0] >= 0).reshape(n, n)

    # -- colour ------------------------------------------------------------------------------
    def _texture_uv(self, f, bary):
        tex = np.einsum("kc,kcd->kd", bary, _rows(self._p["tex_uv"], f))
        return np.mod(tex[:, 0], 1.0), 1.0 - np.mod(tex[:, 1], 1.0)

    def _colour(self, f, bary) -> np.ndarray:
        if self._texture is not None:
            tu, tv = self._texture_uv(f, bary)
            return bilinear(self._texture, tu, tv).astype(np.float32)
        colours = self._p.get("corner_colour")
        if colours is not None and colours.size:
            corner = _rows(colours, f).astype(np.float64)
            return np.einsum("kc,kcd->kd", bary, corner).astype(np.float32)
        return np.full((len(f), 3), np.nan, dtype=np.float32)

    def _has_corner_colours(self) -> bool:
        colours = self._p.get("corner_colour")
        return colours is not None and colours.size > 0

    def _luminance(self, f, bary) -> np.ndarray:
        if self._texture_luminance is not None:
            tu, tv = self._texture_uv(f, bary)
            return bilinear(self._texture_luminance, tu, tv)
        colours = self._p.get("corner_colour")
        if colours is not None and colours.size:
            return np.einsum("kc,kcd->kd", bary, colours[f].astype(np.float64)) @ LUMA.astype(
                np.float64
            )
        return np.full(len(f), 0.5)

    def __repr__(self) -> str:
        r = self.report
        return (
            f"<MeshCanvas {self.path.name if self.path else ''}: {len(self.faces):,} triangles, "
            f"uv={r['method']}, {r['used_fraction']:.0%} of the square used, "
            f"{r['charts']} chart(s), placement={self.placement}>"
        )


# -- preparation -----------------------------------------------------------------------------
def prepare(
    path: Path,
    *,
    uv: str = "auto",
    atlas_timeout: float | None = None,
    progress=None,
    cancelled=None,
) -> dict:
    """Everything a MeshCanvas needs but the placement tables, as a dict of arrays (what the
    cache stores). `progress(fraction, what)` is told how far it is; `cancelled()` is polled
    between steps (True: PreparationCancelled)."""
    start = time.perf_counter()

    def step(fraction: float, what: str) -> None:
        if cancelled is not None and cancelled():
            raise PreparationCancelled(f"{path}: preparation cancelled")
        if progress is not None:
            progress(fraction, what)

    step(0.0, "reading")
    mesh = read_mesh(path)
    v, f = mesh.vertices, mesh.faces
    step(0.1, "topology")
    topo = topology(f, len(v))
    notes = list(mesh.notes)
    if topo.components > 1:
        notes.append(f"{topo.components:,} connected components (each laid out on its own)")
    if topo.nonmanifold_edges:
        notes.append(
            f"{topo.nonmanifold_edges:,} non-manifold edge(s) (edges of more than two triangles)"
        )
    step(0.15, "laying out")
    layout = parametrise(
        v,
        f,
        tex_uv=mesh.tex_uv,
        topology=topo,
        uv=uv,
        atlas_timeout=atlas_timeout,
        label=str(path),
        progress=None if progress is None else lambda x, what: progress(0.15 + 0.7 * x, what),
        cancelled=cancelled,
    )
    step(0.85, "curvature and lookup")
    tri = layout.uv
    p = geometry.triangles(v, f)
    world_area = geometry.areas(p)
    face_normal = geometry.normals(p)
    vertex_normal = geometry.vertex_normals(v, f)
    tangent = _face_tangents(p, tri, face_normal)
    k, boundary = _curvature.gaussian_curvature(v, f)
    elliptical, hyperbolic = _curvature.curvature_parts(k)
    locator = TriangleLocator(tri)
    step(0.9, "coverage table")
    uv_area = np.abs(signed_areas(tri))
    weight = coverage_weights(locator, world_area, uv_area, COVERAGE_RESOLUTION)
    report = {
        "method": layout.method,
        "used_fraction": layout.used_fraction,
        "charts": layout.charts,
        "notes": notes + layout.notes,
        "faces": int(len(f)),
        "vertices": int(len(v)),
        "components": topo.components,
        "boundary_loops": topo.boundary_loops,
        "euler": topo.euler,
        "area": float(world_area.sum()),
        "texture": mesh.texture is not None,
        "vertex_colours": mesh.corner_colour is not None,
        "own_uvs": mesh.tex_uv is not None,
        "seconds": round(time.perf_counter() - start, 3),
    }
    texture = mesh.texture if mesh.texture is not None else np.zeros((0, 0, 3), np.uint8)
    luminance = np.zeros((0, 0), np.uint8)
    if mesh.texture is not None:
        from PIL import Image

        luminance = np.asarray(Image.fromarray(mesh.texture).convert("L"), dtype=np.uint8)
    return {
        "vertices": v,
        "faces": f,
        "layout": tri,
        "face_normal": face_normal,
        "vertex_normal": vertex_normal,
        "face_tangent": tangent,
        "curvature": k,
        "boundary": boundary,
        "elliptical": elliptical,
        "hyperbolic": hyperbolic,
        "world_area": world_area,
        "uv_area": uv_area,
        "coverage_weight": weight,
        "tex_uv": mesh.tex_uv if mesh.tex_uv is not None else np.zeros((0, 3, 2)),
        "corner_colour": mesh.corner_colour
        if mesh.corner_colour is not None
        else np.zeros((0, 3, 3), np.float32),
        "texture": texture,
        "texture_luminance": luminance,
        "report": np.array(json.dumps(report)),
        **locator.to_arrays(),
    }


def _table_inputs(prepared: dict) -> dict:
    """The prepared arrays that `placement.build` needs."""
    return {
        "vertices": prepared["vertices"],
        "faces": prepared["faces"],
        "layout": prepared["layout"],
        "locator": TriangleLocator.from_arrays(prepared),
        "world_area": prepared["world_area"],
        "uv_area": prepared["uv_area"],
    }


def _cancel_hook(cancel):
    """`cancel` (an Event, a callable or None) as a callable returning True once cancelled."""
    if cancel is None:
        return None
    if hasattr(cancel, "is_set"):
        return cancel.is_set
    if callable(cancel):
        return cancel
    raise TypeError("cancel must be a threading.Event or a callable")


def _cached(key: str, cache: bool, folder: str = "meshes") -> dict | None:
    """Prepared arrays from memory or the disk cache (`folder` of it), or None."""
    if not cache:
        return None
    hit = _memory.get(key)
    if hit is None:
        hit = _read_cache(cache_dir() / folder / f"{key}.npz")
    return hit


def _remember(key: str, arrays: dict, cache: bool) -> None:
    if not cache:
        return
    _memory[key] = arrays
    _memory.move_to_end(key)
    while len(_memory) > MEMORY_CACHE:
        _memory.popitem(last=False)
    _forget_derived()


def _shared(source: dict, name: str, make):
    """`make()`, made once per prepared mesh (or placement table) in a process: while the
    memory cache holds `source`, what `make` gave for it before (any canvas opened from it made
    it the same: a function of those arrays alone), else made now and kept with it; `make()`
    alone where the cache does not hold it. So a canvas re-opened from memory finds the
    search structures, per-face rows and planes of the canvases before it, for every n."""
    if not any(held is source for held in list(_memory.values())):
        return make()
    entry = _derived.get(id(source))
    if entry is None or entry[0] is not source:
        _forget_derived()
        entry = _derived[id(source)] = (source, {})
        while len(_derived) > DERIVED_CACHE:
            _derived.popitem(last=False)
    else:
        with contextlib.suppress(KeyError):  # dropped by another thread meanwhile
            _derived.move_to_end(id(source))
    made = entry[1].get(name)
    if made is None:
        made = entry[1][name] = make()  # two threads at once make the same: either is kept
    return made


def _forget_derived() -> None:
    """Drop what was derived from arrays the memory cache no longer holds."""
    held = {id(arrays) for arrays in list(_memory.values())}
    for at in list(_derived):
        if at not in held:  # (an entry keeps its arrays alive: no other dict has that id)
            _derived.pop(at, None)


def _rows(table: np.ndarray, index: np.ndarray) -> np.ndarray:
    """table[index] for an index array into the first axis: the same rows, gathered by
    `np.take`, several times faster than fancy indexing for many small rows."""
    return np.take(table, index, axis=0)


def _face_tangents(p: np.ndarray, tri: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """∂p/∂u of each face (from its corner positions p (f, 3, 3) and UVs tri (f, 3, 2)), projected
    onto the face plane and normalised: (f, 3); any perpendicular where the UVs are degenerate."""
    e1, e2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    d1, d2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    det = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    ok = np.abs(det) > 1e-300
    safe = np.where(ok, det, 1.0)
    dp_du = (e1 * d2[:, 1:2] - e2 * d1[:, 1:2]) / safe[:, None]
    dp_du = dp_du - (dp_du * normal).sum(1, keepdims=True) * normal
    return geometry.unit(np.where(ok[:, None], dp_du, 0.0), _any_perpendicular(normal))


def _landed(face, bary) -> tuple:
    """The points a lookup placed: (valid, their faces, their barycentrics (None where bary
    is), their indices or None where every point landed)."""
    valid = face >= 0
    if valid.all():
        return valid, face, bary, None
    at = np.flatnonzero(valid)
    return valid, face[at], None if bary is None else bary[at], at


def _place_rows(k: int, *extra) -> tuple:
    """The rows `_place_kernel` writes for k points, uninitialised (the kernel writes every
    row, but a texture's colours, sampled into theirs afterwards): position (k, 3) float32,
    layout point (k, 2) float32, normal and tangent (k, 3) float32, colour (k, 3) float32;
    then an array of each (shape, dtype) in `extra`. Carved from one huge-page-aligned block
    (`blocks.carve`): at 1M points 56 MB of fresh memory, faulted in 2 MB at a time rather
    than 4 KB at a time."""
    rows = tuple(((k, width), np.float32) for width in (3, 2, 3, 3, 3))
    return tuple(carve(*rows, *extra))


@jit.kernel
def _place_kernel(
    face, bary, corners, normal32, tangent32, face_normal, smooth, faces, vertex_normal,
    face_tangent, around_axis, centre, basis, by_corner, bare, corner_colour, position, where,
    normal, tangent, colour
):  # fmt: skip
    """The blocks of `MeshCanvas.place` compiled, a point at a time: the barycentric sums of
    each corner row (as einsum "kc,kcd->kd" adds them: 0 + p0 + p1 + p2), position float32 and
    layout point, the face's float32 normal and tangent (or, `smooth`, the interpolated vertex
    normal and the face tangent made ⟂ to it) — around the up axis the azimuthal tangent where
    it is defined (`placement.azimuthal_components`, the same float64 operations) — and the
    corner colours' sum where `by_corner`, NaN where `bare` (no colour there)."""
    ux, uy, uz = basis[2, 0], basis[2, 1], basis[2, 2]
    for k in range(face.shape[0]):
        f = face[k]
        b0 = bary[k, 0]
        b1 = bary[k, 1]
        b2 = bary[k, 2]
        x = 0.0 + b0 * corners[f, 0, 0] + b1 * corners[f, 1, 0] + b2 * corners[f, 2, 0]
        y = 0.0 + b0 * corners[f, 0, 1] + b1 * corners[f, 1, 1] + b2 * corners[f, 2, 1]
        z = 0.0 + b0 * corners[f, 0, 2] + b1 * corners[f, 1, 2] + b2 * corners[f, 2, 2]
        position[k, 0] = np.float32(x)
        position[k, 1] = np.float32(y)
        position[k, 2] = np.float32(z)
        where[k, 0] = 0.0 + b0 * corners[f, 0, 3] + b1 * corners[f, 1, 3] + b2 * corners[f, 2, 3]
        where[k, 1] = 0.0 + b0 * corners[f, 0, 4] + b1 * corners[f, 1, 4] + b2 * corners[f, 2, 4]
        if smooth:
            # geometry.unit of the interpolated vertex normals (the face normal where it is
            # shorter than TINY), the face tangent made ⟂ to it (`_any_perpendicular` where
            # that is too short): the same float64 operations as `place`'s NumPy blocks
            c0, c1, c2 = faces[f, 0], faces[f, 1], faces[f, 2]
            m0 = 0.0 + b0 * vertex_normal[c0, 0] + b1 * vertex_normal[c1, 0]
            m0 += b2 * vertex_normal[c2, 0]
            m1 = 0.0 + b0 * vertex_normal[c0, 1] + b1 * vertex_normal[c1, 1]
            m1 += b2 * vertex_normal[c2, 1]
            m2 = 0.0 + b0 * vertex_normal[c0, 2] + b1 * vertex_normal[c1, 2]
            m2 += b2 * vertex_normal[c2, 2]
            length = np.sqrt(m0 * m0 + m1 * m1 + m2 * m2)
            if length > TINY:
                n0, n1, n2 = m0 / length, m1 / length, m2 / length
            else:
                n0, n1, n2 = face_normal[f, 0], face_normal[f, 1], face_normal[f, 2]
            a0, a1, a2 = face_tangent[f, 0], face_tangent[f, 1], face_tangent[f, 2]
            dot = a0 * n0 + a1 * n1 + a2 * n2
            a0 = a0 - dot * n0
            a1 = a1 - dot * n1
            a2 = a2 - dot * n2
            length = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
            if length > TINY:
                a0, a1, a2 = a0 / length, a1 / length, a2 / length
            else:  # n × (1, 0, 0), or n × (0, 1, 0) where n is near x, as np.cross forms it
                h0, h1 = (1.0, 0.0) if abs(n0) < 0.9 else (0.0, 1.0)
                h2 = 0.0
                a0 = n1 * h2 - n2 * h1
                a1 = n2 * h0 - n0 * h2
                a2 = n0 * h1 - n1 * h0
                length = np.sqrt(a0 * a0 + a1 * a1 + a2 * a2)
                a0, a1, a2 = a0 / length, a1 / length, a2 / length
            normal[k, 0] = np.float32(n0)
            normal[k, 1] = np.float32(n1)
            normal[k, 2] = np.float32(n2)
            tangent[k, 0] = np.float32(a0)
            tangent[k, 1] = np.float32(a1)
            tangent[k, 2] = np.float32(a2)
        else:
            n0, n1, n2 = face_normal[f, 0], face_normal[f, 1], face_normal[f, 2]
            for d in range(3):
                normal[k, d] = normal32[f, d]
                tangent[k, d] = tangent32[f, d]
        if around_axis:
            rx = x - centre[0]
            ry = y - centre[1]
            rz = z - centre[2]
            t0 = rz * uy - uz * ry
            t1 = rx * uz - ux * rz
            t2 = ry * ux - uy * rx
            dot = t0 * n0 + t2 * n2 + t1 * n1 + 0.0
            t0 -= dot * n0
            t1 -= dot * n1
            t2 -= dot * n2
            length = np.sqrt(t0 * t0 + t2 * t2 + t1 * t1 + 0.0)
            if length > 1e-12:
                tangent[k, 0] = np.float32(t0 / length)
                tangent[k, 1] = np.float32(t1 / length)
                tangent[k, 2] = np.float32(t2 / length)
        if by_corner:
            for d in range(3):
                c0 = np.float64(corner_colour[f, 0, d])
                c1 = np.float64(corner_colour[f, 1, d])
                c2 = np.float64(corner_colour[f, 2, d])
                colour[k, d] = np.float32(0.0 + b0 * c0 + b1 * c1 + b2 * c2)
        elif bare:
            for d in range(3):
                colour[k, d] = NAN32


@jit.kernel
def _vertex_map_kernel(inside, face, bary, faces, values, out):
    """A per-vertex map (`feature_maps`' curvature maps) at landed points, a point at a time:
    the barycentric sum of its face's corner values in float64 (as einsum "kc,kc->k" adds
    them: 0 + v0 + v1 + v2), clipped to [0, 1] as np.clip clips (NaN stays, −0.0 becomes 0),
    0 where the point is not inside; into out (k,) float32."""
    for k in range(face.shape[0]):
        if not inside[k]:
            out[k] = np.float32(0.0)
            continue
        f = face[k]
        x = 0.0 + bary[k, 0] * np.float64(values[faces[f, 0]])
        x += bary[k, 1] * np.float64(values[faces[f, 1]])
        x += bary[k, 2] * np.float64(values[faces[f, 2]])
        if not np.isnan(x):
            x = x if x > 0.0 else 0.0
            x = x if x < 1.0 else 1.0
        out[k] = np.float32(x)


def _same_points(uv: np.ndarray, u: np.ndarray, v: np.ndarray) -> bool:
    """Whether the columns of uv (k, 2) equal u and v (k,) value for value, as np.array_equal
    compares them (NaN equals nothing); large ones by `_same_points_kernel`, a part of the
    points per thread."""
    if not jit.wanted(len(u)):
        return bool(np.array_equal(uv[:, 0], u) and np.array_equal(uv[:, 1], v))

    def run(start, stop) -> bool:
        return bool(_same_points_kernel(uv[start:stop], u[start:stop], v[start:stop]))

    return all(jit.split(run, jit.parts(len(u))))


@jit.kernel
def _same_points_kernel(uv, u, v):
    """`_same_points` compiled: False at the first point that differs (or is NaN)."""
    for k in range(u.shape[0]):
        if not (uv[k, 0] == u[k] and uv[k, 1] == v[k]):
            return False
    return True


def _any_perpendicular(normal: np.ndarray) -> np.ndarray:
    """A unit vector ⟂ each unit normal: (k, 3)."""
    helper = np.where((np.abs(normal[:, 0]) < 0.9)[:, None], [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t = np.cross(normal, helper)
    return t / np.linalg.norm(t, axis=1, keepdims=True)


def _read_cache(file: Path) -> dict | None:
    try:
        with np.load(file, allow_pickle=False) as data:
            return {name: data[name] for name in data.files}
    except (OSError, ValueError, KeyError, EOFError):
        return None  # missing or damaged: prepare again


def _write_cache(file: Path, prepared: dict) -> None:
    tmp = file.with_name(f".{file.name}.tmp-{os.getpid()}")
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        with open(tmp, "wb") as out:
            np.savez(out, **prepared)
        os.replace(tmp, file)
    except OSError:
        try:
            tmp.unlink()
        except OSError:
            pass  # a read-only or full cache only costs the next open its preparation time


# -- coverage --------------------------------------------------------------------------------
def coverage_weights(locator, world_area, uv_area, resolution: int) -> np.ndarray:
    """(resolution², ) float64: the surface area per layout area of the face whose layout
    triangle holds each cell centre of a raster over the unit square (row 0 at v = 1), 0 where
    no triangle does; `locator` is the layout's `TriangleLocator`."""
    density = np.where(uv_area > 0, world_area / np.where(uv_area > 0, uv_area, 1.0), 0.0)
    c = (np.arange(resolution, dtype=np.float64) + 0.5) / resolution
    u, v = np.meshgrid(c, 1.0 - c)  # raster row 0 is the top of the square, v = 1
    cell_face, _ = locator.locate(np.stack([u.ravel(), v.ravel()], axis=1))
    inside = cell_face >= 0
    return np.where(inside, density[np.where(inside, cell_face, 0)], 0.0)


def surface_coverage(
    assemblage, canvas: MeshCanvas, resolution: int = COVERAGE_RESOLUTION
) -> float:
    """Fraction of the mesh's surface area covered by the objects' footprints.

    Computed in UV space: each footprint (the library object's box or disc, turned by `angle`)
    is scaled by the UV-per-world stretch sqrt(uv area / world area) of the face it sits on and
    rasterised over the unit square at `resolution`²; each raster cell inside the layout is then
    weighted by the world area per UV area of its face, so the result is a fraction of the surface,
    not of the layout. `canvas` is the mesh the assemblage was built on.

    The cell weights are a table of the canvas (`MeshCanvas.coverage_weights`, prepared with
    the mesh), and where the objects landed is what `place` found for them, so a call costs
    the rasterisation of the footprints.
    """
    a = assemblage
    weight = canvas.coverage_weights(resolution)
    total = weight.sum()
    if not total > 0:
        return 0.0
    if not len(a):
        return 0.0
    obj_face, bary, where = canvas._landing(a.uv)
    if where is None:  # not from the last `place`: the same sum on the layout's corners
        at = np.maximum(obj_face, 0)
        where = np.einsum("kc,kcd->kd", bary, _rows(canvas.layout, at))
    # sqrt(uv area / world area) of each face, a table of the canvas (world > 0 on every face)
    stretch = canvas._face_tables()["stretch"]
    if jit.wanted(len(where)):
        mask = _coverage_mask(where, obj_face, stretch, a, resolution)
        if mask is not None:
            return float((mask.reshape(-1) * weight).sum() / total)
    stretch = np.take(stretch, np.maximum(obj_face, 0))
    if not (obj_face >= 0).all():
        stretch[obj_face < 0] = 0.0
    half, round_ = footprints(a)
    scaled = np.empty((len(half), 2))
    for axis in range(2):  # half · stretch, a column at a time (the same products)
        np.multiply(half[:, axis], stretch, out=scaled[:, axis])
    mask, _ = rasterise(where, scaled, round_, a.angle, UNIT_SQUARE, resolution)
    return float((mask.reshape(-1) * weight).sum() / total)


#: The rectangle coverage rasterises: the unit square of the layout.
UNIT_SQUARE = ((0.0, 0.0), (1.0, 1.0))
HALF32, MARGIN32, ONE32, TWO32 = np.float32(0.5), np.float32(1e-3), np.float32(1), np.float32(2)
#: Whether NumPy computes a float32 array minus a float64 scalar in float64 (NumPy 2), as
#: `footprint.cell_units` then measures the centres, or in float32 (NumPy 1's value-based
#: casting).
WIDE_CENTRES = np.subtract(np.ones(1, np.float32), np.float64(0.5)).dtype == np.float64


def _coverage_mask(where, face, stretch, a, resolution: int) -> np.ndarray | None:
    """`surface_coverage`'s raster mask of the footprints by one compiled loop over the
    objects (`_coverage_kernel`): each footprint's half sizes (`footprints`: its kind's
    footprint times its scale, float32) times the stretch of its face (0 where it has none),
    its centre at its layout point `where` (k, 2), measured in raster cells as
    `footprint.cell_units` measures them, and its cells marked as `footprint.rasterise` marks
    them over `UNIT_SQUARE` — the same operations, so the same cells; the cosines and sines are
    NumPy's. None where a kind is not in the library (the NumPy path then says so).

    The objects are split over the threads (`jit.split`), contiguous parts each marking the
    mask of the thread that takes it; a cell is covered where any footprint covers it, so the
    threads' masks OR'ed are the mask of one pass, whatever the number of threads."""
    x0, y1, cell, rows, cols = raster_grid(UNIT_SQUARE, resolution)
    prints = np.array([o.footprint for o in a.library], dtype=np.float32).reshape(-1, 3)
    angle = np.asarray(a.angle, dtype=np.float32)
    kind, scale = np.asarray(a.kind), np.asarray(a.scale)
    stretch = np.asarray(stretch, np.float64)
    size = (rows + 2) * (cols + 2)

    def run(start, stop, mask) -> bool:
        at = slice(start, stop)
        return _coverage_kernel(
            where[at],
            face[at],
            stretch,
            kind[at],
            scale[at],
            prints,
            np.cos(angle[at]),  # NumPy's float32 cos and sin (a kernel's would round otherwise)
            np.sin(angle[at]),
            WIDE_CENTRES,
            float(x0),
            float(y1),
            float(cell),
            rows,
            cols,
            mask,
        )

    def blank():
        return np.zeros(size, dtype=bool)

    parts = jit.parts(len(where)) or [(0, 0)]  # (no objects: an empty mask)
    done, masks = jit.split(run, parts, scratch=blank)
    if not all(done):
        return None
    mask = masks[0]
    for other in masks[1:]:
        mask |= other
    return np.ascontiguousarray(mask.reshape(rows + 2, cols + 2)[1:-1, 1:-1])


@jit.kernel
def _coverage_kernel(
    where, face, stretch, kind, scale, prints, cos, sin, wide, x0, y1, cell, rows, cols, mask
):
    """`footprint._draw_part` / `_mark` without colours, a footprint at a time, from the
    object's layout point, face, kind and scale, float32 as there: the centre and half sizes
    in raster cells (`cell_units` of `footprints` times the face's stretch), the turned box's
    half extents (a hair wider), its first column and row and their counts cut to the raster,
    and each of its cells tested from the offset to the centre's own cell; marks the bordered
    raster `mask` ((rows + 2)·(cols + 2),). False (at once) where a kind is not in `prints`."""
    x0_32, y1_32, cell32 = np.float32(x0), np.float32(y1), np.float32(cell)
    width = cols + 2
    fcols = np.float32(cols)
    frows = np.float32(rows)
    for k in range(where.shape[0]):
        which = kind[k]
        if not 0 <= which < prints.shape[0]:
            return False
        f = face[k]
        st = stretch[f] if f >= 0 else 0.0
        # `footprints`' float32 half sizes (the product in the scale's type, as np.multiply
        # into float32 takes it), times the stretch in float64, then divided as `cell_units`
        # divides them: in float32
        hxk = np.float32(np.float64(np.float32(prints[which, 0] * scale[k])) * st) / cell32
        hyk = np.float32(np.float64(np.float32(prints[which, 1] * scale[k])) * st) / cell32
        cx = np.float32(where[k, 0])  # `cell_units` takes the centres as float32
        cy = np.float32(where[k, 1])
        if wide:
            gx = np.float32((np.float64(cx) - x0) / cell)
            gy = np.float32((y1 - np.float64(cy)) / cell)
        else:
            gx = (cx - x0_32) / cell32
            gy = (y1_32 - cy) / cell32
        c, s = cos[k], sin[k]
        ac, as_ = abs(c), abs(s)
        ex = ac * hxk + as_ * hyk + MARGIN32
        ey = as_ * hxk + ac * hyk + MARGIN32
        first_x = np.ceil(gx - ex - HALF32)
        first_y = np.ceil(gy - ey - HALF32)
        if not (first_x + HALF32 <= gx + ex and first_y + HALF32 <= gy + ey):
            continue  # no cell centre in the box
        span_x = np.floor(TWO32 * ex) + ONE32
        span_y = np.floor(TWO32 * ey) + ONE32
        last_x = min(first_x + span_x, fcols)
        last_y = min(first_y + span_y, frows)
        if first_x < 0:
            first_x = np.float32(0.0)
        if first_y < 0:
            first_y = np.float32(0.0)
        span_x = last_x - first_x
        span_y = last_y - first_y
        if not (span_x > 0 and span_y > 0):
            continue
        fx, fy = np.floor(gx), np.floor(gy)
        ix, iy = int(fx), int(fy)
        bx, by = int(first_x - fx), int(first_y - fy)
        ox = (fx - gx) + HALF32
        oy = (gy - fy) - HALF32
        disc = prints[which, 2] > 0
        for j in range(int(span_y)):
            ry = j + by
            dy = oy - np.float32(ry)
            row = ry + iy
            if row < -1:
                row = -1
            elif row > rows:
                row = rows
            base = (row + 1) * width
            for i in range(int(span_x)):
                rx = i + bx
                col = rx + ix
                if col < -1:
                    col = -1
                elif col > cols:
                    col = cols
                at = base + col + 1
                if mask[at]:  # marked already: its test cannot change it
                    continue
                dx = np.float32(rx) + ox
                lx = abs(c * dx + s * dy) / hxk
                ly = abs(c * dy - s * dx) / hyk
                if disc:
                    inside = lx * lx + ly * ly <= ONE32
                else:
                    inside = lx <= ONE32 and ly <= ONE32
                if inside:
                    mask[at] = True
    return True


__all__ = [
    "MeshCanvas",
    "SUFFIXES",
    "cache_dir",
    "coverage_weights",
    "prepare",
    "surface_coverage",
]
