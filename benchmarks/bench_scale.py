"""A million objects, from preview to print (issue 17): every step at n = 256, 512, 1024 (and 2048).

Prints, side by side in one run, for an image canvas at each grid size: the first `assemble` at a
new n (the canvas opened fresh), a warm one (and a warm one without the coverage measurement, as
renders, exports and the studio's previews call it), a 320×240 preview, the `.pov` write and the
`.glb` export, with the ratio of each row to the one before (the cost per object should stay flat:
1M/262k ≤ 4.5), and the minor page faults of a warm `assemble` (the fresh memory it wrote); the
first and warm `assemble` on a prepared mesh (Spot, surface placement: every grid point lands;
prepared once into a temporary cache, re-opened fresh for the first call) and its ratio to the
image's (target ≤ 2×), and the warm one with its passes in one thread (`jit.threads_forced(1)`);
and the peak memory of one process that assembles and previews at n = 1024 (target ≤ 1 GB).
Then POV-Ray renders single vs sliced: the total CPU of 4 slices on 2 workers (per-slice scenes,
`render.farm.cull`) against one single run of the same scene and settings, at 120k and 1M
objects, and whether the merged image is bit-identical.

    .venv/bin/python benchmarks/bench_scale.py                   # 65k, 262k, 1M; renders 1280×720
    .venv/bin/python benchmarks/bench_scale.py --big             # also 4M objects (~8 GB free)
    .venv/bin/python benchmarks/bench_scale.py --render-size 3840x2160 --render-n 1024  # 4K of 1M
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from harness import Check, median, seconds, table  # noqa: E402

#: The dense genome of the planar benchmark: every grid point places an object.
DENSE = {
    "type": "image",
    "rotation": "*(x, y)",
    "size": "+(0.3, *(0.7, image))",
    "x": "+(x, *(0.01, sin(*(30, y))))",
    "y": "+(y, *(0.01, cos(*(30, x))))",
}
TARGETS = {"first": 0.300, "warm": 0.150, "preview": 0.300, "glb": 0.500}
#: A prepared mesh of the test data: the mesh rows' canvas.
MESH = HERE.parent / "tests" / "data" / "meshes" / "spot_triangulated.obj"
TARGET_MESH_RATIO, TARGET_PEAK_BYTES = 2.0, 1 << 30
#: One process: open, assemble and preview at n = 1024; prints its peak resident memory in bytes.
PEAK_SCRIPT = """
import resource, sys
from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.render.preview import render_preview
a = assemble(Genome.from_texts(DENSE), ImageCanvas.open(bundled_image()), None, 1024)
try:
    render_preview(a, (320, 240))
except Exception as e:  # no OpenGL here: the assembly's peak alone
    print("preview unavailable:", e, file=sys.stderr)
print(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024)
"""

#: One fresh process: its first `assemble` at n = 1024 (after the GP's own first use at n = 64),
#: in seconds; with the kernels on, it pays numba's import and the first load of each kernel.
FRESH_SCRIPT = """
import time
from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
genome, canvas = Genome.from_texts(DENSE), ImageCanvas.open(bundled_image())
genome.evaluate(canvas, 64)
start = time.perf_counter()
assemble(genome, canvas, None, 1024)
print(time.perf_counter() - start)
"""


def children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def minor_faults(fn) -> int:
    """Minor page faults of one call: the fresh memory it wrote, 4 KB or 2 MB a fault."""
    before = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    fn()
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - before


def available_bytes() -> int:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                return int(line.split()[1]) * 1024
    except OSError:
        pass
    return 0


def cpu_seconds(fn) -> float:
    """CPU seconds of one call of `fn`, summed over this process' threads."""
    start = time.process_time()
    fn()
    return time.process_time() - start


