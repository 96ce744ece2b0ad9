"""Render farm: merge overhead of sliced POV-Ray renders, 1 and 2 workers measured, scaling model.

A 1280×720 final render of ~120k objects, once as one POV-Ray run (+WT1, the reference), then on
LocalClusters of 1 and 2 one-thread workers with the default slice plan, then with one slice per
32-row block to measure per-slice costs for the model of `farm_scaling.py` (8, 16, 64 workers).
This box has 2 vCPUs that give ~1.15× the throughput of one: the 2-worker speed-up measured
here says little about a real cluster; the model assumes one dedicated core per worker.

When a one-node SLURM cluster can be brought up here (root, slurm-wlm and munge installed; see
`tests/render/slurm_cluster.py`), a population of nine 640×480 final renders runs through
`--cluster slurm` (two one-worker batch jobs) and through a LocalCluster of two workers, side by
side (LocalCluster, SLURM, LocalCluster; the faster LocalCluster run is the reference):
submission to the first finished slice, and the whole population's wall time.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from farm_scaling import dense_scene, farm, measure_costs, model_rows, single
from harness import Check, table
from PIL import Image

SIZE = (1280, 720)
QUALITY = "final"
#: The SLURM part: nine final renders of this size, on this many workers (jobs of one worker).
POPULATION_SIZE = (640, 480)
POPULATION_WORKERS = 2
REPO = Path(__file__).resolve().parent.parent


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
    checks += slurm_population()
    for c in checks:
        print(c.line())
    return checks


def population(n: int = 128) -> list:
    """Nine assemblages bred at random on the bundled image (n × n grid)."""
    from assemblage import ImageCanvas
    from assemblage.assemble import assemble
    from assemblage.defaults import bundled_image
    from assemblage.evolution import Population
    from assemblage.library import ObjectLibrary

    canvas = ImageCanvas.open(bundled_image())
    library = ObjectLibrary.default()
    return [assemble(g, canvas, library, n) for g in Population.random(9, seed=16)]


def timed_population(assemblages, folder: Path, open_backend) -> dict:
    """Open a back end, render the population on it: seconds to the first merged slice and to
    the last image, both from the moment the back end is opened (jobs submitted)."""
    from assemblage.render.farm import render_population
    from assemblage.render.request import RenderRequest

    folder.mkdir(parents=True, exist_ok=True)
    first: list[float] = []
    start = time.perf_counter()
    with open_backend() as backend:
        opened = time.perf_counter() - start
        paths = render_population(
            assemblages,
            [folder / f"{i}.png" for i in range(len(assemblages))],
            RenderRequest(size=POPULATION_SIZE, quality="final"),
            backend=backend,
            on_slice=lambda *_: first.append(time.perf_counter() - start) if not first else None,
        )
        wall = time.perf_counter() - start
    images = [np.asarray(Image.open(p)) for p in paths]
    return {"open": opened, "first": first[0], "wall": wall, "images": images}


def slurm_population() -> list[Check]:
    """Nine 640×480 final renders through SLURM and through a LocalCluster, side by side."""
    sys.path.insert(0, str(REPO))
    from tests.render.slurm_cluster import PARTITION, LocalSlurm, unavailable

    from assemblage.render.farm import BackendSpec, DaskBackend

    reason = unavailable()
    if reason is None:
        try:
            import dask_jobqueue  # noqa: F401
        except ImportError:
            reason = "dask-jobqueue is not installed"
    if reason is not None:
        print(f"\nSLURM population render skipped: {reason}")
        return []
    assemblages = population()
    counts = [a.count for a in assemblages]
    print(
        f"\nSLURM: nine {POPULATION_SIZE[0]}×{POPULATION_SIZE[1]} final renders "
        f"({min(counts):,}–{max(counts):,} objects), {POPULATION_WORKERS} workers: "
        f"{POPULATION_WORKERS} one-core SLURM jobs (a one-node cluster started here) vs a "
        "LocalCluster"
    )
    with tempfile.TemporaryDirectory(prefix="bench-slurm-") as tmp:
        tmp = Path(tmp)
        slurm = LocalSlurm(tmp / "slurm", cpus=4).start()
        saved = os.environ.get("SLURM_CONF")
        os.environ.update(slurm.environ())
        try:
            config = {
                "jobs": POPULATION_WORKERS,
                "cores": 1,
                "processes": 1,
                "memory": "1GB",
                "queue": PARTITION,
                "walltime": "00:30:00",
                "log_directory": str(tmp / "jobs"),
                "local_directory": str(tmp / "workers"),
                "scheduler_options": {"host": "127.0.0.1", "dashboard_address": "127.0.0.1:0"},
            }
            spec = BackendSpec(cluster="slurm", cluster_config=config)
            runs = [  # local, SLURM, local: the faster LocalCluster run is the reference
                timed_population(
                    assemblages, tmp / f"local-{i}", lambda: DaskBackend.local(POPULATION_WORKERS)
                )
                if name == "local"
                else timed_population(assemblages, tmp / "slurm-out", spec.open)
                for i, name in enumerate(("local", "slurm", "local"))
            ]
            on_slurm = runs[1]
            local = min(runs[0], runs[2], key=lambda r: r["wall"])
            deadline = time.monotonic() + 30  # closing the farm scancels its jobs
            while (queue_left := slurm.jobs()) and time.monotonic() < deadline:
                time.sleep(0.2)
        finally:
            slurm.stop()
            if saved is None:
                os.environ.pop("SLURM_CONF", None)
            else:
                os.environ["SLURM_CONF"] = saved
    print(
        table(
            ("farm", "open s", "first slice s", "all nine s", "after the first slice s"),
            [
                (
                    name,
                    f"{r['open']:.2f}",
                    f"{r['first']:.2f}",
                    f"{r['wall']:.2f}",
                    f"{r['wall'] - r['first']:.2f}",
                )
                for name, r in (
                    (f"LocalCluster, {POPULATION_WORKERS} workers", local),
                    (f"SLURM, {POPULATION_WORKERS} jobs", on_slurm),
                )
            ],
            left=1,
        )
    )
    ratio = on_slurm["wall"] / local["wall"]
    identical = all(
        np.array_equal(a, b) for a, b in zip(on_slurm["images"], local["images"], strict=True)
    )
    return [
        Check(
            f"SLURM: submission to the first finished slice {on_slurm['first']:.1f} s <= 10 s",
            on_slurm["first"] <= 10,
        ),
        Check(
            f"SLURM: nine {POPULATION_SIZE[0]}×{POPULATION_SIZE[1]} final renders "
            f"{ratio:.2f}x the LocalCluster's wall time (both from opening the farm) <= 1.5x",
            ratio <= 1.5,
        ),
        Check(
            "SLURM: images bit-identical to the LocalCluster's, no job left in squeue",
            identical and not queue_left,
        ),
    ]


if __name__ == "__main__":
    main()
