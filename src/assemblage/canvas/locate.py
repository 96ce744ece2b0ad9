"""Exact, vectorised point location in a planar triangle layout: (u, v) → triangle + barycentrics.

A uniform bucket grid over the layout lists, per cell, every triangle whose bounding box touches
the cell; a query tests the triangles of its cell with exact barycentric coordinates (no
rasterised face-id image, which misses points near edges). A point on an edge shared by two
triangles goes to the one it lies deeper inside; a point inside no triangle gets -1.

Most queries take a shortcut with the same answer: each cell also keeps the triangle that holds
its centre (`cell_face`) where that triangle is *separated* from every other candidate of the
cell (an edge line of one of the two has the other wholly on its far side, so their interiors
cannot overlap) and every candidate's barycentrics are well conditioned there. A point lying
deeper than `FAST_MARGIN` inside that triangle then lies outside every other candidate, which
the full test would find as well (see `_certify`): its triangle and barycentrics are computed
by the very same operations, without testing the others. The other points are tested in full.
Large queries (`jit.wanted`) take both steps in one compiled loop over the points
(`_locate_kernel`), with the same operations and answers, a contiguous part of the points per
thread (`jit.split`: each point is answered alone, so the answers do not depend on the number).
"""

from __future__ import annotations

import numpy as np

