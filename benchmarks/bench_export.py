"""Export benchmark: glTF (instanced) and USD (PointInstancer) of 120k objects; merged meshes.

The assemblage is a real one: the bundled astronaut at n = 347 (120,409 grid points, every one
kept) with the paper's library (cube, sphere, pyramid), types from the image. Instanced exports
write each object once plus per-instance arrays; merged meshes bake every instance's triangles,
so they are measured on the same 120k placements with a low-poly library (cube, pyramid) and
reported as triangles per second. The default library's merged mesh (~53M triangles) is over the
hard limit: the refusal itself is timed (it must come before any work).

Targets (issue 4): .glb and .usdc export of 120k instances < 0.5 s each (median). Ours: a binary
merged mesh (PLY, STL) of ~1M triangles in < 1 s; the refusal of a too-large one in < 50 ms.

Blender (issue 15; needs the extra `blender`, each Blender step in its own child process, timed
there without the ~1 s import of bpy): the .blend of 120k objects written <= 5 s (the whole
export, child process included); opened in Blender <= 3 s (open + evaluation of the
geometry-nodes instancing); the .usdc imported into Blender <= 3 s with colours (its materials
counted); the .glb palette grouping adds <= 0.3 s (median of palette=256 minus palette=None).
Palette error: mean CIE76 ΔE between exact and palette colours <= 3 at 256 colours on each
bundled image. Also printed: the .glb with its compiled passes (numba, `assemblage.jit`) and with
NumPy's alone, side by side; the cold column includes numba's first load in the process.
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np
from harness import Check, median, seconds, table, timed

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import IMAGES, bundled_image
from assemblage.export import MeshTooLargeError, export
from assemblage.export.blender import bpy_missing
from assemblage.export.merged import triangle_count
from assemblage.export.palette import delta_e, palette
from assemblage.library import ObjectLibrary
from assemblage.render.shading import srgb_to_linear

N = 347
REPEATS = 5
TARGET_S = 0.5
#: Binary merged meshes (PLY, STL) of ~1M triangles (ours, not the issue's).
MERGED_TARGET_S = 1.0
GENOME = {"type": "image", "rotation": "*(x, y)", "size": "max(0.3, image)", "x": "x", "y": "y"}
PALETTE_ADDED_S = 0.3
BLEND_WRITE_S = 5.0
BLEND_OPEN_S = 3.0
USD_IMPORT_S = 3.0
PALETTE_DELTA_E = 3.0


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
        compiled_vs_numpy(a, tmp)
        checks += palette_checks(a, tmp)
        checks += blender_checks(a, tmp)
    print(table(("export", "objects", "cold ms", "median ms", "MB", "Mtri/s"), rows, left=1))
    print(
        f"  (merged meshes: {triangles:,} triangles; "
        f"the default library's would be {triangle_count(a):,})"
    )
    for c in checks:
        print(c.line())
    return checks


def compiled_vs_numpy(a, tmp: Path) -> None:
    """The .glb export with its compiled passes (`assemblage.jit`, from 64k instances) and with
    NumPy's alone, side by side (the same bytes either way; the tests check that)."""
    from assemblage import jit

    if not jit.available():
        print("glTF compiled passes not measured: numba is not installed")
        return
    path = tmp / "j.glb"
    times = {True: [], False: []}
    for _ in range(REPEATS):
        for on in (True, False):
            with jit.forced(on):
                times[on].append(seconds(lambda: export(a, path)))
    print(
        f".glb of {len(a):,} instances: {median(times[True]) * 1e3:.0f} ms with the compiled "
        f"passes, {median(times[False]) * 1e3:.0f} ms with NumPy's alone (median of {REPEATS})"
    )


