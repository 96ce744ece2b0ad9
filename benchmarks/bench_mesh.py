"""Mesh canvas benchmark (issue 12): atlases of scan-like meshes, placement modes, re-opening
from the cache and assemble() at n = 512 in every mode.

Inputs, built from the test meshes (tests/data/meshes) by `tests/canvas/scans.py`:
- *scan*: the faceted hand subdivided twice (102,400 faces) with 70 holes punched and its
  vertices jittered (~98k faces, ~64 boundary loops): the issue's range scan;
- *sheet*: an open bumpy height field with 12 holes (~99k faces): a single range image;
- *scan 500k*: the hand subdivided three times with 70 holes (~390k faces; the 500k target's
  size class).
Preparation is everything `MeshCanvas.open` does on a cold cache (reading, merging, topology,
layout with its overlap check, curvature, locator, placement tables), in a temporary cache.

Targets (issue 12): the scan ≤ 500 charts, ≥ 50 % of the square used, overlap ≤ 0.5 %,
prepared ≤ 20 s (≤ 60 s at 500k faces); cached re-open ≤ 0.3 s; `surface`: ≥ 95 % of the grid
points land on every test mesh for random genomes; `cylindrical` / `spherical` with the 8
primitives: Spearman ≥ 0.9 between kind and height / elevation (type = y) and angle (type = x);
assemble() at n = 512 ≤ 200 ms in every mode (its table also times the parts: the lookup of
every grid point, placing them with the lookup, and the coverage; and assemble() by the compiled
loops in one thread, `jit.threads_forced(1)`, and by the NumPy paths, `jit.forced(False)`,
call after call with the compiled loops split over the threads, wall and CPU time; then the
first call in a fresh process, numba's import and the cached kernels' load included). The
former per-face fallback and plain xatlas are timed beside the new charts on the same scan for
comparison.
"""

from __future__ import annotations

import gc
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from harness import Check, median, seconds, table, timed

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
MESHES = ROOT / "tests" / "data" / "meshes"
TARGET_CHARTS, TARGET_USED, TARGET_OVERLAP = 500, 0.50, 0.005
TARGET_SCAN_S, TARGET_BIG_S, TARGET_REOPEN_S, TARGET_ASSEMBLE_MS = 20.0, 60.0, 0.3, 200.0
TARGET_LANDED, TARGET_RHO = 0.95, 0.9
#: One object on every grid centre, full size: all 262,144 candidates reach the surface lookup.
EVERY_CELL = {"type": "x", "rotation": "y", "size": "1", "x": "x", "y": "y"}
MODES = ("uv", "surface", "cylindrical", "spherical")
TEST_MESHES = (
    "spot_triangulated.obj",
    "hand_closed.obj",
    "hand_faceted.obj",
    "demosthenes-low-res.obj",
    "plane_holes.obj",
)
REPEATS = 5


def _prepare_rows(checks, tmp):
    from tests.canvas.scans import open_sheet, punched_scan

    from assemblage import MeshCanvas
    from assemblage.canvas import mesh as mesh_module
    from assemblage.canvas.planar import overlap_area, overlapping_pairs

    inputs = [
        ("scan", punched_scan(tmp), TARGET_SCAN_S),
        ("sheet", open_sheet(tmp), TARGET_SCAN_S),
        ("scan 500k", punched_scan(tmp, subdivisions=3), TARGET_BIG_S),
    ]
    rows, prepared = [], {}
    for label, path, target in inputs:
        mesh_module._memory.clear()
        canvas, cold = timed(lambda path=path: MeshCanvas.open(path, placement="surface"))
        prepared[label] = canvas
        reopen = []
        for _ in range(3):
            mesh_module._memory.clear()  # as a new process would
            reopen.append(seconds(lambda path=path: MeshCanvas.open(path, placement="surface")))
        warm = median(reopen)
        r = canvas.report
        pairs = overlapping_pairs(canvas.layout)
        overlap = overlap_area(canvas.layout, pairs) / max(canvas.used_fraction, 1e-12)
        rows.append(
            (
                f"{label} {len(canvas.faces):,} faces, {r['boundary_loops']} holes",
                r["method"],
                f"{r['charts']}",
                f"{r['used_fraction']:.1%}",
                f"{overlap:.2%}",
                f"{cold:.1f}",
                f"{warm * 1e3:.0f}",
            )
        )
        checks += [
            Check(f"{label}: {r['charts']} charts ≤ {TARGET_CHARTS}", r["charts"] <= TARGET_CHARTS),
            Check(
                f"{label}: layout uses {r['used_fraction']:.1%} ≥ {TARGET_USED:.0%} of the square",
                r["used_fraction"] >= TARGET_USED,
            ),
            Check(
                f"{label}: overlapping area {overlap:.2%} ≤ {TARGET_OVERLAP:.1%}",
                overlap <= TARGET_OVERLAP,
            ),
            Check(f"{label}: prepared in {cold:.1f} s ≤ {target:.0f} s", cold <= target),
            Check(
                f"{label}: re-open from the cache {warm * 1e3:.0f} ms ≤ "
                f"{TARGET_REOPEN_S * 1e3:.0f} ms",
                warm <= TARGET_REOPEN_S,
            ),
        ]
    print(
        table(("mesh", "uv", "charts", "used", "overlap", "prepare s", "re-open ms"), rows, left=1)
    )
    return prepared


