"""Which objects each slice's scene needs: those whose pixels or shadows can reach its rows.

A slice of rows [start, stop) sees an object when the object's bounding sphere projects onto
those rows (through the shared `Camera`), or when the object's shadow can fall on something those
rows see: the shadow of the sphere cast away from the key light, followed until it leaves the
scene's box. Both are bounded conservatively (boxes around spheres, a margin of rows for
antialiasing samples), so a culled slice scene renders its rows exactly as the whole scene does,
as long as POV-Ray never has to choose between coincident surfaces (see `coincident_risk`).

Pure NumPy, no I/O: `object_rows` gives every object's (first, last) row, `slice_members` the
objects of each slice of a plan.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from assemblage.render.camera import Camera
from assemblage.render.shading import Lighting, key_light

#: Rows added above and below every object's projected rows (antialiasing samples, jitter and
#: the rounding of POV-Ray's camera rays against ours).
MARGIN_ROWS = 2
#: Objects per chunk of the vectorised projection (bounds memory at ~40 MB per chunk).
CHUNK = 1 << 17
#: The bounding sphere of the unit box [-0.5, 0.5]^3 every library object is scaled into, padded.
UNIT_RADIUS = np.sqrt(3) / 2 * 1.001
_SIGNS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


def object_rows(
    position: np.ndarray,
    scale: np.ndarray,
    camera: Camera,
    size: tuple[int, int],
    *,
    lighting: Lighting | None = None,
    scene_box: tuple[np.ndarray, np.ndarray] | None = None,
    margin: int = MARGIN_ROWS,
) -> np.ndarray:
    """The image rows each object can touch, with its shadow when `lighting` casts shadows.

    Parameters
    ----------
    position : (k, 3) float centres;  scale : (k,) float sizes (the unit box scaled).
    camera, size : the view and the image's (width, height) in pixels.
    lighting : the key light (shadows followed when `lighting.shadows`); None: no shadows.
    scene_box : ((3,), (3,)) box around everything that can receive a shadow (objects and the
        source model); needed with shadows.

    Returns
    -------
    (k, 2) int64 : first and last row (0-based, inclusive, clipped to the image; an object
    seen nowhere gets (height, -1)). An object whose bounds reach behind a perspective camera
    gets every row.
    """
    width, height = int(size[0]), int(size[1])
    position = np.asarray(position, float).reshape(-1, 3)
    radius = np.asarray(scale, float).reshape(-1) * UNIT_RADIUS
    k = len(position)
    out = np.zeros((k, 2), np.int64)
    shadows = lighting is not None and lighting.shadows
    if shadows:
        if scene_box is None:
            raise ValueError("object_rows needs the scene's box to follow shadows")
        light, _ = key_light(camera, width / height, lighting)
        lo, hi = (np.asarray(b, float) for b in scene_box)
        diameter = float(np.linalg.norm(hi - lo))
        nearest = max(_box_distance(light, lo, hi), 1e-9)
        grow = 1 + (diameter + 2 * float(radius.max(initial=0))) / nearest
        pad = float(radius.max(initial=0)) * grow
        lo, hi = lo - pad, hi + pad
    for start in range(0, k, CHUNK):
        sl = slice(start, min(start + CHUNK, k))
        c, r = position[sl], radius[sl]
        ends = [(c, r)]
        if shadows:
            away = c - light
            dist = np.maximum(np.linalg.norm(away, axis=1), 1e-12)
            u = away / dist[:, None]
            depth = _exit_distance(c, u, lo, hi)
            ends.append((c + u * depth[:, None], r * (1 + depth / dist)))
        first = np.full(len(c), np.inf)
        last = np.full(len(c), -np.inf)
        behind = np.zeros(len(c), bool)
        for centre, rad in ends:
            rows, ok = _rows(camera, centre, rad, width, height)
            first = np.minimum(first, rows.min(1))
            last = np.maximum(last, rows.max(1))
            behind |= ~ok
        first = np.floor(first) - margin
        last = np.ceil(last) + margin
        first[behind], last[behind] = 0, height - 1
        out[sl, 0] = np.clip(first, 0, height).astype(np.int64)
        out[sl, 1] = np.clip(last, -1, height - 1).astype(np.int64)
    empty = out[:, 0] > out[:, 1]
    out[empty] = (height, -1)
    return out


def slice_members(rows: np.ndarray, slices: Sequence) -> list[np.ndarray]:
    """Indices (in order) of the objects each slice needs, from `object_rows`' (k, 2) rows;
    `slices` have `start` and `stop` (0-based, half-open)."""
    return [np.flatnonzero((rows[:, 0] < s.stop) & (rows[:, 1] >= s.start)) for s in slices]


def _rows(camera: Camera, centre, radius, width: int, height: int):
    """Rows of the 8 corners of each sphere's box: ((c, 8) float, (c,) bool all in front)."""
    corners = centre[:, None, :] + radius[:, None, None] * _SIGNS[None]
    flat = corners.reshape(-1, 3)
    r, u, f = camera.basis()
    rel = flat - np.asarray(camera.position)
    up = rel @ u
    if camera.projection == "orthographic":
        _, h = camera.view_size(width / height)
        rows = (0.5 - up / h) * height
        ok = np.ones(len(centre), bool)
    else:
        depth = rel @ f
        t = 2 * np.tan(np.radians(camera.fov) / 2)
        good = depth > 1e-9
        rows = (0.5 - up / (np.where(good, depth, 1.0) * t)) * height
        ok = good.reshape(-1, 8).all(1)
    return rows.reshape(-1, 8), ok


def _exit_distance(c: np.ndarray, u: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """How far each ray c + t·u (t ≥ 0) runs before it leaves the box (lo, hi): (c,) float."""
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = np.where(u > 0, hi, lo)
        t = np.where(np.abs(u) > 1e-12, (bound - c) / u, np.inf)
    return np.clip(t.min(1), 0, None)


def _box_distance(p: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> float:
    """Distance from the point `p` to the box (lo, hi); 0 inside."""
    return float(np.linalg.norm(np.maximum(np.maximum(lo - p, p - hi), 0)))
