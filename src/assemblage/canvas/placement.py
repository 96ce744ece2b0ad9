"""Placement on a mesh: where the grid's (x, y) position values land on the surface.

Four modes (`PLACEMENTS`; "auto" picks "uv" where the file has its own texture coordinates, else
"surface"):

- ``uv`` — the paper's: (x, y) is a point (u, v) of the layout; a point outside every layout
  triangle places nothing.
- ``surface`` — every point lands: the unit square is mapped onto the layout area-uniformly (by
  surface area) with the inverse cumulative distribution of the layout's area, column by column
  (x picks a column of the layout in proportion to the surface area in it, y a point of that
  column in proportion to the area below it), so a random genome covers the whole model and
  neighbouring grid points stay neighbours within a chart.
- ``cylindrical`` — x is the angle around the up axis (0 … 2π, right-handed about up, 0 along +x),
  y the height (0 at the bottom of the model, 1 at the top); the point is where a ray from the
  axis at that height, in that direction, leaves the model for the last time (its outer
  surface). Independent of any unfolding, so one genome looks alike on different models.
- ``spherical`` — x the same angle, y the elevation seen from the centre of the model's box
  (0 straight down, 1 straight up); the point is where a ray from the centre leaves the model.

Rays are cast once, at preparation, onto a `HIT_RESOLUTION`² map of (angle, height/elevation)
cells: each cell keeps the face its centre's ray leaves through last (cells whose ray misses the
model take the face of the nearest cell that hits, looking first along the same angle). A query
then intersects its own ray with the plane of its cell's face, and keeps the point on that
triangle (clamped to it where it falls just outside), so placing 262,144 points costs a few
array operations. Large queries (`jit.wanted`) of `surface` and of the ray modes run as
compiled loops, a pass over the points with the same float64 operations (`_surface_kernel`,
`_ray_kernel`; cosines and sines still taken by NumPy): the same faces and barycentrics. Those
passes are split over the threads (`jit.split`), a contiguous part of the points each: every
point is answered alone, so the answers do not depend on the number of threads.

The up axis (`UPS`) is "y" or "z"; "auto" is z for STL files (CAD and 3D printing are Z-up) and y
otherwise (glTF is Y-up by definition; OBJ, PLY and OFF are in practice mostly Y-up).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from assemblage import jit
from assemblage.errors import InputError

PLACEMENTS = ("auto", "uv", "surface", "cylindrical", "spherical")
UPS = ("auto", "y", "z")
#: Largest spread of a layout's scale (`_stretch`) that `surface` placement addresses directly;
#: beyond it the surface table is built over the project's charts instead.
SURFACE_MAX_STRETCH = 12.0
#: Cells on a side of the area table of `surface` and of the ray-cast hit map.
SURFACE_RESOLUTION = 512
HIT_RESOLUTION = 512
#: Cost of a step in angle against one in height or elevation, when a missed ray takes the face
#: of the nearest ray that hits (cylindrical: the angle stays nearly exact; measured on the test
#: meshes for the best rank correlation of both coordinates).
MISS_ANGLE_COST = {"cylindrical": 4.0, "spherical": 1.0}
#: Triangles whose candidate cells are tested per batch while casting rays.
RAY_BATCH = 1 << 21
#: Points a ray query computes at a time (`locate_rays`): each block's temporaries, some thirty
#: (k,) float64 arrays, stay in the processor's cache.
RAY_CHUNK = 16384


def check(placement: str, up: str) -> None:
    """Raise InputError unless `placement` and `up` are known names."""
    if placement not in PLACEMENTS:
        raise InputError(f"placement must be one of {', '.join(PLACEMENTS)}, not {placement!r}")
    if up not in UPS:
        raise InputError(f"up must be one of {', '.join(UPS)}, not {up!r}")


def resolve_placement(placement: str, own_uvs: bool) -> str:
    """The mode "auto" stands for: "uv" where the file has its own texture coordinates, else
    "surface"; any other mode is itself."""
    if placement == "auto":
        return "uv" if own_uvs else "surface"
    return placement


def resolve_up(up: str, path: Path | None) -> str:
    """The up axis "auto" stands for: "z" for STL files, else "y"."""
    if up != "auto":
        return up
    return "z" if path is not None and path.suffix.lower() == ".stl" else "y"


def frame(up: str) -> np.ndarray:
    """(3, 3) rows e1, e2, up: angle 0 along e1, a quarter turn (right-handed about up) along e2."""
    u = np.array([0.0, 1.0, 0.0]) if up == "y" else np.array([0.0, 0.0, 1.0])
    e1 = np.array([1.0, 0.0, 0.0])
    return np.stack([e1, np.cross(u, e1), u])


# -- building the tables (at preparation) ----------------------------------------------------
def build(kind: str, up: str, vertices, faces, layout, locator, world_area, uv_area) -> dict:
    """The lookup tables of placement `kind` ("surface", "cylindrical", "spherical") as a dict of
    arrays (what the cache stores); {} for "uv", which uses the layout's locator."""
    if kind == "uv":
        return {}
    if kind == "surface":
        layout = np.asarray(layout)
        if _stretch(world_area, uv_area) > SURFACE_MAX_STRETCH:
            # a layout whose scale varies too much (LSCM of a hand: fingers shrunk to specks)
            # addresses the surface unevenly; the project's charts keep every face's area
            from assemblage.canvas.charts import chart_atlas
            from assemblage.canvas.locate import TriangleLocator
            from assemblage.canvas.planar import normalise, signed_areas

            layout = normalise(chart_atlas(vertices, faces)[0])
            uv_area = np.abs(signed_areas(layout))
            tables = _build_surface(TriangleLocator(layout), layout, world_area, uv_area)
            return {**tables, "surface_layout": layout}
        return _build_surface(locator, layout, world_area, uv_area)
    return _build_rays(kind, up, np.asarray(vertices, np.float64), np.asarray(faces, np.int64))


def _stretch(world_area, uv_area) -> float:
    """Spread of a layout's scale: the ratio of the 95th to the 5th percentile (by surface area)
    of the surface area per layout area of its faces."""
    ok = uv_area > 0
    if not ok.any():
        return np.inf
    density = world_area[ok] / uv_area[ok]
    order = np.argsort(density)
    cdf = np.cumsum(world_area[ok][order]) / world_area[ok].sum()
    lo, hi = density[order][np.searchsorted(cdf, [0.05, 0.95]).clip(0, len(order) - 1)]
    return float(hi / max(lo, 1e-300))


