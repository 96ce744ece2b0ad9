"""Breeding benchmark: wall-clock time of one whole breeding step of 9 offspring (no rendering).

A step is `Population.random(9, seed=s).breed([2, 5], keep=[5], seed=t)`: parents 2 and 5,
individual 5 kept, crossover and mutation of every free chromosome, duplicate removal. It is
timed on a fresh random population per repeat (`s` and `t` change every repeat; building the
random population is not part of the step, and is reported on its own). Two variants: the x and
y chromosomes locked, and chromosome replication (individual 3's rotation into every offspring).

Target (from the issue): a step takes < 50 ms (median).
"""

from __future__ import annotations

from harness import Check, median, percentile, seconds, table, timed

from assemblage import Population

REPEATS = 50
SIZE = 9
TARGET_MS = 50.0
#: Extra breed() arguments of each variant, by the text they add to the call.
VARIANTS = {
    "": {},
    "lock=['x', 'y']": {"lock": ["x", "y"]},
    "replicate=(3, 'rotation')": {"replicate": (3, "rotation")},
}


def time_step(populations: list[Population], options: dict) -> list[float]:
    """Milliseconds of one step on each population (seed of step i: 1000 + i)."""
    return [
        seconds(lambda pop=pop, i=i: pop.breed([2, 5], keep=[5], seed=1000 + i, **options)) * 1e3
        for i, pop in enumerate(populations)
    ]


def main() -> list[Check]:
    print(
        f"Breeding: one step of Population.random({SIZE}, seed=s).breed(...) -> {SIZE} "
        f"individuals, no rendering ({REPEATS} repeats, a fresh population each)"
    )
    made = [timed(lambda s=s: Population.random(SIZE, seed=s)) for s in range(REPEATS)]
    populations = [pop for pop, _ in made]
    random_ms = median([t for _, t in made]) * 1e3

    rows, checks = [], []
    for extra, options in VARIANTS.items():
        call = f"breed([2, 5], keep=[5]{', ' + extra if extra else ''})"
        ms = time_step(populations, options)
        mid, p90 = median(ms), percentile(ms, 90)
        rows.append((call, f"{mid:.2f}", f"{p90:.2f}", f"{min(ms):.2f}"))
        checks.append(Check(f"{call}: median {mid:.2f} ms < {TARGET_MS:.0f} ms", mid < TARGET_MS))
    print(table(("step", "median ms", "p90 ms", "min ms"), rows, left=1))
    print(
        f"  (for scale: Population.random({SIZE}) itself takes {random_ms:.2f} ms, median; "
        "not part of the step)"
    )
    for c in checks:
        print(c.line())
    return checks


if __name__ == "__main__":
    main()
