"""Studio benchmarks: "next generation" to nine previews shown, in the logic and in a browser."""

from __future__ import annotations

import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from harness import Check, median, table

from assemblage import Genome, Population
from assemblage.store import Store
from assemblage.studio.session import StudioSession, StudioSettings

CHROMIUM = "/usr/bin/chromium"
FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TARGETS = {30_000: 2.0, 120_000: 5.0}


def dense_population() -> Population:
    """Nine genomes that place an object at (nearly) every grid point, with varied looks."""
    genomes = []
    for k in range(9):
        genomes.append(
            Genome.from_texts(
                {
                    "type": f"+(image, {k / 9:.3f})",
                    "rotation": f"*(x, {1 + k})",
                    "size": f"+({0.3 + k / 30:.3f}, *(0.5, image))",
                    "x": f"+(x, *(0.01, sin(*({10 + k}, y))))",
                    "y": f"+(y, *(0.01, cos(*({10 + k}, x))))",
                },
                {"operator": "random", "parents": []},
            )
        )
    return Population(tuple(genomes), 0, 1)


def make_session(folder: Path, n: int) -> StudioSession:
    store = Store(folder)
    s = StudioSession.open(store, "bench", settings=StudioSettings(n=n, seed=1))
    store.add_generation(
        s.id, dense_population(), parent_id=None, choices={"operator": "bench"}, make_current=True
    )
    s.reload()
    return s


def logic_seconds(s: StudioSession, seed: int) -> tuple[float, int]:
    """Breed from parents 0 and 1, then make all (uncached) previews: seconds, mean object count."""
    start = time.perf_counter()
    s.toggle_parent(0)
    s.toggle_parent(1)
    s.breed(seed=seed)
    counts = [s.preview_path(i)[1]["count"] for i in range(len(s.population))]
    elapsed = time.perf_counter() - start
    s.goto(s.history()[1].id)  # back to the dense generation for the next repeat
    s.clear_selection()
    return elapsed, sum(counts) // len(counts)


def browser_seconds(folder: Path) -> tuple[float, float]:
    """In Debian's chromium: (seconds from clicking "next generation" to nine previews loaded,
    seconds for a checkbox click to show while previews render)."""
    from playwright.sync_api import sync_playwright

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST", "NICEGUI"))}
    log = open(folder / "server.log", "w")
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "assemblage",
            "studio",
            "--data",
            str(folder),
            "--session",
            "bench",
            "--port",
            str(port),
        ],
        stdout=log,
        stderr=subprocess.STDOUT,
        env=env,
    )
    try:
        for _ in range(300):
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.2)
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = b.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(f"http://127.0.0.1:{port}")
            loaded = (
                "() => [...Array(9).keys()].every(i => { "
                "const el = document.querySelector(`[data-testid=preview-${i}] img`); "
                "return el && el.src.includes('/files/') && el.complete && el.naturalWidth > 0; })"
            )
            page.wait_for_function(loaded, timeout=120_000)
            page.locator("[data-testid=preview-0]").click()
            page.locator("[data-testid=preview-1]").click()
            page.get_by_text("parents: 0, 1").wait_for()
            start = time.perf_counter()
            page.locator("[data-testid=next-generation]").click()
            page.get_by_text("generation 1").first.wait_for()
            click = time.perf_counter()
            page.locator("[data-testid=keep-4]").click()  # while the previews are still rendering
            page.get_by_text("keep: 4").wait_for()
            interaction = time.perf_counter() - click
            page.wait_for_function(loaded, timeout=120_000)
            shown = time.perf_counter() - start
            b.close()
        return shown, interaction
    finally:
        os.kill(proc.pid, signal.SIGTERM)
        proc.wait(timeout=30)
        log.close()


def main() -> list[Check]:
    checks: list[Check] = []
    rows = []
    for target, limit in TARGETS.items():
        n = int(round(target**0.5))
        folder = Path(tempfile.mkdtemp(prefix="assemblage-bench-studio-"))
        try:
            s = make_session(folder, n)
            for i in range(9):  # warm: the parents' previews are on screen before the click
                s.preview_path(i)
            runs = [logic_seconds(s, seed) for seed in range(3)]
            logic = median([t for t, _ in runs])
            count = runs[0][1]
            shown, interaction = (
                browser_seconds(folder) if Path(CHROMIUM).exists() else (float("nan"), float("nan"))
            )
            s.store.close()
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        rows.append(
            (
                f"~{target // 1000}k (n={n}, mean {count:,} objects)",
                f"{logic:.2f}",
                f"{shown:.2f}",
                f"{interaction:.2f}",
                f"{limit:.0f}",
            )
        )
        checks.append(
            Check(
                f"next generation → 9 previews shown in the browser, ~{target // 1000}k objects "
                f"each: {shown:.2f} s <= {limit:.0f} s",
                shown <= limit,
            )
        )
        checks.append(
            Check(
                f"a click while previews render shows in {interaction:.2f} s "
                "(< 0.5 s: never blocked)",
                interaction < 0.5,
            )
        )
    print(
        "Studio: from 'next generation' to all nine previews shown "
        "(breeding + assembling + previews)"
    )
    print(
        table(
            ("population", "logic median s", "browser s", "click during render s", "target s"),
            rows,
            left=1,
        )
    )
    for c in checks:
        print(c.line())
    return checks


if __name__ == "__main__":
    main()
