"""Parametrisation of a mesh into the unit square: own UVs, LSCM, xatlas, and a fallback atlas.

Every layout is per face corner, `(f, 3, 2)` float64, in the merged mesh's face order, mapped into
the unit square by one uniform scale with its bounding-box minimum at (0, 0), and checked for
overlapping triangles (`overlapping_pairs`). `parametrise` tries, for `uv="auto"`: the file's own
UVs; free-boundary LSCM (libigl) on a disk; xatlas in a child process with a timeout; and last
`chart_layout`, which always succeeds.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from assemblage import geometry, process
from assemblage.errors import InputError, LayoutError

METHODS = ("auto", "mesh", "lscm", "atlas")
#: Seconds xatlas may run before the fallback atlas is used (env ASSEMBLAGE_ATLAS_TIMEOUT).
ATLAS_TIMEOUT = 120.0
#: Meshes with more triangles than this skip xatlas (measured: > 300 s at 327k faces).
ATLAS_MAX_FACES = 250_000
#: xatlas packing resolution (texels on a side).
ATLAS_RESOLUTION = 1024
#: Overlap tolerance, as a fraction of the layout's extent.
OVERLAP_EPS = 1e-9
#: Overlapping area a layout may have, as a fraction of its used area: real files have a few
#: flipped slivers (spot's own UVs: 5 pairs, 3e-8 of the square) that matter to no placement.
OVERLAP_AREA_TOLERANCE = 1e-4
#: Overlapping pairs beyond which a layout is refused without measuring the overlapped area.
OVERLAP_PAIRS_LIMIT = 20_000
WORKER = Path(__file__).with_name("_xatlas_worker.py")


@dataclass
class Layout:
    """A checked layout: corner UVs (f, 3, 2) in the unit square, the method that made it, the
    used fraction of the unit square, the chart count, and what was tried before it."""

    uv: np.ndarray
    method: str
    used_fraction: float
    charts: int
    notes: list[str] = field(default_factory=list)


def parametrise(
    vertices,
    faces,
    *,
    tex_uv=None,
    topology=None,
    uv: str = "auto",
    atlas_timeout: float | None = None,
    label: str = "mesh",
) -> Layout:
    """The layout of a merged mesh by the method `uv` (see module docstring).

    Raises
    ------
    InputError
        When an explicitly requested method cannot be used on this mesh.
    """
    if uv not in METHODS:
        raise InputError(f"uv must be one of {', '.join(METHODS)}, not {uv!r}")
    timeout = (
        atlas_timeout
        if atlas_timeout is not None
        else float(os.environ.get("ASSEMBLAGE_ATLAS_TIMEOUT", ATLAS_TIMEOUT))
    )
    notes: list[str] = []

    def checked(tri: np.ndarray, method: str) -> Layout:
        tri = normalise(tri)
        used = float(np.abs(signed_areas(tri)).sum())
        bad = overlapping_pairs(tri)
        if len(bad):
            what = f"the {method} layout has {len(bad):,} overlapping triangle pair(s)"
            if len(bad) > OVERLAP_PAIRS_LIMIT:
                raise LayoutError(f"{label}: {what}")
            overlap = overlap_area(tri, bad)
            if overlap > OVERLAP_AREA_TOLERANCE * used:
                raise LayoutError(f"{label}: {what}, {overlap / used:.2%} of its area")
            notes.append(f"{what} ({overlap / used:.1e} of its area; accepted)")
        return Layout(tri, method, used, count_charts(tri), notes)

    if uv in ("auto", "mesh"):
        if tex_uv is None:
            if uv == "mesh":
                raise InputError(
                    f"{label}: the mesh has no texture coordinates of its own (use uv='auto')"
                )
            notes.append("no texture coordinates in the file")
        else:
            try:
                return checked(tex_uv, "mesh")
            except LayoutError as e:
                if uv == "mesh":
                    raise InputError(
                        f"{e} (the file's own UVs; use uv='lscm' or 'atlas')"
                    ) from None
                notes.append(str(e).split(": ", 1)[1])
    if uv in ("auto", "lscm"):
        if topology is not None and not topology.is_disk:
            if uv == "lscm":
                raise InputError(
                    f"{label}: LSCM needs a disk (one boundary loop, one component); "
                    f"this mesh is {topology.describe()}"
                )
            notes.append(f"not a disk ({topology.describe()}): no LSCM")
        else:
            try:
                return checked(lscm(vertices, faces), "lscm")
            except LayoutError as e:
                if uv == "lscm":
                    raise InputError(f"{e} (use uv='atlas')") from None
                notes.append(str(e).split(": ", 1)[1])
    if len(faces) > ATLAS_MAX_FACES:
        notes.append(
            f"{len(faces):,} triangles: more than xatlas handles in time ({ATLAS_MAX_FACES:,})"
        )
    else:
        try:
            return checked(xatlas_layout(vertices, faces, timeout=timeout), "atlas")
        except LayoutError as e:
            notes.append(str(e).split(": ", 1)[-1])
    return checked(chart_layout(vertices, faces), "charts")


# -- methods ---------------------------------------------------------------------------------
def lscm(vertices, faces) -> np.ndarray:
    """Free-boundary least-squares conformal map of a disk (libigl), two far boundary vertices
    pinned: (f, 3, 2) corner UVs, oriented like the faces."""
    import igl

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    loop = np.asarray(igl.boundary_loop(f), dtype=np.int64)
    if len(loop) < 3:
        raise LayoutError("mesh: LSCM found no boundary loop")
    far = loop[np.argmax(np.linalg.norm(v[loop] - v[loop[0]], axis=1))]
    b = np.array([loop[0], far], dtype=np.int64)
    bc = np.array([[0.0, 0.0], [1.0, 0.0]])
    result = igl.lscm(v, f, b, bc)
    uv = np.asarray(result[0] if isinstance(result, tuple) else result, dtype=np.float64)
    if uv.shape != (len(v), 2) or not np.isfinite(uv).all():
        raise LayoutError("mesh: LSCM gave no finite solution")
    tri = uv[f]
    if signed_areas(tri).sum() < 0:  # a mirror image is as good; keep the faces' orientation
        tri[..., 0] *= -1
    return tri


def xatlas_layout(
    vertices, faces, *, timeout: float, resolution: int = ATLAS_RESOLUTION
) -> np.ndarray:
    """xatlas charts and packing, run in a child process: (f, 3, 2) corner UVs.

    Raises LayoutError when the child crashes, runs past `timeout` seconds or gives a layout that
    does not match the faces.
    """
    f = np.asarray(faces, dtype=np.int64)
    with tempfile.TemporaryDirectory(prefix="assemblage-xatlas-") as tmp:
        source, target = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(source, vertices=np.asarray(vertices, dtype=np.float32), faces=f.astype(np.uint32))
        try:
            done = process.run(
                [sys.executable, str(WORKER), str(source), str(target), str(int(resolution))],
                timeout=timeout,
                stdin=subprocess.DEVNULL,
            )
        except subprocess.TimeoutExpired:
            raise LayoutError(f"mesh: xatlas ran past its timeout of {timeout:g} s") from None
        if done.returncode != 0 or not target.exists():
            why = (
                f"signal {-done.returncode}"
                if done.returncode < 0
                else f"exit status {done.returncode}"
            )
            raise LayoutError(f"mesh: xatlas failed ({why})")
        with np.load(target) as out:
            vmapping, indices, uvs = (
                out["vmapping"].astype(np.int64),
                out["indices"].astype(np.int64),
                out["uvs"],
            )
    if indices.shape != f.shape or not np.array_equal(vmapping[indices], f):
        raise LayoutError("mesh: xatlas changed the faces")
    return np.asarray(uvs, dtype=np.float64)[indices]


def chart_layout(vertices, faces) -> np.ndarray:
    """A layout that always exists: charts of faces facing one of the six axis directions,
    projected along it, packed on shelves; a chart that overlaps itself is split into single
    triangles, which cannot. (f, 3, 2) corner UVs in world units."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = v[f]
    normal = geometry.normals(p)
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    own = normal @ axes.T
    smooth = _smoothed_face_normals(v, f, normal) @ axes.T
    smooth[own < 0.2] = -np.inf  # projection must keep every triangle's orientation
    label = np.argmax(smooth, axis=1)
    charts = geometry.face_components(f, label)
    tri = np.zeros((len(f), 3, 2))
    for k in range(6):
        a = axes[k]
        e1 = np.eye(3)[(k + 1) % 3]
        e2 = np.cross(a, e1)
        sel = label == k
        tri[sel, :, 0] = p[sel] @ e1
        tri[sel, :, 1] = p[sel] @ e2
    packed = pack_charts(tri, charts)
    bad = overlapping_pairs(normalise(packed))
    if len(bad):
        split = np.isin(charts, np.unique(charts[bad.ravel()]))
        tri[split] = _flat_triangles(p[split])
        charts = charts.copy()
        charts[split] = charts.max() + 1 + np.arange(int(split.sum()))
        packed = pack_charts(tri, charts)
    return packed


