"""Bilinear sampling of gridded values at continuous canvas points (pixel-centre convention)."""

from __future__ import annotations

import numpy as np


class Bilinear:
    """Bilinear weights of canvas points (u, v) in [0, 1]² on an (H, W) grid, reusable for many
    arrays of that shape.

    Cell (col, row) has its centre at ((col + 0.5) / W, (row + 0.5) / H); points beyond the
    outer centres are clamped to the border cells.
    """

    def __init__(self, shape: tuple[int, int], u, v):
        h, w = int(shape[0]), int(shape[1])
        self.shape = (h, w)
        u = np.asarray(u, dtype=np.float32)
        v = np.asarray(v, dtype=np.float32)
        self.out_shape = u.shape
        fx = np.clip(u.reshape(-1) * np.float32(w) - np.float32(0.5), 0, w - 1)
        fy = np.clip(v.reshape(-1) * np.float32(h) - np.float32(0.5), 0, h - 1)
        x0 = np.minimum(fx.astype(np.int32), max(w - 2, 0))
        y0 = np.minimum(fy.astype(np.int32), max(h - 2, 0))
        self.tx = fx - x0.astype(np.float32)
        self.ty = fy - y0.astype(np.float32)
        dx = 1 if w > 1 else 0
        dy = w if h > 1 else 0
        i00 = y0.astype(np.intp) * w + x0
        self.corners = (i00, i00 + dx, i00 + dy, i00 + dy + dx)

    def __call__(self, values: np.ndarray) -> np.ndarray:
        """Sample an (H, W) or (H, W, C) array: float32 of the points' shape (+ (C,))."""
        if values.shape[:2] != self.shape:
            raise ValueError(f"array of shape {values.shape} does not match the grid {self.shape}")
        channels = values.shape[2:]
        flat = values.reshape(self.shape[0] * self.shape[1], *channels).astype(
            np.float32, copy=False
        )
        tx, ty = self.tx, self.ty
        if channels:
            tx, ty = tx[:, None], ty[:, None]
        a, b, c, d = (np.take(flat, i, axis=0) for i in self.corners)
        top = a + (b - a) * tx
        bottom = c + (d - c) * tx
        out = top + (bottom - top) * ty
        return out.reshape(*self.out_shape, *channels)


def bilinear(values: np.ndarray, u, v) -> np.ndarray:
    """Sample an (H, W) or (H, W, C) array at canvas points (u, v) in [0, 1]² (see `Bilinear`)."""
    return Bilinear(values.shape[:2], u, v)(values)