def _compare_fallbacks(scan) -> None:
    """The former per-face fallback and xatlas beside the new charts, on the same scan."""
    from assemblage.canvas import uvlayout
    from assemblage.canvas.charts import chart_atlas
    from assemblage.canvas.planar import count_charts, normalise, signed_areas

    v, f = scan.vertices, scan.faces
    rows = []
    (tri, charts), s = timed(lambda: chart_atlas(v, f))
    used = float(np.abs(signed_areas(normalise(tri))).sum())
    rows.append(("project's charts (now)", f"{len(np.unique(charts))}", f"{used:.1%}", f"{s:.1f}"))
    old, s = timed(lambda: uvlayout._axis_chart_layout(v, f))
    old = normalise(old)
    used = float(np.abs(signed_areas(old)).sum())
    rows.append(("six-axis fallback (before)", f"{count_charts(old)}", f"{used:.1%}", f"{s:.1f}"))
    try:
        xa, s = timed(lambda: uvlayout.xatlas_layout(v, f, timeout=120))
        xa = normalise(xa)
        used = float(np.abs(signed_areas(xa)).sum())
        rows.append(("xatlas, tuned", f"{count_charts(xa)}", f"{used:.1%}", f"{s:.1f}"))
    except Exception as e:  # a timeout or crash is a result too
        rows.append(("xatlas, tuned", "—", "—", str(e).split(": ", 1)[-1]))
    print(table(("atlas of the scan", "charts", "used", "seconds"), rows, left=1))


def _placement_rows(checks, scan) -> None:
    from scipy.stats import spearmanr

    from assemblage import Genome, MeshCanvas, ObjectLibrary, assemble
    from assemblage.canvas.placement import frame
    from assemblage.library import primitive
    from assemblage.sampling import Bilinear

    eight = ObjectLibrary(
        tuple(
            primitive(p)
            for p in "cube sphere pyramid cylinder cone torus tetrahedron octahedron".split()
        )
    )
    rows = []
    worst_landed, worst_rho = 1.0, 1.0
    for name in (*TEST_MESHES, "scan"):
        path = scan.path if name == "scan" else MESHES / name
        up = "z" if name == "plane_holes.obj" else "y"
        c = MeshCanvas.open(path, placement="surface")
        landed = []
        for seed in range(9):
            g = Genome.random(rng=seed)
            maps = g.evaluate(c, 64)
            a = assemble(g, c, ObjectLibrary.default(), 64, maps=maps, coverage=False)
            size = Bilinear((64, 64), maps["x"].ravel(), maps["y"].ravel())(maps["size"])
            if (size > 0).sum():
                landed.append(len(a) / (size > 0).sum())
        rhos = []
        for mode in ("cylindrical", "spherical"):
            c = MeshCanvas.open(path, placement=mode, up=up)
            basis = frame(up)
            lo, hi = c.bounds()
            for chromosome in ("y", "x"):
                g = Genome.from_texts(
                    {"type": chromosome, "rotation": "0", "size": "1", "x": "x", "y": "y"}
                )
                a = assemble(g, c, eight, 128, coverage=False)
                d = a.position.astype(np.float64) - (lo + hi) / 2
                x, y, z = d @ basis[0], d @ basis[1], d @ basis[2]
                if chromosome == "x":
                    along = np.arctan2(y, x) % (2 * np.pi)
                else:
                    along = z if mode == "cylindrical" else np.arctan2(z, np.hypot(x, y))
                rhos.append(float(spearmanr(a.kind, along)[0]))
        worst_landed = min(worst_landed, min(landed))
        worst_rho = min(worst_rho, min(rhos))
        rows.append((name, f"{min(landed):.1%}", *(f"{r:.3f}" for r in rhos)))
    print(
        table(
            (
                "mesh",
                "surface: least landed (9 genomes)",
                "cyl ρ height",
                "cyl ρ angle",
                "sph ρ elevation",
                "sph ρ angle",
            ),
            rows,
            left=1,
        )
    )
    checks += [
        Check(
            f"surface: ≥ {TARGET_LANDED:.0%} of the sized grid points land on every mesh "
            f"(least {worst_landed:.1%})",
            worst_landed >= TARGET_LANDED,
        ),
        Check(
            f"cylindrical/spherical: Spearman ≥ {TARGET_RHO} on every mesh (least {worst_rho:.3f})",
            worst_rho >= TARGET_RHO,
        ),
    ]


