"""Search benchmark: how fast simulated artists reach their taste, paper mode vs the Breeder.

A simulated artist looks at the nine previews of each generation — each assembled at `--n`
and seen as its 64×64 footprint raster (UV space on a mesh) — and, like a person, picks the two
it likes best by a fixed taste and keeps the best one. The Breeder only sees those indices.
Three tastes of our own:

- `even`: well and evenly covered — coverage ≥ 0.6 and the coverage of 4×4 blocks varies by
  at most 0.25 of its mean (coefficient of variation);
- `bands`: horizontal bands — the spread of the row profile ≥ 0.3 while the column profile's
  is ≤ 0.4 of it, at a coverage in [0.2, 0.8];
- `spheres`: mostly spheres and well covered — ≥ 90 % of the objects are spheres (library
  kind 1) at a coverage ≥ 0.35.

On the bundled image, Spot (`src/assemblage/data/meshes/spot.obj`) and `hand_lowres.obj`
(meshes in today's default placement: `uv="auto"`, objects only inside the UV layout), each
run breeds until the taste's target shows among the nine (and at least 5 generations, for
the diversity measure), at most `--cap` generations; a run that never gets there counts as
the cap. Per mode (`BreedingSettings.paper()` vs `BreedingSettings()`):

- gen-0 viable: individuals of generation 0 with coverage ≥ 5 % at `--n`, of nine;
- diversity after 5 generations: mean pairwise share of differing cells between the 64×64
  footprint rasters of the nine (cells inside the layout on a mesh). It cannot exceed
  20/36 ≈ 0.556 (a cell set in k of the nine differs in k·(9 − k) ≤ 20 of the 36 pairs), so
  "≥ 2× paper mode's" is out of reach wherever paper mode scores above 0.278 — as on the image,
  where its black previews differ from its covered ones by their whole coverage;
- median generations to each taste's target, and the share of runs that reached it;
- time of `Breeder.next` per generation (the artist's own assemblies not counted); the
  default's extra over paper mode is the cost of screening + pool + learning, which does not
  depend on `--n` (screening reads each candidate from its maps at `screen_n` and `screen_n / 2`
  and predicts the coverage at `--n` from the two). On a busy machine the wall-clock times of
  both modes grow several-fold: compare them only within one run.

Targets (issue 11): gen-0 viable ≥ 8 of 9 (median over seeds); median generations ≤ 1/3 of
paper mode's for every taste and input, reached in ≥ 90 % of seeds; diversity ≥ 2× paper mode's;
extra time ≤ 250 ms per generation. The issue's size is `--seeds 10 --cap 40`; `run.py` runs a
reduced size (see its ARGUMENTS), since this 2-vCPU machine is slow and shared.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
from harness import Check, median, table

from assemblage import BreedingSettings, ImageCanvas, MeshCanvas, ObjectLibrary, assemble
from assemblage.breeder import Breeder, footprint_cells
from assemblage.defaults import bundled_image, bundled_mesh
from assemblage.genome import evaluate_genomes

ROOT = Path(__file__).resolve().parents[1]
INPUTS = {
    "image": lambda: ImageCanvas.open(bundled_image()),
    "spot": lambda: MeshCanvas.open(bundled_mesh("spot")),
    "hand": lambda: MeshCanvas.open(ROOT / "tests" / "data" / "meshes" / "hand_lowres.obj"),
}
MODES = {"paper": BreedingSettings.paper(), "default": BreedingSettings()}
VIABLE = 0.05
DIVERSITY_AT = 5


# -- what the artist sees and likes ----------------------------------------------------------
class View:
    """One preview as the artist sees it: the 64×64 footprint raster and the objects' kinds."""

    def __init__(self, a, canvas, weights):
        self.mask, self.weights = footprint_cells(a, canvas, weights=weights)
        inside = self.weights > 0
        m = self.mask & inside
        self.cells = m[inside]
        self.coverage = float((m * self.weights).sum() / max(self.weights.sum(), 1e-12))
        counts = inside.sum(1)
        rows = np.where(counts > 0, m.sum(1) / np.maximum(counts, 1), 0.0)[counts > 0]
        counts = inside.sum(0)
        cols = np.where(counts > 0, m.sum(0) / np.maximum(counts, 1), 0.0)[counts > 0]
        self.row_spread = float(rows.std()) if rows.size else 0.0
        self.col_spread = float(cols.std()) if cols.size else 0.0
        r = self.mask.shape[0] // 4 * 4
        s = r // 4
        mm = m[:r, :r].reshape(4, s, 4, s).sum((1, 3))
        ii = inside[:r, :r].reshape(4, s, 4, s).sum((1, 3))
        blocks = (mm / np.maximum(ii, 1))[ii > 0]
        self.unevenness = float(blocks.std() / (blocks.mean() + 1e-9)) if blocks.size else 9.0
        self.spheres = float((a.kind == 1).mean()) if len(a) else 0.0


def even(v: View) -> tuple[float, bool]:
    return v.coverage * (1 - min(v.unevenness, 1.0)), v.coverage >= 0.6 and v.unevenness <= 0.25


