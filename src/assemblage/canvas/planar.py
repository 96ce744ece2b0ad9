"""Planar triangle layouts (f, 3, 2): signed areas, mapping into the unit square, chart counts
and the exact overlap check that every mesh layout passes."""

from __future__ import annotations

import numpy as np

from assemblage import geometry
from assemblage.errors import LayoutError

#: Overlap tolerance, as a fraction of the layout's extent.
OVERLAP_EPS = 1e-9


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
