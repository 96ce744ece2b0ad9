"""Bilinear sampling of gridded values at continuous canvas points (pixel-centre convention)."""

from __future__ import annotations

import numpy as np

from assemblage import jit

#: Points sampled at a time (their temporaries stay in a core's cache: 32k float32 = 128 KB).
CHUNK = 32768


class Bilinear:
    """Bilinear weights of canvas points (u, v) in [0, 1]² on an (H, W) grid, reusable for many
    arrays of that shape.

    Cell (col, row) has its centre at ((col + 0.5) / W, (row + 0.5) / H); points beyond the
    outer centres are clamped to the border cells.

    The points are taken `CHUNK` at a time: each chunk's weights and corner values live in the
    processor's cache while they are combined (whole-array temporaries of a million points
    stream through memory at every step: ~1.7x slower), and are never stored for all points.
    """

    def __init__(self, shape: tuple[int, int], u, v):
        h, w = int(shape[0]), int(shape[1])
        self.shape = (h, w)
        u = np.asarray(u, dtype=np.float32)
        v = np.asarray(v, dtype=np.float32)
        self.out_shape = u.shape
        self.u = u.reshape(-1)
        self.v = v.reshape(-1)
        if self.u.size != self.v.size:
            raise ValueError(f"{self.u.size} u values but {self.v.size} v values")
        self._single: list | None = None  # the one chunk's weights, where there is one chunk

    def _chunks(self):
        """(slice, i00, tx, ty, dx, dy) of each chunk of points: the flat index of each point's
        upper-left corner cell, its weights, and the index steps to its right / lower corners.
        Points that fit one chunk keep their weights for the next arrays sampled (read-only)."""
        if self._single is not None:
            yield from self._single
            return
        if self.u.size <= CHUNK:
            self._single = list(self._compute())
            yield from self._single
            return
        yield from self._compute()

    def _compute(self):
        for start in range(0, self.u.size, CHUNK):
            part = slice(start, min(start + CHUNK, self.u.size))
            yield part, *corner_weights(self.shape, self.u[part], self.v[part])

    def sample(self, *arrays: np.ndarray) -> list[np.ndarray]:
        """Sample several (H, W) arrays at the points, one pass over the points for all:
        float32 arrays of the points' shape, the same values as `self(array)` of each."""
        flats = []
        for values in arrays:
            if values.shape != self.shape:
                raise ValueError(
                    f"array of shape {values.shape} does not match the grid {self.shape}"
                )
            flats.append(values.reshape(-1).astype(np.float32, copy=False))
        outs = [np.empty(self.u.size, np.float32) for _ in flats]
        if flats and jit.wanted(self.u.size):
            flats = tuple(np.ascontiguousarray(flat) for flat in flats)
            if _sample_kernel(*self.shape, self.u, self.v, flats, tuple(outs)):
                return [out.reshape(self.out_shape) for out in outs]
        for part, i00, tx, ty, dx, dy in self._chunks():
            i01, i10 = i00 + dx, i00 + dy
            i11 = i10 + dx
            for flat, out in zip(flats, outs, strict=True):
                out[part] = lerp(
                    flat.take(i00), flat.take(i01), flat.take(i10), flat.take(i11), tx, ty
                )
        return [out.reshape(self.out_shape) for out in outs]

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """Sample an (H, W) or (H, W, C) array: float32 of the points' shape (+ (C,))."""
        if values.shape[:2] != self.shape:
            raise ValueError(f"array of shape {values.shape} does not match the grid {self.shape}")
        channels = values.shape[2:]
        if not channels:
            return self.sample(values)[0]
        flat = values.reshape(self.shape[0] * self.shape[1], *channels).astype(
            np.float32, copy=False
        )
        out = np.empty((self.u.size, *channels), np.float32)
        extra = (slice(None),) + (None,) * len(channels)
        for part, i00, tx, ty, dx, dy in self._chunks():
            i01, i10 = i00 + dx, i00 + dy
            corners = (np.take(flat, i, axis=0) for i in (i00, i01, i10, i10 + dx))
            out[part] = lerp(*corners, tx[extra], ty[extra])
        return out.reshape(*self.out_shape, *channels)

    def from_table(self, table: np.ndarray) -> np.ndarray:
        """Sample the array a `corner_table` was made of: the same values as `self(values)`,
        with one gather of each point's four corners per channel instead of four.

        The table is channel-planar, so each channel's arithmetic runs on long 1-D arrays (on
        (k, 3) rows NumPy's inner loop is 3 long: ~4x slower at a million points)."""
        h, w = self.shape
        channels, cells = table.shape[0], table.shape[1]
        if cells != h * w:
            raise ValueError(f"corner table of {cells} cells does not match {self.shape}")
        out = np.empty((self.u.size, channels), np.float32)
        if jit.wanted(self.u.size) and _table_kernel(
            h, w, self.u, self.v, np.ascontiguousarray(table, dtype=np.float32), out
        ):
            return out.reshape(*self.out_shape, channels)
        for part, i00, tx, ty, _, _ in self._chunks():
            for ch in range(channels):
                corners = np.take(table[ch], i00, axis=0)  # (chunk, 4)
                out[part, ch] = lerp(*(corners[:, i] for i in range(4)), tx, ty)
        return out.reshape(*self.out_shape, channels)