def pack_charts(tri: np.ndarray, charts: np.ndarray, *, padding: float | None = None) -> np.ndarray:
    """Translate each chart (faces with one chart id) onto shelves without overlap: (f, 3, 2)."""
    ids, inverse = np.unique(charts, return_inverse=True)
    m = len(ids)
    lo = np.full((m, 2), np.inf)
    hi = np.full((m, 2), -np.inf)
    np.minimum.at(lo, inverse, tri.min(1))
    np.maximum.at(hi, inverse, tri.max(1))
    size = hi - lo
    if padding is None:
        padding = 0.004 * float(np.sqrt((size[:, 0] * size[:, 1]).sum() + 1e-300))
    w, h = size[:, 0] + padding, size[:, 1] + padding
    width = max(float(w.max()), float(np.sqrt((w * h).sum())) * 1.05)
    order = np.argsort(-h, kind="stable")
    x = y = shelf = 0.0
    offset = np.zeros((m, 2))
    for i in order.tolist():
        if x + w[i] > width and x > 0:
            x, y, shelf = 0.0, y + shelf, 0.0
        offset[i] = (x, y)
        x += w[i]
        shelf = max(shelf, h[i])
    return tri - lo[inverse][:, None, :] + offset[inverse][:, None, :]


# -- checks ----------------------------------------------------------------------------------
def normalise(tri: np.ndarray) -> np.ndarray:
    """Map corner UVs into the unit square: kept as they are when inside it, otherwise
    `(uv − min) / max(extent)` (one uniform scale, bounding-box minimum at (0, 0))."""
    tri = np.asarray(tri, dtype=np.float64)
    lo, hi = tri.reshape(-1, 2).min(0), tri.reshape(-1, 2).max(0)
    if (lo >= 0).all() and (hi <= 1).all():
        return tri.copy()
    extent = float((hi - lo).max())
    if not extent > 0:
        raise LayoutError("mesh: the layout has no extent")
    return (tri - lo) / extent


