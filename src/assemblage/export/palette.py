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

From `jit.JIT_MIN` colours on, the passes over the colours (CIELAB, cells, their means, the labels
and the palette's means) are compiled loops (`_palette_compiled`) that give the same palette and
labels bit for bit; the median cut and k-means steps on the cells are shared. The passes whose
colours (or cells) are independent run in parts at once, in threads (`jit.split`); the sums stay
in colour order, so the palette does not depend on the number of threads.
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy.spatial import cKDTree

from assemblage import jit
from assemblage.blocks import carve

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
    if rgb.dtype == np.float32 and jit.wanted(len(rgb)):
        return _palette_compiled(np.ascontiguousarray(rgb), size)
    return _palette_numpy(rgb, size)


def _palette_numpy(rgb: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """`palette` of (k, 3) float colours (k >= 1) in NumPy passes over columns."""
    # One contiguous column per channel (float32 stays float32: the sums are float64).
    planes = [np.clip(rgb[:, c], 0.0, 1.0) for c in range(3)]
    # Colours that fall into one small CIELAB cell (BIN ΔE wide) are clustered as one, weighted.
    lab = _lab_planes(*(c.astype(np.float32, copy=False) for c in planes))
    inverse, counts = _cell_planes(lab, BIN)
    if len(counts) <= size:
        label = inverse
    else:
        label = np.take(_cell_labels(_means(lab, None, inverse, counts), counts, size), inverse)
    label, members = _relabel(label, counts=True)
    return _means(planes, None, label, members).astype(np.float32), label.astype(np.int32)


def _cell_labels(
    cells: np.ndarray, counts: np.ndarray, size: int, *, compiled: bool = False
) -> np.ndarray:
    """(c,) palette label of each fine cell ((c, 3) CIELAB means, `counts` colours each): the
    median cut and the k-means steps, on the cells (the same for NumPy and compiled paths;
    `compiled`: each step's nearest means found by `_nearest_compiled`)."""
    nearest = _nearest_compiled if compiled else _nearest_tree
    # Many cells (a million varied colours fill ~70k): the median cut and all but the last
    # k-means step run on cells COARSE ΔE wide, the last step on the fine cells.
    group, _ = _cells(cells, COARSE)
    steps = REFINE_STEPS - 1 if group.max() + 1 > 2 * size else 0
    if steps:
        weight = np.bincount(group, counts)
        points = _means(cells, counts, group)
    else:
        group, weight, points = np.arange(len(cells)), counts, cells
    label = _median_cut(points, weight, size, compiled=compiled)
    for _ in range(steps):
        label = _relabel(label)  # drop emptied clusters
        label = nearest(_means(points, weight, label), points, label)
    label = np.take(label, group)
    for _ in range(REFINE_STEPS - steps):
        label = _relabel(label)
        label = nearest(_means(cells, counts, label), cells, label)
    return label


def _nearest_tree(centres: np.ndarray, points: np.ndarray, hint=None) -> np.ndarray:
    """(m,) index of the nearest of (q, 3) `centres` to each of (m, 3) `points` (a k-d tree;
    `hint`, a centre near each point, is for `_nearest_compiled`)."""
    return cKDTree(centres).query(points)[1]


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


def _median_cut(
    points: np.ndarray, weights: np.ndarray, size: int, *, compiled: bool = False
) -> np.ndarray:
    """(n,) label of each point: boxes split at the weighted median of their widest axis, the box
    with the largest weighted squared spread first, until there are `size` boxes.

    The points are kept in one array ordered so that every box is a contiguous run of it (as a
    k-d tree is built): a split sorts its box's run along the axis in place, and each box's
    moments are read from views of its run, not gathered from index lists. `compiled`: each
    split in one call of `_split_kernel` (the boxes' moments stay NumPy's, as they round)."""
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
        if compiled:
            cut = int(_split_kernel(rows, w_all, perm, label, lo, hi, boxes))
            boxes += 1
            heapq.heappush(heap, entry(lo, cut))
            heapq.heappush(heap, entry(cut, hi))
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


# -- compiled path (numba, `assemblage.jit`): the same palette in three passes over the colours ----
# Each pass does what the NumPy path does to one colour, with the same float32 (and float64 sum)
# operations in the same order, so the palette and the labels are bit for bit the same; cube
# roots stay NumPy's (its SIMD cbrt rounds as it rounds). The first pass takes each colour to
# CIELAB and its fine cell, in parts of the colours at once (`jit.split`: each colour on its
# own). The second, in colour order, numbers the cells in a table of all the cells the gamut can
# use (~4M of 1 ΔE) in the order the colours first use them, and sums each cell's colours as it
# goes (the sums' order is the NumPy path's, so it stays one pass); the cells are put in key
# order after it (on the cells, not the colours). The third labels the colours and sums each
# palette colour's members. The k-means steps' nearest means are searched in parts at once.

#: Rows of `_RGB_TO_XYZ` over the white point, in float32 (as `_lab_planes` multiplies).
_XYZ_ROWS = (_RGB_TO_XYZ / _WHITE[:, None]).astype(np.float32)
_EPS = np.float32((6 / 29) ** 3)
_SLOPE = np.float32(3 * (6 / 29) ** 2)
_OFFSET = np.float32(4 / 29)
_L_SCALE, _L_OFFSET = np.float32(116), np.float32(16)
_A_SCALE, _B_SCALE = np.float32(500), np.float32(200)
_ZERO, _ONE = np.float32(0), np.float32(1)
#: Colours whose XYZ and cube roots the compiled path computes at a time.
LAB_CHUNK = 1 << 13
#: Fewest colours a thread of the compiled CIELAB pass is given.
LAB_SPLIT_MIN = jit.SPLIT_MIN


@jit.kernel
def _xyz_kernel(rgb, rows, xyz):  # pragma: no cover - compiled
    """xyz[j, i] = rows[j] · clip(rgb[i]) as `_lab_planes` sums it; returns the NaN count."""
    nan = 0
    for i in range(rgb.shape[0]):
        r, g, b = rgb[i, 0], rgb[i, 1], rgb[i, 2]
        if r != r or g != g or b != b:
            nan += 1
        # np.clip: max(x, 0) then min(…, 1), the bound where not strictly beyond it
        r = r if r > _ZERO else _ZERO
        r = r if r < _ONE else _ONE
        g = g if g > _ZERO else _ZERO
        g = g if g < _ONE else _ONE
        b = b if b > _ZERO else _ZERO
        b = b if b < _ONE else _ONE
        for j in range(3):
            v = r * rows[j, 0]
            v += g * rows[j, 1]
            v += b * rows[j, 2]
            xyz[j, i] = v
    return nan


#: The cells (floor of L, a, b over `BIN`) that CIELAB colours of clipped linear RGB can fall
#: into: from `_CELL_LOW` on, `_CELL_SPAN` of them along each axis (the gamut spans cells
#: (0, -87, -108) to (100, 98, 94); two cells of margin each side).
_CELL_LOW = np.array([-2, -89, -110], np.int64)
_CELL_SPAN = np.array([105, 190, 207], np.int64)


@jit.kernel
def _lab_cells_kernel(
    xyz, roots, count, width, lo, span, start, lab, line, place
):  # pragma: no cover - compiled
    """CIELAB of `count` colours (`_lab_planes`: the cube root or the linear part), into
    lab[start + i], and the cell (c0, c1, c2) of each in the range lo, span: its line
    c0 · span1 + c1 and its place c2 on it; returns False where a cell lies outside the range."""
    for i in range(count):
        f0, f1, f2 = roots[0, i], roots[1, i], roots[2, i]
        v = xyz[0, i]
        if v <= _EPS:
            f0 = v / _SLOPE
            f0 += _OFFSET
        v = xyz[1, i]
        if v <= _EPS:
            f1 = v / _SLOPE
            f1 += _OFFSET
        v = xyz[2, i]
        if v <= _EPS:
            f2 = v / _SLOPE
            f2 += _OFFSET
        lightness = f1 * _L_SCALE
        lightness -= _L_OFFSET
        green_red = f0 - f1
        green_red *= _A_SCALE
        blue_yellow = f1 - f2
        blue_yellow *= _B_SCALE
        c0 = np.int64(np.floor(lightness / width)) - lo[0]
        c1 = np.int64(np.floor(green_red / width)) - lo[1]
        c2 = np.int64(np.floor(blue_yellow / width)) - lo[2]
        if not (0 <= c0 < span[0] and 0 <= c1 < span[1] and 0 <= c2 < span[2]):
            return False
        j = start + i
        lab[j, 0] = lightness
        lab[j, 1] = green_red
        lab[j, 2] = blue_yellow
        line[j] = c0 * span[1] + c1
        place[j] = c2
    return True


@jit.kernel
def _number_kernel(lab, line, place, width2, rows, pool, cell, sums):  # pragma: no cover
    """Each colour's cell (`_lab_cells_kernel`'s line and place) numbered in the order the
    colours first use them, into cell[i]; the float64 sums of their L, a, b in colour order
    (what `np.bincount(inverse, weights)` adds) and how many colours each cell has, side by side
    in sums[c] (one cache line a colour). rows[line] is the block of `pool` that holds the
    numbers of the line's width2 cells (-1: none yet), given out as the colours reach the line.
    Returns the number of cells."""
    used = 0
    blocks = 0
    for i in range(lab.shape[0]):
        block = rows[line[i]]
        if block < 0:
            block = blocks
            blocks += 1
            rows[line[i]] = block
            for t in range(block * width2, (block + 1) * width2):
                pool[t] = -1
        at = block * width2 + place[i]
        c = pool[at]
        if c < 0:
            c = used
            used += 1
            pool[at] = c
            sums[c, 0] = 0.0
            sums[c, 1] = 0.0
            sums[c, 2] = 0.0
            sums[c, 3] = 0.0
        cell[i] = c
        sums[c, 3] += 1.0  # exact to 2^53
        sums[c, 0] += np.float64(lab[i, 0])
        sums[c, 1] += np.float64(lab[i, 1])
        sums[c, 2] += np.float64(lab[i, 2])
    return used


@jit.kernel
def _rank_kernel(rows, pool, width2, rank):  # pragma: no cover - compiled
    """rank[c] = the place of cell c (`_lab_cells_kernel`'s numbering) among the cells used in
    (L, a, b) order: `_cell_planes`' numbering."""
    used = 0
    for row in range(rows.shape[0]):
        block = rows[row]
        if block >= 0:
            for t in range(block * width2, (block + 1) * width2):
                c = pool[t]
                if c >= 0:
                    rank[c] = used
                    used += 1


@jit.kernel
def _members_kernel(rgb, inverse, cell_label, label, members, sums):  # pragma: no cover - compiled
    """Each colour's palette label (its cell's), how many colours each label has and the float64
    sums of their clipped r, g, b in colour order."""
    for i in range(rgb.shape[0]):
        c = cell_label[inverse[i]]
        label[i] = c
        members[c] += 1
        for j in range(3):
            v = rgb[i, j]
            v = v if v > _ZERO else _ZERO
            v = v if v < _ONE else _ONE
            sums[c, j] += np.float64(v)


def _palette_compiled(rgb: np.ndarray, size: int) -> tuple[np.ndarray, np.ndarray]:
    """`palette` of (k, 3) contiguous float32 colours (k >= 1) with the kernels above."""
    k = len(rgb)
    width = np.float32(BIN)
    lines = int(_CELL_SPAN[0] * _CELL_SPAN[1])
    capacity = min(k, lines * int(_CELL_SPAN[2]))  # cells: one per colour at most
    # One block, written only as far as the cells reach (untouched pages cost nothing).
    pool, cell, sums, lab, line, place = carve(
        ((lines * int(_CELL_SPAN[2]),), np.int32),
        ((k,), np.int32),
        ((capacity, 4), np.float64),  # L, a, b sums and the count of each cell
        ((k, 3), np.float32),
        ((k,), np.int32),
        ((k,), np.int16),
    )

    def lab_cells(first: int, stop: int) -> bool:
        """CIELAB and cells of colours first … stop - 1: False for NaN or beyond the range."""
        # XYZ and its cube roots a chunk at a time, in buffers that stay in the cache; the roots
        # are NumPy's over the chunk's columns, as over the whole columns (its SIMD cbrt is per
        # element). Only the chunk's columns: past a short first chunk the buffer holds what its
        # memory held, perhaps a signalling NaN, which raises under np.errstate(invalid="raise").
        xyz = np.empty((3, LAB_CHUNK), np.float32)
        roots = np.empty((3, LAB_CHUNK), np.float32)
        for start in range(first, stop, LAB_CHUNK):
            chunk = rgb[start : min(start + LAB_CHUNK, stop)]
            if _xyz_kernel(chunk, _XYZ_ROWS, xyz):
                return False  # NaN
            np.cbrt(xyz[:, : len(chunk)], out=roots[:, : len(chunk)])
            if not _lab_cells_kernel(
                xyz, roots, len(chunk), width, _CELL_LOW, _CELL_SPAN, start, lab, line, place
            ):
                return False  # beyond the gamut's cells (not for [0, 1])
        return True

    # Each colour's CIELAB and cell, in parts at once (threads); then the cells numbered and
    # summed in one pass in colour order.
    if not all(jit.split(lab_cells, jit.parts(k, LAB_SPLIT_MIN))):
        return _palette_numpy(rgb, size)  # what the NumPy path makes of it
    rows = np.full(lines, -1, np.int32)
    used = _number_kernel(lab, line, place, _CELL_SPAN[2], rows, pool, cell, sums)
    rank = np.empty(used, np.intp)
    _rank_kernel(rows, pool, _CELL_SPAN[2], rank)
    del rows, pool
    # The cells in key order (`_cell_planes`' numbering): their counts and sums moved there.
    order = np.empty(used, np.intp)
    order[rank] = np.arange(used)
    sums = np.take(sums, order, axis=0)
    counts = sums[:, 3].astype(np.int64)
    sums = sums[:, :3]
    if used <= size:
        cell_label = np.arange(used)
    else:
        cell_label = _cell_labels(sums / counts[:, None], counts, size, compiled=True)
    # Labels renumbered in order, the unused dropped (`_relabel`), on the cells: every cell has
    # colours, so a label is used by a colour where it is used by a cell.
    cell_label = np.take(np.cumsum(np.bincount(cell_label) > 0) - 1, cell_label)
    p = int(cell_label.max()) + 1
    label = np.empty(k, np.int32)
    members = np.zeros(p, np.int64)
    sums = np.zeros((p, 3), np.float64)
    # each colour's label by its cell's number in the order of first use
    _members_kernel(rgb, cell, np.take(cell_label, rank), label, members, sums)
    return (sums / members[:, None]).astype(np.float32), label


#: Where the nearest and second nearest centre's squared distances are closer than this
#: (relative), rounding could order them differently in the k-d tree: it decides for the point.
_UNSURE = 1e-9
#: A search passes over the centres further from the hinted centre than this times its distance
#: to the point plus the nearest's: none of them is nearer, nor near enough to be unsure of (the
#: margin is far above float64's rounding of those distances).
_BEYOND = 1 + 1e-6
#: Added to that reach: centres closer together than squares of float64 can tell are visited.
_REACH_FLOOR = 1e-100


@jit.kernel
def _nearest_kernel(centres, neighbours, reach, points, hint, label, unsure):  # pragma: no cover
    """label[i] = the centre nearest to points[i] by squared float64 distance, searched among the
    neighbours of its hinted centre h = hint[i] (a centre near it: its label before this k-means
    step) in order of their distance from h (`_neighbours`: rounded down, so never beyond the
    true one), until that distance exceeds (|p − h| + |p − nearest|)
    · `_BEYOND` (by the triangle inequality, no centre left is nearer, or within `_UNSURE`).
    Points whose nearest centre has another within `_UNSURE` of it are listed in `unsure` (their
    count returned)."""
    q = centres.shape[0]
    count = 0
    for i in range(points.shape[0]):
        x, y, z = points[i, 0], points[i, 1], points[i, 2]
        h = hint[i]
        dx = x - centres[h, 0]
        dy = y - centres[h, 1]
        dz = z - centres[h, 2]
        best = dx * dx + dy * dy + dz * dz
        second = np.inf
        index = h
        near = np.sqrt(best)
        bound = (near + near) * _BEYOND + _REACH_FLOOR
        for t in range(q):
            if reach[h, t] > bound:
                break
            j = neighbours[h, t]
            if j == h:
                continue
            dx = x - centres[j, 0]
            dy = y - centres[j, 1]
            dz = z - centres[j, 2]
            d = dx * dx + dy * dy + dz * dz
            if d < best:
                second = best
                best = d
                index = j
                bound = (near + np.sqrt(best)) * _BEYOND + _REACH_FLOOR
            elif d < second:
                second = d
        label[i] = index
        if second != np.inf and not (second - best > _UNSURE * second):
            unsure[count] = i
            count += 1
    return count


#: The most centres `_nearest_compiled` searches by neighbour tables (q × q of them).
_NEIGHBOURS_MAX = 2048


def _neighbours(centres: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(q, q) each centre's centres in order of distance from it (itself among the first), and
    those distances rounded down to a multiple of 2^b ulps (b bits hold a centre's index: each
    row is one sort of integer keys, several times faster than an argsort)."""
    q = len(centres)
    square = np.zeros((q, q))
    for axis in range(3):
        column = centres[:, axis]
        step = column[None, :] - column[:, None]
        step *= step
        square += step
    reach = np.sqrt(square, out=square)
    low = (1 << max(int(q - 1).bit_length(), 1)) - 1  # the index bits
    high = np.uint64(((1 << 64) - 1) ^ low)
    keys = reach.view(np.uint64)  # in the order of the distances (>= 0)
    keys &= high
    keys |= np.arange(q, dtype=np.uint64)[None, :]
    keys.sort(axis=1)
    neighbours = (keys & np.uint64(low)).astype(np.intp)
    keys &= high  # `reach`, sorted
    return neighbours, reach


def _nearest_compiled(
    centres: np.ndarray, points: np.ndarray, hint: np.ndarray | None = None
) -> np.ndarray:
    """`_nearest_tree` by a compiled search from each point's hinted centre (`_nearest_kernel`; a
    few hundred centres), the same indices: where the nearest two are as good as tied, the tree
    decides. `hint`: (m,) a centre near each point (without it, the nearest in the first
    coordinate)."""
    centres = np.ascontiguousarray(centres, np.float64)
    points = np.ascontiguousarray(points, np.float64)
    q = len(centres)
    if q > _NEIGHBOURS_MAX:  # a q × q table too large to be worth it
        return _nearest_tree(centres, points)
    if hint is None:
        order = np.argsort(centres[:, 0], kind="stable")
        place = np.searchsorted(centres[order, 0], points[:, 0]).clip(0, q - 1)
        hint = order[place]
    hint = np.ascontiguousarray(hint, np.intp)
    if len(hint) != len(points) or (len(hint) and not 0 <= hint.min() <= hint.max() < q):
        raise ValueError(f"hints must name one of the {q} centres for each of the points")
    neighbours, reach = _neighbours(centres)
    label = np.empty(len(points), np.intp)
    unsure = np.empty(len(points), np.intp)

    def search(start: int, stop: int) -> np.ndarray:  # a part's unsure points, numbered
        found = _nearest_kernel(
            centres,
            neighbours,
            reach,
            points[start:stop],
            hint[start:stop],
            label[start:stop],
            unsure[start:stop],
        )
        return unsure[start : start + found] + start

    # Parts of the points searched in threads at once; their unsure points in order.
    found = jit.split(search, jit.parts(len(points), NEAREST_SPLIT_MIN))
    unsure = np.concatenate(found) if found else unsure[:0]
    if len(unsure):
        label[unsure] = _nearest_tree(centres, points[unsure])
    return label


#: Fewest points a thread of `_nearest_compiled` searches from (a point costs ~0.5 µs).
NEAREST_SPLIT_MIN = 1 << 13


@jit.kernel
def _split_kernel(rows, w_all, perm, label, lo, hi, box):  # pragma: no cover - compiled
    """One split of `_median_cut`: the run lo:hi sorted (stably) along its widest axis, in
    `rows`, `w_all` and `perm`; the points after its weighted median labelled `box`; returns
    where the second box starts."""
    axis = 0
    widest = 0.0
    for a in range(3):
        top = rows[a, lo]
        bottom = rows[a, lo]
        for t in range(lo + 1, hi):
            v = rows[a, t]
            if v > top:
                top = v
            if v < bottom:
                bottom = v
        if a == 0 or top - bottom > widest:  # np.argmax: the first of the widest
            widest = top - bottom
            axis = a
    ordered = True  # a run split along this axis before is in order along it already
    for t in range(lo + 1, hi):
        if not rows[axis, t] >= rows[axis, t - 1]:  # NaN: sorted to the end
            ordered = False
            break
    if not ordered:  # (its stable sort would leave it as it is)
        order = np.argsort(rows[axis, lo:hi], kind="mergesort")  # stable, as NumPy's
        for a in range(3):
            rows[a, lo:hi] = rows[a, lo:hi][order]
        w_all[lo:hi] = w_all[lo:hi][order]
        perm[lo:hi] = perm[lo:hi][order]
    cumulative = np.empty(hi - lo)
    total = 0.0
    for t in range(hi - lo):
        total += w_all[lo + t]
        cumulative[t] = total
    cut = np.searchsorted(cumulative, total / 2)
    cut = lo + min(max(cut, 1), hi - lo - 1)
    for t in range(cut, hi):
        label[perm[t]] = box
    return cut
