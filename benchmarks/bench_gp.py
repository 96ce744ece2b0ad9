"""GP evaluation benchmark: our engine against a plain tree walker (DEAP), side by side.

Throughput is counted as (total nodes of all trees) × n² / seconds: the work a naive evaluator
does, whatever our engine saves by sharing subtrees or folding constants. Three workloads are
measured on the bundled image's feature maps:

* studio — nine `Genome.random` genomes evaluated one by one through `Genome.evaluate(canvas, n)`,
  as the studio does (results clipped to [0, 1]; the canvas' domain and `avg`'s window-mean
  table are built once per canvas and n, by the first, untimed call);

and two populations of 45 trees, each evaluated in one call, at n = 128, 256, 512 and 1024:

* ramped — `gen_ramped(45, depth=(2, 8))`, ramped half-and-half, sharing little beyond leaves;
* bred — a random 9-genome population bred for a few generations, whose 45 trees share many
  subtrees (crossover copies them), so the effect of the shared-subtree cache shows.

The baseline evaluates the SAME trees the way DEAP users do: each tree becomes a DEAP
`PrimitiveTree` and is turned into a Python function by `deap.gp.compile` (which builds a string
of Python code and `eval`s it: acceptable here, in a benchmark, on trees we made ourselves).
Its primitives are naive NumPy float32 functions with the engine's semantics (`avg` indexes
`domain.window_means` directly), each replacing non-finite results by 0 on every call.
Compilation is done once, outside the timings.

Targets (issues 1 and 14): >= 1.0e9 node-evals/s at n = 512 on the ramped population, never
slower than DEAP, and at n = 512 >= 2x DEAP on the studio's random genomes and >= 4x on the bred
population (ratios of medians, both engines timed alternately in one run).
"""

from __future__ import annotations

import time

import numpy as np
from deap import gp as deap_gp
from harness import Check, median, seconds, table

import assemblage
import assemblage.defaults
from assemblage import CHROMOSOMES, Genome, Population, gp
from assemblage.gp.primitives import DIVISION_EPSILON

SIZES = (128, 256, 512, 1024)
#: Timed repeats per grid size (each repeat times our engine and DEAP back to back).
REPEATS = {128: 11, 256: 7, 512: 7, 1024: 3}
RAMPED_SEED = 0
RAMPED_DEPTH = (2, 8)
BRED_SEED = 1
BRED_GENERATIONS = 5
TARGET_N = 512
TARGET_RATE = 1.0e9
#: Speed-up over DEAP required at TARGET_N: nine random genomes one by one, and the bred population.
TARGET_STUDIO_SPEEDUP = 2.0
TARGET_BRED_SPEEDUP = 4.0
STUDIO_SEED = 0
STUDIO_SIZES = (128, 256, 512)
STUDIO_REPEATS = {128: 11, 256: 7, 512: 7}
#: Agreement of the baseline with our engine, per value.
RTOL, ATOL = 1e-5, 1e-6

#: DEAP primitive names of our functions whose names are not Python identifiers.
DEAP_NAMES = {"+": "add", "-": "sub", "*": "mul", "%": "pdiv"}


# -- populations -----------------------------------------------------------------------------
def ramped_trees() -> list[gp.Tree]:
    return gp.gen_ramped(45, rng=RAMPED_SEED, depth=RAMPED_DEPTH)


def bred_trees() -> list[gp.Tree]:
    pop = Population.random(9, seed=BRED_SEED)
    for k in range(BRED_GENERATIONS):
        pop = pop.breed([0, 1], seed=k)
    return [g.trees[c] for g in pop for c in CHROMOSOMES]


def studio_genomes() -> list[Genome]:
    return [Genome.random(rng=STUDIO_SEED + k) for k in range(9)]


def bundled_canvas() -> assemblage.ImageCanvas:
    return assemblage.ImageCanvas.open(assemblage.defaults.bundled_image())


def make_domain(n: int) -> gp.Domain:
    return gp.Domain(n, bundled_canvas().feature_maps(n), avg_window=5)


