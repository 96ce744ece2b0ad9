"""Parametrisation of a mesh into the unit square: own UVs, LSCM, xatlas, and the project's charts.

Every layout is per face corner, `(f, 3, 2)` float64, in the merged mesh's face order, mapped into
the unit square by one uniform scale with its bounding-box minimum at (0, 0), and checked for
overlapping triangles (`overlapping_pairs`). A layout whose overlaps cover at most
`OVERLAP_AREA_LIMIT` of its area (real scans through xatlas have a few) is kept, one triangle of
each overlapping pair dropped from it (those faces are then reached by no (u, v)); more is refused.
`parametrise` tries, for `uv="auto"`: the file's own UVs; free-boundary LSCM (libigl) on a disk;
xatlas in a child process with a timeout for meshes up to `ATLAS_MAX_FACES`; and last the
charts of `canvas.charts` (region growing, LSCM per chart, packing), which always succeed.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from assemblage import geometry, process
from assemblage.canvas.charts import flat_triangles, pack_charts
from assemblage.canvas.planar import (
    OVERLAP_EPS,
    count_charts,
    normalise,
    overlap_area,
    overlapping_pairs,
    signed_areas,
)
from assemblage.errors import InputError, LayoutError

METHODS = ("auto", "mesh", "lscm", "atlas")
#: Seconds xatlas may run before the project's charts are used (env ASSEMBLAGE_ATLAS_TIMEOUT).
ATLAS_TIMEOUT = 60.0
#: Meshes with more triangles than this skip xatlas for the project's charts (measured here:
#: xatlas 118 s and 1,767 charts on a 98k-face scan, the charts 3 s and 166).
ATLAS_MAX_FACES = 30_000
#: xatlas packing resolution (texels on a side): lower packs faster.
ATLAS_RESOLUTION = 512
#: Overlapping area a layout may have, as a fraction of its used area: real files have a few
#: flipped slivers (spot's own UVs: 5 pairs, 3e-8 of the square) that matter to no placement.
OVERLAP_AREA_TOLERANCE = 1e-4
#: Overlapping area beyond which a layout is refused; up to it, one triangle of each overlapping
#: pair is dropped from the layout (the issue's "clear limit": 0.5 %).
OVERLAP_AREA_LIMIT = 5e-3
#: Overlapping pairs beyond which a layout is refused without measuring the overlapped area.
OVERLAP_PAIRS_LIMIT = 20_000
WORKER = Path(__file__).with_name("_xatlas_worker.py")


@dataclass
class Layout:
    """A checked layout: corner UVs (f, 3, 2) in the unit square, the method that made it, the
    used fraction of the unit square, the chart count, and what was tried before it."""

    uv: np.ndarray
    method: str
    used_fraction: float
    charts: int
    notes: list[str] = field(default_factory=list)


def parametrise(
    vertices,
    faces,
    *,
    tex_uv=None,
    topology=None,
    uv: str = "auto",
    atlas_timeout: float | None = None,
    label: str = "mesh",
    progress=None,
    cancelled=None,
) -> Layout:
    """The layout of a merged mesh by the method `uv` (see module docstring).

    progress : called with (fraction, what) while charts are made; cancelled : a callable polled
    while xatlas runs and between charts (True: `PreparationCancelled`).

    Raises
    ------
    InputError
        When an explicitly requested method cannot be used on this mesh.
    """
    if uv not in METHODS:
        raise InputError(f"uv must be one of {', '.join(METHODS)}, not {uv!r}")
    timeout = (
        atlas_timeout
        if atlas_timeout is not None
        else float(os.environ.get("ASSEMBLAGE_ATLAS_TIMEOUT", ATLAS_TIMEOUT))
    )
    notes: list[str] = []

    def checked(tri: np.ndarray, method: str, charts: int | None = None) -> Layout:
        tri = normalise(tri)
        used = float(np.abs(signed_areas(tri)).sum())
        bad = overlapping_pairs(tri) if charts is None else np.zeros((0, 2), np.int64)
        if len(bad):
            what = f"the {method} layout has {len(bad):,} overlapping triangle pair(s)"
            if len(bad) > OVERLAP_PAIRS_LIMIT:
                raise LayoutError(f"{label}: {what}")
            overlap = overlap_area(tri, bad)
            if overlap > OVERLAP_AREA_LIMIT * used:
                raise LayoutError(
                    f"{label}: {what}, {overlap / used:.2%} of its area "
                    f"(more than {OVERLAP_AREA_LIMIT:.1%})"
                )
            if overlap <= OVERLAP_AREA_TOLERANCE * used:
                notes.append(f"{what} ({overlap / used:.1e} of its area; accepted)")
            else:
                tri, dropped = drop_overlaps(tri, bad)
                used = float(np.abs(signed_areas(tri)).sum())
                notes.append(
                    f"{what} ({overlap / used:.2%} of its area): dropped {dropped:,} "
                    "triangle(s) from the layout"
                )
        return Layout(tri, method, used, count_charts(tri) if charts is None else charts, notes)

    if uv in ("auto", "mesh"):
        if tex_uv is None:
            if uv == "mesh":
                raise InputError(
                    f"{label}: the mesh has no texture coordinates of its own (use uv='auto')"
                )
            notes.append("no texture coordinates in the file")
        else:
            try:
                return checked(tex_uv, "mesh")
            except LayoutError as e:
                if uv == "mesh":
                    raise InputError(
                        f"{e} (the file's own UVs; use uv='lscm' or 'atlas')"
                    ) from None
                notes.append(str(e).split(": ", 1)[1])
    if uv in ("auto", "lscm"):
        if topology is not None and not topology.is_disk:
            if uv == "lscm":
                raise InputError(
                    f"{label}: LSCM needs a disk (one boundary loop, one component); "
                    f"this mesh is {topology.describe()}"
                )
            notes.append(f"not a disk ({topology.describe()}): no LSCM")
        else:
            try:
                return checked(lscm(vertices, faces), "lscm")
            except LayoutError as e:
                if uv == "lscm":
                    raise InputError(f"{e} (use uv='atlas')") from None
                notes.append(str(e).split(": ", 1)[1])
    if len(faces) > ATLAS_MAX_FACES:
        notes.append(
            f"{len(faces):,} triangles: more than xatlas handles in time ({ATLAS_MAX_FACES:,})"
        )
    else:
        if progress is not None:
            progress(0.0, "xatlas")
        try:
            return checked(
                xatlas_layout(vertices, faces, timeout=timeout, cancelled=cancelled), "atlas"
            )
        except LayoutError as e:
            notes.append(str(e).split(": ", 1)[-1])
    from assemblage.canvas.charts import chart_atlas

    tri, charts = chart_atlas(vertices, faces, progress=progress, cancelled=cancelled)
    return checked(tri, "charts", charts=len(np.unique(charts)))


# -- methods ---------------------------------------------------------------------------------
def lscm(vertices, faces) -> np.ndarray:
    """Free-boundary least-squares conformal map of a disk (libigl), two far boundary vertices
    pinned: (f, 3, 2) corner UVs, oriented like the faces."""
    import igl

    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    loop = np.asarray(igl.boundary_loop(f), dtype=np.int64)
    if len(loop) < 3:
        raise LayoutError("mesh: LSCM found no boundary loop")
    far = loop[np.argmax(np.linalg.norm(v[loop] - v[loop[0]], axis=1))]
    b = np.array([loop[0], far], dtype=np.int64)
    bc = np.array([[0.0, 0.0], [1.0, 0.0]])
    result = igl.lscm(v, f, b, bc)
    uv = np.asarray(result[0] if isinstance(result, tuple) else result, dtype=np.float64)
    if uv.shape != (len(v), 2) or not np.isfinite(uv).all():
        raise LayoutError("mesh: LSCM gave no finite solution")
    tri = uv[f]
    if signed_areas(tri).sum() < 0:  # a mirror image is as good; keep the faces' orientation
        tri[..., 0] *= -1
    return tri


def xatlas_layout(
    vertices, faces, *, timeout: float, resolution: int = ATLAS_RESOLUTION, cancelled=None
) -> np.ndarray:
    """xatlas charts and packing, run in a child process: (f, 3, 2) corner UVs.

    Raises LayoutError when the child crashes, runs past `timeout` seconds or gives a layout that
    does not match the faces; PreparationCancelled (the child killed) when `cancelled()` turns
    True or on Ctrl-C.
    """
    f = np.asarray(faces, dtype=np.int64)
    with tempfile.TemporaryDirectory(prefix="assemblage-xatlas-") as tmp:
        source, target = Path(tmp) / "in.npz", Path(tmp) / "out.npz"
        np.savez(source, vertices=np.asarray(vertices, dtype=np.float32), faces=f.astype(np.uint32))
        returncode = _run_child(
            [sys.executable, str(WORKER), str(source), str(target), str(int(resolution))],
            timeout,
            cancelled,
        )
        if returncode != 0 or not target.exists():
            why = f"signal {-returncode}" if returncode < 0 else f"exit status {returncode}"
            raise LayoutError(f"mesh: xatlas failed ({why})")
        with np.load(target) as out:
            vmapping, indices, uvs = (
                out["vmapping"].astype(np.int64),
                out["indices"].astype(np.int64),
                out["uvs"],
            )
    if indices.shape != f.shape or not np.array_equal(vmapping[indices], f):
        raise LayoutError("mesh: xatlas changed the faces")
    return np.asarray(uvs, dtype=np.float64)[indices]


def _run_child(command: list[str], timeout: float, cancelled) -> int:
    """Run a child process to its end, killed past `timeout` seconds (LayoutError), when
    `cancelled()` turns True or on Ctrl-C (PreparationCancelled): its exit status."""
    import time

    from assemblage.errors import PreparationCancelled

    # its own session, killed with its group, and by the kernel should this process die
    child = process.start(
        command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    deadline = time.monotonic() + timeout
    try:
        while True:
            try:
                return child.wait(timeout=0.1)
            except subprocess.TimeoutExpired:
                pass
            if cancelled is not None and cancelled():
                raise PreparationCancelled("mesh preparation cancelled")
            if time.monotonic() > deadline:
                raise LayoutError(f"mesh: xatlas ran past its timeout of {timeout:g} s")
    finally:
        if child.poll() is None:
            process.kill_group(child)


def drop_overlaps(tri: np.ndarray, pairs: np.ndarray) -> tuple[np.ndarray, int]:
    """The layout without one triangle of each overlapping pair (the one in more pairs, else the
    smaller), each collapsed onto its centroid so that no point finds it: ((f, 3, 2), count)."""
    tri = tri.copy()
    area = np.abs(signed_areas(tri))
    degree = np.bincount(pairs.ravel(), minlength=len(tri))
    dropped = np.zeros(len(tri), dtype=bool)
    # the pairs in order of the triangles' degree: drop the busier (or smaller) side once
    for i, j in pairs.tolist():
        if dropped[i] or dropped[j]:
            continue
        pick = i if (degree[i], -area[i]) >= (degree[j], -area[j]) else j
        dropped[pick] = True
    tri[dropped] = tri[dropped].mean(1, keepdims=True)
    return tri, int(dropped.sum())


def chart_layout(vertices, faces) -> np.ndarray:
    """The project's own atlas (`canvas.charts.chart_atlas`): charts grown on normals, flattened
    by LSCM, packed; always valid. (f, 3, 2) corner UVs in world units."""
    from assemblage.canvas.charts import chart_atlas

    return chart_atlas(vertices, faces)[0]


def _axis_chart_layout(vertices, faces) -> np.ndarray:
    """The former fallback (kept for comparison in the benchmark): charts of faces facing one of
    the six axis directions, projected along it, packed; a chart that overlaps itself is split
    into single triangles. (f, 3, 2) corner UVs in world units."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    p = v[f]
    normal = geometry.normals(p)
    axes = np.concatenate([np.eye(3), -np.eye(3)])
    own = normal @ axes.T
    smooth = _smoothed_face_normals(v, f, normal) @ axes.T
    smooth[own < 0.2] = -np.inf  # projection must keep every triangle's orientation
    label = np.argmax(smooth, axis=1)
    charts = geometry.face_components(f, label)
    tri = np.zeros((len(f), 3, 2))
    for k in range(6):
        a = axes[k]
        e1 = np.eye(3)[(k + 1) % 3]
        e2 = np.cross(a, e1)
        sel = label == k
        tri[sel, :, 0] = p[sel] @ e1
        tri[sel, :, 1] = p[sel] @ e2
    packed = pack_charts(tri, charts)
    bad = overlapping_pairs(normalise(packed))
    if len(bad):
        split = np.isin(charts, np.unique(charts[bad.ravel()]))
        tri[split] = flat_triangles(p[split])
        charts = charts.copy()
        charts[split] = charts.max() + 1 + np.arange(int(split.sum()))
        packed = pack_charts(tri, charts)
    return packed


# -- helpers of the fallback atlas -----------------------------------------------------------
def _smoothed_face_normals(v, f, normal, rounds: int = 2) -> np.ndarray:
    """Face normals averaged over their vertex neighbourhoods `rounds` times: (f, 3)."""
    from scipy.sparse import coo_matrix

    nf = len(f)
    incidence = coo_matrix(
        (np.ones(3 * nf), (np.repeat(np.arange(nf), 3), f.ravel())), shape=(nf, len(v))
    ).tocsr()
    out = normal
    for _ in range(rounds):
        at_vertex = incidence.T @ out
        out = incidence @ at_vertex
        length = np.linalg.norm(out, axis=1, keepdims=True)
        out = np.where(length > 0, out / np.where(length > 0, length, 1.0), normal)
    return out


__all__ = [
    "METHODS",
    "OVERLAP_EPS",
    "Layout",
    "chart_layout",
    "count_charts",
    "drop_overlaps",
    "lscm",
    "normalise",
    "overlap_area",
    "overlapping_pairs",
    "pack_charts",
    "parametrise",
    "signed_areas",
    "xatlas_layout",
]
