"""The project's own atlas: charts grown over the surface, each flattened by LSCM, then packed.

`chart_atlas` is what `uvlayout` falls back to when xatlas cannot be used (too large, crashed,
timed out, or a layout with too much overlap), and it always succeeds:

1. *Region growing*: seeds spread evenly over the surface (one face per cell of a voxel grid
   sized for the target chart count, and one in every connected piece), then every face joins
   the seed nearest to it along the dual graph (multi-source Dijkstra), where crossing an edge
   costs its centre-to-centre length times `1 + NORMAL_WEIGHT · (1 − n₁·n₂)`: charts are compact
   and their borders follow creases and curvature. Non-manifold edges are never crossed.
2. *Flattening*: each chart by free-boundary LSCM (libigl; two far vertices pinned), scaled so
   that its layout area equals its surface area and turned so that its long axis runs along u.
3. *Repair*: a chart whose map flips a triangle or overlaps itself is grown again as two charts
   (up to `SPLIT_ROUNDS` times); what is still bad then is laid flat triangle by triangle.
4. *Packing*: charts on a skyline by their outlines, largest first (`pack_charts`).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from assemblage import geometry
from assemblage.canvas.planar import normalise, overlapping_pairs, signed_areas

#: Surface area per chart aimed at: total area / TARGET_CHARTS (fewer for small meshes).
TARGET_CHARTS = 160
#: Fewest faces a chart is aimed at (small meshes get fewer, larger charts).
MIN_CHART_FACES = 64
#: Weight of the normal change in the cost of crossing an edge while growing charts.
NORMAL_WEIGHT = 3.0
#: Gap between packed charts, as a fraction of the square root of their total box area.
PACK_PADDING = 0.001
#: Skyline widths tried by `pack_charts`, as multiples of the square root of the charts' area.
PACK_WIDTHS = (1.05, 1.12, 1.2, 1.28, 1.38, 1.5)
#: Rounds of halving the step between widths beside the best one (`pack_charts`).
PACK_REFINE = 2
#: Orientations `pack_charts` tries for each chart: quarter turns 0, 1, 2, 3.
TURNS_PACKED = 4
#: Charts beyond which `pack_charts` tries only turns 0 and 1 and no refined widths (thousands
#: of single triangles: each costs a few skyline steps per width and turn).
PACK_THOROUGH = 2000
#: Columns of the skyline `pack_charts` packs on (a chart's outline is kept at 4× finer).
PACK_COLUMNS = 512
#: Rounds of moving seeds to their charts' middles (Lloyd) before flattening.
LLOYD_ROUNDS = 2
#: Turns of a chart tried for its smallest bounding box (over a quarter turn).
TURNS = 24
#: Rounds of splitting bad charts in two before laying their triangles flat one by one.
SPLIT_ROUNDS = 8

Progress = Callable[[float, str], None]


def chart_atlas(
    vertices: np.ndarray,
    faces: np.ndarray,
    *,
    target: int | None = None,
    progress: Progress | None = None,
    cancelled: Callable[[], bool] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Charts, flattened and packed: ((f, 3, 2) float64 corner UVs in surface units, (f,) int64
    chart of each face).

    Parameters
    ----------
    vertices : (v, 3) float — a mesh merged by position
    faces : (f, 3) int
    target : charts to aim at (default: `TARGET_CHARTS`, fewer for meshes under
        `TARGET_CHARTS · MIN_CHART_FACES` faces).
    progress : called with (fraction done, what) now and then.
    cancelled : polled between charts; when it returns True, `PreparationCancelled` is raised.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = v[f]
    if target is None:
        target = int(np.clip(len(f) // MIN_CHART_FACES, 1, TARGET_CHARTS))
    graph = dual_graph(v, f)
    labels = grow_charts(p, graph, target)
    tri = np.zeros((len(f), 3, 2))
    todo = np.unique(labels)
    for round_ in range(SPLIT_ROUNDS + 1):
        bad = _flatten(v, f, labels, todo, tri, progress, cancelled, round_)
        # charts are packed apart, so only a chart flattened just now can overlap (itself)
        sub = np.flatnonzero(np.isin(labels, todo))
        overlap = overlapping_pairs(normalise(_apart(tri[sub], labels[sub])))
        if len(overlap):
            bad = np.union1d(bad, np.unique(labels[sub][overlap.ravel()]))
        if not len(bad):
            return pack_charts(tri, labels), labels
        if round_ == SPLIT_ROUNDS:
            break
        labels, todo = _split(p, graph, labels, bad)
    # the last resort: every triangle of a still-bad chart on its own
    lay = np.isin(labels, bad)
    tri[lay] = flat_triangles(p[lay])
    labels = labels.copy()
    labels[lay] = labels.max() + 1 + np.arange(int(lay.sum()))
    return pack_charts(tri, labels), labels


def pack_charts(tri: np.ndarray, charts: np.ndarray, *, padding: float | None = None) -> np.ndarray:
    """Translate (and turn by quarter turns) each chart (faces with one chart id) onto a skyline
    without overlap: (f, 3, 2).

    Charts go largest side first, each where it reaches least high on the skyline of those
    placed so far, in whichever of four quarter turns does (two for more than `PACK_THOROUGH`
    charts; a turn never mirrors a chart). A chart rests by its own outline, not its box: in
    each skyline column it spans, its lowest triangle (box) must clear the skyline there, and
    the skyline rises to its highest one, so charts nest into each other's hollows and columns
    a chart leaves empty stay open below it (`_Outlines`). The skyline's width is chosen among
    `PACK_WIDTHS` and halved steps beside the best for the smallest enclosing square.
    """
    ids, inverse = np.unique(charts, return_inverse=True)
    m = len(ids)
    lo = np.full((m, 2), np.inf)
    hi = np.full((m, 2), -np.inf)
    np.minimum.at(lo, inverse, tri.min(1))
    np.maximum.at(hi, inverse, tri.max(1))
    size = hi - lo
    if padding is None:
        padding = PACK_PADDING * float(np.sqrt((size[:, 0] * size[:, 1]).sum() + 1e-300))
    w, h = size[:, 0] + padding, size[:, 1] + padding
    order = np.argsort(-np.maximum(w, h), kind="stable").tolist()
    local = tri - lo[inverse][:, None, :]
    # the square the charts' own area would fill, and the widest chart's narrower side
    side = float(np.sqrt(np.abs(signed_areas(tri)).sum()))
    narrowest = float(np.minimum(w, h).max())
    widths = [max(narrowest, side * factor) for factor in PACK_WIDTHS]
    fine = min(widths) / PACK_COLUMNS / 4
    fine = fine if fine > 0 else 1.0
    outlines = _Outlines(local, inverse, size, padding, fine, max(widths))
    turns = TURNS_PACKED if m <= PACK_THOROUGH else 2
    tried = {width: _skyline(outlines, w, h, order, width, turns) for width in widths}
    # The enclosing square is the larger of the width used and the height reached, which falls
    # as the width grows: close in on the best width by halving the steps beside it.
    for _ in range(PACK_REFINE if m <= PACK_THOROUGH else 0):
        ranked = sorted(tried)
        at = min(range(len(ranked)), key=lambda i: (tried[ranked[i]][2], i))
        for j in (at - 1, at + 1):
            if 0 <= j < len(ranked):
                width = (ranked[at] + ranked[j]) / 2
                tried.setdefault(width, _skyline(outlines, w, h, order, width, turns))
    offset, turned, _ = tried[min(sorted(tried), key=lambda width: tried[width][2])]
    turn = turned[inverse]
    x, y = local[..., 0].copy(), local[..., 1].copy()  # as they were before any turn
    wide, tall = size[inverse, 0][:, None], size[inverse, 1][:, None]
    # quarter turns within the box: (x, y) → (h − y, x), (w − x, h − y), (y, w − x)
    for k, (u, v) in enumerate(((tall - y, x), (wide - x, tall - y), (y, wide - x)), start=1):
        at = turn == k
        local[at, :, 0], local[at, :, 1] = u[at], v[at]
    return local + offset[inverse][:, None, :]


def _apart(tri: np.ndarray, charts: np.ndarray) -> np.ndarray:
    """Each chart moved into a cell of its own on a grid of cells as large as the largest
    chart's box (not packed: only for testing each chart for overlaps with itself)."""
    ids, inverse = np.unique(charts, return_inverse=True)
    lo = np.full((len(ids), 2), np.inf)
    hi = np.full((len(ids), 2), -np.inf)
    np.minimum.at(lo, inverse, tri.min(1))
    np.maximum.at(hi, inverse, tri.max(1))
    cell = (hi - lo).max(0) * 1.01 + 1e-12
    side = int(np.ceil(np.sqrt(len(ids))))
    place = np.stack([np.arange(len(ids)) % side, np.arange(len(ids)) // side], axis=1) * cell
    return tri - lo[inverse][:, None, :] + place[inverse][:, None, :]


class _Outlines:
    """Each chart's outline in each of four quarter turns: the lowest bottom and highest top of
    its triangles' boxes (padded by `padding` right and up) in each column of a fine grid `fine`
    wide, all charts' columns end to end (a chart has as many as its width needs, up to the
    widest skyline `widest`);
    `columns(step)` coarsens them to skyline columns `step` wide. A coarse column takes every
    fine column it touches, so an outline never understates what a chart covers."""

    def __init__(self, local, inverse, size, padding: float, fine: float, widest: float):
        self.fine = fine
        widest = np.floor(widest / fine)
        box_lo, box_hi = local.min(1), local.max(1)  # (f, 2) each triangle's box, chart-local
        (x0, y0), (x1, y1) = box_lo.T, box_hi.T
        wide, tall = size[inverse, 0], size[inverse, 1]
        boxes = (  # the boxes in each quarter turn, as `pack_charts` turns the charts
            ((x0, y0), (x1, y1)),
            ((tall - y1, x0), (tall - y0, x1)),
            ((wide - x1, tall - y1), (wide - x0, tall - y0)),
            ((y0, wide - x1), (y1, wide - x0)),
        )
        self.bottom, self.top, self.start, self.count = [], [], [], []
        for turn, (blo, bhi) in enumerate(boxes):
            blo, bhi = np.stack(blo, axis=1), np.stack(bhi, axis=1)
            axis = turn % 2
            # fine columns per chart: as many as its width needs, at most `widest` (a turn
            # wider than every skyline tried is never used, so it need not be complete)
            need = np.minimum(np.floor((size[:, axis] + padding) / fine), widest)
            count = need.astype(np.int64) + 2
            start = np.concatenate([[0], np.cumsum(count)])
            most = (count[inverse] - 1).astype(np.float64)
            first = np.clip(np.floor(blo[:, 0] / fine), 0, most).astype(np.int64)
            last = np.clip(np.floor((bhi[:, 0] + padding) / fine), first, most).astype(np.int64)
            n = last - first + 1
            face = np.repeat(np.arange(len(first)), n)
            column = first[face] + np.arange(len(face)) - np.repeat(np.cumsum(n) - n, n)
            cell = start[inverse[face]] + column
            bottom = np.full(int(start[-1]), np.inf)
            top = np.full(int(start[-1]), -np.inf)
            np.minimum.at(bottom, cell, blo[face, 1])
            np.maximum.at(top, cell, bhi[face, 1] + padding)
            self.bottom.append(bottom)
            self.top.append(top)
            self.start.append(start)
            self.count.append(count)

    def columns(self, step: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """(bottom, top, start) per orientation for skyline columns `step` wide: each chart's
        coarse columns end to end from `start[i]`, the lowest bottom / highest top of the fine
        columns each touches (inf / −inf: empty)."""
        ratio = step / self.fine
        out = []
        for bottom, top, start, count in zip(
            self.bottom, self.top, self.start, self.count, strict=True
        ):
            coarse = np.ceil(count / ratio).astype(np.int64)  # coarse columns starting inside
            coarse_start = np.concatenate([[0], np.cumsum(coarse)])
            chart = np.repeat(np.arange(len(count)), coarse)
            c = np.arange(int(coarse_start[-1])) - coarse_start[chart]
            first = start[chart] + np.minimum(
                np.floor(c * ratio).astype(np.int64), count[chart] - 1
            )
            last = start[chart] + np.minimum(
                np.ceil((c + 1) * ratio).astype(np.int64) - 1, count[chart] - 1
            )
            # reduceat takes [first[j], first[j + 1]), within one chart (its last coarse
            # column runs to the chart's end); a fine column straddling an edge is in both
            b = np.minimum.reduceat(bottom, first)
            t = np.maximum.reduceat(top, first)
            np.minimum(b, bottom[last], out=b)
            np.maximum(t, top[last], out=t)
            out.append((b, t, coarse_start))
        return out


def _skyline(
    outlines: _Outlines, w: np.ndarray, h: np.ndarray, order: list, width: float, turns: int
):
    """Charts on a skyline of `width` (in `PACK_COLUMNS` steps), in `order`, each in whichever
    of the first `turns` quarter turns and wherever its outline reaches least high: ((m, 2)
    offsets, (m,) int8 quarter turns, side of the enclosing square)."""
    from numpy.lib.stride_tricks import as_strided

    columns = PACK_COLUMNS
    step = width / columns
    coarse = outlines.columns(step)
    sky = np.zeros(columns)
    offset = np.zeros((len(w), 2))
    turned = np.zeros(len(w), dtype=np.int8)
    right = 0.0
    for i in order:
        choice = None
        for turn in range(turns):
            bw = h[i] if turn % 2 else w[i]
            cols = max(1, int(np.ceil(bw / step - 1e-9)))
            if cols > columns:
                continue
            b, t, start = coarse[turn]
            bottom, top = b[start[i] : start[i] + cols], t[start[i] : start[i] + cols]
            # where it rests at each x: the lowest base that clears the skyline in every
            # column it fills (an empty column's bottom is inf: sky − inf drops out of the max)
            window = as_strided(sky, (columns - cols + 1, cols), (sky.strides[0],) * 2)
            rest = (window - bottom).max(1)
            np.maximum(rest, 0.0, out=rest)
            peak = rest + max(float(top.max()), 0.0)
            x = int(np.argmin(peak))
            if choice is None or peak[x] < choice[0] - 1e-12:
                choice = (peak[x], x, turn, rest[x], bw, top)
        if choice is None:  # wider than the skyline: on top of everything, at the left
            base = float(sky.max())
            offset[i] = (0.0, base)
            sky[:] = base + h[i]
            right = max(right, w[i])
            continue
        _, x, turn, base, bw, top = choice
        offset[i] = (x * step, base)
        turned[i] = turn
        under = sky[x : x + len(top)]
        np.maximum(under, base + top, out=under)  # an empty column's top is −inf: unchanged
        right = max(right, x * step + bw)
    return offset, turned, max(right, float(sky.max()))


def dual_graph(vertices: np.ndarray, faces: np.ndarray):
    """Faces joined across manifold edges, weighted by the cost of growing a chart across them:
    a (f, f) scipy CSR matrix."""
    from scipy.sparse import coo_matrix

    p = vertices[faces]
    normal = geometry.normals(p)
    centre = p.mean(1)
    pairs, _ = geometry.edge_graph(faces, len(vertices)).face_adjacency(manifold_only=True)
    a, b = pairs[:, 0], pairs[:, 1]
    bend = 1.0 - np.clip((normal[a] * normal[b]).sum(1), -1.0, 1.0)
    w = np.linalg.norm(centre[a] - centre[b], axis=1) * (1.0 + NORMAL_WEIGHT * bend)
    w = np.maximum(w, 1e-12 * (float(w.max()) if len(w) else 1.0) + 1e-300)
    nf = len(faces)
    return coo_matrix((np.r_[w, w], (np.r_[a, b], np.r_[b, a])), shape=(nf, nf)).tocsr()


def grow_charts(triangles: np.ndarray, graph, target: int) -> np.ndarray:
    """Chart label (f,) int64 of each face: seeds on a voxel grid sized for `target` charts (and
    one in every connected piece), each face joined to its nearest seed along `graph`."""
    from scipy.sparse.csgraph import connected_components

    centre = triangles.mean(1)
    area = geometry.areas(triangles)
    side = float(np.sqrt(area.sum() / max(target, 1))) * 1.2
    cell = np.floor((centre - centre.min(0)) / max(side, 1e-300)).astype(np.int64)
    _, seeds = np.unique(cell, axis=0, return_index=True)
    _, piece = connected_components(graph, directed=False)
    unseeded = np.setdiff1d(np.unique(piece), piece[seeds])
    if len(unseeded):
        _, first = np.unique(piece, return_index=True)
        seeds = np.r_[seeds, first[unseeded]]
    seeds = np.unique(seeds)
    labels = _nearest_seed(graph, seeds)
    for _ in range(LLOYD_ROUNDS):  # move each seed to its chart's middle: rounder charts
        k = int(labels.max()) + 1
        weight = np.bincount(labels, weights=area, minlength=k)
        middle = (
            np.stack(
                [np.bincount(labels, weights=area * centre[:, d], minlength=k) for d in range(3)], 1
            )
            / np.maximum(weight, 1e-300)[:, None]
        )
        gap = np.linalg.norm(centre - middle[labels], axis=1)
        order = np.lexsort((gap, labels))
        first = np.r_[True, labels[order][1:] != labels[order][:-1]]
        seeds = np.unique(order[first])
        labels = _nearest_seed(graph, seeds)
    return labels


def flat_triangles(p: np.ndarray) -> np.ndarray:
    """Each triangle (t, 3, 3) laid flat on its own with its first edge along +u: (t, 3, 2)."""
    e0 = p[:, 1] - p[:, 0]
    e2 = p[:, 2] - p[:, 0]
    l0 = np.linalg.norm(e0, axis=1)
    l0 = np.where(l0 > 0, l0, 1.0)
    out = np.zeros((len(p), 3, 2))
    out[:, 1, 0] = l0
    out[:, 2, 0] = (e0 * e2).sum(1) / l0
    out[:, 2, 1] = np.linalg.norm(np.cross(e0, e2), axis=1) / l0
    return out


# -- steps -----------------------------------------------------------------------------------
def _nearest_seed(graph, seeds: np.ndarray) -> np.ndarray:
    """Index into `seeds` of the seed nearest to each node (multi-source Dijkstra): (n,) int64."""
    from scipy.sparse.csgraph import dijkstra

    _, _, source = dijkstra(
        graph, directed=False, indices=seeds, min_only=True, return_predecessors=True
    )
    source = np.asarray(source, dtype=np.int64)
    lost = source < 0  # cannot happen with a seed in every piece; be safe
    if lost.any():
        source[lost] = seeds[0]
    lookup = np.full(graph.shape[0], -1, dtype=np.int64)
    lookup[seeds] = np.arange(len(seeds))
    labels = lookup[source]
    labels[lost] = len(seeds) + np.arange(int(lost.sum()))
    return labels


def _flatten(v, f, labels, todo, tri, progress, cancelled, round_) -> np.ndarray:
    """LSCM of the charts `todo` into `tri` (in place); the labels of charts that failed."""
    from assemblage.errors import PreparationCancelled

    order = np.argsort(labels, kind="stable")
    ids, starts = np.unique(labels[order], return_index=True)
    ends = np.r_[starts[1:], len(order)]
    where = dict(zip(ids.tolist(), zip(starts.tolist(), ends.tolist(), strict=True), strict=True))
    bad = []
    for i, chart in enumerate(np.asarray(todo).tolist()):
        if cancelled is not None and cancelled():
            raise PreparationCancelled("mesh preparation cancelled")
        if progress is not None and i % 16 == 0:
            progress(i / max(len(todo), 1), f"flattening charts (round {round_ + 1})")
        s, e = where[chart]
        sel = order[s:e]
        flat = _lscm_chart(v, f[sel])
        if flat is None or not (signed_areas(flat) > 0).all():
            bad.append(chart)
            flat = flat_triangles(v[f[sel]]) if flat is None else flat
        tri[sel] = flat
    return np.asarray(bad, dtype=np.int64)


def _lscm_chart(v, faces) -> np.ndarray | None:
    """One chart by free-boundary LSCM, area-scaled and turned long side along u:
    (t, 3, 2) or None when the solve fails."""
    p = v[faces]
    if len(faces) == 1:
        return flat_triangles(p)
    import igl

    used, local = np.unique(faces, return_inverse=True)
    cv = np.ascontiguousarray(v[used])
    cf = np.ascontiguousarray(local.reshape(-1, 3), dtype=np.int64)
    centred = cv - cv.mean(0)
    axis = np.linalg.svd(centred, full_matrices=False)[2][0]
    along = centred @ axis
    b = np.array([int(np.argmin(along)), int(np.argmax(along))], dtype=np.int64)
    if b[0] == b[1]:
        return None
    bc = np.array([[0.0, 0.0], [1.0, 0.0]])
    try:
        result = igl.lscm(cv, cf, b, bc)
    except Exception:  # libigl raises RuntimeError / ValueError on singular systems
        return None
    uv = np.asarray(result[0] if isinstance(result, tuple) else result, dtype=np.float64)
    if uv.shape != (len(cv), 2) or not np.isfinite(uv).all():
        return None
    t = uv[cf]

    signed = signed_areas(t)
    total = float(signed.sum())
    if total < 0:
        t[..., 0] *= -1
        total = -total
    if not total > 0:
        return None
    world = float(geometry.areas(p).sum())
    t *= np.sqrt(world / total)
    # turn the chart to its smallest bounding box, long side along u (tighter shelves)
    flat = t.reshape(-1, 2)
    flat = flat - flat.mean(0)
    angle = np.linspace(0.0, np.pi / 2, TURNS, endpoint=False)
    c, s = np.cos(angle), np.sin(angle)
    x = flat[:, :1] * c - flat[:, 1:] * s  # (corners, TURNS)
    y = flat[:, :1] * s + flat[:, 1:] * c
    w, h = x.max(0) - x.min(0), y.max(0) - y.min(0)
    k = int(np.argmin(w * h))
    out = np.stack([x[:, k], y[:, k]], axis=1)
    if h[k] > w[k]:
        out = np.stack([out[:, 1], -out[:, 0]], axis=1)
    return out.reshape(-1, 3, 2)


def _split(p, graph, labels, bad) -> tuple[np.ndarray, np.ndarray]:
    """Every chart in `bad` grown again as two, from two far-apart faces: (new labels, the
    labels to flatten again)."""
    labels = labels.copy()
    next_label = int(labels.max()) + 1
    todo = []
    centre = p.mean(1)
    for chart in np.asarray(bad).tolist():
        sel = np.flatnonzero(labels == chart)
        if len(sel) < 2:
            continue
        c = centre[sel] - centre[sel].mean(0)
        axis = np.linalg.svd(c, full_matrices=False)[2][0]
        along = c @ axis
        seeds = np.array([int(np.argmin(along)), int(np.argmax(along))])
        sub = graph[sel][:, sel]
        halves = _nearest_seed(sub, np.unique(seeds))
        second = halves != halves[seeds[0]]
        if not second.any() or second.all():  # one seed reached everything: cut by the axis
            second = along > np.median(along)
        labels[sel[second]] = next_label
        todo += [chart, next_label]
        next_label += 1
    return labels, np.asarray(todo, dtype=np.int64)