def bands(v: View) -> tuple[float, bool]:
    inside = 0.2 <= v.coverage <= 0.8
    score = v.row_spread - v.col_spread + (0.0 if inside else -0.2)
    return score, inside and v.row_spread >= 0.3 and v.col_spread <= 0.4 * v.row_spread


def spheres(v: View) -> tuple[float, bool]:
    score = v.spheres * min(v.coverage / 0.35, 1.0)
    return score, v.spheres >= 0.9 and v.coverage >= 0.35


TASTES = {"even": even, "bands": bands, "spheres": spheres}


# -- one run ---------------------------------------------------------------------------------
def views(pop, canvas, library, n, weights, *, coverage: bool = False):
    """The nine previews at `n` and what the artist sees of them. The exact coverage
    (`canvas.coverage`, the costliest part) is computed only with `coverage` (generation 0's
    viable share); the artist's own coverage is measured on the raster."""
    maps = evaluate_genomes(list(pop), canvas, n)
    shown = [
        assemble(g, canvas, library, n, maps=m, coverage=coverage and not _is_mesh(canvas))
        for g, m in zip(pop, maps, strict=True)
    ]
    return shown, [View(a, canvas, weights) for a in shown]


def diversity(seen: list[View]) -> float:
    cells = np.stack([v.cells for v in seen]).astype(np.float32)
    both = cells @ cells.T
    d = (cells.sum(1)[:, None] + cells.sum(1)[None, :] - 2 * both) / cells.shape[1]
    k = len(seen)
    return float(d.sum() / (k * (k - 1)))


def run(canvas, library, mode, taste, seed, cap, n, weights) -> dict:
    """One simulated artist's run; returns generations to target, gen-0 viable, diversity and
    the seconds of each `next`."""
    b = Breeder(canvas, library, n=n, settings=MODES[mode], seed=seed)
    pop = b.start()
    reached, div, times, viable0 = None, None, [], None
    for generation in range(cap + 1):
        shown, seen = views(pop, canvas, library, n, weights, coverage=generation == 0)
        if generation == 0:
            viable0 = sum(_coverage(a, canvas) >= VIABLE for a in shown)
        if generation == DIVERSITY_AT:
            div = diversity(seen)
        scored = [TASTES[taste](v) for v in seen]
        if reached is None and any(ok for _, ok in scored):
            reached = generation
        if (reached is not None and generation >= DIVERSITY_AT) or generation == cap:
            break
        order = sorted(range(len(seen)), key=lambda i: -scored[i][0])
        start = time.perf_counter()
        pop = b.next(order[:2], keep=order[:1])
        times.append(time.perf_counter() - start)
    return {
        "generations": cap if reached is None else reached,
        "reached": reached is not None,
        "viable0": viable0,
        "diversity": div,
        "times": times,
    }


def _is_mesh(canvas) -> bool:
    return isinstance(canvas, MeshCanvas)


def _coverage(a, canvas) -> float:
    if _is_mesh(canvas):
        from assemblage.canvas.mesh import surface_coverage

        return surface_coverage(a, canvas)
    return a.coverage


# -- the report ------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> list[Check]:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10, help="seeds per input and taste")
    parser.add_argument("--cap", type=int, default=40, help="most generations of a run")
    parser.add_argument("--inputs", default=",".join(INPUTS), help="image,spot,hand")
    parser.add_argument("--tastes", default=",".join(TASTES), help="even,bands,spheres")
    parser.add_argument("--modes", default=",".join(MODES), help="paper,default")
    parser.add_argument("--n", type=int, default=128, help="grid size of the previews")
    parser.add_argument(
        "--save", type=Path, help="also write every run's result to this JSON file (for --load)"
    )
    parser.add_argument(
        "--load",
        default="",
        help="comma-separated JSON files of --save (e.g. one process per input or mode): "
        "report on their runs instead of running",
    )
    args = parser.parse_args([] if argv is None else argv)
    inputs = [s for s in args.inputs.split(",") if s]
    tastes = [s for s in args.tastes.split(",") if s]
    modes = [s for s in args.modes.split(",") if s]
    for kind, names, known in (("input", inputs, INPUTS), ("taste", tastes, TASTES)):
        for x in names:
            if x not in known:
                parser.error(f"unknown {kind} {x!r} (known: {', '.join(known)})")
    for x in modes:
        if x not in MODES:
            parser.error(f"unknown mode {x!r} (known: {', '.join(MODES)})")
    if args.load:
        results: dict = {}
        for path in args.load.split(","):
            doc = json.loads(Path(path).read_text())
            for name, by_mode in doc["results"].items():
                for mode, by_taste in by_mode.items():
                    for taste, runs in by_taste.items():
                        slot = results.setdefault(name, {}).setdefault(mode, {})
                        slot.setdefault(taste, []).extend(runs)
        inputs = [x for x in INPUTS if x in results]
        modes = [m for m in MODES if any(m in results[x] for x in inputs)]
        tastes = [t for t in TASTES if any(t in r.get(m, {}) for r in results.values() for m in r)]
        print(f"Search: {args.load} (inputs {', '.join(inputs)}; modes {', '.join(modes)})")
        return report(results, inputs, tastes, modes)
    print(
        f"Search: simulated artists (tastes {', '.join(tastes)}) pick 2 and keep 1 of 9; "
        f"{args.seeds} seeds, cap {args.cap} generations, previews at n = {args.n}; "
        f"inputs {', '.join(inputs)}; modes {', '.join(modes)}"
    )
    library = ObjectLibrary.default()
    results = {}
    for name in inputs:
        began = time.perf_counter()
        canvas = INPUTS[name]()
        _, weights = footprint_cells(assemble_empty(canvas, library), canvas)
        results[name] = {m: {t: [] for t in tastes} for m in modes}
        for mode in modes:
            for taste in tastes:
                for seed in range(1, args.seeds + 1):
                    results[name][mode][taste].append(
                        run(canvas, library, mode, taste, seed, args.cap, args.n, weights)
                    )
                    if args.save:  # after every run: a partial table survives an interruption
                        doc = {"seeds": args.seeds, "cap": args.cap, "n": args.n}
                        args.save.write_text(json.dumps({**doc, "results": results}))
        print(f"  [{name}: {time.perf_counter() - began:.0f} s]", flush=True)
    return report(results, inputs, tastes, modes)


