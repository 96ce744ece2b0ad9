"""Mesh canvas benchmark: preparing a large closed mesh (atlas) and a large disk (LSCM), re-opening
a prepared mesh from the cache, and assemble() on a prepared mesh at n = 512.

Inputs are made from the test meshes (tests/data/meshes) by midpoint subdivision (every triangle
into four, twice): the faceted hand (6,400 → 102,400 faces, closed: the xatlas path) and the
Demosthenes bust (16,719 → 267,504 faces, one boundary loop: the LSCM path; more than the
200k of the target).
Preparation is everything `MeshCanvas.open` does on a cold cache: reading, merging, topology,
parametrisation, the overlap check of the layout, curvature and the point locator. The cache
lives in a temporary folder.

Targets (from the issue): 100k-face closed mesh < 20 s; 200k-face disk < 10 s; cached re-open
< 0.3 s; assemble() at n = 512 (262,144 candidate positions) < 200 ms.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from harness import Check, median, seconds, table, timed

MESHES = Path(__file__).resolve().parents[1] / "tests" / "data" / "meshes"
TARGET_ATLAS_S, TARGET_LSCM_S, TARGET_REOPEN_S, TARGET_ASSEMBLE_MS = 20.0, 10.0, 0.3, 200.0
#: One object on every grid centre, full size: all 262,144 candidates reach the surface lookup.
EVERY_CELL = {"type": "x", "rotation": "y", "size": "1", "x": "x", "y": "y"}
REPEATS = 5


def subdivided(name: str, folder: Path, times: int = 2) -> Path:
    """The test mesh `name`, merged by position and subdivided `times`, written as PLY."""
    import trimesh

    from assemblage.canvas.meshio import read_mesh

    m = read_mesh(MESHES / name)
    v, f = m.vertices, m.faces
    for _ in range(times):
        v, f = trimesh.remesh.subdivide(v, f)
    path = folder / f"{Path(name).stem}-{len(f)}.ply"
    trimesh.Trimesh(v, f, process=False).export(path)
    return path


def main() -> list[Check]:
    from assemblage import Genome, MeshCanvas, ObjectLibrary, assemble
    from assemblage.canvas import mesh as mesh_module

    checks: list[Check] = []
    with tempfile.TemporaryDirectory(prefix="bench-mesh-") as tmp:
        tmp = Path(tmp)
        previous = os.environ.get("ASSEMBLAGE_CACHE")
        os.environ["ASSEMBLAGE_CACHE"] = str(tmp / "cache")
        try:
            closed = subdivided("hand_faceted.obj", tmp)
            disk = subdivided("demosthenes-low-res.obj", tmp)
            print(
                f"Mesh preparation on a cold cache ({closed.name}, {disk.name}), re-open from the "
                f"cache, assemble() at n = 512 with the genome {EVERY_CELL}"
            )
            rows = []
            prepared = {}
            for path, target, label in (
                (closed, TARGET_ATLAS_S, "closed"),
                (disk, TARGET_LSCM_S, "disk"),
            ):
                mesh_module._memory.clear()
                canvas, cold = timed(lambda path=path: MeshCanvas.open(path))
                prepared[label] = canvas
                reopen = []
                for _ in range(3):
                    mesh_module._memory.clear()  # as a new process would
                    reopen.append(seconds(lambda path=path: MeshCanvas.open(path)))
                warm = median(reopen)
                r = canvas.report
                rows.append(
                    (
                        f"{label} {len(canvas.faces):,} faces",
                        r["method"],
                        f"{r['charts']}",
                        f"{r['used_fraction']:.0%}",
                        f"{cold:.2f}",
                        f"{warm * 1e3:.0f}",
                    )
                )
                checks.append(
                    Check(
                        f"prepare {label} mesh of {len(canvas.faces):,} faces ({r['method']}): "
                        f"{cold:.2f} s < {target:.0f} s",
                        cold < target,
                    )
                )
                checks.append(
                    Check(
                        f"re-open {label} mesh from the cache: {warm * 1e3:.0f} ms < "
                        f"{TARGET_REOPEN_S * 1e3:.0f} ms",
                        warm < TARGET_REOPEN_S,
                    )
                )
            print(table(("mesh", "uv", "charts", "used", "prepare s", "re-open ms"), rows, left=2))

            canvas = prepared["closed"]
            genome = Genome.from_texts(EVERY_CELL)
            library = ObjectLibrary.default()
            maps, evaluate_s = timed(lambda: genome.evaluate(canvas, 512))
            canvas.feature_maps(512)  # computed once per n (part of evaluate above)
            a = assemble(genome, canvas, library, 512, maps=maps)
            ms = [
                seconds(lambda: assemble(genome, canvas, library, 512, maps=maps)) * 1e3
                for _ in range(REPEATS)
            ]
            place_ms = median(
                [
                    seconds(lambda: canvas.place(maps["x"].ravel(), maps["y"].ravel())) * 1e3
                    for _ in range(REPEATS)
                ]
            )
            mid = median(ms)
            print(
                table(
                    ("step at n = 512", "median ms"),
                    [
                        ("assemble(genome, canvas, library, 512, maps=maps)", f"{mid:.1f}"),
                        ("  of which canvas.place() of 262,144 points", f"{place_ms:.1f}"),
                        (
                            "genome.evaluate(canvas, 512), first call (feature maps included)",
                            f"{evaluate_s * 1e3:.0f}",
                        ),
                    ],
                    left=1,
                )
            )
            print(
                f"  {len(a):,} objects placed of 262,144 candidates "
                f"({len(a) / 512**2:.0%}: the layout "
                f"uses {canvas.used_fraction:.0%} of the square)"
            )
            checks.append(
                Check(
                    f"assemble() on a prepared mesh at n = 512: median {mid:.0f} ms < "
                    f"{TARGET_ASSEMBLE_MS:.0f} ms",
                    mid < TARGET_ASSEMBLE_MS,
                )
            )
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