def _build_surface(
    locator, layout, world_area, uv_area, resolution: int = SURFACE_RESOLUTION
) -> dict:
    r = resolution
    c = (np.arange(r, dtype=np.float64) + 0.5) / r
    u, v = np.meshgrid(c, c)  # [i, j]: row i at v, column j at u
    face, _ = locator.locate(np.stack([u.ravel(), v.ravel()], axis=1))
    face = face.reshape(r, r)
    inside = face >= 0
    if not inside.any() and not (uv_area > 0).any():
        raise InputError("mesh: the layout covers no cell of the surface table")
    density = np.where(uv_area > 0, world_area / np.where(uv_area > 0, uv_area, 1.0), 0.0)
    weight = np.where(inside, density[np.where(inside, face, 0)], 0.0) / (r * r)
    # a face too small to hold a cell centre adds its area to the cell of its centroid (the
    # cell's points land on the cell's face, or on the largest such face where no face holds
    # the centre): every face's area counts
    held = np.zeros(len(world_area), dtype=bool)
    held[face[inside]] = True
    small = np.flatnonzero(~held & (uv_area > 0))
    if len(small):
        cell = np.clip(np.floor(layout[small].mean(1) * r).astype(np.int64), 0, r - 1)
        np.add.at(weight, (cell[:, 1], cell[:, 0]), world_area[small])
        empty = face[cell[:, 1], cell[:, 0]] < 0
        order = np.argsort(world_area[small][empty], kind="stable")  # the largest written last
        face[cell[empty][order, 1], cell[empty][order, 0]] = small[empty][order]
    column = weight.sum(0)
    column_cdf = np.r_[0.0, np.cumsum(column)] / column.sum()
    rows = np.cumsum(weight, axis=0) / np.where(column > 0, column, 1.0)
    row_cdf = np.concatenate([np.zeros((1, r)), rows], axis=0).T  # (columns, r + 1)
    return {
        "surface_face": face.astype(np.int32),
        "surface_column_cdf": column_cdf,
        "surface_row_cdf": row_cdf,
    }


def _build_rays(kind, up, v, f, resolution: int = HIT_RESOLUTION) -> dict:
    basis = frame(up)
    lo, hi = v.min(0), v.max(0)
    centre = (lo + hi) / 2
    height = (float(lo @ basis[2]), float(hi @ basis[2]))
    r = resolution
    coords = _coordinates(kind, v - centre, basis, height)  # (v, 2) in [0, 1]
    cu, cv = coords[f][..., 0], coords[f][..., 1]  # (f, 3) each
    du = (cu - cu[:, :1] + 0.5) % 1.0 - 0.5  # unwrap the angle around corner 0
    umin, umax = cu[:, 0] + du.min(1), cu[:, 0] + du.max(1)
    around = (du.max(1) - du.min(1)) > 0.5  # encloses the axis: every angle
    umin, umax = np.where(around, 0.0, umin), np.where(around, 1.0, umax)
    vmin, vmax = cv.min(1), cv.max(1)
    if kind == "spherical":  # a triangle over a pole spans every angle above/below it
        pole = around
        vmin = np.where(pole & (cv.mean(1) < 0.5), 0.0, vmin)
        vmax = np.where(pole & (cv.mean(1) >= 0.5), 1.0, vmax)
    i0 = np.floor(umin * r - 0.5).astype(np.int64)
    i1 = np.floor(umax * r - 0.5).astype(np.int64) + 1
    j0 = np.clip(np.floor(vmin * r - 0.5).astype(np.int64), 0, r - 1)
    j1 = np.clip(np.floor(vmax * r - 0.5).astype(np.int64) + 1, 0, r - 1)
    nu = np.minimum(i1 - i0 + 1, r)
    nv = j1 - j0 + 1
    per = nu * nv
    best_t = np.full(r * r, -np.inf)
    best_face = np.full(r * r, -1, dtype=np.int64)
    best_bary = np.zeros((r * r, 3))
    p0, p1, p2 = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cum = np.cumsum(per)
    start = 0
    while start < len(f):
        base = cum[start - 1] if start else 0
        stop = max(int(np.searchsorted(cum, base + RAY_BATCH, "right")), start + 1)
        tri = np.arange(start, stop)
        count = per[tri]
        owner = np.repeat(tri, count)
        local = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        iu = (i0[owner] + local % nu[owner]) % r
        jv = j0[owner] + local // nu[owner]
        origin, direction = _rays(kind, (iu + 0.5) / r, (jv + 0.5) / r, centre, basis, height)
        t, bary, hit = _intersect(origin, direction, p0[owner], p1[owner], p2[owner])
        cell = jv * r + iu
        t = np.where(hit, t, -np.inf)
        better = t > best_t[cell]
        # several candidates of one cell in a batch: keep the farthest (sort, take the last)
        cand = np.flatnonzero(better)
        order = cand[np.lexsort((t[cand], cell[cand]))]
        last = np.r_[cell[order][1:] != cell[order][:-1], True]
        pick = order[last]
        best_t[cell[pick]] = t[pick]
        best_face[cell[pick]] = owner[pick]
        best_bary[cell[pick]] = bary[pick]
        start = stop
    hit_map = best_face.reshape(r, r)  # [j (height/elevation), i (angle)]
    hit_bary = best_bary.reshape(r, r, 3)
    missed = hit_map < 0
    if missed.all():
        raise InputError("mesh: no ray from the model's axis meets its surface")
    if missed.any():
        from scipy import ndimage

        # periodic in the angle; a step in angle costs MISS_ANGLE_COST steps in height
        wide = np.concatenate([missed, missed, missed], axis=1)
        _, (ri, ci) = ndimage.distance_transform_edt(
            wide, sampling=(1.0, MISS_ANGLE_COST[kind]), return_indices=True
        )
        ri, ci = ri[:, r : 2 * r], ci[:, r : 2 * r] % r
        hit_map = hit_map[ri, ci]
        hit_bary = hit_bary[ri, ci]
    return {
        "ray_face": hit_map.astype(np.int32),
        "ray_bary": _clamped(hit_bary.reshape(-1, 3)).reshape(r, r, 3).astype(np.float32),
        "ray_hit": ~missed,
        "ray_missed": np.float64(missed.mean()),
        "ray_centre": centre,
        "ray_basis": basis,
        "ray_height": np.array(height, dtype=np.float64),
    }