def palette_checks(a, tmp: Path) -> list[Check]:
    """What the glTF palette grouping costs, and the palette's colour error per bundled image."""
    path = tmp / "p.glb"
    export(a, path, palette=None)
    white = median([seconds(lambda: export(a, path, palette=None)) for _ in range(REPEATS)])
    grouped = median([seconds(lambda: export(a, path)) for _ in range(REPEATS)])
    print(
        f"glTF palette grouping (256 colours): {white * 1e3:.0f} ms without, "
        f"{grouped * 1e3:.0f} ms with"
    )
    checks = [
        Check(
            f".glb palette grouping adds {(grouped - white) * 1e3:.0f} ms to the export "
            f"(<= {PALETTE_ADDED_S * 1e3:.0f} ms)",
            grouped - white <= PALETTE_ADDED_S,
        )
    ]
    genome = Genome.from_texts(GENOME)
    for name in IMAGES:
        image = bundled_image(name)
        b = assemble(genome, ImageCanvas.open(image), ObjectLibrary.default(), N)
        exact = srgb_to_linear(b.colour)
        colours, index = palette(exact, 256)
        error = delta_e(exact, colours[index])
        checks.append(
            Check(
                f"palette of {len(b):,} colours of {image.name}: mean ΔE {error.mean():.2f} "
                f"(95th percentile {np.percentile(error, 95):.2f}) <= {PALETTE_DELTA_E:g}",
                error.mean() <= PALETTE_DELTA_E,
            )
        )
    return checks


def blender_checks(a, tmp: Path) -> list[Check]:
    """The .blend written, opened; the .usdc imported — each Blender step in a child process."""
    missing = bpy_missing()
    if missing is not None:
        print(f"Blender targets not measured: {missing}")
        return []
    blend = tmp / "a.blend"
    t_write = seconds(lambda: export(a, blend))
    opened = in_blender("open", blend)
    usdc = tmp / "a.usdc"
    export(a, usdc)
    imported = in_blender("import", usdc)
    print(
        f"Blender 4.5 ({len(a):,} objects): .blend written in {t_write:.2f} s "
        f"({blend.stat().st_size / 1e6:.1f} MB), opened in {opened['seconds']:.2f} s "
        f"({opened['instances']:,} instances); .usdc imported in {imported['seconds']:.2f} s "
        f"({imported['instances']:,} instances, {imported['materials']} materials)"
    )
    return [
        Check(
            f".blend of {len(a):,} objects written in {t_write:.2f} s (<= {BLEND_WRITE_S:g} s)",
            t_write <= BLEND_WRITE_S,
        ),
        Check(
            f".blend opened in Blender in {opened['seconds']:.2f} s with "
            f"{opened['instances']:,} instances (<= {BLEND_OPEN_S:g} s)",
            opened["seconds"] <= BLEND_OPEN_S and opened["instances"] == len(a),
        ),
        Check(
            f".usdc imported into Blender in {imported['seconds']:.2f} s with "
            f"{imported['materials']} palette materials (<= {USD_IMPORT_S:g} s)",
            imported["seconds"] <= USD_IMPORT_S
            and imported["instances"] == len(a)
            and imported["materials"] > 1,
        ),
    ]


def in_blender(mode: str, path: Path) -> dict:
    """Open (`open`) or import (`import`) `path` in a child Blender: seconds, instances."""
    run = subprocess.run(
        [sys.executable, __file__, "--blender", mode, str(path)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    if run.returncode != 0:
        raise RuntimeError(run.stderr[-2000:])
    return json.loads(run.stdout.strip().splitlines()[-1])


def _blender_child(mode: str, path: str) -> None:
    """The child of `in_blender`: times the open or import and the scene's evaluation."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    start = time.perf_counter()
    if mode == "open":
        bpy.ops.wm.open_mainfile(filepath=path)
    else:
        bpy.ops.wm.usd_import(filepath=path)
    depsgraph = bpy.context.evaluated_depsgraph_get()
    elapsed = time.perf_counter() - start
    instances = sum(1 for i in depsgraph.object_instances if i.is_instance)
    print(
        json.dumps(
            {"seconds": elapsed, "instances": instances, "materials": len(bpy.data.materials)}
        )
    )


if __name__ == "__main__":
    if sys.argv[1:2] == ["--blender"]:
        _blender_child(*sys.argv[2:4])
    else:
        main()
