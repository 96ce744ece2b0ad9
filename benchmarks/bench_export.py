"""Export benchmark: glTF (instanced) and USD (PointInstancer) of 120k objects; merged meshes.

The assemblage is a real one: the bundled astronaut at n = 347 (120,409 grid points, every one
kept) with the paper's library (cube, sphere, pyramid), types from the image. Instanced exports
write each object once plus per-instance arrays; merged meshes bake every instance's triangles,
so they are measured on the same 120k placements with a low-poly library (cube, pyramid) and
reported as triangles per second. The default library's merged mesh (~53M triangles) is over the
hard limit: the refusal itself is timed (it must come before any work).

Targets (issue 4): .glb and .usdc export of 120k instances < 0.5 s each (median). Ours: a binary
merged mesh (PLY, STL) of ~1M triangles in < 1 s; the refusal of a too-large one in < 50 ms.
"""

from __future__ import annotations

import tempfile
import warnings
from pathlib import Path

from harness import Check, median, seconds, table, timed

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.export import MeshTooLargeError, export
from assemblage.export.merged import triangle_count
from assemblage.library import ObjectLibrary

N = 347
REPEATS = 5
TARGET_S = 0.5
#: Binary merged meshes (PLY, STL) of ~1M triangles (ours, not the issue's).
MERGED_TARGET_S = 1.0
GENOME = {"type": "image", "rotation": "*(x, y)", "size": "max(0.3, image)", "x": "x", "y": "y"}


def main() -> list[Check]:
    canvas = ImageCanvas.open(bundled_image())
    genome = Genome.from_texts(GENOME)
    a, t_assemble = timed(lambda: assemble(genome, canvas, ObjectLibrary.default(), N))
    low = assemble(genome, canvas, ObjectLibrary.from_names(("cube", "pyramid")), N)
    print(
        f"Exports of {len(a):,} objects (astronaut, n = {N}; assemble() took {t_assemble:.2f} s), "
        f"median of {REPEATS} after one cold call"
    )
    rows, checks = [], []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for suffix in (".glb", ".usdc", ".usda", ".gltf"):
            path = tmp / f"a{suffix}"
            cold = seconds(lambda path=path: export(a, path))
            warm = median([seconds(lambda path=path: export(a, path)) for _ in range(REPEATS)])
            size = path.stat().st_size + (
                path.with_suffix(".bin").stat().st_size if suffix == ".gltf" else 0
            )
            rows.append(
                (
                    f"{suffix} instanced",
                    f"{len(a):,}",
                    f"{cold * 1e3:.0f}",
                    f"{warm * 1e3:.0f}",
                    f"{size / 1e6:.1f}",
                    "",
                )
            )
            if suffix in (".glb", ".usdc"):
                checks.append(
                    Check(
                        f"{suffix} export of {len(a):,} instances: median {warm * 1e3:.0f} ms"
                        f" < {TARGET_S * 1e3:.0f} ms",
                        warm < TARGET_S,
                    )
                )

        triangles = triangle_count(low)
        for suffix in (".ply", ".stl", ".obj"):
            path = tmp / f"m{suffix}"
            repeats = 1 if suffix == ".obj" else 3
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                times = [seconds(lambda path=path: export(low, path)) for _ in range(repeats)]
            t = median(times)
            rows.append(
                (
                    f"{suffix} merged (cube, pyramid)",
                    f"{len(low):,}",
                    "",
                    f"{t * 1e3:.0f}",
                    f"{path.stat().st_size / 1e6:.1f}",
                    f"{triangles / t / 1e6:.1f}",
                )
            )
            if suffix != ".obj":  # text OBJ is reported, not targeted
                checks.append(
                    Check(
                        f"{suffix} merged mesh of {triangles:,} triangles: {t * 1e3:.0f} ms "
                        f"< {MERGED_TARGET_S * 1e3:.0f} ms",
                        t < MERGED_TARGET_S,
                    )
                )

        def refuse():
            try:
                export(a, tmp / "big.ply")
            except MeshTooLargeError:
                return True
            return False

        refused, t_refuse = timed(refuse)
        checks.append(
            Check(
                f"merged export of {triangle_count(a):,} triangles refused without --force "
                f"in {t_refuse * 1e3:.1f} ms (< 50 ms)",
                refused and t_refuse < 0.05,
            )
        )
    print(table(("export", "objects", "cold ms", "median ms", "MB", "Mtri/s"), rows, left=1))
    print(
        f"  (merged meshes: {triangles:,} triangles; "
        f"the default library's would be {triangle_count(a):,})"
    )
    for c in checks:
        print(c.line())
    return checks


if __name__ == "__main__":
    main()