from assemblage import jit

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
#: A query whose cell keeps a triangle (`cell_face`) and that lies deeper than this inside it (in
#: barycentric units) takes that triangle without testing the cell's other candidates (about
#: 6e-4 of a triangle's area lies closer than this to its edges).
FAST_MARGIN = 1e-4
#: Bounds that make the shortcut's reasoning hold with room to spare: the rounding of any
#: barycentric coordinate the full test computes in the cell stays below SEPARATION (1e-16 ·
#: CONDITION · SPREAD), and a candidate counts as separated where the other triangle's corners
#: lie at most SEPARATION beyond its edge line; both are far below FAST_MARGIN.
CONDITION, SPREAD, SEPARATION = 1e6, 1e4, 1e-6
#: Where fewer than this share of the points lie in cells with a kept triangle, the shortcut
#: tests only those (the others are in cells without candidates, answered -1 at once).
SHORTCUT_COMPACT = 0.75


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
        self.cell_face = self._certify(tri)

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
            f"{prefix}cell_face": self.cell_face,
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
        # preparations cached before the shortcut existed have no cell_face: `certify` adds it
        face = arrays.get(f"{prefix}cell_face") if hasattr(arrays, "get") else None
        self.cell_face = None if face is None else np.asarray(face)
        return self

    def certify(self, tri: np.ndarray) -> None:
        """Build the shortcut's table (`cell_face`) for a locator read from arrays without it,
        from the triangles it was built on; a no-op where it has one."""
        if self.cell_face is None:
            self.cell_face = self._certify(np.asarray(tri, dtype=np.float64))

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
        if not count and self.cell_face is not None and k and jit.wanted(k):
            face = np.empty(k, dtype=np.int64)
            bary = np.empty((k, 3), dtype=np.float64)
            coef = self._coefficient_rows()

            def run(start, stop):  # each point as in one pass: a part per thread
                _locate_kernel(
                    points[start:stop],
                    float(self.origin[0]),
                    float(self.origin[1]),
                    float(self.extent),
                    int(self.cells),
                    self.cell_start,
                    self.cell_tri,
                    self.cell_face,
                    coef,
                    face[start:stop],
                    bary[start:stop],
                )

            jit.split(run, jit.parts(k))
            return face, bary
        face = np.full(k, -1, dtype=np.int64)
        bary = np.zeros((k, 3), dtype=np.float64)
        hits = np.zeros(k, dtype=np.int64)
        rest = None
        if not count and self.cell_face is not None and k:
            rest = self._shortcut(points, face, bary)
            if not len(rest):
                return face, bary
            points = points[rest]
            face_rest = np.full(len(rest), -1, dtype=np.int64)
            bary_rest = np.zeros((len(rest), 3), dtype=np.float64)
            out_face, out_bary = face_rest, bary_rest
        else:
            out_face, out_bary = face, bary
        for s in range(0, len(points), BATCH):
            self._locate(
                points[s : s + BATCH],
                out_face[s : s + BATCH],
                out_bary[s : s + BATCH],
                hits[s : s + BATCH] if count else None,
            )
        if rest is not None:
            face[rest] = out_face
            bary[rest] = out_bary
        return (face, bary, hits) if count else (face, bary)

    def _shortcut(self, p, face, bary) -> np.ndarray:
        """Answer the points that lie deep inside their cell's kept triangle (`cell_face`), or in
        a cell without candidates, into face and bary; return the indices of the others."""
        g = self.cells
        px, py = p[:, 0], p[:, 1]  # views: copied only where they are changed below
        # the cell exactly as `_locate` finds it: ((p - origin) / extent) * g, per component
        ix = np.floor((px - self.origin[0]) / self.extent * g)
        iy = np.floor((py - self.origin[1]) / self.extent * g)
        lo, hi = min(ix.min(), iy.min()), max(ix.max(), iy.max())  # NaN: neither holds
        within = None if lo >= 0 and hi < g else (ix >= 0) & (ix < g) & (iy >= 0) & (iy < g)
        if within is not None:  # points on or beyond the far edges (and NaN): the full test
            outside = ~within
            px, py = px.copy(), py.copy()
            for a in (ix, iy, px, py):
                a[outside] = 0.0  # finite stand-ins, so that nothing below overflows
        iy *= g
        iy += ix
        kept = np.take(self.cell_face, iy.astype(np.int64))
        if within is not None:
            kept[outside] = -2
        # points of cells without candidates are answered already (face -1): where they are
        # many (a layout that leaves much of the square empty), only the others are tested
        has = kept >= 0
        at = None
        if has.sum() < SHORTCUT_COMPACT * len(kept):
            at = np.flatnonzero(has)
            px, py, tri = px[at], py[at], kept[at]
        else:
            tri = np.maximum(kept, 0)
        c = np.take(self._coefficients(), tri, axis=1)
        # the same operations as `_locate`'s on each candidate
        dx = px - c[0]
        dy = py - c[1]
        l1 = c[2] * dx + c[3] * dy
        l2 = c[4] * dx + c[5] * dy
        l0 = 1.0 - l1 - l2
        deep = np.minimum(np.minimum(l0, l1), l2) > FAST_MARGIN
        if at is None:
            deep &= has
            np.copyto(face, kept, where=deep)
            for column, value in enumerate((l0, l1, l2)):
                np.copyto(bary[:, column], value, where=deep)
            kept[deep] = -1
        else:
            done = at[deep]
            face[done] = tri[deep]
            for column, value in enumerate((l0, l1, l2)):
                bary[done, column] = value[deep]
            kept[done] = -1
        # -1: answered, or a cell without candidates (face stays -1)
        return np.flatnonzero(kept != -1)

    def _coefficients(self) -> np.ndarray:
        """(6, f) float64, a column per triangle: its anchor corner and the inverse of its edge
        matrix, one component a row so that a query's gather (`np.take(..., axis=1)`) gives
        each component contiguous."""
        if getattr(self, "_packed", None) is None:
            self._packed = np.ascontiguousarray(np.c_[self.anchor, self.inv.reshape(-1, 4)].T)
        return self._packed

    def _coefficient_rows(self) -> np.ndarray:
        """`_coefficients` a row per triangle, (f, 6) float64 C order: what the kernel reads of a
        triangle lies together."""
        if getattr(self, "_rows", None) is None:
            self._rows = np.ascontiguousarray(self._coefficients().T)
        return self._rows

    def _locate(self, p, face, bary, hits):
        g = self.cells
        q = (p - self.origin) / self.extent * g
        ix = np.floor(q[:, 0])
        iy = np.floor(q[:, 1])
        # points on the far edge of the grid belong to the last cell
        ix = np.where(ix == g, g - 1, ix)
        iy = np.where(iy == g, g - 1, iy)
        inside = (ix >= 0) & (ix < g) & (iy >= 0) & (iy < g) & np.isfinite(q).all(1)
        # (outside points: 0, before any arithmetic, so that inf − inf is never computed)
        cell = (np.where(inside, iy, 0) * g + np.where(inside, ix, 0)).astype(np.int64)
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
                self._locate(p[s:e], face[s:e], bary[s:e], None if hits is None else hits[s:e])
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
        if hits is not None:  # only where asked for (`count`)
            hits[asked] = np.add.reduceat(depth >= -TOLERANCE, first, dtype=np.int64)

    def _certify(self, tri: np.ndarray) -> np.ndarray:
        """(g·g,) int32 per cell: the triangle that holds its centre where the shortcut may use it,
        -1 where the cell has no candidates, -2 where every query is tested in full.

        The kept triangle T is a candidate of the cell (it holds the centre, so its box meets the
        cell). Every other candidate S must be separated from T: T's barycentric coordinate of
        one of its edges is ≤ SEPARATION at every corner of S, or S's of one of its edges at
        every corner of T. Every candidate's conditioning (its inverse's norm times its box's
        size, and times the spread of the cell's boxes) is bounded so that rounding moves no
        coordinate computed in the cell by more than SEPARATION. A point p with T's coordinates
        all > FAST_MARGIN then lies inside T and outside S by a margin that rounding cannot
        close, so S's depth at p comes out below T's: the full test keeps T too, the deepest.
        """
        g = self.cells
        counts = np.diff(self.cell_start)
        table = np.where(counts > 0, -2, -1).astype(np.int32)
        if not len(self.cell_tri):
            return table
        c = (np.arange(g, dtype=np.float64) + 0.5) / g * self.extent
        cu, cv = np.meshgrid(c + self.origin[0], c + self.origin[1])  # [iy, ix]
        busy = np.flatnonzero(counts > 0)
        centre = np.stack([cu.reshape(-1)[busy], cv.reshape(-1)[busy]], axis=1)
        held = np.full(len(busy), -1, dtype=np.int64)
        bary = np.zeros((len(busy), 3))
        for s in range(0, len(busy), BATCH):
            self._locate(
                centre[s : s + BATCH],
                held[s : s + BATCH],
                bary[s : s + BATCH],
                None,
            )
        # every (cell, candidate) entry of the cells whose centre a triangle holds
        owner = np.full(g * g, -1, dtype=np.int64)
        owner[busy] = held
        entry_cell = np.repeat(np.arange(g * g), counts)
        kept = owner[entry_cell]
        other = self.cell_tri.astype(np.int64)
        # conditioning: ‖inverse‖∞ · box size, and ‖inverse‖∞ · the spread of the cell's boxes
        inv = self.inv
        norm = np.maximum(np.abs(inv[:, 0]).sum(1), np.abs(inv[:, 1]).sum(1))
        lo, hi = tri.min(1), tri.max(1)
        size = (hi - lo).max(1)
        width = self.extent / g
        cell_lo = np.stack([entry_cell % g, entry_cell // g], axis=1) * width + self.origin
        span_lo = np.minimum.reduceat(np.minimum(lo[other], cell_lo), self.cell_start[busy])
        span_hi = np.maximum.reduceat(np.maximum(hi[other], cell_lo + width), self.cell_start[busy])
        spread = np.zeros(g * g)
        spread[busy] = (span_hi - span_lo).max(1)
        conditioned = (norm[other] * size[other] <= CONDITION) & (
            norm[other] * spread[entry_cell] <= SPREAD
        )
        ok = conditioned & (kept >= 0)
        pair = np.flatnonzero(ok & (other != kept))
        for s in range(0, len(pair), BATCH):
            at = pair[s : s + BATCH]
            one, two = kept[at], other[at]
            ok[at] = _separated(tri, self.anchor, inv, one, two) | _separated(
                tri, self.anchor, inv, two, one
            )
        good_cell = np.logical_and.reduceat(ok, self.cell_start[busy])
        table[busy] = np.where(good_cell & (held >= 0), held, -2)
        return table


@jit.kernel
def _locate_kernel(p, ox, oy, extent, g, cell_start, cell_tri, cell_face, coef, face, bary):
    """`TriangleLocator.locate` (without `count`) compiled, a point at a time: the shortcut where
    the point lies deep inside its cell's kept triangle, else the full test of the cell's
    candidates — the same float64 operations as `_shortcut` and `_locate`, so the same faces
    and barycentrics. p (k, 2); coef (f, 6) `_coefficient_rows`; writes face (k,) and bary
    (k, 3)."""
    for k in range(p.shape[0]):
        px = p[k, 0]
        py = p[k, 1]
        qx = (px - ox) / extent * g
        qy = (py - oy) / extent * g
        ix = np.floor(qx)
        iy = np.floor(qy)
        face[k] = -1
        bary[k, 0] = 0.0
        bary[k, 1] = 0.0
        bary[k, 2] = 0.0
        if ix >= 0 and ix < g and iy >= 0 and iy < g:  # `_shortcut`'s cells
            cell = int(iy * g + ix)
            kept = cell_face[cell]
            if kept == -1:  # no candidates
                continue
            if kept >= 0:
                dx = px - coef[kept, 0]
                dy = py - coef[kept, 1]
                l1 = coef[kept, 2] * dx + coef[kept, 3] * dy
                l2 = coef[kept, 4] * dx + coef[kept, 5] * dy
                l0 = 1.0 - l1 - l2
                if l0 > FAST_MARGIN and l1 > FAST_MARGIN and l2 > FAST_MARGIN:
                    face[k] = kept
                    bary[k, 0] = l0
                    bary[k, 1] = l1
                    bary[k, 2] = l2
                    continue
        # the full test, as `_locate`: points on the far edge belong to the last cell
        if ix == g:
            ix = g - 1.0
        if iy == g:
            iy = g - 1.0
        if not (ix >= 0 and ix < g and iy >= 0 and iy < g):
            continue
        if not (np.isfinite(qx) and np.isfinite(qy)):
            continue
        cell = int(iy * g + ix)
        # the deepest candidate (NaN depths never win), the first at that depth
        best = -np.inf
        pick = -1
        for e in range(cell_start[cell], cell_start[cell + 1]):
            t = cell_tri[e]
            dx = px - coef[t, 0]
            dy = py - coef[t, 1]
            l1 = coef[t, 2] * dx + coef[t, 3] * dy
            l2 = coef[t, 4] * dx + coef[t, 5] * dy
            l0 = 1.0 - l1 - l2
            if np.isnan(l0) or np.isnan(l1) or np.isnan(l2):
                continue
            depth = min(min(l0, l1), l2)
            if pick < 0 or depth > best:
                best = depth
                pick = e
        if pick >= 0 and best >= -TOLERANCE:
            t = cell_tri[pick]
            dx = px - coef[t, 0]
            dy = py - coef[t, 1]
            l1 = coef[t, 2] * dx + coef[t, 3] * dy
            l2 = coef[t, 4] * dx + coef[t, 5] * dy
            face[k] = t
            bary[k, 0] = 1.0 - l1 - l2
            bary[k, 1] = l1
            bary[k, 2] = l2


def _separated(tri, anchor, inv, t, s) -> np.ndarray:
    """(p,) bool: triangle s lies on the far side of an edge line of triangle t — t's barycentric
    coordinate of that edge is ≤ SEPARATION at all three corners of s."""
    ax, ay = anchor[t, 0], anchor[t, 1]
    m00, m01, m10, m11 = inv[t, 0, 0], inv[t, 0, 1], inv[t, 1, 0], inv[t, 1, 1]
    top = [np.full(len(t), -np.inf) for _ in range(3)]  # the largest of each coordinate
    for corner in range(3):
        dx = tri[s, corner, 0] - ax
        dy = tri[s, corner, 1] - ay
        l1 = m00 * dx + m01 * dy
        l2 = m10 * dx + m11 * dy
        for i, value in enumerate((1.0 - l1 - l2, l1, l2)):
            np.maximum(top[i], value, out=top[i])
    return (top[0] <= SEPARATION) | (top[1] <= SEPARATION) | (top[2] <= SEPARATION)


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