# -- the DEAP baseline -----------------------------------------------------------------------
def _finite(r):
    return np.where(np.isfinite(r), r, np.float32(0.0))


def _naive_primitives(domain: gp.Domain) -> dict[str, tuple[int, object]]:
    """DEAP name -> (arity, function): one NumPy call per primitive, then the finiteness fix."""
    n = domain.n
    means = domain.window_means
    scale = np.float32(n)

    def cell(v):
        return np.clip(np.multiply(v, scale), 0, n - 1).astype(np.intp)

    def pdiv(a, b):
        return _finite(np.where(np.abs(b) < DIVISION_EPSILON, np.float32(1.0), np.divide(a, b)))

    return {
        "sin": (1, lambda a: _finite(np.sin(a))),
        "cos": (1, lambda a: _finite(np.cos(a))),
        "atan": (1, lambda a: _finite(np.arctan(a))),
        "max": (2, lambda a, b: _finite(np.maximum(a, b))),
        "min": (2, lambda a, b: _finite(np.minimum(a, b))),
        "abs": (1, lambda a: _finite(np.abs(a))),
        "add": (2, lambda a, b: _finite(np.add(a, b))),
        "sub": (2, lambda a, b: _finite(np.subtract(a, b))),
        "mul": (2, lambda a, b: _finite(np.multiply(a, b))),
        "pdiv": (2, pdiv),
        "pow": (2, lambda a, b: _finite(np.power(np.abs(a), b))),
        "exp": (1, lambda a: _finite(np.exp(a))),
        "avg": (2, lambda a, b: _finite(means[cell(b), cell(a)])),
    }


class DeapBaseline:
    """Trees of one domain compiled by DEAP into Python functions of the five terminals."""

    def __init__(self, domain: gp.Domain):
        self.domain = domain
        self.pset = deap_gp.PrimitiveSet("assemblage", len(gp.TERMINALS))
        self.pset.renameArguments(**{f"ARG{i}": name for i, name in enumerate(gp.TERMINALS)})
        primitives = _naive_primitives(domain)
        assert set(primitives) == {DEAP_NAMES.get(f, f) for f in gp.FUNCTIONS}
        for name, (arity, fn) in primitives.items():
            self.pset.addPrimitive(fn, arity, name=name)
        self._constants: dict[float, deap_gp.Terminal] = {}

    def constant(self, value: float) -> deap_gp.Terminal:
        """A named terminal bound to `np.float32(value)`, as our engine reads constants.

        (A plain `Terminal(value, False, object)` would be a Python float, which promotes
        constant subexpressions, and then whole arrays, to float64.)
        """
        if value not in self._constants:
            name = f"c{len(self._constants)}"
            self.pset.addTerminal(np.float32(value), name=name)
            self._constants[value] = self.pset.mapping[name]
        return self._constants[value]

    def to_deap(self, tree: gp.Tree) -> deap_gp.PrimitiveTree:
        nodes = []
        for token in tree.tokens:
            if isinstance(token, str):
                nodes.append(self.pset.mapping[DEAP_NAMES.get(token, token)])
            else:
                nodes.append(self.constant(token))
        return deap_gp.PrimitiveTree(nodes)

    def compile(self, trees: list[gp.Tree]) -> list:
        return [deap_gp.compile(self.to_deap(t), self.pset) for t in trees]

    def evaluate(self, functions: list) -> list:
        args = [self.domain.terminal(name) for name in gp.TERMINALS]
        with np.errstate(all="ignore"):  # as our engine: overflows are expected and zeroed
            return [f(*args) for f in functions]


# -- measurement -----------------------------------------------------------------------------
def _agreement(ours: list[np.ndarray], theirs: list, n: int) -> tuple[int, float, int]:
    """(trees whose values agree within RTOL/ATOL, largest absolute difference, non-finite
    values in our results: the engine promises none)."""
    agree, worst, non_finite = 0, 0.0, 0
    for a, b in zip(ours, theirs, strict=True):
        b = np.broadcast_to(np.asarray(b, dtype=np.float32), (n, n))
        agree += bool(np.allclose(a, b, rtol=RTOL, atol=ATOL))
        worst = max(worst, float(np.max(np.abs(a.astype(np.float64) - b))))
        non_finite += int(np.count_nonzero(~np.isfinite(a)))
    return agree, worst, non_finite