def _assemble_rows(checks, scan) -> None:
    from assemblage import Genome, MeshCanvas, ObjectLibrary, assemble, jit

    genome = Genome.from_texts(EVERY_CELL)
    library = ObjectLibrary.default()
    rows = []
    for mode in MODES:
        c = MeshCanvas.open(scan.path, placement=mode)
        maps = genome.evaluate(c, 512)
        a = assemble(genome, c, library, 512, maps=maps, coverage=False)
        # the compiled loops (split over the threads, and in one), and the NumPy paths, call
        # after call (the same load on each)
        with jit.forced(False):
            assemble(genome, c, library, 512, maps=maps)
        times = {"split": [], "one": [], "numpy": []}
        cpu = {"split": [], "one": []}
        for _ in range(REPEATS):
            for way in times:
                on = way != "numpy" and jit.available()
                count = 1 if way == "one" else jit.threads()
                with jit.forced(on), jit.threads_forced(count):
                    wall, used = _wall_cpu(
                        lambda c=c, maps=maps: assemble(genome, c, library, 512, maps=maps)
                    )
                times[way].append(wall)
                if way in cpu:
                    cpu[way].append(used)
        ms, numpy_ms = median(times["split"]) * 1e3, median(times["numpy"]) * 1e3
        one_ms = median(times["one"]) * 1e3
        cpu_ms = median(cpu["split"]) * 1e3, median(cpu["one"]) * 1e3
        # where the time goes: the lookup of every grid point, placing them (lookup included),
        # and the coverage of the placed objects
        u, v = maps["x"].reshape(-1), maps["y"].reshape(-1)
        parts = [
            median([seconds(lambda f=f: f()) * 1e3 for _ in range(REPEATS)])
            for f in (
                lambda c=c, u=u, v=v: c.lookup(u, v),
                lambda c=c, u=u, v=v: c.place(u, v, valid_only=True),
                lambda c=c, a=a: c.coverage(a),
            )
        ]
        rows.append(
            (
                mode,
                f"{len(a):,}",
                f"{ms:.0f} ({cpu_ms[0]:.0f})",
                f"{one_ms:.0f} ({cpu_ms[1]:.0f})",
                f"{ms / one_ms:.2f}×",
                f"{numpy_ms:.0f}",
                *(f"{p:.0f}" for p in parts),
            )
        )
        checks.append(
            Check(
                f"assemble() at n = 512, {mode}: median {ms:.0f} ms ≤ {TARGET_ASSEMBLE_MS:.0f} ms",
                ms <= TARGET_ASSEMBLE_MS,
            )
        )
    print(
        table(
            (
                "placement on the scan",
                "objects of 262,144",
                f"assemble ms (CPU), {jit.threads()} threads",
                "1 thread ms (CPU)",
                "threads / 1",
                "NumPy paths ms",
                "lookup ms",
                "place ms",
                "coverage ms",
            ),
            rows,
            left=1,
        )
    )
    first = _first_call(scan.path)
    print(
        "first assemble() at n = 512 in a fresh process (numba's import and the cached kernels' "
        f"load included): {first * 1e3:.0f} ms"
    )


def _wall_cpu(fn) -> tuple[float, float]:
    """Wall-clock and CPU seconds (every thread of the process) of one call of `fn`, after a
    garbage collection."""
    gc.collect()
    wall, cpu = time.perf_counter(), time.process_time()
    fn()
    return time.perf_counter() - wall, time.process_time() - cpu


def _first_call(path) -> float:
    """Seconds of the first assemble() at n = 512 on a prepared mesh in a new process (surface
    placement, maps evaluated before; the kernels compiled and cached by the calls before)."""
    import subprocess

    code = (
        "import sys, time\n"
        "from assemblage import Genome, MeshCanvas, ObjectLibrary, assemble\n"
        f"g = Genome.from_texts({EVERY_CELL!r})\n"
        "c = MeshCanvas.open(sys.argv[1], placement='surface')\n"
        "maps = g.evaluate(c, 512)\n"
        "t = time.perf_counter()\n"
        "assemble(g, c, ObjectLibrary.default(), 512, maps=maps)\n"
        "print(time.perf_counter() - t)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True
    )
    return float(out.stdout.strip().splitlines()[-1])


def main() -> list[Check]:
    from assemblage.canvas import mesh as mesh_module

    checks: list[Check] = []
    with tempfile.TemporaryDirectory(prefix="bench-mesh-") as tmp:
        tmp = Path(tmp)
        previous = os.environ.get("ASSEMBLAGE_CACHE")
        os.environ["ASSEMBLAGE_CACHE"] = str(tmp / "cache")
        try:
            print("Mesh preparation on a cold cache and re-open from the cache (surface placement)")
            prepared = _prepare_rows(checks, tmp)
            _compare_fallbacks(prepared["scan"])
            _placement_rows(checks, prepared["scan"])
            _assemble_rows(checks, prepared["scan"])
        finally:
            mesh_module._memory.clear()
            if previous is None:
                os.environ.pop("ASSEMBLAGE_CACHE", None)
            else:
                os.environ["ASSEMBLAGE_CACHE"] = previous
    for c in checks:
        print(c.line())
    return checks


if __name__ == "__main__":
    main()