def steps(n: int, folder: Path) -> dict:
    """Seconds of each step at grid size n (a fresh canvas: the first call pays its tables)."""
    from assemblage import Genome, ImageCanvas, jit
    from assemblage.assemble import assemble
    from assemblage.defaults import bundled_image
    from assemblage.export.gltf import write_gltf
    from assemblage.render.povray import write_scene
    from assemblage.render.preview import PreviewUnavailable, render_preview

    genome = Genome.from_texts(DENSE)
    canvas = ImageCanvas.open(bundled_image())
    genome.evaluate(canvas, 64)  # the GP's own first-use costs are not the grid size's
    first = seconds(lambda: assemble(genome, canvas, None, n))
    warm = median([seconds(lambda: assemble(genome, canvas, None, n)) for _ in range(3)])
    warm_cpu = median([cpu_seconds(lambda: assemble(genome, canvas, None, n)) for _ in range(3)])
    with jit.threads_forced(1):  # the same calls in one thread, side by side
        warm_one = median([seconds(lambda: assemble(genome, canvas, None, n)) for _ in range(3)])
    faults = minor_faults(lambda: assemble(genome, canvas, None, n))
    # what renders, exports and the studio's previews call (they measure coverage apart or not)
    bare = median(
        [seconds(lambda: assemble(genome, canvas, None, n, coverage=False)) for _ in range(3)]
    )
    a = assemble(genome, canvas, None, n)
    try:
        render_preview(a, (320, 240), fallback="raise")
        preview = median([seconds(lambda: render_preview(a, (320, 240))) for _ in range(3)])
    except PreviewUnavailable:
        preview = float("nan")
    pov = median(
        [seconds(lambda: write_scene(a, folder / "s.pov", size=(1280, 720))) for _ in range(3)]
    )
    glb = median([seconds(lambda: write_gltf(a, folder / "a.glb")) for _ in range(3)])
    (folder / "s.pov").unlink(missing_ok=True)
    mesh_first, mesh_warm, mesh_one = mesh_steps(n, genome)
    return {
        "objects": len(a),
        "first": first,
        "warm": warm,
        "warm cpu": warm_cpu,
        "warm one thread": warm_one,
        "faults": faults,
        "bare": bare,
        "preview": preview,
        "pov": pov,
        "glb": glb,
        "mesh first": mesh_first,
        "mesh warm": mesh_warm,
        "mesh warm one thread": mesh_one,
    }


def mesh_steps(n: int, genome) -> tuple[float, float, float]:
    """Seconds of the first and a warm `assemble` at n on a prepared mesh, re-opened from the
    cache (the first call at n pays its feature maps and fresh memory at n; the search
    structures derived once per mesh and process are built at the first row's first call),
    and of a warm one with its passes in one thread (`jit.threads_forced(1)`, call after call
    with the split ones)."""
    from assemblage import MeshCanvas, jit
    from assemblage.assemble import assemble

    canvas = MeshCanvas.open(MESH, placement="surface")  # from the cache `main` set up
    genome.evaluate(canvas, 64)
    first = seconds(lambda: assemble(genome, canvas, None, n))
    warm, one = [], []
    for _ in range(3):
        warm.append(seconds(lambda: assemble(genome, canvas, None, n)))
        with jit.threads_forced(1):
            one.append(seconds(lambda: assemble(genome, canvas, None, n)))
    return first, median(warm), median(one)


def peak_memory() -> int:
    """Peak resident bytes of a fresh process that assembles and previews 1M objects."""
    import subprocess

    code = f"DENSE = {DENSE!r}\n{PEAK_SCRIPT}"
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=600
    )
    return int(out.stdout.split()[-1])


def fresh_first(jit: str) -> float:
    """Seconds of the first 1M-object `assemble` in a fresh process, kernels `jit` (on / off)."""
    import subprocess

    env = {**os.environ, "ASSEMBLAGE_JIT": jit}
    code = f"DENSE = {DENSE!r}\n{FRESH_SCRIPT}"
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        timeout=600,
        env=env,
    )
    return float(out.stdout.split()[-1])