def measure(trees: list[gp.Tree], n: int) -> dict:
    domain = make_domain(n)
    baseline = DeapBaseline(domain)
    start = time.perf_counter()
    functions = baseline.compile(trees)
    compile_s = time.perf_counter() - start

    stats: dict = {}
    ours_values = gp.evaluate(trees, domain, stats=stats)  # also warms the domain's caches
    deap_values = baseline.evaluate(functions)
    agree, worst, non_finite = _agreement(ours_values, deap_values, n)
    del ours_values, deap_values

    ours_s, deap_s = [], []
    for _ in range(REPEATS[n]):  # interleaved, so drifts of a noisy machine hit both alike
        ours_s.append(seconds(lambda: gp.evaluate(trees, domain)))
        deap_s.append(seconds(lambda: baseline.evaluate(functions)))
    work = stats["nodes"] * n * n
    ours, deap = median(ours_s), median(deap_s)
    return {
        "n": n,
        "ours_s": ours,
        "deap_s": deap,
        "ours_rate": work / ours,
        "deap_rate": work / deap,
        "compile_s": compile_s,
        "agree": agree,
        "worst": worst,
        "non_finite": non_finite,
        **stats,
    }


def report(name: str, description: str, trees: list[gp.Tree]) -> list[Check]:
    print(f"\n{name}: {description}")
    results = [measure(trees, n) for n in SIZES]
    rows = [
        (
            r["n"],
            f"{r['ours_s'] * 1e3:.1f}",
            f"{r['deap_s'] * 1e3:.1f}",
            f"{r['ours_rate']:.2e}",
            f"{r['deap_rate']:.2e}",
            f"{r['deap_s'] / r['ours_s']:.2f}x",
            r["nodes"],
            r["unique"],
            r["computed"],
            f"{r['agree']}/{len(trees)}",
        )
        for r in results
    ]
    headers = (
        "n",
        "ours ms",
        "DEAP ms",
        "ours evals/s",
        "DEAP evals/s",
        "ours/DEAP",
        "nodes",
        "unique",
        "computed",
        "agree",
    )
    print(table(headers, rows))
    worst = max(r["worst"] for r in results)
    compile_ms = median([r["compile_s"] for r in results]) * 1e3
    print(
        f"  (median of {'/'.join(str(REPEATS[n]) for n in SIZES)} repeats; ours/DEAP = speed-up; "
        f"DEAP compile of the 45 trees, not timed above: {compile_ms:.0f} ms)"
    )

    non_finite = {r["n"]: r["non_finite"] for r in results if r["non_finite"]}
    if non_finite:
        where = ", ".join(f"{count} values at n={n}" for n, count in non_finite.items())
        print(
            f"  note: our engine returned non-finite results ({where}), which DEAP's baseline "
            "zeroes; evaluate() promises every value finite"
        )
    checks = [
        Check(
            f"{name}: DEAP baseline agrees with our engine at every n "
            f"(np.allclose rtol={RTOL:g} atol={ATOL:g}; max |diff| {worst:.2g})",
            all(r["agree"] == len(trees) for r in results),
        ),
    ]
    for r in results:
        n, speedup, rate = r["n"], r["deap_s"] / r["ours_s"], r["ours_rate"]
        checks.append(Check(f"{name} n={n}: not slower than DEAP ({speedup:.2f}x)", speedup >= 1.0))
        if name == "bred" and n == TARGET_N:
            checks.append(
                Check(
                    f"{name} n={n}: {speedup:.2f}x DEAP >= {TARGET_BRED_SPEEDUP:.0f}x",
                    speedup >= TARGET_BRED_SPEEDUP,
                )
            )
        if name == "ramped" and n == TARGET_N:
            checks.append(
                Check(
                    f"{name} n={n}: {rate:.2e} node-evals/s >= {TARGET_RATE:.1e}",
                    rate >= TARGET_RATE,
                )
            )
    for c in checks:
        print(c.line())
    return checks


