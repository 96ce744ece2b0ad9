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
    return np.stack(_lab_planes(*(np.ascontiguousarray(rgb[:, i]) for i in range(3))), axis=1)


def _lab_planes(r: np.ndarray, g: np.ndarray, b: np.ndarray) -> list[np.ndarray]:
    """`_lab_columns` of colours given as three contiguous float32 columns: [L, a, b], each (k,)
    float32 (NumPy runs several times faster along contiguous columns than along (k, 3) rows'
    strided ones)."""
    eps = np.float32((6 / 29) ** 3)
    f = []
    for row, white in zip(_RGB_TO_XYZ, _WHITE, strict=True):
        m = (row / white).astype(np.float32)
        xyz = r * m[0]
        xyz += g * m[1]
        xyz += b * m[2]
        low = xyz <= eps
        out = np.cbrt(xyz)
        if low.any():  # the linear part, computed everywhere and copied where it applies
            xyz /= np.float32(3 * (6 / 29) ** 2)
            xyz += np.float32(4 / 29)
            np.copyto(out, xyz, where=low)
        f.append(out)
    lightness = f[1] * np.float32(116)
    lightness -= np.float32(16)
    green_red = f[0] - f[1]
    green_red *= np.float32(500)
    blue_yellow = f[1] - f[2]
    blue_yellow *= np.float32(200)
    return [lightness, green_red, blue_yellow]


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
    rgb = rgb.reshape(-1, 3)
    if not len(rgb):
        return np.zeros((0, 3), np.float32), np.zeros(0, np.int32)
    # One contiguous column per channel (float32 stays float32: the sums are float64).
    planes = [np.clip(rgb[:, c], 0.0, 1.0) for c in range(3)]
    # Colours that fall into one small CIELAB cell (BIN ΔE wide) are clustered as one, weighted.
    lab = _lab_planes(*(c.astype(np.float32, copy=False) for c in planes))
    inverse, counts = _cell_planes(lab, BIN)
    if len(counts) <= size:
        label = inverse
    else:
        cells = _means(lab, None, inverse, counts)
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
        label = np.take(label, group)
        for _ in range(REFINE_STEPS - steps):
            label = _relabel(label)
            _, label = cKDTree(_means(cells, counts, label)).query(cells)
        label = np.take(label, inverse)
    label, members = _relabel(label, counts=True)
    return _means(planes, None, label, members).astype(np.float32), label.astype(np.int32)


def _cells(lab: np.ndarray, width: float) -> tuple[np.ndarray, np.ndarray]:
    """(inverse (k,), counts (c,)) of the CIELAB cells `width` wide that the colours fall into: what
    `np.unique(cell key, return_inverse=True, return_counts=True)` returns, cells in (L, a, b)
    order, counted in one pass over a table of the cells' range (no sort of k keys)."""
    return _cell_planes([np.ascontiguousarray(lab[:, i]) for i in range(3)], width)


def _cell_planes(lab: list[np.ndarray], width: float) -> tuple[np.ndarray, np.ndarray]:
    """`_cells` of colours given as three contiguous columns L, a, b."""
    floors = [np.floor(plane / width) for plane in lab]
    lo = [int(f.min()) for f in floors]
    span = [int(f.max()) - o + 1 for f, o in zip(floors, lo, strict=True)]
    cells = span[0] * span[1] * span[2]  # a Python int: no overflow
    if cells > max(4 * len(lab[0]), 1 << 16):  # a sparse range: sort the cells instead
        rows = np.stack([f.astype(np.int64) for f in floors], axis=1)
        _, inverse, counts = np.unique(rows, axis=0, return_inverse=True, return_counts=True)
        return inverse.reshape(-1), counts
    # The key of a cell in its range, in 32 bits where the range allows (half the memory traffic).
    small = np.int32 if cells < 1 << 31 else np.int64
    cell = [f.astype(small) for f in floors]
    key = cell[0]
    key -= lo[0]
    key *= span[1]
    key += cell[1]
    key -= lo[1]
    key *= span[2]
    key += cell[2]
    key -= lo[2]
    used = np.zeros(cells, bool)  # a byte per cell of the range, not an int64 count
    used[key] = True
    rank = np.cumsum(used, dtype=small)
    inverse = np.take(rank, key)
    inverse -= 1
    return inverse, np.bincount(inverse, minlength=int(rank[-1]))


def _relabel(label: np.ndarray, *, counts: bool = False):
    """Labels renumbered 0 … p−1 in their order, the unused dropped (`np.unique`'s inverse);
    with `counts`, also how many each new label has."""
    label = np.asarray(label).reshape(-1)
    if not len(label):
        label = label.astype(np.int64)
        return (label, np.zeros(0, np.int64)) if counts else label
    members = np.bincount(label)
    used = members > 0
    label = np.take(np.cumsum(used) - 1, label)
    return (label, members[used]) if counts else label


def _means(
    values, weights: np.ndarray | None, label: np.ndarray, counts: np.ndarray | None = None
) -> np.ndarray:
    """(p, 3) float64 weighted mean of `values` ((k, 3), or its three columns) per label
    0 … p−1 (every label used); weights None: each value counts once (`counts`: how many
    values each label has, if known)."""
    columns = values if isinstance(values, list) else [values[:, c] for c in range(3)]
    if weights is None:
        total = np.bincount(label) if counts is None else counts
        return np.stack([np.bincount(label, column) / total for column in columns], axis=1)
    total = np.bincount(label, weights=weights)
    return np.stack(
        [np.bincount(label, weights=weights * column) / total for column in columns], axis=1
    )


def _median_cut(points: np.ndarray, weights: np.ndarray, size: int) -> np.ndarray:
    """(n,) label of each point: boxes split at the weighted median of their widest axis, the box
    with the largest weighted squared spread first, until there are `size` boxes.

    The points are kept in one array ordered so that every box is a contiguous run of it (as a
    k-d tree is built): a split sorts its box's run along the axis in place, and each box's
    moments are read from views of its run, not gathered from index lists."""
    n = len(points)
    label = np.zeros(n, np.int64)
    rows = np.array(np.asarray(points, np.float64).T, order="C")  # (3, n): reductions on rows
    w_all = np.array(weights, np.float64).reshape(-1)
    perm = np.arange(n)  # the point at each place of the run order

    def entry(lo: int, hi: int) -> tuple:
        w = w_all[lo:hi]
        p = rows[:, lo:hi] - (rows[:, lo:hi] @ w / w.sum())[:, None]
        p *= p
        spread = p @ w
        return (-float(spread.max()), int(perm[lo]), lo, hi)

    heap = [entry(0, n)]
    boxes = 1
    while boxes < size and heap:
        score, _, lo, hi = heapq.heappop(heap)
        if score == 0 or hi - lo < 2:
            continue
        p = rows[:, lo:hi]
        axis = int(np.argmax(p.max(1) - p.min(1)))
        order = np.argsort(p[axis], kind="stable")
        p[:] = p[:, order]
        w_all[lo:hi] = w_all[lo:hi][order]
        perm[lo:hi] = perm[lo:hi][order]
        cumulative = np.cumsum(w_all[lo:hi])
        cut = int(np.searchsorted(cumulative, cumulative[-1] / 2))
        cut = lo + min(max(cut, 1), hi - lo - 1)
        label[perm[cut:hi]] = boxes
        boxes += 1
        heapq.heappush(heap, entry(lo, cut))
        heapq.heappush(heap, entry(cut, hi))
    return label