def _coordinates(kind, d, basis, height) -> np.ndarray:
    """(u, v) of points d (k, 3) relative to the centre: angle / 2π and height or elevation."""
    x, y, z = d @ basis[0], d @ basis[1], d @ basis[2]
    u = (np.arctan2(y, x) / (2 * np.pi)) % 1.0
    if kind == "cylindrical":
        lo, hi = height
        centre_h = (lo + hi) / 2
        v = (z + centre_h - lo) / max(hi - lo, 1e-300)
    else:
        v = (np.arctan2(z, np.hypot(x, y)) / np.pi) + 0.5
    return np.stack([u, np.clip(v, 0.0, 1.0)], axis=1)


def _rays(kind, u, v, centre, basis, height):
    """Origins and unit directions (k, 3) of the rays of canvas points (u, v)."""
    theta = 2 * np.pi * np.asarray(u, np.float64)
    radial = np.cos(theta)[:, None] * basis[0] + np.sin(theta)[:, None] * basis[1]
    v = np.asarray(v, np.float64)
    if kind == "cylindrical":
        lo, hi = height
        h = lo + v * (hi - lo)
        origin = centre + (h - float(centre @ basis[2]))[:, None] * basis[2]
        return origin, radial
    el = (v - 0.5) * np.pi
    direction = np.cos(el)[:, None] * radial + np.sin(el)[:, None] * basis[2]
    return np.broadcast_to(centre, direction.shape), direction


def _intersect(o, d, a, b, c, eps: float = 1e-9):
    """Möller–Trumbore: ray parameter t (k,), barycentrics (k, 3), and whether the ray meets the
    triangle at t > 0 (k,) bool."""
    e1, e2 = b - a, c - a
    pvec = np.cross(d, e2)
    det = (e1 * pvec).sum(1)
    ok = np.abs(det) > 1e-300
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    s = o - a
    l1 = (s * pvec).sum(1) * inv
    q = np.cross(s, e1)
    l2 = (d * q).sum(1) * inv
    t = (e2 * q).sum(1) * inv
    hit = ok & (l1 >= -eps) & (l2 >= -eps) & (l1 + l2 <= 1 + eps) & (t > 0)
    return t, np.stack([1 - l1 - l2, l1, l2], axis=1), hit


# -- queries ---------------------------------------------------------------------------------
#: Buckets per unit of the surface table's searches (`search.BucketSearch`): columns over u in
#: [0, 1], rows over j + v in [0, r + 1] (a column's row table shifted by its index j).
COLUMN_BUCKETS, ROW_BUCKETS = 8192, 512


def locate_surface(tables, layout, u, v, derived=None) -> tuple[np.ndarray, np.ndarray]:
    """Face (k,) and barycentrics (k, 3) of canvas points under `surface` placement; `derived`
    is `surface_queries(tables, layout)`, built once per canvas (built here when not given).

    x picks the column j whose share of the column table holds it (`surface_column_cdf`, a
    search "right"), y the row i of column j's table holding it, both searched as
    `np.searchsorted` would (`BucketSearch`; the row table of every column shifted by its
    index and searched end to end at j + y); the point is then (j + tu, i + tv) / r in the
    layout, tu and tv the fractions of the column and row passed, on the face at the cell's
    centre (clamped to it)."""
    d = derived if derived is not None else surface_queries(tables, layout)
    r = d["r"]
    k = np.size(u)
    if k and jit.wanted(k):  # the kernel clips as np.clip does, reading u and v as they come
        face = np.empty(k, np.int64)
        bary = np.empty((k, 3))
        uq, vq, tables = _flat(u), _flat(v), surface_kernel_arguments(d)

        def run(start, stop):  # each point as in one pass: a part per thread (`jit.split`)
            rows = slice(start, stop)
            _surface_kernel(uq[rows], vq[rows], tables, face[rows], bary[rows])

        jit.split(run, jit.parts(k))
        return face, bary
    u = np.clip(np.asarray(u, np.float64), 0.0, 1.0)
    v = np.clip(np.asarray(v, np.float64), 0.0, 1.0)
    j = d["column_search"].right(u)
    j -= 1
    np.minimum(j, d["last_column"], out=j)
    tu = _fraction(u, np.take(d["column_lo"], j), np.take(d["column_width"], j))
    x = j + v
    i = d["row_search"].right(x)
    jr = j * (r + 1)
    i -= 1
    i -= jr
    i = np.clip(i, 0, np.take(d["last_row"], j))
    at = jr + i  # row_cdf[j, i] in the flat copy: np.take is faster than [j, i]
    tv = _fraction(v, np.take(d["rows"], at), np.take(d["row_width"], at))
    lu = j + tu
    lu /= r
    lv = i + tv
    lv /= r
    # the face at the cell's centre; a point of the cell that lies in a neighbouring triangle
    # is kept on this one's edge (less than a cell away)
    face = np.take(d["face"], i * r + j)
    return face, _clamped_planar(np.take(d["faces"], face, axis=1), lu, lv)


def _flat(x) -> np.ndarray:
    """x as a 1-D array of floats (its own float type, float64 for any other), a view where
    it is one already."""
    x = np.asarray(x)
    if x.dtype not in (np.float32, np.float64):
        x = x.astype(np.float64)
    return x.reshape(-1)


#: The barycentrics of a face's centroid.
THIRD = 1.0 / 3.0


