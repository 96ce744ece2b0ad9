"""Preview renderer benchmarks: nine previews per generation, side by side with POV-Ray draft, and
the peak memory of a nine-preview run (a child process, so its RSS is the run's alone)."""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from harness import Check, median, seconds, table

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.genome import evaluate_genomes
from assemblage.render.final import render_povray
from assemblage.render.preview import PreviewUnavailable, default_renderer, render_preview

SIZE = (320, 240)
#: Every grid point kept (size > 0 everywhere); type from the image: a cube/sphere/pyramid mix.
DENSE = {
    "type": "image",
    "size": "+(0.3, *(0.7, image))",
    "x": "+(x, *(0.01, sin(*(30, y))))",
    "y": "+(y, *(0.01, cos(*(30, x))))",
}
N_120K, N_30K = 347, 174  # 347² = 120,409 and 174² = 30,276 objects


def population() -> list[Genome]:
    """Nine individuals that differ in their rotation chromosome (so nine different scenes)."""
    return [
        Genome.from_texts({**DENSE, "rotation": f"*({(i + 1) / 9:.3f}, +(x, y))"}) for i in range(9)
    ]


def assemblages(canvas, n: int):
    genomes = population()
    maps = evaluate_genomes(genomes, canvas, n)
    return [assemble(g, canvas, None, n, maps=m) for g, m in zip(genomes, maps, strict=True)]


def nine_previews(items, **options) -> float:
    return seconds(lambda: [render_preview(a, SIZE, **options) for a in items])


_CHILD = textwrap.dedent(f"""
    import json, re, sys, time
    def peak():
        # VmHWM: this process's own high-water mark. Not getrusage's ru_maxrss, which Linux
        # keeps across execve: it starts at the parent's resident size when the child is forked
        with open("/proc/self/status") as f:
            return int(re.search(r"VmHWM:\\s+(\\d+) kB", f.read()).group(1)) / 1024
    phases = {{"interpreter": peak()}}
    sys.path.insert(0, {str(Path(__file__).resolve().parent)!r})
    from bench_preview import assemblages, N_120K, SIZE
    from assemblage import ImageCanvas
    from assemblage.defaults import bundled_image
    from assemblage.render.preview import default_renderer, render_preview
    phases["imports"] = peak()
    items = assemblages(ImageCanvas.open(bundled_image()), N_120K)
    phases["evaluate + assemble 9"] = peak()
    default_renderer().ensure_context()
    phases["OpenGL context"] = peak()
    start = time.perf_counter()
    for a in items:
        render_preview(a, SIZE)
    elapsed = time.perf_counter() - start
    phases["9 previews"] = peak()
    print(json.dumps({{"peak_mb": peak(), "seconds": elapsed, "phases": phases,
                      "objects": [len(a) for a in items]}}))
""")


def child_run() -> dict:
    """The whole nine-preview run (imports, evaluation, assembly, context, renders) in a fresh
    interpreter: its peak resident set size in MB."""
    p = subprocess.run([sys.executable, "-c", _CHILD], capture_output=True, text=True, timeout=300)
    if p.returncode:
        raise RuntimeError(f"nine-preview child failed: {p.stderr[-500:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> list[Check]:
    checks: list[Check] = []
    start = time.perf_counter()
    try:
        cold = seconds(default_renderer)
    except PreviewUnavailable as e:
        print(f"  preview renderer unavailable: {e}")
        return [Check(f"preview renderer available ({e})", False)]
    info = default_renderer().info
    print(f"OpenGL: {info['GL_RENDERER']} ({info['GL_VERSION']}); context made in {cold:.2f} s")

    canvas = ImageCanvas.open(bundled_image())
    big = assemblages(canvas, N_120K)
    small = assemblages(canvas, N_30K)
    for items in (big, small):  # warm up: shaders, proxies, framebuffers
        render_preview(items[0], SIZE)
    runs_big = [nine_previews(big) for _ in range(3)]
    runs_small = [nine_previews(small) for _ in range(3)]
    msaa_big = nine_previews(big, msaa=4)
    per_preview = median(runs_big) / 9

    # POV-Ray draft of the same 120k scene (scene writing + parse + render), same run.
    with tempfile.TemporaryDirectory() as tmp:
        pov = [
            seconds(lambda: render_povray(big[0], Path(tmp) / "p.png", size=SIZE, quality="draft"))
            for _ in range(2)
        ]
    ratio = median(pov) / per_preview

    child = child_run()
    kinds = [int((big[0].kind == k).sum()) for k in range(3)]
    print(
        f"nine previews at {SIZE[0]}×{SIZE[1]} "
        f"(cube/sphere/pyramid: {kinds[0]:,}/{kinds[1]:,}/{kinds[2]:,} in #0)"
    )
    print(
        table(
            ("what", "objects each", "median s", "runs"),
            [
                (
                    "9 previews, no MSAA",
                    f"{len(big[0]):,}",
                    f"{median(runs_big):.2f}",
                    " ".join(f"{t:.2f}" for t in runs_big),
                ),
                (
                    "9 previews, no MSAA",
                    f"{len(small[0]):,}",
                    f"{median(runs_small):.2f}",
                    " ".join(f"{t:.2f}" for t in runs_small),
                ),
                ("9 previews, 4× MSAA (info)", f"{len(big[0]):,}", f"{msaa_big:.2f}", "1 run"),
                ("1 preview", f"{len(big[0]):,}", f"{per_preview:.3f}", "median / 9"),
                (
                    "1 POV-Ray draft (scene + render)",
                    f"{len(big[0]):,}",
                    f"{median(pov):.2f}",
                    " ".join(f"{t:.2f}" for t in pov),
                ),
                (
                    "child: 9 previews, fresh process",
                    f"{len(big[0]):,}",
                    f"{child['seconds']:.2f}",
                    "incl. first-use setup",
                ),
            ],
            left=1,
        )
    )
    print(
        f"  POV-Ray draft / preview: {ratio:.1f}x;  "
        f"peak RSS of the nine-preview child: {child['peak_mb']:.0f} MB"
    )
    print(
        "  peak RSS of the child after each phase (MB): "
        + ", ".join(f"{k} {v:.0f}" for k, v in child["phases"].items())
    )

    checks.append(
        Check(
            f"9 previews of {len(big[0]):,} objects at 320×240: {median(runs_big):.2f} s <= 3 s",
            median(runs_big) <= 3.0,
        )
    )
    checks.append(
        Check(
            f"9 previews of {len(small[0]):,} objects at 320×240: "
            f"{median(runs_small):.2f} s <= 1 s",
            median(runs_small) <= 1.0,
        )
    )
    checks.append(
        Check(
            f"preview vs POV-Ray draft at {len(big[0]):,} objects: {ratio:.1f}x faster >= 5x",
            ratio >= 5.0,
        )
    )
    checks.append(
        Check(
            f"peak memory of the nine-preview run: {child['peak_mb']:.0f} MB <= 500 MB",
            child["peak_mb"] <= 500,
        )
    )
    print(f"  [bench_preview body: {time.perf_counter() - start:.1f} s]")
    for c in checks:
        print(c.line())
    return checks


if __name__ == "__main__":
    main()
