"""Footprints: placed objects seen from above as turned boxes or discs, rasterised.

The footprint of an object is its library object's box (or disc, for round objects) scaled by
the object's `scale` and turned by its `angle`. `rasterise` draws footprints on a rectangle of
the plane; `footprint_raster`, `top_view` and `planar_coverage` apply it to an assemblage on an
image canvas (world x/y, seen from +z). A mesh canvas rasterises footprints in its (u, v)
layout instead (`MeshCanvas.coverage`).
"""

from __future__ import annotations

import numpy as np

from assemblage import jit

#: World box of the canvas rectangle when an assemblage records none: ((x0, y0), (x1, y1)).
DEFAULT_RECTANGLE = ((-0.5, -0.5), (0.5, 0.5))
#: Most cells one call of the cell test tests (its temporaries: a few bytes per cell each).
MARK_CELLS = 1 << 21


def rasterise(
    xy: np.ndarray,
    half: np.ndarray,
    round_: np.ndarray,
    angle: np.ndarray,
    rectangle,
    resolution: int,
    *,
    colour: np.ndarray | None = None,
    chunk: int = 65536,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Rasterise footprints over a rectangle of the plane (y up; raster row 0 at the top).

    Parameters
    ----------
    xy : (k, 2) float — footprint centres.
    half : (k, 2) float — half sizes along the footprint's own x and y axes.
    round_ : (k,) bool — an ellipse inscribed in the box instead of the box.
    angle : (k,) float radians — turn of each footprint, counter-clockwise.
    rectangle : ((x0, y0), (x1, y1)) — the area rasterised; its longer side has `resolution` cells.
    colour : (k, 3) float — also paint each footprint in its colour, later ones over earlier ones.

    Returns
    -------
    mask : (H, W) bool — cells whose centre lies in some footprint.
    painted : (H, W, 3) float32, or None without `colour`.
    """
    x0, y1, cell, rows, cols = raster_grid(rectangle, resolution)
    # One cell of border all round: cells outside the rectangle are clipped into it, then cut off.
    width = cols + 2
    mask = np.zeros((rows + 2) * width, dtype=bool)
    painted = None if colour is None else np.zeros(((rows + 2) * width, 3), np.float32)
    if len(xy):
        _draw(xy, half, round_, angle, x0, y1, cell, rows, cols, mask, painted, colour, chunk)
    mask = np.ascontiguousarray(mask.reshape(rows + 2, width)[1:-1, 1:-1])
    if painted is None:
        return mask, None
    return mask, np.ascontiguousarray(painted.reshape(rows + 2, width, 3)[1:-1, 1:-1])


def raster_grid(rectangle, resolution: int) -> tuple[float, float, float, int, int]:
    """(x0, y1, cell, rows, cols) of `rasterise`'s raster over a rectangle: its left and top
    edges, the side of a cell, and its size in cells."""
    (x0, y0), (x1, y1) = ((float(p[0]), float(p[1])) for p in rectangle)
    w, h = max(x1 - x0, 1e-9), max(y1 - y0, 1e-9)
    cell = max(w, h) / resolution
    cols, rows = max(1, int(round(w / cell))), max(1, int(round(h / cell)))
    return x0, y1, cell, rows, cols


def _kinds_raster(a, resolution: int) -> np.ndarray | None:
    """`footprint_raster(a, resolution, colours=False)`'s mask by a kernel that reads each
    object's half sizes and roundness from its kind and scale (`footprints`, the same float32
    products) as it draws; None where the kernel leaves the drawing to the NumPy path."""
    x0, y1, cell, rows, cols = raster_grid(canvas_rectangle(a), resolution)
    width = cols + 2
    prints = np.array([o.footprint for o in a.library], dtype=np.float32).reshape(-1, 3)
    xy = np.asarray(a.position[:, :2], dtype=np.float32)
    kind = np.asarray(a.kind, dtype=np.int32)
    scale = np.asarray(a.scale, dtype=np.float32)
    angle = np.asarray(a.angle, dtype=np.float32)
    none = np.zeros((0, 3), np.float32)

    def part(start, stop, mask):  # a mask per thread: marks are a union, whatever their order
        turn = angle[start:stop]
        drawn = _draw_kernel(
            xy[start:stop],
            none[:, :2],
            kind[start:stop],
            scale[start:stop],
            prints,
            np.zeros(0, bool),
            np.cos(turn),
            np.sin(turn),
            x0,
            y1,
            cell,
            _WIDE_CENTRES,
            rows,
            cols,
            mask,
            none,
            none,
            False,
            True,
        )
        return drawn

    def blank():
        return np.zeros((rows + 2) * width, dtype=bool)

    drawn, masks = jit.split(part, jit.parts(len(xy)) or [(0, 0)], scratch=blank)
    if not all(drawn):
        return None
    mask = masks[0]
    for other in masks[1:]:
        np.logical_or(mask, other, out=mask)
    return np.ascontiguousarray(mask.reshape(rows + 2, width)[1:-1, 1:-1])


def _draw(xy, half, round_, angle, x0, y1, cell, rows, cols, mask, painted, colour, chunk):
    """Mark (and paint) the bordered raster's cells of each footprint; see `rasterise`.

    The footprints are drawn `chunk` at a time, in their order, each chunk from its coordinates
    to its cells: its temporaries stay in the processor's cache (a million footprints' whole-array
    steps stream through memory: ~2x slower), and later chunks paint over earlier ones as later
    footprints do."""
    xy = np.asarray(xy, dtype=np.float32)
    angle = np.asarray(angle, dtype=np.float32)
    round_ = np.asarray(round_, dtype=bool)
    if jit.wanted(len(xy)) and _draw_kernel(
        xy,
        np.asarray(half, dtype=np.float32),  # as `_draw_part` divides them: in float32
        np.zeros(0, np.int32),
        np.zeros(0, np.float32),
        np.zeros((0, 3), np.float32),
        round_,
        np.cos(angle),  # NumPy's float32 cos and sin (a kernel's own would round otherwise)
        np.sin(angle),
        float(x0),
        float(y1),
        float(cell),
        _WIDE_CENTRES,
        rows,
        cols,
        mask,
        np.zeros((0, 3), np.float32) if painted is None else painted,
        np.zeros((0, 3), np.float32) if colour is None else np.asarray(colour, np.float32),
        painted is not None,
        False,
    ):
        return
    for start in range(0, len(xy), chunk):
        part = slice(start, start + chunk)
        _draw_part(
            xy[part],
            half[part],
            round_[part],
            angle[part],
            x0,
            y1,
            cell,
            rows,
            cols,
            mask,
            painted,
            None if colour is None else colour[part],
        )


def cell_units(xy, half, angle, x0: float, y1: float, cell: float) -> tuple:
    """Footprints in raster-cell units, float32, as `rasterise` measures them: (px, py, hx, hy,
    cos, sin), the centres (from float64 scalars, as coverage has always been computed: NumPy 2
    promotes with them), the half sizes and the turn's cosine and sine."""
    px = np.subtract(xy[:, 0], np.float64(x0))
    px /= cell
    px = px.astype(np.float32, copy=False)
    py = np.subtract(np.float64(y1), xy[:, 1])
    py /= cell
    py = py.astype(np.float32, copy=False)
    hx = np.divide(half[:, 0], np.float32(cell), dtype=np.float32)
    hy = np.divide(half[:, 1], np.float32(cell), dtype=np.float32)
    return px, py, hx, hy, np.cos(angle), np.sin(angle)


