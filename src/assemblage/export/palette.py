"""A bounded palette of an assemblage's colours, for viewers that colour objects by material.

Exports keep every object's exact colour, and also group objects per (kind, palette colour) with
one material per palette colour, so viewers that ignore per-instance colours (Blender's glTF
importer, Blender's USD importer) still show the picture. The palette is chosen by median cut and
refined by a few k-means (Lloyd) steps. Both run in CIELAB, where distance is what the eye sees
(CIE76 ΔE), over cells 1 ΔE wide (colours in one cell go together, so 120k colours cluster in
~0.1 s); where there are many cells (a million varied colours fill ~70k), the median cut and all
but the last k-means step run on cells `COARSE` ΔE wide (a mean error 0.4 % above the fine cells',
in half the time). A palette colour is the mean of its members in linear RGB, the space that
exports store colours in. Linear RGB itself would spend the palette on light colours and band
the shadows.
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy.spatial import cKDTree

#: Palette size of the exports unless told otherwise.
DEFAULT_SIZE = 256
#: k-means refinement steps after the median cut.
REFINE_STEPS = 4
#: Width in ΔE of the CIELAB cells whose colours are clustered as one.
BIN = 1.0
#: Width in ΔE of the coarser cells the median cut starts from where there are many cells.
COARSE = 2.0

# Linear sRGB (D65) → CIE XYZ, and the D65 white point.
_RGB_TO_XYZ = np.array(
    [
        [0.4124564, 0.3575761, 0.1804375],
        [0.2126729, 0.7151522, 0.0721750],
        [0.0193339, 0.1191920, 0.9503041],
    ]
)
_WHITE = _RGB_TO_XYZ.sum(axis=1)


def linear_to_lab(rgb: np.ndarray) -> np.ndarray:
    """(…, 3) linear RGB in [0, 1] → (…, 3) float64 CIELAB (D65)."""
    xyz = np.clip(np.asarray(rgb, np.float64), 0.0, 1.0) @ _RGB_TO_XYZ.T / _WHITE
    eps = (6 / 29) ** 3
    f = np.where(xyz > eps, np.cbrt(xyz), xyz / (3 * (6 / 29) ** 2) + 4 / 29)
    return np.stack(
        [116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])],
        axis=-1,
    )


def _lab_columns(rgb: np.ndarray) -> np.ndarray:
    """`linear_to_lab` of (k, 3) colours in [0, 1] in float32, column by column: (k, 3) float32
    (within 1e-4 ΔE of it; a million colours in a fifth of the time)."""
    rgb = np.asarray(rgb, np.float32)
    r, g, b = (rgb[:, i] for i in range(3))
    eps = np.float32((6 / 29) ** 3)
    f = []
    for row, white in zip(_RGB_TO_XYZ, _WHITE, strict=True):
        m = (row / white).astype(np.float32)
        xyz = r * m[0]
        xyz += g * m[1]
        xyz += b * m[2]
        low = xyz <= eps
        out = np.cbrt(xyz)
        if low.any():
            out[low] = xyz[low] / np.float32(3 * (6 / 29) ** 2) + np.float32(4 / 29)
        f.append(out)
    lab = np.empty((len(rgb), 3), np.float32)
    lab[:, 0] = f[1] * np.float32(116) - np.float32(16)
    lab[:, 1] = (f[0] - f[1]) * np.float32(500)
    lab[:, 2] = (f[1] - f[2]) * np.float32(200)
    return lab


def delta_e(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """CIE76 colour difference of (…, 3) linear RGB colours: Euclidean distance in CIELAB."""
    return np.linalg.norm(linear_to_lab(a) - linear_to_lab(b), axis=-1)


def palette(colours: np.ndarray, size: int = DEFAULT_SIZE) -> tuple[np.ndarray, np.ndarray]:
    """At most `size` colours that stand for `colours`, and which one stands for each.

    Parameters
    ----------
    colours : (k, 3) float — linear RGB in [0, 1].
    size : the largest number of palette colours (>= 1).

    Returns
    -------
    palette : (p, 3) float32 linear RGB, p <= size, each the mean of its members (none unused).
    index : (k,) int32 — the palette colour of each input colour.
    """
    if size < 1:
        raise ValueError(f"a palette has at least one colour, not {size}")
    rgb = np.asarray(colours)
    if rgb.dtype not in (np.float32, np.float64):
        rgb = rgb.astype(np.float64)
    rgb = np.clip(rgb.reshape(-1, 3), 0.0, 1.0)  # float32 stays float32: the sums are float64
    if not len(rgb):
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int32)
    # Colours that fall into one small CIELAB cell (BIN ΔE wide) are clustered as one, weighted.
    lab = _lab_columns(rgb)
    inverse, counts = _cells(lab, BIN)
    if len(counts) <= size:
        label = inverse
    else:
        cells = _means(lab, None, inverse)
        # Many cells (a million varied colours fill ~70k): the median cut and all but the last
        # k-means step run on cells COARSE ΔE wide, the last step on the fine cells.
        group, _ = _cells(cells, COARSE)
        steps = REFINE_STEPS - 1 if group.max() + 1 > 2 * size else 0
        if steps:
            weight = np.bincount(group, counts)
            points = _means(cells, counts, group)
        else:
            group, weight, points = np.arange(len(cells)), counts, cells
        label = _median_cut(points, weight, size)
        for _ in range(steps):
            label = _relabel(label)  # drop emptied clusters
            _, label = cKDTree(_means(points, weight, label)).query(points)
        label = label[group]
        for _ in range(REFINE_STEPS - steps):
            label = _relabel(label)
            _, label = cKDTree(_means(cells, counts, label)).query(cells)
        label = label[inverse]
    label = _relabel(label)
    return _means(rgb, None, label).astype(np.float32), label.astype(np.int32)


def _cells(lab: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """(inverse (k,), counts (c,)) of the CIELAB cells `width` wide that the colours fall into: what
    `np.unique(cell key, return_inverse=True, return_counts=True)` returns, cells in (L, a, b)
    order, counted in one pass over a table of the cells' range (no sort of k keys)."""
    cell = [np.floor(lab[:, i] / width).astype(np.int64) for i in range(3)]
    lo = [int(c.min()) for c in cell]
    span = [int(c.max()) - o + 1 for c, o in zip(cell, lo, strict=True)]
    cells = span[0] * span[1] * span[2]  # a Python int: no overflow
    if cells > max(4 * len(lab), 1 << 16):  # a sparse range: sort the cells instead
        rows = np.stack(cell, axis=1)
        _, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
        return inverse.reshape(-1), counts
    key = (cell[0] - lo[0]) * span[1]
    key += cell[1] - lo[1]
    key *= span[2]
    key += cell[2] - lo[2]
    used = np.zeros(cells, bool)  # a byte per cell of the range, not an int64 count
    used[key] = True
    rank = np.cumsum(used, dtype=np.int32 if cells < 1 << 31 else np.int64)
    inverse = rank[key]
    inverse -= 1
    return inverse, np.bincount(inverse, minlength=int(rank[-1]))