def report(results: dict, inputs, tastes, modes) -> list[Check]:
    """Print the tables (paper vs default where both ran) and return the checks."""
    both = "paper" in modes and "default" in modes
    checks: list[Check] = []
    rows, summary = [], []
    for name in inputs:
        res = results[name]
        for taste in tastes:
            row = [name, taste]
            gens, shares = {}, {}
            for mode in modes:
                runs = res.get(mode, {}).get(taste, [])
                gens[mode] = median([r["generations"] for r in runs]) if runs else None
                shares[mode] = float(np.mean([r["reached"] for r in runs])) if runs else None
                row += [
                    "–" if gens[mode] is None else f"{gens[mode]:g}",
                    "–" if shares[mode] is None else f"{shares[mode]:.0%} of {len(runs)}",
                ]
            if both and gens["paper"] is not None and gens["default"] is not None:
                gp, gd = gens["paper"], gens["default"]
                row.append(f"{gd / max(gp, 1e-9):.2f}")
                checks.append(
                    Check(
                        f"{name}/{taste}: median generations {gd:g} ≤ ⅓ of paper's {gp:g}",
                        gd <= gp / 3,
                    )
                )
            elif both:
                row.append("–")
            if "default" in modes and shares["default"] is not None:
                share = shares["default"]
                checks.append(
                    Check(f"{name}/{taste}: reached in {share:.0%} of seeds ≥ 90 %", share >= 0.9)
                )
            rows.append(tuple(row))
        line, stats = [name], {}
        for mode in modes:
            every = [r for t in tastes for r in res.get(mode, {}).get(t, [])]
            v0 = median([r["viable0"] for r in every]) if every else None
            divs = [r["diversity"] for r in every if r["diversity"] is not None]
            ms = [1e3 * x for r in every for x in r["times"]]
            stats[mode] = (
                v0,
                float(np.mean(divs)) if divs else None,
                median(ms) if ms else None,
            )
            v0, dv, t = stats[mode]
            line += [
                "–" if v0 is None else f"{v0:g}/9",
                "–" if dv is None else f"{dv:.3f}",
                "–" if t is None else f"{t:.0f}",
            ]
        summary.append(line)
        if "default" in modes and stats["default"][0] is not None:
            v0 = stats["default"][0]
            checks.append(Check(f"{name}: gen-0 viable {v0:g}/9 ≥ 8/9 (median)", v0 >= 8))
        if both:
            (_, dp, tp), (_, dd, td) = stats["paper"], stats["default"]
            if dp is not None and dd is not None:
                checks.append(
                    Check(
                        f"{name}: diversity after 5 generations {dd:.3f} ≥ 2× paper's {dp:.3f}",
                        dd >= 2 * dp,
                    )
                )
            if tp is not None and td is not None:
                extra = td - tp
                checks.append(
                    Check(
                        f"{name}: extra time per generation {extra:.0f} ms ≤ 250 ms", extra <= 250
                    )
                )
    head = ["input", "taste"]
    for mode in modes:
        head += [f"{mode} gens", "reached"]
    if both:
        head.append("ratio")
    print(table(tuple(head), rows, left=2))
    head = ["input"]
    for mode in modes:
        head += [f"{mode} gen-0 viable", f"{mode} diversity", f"{mode} ms/gen"]
    print(table(tuple(head), summary, left=1))
    print(f"  (diversity of nine binary rasters is at most 20/36 = {20 / 36:.3f})")
    for c in checks:
        print(c.line())
    return checks


def assemble_empty(canvas, library):
    """An assemblage with no objects on `canvas` (for the raster's cell weights)."""
    from assemblage import Genome

    g = Genome.from_texts({"type": "0", "rotation": "0", "size": "0", "x": "x", "y": "y"})
    return assemble(g, canvas, library, 4)


if __name__ == "__main__":
    import sys

    main(sys.argv[1:])