def _draw_part(xy, half, round_, angle, x0, y1, cell, rows, cols, mask, painted, colour):
    """`_draw` of one chunk of footprints."""
    # Raster-cell units (`cell_units`), and the half extents of each turned footprint's
    # axis-aligned box, a hair wider so that rounding can never drop a cell.
    px, py, hx, hy, cos, sin = cell_units(xy, half, angle, x0, y1, cell)
    abs_cos, abs_sin = np.abs(cos), np.abs(sin)
    ex = abs_cos * hx
    ex += abs_sin * hy
    ex += np.float32(1e-3)
    ey = abs_sin * hx
    ey += abs_cos * hy
    ey += np.float32(1e-3)
    del abs_cos, abs_sin
    # The first column (row) whose centre lies in each box, and how many columns (rows) are
    # tested: floor(2·extent) + 1, cut to the raster (cells beyond it would only be clipped into
    # its border and cut off, so a footprint larger than the raster tests the raster, not its
    # own box).
    half_cell = np.float32(0.5)
    first_x = np.ceil(px - ex - half_cell)
    first_y = np.ceil(py - ey - half_cell)
    # A footprint whose box holds no cell centre in x or in y marks nothing (objects smaller
    # than a cell mostly fall between centres at large n): leave it out before any cell test.
    # The box is a hair wider than the footprint, so this never drops a cell that is marked.
    holds = (first_x + half_cell <= px + ex) & (first_y + half_cell <= py + ey)
    span_x = np.floor(2 * ex) + 1
    span_y = np.floor(2 * ey) + 1
    wide = not (first_x.min() >= 0 and (first_x + span_x).max() <= cols)
    tall = not (first_y.min() >= 0 and (first_y + span_y).max() <= rows)
    if wide or tall:  # some box reaches beyond the raster: test only its cells in the raster
        last_x = np.minimum(first_x + span_x, np.float32(cols))
        last_y = np.minimum(first_y + span_y, np.float32(rows))
        np.maximum(first_x, 0, out=first_x)
        np.maximum(first_y, 0, out=first_y)
        span_x = last_x - first_x
        span_y = last_y - first_y
        holds &= (span_x > 0) & (span_y > 0)
    if not holds.all():
        keep = np.flatnonzero(holds)
        px, py, hx, hy = px[keep], py[keep], hx[keep], hy[keep]
        first_x, first_y, span_x, span_y = first_x[keep], first_y[keep], span_x[keep], span_y[keep]
        cos, sin, round_ = cos[keep], sin[keep], round_[keep]
        if colour is not None:
            colour = colour[keep]
        if not len(keep):
            return
    # Only the cells whose centres fall in that box are tested. Without colours the order does
    # not matter, so objects are grouped by their box's size and shape and each group tests
    # only as many cells as it needs.
    span_x, span_y = span_x.astype(np.int64), span_y.astype(np.int64)
    if painted is None:
        key = (span_x * (int(span_y.max()) + 1) + span_y) * 2 + round_
        if key.max() < 1 << 15:  # few box shapes (as always but for huge footprints): the
            key = key.astype(np.int16)  # stable sort of 16-bit keys is a radix sort
        order = np.argsort(key, kind="stable")
        groups = np.split(order, np.flatnonzero(np.diff(key[order])) + 1)
    else:
        groups = [np.arange(len(px))]  # in the given order: later footprints paint over earlier
    for group in groups:
        sx, sy = int(span_x[group].max()), int(span_y[group].max())
        # at most MARK_CELLS cells tested per call (footprints of a raster's size: a few at once)
        step = max(1, MARK_CELLS // (sx * sy))
        for start in range(0, len(group), step):
            idx = group[start : start + step]
            if len(idx) < len(group):
                sx, sy = int(span_x[idx].max()), int(span_y[idx].max())
            if sx == sy == 1 and painted is None:  # one cell each (most at large n)
                _mark_one(
                    *(a[idx] for a in (px, py, first_x, first_y, hx, hy, cos, sin)),
                    bool(round_[idx[0]]),
                    rows,
                    cols,
                    mask,
                )
                continue
            _mark(
                px[idx],
                py[idx],
                first_x[idx],
                first_y[idx],
                hx[idx],
                hy[idx],
                cos[idx],
                sin[idx],
                round_[idx],
                np.arange(sx, dtype=np.int32),
                np.arange(sy, dtype=np.int32),
                rows,
                cols,
                mask,
                painted,
                None if painted is None else colour[idx],
            )


def _mark(gx, gy, x0, y0, hx, hy, cos, sin, round_, ox, oy, rows, cols, mask, painted, colour):
    """Test the (sy, sx) cells of each footprint's box from its first column x0 and row y0
    (float32, whole numbers) and mark (paint) those inside; see `_draw`. A cell's x offset
    depends only on its column and its y offset only on its row, so what depends on one of them
    is computed per column (row) and object — (sx, k) and (sy, k) arrays — and only the sums
    that need both are (sy, sx, k), objects innermost so that each operation runs along them:
    the same float32 operations on the same values as testing every cell from scratch, so the
    same cells."""
    width = cols + 2
    fx, fy = np.floor(gx), np.floor(gy)
    # Offsets of the tested columns (rows) from the centre's own cell.
    rx = ox[:, None] + (x0 - fx).astype(np.int32)  # (sx, k)
    ry = oy[:, None] + (y0 - fy).astype(np.int32)  # (sy, k)
    dx = rx.astype(np.float32)
    dx += fx - gx + np.float32(0.5)
    dy = gy - fy - np.float32(0.5) - ry.astype(np.float32)  # world y is up
    cdx, sdx = (cos * dx)[None], (sin * dx)[None]  # (1, sx, k)
    cdy, sdy = (cos * dy)[:, None], (sin * dy)[:, None]  # (sy, 1, k)
    lx = cdx + sdy
    np.abs(lx, out=lx)
    lx /= hx
    ly = cdy - sdx
    np.abs(ly, out=ly)
    ly /= hy
    if round_.all():
        inside = np.square(lx, out=lx) + np.square(ly, out=ly) <= 1.0
    else:
        disc = None
        if round_.any():
            disc = (lx[:, :, round_] ** 2 + ly[:, :, round_] ** 2) <= 1.0
        inside = np.maximum(lx, ly, out=lx) <= 1.0
        if disc is not None:
            inside[:, :, round_] = disc
    ci = np.clip(rx + fx.astype(np.int32), -1, cols) + 1  # (sx, k)
    ri = (np.clip(ry + fy.astype(np.int32), -1, rows) + 1) * width  # (sy, k)
    flat = ri[:, None] + ci[None]
    if painted is None:
        mask[flat[inside]] = True
        return
    # footprint by footprint, in the given order: later ones paint over earlier ones
    inside, flat = inside.transpose(2, 0, 1), flat.transpose(2, 0, 1)
    owner = np.broadcast_to(np.arange(len(gx))[:, None, None], inside.shape)[inside]
    flat = flat[inside]
    mask[flat] = True
    painted[flat] = colour[owner]


def _mark_one(gx, gy, x0, y0, hx, hy, cos, sin, round_: bool, rows, cols, mask):
    """`_mark` of footprints whose box holds one cell centre each, all round or all not (a
    group of `_draw_part` without colours): the same float32 operations on the same values, on
    1-D arrays."""
    fx, fy = np.floor(gx), np.floor(gy)
    rx = (x0 - fx).astype(np.int32)
    ry = (y0 - fy).astype(np.int32)
    dx = rx.astype(np.float32)
    dx += fx - gx + np.float32(0.5)
    dy = gy - fy - np.float32(0.5) - ry.astype(np.float32)  # world y is up
    lx = cos * dx
    lx += sin * dy
    np.abs(lx, out=lx)
    lx /= hx
    ly = cos * dy
    ly -= sin * dx
    np.abs(ly, out=ly)
    ly /= hy
    if round_:
        inside = np.square(lx, out=lx) + np.square(ly, out=ly) <= 1.0
    else:
        inside = np.maximum(lx, ly, out=lx) <= 1.0
    rx += fx.astype(np.int32)
    ry += fy.astype(np.int32)
    flat = np.clip(ry, -1, rows) + 1
    flat *= cols + 2
    flat += np.clip(rx, -1, cols) + 1
    mask[flat[inside]] = True


#: Whether NumPy computes a float32 array minus a float64 scalar in float64 (NumPy 2) or in
#: float32 (NumPy 1's value-based casting): how `_draw_part` computes the centres.
_WIDE_CENTRES = np.subtract(np.ones(1, np.float32), np.float64(0.5)).dtype == np.float64
_ZERO, _HALF, _ONE, _TWO = np.float32(0), np.float32(0.5), np.float32(1), np.float32(2)
_MARGIN = np.float32(1e-3)
#: Largest centre (raster cells) a kernel takes: beyond it the cell offsets would not be exact
#: small integers, and the NumPy path decides.
_FAR = np.float32(1 << 22)


@jit.kernel
def _draw_kernel(
    xy,
    half,
    kind,
    scale,
    prints,
    round_,
    cos,
    sin,
    x0,
    y1,
    cell,
    wide,
    rows,
    cols,
    mask,
    painted,
    colour,
    paint,
    by_kind,
):
    """`_draw` in one loop over the footprints, in their order: each footprint's box from its
    coordinates, cut to the raster, then the test of each of its cells — the float32 operations
    of `_draw_part` and `_mark` on the same values, so the same cells marked (painted, later
    footprints over earlier ones). With `by_kind` the half sizes and roundness are those of
    `footprints`: the (K, 3) `prints` of each object's kind, times its scale (`half` and
    `round_` unused). False where a centre lies beyond `_FAR` or a kind is not in `prints`
    (the NumPy path then draws them all: marks the kernel made are marks it makes too)."""
    x0_32, y1_32, cell32 = np.float32(x0), np.float32(y1), np.float32(cell)
    fcols, frows = np.float32(cols), np.float32(rows)
    width = cols + 2
    for i in range(xy.shape[0]):
        if by_kind:
            at = kind[i]
            if not 0 <= at < prints.shape[0]:
                return False
            hx = prints[at, 0] * scale[i] / cell32
            hy = prints[at, 1] * scale[i] / cell32
            hit = prints[at, 2] > _ZERO
        else:
            hx = half[i, 0] / cell32
            hy = half[i, 1] / cell32
            hit = round_[i]
        if wide:
            px = np.float32((np.float64(xy[i, 0]) - x0) / cell)
            py = np.float32((y1 - np.float64(xy[i, 1])) / cell)
        else:
            px = (xy[i, 0] - x0_32) / cell32
            py = (y1_32 - xy[i, 1]) / cell32
        c, s = cos[i], sin[i]
        ac, as_ = abs(c), abs(s)
        ex = ac * hx + as_ * hy + _MARGIN
        ey = as_ * hx + ac * hy + _MARGIN
        first_x = np.ceil(px - ex - _HALF)
        first_y = np.ceil(py - ey - _HALF)
        if not (first_x + _HALF <= px + ex and first_y + _HALF <= py + ey):
            continue  # no cell centre in its box (NaN too)
        span_x = np.floor(_TWO * ex) + _ONE
        span_y = np.floor(_TWO * ey) + _ONE
        last_x = first_x + span_x
        last_y = first_y + span_y
        if not (first_x >= _ZERO and last_x <= fcols and first_y >= _ZERO and last_y <= frows):
            if last_x > fcols:  # np.minimum / np.maximum, NaN kept
                last_x = fcols
            if last_y > frows:
                last_y = frows
            if first_x < _ZERO:
                first_x = _ZERO
            if first_y < _ZERO:
                first_y = _ZERO
            span_x = last_x - first_x
            span_y = last_y - first_y
            if not (span_x > _ZERO and span_y > _ZERO):
                continue
        if not (abs(px) < _FAR and abs(py) < _FAR):
            return False
        fx, fy = np.floor(px), np.floor(py)
        rx0 = np.int32(first_x - fx)
        ry0 = np.int32(first_y - fy)
        ix, iy = np.int32(fx), np.int32(fy)
        off_x = fx - px + _HALF
        off_y = py - fy - _HALF
        for oy in range(np.int64(span_y)):
            ry = np.int32(oy) + ry0
            dy = off_y - np.float32(ry)  # world y is up
            cdy, sdy = c * dy, s * dy
            row = (min(max(ry + iy, -1), rows) + 1) * width
            for ox in range(np.int64(span_x)):
                rx = np.int32(ox) + rx0
                at = row + min(max(rx + ix, -1), cols) + 1
                if mask[at] and not paint:
                    continue  # marked already: testing it again could only mark it again
                dx = np.float32(rx) + off_x
                lx = abs(c * dx + sdy) / hx
                ly = abs(cdy - s * dx) / hy
                if hit:
                    inside = lx * lx + ly * ly <= _ONE
                else:
                    inside = lx <= _ONE and ly <= _ONE
                if inside:
                    mask[at] = True
                    if paint:
                        painted[at, 0] = colour[i, 0]
                        painted[at, 1] = colour[i, 1]
                        painted[at, 2] = colour[i, 2]
    return True


def footprints(a) -> tuple[np.ndarray, np.ndarray]:
    """Half sizes (k, 2) float32 and roundness (k,) bool of an assemblage's objects."""
    prints = np.array([o.footprint for o in a.library], dtype=np.float32).reshape(-1, 3)
    if not len(a):
        return np.zeros((0, 2), np.float32), np.zeros(0, bool)
    # Column by column: a (k, 2) product broadcast from (k, 1) runs NumPy's inner loop 2 long
    # (~50 ms at a million objects, against ~10 for two 1-D products).
    half = np.empty((len(a), 2), np.float32)
    for axis in range(2):  # np.take: ~1.7x faster than indexing with the kinds
        np.multiply(np.take(prints[:, axis], a.kind), a.scale, out=half[:, axis])
    return half, np.take(prints[:, 2] > 0, a.kind)


def canvas_rectangle(a) -> tuple[tuple[float, float], tuple[float, float]]:
    """World x/y rectangle of an assemblage's canvas, ((x0, y0), (x1, y1))."""
    bounds = canvas_bounds(a)
    if bounds is None:
        return DEFAULT_RECTANGLE
    (x0, y0, _), (x1, y1, _) = bounds
    return (x0, y0), (x1, y1)


def canvas_bounds(a):
    """The canvas' world box recorded with an assemblage: ((3,), (3,)) floats, or None."""
    return a.canvas.bounds if a.canvas is not None else None


def footprint_raster(a, resolution: int, *, colours: bool, chunk: int = 65536):
    """Rasterise an assemblage's footprints on its canvas rectangle (world x/y, seen from +z).

    The raster's longer side has `resolution` cells; a cell is covered when its centre lies in a
    footprint. Returns (mask (H, W) bool, colour (H, W, 3) float32 or None); with colours, larger
    objects are drawn first so small ones stay visible.
    """
    if not colours and jit.wanted(len(a)):
        mask = _kinds_raster(a, resolution)
        if mask is not None:
            return mask, None
    half, round_ = footprints(a)
    xy, angle = a.position[:, :2], a.angle
    colour = None
    if colours and len(a):
        order = np.argsort(-a.scale, kind="stable")
        xy, half, round_, angle = xy[order], half[order], round_[order], angle[order]
        colour = a.colour[order]
    elif colours:
        colour = np.zeros((0, 3), np.float32)
    return rasterise(
        xy, half, round_, angle, canvas_rectangle(a), resolution, colour=colour, chunk=chunk
    )


def top_view(a, resolution: int = 480, background=(0, 0, 0)) -> np.ndarray:
    """(H, W, 3) uint8: each object's footprint in its colour, larger objects drawn first."""
    mask, colour = footprint_raster(a, resolution, colours=True)
    out = np.zeros((*mask.shape, 3), dtype=np.uint8)
    out[:] = np.asarray(background, dtype=np.uint8)
    out[mask] = np.round(np.clip(colour[mask], 0, 1) * 255).astype(np.uint8)
    return out


def planar_coverage(a, resolution: int = 384) -> float:
    """Fraction of the canvas rectangle covered by the objects' footprints seen from above."""
    mask, _ = footprint_raster(a, resolution, colours=False)
    return float(mask.mean()) if mask.size else 0.0


__all__ = [
    "canvas_rectangle",
    "footprint_raster",
    "footprints",
    "planar_coverage",
    "rasterise",
    "top_view",
]
