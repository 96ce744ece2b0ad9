"""Exact, vectorised point location in a planar triangle layout: (u, v) → triangle + barycentrics.

A uniform bucket grid over the layout lists, per cell, every triangle whose bounding box touches
the cell; a query tests the triangles of its cell with exact barycentric coordinates (no
rasterised face-id image, which misses points near edges). A point on an edge shared by two
triangles goes to the one it lies deeper inside; a point inside no triangle gets -1.
"""

from __future__ import annotations

import numpy as np

#: Barycentric slack: points this far outside a triangle (in barycentric units) still count as in.
TOLERANCE = 1e-9
#: Most (point, triangle) pairs one query step tests (~100 MB of temporaries).
MAX_CANDIDATES = 1 << 21
#: Grid cells per (non-degenerate) triangle: finer grids test fewer candidates per query (8:
#: about 2.3 candidates per cell on a 98k-face scan's atlas, against 3.5 at 2, and a query
#: 45 % faster for 3× the grid's memory, 13 MB there). A locator keeps the grid it was built
#: with (`to_arrays`), so preparations cached before this changed keep their coarser grid.
CELLS_PER_TRIANGLE = 8.0
#: Queries handled per batch (bounds the memory of the candidate expansion).
BATCH = 1 << 17


class TriangleLocator:
    """Point location over triangles `tri` : (f, 3, 2) float, non-overlapping.

    Degenerate triangles (zero area) are never returned: they contain no interior points.
    """

    def __init__(self, tri: np.ndarray, *, cells: int | None = None):
        tri = np.asarray(tri, dtype=np.float64)
        f = len(tri)
        a = tri[:, 0]
        e1 = tri[:, 1] - a
        e2 = tri[:, 2] - a
        det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
        scale = np.maximum(np.abs(e1).max(1), np.abs(e2).max(1))
        good = np.abs(det) > 1e-14 * np.maximum(scale * scale, 1e-300)
        lo = tri.min(1) if f else np.zeros((0, 2))
        hi = tri.max(1) if f else np.zeros((0, 2))
        origin = lo[good].min(0) if good.any() else np.zeros(2)
        extent = float((hi[good].max(0) - origin).max()) if good.any() else 1.0
        extent = extent if extent > 0 else 1.0
        g = (
            cells
            if cells is not None
            else int(np.clip(np.sqrt(max(good.sum(), 1) * CELLS_PER_TRIANGLE), 1, 2048))
        )
        # inverse of [e1 e2] per triangle: bary (l1, l2) = inv @ (p - a)
        inv = np.zeros((f, 2, 2))
        d = np.where(good, det, 1.0)
        inv[:, 0, 0] = e2[:, 1] / d
        inv[:, 0, 1] = -e2[:, 0] / d
        inv[:, 1, 0] = -e1[:, 1] / d
        inv[:, 1, 1] = e1[:, 0] / d
        self.origin = origin
        self.extent = extent
        self.cells = g
        self.anchor = a
        self.inv = inv
        self.cell_start, self.cell_tri = _bucket(lo, hi, np.flatnonzero(good), origin, extent, g)

    # -- persistence -------------------------------------------------------------------------
    def to_arrays(self, prefix: str = "locator_") -> dict[str, np.ndarray]:
        return {
            f"{prefix}origin": self.origin,
            f"{prefix}extent": np.float64(self.extent),
            f"{prefix}cells": np.int64(self.cells),
            f"{prefix}anchor": self.anchor,
            f"{prefix}inv": self.inv,
            f"{prefix}cell_start": self.cell_start,
            f"{prefix}cell_tri": self.cell_tri,
        }

    @classmethod
    def from_arrays(cls, arrays, prefix: str = "locator_") -> TriangleLocator:
        self = cls.__new__(cls)
        self.origin = np.asarray(arrays[f"{prefix}origin"])
        self.extent = float(arrays[f"{prefix}extent"])
        self.cells = int(arrays[f"{prefix}cells"])
        self.anchor = np.asarray(arrays[f"{prefix}anchor"])
        self.inv = np.asarray(arrays[f"{prefix}inv"])
        self.cell_start = np.asarray(arrays[f"{prefix}cell_start"])
        self.cell_tri = np.asarray(arrays[f"{prefix}cell_tri"])
        return self

    # -- queries -----------------------------------------------------------------------------
    def locate(self, points: np.ndarray, *, count: bool = False):
        """Triangle and barycentrics of each point.

        Parameters
        ----------
        points : (k, 2) float
        count : also return how many triangles contain each point (> 1 only where triangles
            overlap).

        Returns
        -------
        face : (k,) int64, -1 where no triangle contains the point
        bary : (k, 3) float64, weights of the triangle's corners (0 where face is -1)
        hits : (k,) int64, only with `count`
        """
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        k = len(points)
        face = np.full(k, -1, dtype=np.int64)
        bary = np.zeros((k, 3), dtype=np.float64)
        hits = np.zeros(k, dtype=np.int64)
        for s in range(0, k, BATCH):
            self._locate(
                points[s : s + BATCH], face[s : s + BATCH], bary[s : s + BATCH], hits[s : s + BATCH]
            )
        return (face, bary, hits) if count else (face, bary)

    def _coefficients(self) -> np.ndarray:
        """(6, f) float64, a column per triangle: its anchor corner and the inverse of its edge
        matrix, one component a row so that a query's gather (`np.take(..., axis=1)`) gives
        each component contiguous."""
        if getattr(self, "_packed", None) is None:
            self._packed = np.ascontiguousarray(np.c_[self.anchor, self.inv.reshape(-1, 4)].T)
        return self._packed

    def _locate(self, p, face, bary, hits):
        g = self.cells
        q = (p - self.origin) / self.extent * g
        ix = np.floor(q[:, 0])
        iy = np.floor(q[:, 1])
        # points on the far edge of the grid belong to the last cell
        ix = np.where(ix == g, g - 1, ix)
        iy = np.where(iy == g, g - 1, iy)
        inside = (ix >= 0) & (ix < g) & (iy >= 0) & (iy < g) & np.isfinite(q).all(1)
        cell = np.where(inside, iy * g + ix, 0).astype(np.int64)
        start = self.cell_start[cell]
        n = np.where(inside, self.cell_start[cell + 1] - start, 0)
        total = int(n.sum())
        if total == 0:
            return
        if total > MAX_CANDIDATES and len(p) > 1:
            # Many triangles per cell (a coarse grid, a dense knot of faces): split the points
            # so that each part tests at most MAX_CANDIDATES pairs and memory stays bounded.
            ends = np.cumsum(n)
            cuts = np.searchsorted(ends, np.arange(MAX_CANDIDATES, total, MAX_CANDIDATES))
            bounds = np.unique(np.r_[0, np.clip(cuts, 1, len(p) - 1), len(p)])
            for s, e in zip(bounds[:-1], bounds[1:], strict=True):
                self._locate(p[s:e], face[s:e], bary[s:e], hits[s:e])
            return
        query = np.repeat(np.arange(len(p)), n)
        tri = self.cell_tri[np.repeat(start - (np.cumsum(n) - n), n) + np.arange(total)]
        # (6, e): anchor x, y and the inverse's four entries (np.take: faster than [tri])
        c = np.take(self._coefficients(), tri, axis=1)
        dx = np.repeat(p[:, 0], n) - c[0]
        dy = np.repeat(p[:, 1], n) - c[1]
        l1 = c[2] * dx + c[3] * dy
        l2 = c[4] * dx + c[5] * dy
        l0 = 1.0 - l1 - l2
        depth = np.minimum(np.minimum(l0, l1), l2)
        ok = depth >= -TOLERANCE
        # deepest containing triangle per query: candidates are grouped by query already, so
        # each query's best depth is a reduction over its own run of candidates (fmax: a NaN
        # depth, which is not "ok", never wins); where that best is "ok" it is the best of the
        # "ok" candidates, and its first candidate at that depth is the one kept
        asked = np.flatnonzero(n)
        first = (np.cumsum(n) - n)[asked]
        best = np.fmax.reduceat(depth, first)
        found = best >= -TOLERANCE
        if not found.any():
            return
        is_best = depth == np.repeat(np.where(found, best, np.nan), n[asked])
        pick = np.flatnonzero(is_best)
        keep = pick[np.r_[True, query[pick][1:] != query[pick][:-1]]]
        qi = query[keep]
        face[qi] = tri[keep]
        bary[qi, 0] = l0[keep]
        bary[qi, 1] = l1[keep]
        bary[qi, 2] = l2[keep]
        hits[asked] = np.add.reduceat(ok, first, dtype=np.int64)


def _bucket(lo, hi, faces, origin, extent, g):
    """CSR lists of triangles per grid cell: (cell_start (g·g + 1,) int64, cell_tri (e,) int32)."""
    c0 = np.clip(np.floor((lo[faces] - origin) / extent * g), 0, g - 1).astype(np.int64)
    c1 = np.clip(np.floor((hi[faces] - origin) / extent * g), 0, g - 1).astype(np.int64)
    nx = c1[:, 0] - c0[:, 0] + 1
    ny = c1[:, 1] - c0[:, 1] + 1
    per = nx * ny
    total = int(per.sum())
    owner = np.repeat(np.arange(len(faces)), per)
    local = np.arange(total) - np.repeat(np.cumsum(per) - per, per)
    cx = c0[owner, 0] + local % nx[owner]
    cy = c0[owner, 1] + local // nx[owner]
    cell = cy * g + cx
    order = np.argsort(cell, kind="stable")
    cell_tri = faces[owner[order]].astype(np.int32)
    counts = np.bincount(cell, minlength=g * g)
    cell_start = np.zeros(g * g + 1, dtype=np.int64)
    np.cumsum(counts, out=cell_start[1:])
    return cell_start, cell_tri