def measure_studio(genomes: list[Genome], n: int) -> dict:
    """Nine genomes one by one: `Genome.evaluate` on the canvas against DEAP over their trees."""
    canvas = bundled_canvas()
    baseline = DeapBaseline(make_domain(n))  # its window-mean table, too, built once
    functions = [baseline.compile([g.trees[c] for c in CHROMOSOMES]) for g in genomes]

    def ours():
        return [g.evaluate(canvas, n) for g in genomes]

    def theirs():
        return [baseline.evaluate(f) for f in functions]

    mine = [m[c] for m in ours() for c in CHROMOSOMES]  # also builds the canvas' domain, once
    deap = [np.clip(v, 0.0, 1.0) for vs in theirs() for v in vs]  # Genome.evaluate clips
    agree, worst, non_finite = _agreement(mine, deap, n)
    del mine, deap
    ours_s, deap_s = [], []
    for _ in range(STUDIO_REPEATS[n]):
        ours_s.append(seconds(ours))
        deap_s.append(seconds(theirs))
    nodes = sum(g.trees[c].size for g in genomes for c in CHROMOSOMES)
    return {
        "n": n,
        "ours_s": median(ours_s),
        "deap_s": median(deap_s),
        "nodes": nodes,
        "agree": agree,
        "trees": len(genomes) * len(CHROMOSOMES),
        "worst": worst,
        "non_finite": non_finite,
    }


def report_studio() -> list[Check]:
    genomes = studio_genomes()
    print(
        f"\nstudio: Genome.random(rng={STUDIO_SEED}..{STUDIO_SEED + 8}), evaluated one by one "
        "(Genome.evaluate(canvas, n), clipped) against DEAP over each genome's five trees"
    )
    results = [measure_studio(genomes, n) for n in STUDIO_SIZES]
    rows = [
        (
            r["n"],
            f"{r['ours_s'] * 1e3:.1f}",
            f"{r['deap_s'] * 1e3:.1f}",
            f"{r['nodes'] * r['n'] ** 2 / r['ours_s']:.2e}",
            f"{r['deap_s'] / r['ours_s']:.2f}x",
            r["nodes"],
            f"{r['agree']}/{r['trees']}",
        )
        for r in results
    ]
    headers = ("n", "ours ms", "DEAP ms", "ours evals/s", "ours/DEAP", "nodes", "agree")
    print(table(headers, rows))
    print(f"  (median of {'/'.join(str(STUDIO_REPEATS[n]) for n in STUDIO_SIZES)} repeats)")
    worst = max(r["worst"] for r in results)
    checks = [
        Check(
            f"studio: DEAP agrees with Genome.evaluate at every n (max |diff| {worst:.2g})",
            all(r["agree"] == r["trees"] and not r["non_finite"] for r in results),
        )
    ]
    for r in results:
        speedup = r["deap_s"] / r["ours_s"]
        target = TARGET_STUDIO_SPEEDUP if r["n"] == TARGET_N else 1.0
        checks.append(
            Check(f"studio n={r['n']}: {speedup:.2f}x DEAP >= {target:.0f}x", speedup >= target)
        )
    for c in checks:
        print(c.line())
    return checks


def main() -> list[Check]:
    print(
        "GP evaluation: node-evals/s = total nodes x n^2 / s "
        "(45 trees, bundled image's feature maps)"
    )
    print(
        "Baseline: the same trees through deap.gp.compile (Python eval of a code string: "
        "benchmark only)\n  over naive NumPy float32 primitives that zero non-finite values "
        "after every call."
    )
    ramped = f"gen_ramped(45, rng={RAMPED_SEED}, depth={RAMPED_DEPTH})"
    bred = (
        f"Population.random(9, seed={BRED_SEED}), then {BRED_GENERATIONS} generations of "
        "breed([0, 1], seed=k); its 45 trees"
    )
    return (
        report_studio()
        + report("ramped", ramped, ramped_trees())
        + report("bred", bred, bred_trees())
    )


if __name__ == "__main__":
    main()
