"""Render-farm scaling: wall time measured at 1…N Dask workers beside a model from per-slice costs.

`bench_farm.py` runs this with 1 and 2 workers on the 2-vCPU box; on a many-core machine run it
alone to check the model against real runs (nothing else depends on such a machine):

    .venv/bin/python benchmarks/farm_scaling.py --workers 16       # 1280×720 final, 120k objects
    .venv/bin/python benchmarks/farm_scaling.py --workers 64 --size 3840x2160

The model (also in the README): one POV-Ray run of a slice costs `P + Σ b_j` CPU seconds, where
`P` is the fixed cost of a run (process start, scene parse, bounding, PNG write) and `b_j` the
trace cost of the 32-row blocks j it covers, both measured by rendering every block as its own
slice. N one-core workers take the plan's slices in order as they become free (Dask's FIFO), so
the predicted wall time is the makespan of that list schedule plus the scene's transfer, and
speed-up = (P + Σ b_j) / makespan.
"""

from __future__ import annotations

import argparse
import heapq
import os
import re
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from harness import table  # noqa: E402

#: Bandwidth assumed for shipping the scene to each worker in the model (bytes/s; 1 Gbit/s).
BANDWIDTH = 125e6
#: Per-slice scheduling latency assumed in the model (seconds; Dask's is ~1–10 ms per task).
LATENCY = 0.01


def dense_scene(folder: Path, size: tuple[int, int], n: int = 347) -> tuple[Path, int]:
    """The planar benchmark's dense genome on the bundled image: ~120k objects at n = 347."""
    from bench_planar import DENSE

    from assemblage import Genome, ImageCanvas
    from assemblage.assemble import assemble
    from assemblage.defaults import bundled_image
    from assemblage.render.povray import write_scene

    a = assemble(Genome.from_texts(DENSE), ImageCanvas.open(bundled_image()), None, n)
    return write_scene(a, folder / "scene.pov", size=size), a.count


def children_cpu() -> float:
    import resource

    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def single(
    scene: Path, size, quality: str, threads: int | None = 1, output: Path | None = None
) -> tuple[float, float]:
    """(wall s, CPU s of POV-Ray) of one ordinary render, no slices (kept at `output` if given)."""
    from assemblage.render.povray import run_povray

    with tempfile.TemporaryDirectory() as tmp:
        cpu, start = children_cpu(), time.perf_counter()
        run_povray(
            scene, output or Path(tmp) / "o.png", size=size, quality=quality, threads=threads
        )
        return time.perf_counter() - start, children_cpu() - cpu


@dataclass
class FarmRun:
    workers: int
    slices: int
    wall: float  # seconds from submission to the merged file, cluster start-up excluded
    cpu: float  # CPU seconds of every POV-Ray process on the workers
    startup: float  # seconds to start the LocalCluster
    results: list


def farm(
    scene: Path,
    size,
    quality: str,
    workers: int,
    slices: int | None = None,
    output: Path | None = None,
) -> FarmRun:
    """A sliced render on a fresh LocalCluster of `workers` one-thread workers (the image is kept
    at `output`)."""
    from assemblage.render import farm as farm_module
    from assemblage.render.farm import DaskBackend, render_scenes
    from assemblage.render.request import RenderRequest

    began = time.perf_counter()
    backend = DaskBackend.local(workers)
    try:
        backend.client.wait_for_workers(workers, timeout=120)
        startup = time.perf_counter() - began
        cpu0 = backend.client.run(farm_module.worker.dask_children_cpu)
        results: list = []
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            render_scenes(
                [scene],
                [output or Path(tmp) / "o.png"],
                RenderRequest(size=size, quality=quality, slices=slices),
                backend=backend,
                results=results,
            )
            wall = time.perf_counter() - start
        cpu1 = backend.client.run(farm_module.worker.dask_children_cpu)
    finally:
        backend.close()
    cpu = sum(cpu1.get(w, 0.0) - cpu0.get(w, 0.0) for w in cpu1)
    return FarmRun(workers, len(results), wall, cpu, startup, results)


@dataclass
class Costs:
    """Per-slice costs: `fixed` CPU s of every POV-Ray run, `blocks` trace CPU s per 32-row
    block."""

    fixed: float
    blocks: list[float]
    scene_bytes: int
    height: int

    @property
    def single(self) -> float:
        return self.fixed + sum(self.blocks)


