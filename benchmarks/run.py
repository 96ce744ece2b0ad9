"""Benchmark runner of `make bench`: runs every `benchmarks/bench_*.py` and sums up their targets.

Each benchmark module exposes `main()`, which prints its tables and returns its `Check`s (those
listed in ARGUMENTS are run at a reduced size: `main(arguments)`; among them `bench_scale.py`, a
million objects from preview to print, issue 17). The runner prints a header describing the
machine, each benchmark in turn, and a PASS/FAIL summary.
Missed targets do not fail the run (exit code 0); a benchmark that crashes does (exit code 1).
"""

from __future__ import annotations

import importlib.util
import os
import platform
import sys
import time
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))  # the benchmarks import `harness` and each other by name

import numpy as np  # noqa: E402
from harness import Check  # noqa: E402


def header() -> str:
    try:
        from importlib.metadata import version

        deap = version("deap")
    except Exception:  # DEAP is only needed by bench_gp, which reports its own import error
        deap = "not installed"
    import assemblage

    return "\n".join(
        [
            "assemblage benchmarks",
            f"  machine: {platform.machine()} {platform.processor() or ''}".rstrip()
            + f", {os.cpu_count()} cores (os.cpu_count()), "
            + f"{platform.system()} {platform.release()}",
            f"  python {platform.python_version()}, numpy {np.__version__}, deap {deap}, "
            f"assemblage {assemblage.__version__}",
        ]
    )


#: Arguments of benchmarks that take a size (the whole size is too slow for `make bench` here).
ARGUMENTS = {
    "bench_search": ["--seeds", "3", "--cap", "20"],
    "bench_scale": ["--render-n", "347,1024", "--render-size", "1280x720"],
}


def load(path: Path):
    spec = importlib.util.spec_from_file_location(path.stem, path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[path.stem] = module
    spec.loader.exec_module(module)
    return module


def main() -> int:
    print(header())
    checks: list[Check] = []
    errors: list[str] = []
    start = time.perf_counter()
    for path in sorted(HERE.glob("bench_*.py")):
        print(f"\n=== {path.stem} " + "=" * max(0, 70 - len(path.stem)))
        began = time.perf_counter()
        try:
            module = load(path)
            args = ARGUMENTS.get(path.stem)
            checks += list((module.main(args) if args is not None else module.main()) or [])
        except Exception:
            traceback.print_exc()
            errors.append(path.stem)
        print(f"  [{path.stem}: {time.perf_counter() - began:.1f} s]")

    passed = sum(c.passed for c in checks)
    failed = [c for c in checks if not c.passed]
    print(f"\n=== summary {'=' * 62}")
    for c in failed:
        print(c.line())
    line = f"  {passed} PASS, {len(failed)} FAIL"
    if errors:
        line += f", {len(errors)} benchmark(s) crashed: {', '.join(errors)}"
    print(f"{line}  (total {time.perf_counter() - start:.0f} s)")
    return 1 if errors else 0


if __name__ == "__main__":
    sys.exit(main())