def _relabel(label: np.ndarray) -> np.ndarray:
    """Labels renumbered 0 … p−1 in their order, the unused dropped (`np.unique`'s inverse)."""
    label = np.asarray(label).reshape(-1)
    if not len(label):
        return label.astype(np.int64)
    used = np.bincount(label) > 0
    return (np.cumsum(used) - 1)[label]


def _means(values: np.ndarray, weights: np.ndarray | None, label: np.ndarray) -> np.ndarray:
    """(p, 3) float64 weighted mean of `values` per label 0 … p−1 (every label used); weights
    None: each value counts once."""
    if weights is None:
        total = np.bincount(label)
        return np.stack([np.bincount(label, values[:, c]) / total for c in range(3)], axis=1)
    total = np.bincount(label, weights=weights)
    return np.stack(
        [np.bincount(label, weights=weights * values[:, c]) / total for c in range(3)], axis=1
    )


def _median_cut(points: np.ndarray, weights: np.ndarray, size: int) -> np.ndarray:
    """(n,) label of each point: boxes split at the weighted median of their widest axis, the box
    with the largest weighted squared spread first, until there are `size` boxes."""
    label = np.zeros(len(points), np.int64)
    rows = np.ascontiguousarray(np.asarray(points, np.float64).T)  # (3, n): reductions on rows

    def entry(members: np.ndarray) -> tuple:
        w = weights[members]
        p = rows[:, members]
        mean = p @ w / w.sum()
        p -= mean[:, None]
        p *= p
        spread = p @ w
        return (-float(spread.max()), int(members[0]), members)

    heap = [entry(np.arange(len(points)))]
    boxes = 1
    while boxes < size and heap:
        score, _, members = heapq.heappop(heap)
        if score == 0 or len(members) < 2:
            continue
        p = rows[:, members]
        axis = int(np.argmax(p.max(1) - p.min(1)))
        order = members[np.argsort(p[axis], kind="stable")]
        cumulative = np.cumsum(weights[order])
        cut = int(np.searchsorted(cumulative, cumulative[-1] / 2))
        cut = min(max(cut, 1), len(order) - 1)
        low, high = order[:cut], order[cut:]
        label[high] = boxes
        boxes += 1
        heapq.heappush(heap, entry(low))
        heapq.heappush(heap, entry(high))
    return label