def measure_costs(profile: FarmRun, single_cpu: float, scene: Path, height: int) -> Costs:
    """Block costs from a run with one slice per 32-row block, each slice's own CPU time.

    Σ slice CPU = B·P + Σ b_j and single = P + Σ b_j, so P = (Σ slice CPU − single) / (B − 1).
    """
    slices = sorted(profile.results, key=lambda r: r.job.slice.index)
    cpu = [r.cpu for r in slices]
    fixed = max(0.0, (sum(cpu) - single_cpu) / max(1, len(cpu) - 1))
    return Costs(fixed, [max(0.0, c - fixed) for c in cpu], scene.stat().st_size, height)


def predict(costs: Costs, workers: int, slices: int | None = None) -> tuple[float, int]:
    """(predicted wall seconds, slice count) of a farm render on `workers` dedicated cores."""
    from assemblage.render.farm import BLOCK, plan_slices

    plan = plan_slices(costs.height, workers, slices=slices)
    cost = [
        costs.fixed + sum(costs.blocks[s.start // BLOCK : -(-s.stop // BLOCK)]) + LATENCY
        for s in plan
    ]
    free = [0.0] * min(
        workers, len(plan)
    )  # FIFO list scheduling: next slice to the first free worker
    heapq.heapify(free)
    for c in cost:
        heapq.heappush(free, heapq.heappop(free) + c)
    return max(free) + costs.scene_bytes / BANDWIDTH, len(plan)


def model_rows(costs: Costs, counts=(1, 2, 4, 8, 16, 32, 64)) -> list[tuple]:
    rows = []
    for n in counts:
        wall, k = predict(costs, n)
        rows.append(
            (
                n,
                k,
                f"{wall:.2f}",
                f"{costs.single / wall:.2f}x",
                f"{(costs.single + (k - 1) * costs.fixed) / costs.single:.2f}x",
            )
        )
    return rows


def parse_size(text: str) -> tuple[int, int]:
    m = re.fullmatch(r"(\d+)[x×](\d+)", text)
    if not m:
        raise argparse.ArgumentTypeError(f"{text!r}: expected WIDTHxHEIGHT, e.g. 1280x720")
    return int(m.group(1)), int(m.group(2))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--workers",
        type=int,
        default=os.cpu_count() or 1,
        help="most workers to measure (default: cores)",
    )
    parser.add_argument(
        "--size", type=parse_size, default=(1280, 720), help="image WIDTHxHEIGHT (default 1280x720)"
    )
    parser.add_argument("--quality", choices=("draft", "final"), default="final")
    parser.add_argument(
        "--n", type=int, default=347, help="grid size of the scene (347: ~120k objects)"
    )
    args = parser.parse_args(argv)
    counts = sorted({1, args.workers} | {2**i for i in range(1, 12) if 2**i < args.workers})
    with tempfile.TemporaryDirectory() as tmp:
        scene, count = dense_scene(Path(tmp), args.size, args.n)
        print(
            f"scene: {count:,} objects, {scene.stat().st_size / 1e6:.1f} MB; "
            f"{args.size[0]}×{args.size[1]} "
            f"{args.quality}; {os.cpu_count()} cores"
        )
        wall1, cpu1 = single(scene, args.size, args.quality)
        print(f"single POV-Ray run (+WT1): {wall1:.2f} s wall, {cpu1:.2f} s CPU")
        from assemblage.render.farm import BLOCK

        profile = farm(
            scene, args.size, args.quality, args.workers, slices=-(-args.size[1] // BLOCK)
        )
        costs = measure_costs(profile, cpu1, scene, args.size[1])
        print(
            f"per-slice fixed cost P = {costs.fixed:.2f} s; trace {sum(costs.blocks):.2f} s over "
            f"{len(costs.blocks)} blocks (max block {max(costs.blocks):.2f} s)"
        )
        rows = []
        for n in counts:
            run = farm(scene, args.size, args.quality, n)
            predicted, _ = predict(costs, n)
            rows.append(
                (
                    n,
                    run.slices,
                    f"{run.wall:.2f}",
                    f"{wall1 / run.wall:.2f}x",
                    f"{predicted:.2f}",
                    f"{costs.single / predicted:.2f}x",
                    f"{run.cpu / cpu1:.2f}x",
                )
            )
        print(
            table(
                (
                    "workers",
                    "slices",
                    "wall s",
                    "speed-up",
                    "model s",
                    "model speed-up",
                    "CPU / single",
                ),
                rows,
            )
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