def sliced_vs_single(n: int, size: tuple[int, int], quality: str, folder: Path) -> dict:
    """POV-Ray CPU of one single run against 4 slices on 2 workers, and the images' identity."""
    import numpy as np
    from PIL import Image

    from assemblage import Genome, ImageCanvas
    from assemblage.assemble import assemble
    from assemblage.defaults import bundled_image
    from assemblage.render.farm import InProcessBackend
    from assemblage.render.final import render_final
    from assemblage.render.request import RenderRequest

    a = assemble(Genome.from_texts(DENSE), ImageCanvas.open(bundled_image()), None, n)
    out = {}
    for name, slices, workers in (("single", 1, 1), ("sliced", 4, 2)):
        request = RenderRequest(size=size, quality=quality, slices=slices)
        cpu, start = children_cpu(), time.perf_counter()
        render_final(a, folder / f"{name}.png", request, backend=InProcessBackend(workers))
        out[name] = (time.perf_counter() - start, children_cpu() - cpu)
    with Image.open(folder / "single.png") as x, Image.open(folder / "sliced.png") as y:
        out["identical"] = bool(np.array_equal(np.asarray(x), np.asarray(y)))
    out["objects"] = len(a)
    return out


def main(argv: list[str] | None = None) -> list[Check]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--big", action="store_true", help="also n = 2048 (4M objects)")
    parser.add_argument("--render-size", default="1280x720", help="sliced render size, WxH")
    parser.add_argument("--render-quality", default="final", choices=("draft", "final"))
    parser.add_argument(
        "--render-n", default="347,1024", help="grid sizes of the sliced renders (347: 120k)"
    )
    parser.add_argument("--no-render", action="store_true", help="skip the POV-Ray renders")
    args = parser.parse_args(argv if argv is not None else [])
    sizes = [256, 512, 1024]
    if args.big or os.environ.get("ASSEMBLAGE_BENCH_4M") == "1":
        if available_bytes() >= 8 << 30:
            sizes.append(2048)
        else:
            print(f"  n = 2048 left out: {available_bytes() / 2**30:.1f} GB available, needs 8")
    checks: list[Check] = []
    with tempfile.TemporaryDirectory(prefix="bench-scale-") as tmp:
        folder = Path(tmp)
        previous = os.environ.get("ASSEMBLAGE_CACHE")
        os.environ["ASSEMBLAGE_CACHE"] = str(folder / "cache")
        try:
            from assemblage import MeshCanvas

            MeshCanvas.open(MESH, placement="surface")  # prepared once, before any timing
            rows = [steps(n, folder) for n in sizes]
        finally:
            if previous is None:
                os.environ.pop("ASSEMBLAGE_CACHE", None)
            else:
                os.environ["ASSEMBLAGE_CACHE"] = previous
        keys = ("first", "warm", "bare", "preview", "pov", "glb")
        lines = []
        for i, (n, row) in enumerate(zip(sizes, rows, strict=True)):
            cells = [n, f"{row['objects']:,}"]
            for key in keys:
                ratio = "" if i == 0 else f" ({row[key] / rows[i - 1][key]:.2f}×)"
                cells.append(f"{row[key] * 1000:.0f} ms{ratio}")
            lines.append(cells + [f"{row['faults']:,}"])
        print("  image canvas, dense genome; (×) = this row / the row before (objects ×4)")
        print(
            table(
                [
                    "n",
                    "objects",
                    "first assemble",
                    "warm",
                    "warm, no coverage",
                    "preview 320×240",
                    ".pov",
                    ".glb",
                    "faults (warm)",
                ],
                lines,
            )
        )
        from assemblage import jit

        lines = [
            [
                n,
                f"{row['warm'] * 1000:.0f} ms",
                f"{row['warm cpu'] * 1000:.0f} ms",
                f"{row['warm one thread'] * 1000:.0f} ms",
                f"{row['warm one thread'] / row['warm']:.2f}×",
            ]
            for n, row in zip(sizes, rows, strict=True)
        ]
        print(f"\n  warm assemble split over {jit.threads()} thread(s) (ASSEMBLAGE_THREADS) vs one")
        print(table(["n", "warm (wall)", "its CPU, all threads", "one thread", "speed-up"], lines))
        lines = []
        for n, row in zip(sizes, rows, strict=True):
            ratio = row["mesh warm"] / row["warm"]
            lines.append(
                [n, f"{row['mesh first'] * 1000:.0f} ms", f"{row['mesh warm'] * 1000:.0f} ms"]
                + [f"{ratio:.2f}×", f"{row['mesh warm one thread'] * 1000:.0f} ms"]
            )
        print(f"\n  prepared mesh ({MESH.name}, surface placement), the same genome")
        print(table(["n", "first assemble", "warm", "warm / image's", "one thread"], lines))
        at = {n: row for n, row in zip(sizes, rows, strict=True)}
        if 1024 in at:
            big = at[1024]
            for key in ("first", "warm"):
                ratio = big[f"mesh {key}"] / big[key]
                checks.append(
                    Check(
                        f"1M objects on a prepared mesh: {key} assemble "
                        f"{big[f'mesh {key}'] * 1000:.0f} ms, {ratio:.2f}× the image's ≤ "
                        f"{TARGET_MESH_RATIO:.0f}×",
                        ratio <= TARGET_MESH_RATIO,
                    )
                )
            # numba's import and first kernel loads, paid once per process (the cache on disk)
            fresh_first("auto")  # compiles the kernels into numba's cache where it has none
            fresh = {mode: fresh_first(mode) for mode in ("auto", "off")}
            print(
                f"\n  first assemble at n = 1024 in a fresh process: {fresh['auto'] * 1000:.0f} ms "
                f"with the compiled kernels (numba's import and first loads included), "
                f"{fresh['off'] * 1000:.0f} ms with ASSEMBLAGE_JIT=off"
            )
            peak = peak_memory()
            print(f"\n  peak memory of assemble + preview at n = 1024: {peak / 2**20:.0f} MiB")
            checks.append(
                Check(
                    f"1M objects: peak memory of assemble + preview {peak / 2**20:.0f} MiB ≤ "
                    f"{TARGET_PEAK_BYTES / 2**20:.0f} MiB",
                    peak <= TARGET_PEAK_BYTES,
                )
            )
            for key, limit in TARGETS.items():
                checks.append(
                    Check(
                        f"1M objects: {key} {big[key] * 1000:.0f} ms ≤ {limit * 1000:.0f} ms",
                        big[key] <= limit,
                    )
                )
            for key in keys:
                ratio = big[key] / at[512][key]
                checks.append(Check(f"1M/262k {key} ratio {ratio:.2f} ≤ 4.5", ratio <= 4.5))
        if args.no_render:
            return checks
        width, height = (int(x) for x in args.render_size.lower().split("x"))
        lines = []
        for n in (int(x) for x in args.render_n.split(",")):
            r = sliced_vs_single(n, (width, height), args.render_quality, folder)
            ratio = r["sliced"][1] / r["single"][1]
            lines.append(
                [
                    f"{r['objects']:,}",
                    f"{r['single'][0]:.1f} s / {r['single'][1]:.1f} s",
                    f"{r['sliced'][0]:.1f} s / {r['sliced'][1]:.1f} s",
                    f"{ratio:.2f}",
                    "yes" if r["identical"] else "NO",
                ]
            )
            label = f"{r['objects']:,} objects"
            checks.append(
                Check(f"{label}: 4 slices' CPU {ratio:.2f}× one run's ≤ 1.10", ratio <= 1.1)
            )
            checks.append(Check(f"{label}: merged slices bit-identical", r["identical"]))
        print(
            f"\n  POV-Ray {width}×{height} {args.render_quality}: one run (1 thread) vs 4 slices "
            "on 2 in-process workers, per-slice scenes (wall / CPU)"
        )
        print(table(["objects", "single", "4 slices, 2 workers", "CPU ratio", "identical"], lines))
    return checks


if __name__ == "__main__":
    for check in main(sys.argv[1:]):
        print(check.line())