def _surface_kernel_tables(d: dict) -> dict:
    """The tables of `surface_queries` as `_surface_kernel` reads them, the same values laid
    out for a grid's order of queries (made once per derived dict): "faces" (f, 7) a row per
    face; "rows" (r + 1, r, 2) the row table and each cell's width, [i, j] for column j's row i
    (neighbouring columns side by side); "row_search" the row search's (scale, shift, q,
    buckets, threshold, counts, values) with bucket b at (b % per) · q + b // per, per =
    2^shift (the search's scale, a power of two: a mask and a shift, not two divisions) — the
    buckets of one offset in every column side by side — and counts (·, 2) below / above."""
    kt = d.get("kernel_tables")
    if kt is None:
        r = d["r"]
        search = d["row_search"]
        scale, buckets, threshold, below, above, values = search.arrays()
        per = int(scale)
        shift = per.bit_length() - 1
        assert per == 1 << shift  # `BucketSearch.scale` is a power of two
        q = -(-buckets // per)
        # bucket b = p · per + o goes to o · q + p: the buckets as a (q, per) table, transposed
        # (padded past the last bucket: NaN, no counts)
        thr = np.full(per * q, np.nan)
        thr[:buckets] = threshold
        thr = np.ascontiguousarray(thr.reshape(q, per).T).reshape(-1)
        counts = np.zeros((q, per, 2), np.int64)
        counts.reshape(-1, 2)[:buckets, 0] = below
        counts.reshape(-1, 2)[:buckets, 1] = above
        counts = np.ascontiguousarray(counts.transpose(1, 0, 2)).reshape(-1, 2)
        rows = np.empty((r + 1, r, 2))
        rows[:, :, 0] = d["rows"].reshape(r, r + 1).T
        rows[:, :, 1] = d["row_width"].reshape(r, r + 1).T
        kt = d["kernel_tables"] = {
            "faces": np.ascontiguousarray(d["faces"].T),
            "rows": rows,
            "row_search": (scale, shift, q, buckets, thr, counts, values),
        }
    return kt


def surface_kernel_arguments(d: dict) -> tuple:
    """The tables `_surface_kernel` reads, in its order after the queries: r, 1 / r where r is
    a power of two (else 0), the column search, the row search, column starts and widths, rows,
    last rows, last column, face map, faces."""
    kt = _surface_kernel_tables(d)
    r = int(d["r"])
    return (
        r,
        1.0 / r if r & (r - 1) == 0 else 0.0,  # a power of two: x / r is x · (1 / r) exactly
        *(d["column_search"].arrays()),
        *kt["row_search"],
        d["column_lo"],
        d["column_width"],
        kt["rows"],
        d["last_row"],
        int(d["last_column"]),
        d["face"],
        kt["faces"],
    )


@jit.helper
def _search_right(values, x, lo, hi):
    """`np.searchsorted(values, x, "right")` for kernels, knowing the answer lies in [lo, hi]
    (a bucket's bounds): NaN sorts after every value."""
    if np.isnan(x):
        return values.shape[0]
    while lo < hi:
        mid = (lo + hi) >> 1
        if x < values[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo


@jit.kernel
def _surface_kernel(u, v, tables, face, bary):
    """`locate_surface` compiled, a point at a time, for u, v (k,) of either float type (read
    as float64 and clipped here as np.clip clips: NaN stays NaN, −0.0 becomes 0.0): the same
    float64 operations (the searches' answers are `np.searchsorted`'s), into face (k,) and
    bary (k, 3); `tables` is `surface_kernel_arguments` (the row search, rows and faces as
    `_surface_kernel_tables` lays them out)."""
    (
        r, inverse, c_scale, c_buckets, c_threshold, c_below, c_above, c_values, r_scale,
        r_shift, r_q, r_buckets, r_threshold, r_counts, r_values, column_lo, column_width, rows,
        last_row, last_column, face_map, faces
    ) = tables  # fmt: skip
    for k in range(u.shape[0]):
        x = np.float64(u[k])
        y = np.float64(v[k])
        if not np.isnan(x):  # np.clip: np.minimum(np.maximum(x, 0), 1), NaN passed on
            x = x if x > 0.0 else 0.0
            x = x if x < 1.0 else 1.0
        if not np.isnan(y):
            y = y if y > 0.0 else 0.0
            y = y if y < 1.0 else 1.0
        # `BucketSearch.right` of x (c_ arrays): the bucket's answer where it holds at most
        # one distinct value, else `np.searchsorted(values, x, "right")` (NaN after all)
        b = np.floor(x * c_scale)
        j = -1
        lo, hi = 0, c_values.shape[0]
        if b >= 0 and b < c_buckets:
            t = c_threshold[int(b)]
            if not np.isnan(t):
                j = c_above[int(b)] if x >= t else c_below[int(b)]
            else:  # the answer lies between the counts below the bucket's two edges
                lo = c_below[int(b)]
                if b + 1 < c_buckets:
                    hi = c_below[int(b) + 1]
        if j < 0:
            j = _search_right(c_values, x, lo, hi)
        j -= 1
        if j > last_column:
            j = last_column
        tu = (x - column_lo[j]) / column_width[j]
        if tu < 0.0:  # np.clip(tu, 0, 1) but for a zero's sign, which j + tu drops: NaN stays
            tu = 0.0
        elif tu > 1.0:
            tu = 1.0
        z = j + y
        # `BucketSearch.right` of z (r_ arrays): the bucket's answer where it holds at most
        # one distinct value, else `np.searchsorted(values, z, "right")` (NaN after all)
        b = np.floor(z * r_scale)
        i = -1
        lo, hi = 0, r_values.shape[0]
        if b >= 0 and b < r_buckets:
            bucket = int(b)  # ≥ 0: % per and // per as a mask and a shift
            at = (bucket & ((1 << r_shift) - 1)) * r_q + (bucket >> r_shift)
            t = r_threshold[at]
            if not np.isnan(t):
                i = r_counts[at, 1] if z >= t else r_counts[at, 0]
            else:  # the answer is at least the count below the bucket
                lo = r_counts[at, 0]
        if i < 0:
            i = _search_right(r_values, z, lo, hi)
        jr = j * (r + 1)
        i = i - 1 - jr
        top = last_row[j]
        if i < 0:
            i = 0
        if i > top:
            i = top
        tv = (y - rows[i, j, 0]) / rows[i, j, 1]
        if tv < 0.0:
            tv = 0.0
        elif tv > 1.0:
            tv = 1.0
        if inverse > 0.0:  # the same quotients (r a power of two), without dividing
            lu = (j + tu) * inverse
            lv = (i + tv) * inverse
        else:
            lu = (j + tu) / r
            lv = (i + tv) / r
        f = face_map[i * r + j]
        face[k] = f
        # `_clamped_planar`
        dx = lu - faces[f, 0]
        dy = lv - faces[f, 1]
        det = faces[f, 6]
        l1 = (dx * faces[f, 5] - dy * faces[f, 4]) / det
        l2 = (faces[f, 2] * dy - faces[f, 3] * dx) / det
        b0 = 1 - l1 - l2
        # np.maximum(b, 0.0): NaN stays NaN, −0.0 becomes 0.0 (the second of two equals)
        if b0 <= 0.0:
            b0 = 0.0
        if l1 <= 0.0:
            l1 = 0.0
        if l2 <= 0.0:
            l2 = 0.0
        total = b0 + l1 + l2
        if total > 0:
            bary[k, 0] = b0 / total
            bary[k, 1] = l1 / total
            bary[k, 2] = l2 / total
        else:
            bary[k, 0] = THIRD
            bary[k, 1] = THIRD
            bary[k, 2] = THIRD


def surface_queries(tables, layout) -> dict[str, np.ndarray]:
    """What `locate_surface` reads besides the tables, derived from them once: "column_search"
    and "row_search" (`BucketSearch` of the column table and of "flat", every column's row
    table shifted by its column, end to end), "column_lo" / "column_width" (each column's start
    in the column table and its width, 1 where it has none), "rows" / "row_width" (the row table
    flattened, C order, and each cell's width, 1 where it has none), "last_row" (per column,
    the last cell with area), "last_column" (the last column with area), "face" (the face map
    flattened, int64) and "faces" (7, f) float64 — each layout triangle's corner a, edges b − a
    and c − a, and their determinant, one component a row (so that a query's gather,
    `np.take(..., axis=1)`, gives contiguous components)."""
    from assemblage.canvas.search import BucketSearch

    col_cdf = np.asarray(tables["surface_column_cdf"], np.float64)
    row_cdf = np.asarray(tables["surface_row_cdf"], np.float64)
    r = tables["surface_face"].shape[0]
    column = col_cdf[1:] - col_cdf[:-1]
    cells = row_cdf[:, 1:] - row_cdf[:, :-1]
    tri = np.asarray(tables.get("surface_layout", layout), np.float64)
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    det = np.where(np.abs(det) > 1e-300, det, 1e-300)
    flat = (row_cdf + np.arange(r)[:, None]).ravel()  # column j's table, shifted by j
    rows = np.ascontiguousarray(row_cdf).reshape(-1)
    lo, hi = rows[:-1], rows[1:]
    return {
        "r": r,
        "column_search": BucketSearch(col_cdf, 1.0, COLUMN_BUCKETS),
        "row_search": BucketSearch(flat, r + 1, ROW_BUCKETS),
        "column_lo": col_cdf[:-1].copy(),
        "column_width": np.where(column > 0, column, 1.0),
        "rows": rows,
        "row_width": np.r_[np.where(hi > lo, hi - lo, 1.0), 1.0],
        "last_row": r - 1 - np.argmax(cells[:, ::-1] > 0, axis=1),
        "last_column": np.int64(np.flatnonzero(column > 0)[-1]),
        "face": np.asarray(tables["surface_face"]).reshape(-1).astype(np.int64),
        "faces": np.ascontiguousarray(np.concatenate([a, e1, e2, det[:, None]], axis=1).T),
    }


def _clamped_planar(rows, px, py) -> np.ndarray:
    """`_clamped(_planar_bary(tri, p))` from the gathered columns (7, k) of `surface_queries`'
    "faces" (a, e1, e2, det) and the points' coordinates px, py: the same operations, without
    (k, 3, 2) gathers and (k, 3) temporaries."""
    dx, dy = px - rows[0], py - rows[1]
    e1x, e1y, e2x, e2y, det = rows[2], rows[3], rows[4], rows[5], rows[6]
    l1 = dx * e2y
    l1 -= dy * e2x
    l1 /= det
    l2 = e1x * dy
    l2 -= e1y * dx
    l2 /= det
    b0 = 1 - l1
    b0 -= l2
    # np.clip(b, 0, None) is np.maximum(b, 0)
    np.maximum(b0, 0.0, out=b0)
    b1 = np.maximum(l1, 0.0, out=l1)
    b2 = np.maximum(l2, 0.0, out=l2)
    total = b0 + b1
    total += b2
    out = np.empty((len(total), 3))
    ok = total > 0
    if ok.all():
        for c, b in enumerate((b0, b1, b2)):
            np.divide(b, total, out=out[:, c])
        return out
    safe = np.where(ok, total, 1.0)
    for c, b in enumerate((b0, b1, b2)):
        out[:, c] = np.where(ok, b / safe, 1.0 / 3.0)
    return out


def _fraction(q, lo, width) -> np.ndarray:
    """Where q lies in a cell starting at lo, `width` wide (1 where the cell has none), in
    [0, 1]."""
    out = q - lo
    out /= width
    return np.clip(out, 0.0, 1.0, out=out)


def face_planes(vertices, faces) -> np.ndarray:
    """Per face, what a ray query needs in one column: (12, f) float64 — corner a, the unit
    normal n, and the dual vectors m1, m2 of the edges (b − a, c − a), so that a point p of the
    plane has barycentrics (1 − l1 − l2, l1, l2) with l1 = m1·(p − a), l2 = m2·(p − a); one
    component a row, so that a query's gather (`np.take(..., axis=1)`) is contiguous."""
    p = np.asarray(vertices, np.float64)[faces]
    a, e1, e2 = p[:, 0], p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    n = np.cross(e1, e2)
    length = np.linalg.norm(n, axis=1, keepdims=True)
    n = n / np.where(length > 0, length, 1.0)
    d00, d01, d11 = (e1 * e1).sum(1), (e1 * e2).sum(1), (e2 * e2).sum(1)
    det = d00 * d11 - d01 * d01
    det = np.where(det > 1e-300, det, 1e-300)[:, None]
    m1 = (d11[:, None] * e1 - d01[:, None] * e2) / det
    m2 = (d00[:, None] * e2 - d01[:, None] * e1) / det
    return np.ascontiguousarray(np.concatenate([a, n, m1, m2], axis=1).T)


def ray_queries(kind, tables, planes) -> dict:
    """What `locate_rays` reads besides the tables, derived from them once per canvas: "kind",
    "r" (cells on a side), "face" (the hit map flattened, int64), "hit" (flattened) and "bary"
    ((r², 3) float64, the table's float32 barycentrics as the queries use them), "planes"
    (`face_planes` of the mesh), and the rays' "centre", "basis" and "height"."""
    face_map = np.asarray(tables["ray_face"])
    return {
        "kind": kind,
        "r": face_map.shape[0],
        "face": face_map.reshape(-1).astype(np.int64),
        "hit": np.ascontiguousarray(tables["ray_hit"]).reshape(-1),
        "bary": np.asarray(tables["ray_bary"]).reshape(-1, 3).astype(np.float64),
        "planes": planes,
        "centre": np.asarray(tables["ray_centre"], np.float64),
        "basis": np.asarray(tables["ray_basis"], np.float64),
        "height": tuple(float(h) for h in tables["ray_height"]),
    }


def locate_rays(kind, tables, planes, u, v, derived=None) -> tuple[np.ndarray, np.ndarray]:
    """Face (k,) and barycentrics (k, 3) of canvas points under a ray-cast placement (see
    `ray_landing`, which also gives the gathered face planes)."""
    face, bary, _ = ray_landing(kind, tables, planes, u, v, derived, want_planes=False)
    return face, bary


def ray_landing(kind, tables, planes, u, v, derived=None, *, want_planes: bool = True):
    """Face (k,) int64, barycentrics (k, 3) and the faces' `face_planes` columns (12, k) of
    canvas points under a ray-cast placement; `planes` is `face_planes` of the mesh, `derived`
    is `ray_queries(kind, tables, planes)`, built once per canvas (built here when not given).

    Each point's ray meets the plane of its cell's face at t = n·(a − o) / n·d; the point's
    barycentrics there are clamped into the face where the ray keeps its own point, else the
    cell's are taken.

    The table gathers are made for all points at once, one table row at a time (a face
    table's row, 8 bytes a face, stays in cache while it is gathered), the arithmetic
    `RAY_CHUNK` points at a time into scratch arrays reused block after block (`_ray_block`;
    every step is a function of the point alone: the same rows as all at once). (The products
    and sums are those of the vector formulas, in their order.) Without `want_planes` the
    planes come back as None, and large queries take the compiled loop (`_ray_kernel`, the same
    operations)."""
    d = derived if derived is not None else ray_queries(kind, tables, planes)
    u = np.asarray(u, np.float64).reshape(-1)
    v = np.asarray(v, np.float64).reshape(-1)
    k = len(u)
    r = d["r"]
    uw = _wrapped(u)
    vc = np.clip(v, 0.0, 1.0)
    if want_planes is False and k and jit.wanted(k):
        landed = _ray_kernel_landing(d, uw, vc)
        if landed is not None:
            return (*landed, None)
    cell = np.empty(k, np.int64)
    i = np.empty(k, np.int64)
    x = np.multiply(uw, r)
    np.copyto(i, x, casting="unsafe")  # as astype(np.int64): toward zero
    np.minimum(i, r - 1, out=i)
    np.multiply(vc, r, out=x)
    np.copyto(cell, x, casting="unsafe")
    np.minimum(cell, r - 1, out=cell)
    cell *= r
    cell += i  # j * r + i
    face = np.take(d["face"], cell)
    q = np.take(d["planes"], face, axis=1)  # (12, k): a, n, m1, m2
    hit = np.take(d["hit"], cell)
    bary = np.take(d["bary"], cell, axis=0)
    del x, i, cell
    size = min(k, RAY_CHUNK)
    real = np.empty((18, size))
    flag = np.empty((4, size), bool)
    for start in range(0, k, RAY_CHUNK):
        rows = slice(start, start + RAY_CHUNK)
        n = len(uw[rows])
        _ray_block(
            d, uw[rows], vc[rows], q[:, rows], hit[rows], bary[rows], real[:, :n], flag[:, :n]
        )
    return face, bary, q


def _ray_kernel_landing(d, uw, vc):
    """`ray_landing`'s face and barycentrics by `_ray_kernel`, the cosines and sines taken by
    NumPy first (as `_ray_components` takes them, an element's the same in any slice); None
    where a query is NaN (NumPy's path then answers it as it always has). A contiguous part of
    the points per thread (`jit.split`), each with its own cosines and sines."""
    if np.isnan(uw).any() or np.isnan(vc).any():
        return None
    k = len(uw)
    spherical = d["kind"] != "cylindrical"
    rows = d.get("plane_rows")
    if rows is None:
        rows = d["plane_rows"] = np.ascontiguousarray(d["planes"].T)
    lo, hi = d["height"]
    centre, basis = d["centre"], d["basis"]
    face = np.empty(k, np.int64)
    bary = np.empty((k, 3))

    def run(start, stop):  # each point as in one pass: a part per thread
        at = slice(start, stop)
        trig = np.empty((4, stop - start))
        scratch = np.empty(stop - start)
        _sincos(uw[at], 0.0, 2 * np.pi, trig[0], trig[1], scratch)
        if spherical:
            _sincos(vc[at], -0.5, np.pi, trig[2], trig[3], scratch)
        _ray_kernel(
            uw[at],
            vc[at],
            trig,
            spherical,
            d["r"],
            d["face"],
            d["hit"],
            d["bary"],
            rows,
            centre,
            basis,
            float(hi - lo),
            float(lo),
            float(centre @ basis[2]),
            face[at],
            bary[at],
        )

    jit.split(run, jit.parts(k))
    return face, bary


@jit.kernel
def _ray_kernel(
    uw, vc, trig, spherical, r, face_map, hit_map, bary_map, planes, centre, basis, span, lo,
    lift, face, bary
):  # fmt: skip
    """`ray_landing` compiled, a point at a time, for wrapped u and clipped v (k,) without
    NaN: `_ray_components` (cos and sin of the angle, and of the elevation, in trig (4, k))
    and `_ray_block`, the same float64 operations, into face (k,) and bary (k, 3); planes is
    `face_planes` a row per face (f, 12)."""
    e1x, e1y, e1z = basis[0, 0], basis[0, 1], basis[0, 2]
    e2x, e2y, e2z = basis[1, 0], basis[1, 1], basis[1, 2]
    upx, upy, upz = basis[2, 0], basis[2, 1], basis[2, 2]
    for k in range(uw.shape[0]):
        i = int(uw[k] * r)  # toward zero, as astype
        if i > r - 1:
            i = r - 1
        j = int(vc[k] * r)
        if j > r - 1:
            j = r - 1
        cell = j * r + i
        f = face_map[cell]
        face[k] = f
        b0 = bary_map[cell, 0]
        b1 = bary_map[cell, 1]
        b2 = bary_map[cell, 2]
        # the ray: cos · e1 + sin · e2 (then turned up by the elevation), from the axis or centre
        cos = trig[0, k]
        sin = trig[1, k]
        dx = cos * e1x + sin * e2x
        dy = cos * e1y + sin * e2y
        dz = cos * e1z + sin * e2z
        if spherical:
            ce = trig[2, k]
            se = trig[3, k]
            dx = dx * ce + se * upx
            dy = dy * ce + se * upy
            dz = dz * ce + se * upz
            ox, oy, oz = centre[0], centre[1], centre[2]
        else:
            h = vc[k] * span + lo - lift
            ox = h * upx + centre[0]
            oy = h * upy + centre[1]
            oz = h * upz + centre[2]
        ax, ay, az = planes[f, 0], planes[f, 1], planes[f, 2]
        nx, ny, nz = planes[f, 3], planes[f, 4], planes[f, 5]
        denom = nx * dx + ny * dy + nz * dz
        ok = abs(denom) > 1e-9
        t = (ax - ox) * nx + (ay - oy) * ny + (az - oz) * nz
        if not ok:
            denom = 1.0
        t /= denom
        px = t * dx + ox - ax
        py = t * dy + oy - ay
        pz = t * dz + oz - az
        l1 = planes[f, 6] * px + planes[f, 7] * py + planes[f, 8] * pz
        l2 = planes[f, 9] * px + planes[f, 10] * py + planes[f, 11] * pz
        l0 = 1.0 - l1 - l2
        own = l0 > -0.5 and l1 > -0.5 and l2 > -0.5 and ok and t > 0 and hit_map[cell]
        if own:
            # `_clamped` (np.maximum(b, 0): NaN stays NaN, −0.0 becomes 0.0, the second of
            # two equals)
            if l0 <= 0.0:
                l0 = 0.0
            if l1 <= 0.0:
                l1 = 0.0
            if l2 <= 0.0:
                l2 = 0.0
            total = l0 + l1 + l2
            if total > 0:
                b0, b1, b2 = l0 / total, l1 / total, l2 / total
            else:
                b0, b1, b2 = THIRD, THIRD, THIRD
        bary[k, 0] = b0
        bary[k, 1] = b1
        bary[k, 2] = b2


def _ray_block(d, uw, vc, q, hit, bary, real, flag) -> None:
    """The arithmetic of `locate_rays` for one block of points: wrapped u and clipped v (k,),
    their faces' `face_planes` columns q (12, k), whether their cells' rays hit, and their
    cells' barycentrics bary (k, 3), which it overwrites where the ray keeps its own point;
    `real` (18, k) float64 and `flag` (4, k) bool are scratch."""
    (ox, oy, oz), (dx, dy, dz) = _ray_components(
        d["kind"], uw, vc, d["centre"], d["basis"], d["height"], out=real[:7]
    )
    ax, ay, az, nx, ny, nz = (q[c] for c in range(6))
    denom, w, t, px, py, pz, l0, l1, l2, total, x = real[7:18]
    np.multiply(nx, dx, out=denom)
    np.multiply(ny, dy, out=w)
    denom += w
    np.multiply(nz, dz, out=w)
    denom += w
    ok, own, keep, centroid = flag
    np.abs(denom, out=x)
    np.greater(x, 1e-9, out=ok)
    # n·(a − o) / n·d, where the ray is not along the plane
    np.subtract(ax, ox, out=t)
    t *= nx
    np.subtract(ay, oy, out=w)
    w *= ny
    t += w
    np.subtract(az, oz, out=w)
    w *= nz
    t += w
    np.logical_not(ok, out=keep)
    np.copyto(denom, 1.0, where=keep)
    t /= denom
    # p − a = o + t·d − a, and l1 = m1·(p − a), l2 = m2·(p − a)
    for p, direction, origin, corner in ((px, dx, ox, ax), (py, dy, oy, ay), (pz, dz, oz, az)):
        np.multiply(t, direction, out=p)
        p += origin
        p -= corner
    np.multiply(q[6], px, out=l1)
    np.multiply(q[7], py, out=w)
    l1 += w
    np.multiply(q[8], pz, out=w)
    l1 += w
    np.multiply(q[9], px, out=l2)
    np.multiply(q[10], py, out=w)
    l2 += w
    np.multiply(q[11], pz, out=w)
    l2 += w
    np.subtract(1.0, l1, out=l0)
    l0 -= l2
    # a ray that met this face at its cell's centre meets it (or comes close) itself; a ray that
    # missed the model, or runs along the plane, takes the point its cell's ray met
    np.minimum(l0, l1, out=w)
    np.minimum(w, l2, out=w)
    np.greater(w, -0.5, out=own)
    own &= ok
    np.greater(t, 0, out=keep)
    own &= keep
    own &= hit
    # `_clamped` of (l0, l1, l2) where the ray keeps its own point, component by component
    # (np.clip(b, 0, None) is np.maximum(b, 0))
    for b in (l0, l1, l2):
        np.maximum(b, 0.0, out=b)
    np.add(l0, l1, out=total)
    total += l2
    np.greater(total, 0, out=keep)
    keep &= own
    np.logical_not(keep, out=centroid)
    np.copyto(total, np.nan, where=centroid)  # NaN: the table's, or the centroid
    centroid &= own
    for c, b in enumerate((l0, l1, l2)):
        b /= total
        np.copyto(bary[:, c], b, where=own)
    if centroid.any():
        bary[centroid] = 1.0 / 3.0


def _wrapped(u: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    """u % 1.0 (into `out`, else a new array): for u in [0, 1] the same values without
    np.mod's division (u + 0.0 turns −0.0 into 0.0, as np.mod does, and 1 wraps to 0)."""
    if len(u) and u.min() >= 0.0 and u.max() <= 1.0:
        out = np.add(u, 0.0, out=out)
        np.copyto(out, 0.0, where=out == 1.0)
        return out
    return np.mod(u, 1.0, out=out)


def _sincos(x, shift: float, scale: float, cos_out, sin_out, angle) -> None:
    """np.cos and np.sin of the angles (x + shift) · scale (x · scale where shift is 0), x (k,)
    float64, into cos_out and sin_out; `angle` (k,) float64 is scratch."""
    if shift:
        np.add(x, shift, out=angle)
        angle *= scale
    else:
        np.multiply(x, scale, out=angle)
    np.cos(angle, out=cos_out)
    np.sin(angle, out=sin_out)


def _ray_components(kind, u, v, centre, basis, height, out=None):
    """`_rays` of canvas points (u, v) (u in [0, 1), v in [0, 1]) as components: ((ox, oy, oz),
    (dx, dy, dz)), each (k,) float64 (an origin's component may be a scalar, where every ray
    starts at the centre), written into `out` (seven (k,) float64 arrays) where given — the
    same operations, without (k, 3) temporaries."""
    u = np.asarray(u, np.float64)
    v = np.asarray(v, np.float64)
    if out is None:
        out = np.empty((7, len(u)))
    cos, sin, e, r0, r1, r2, a = out
    _sincos(u, 0.0, 2 * np.pi, cos, sin, e)
    e1, e2, up = basis
    radial = [r0, r1, r2]
    for dim in range(3):  # cos · e1 + sin · e2
        np.multiply(cos, e1[dim], out=radial[dim])
        np.multiply(sin, e2[dim], out=a)
        radial[dim] += a
    if kind == "cylindrical":
        lo, hi = height
        h = np.multiply(v, hi - lo, out=a)
        h += lo
        h -= float(centre @ up)  # lift
        origin = [cos, sin, e]
        for dim in range(3):
            np.multiply(h, up[dim], out=origin[dim])
            origin[dim] += centre[dim]
        return tuple(origin), tuple(radial)
    # the elevation (v − 0.5) π, its cosine and sine
    ce, se = cos, sin
    _sincos(v, -0.5, np.pi, ce, se, e)
    for dim in range(3):  # ce · radial + se · up
        radial[dim] *= ce
        np.multiply(se, up[dim], out=a)
        radial[dim] += a
    return tuple(np.float64(centre[dim]) for dim in range(3)), tuple(radial)


def _planar_bary(tri, p) -> np.ndarray:
    """Barycentrics (k, 3) of 2D points p (k, 2) in triangles tri (k, 3, 2)."""
    a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = p - a
    det = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    det = np.where(np.abs(det) > 1e-300, det, 1e-300)
    l1 = (d[:, 0] * e2[:, 1] - d[:, 1] * e2[:, 0]) / det
    l2 = (e1[:, 0] * d[:, 1] - e1[:, 1] * d[:, 0]) / det
    return np.stack([1 - l1 - l2, l1, l2], axis=1)


def _clamped(bary) -> np.ndarray:
    """Barycentrics moved into their triangle (negative weights to 0, renormalised)."""
    b = np.clip(bary, 0.0, None)
    s = b.sum(1, keepdims=True)
    return np.where(s > 0, b / np.where(s > 0, s, 1.0), 1.0 / 3.0)


def azimuthal_tangent(position, normal, centre, basis) -> tuple[np.ndarray, np.ndarray]:
    """The direction of growing angle around the up axis at each point, in the tangent plane:
    ((k, 3) unit, (k,) bool where it is defined — not on the axis, not where the surface faces
    along it)."""
    t = np.empty((len(position), 3))
    ok = azimuthal_components(position.T, normal.T, centre, basis, t.T)
    return t, ok


def azimuthal_components(position, normal, centre, basis, out, scratch=None) -> np.ndarray:
    """`azimuthal_tangent` of points and normals given as components (three (k,) arrays each,
    e.g. the rows of a (3, k) array or of the transpose of a (k, 3) one), written into `out`
    (three (k,) float64 arrays); returns where it is defined, (k,) bool. `scratch`: three (k,)
    float64 arrays (allocated where None).

    The operations are those of the vector formulas: radial = position − centre, t = up ×
    radial (⟂ up already: the up part of radial drops out), t − (t·n) n, t / |t|, each dot
    product summed as einsum sums a row of three, (p0 + p2) + p1 from zero."""
    up = basis[2]
    if scratch is None:
        scratch = np.empty((3, len(out[0])))
    rx, ry, rz = scratch
    for dim, radial in enumerate((rx, ry, rz)):
        np.subtract(position[dim], centre[dim], out=radial)
    t0, t1, t2 = out
    # up × radial: (u1 rz − u2 ry, u2 rx − u0 rz, u0 ry − u1 rx)
    for t, (ua, ra), (ub, rb) in (
        (t0, (up[1], rz), (up[2], ry)),
        (t1, (up[2], rx), (up[0], rz)),
        (t2, (up[0], ry), (up[1], rx)),
    ):
        np.multiply(ra, ua, out=t)
        t -= ub * rb
    n0, n1, n2 = normal
    dot = _dot3(t0, t1, t2, n0, n1, n2, rx, ry)
    for t, n in ((t0, n0), (t1, n1), (t2, n2)):
        np.multiply(dot, n, out=rz)
        t -= rz
    length = _dot3(t0, t1, t2, t0, t1, t2, dot, rz)
    np.sqrt(length, out=length)
    ok = length > 1e-12
    np.copyto(length, 1.0, where=~ok)
    for t in (t0, t1, t2):
        t /= length
    return ok


def _dot3(x0, x1, x2, y0, y1, y2, out, scratch) -> np.ndarray:
    """Row-wise dot products of three components, summed as np.einsum("kd,kd->k") sums a row of
    three: ((x0 y0 + x2 y2) + x1 y1) + 0 (0 + a sum turns −0 into 0), into `out`."""
    np.multiply(x0, y0, out=out)
    np.multiply(x2, y2, out=scratch)
    out += scratch
    np.multiply(x1, y1, out=scratch)
    out += scratch
    out += 0.0
    return out