def corner_weights(shape: tuple[int, int], u, v) -> tuple:
    """Bilinear weights of canvas points (u, v) on an (H, W) grid (see `Bilinear`): (i00, tx,
    ty, dx, dy), the flat index of each point's upper-left corner cell (intp), its weights
    along x and y (float32), and the index steps to its right and lower corners."""
    h, w = int(shape[0]), int(shape[1])
    fx = np.asarray(u, dtype=np.float32) * np.float32(w)
    fx -= np.float32(0.5)
    np.clip(fx, np.float32(0), np.float32(w - 1), out=fx)  # one pass: ~2x faster than two
    fy = np.asarray(v, dtype=np.float32) * np.float32(h)
    fy -= np.float32(0.5)
    np.clip(fy, np.float32(0), np.float32(h - 1), out=fy)
    x0 = np.minimum(fx.astype(np.int32), max(w - 2, 0))
    y0 = np.minimum(fy.astype(np.int32), max(h - 2, 0))
    fx -= x0.astype(np.float32)
    fy -= y0.astype(np.float32)
    i00 = y0.astype(np.intp)
    i00 *= w
    i00 += x0
    return i00, fx, fy, 1 if w > 1 else 0, w if h > 1 else 0


def lerp(a, b, c, d, tx, ty):
    """(a + (b − a)·tx) + ((c + (d − c)·tx) − (a + (b − a)·tx))·ty, in place where it can."""
    top = b - a
    top *= tx
    top += a
    bottom = d - c
    bottom *= tx
    bottom += c
    bottom -= top
    bottom *= ty
    bottom += top
    return bottom


# -- kernels (see `assemblage.jit`): the arithmetic of `corner_weights` and `lerp` point by point

_ZERO, _HALF = np.float32(0), np.float32(0.5)


@jit.helper
def point_corner(u, v, w, h):
    """One point's `corner_weights` on an (H, W) grid, in their float32 operations, for kernels:
    (i00, tx, ty), with i00 = −1 where the point is NaN (the NumPy path reports it)."""
    fx = u * np.float32(w) - _HALF
    fy = v * np.float32(h) - _HALF
    if fx != fx or fy != fy:
        return -1, _ZERO, _ZERO
    fx = min(max(fx, _ZERO), np.float32(w - 1))
    fy = min(max(fy, _ZERO), np.float32(h - 1))
    x0 = min(np.int32(fx), max(w - 2, 0))
    y0 = min(np.int32(fy), max(h - 2, 0))
    return y0 * w + x0, fx - np.float32(x0), fy - np.float32(y0)


@jit.helper
def point_lerp(a, b, c, d, tx, ty):
    """`lerp` of one point's four corner values, in its float32 operations, for kernels."""
    top = (b - a) * tx + a
    bottom = (d - c) * tx + c
    return (bottom - top) * ty + top


@jit.kernel
def _sample_kernel(h, w, u, v, flats, outs):
    """`Bilinear.sample` of the (H·W,) float32 `flats` into `outs`, one loop over the points;
    False (nothing to trust in `outs`) where a point is NaN, which the NumPy path reports."""
    dx = 1 if w > 1 else 0
    dy = w if h > 1 else 0
    for i in range(u.shape[0]):
        i00, tx, ty = point_corner(u[i], v[i], w, h)
        if i00 < 0:
            return False
        i10 = i00 + dy
        for k in range(len(flats)):
            flat = flats[k]
            outs[k][i] = point_lerp(flat[i00], flat[i00 + dx], flat[i10], flat[i10 + dx], tx, ty)
    return True


@jit.kernel
def _table_kernel(h, w, u, v, table, out):
    """`Bilinear.from_table` of a (C, H·W, 4) float32 table into (k, C) `out`, one loop over the
    points; False where a point is NaN (see `_sample_kernel`)."""
    for i in range(u.shape[0]):
        i00, tx, ty = point_corner(u[i], v[i], w, h)
        if i00 < 0:
            return False
        for ch in range(table.shape[0]):
            corners = table[ch, i00]
            out[i, ch] = point_lerp(corners[0], corners[1], corners[2], corners[3], tx, ty)
    return True


