"""Render farm: merge overhead of sliced POV-Ray renders, 1 and 2 workers measured, scaling model.

A 1280×720 final render of ~120k objects, once as one POV-Ray run (+WT1, the reference), then on
LocalClusters of 1 and 2 one-thread workers with the default slice plan, then with one slice per
32-row block to measure per-slice costs for the model of `farm_scaling.py` (8, 16, 64 workers).
This box has 2 vCPUs that give ~1.15× the throughput of one: the 2-worker speed-up measured
here says little about a real cluster; the model assumes one dedicated core per worker.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np
from farm_scaling import dense_scene, farm, measure_costs, model_rows, single
from harness import Check, table
from PIL import Image

SIZE = (1280, 720)
QUALITY = "final"


def main() -> list[Check]:
    from assemblage.render.farm import BLOCK

    checks: list[Check] = []
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scene, count = dense_scene(tmp, SIZE)
        print(
            f"scene: {count:,} objects, {scene.stat().st_size / 1e6:.1f} MB, "
            f"{SIZE[0]}×{SIZE[1]} {QUALITY} (+Q9 +A0.3 +AM2)"
        )
        wall1, cpu1 = single(scene, SIZE, QUALITY, output=tmp / "single.png")
        runs = [farm(scene, SIZE, QUALITY, n, output=tmp / f"farm-{n}.png") for n in (1, 2)]
        blocks = -(-SIZE[1] // BLOCK)
        profile = farm(scene, SIZE, QUALITY, 2, slices=blocks)
        reference = np.asarray(Image.open(tmp / "single.png"))
        identical = all(
            np.array_equal(np.asarray(Image.open(tmp / f"farm-{n}.png")), reference) for n in (1, 2)
        )
        costs = measure_costs(profile, cpu1, scene, SIZE[1])

    print(
        table(
            ("render", "slices", "wall s", "POV-Ray CPU s", "CPU / single", "cluster start s"),
            [
                ("one POV-Ray run, +WT1", 1, f"{wall1:.2f}", f"{cpu1:.2f}", "1.00x", "-"),
                *[
                    (
                        f"LocalCluster, {r.workers} worker{'s' * (r.workers > 1)}",
                        r.slices,
                        f"{r.wall:.2f}",
                        f"{r.cpu:.2f}",
                        f"{r.cpu / cpu1:.2f}x",
                        f"{r.startup:.1f}",
                    )
                    for r in runs
                ],
                (
                    "LocalCluster, 2 workers, per block",
                    profile.slices,
                    f"{profile.wall:.2f}",
                    f"{profile.cpu:.2f}",
                    f"{profile.cpu / cpu1:.2f}x",
                    f"{profile.startup:.1f}",
                ),
            ],
            left=1,
        )
    )
    two = runs[1]
    print(
        f"  measured speed-up, 2 workers vs 1: {runs[0].wall / two.wall:.2f}x "
        "(this box: 2 vCPUs ≈ 1.15 cores)"
    )

    print(
        f"\nper-slice costs: fixed P = {costs.fixed:.2f} s per POV-Ray run "
        "(start, parse, bounding, PNG); "
        f"trace {sum(costs.blocks):.2f} s over {len(costs.blocks)} blocks of 32 rows "
        f"(min {min(costs.blocks):.2f}, max {max(costs.blocks):.2f} s)"
    )
    print(
        "model: FIFO list schedule of the default plan on N dedicated cores, "
        "+ scene transfer at 1 Gbit/s"
    )
    print(
        table(
            ("workers", "slices", "model wall s", "model speed-up", "CPU / single"),
            model_rows(costs, (1, 2, 8, 16, 64)),
            left=0,
        )
    )
    print(
        f"  720 rows hold {len(costs.blocks)} blocks: beyond ~{len(costs.blocks)} workers "
        "a 1280×720 image cannot go faster "
        f"than P + the dearest block = {costs.fixed + max(costs.blocks):.2f} s"
    )

    ratio = two.cpu / cpu1
    checks.append(
        Check(
            f"merge overhead: CPU of a {two.slices}-slice render on 2 workers {ratio:.2f}x "
            "the single run's <= 1.25x",
            ratio <= 1.25,
        )
    )
    checks.append(
        Check("sliced renders on 1 and 2 workers are bit-identical to the single run", identical)
    )
    for c in checks:
        print(c.line())
    return checks


if __name__ == "__main__":
    main()