def signed_areas(tri: np.ndarray) -> np.ndarray:
    """Signed area of each layout triangle: (f,) float64 (> 0 counter-clockwise)."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    return 0.5 * (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])


def count_charts(tri: np.ndarray) -> int:
    """Connected pieces of the layout: faces joined where they share two corner positions."""
    if not len(tri):
        return 0
    points = np.ascontiguousarray(tri.reshape(-1, 2) + 0.0).view(np.complex128).ravel()
    _, ids = np.unique(points, return_inverse=True)
    return int(geometry.face_components(ids.reshape(len(tri), 3)).max()) + 1


def overlapping_pairs(
    tri: np.ndarray, *, eps: float | None = None, chunk: int = 1 << 21
) -> np.ndarray:
    """Pairs of layout triangles whose interiors overlap: (p, 2) int64, i < j.

    Exact separating-axis tests (touching along an edge or at a corner is not an overlap) on the
    candidate pairs of a hierarchical grid: each triangle belongs to the level whose cells are as
    large as it is, and meets the triangles of its level and the smaller ones in its cells, so the
    number of candidates stays near linear however uneven the triangle sizes are. Zero-area
    triangles are skipped (they hold no points).
    """
    tri = np.asarray(tri, dtype=np.float64)
    lo = np.minimum(np.minimum(tri[:, 0], tri[:, 1]), tri[:, 2])
    hi = np.maximum(np.maximum(tri[:, 0], tri[:, 1]), tri[:, 2])
    area = np.abs(signed_areas(tri))
    origin = lo.min(0)
    extent = max(float((hi.max(0) - origin).max()), 1e-300)
    eps = OVERLAP_EPS * extent if eps is None else eps
    size = (hi - lo).max(1)
    good = np.flatnonzero(area > 1e-24 * extent * extent)
    if len(good) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    level = np.clip(
        np.floor(np.log2(extent / np.maximum(size[good], extent * 2.0**-20))), 0, 20
    ).astype(np.int64)
    level_of = np.full(len(tri), -1, dtype=np.int64)
    level_of[good] = level
    found = []
    for lvl in np.unique(level):
        cell = extent / 2.0**lvl
        g = int(2**lvl) + 2
        owners = good[level == lvl]
        visitors = good[level >= lvl]
        okey, otri = _cells(lo[owners], hi[owners], owners, origin, cell, g)
        vkey, vtri = _cells(lo[visitors], hi[visitors], visitors, origin, cell, g)
        order = np.argsort(vkey, kind="stable")
        vkey, vtri = vkey[order], vtri[order]
        left = np.searchsorted(vkey, okey, "left")
        count = np.searchsorted(vkey, okey, "right") - left
        for s in _chunks(count, chunk):
            n = count[s]
            total = int(n.sum())
            if not total:
                continue
            a = np.repeat(otri[s], n)
            pos = np.repeat(left[s] - (np.cumsum(n) - n), n) + np.arange(total)
            b = vtri[pos]
            same_level = level_of[b] == lvl
            keep = (a != b) & (~same_level | (a < b))
            a, b = a[keep], b[keep]
            keep = (lo[a] < hi[b] - eps).all(1) & (lo[b] < hi[a] - eps).all(1)
            a, b = a[keep], b[keep]
            if len(a):
                hit = _overlap(tri[a], tri[b], eps)
                if hit.any():
                    found.append(
                        np.stack([np.minimum(a[hit], b[hit]), np.maximum(a[hit], b[hit])], 1)
                    )
    if not found:
        return np.zeros((0, 2), dtype=np.int64)
    return np.unique(np.concatenate(found), axis=0)


def overlap_area(tri: np.ndarray, pairs: np.ndarray) -> float:
    """Total area of the intersections of triangle pairs (p, 2) of a layout (f, 3, 2)."""
    total = 0.0
    for i, j in pairs.tolist():
        total += _polygon_area(_clip(list(tri[i]), tri[j]))
    return total


def _clip(polygon: list, triangle: np.ndarray) -> list:
    """Sutherland–Hodgman: the part of a convex polygon inside a triangle."""
    if signed_areas(triangle[None])[0] < 0:
        triangle = triangle[::-1]
    for k in range(3):
        a, b = triangle[k], triangle[(k + 1) % 3]
        d = b - a
        side = [d[0] * (p[1] - a[1]) - d[1] * (p[0] - a[0]) for p in polygon]
        out = []
        for m in range(len(polygon)):
            p, q = polygon[m - 1], polygon[m]
            sp, sq = side[m - 1], side[m]
            if sq >= 0:
                if sp < 0:
                    out.append(p + (q - p) * (sp / (sp - sq)))
                out.append(q)
            elif sp >= 0:
                out.append(p + (q - p) * (sp / (sp - sq)))
        polygon = out
        if len(polygon) < 3:
            return []
    return polygon


def _polygon_area(polygon: list) -> float:
    if len(polygon) < 3:
        return 0.0
    p = np.asarray(polygon)
    return 0.5 * abs(float(np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])))


def _chunks(count: np.ndarray, limit: int):
    """Slices of `count` whose sums stay near `limit`."""
    if count.sum() <= limit:
        yield slice(0, len(count))
        return
    csum = np.cumsum(count)
    start = 0
    while start < len(count):
        base = csum[start - 1] if start else 0
        stop = int(np.searchsorted(csum, base + limit, "right"))
        stop = max(stop, start + 1)
        yield slice(start, stop)
        start = stop


def _cells(lo, hi, ids, origin, cell, g):
    """Grid cells touched by each bounding box: (keys (e,) int64, triangle ids (e,))."""
    c0 = np.floor((lo - origin) / cell).astype(np.int64)
    c1 = np.floor((hi - origin) / cell).astype(np.int64)
    nx = c1[:, 0] - c0[:, 0] + 1
    ny = c1[:, 1] - c0[:, 1] + 1
    per = nx * ny
    owner = np.repeat(np.arange(len(ids)), per)
    local = np.arange(int(per.sum())) - np.repeat(np.cumsum(per) - per, per)
    cx = c0[owner, 0] + local % nx[owner]
    cy = c0[owner, 1] + local // nx[owner]
    return cy * g + cx, ids[owner]


def _overlap(a: np.ndarray, b: np.ndarray, eps: float) -> np.ndarray:
    """Separating-axis test of triangle pairs (p, 3, 2): True where no edge normal of either
    triangle separates them by more than -eps (their interiors overlap)."""
    ax, ay = [a[:, i, 0] for i in range(3)], [a[:, i, 1] for i in range(3)]
    bx, by = [b[:, i, 0] for i in range(3)], [b[:, i, 1] for i in range(3)]
    separated = np.zeros(len(a), dtype=bool)
    for tx, ty in ((ax, ay), (bx, by)):
        for i in range(3):
            j = (i + 1) % 3
            nx, ny = ty[i] - ty[j], tx[j] - tx[i]
            length = np.hypot(nx, ny)
            length[length == 0] = 1.0
            nx, ny = nx / length, ny / length
            pa = [ax[k] * nx + ay[k] * ny for k in range(3)]
            pb = [bx[k] * nx + by[k] * ny for k in range(3)]
            amax, amin = (
                np.maximum(np.maximum(pa[0], pa[1]), pa[2]),
                np.minimum(np.minimum(pa[0], pa[1]), pa[2]),
            )
            bmax, bmin = (
                np.maximum(np.maximum(pb[0], pb[1]), pb[2]),
                np.minimum(np.minimum(pb[0], pb[1]), pb[2]),
            )
            separated |= (amax <= bmin + eps) | (bmax <= amin + eps)
    return ~separated


# -- helpers of the fallback atlas -----------------------------------------------------------
def _smoothed_face_normals(v, f, normal, rounds: int = 2) -> np.ndarray:
    """Face normals averaged over their vertex neighbourhoods `rounds` times: (f, 3)."""
    from scipy.sparse import coo_matrix

    nf = len(f)
    incidence = coo_matrix(
        (np.ones(3 * nf), (np.repeat(np.arange(nf), 3), f.ravel())), shape=(nf, len(v))
    ).tocsr()
    out = normal
    for _ in range(rounds):
        at_vertex = incidence.T @ out
        out = incidence @ at_vertex
        length = np.linalg.norm(out, axis=1, keepdims=True)
        out = np.where(length > 0, out / np.where(length > 0, length, 1.0), normal)
    return out


def _flat_triangles(p: np.ndarray) -> np.ndarray:
    """Each triangle (t, 3, 3) laid flat on its own with its first edge along +u: (t, 3, 2)."""
    e0 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    l0 = np.linalg.norm(e0, axis=1)
    out = np.zeros((len(p), 3, 2))
    out[:, 1, 0] = l0
    out[:, 2, 0] = (e0 * e2).sum(1) / l0
    out[:, 2, 1] = np.linalg.norm(np.cross(e0, e2), axis=1) / l0
    return out