@jit.kernel
def _grid_kernel(values, x0, x1, tx, y0, y1, ty, out):
    """`bilinear_grid` of an (H, W) float32 array into (len(v), len(u)) `out`, from each
    column's x0, x1, tx and each row's y0, y1, ty: `lerp`'s operations point by point (a row
    interpolated along x is the same float32 values wherever it is computed)."""
    for r in range(out.shape[0]):
        top_row, bottom_row, t_y = values[y0[r]], values[y1[r]], ty[r]
        for j in range(out.shape[1]):
            left, right, t_x = x0[j], x1[j], tx[j]
            a, b = top_row[left], top_row[right]
            c, d = bottom_row[left], bottom_row[right]
            top = (b - a) * t_x + a
            bottom = (d - c) * t_x + c
            out[r, j] = (bottom - top) * t_y + top


def corner_table(values: np.ndarray) -> np.ndarray:
    """(C, H·W, 4) float32: for each channel of an (H, W, C) array and each cell, its value and
    those of its right, lower and lower-right neighbours (clamped at the border), as `Bilinear`
    reads them."""
    h, w = values.shape[:2]
    grid = np.asarray(values).reshape(h, w, -1)
    channels = grid.shape[2]
    table = np.empty((channels, h * w, 4), np.float32)
    for ch in range(channels):
        plane = grid[:, :, ch]
        out = table[ch].reshape(h, w, 4)
        # corner j of each cell: the cell itself (0), its right (1), lower (2), lower-right (3)
        # neighbour; the last column (row) is its own right (lower) neighbour
        for j, (down, right) in enumerate(((0, 0), (0, 1), (1, 0), (1, 1))):
            target = out[:, :, j]
            rows = slice(down, None) if h > 1 else slice(None)
            cols = slice(right, None) if w > 1 else slice(None)
            source = plane[rows, cols]
            target[: source.shape[0], : source.shape[1]] = source
            if source.shape[1] < w:
                target[: source.shape[0], -1] = source[:, -1]
            if source.shape[0] < h:
                target[-1] = target[-2]
    return table


def bilinear(values: np.ndarray, u, v) -> np.ndarray:
    """Sample an (H, W) or (H, W, C) array at canvas points (u, v) in [0, 1]² (see `Bilinear`)."""
    return Bilinear(values.shape[:2], u, v)(values)


def bilinear_grid(values: np.ndarray, u, v) -> np.ndarray:
    """`bilinear(values, *np.meshgrid(u, v))` of an (H, W) or (H, W, C) array, computed
    separably: (len(v), len(u)) (+ (C,)) float32.

    Bilinear weights on a grid of points depend on the column (x) or the row (y) alone, so each
    source row is interpolated along x once per column and the rows are then interpolated
    along y: the same float32 operations as `Bilinear` in the same order (bit for bit), in
    H·len(u) + len(v)·len(u) operations instead of gathers of four corners per point.
    """
    values = np.asarray(values)
    h, w = values.shape[:2]
    channels = values.shape[2:]
    u = np.asarray(u, dtype=np.float32).reshape(-1)
    v = np.asarray(v, dtype=np.float32).reshape(-1)
    fx = np.clip(u * np.float32(w) - np.float32(0.5), 0, w - 1)
    fy = np.clip(v * np.float32(h) - np.float32(0.5), 0, h - 1)
    x0 = np.minimum(fx.astype(np.int32), max(w - 2, 0))
    y0 = np.minimum(fy.astype(np.int32), max(h - 2, 0))
    tx = fx - x0.astype(np.float32)
    ty = fy - y0.astype(np.float32)
    x1 = x0 + (1 if w > 1 else 0)
    y1 = y0 + (1 if h > 1 else 0)
    flat = values.astype(np.float32, copy=False)
    usable = not (np.isnan(fx).any() or np.isnan(fy).any())  # else NumPy's indexing reports it
    if not channels and usable and jit.wanted(len(u) * len(v)):
        out = np.empty((len(v), len(u)), np.float32)
        _grid_kernel(np.ascontiguousarray(flat), x0, x1, tx, y0, y1, ty, out)
        return out
    # only the source rows some point reads, each interpolated along x at every column
    rows = np.unique(np.concatenate([y0, y1]))
    at = np.full(h, -1, dtype=np.intp)
    at[rows] = np.arange(len(rows))
    src = flat[rows]
    if channels:
        txc = tx.reshape(1, -1, *([1] * len(channels)))
    else:
        txc = tx[None, :]
    a, b = src[:, x0], src[:, x1]
    across = a + (b - a) * txc  # (rows, len(u)) (+ C): "top" and "bottom" of every point
    tyc = ty.reshape(-1, 1, *([1] * len(channels)))
    out = np.empty((len(v), len(u), *channels), np.float32)
    step = max(1, CHUNK // max(1, across[0].size))  # output rows whose temporaries fit a cache
    for r0 in range(0, len(v), step):
        r1 = min(r0 + step, len(v))
        top = across[at[y0[r0:r1]]]
        bottom = across[at[y1[r0:r1]]]
        bottom -= top
        bottom *= tyc[r0:r1]
        bottom += top
        out[r0:r1] = bottom
    return out
