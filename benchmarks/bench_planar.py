"""Planar pipeline benchmarks: assemble(), POV-Ray scene writing and parsing, the paper's anchor."""

from __future__ import annotations

import re
import subprocess
import tempfile
from pathlib import Path

from harness import Check, median, seconds, table
from PIL import Image

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.render.final import render_povray
from assemblage.render.povray import povray_args, povray_binary, write_scene

#: A genome that keeps every grid point (the most objects), with varied type, size and rotation.
DENSE = {
    "type": "image",
    "rotation": "*(x, y)",
    "size": "+(0.3, *(0.7, image))",
    "x": "+(x, *(0.01, sin(*(30, y))))",
    "y": "+(y, *(0.01, cos(*(30, x))))",
}


def canvas_1024() -> ImageCanvas:
    """The bundled image enlarged to 1024×1024 (the issue's reference input size)."""
    with tempfile.TemporaryDirectory() as tmp:
        p = Path(tmp) / "big.png"
        Image.open(bundled_image()).convert("RGB").resize(
            (1024, 1024), Image.Resampling.BICUBIC
        ).save(p)
        return ImageCanvas.open(p)


def povray_seconds(scene: Path, size=(320, 240), quality="draft") -> tuple[float, float]:
    """(parse seconds as POV-Ray reports them, total wall seconds) of one render."""
    with tempfile.TemporaryDirectory() as tmp:
        args = [
            povray_binary(),
            f"+I{scene}",
            f"+O{Path(tmp) / 'o.png'}",
            *povray_args(size, quality),
        ]
        wall = seconds(lambda: _run(args, tmp))
        text = _run.last
    m = re.search(r"Parse Time:.*?\(([\d.]+) seconds\)", text)
    return (float(m.group(1)) if m else float("nan")), wall


def _run(args, cwd):
    p = subprocess.run(
        args, cwd=cwd, capture_output=True, text=True, env={"HOME": cwd, "PATH": "/usr/bin:/bin"}
    )
    _run.last = p.stderr + p.stdout
    if p.returncode:
        raise RuntimeError(f"povray failed: {_run.last[-300:]}")


def main() -> list[Check]:
    checks: list[Check] = []
    genome = Genome.from_texts(DENSE)
    big = canvas_1024()
    big.feature_maps(512)  # the canvas' maps are cached per n, as in a breeding session

    # 1. assemble() at n = 512 on a 1024×1024 image.
    maps = genome.evaluate(big, 512)
    a = assemble(genome, big, None, 512, maps=maps)
    times = [seconds(lambda: assemble(genome, big, None, 512, maps=maps)) for _ in range(7)]
    with_eval = [seconds(lambda: assemble(genome, big, None, 512)) for _ in range(5)]
    bare = [
        seconds(lambda: assemble(genome, big, None, 512, maps=maps, coverage=False))
        for _ in range(7)
    ]
    print("assemble(): 1024×1024 image, n = 512 (262,144 grid points), every point kept")
    print(
        table(
            ("what", "median ms"),
            [
                ("assemble (maps given; coverage included)", f"{median(times) * 1e3:.1f}"),
                ("assemble incl. genome evaluation", f"{median(with_eval) * 1e3:.1f}"),
                ("assemble, coverage=False", f"{median(bare) * 1e3:.1f}"),
            ],
            left=1,
        )
    )
    print(f"  objects: {a.count:,}")
    checks.append(
        Check(
            f"assemble() at n=512 on 1024×1024: {median(times) * 1e3:.1f} ms < 100 ms",
            median(times) < 0.1,
        )
    )

    # 2. Scene writing and POV-Ray parsing at ~120k objects.
    canvas = ImageCanvas.open(bundled_image())
    a120 = assemble(genome, canvas, None, 347)
    with tempfile.TemporaryDirectory() as tmp:
        scene = Path(tmp) / "scene.pov"
        write_times = [
            seconds(lambda: write_scene(a120, scene, size=(1280, 720))) for _ in range(3)
        ]
        rate = a120.count / median(write_times)
        per_object = scene.stat().st_size / a120.count
        parse, wall = povray_seconds(scene, (320, 240))
    print(f"\nPOV-Ray scene of {a120.count:,} objects")
    print(
        table(
            ("what", "value"),
            [
                ("write rate", f"{rate:,.0f} objects/s"),
                ("file size", f"{per_object:.1f} bytes/object"),
                ("POV-Ray parse", f"{parse:.2f} s"),
                ("POV-Ray 320×240 draft, total", f"{wall:.2f} s"),
            ],
            left=1,
        )
    )
    checks.append(Check(f"scene writing: {rate:,.0f} objects/s >= 200,000", rate >= 200_000))
    checks.append(Check(f"scene file: {per_object:.1f} bytes/object <= 150", per_object <= 150))
    checks.append(
        Check(f"POV-Ray parse of {a120.count:,} objects: {parse:.2f} s <= 1.5 s", parse <= 1.5)
    )

    # 3. The paper's preview anchor: ~27,000 objects at 320×240, low quality.
    a27 = assemble(genome, canvas, None, 164)
    with tempfile.TemporaryDirectory() as tmp:
        runs = [
            seconds(
                lambda: render_povray(a27, Path(tmp) / "p.png", size=(320, 240), quality="draft")
            )
            for _ in range(3)
        ]
    print(f"\nPaper's preview anchor: {a27.count:,} objects at 320×240 draft")
    print(
        table(
            ("renderer", "median s", "paper (2008, Core2Duo)"),
            [
                (
                    "POV-Ray draft (scene + render)",
                    f"{median(runs):.2f}",
                    "10 s to 4 min per individual",
                ),
            ],
            left=1,
        )
    )
    print(f"  ratio paper-best / ours: {10 / median(runs):.1f}x")
    for c in checks:
        print(c.line())
    return checks


if __name__ == "__main__":
    main()
