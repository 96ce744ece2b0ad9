"""Studio benchmarks in Debian's chromium against the real server: "next generation" to nine
previews shown at ~30k, ~120k and a million objects each (the Breeder, and the paper's scheme
beside it), the lightbox's large view, undo
to the previous generation (drawn in place), the history tree of 50 generations with thumbnails,
and a 60-frame turntable."""

from __future__ import annotations

import math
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
#: objects per preview -> seconds: issue 13 (30k, 120k) and issue 17 (n = 1024, a million).
TARGETS = {30_000: 2.0, 120_000: 5.0, 1_048_576: 5.0}
LIGHTBOX = (1.5, 0.3)  # seconds: a large view of 120k objects rendered, and cached
UNDO = 0.5  # seconds: undo to the previous generation's nine (cached) previews
HISTORY = (50, 1.5)  # generations, seconds for the tree with thumbnails
TURNTABLE = (60, (640, 480), 30_000, 20.0)  # frames, size, objects, seconds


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
    """Breed from parents 0 and 1 (with the session's breeding settings: the Breeder, or the
    paper's scheme), then make all (uncached) previews: seconds, mean object count."""
    start = time.perf_counter()
    s.toggle_parent(0)
    s.toggle_parent(1)
    s.breed(seed=seed)
    counts = [s.preview_path(i)[1]["count"] for i in range(len(s.population))]
    elapsed = time.perf_counter() - start
    s.goto(s.history()[1].id)  # back to the dense generation for the next repeat
    s.clear_selection()
    return elapsed, sum(counts) // len(counts)


class StudioServer:
    """`assemblage studio` on a store folder, as a child process on a free port."""

    def __init__(self, folder: Path, session: str = "bench"):
        with socket.socket() as sock:
            sock.bind(("127.0.0.1", 0))
            self.port = sock.getsockname()[1]
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST", "NICEGUI"))}
        self.log = open(folder / f"server-{self.port}.log", "w")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "assemblage", "studio", "--data", str(folder)]
            + ["--session", session, "--port", str(self.port)],
            stdout=self.log,
            stderr=subprocess.STDOUT,
            env=env,
        )
        for _ in range(300):
            try:
                socket.create_connection(("127.0.0.1", self.port), timeout=0.2).close()
                break
            except OSError:
                time.sleep(0.2)
        self.url = f"http://127.0.0.1:{self.port}"

    def stop(self) -> None:
        os.kill(self.proc.pid, signal.SIGTERM)
        self.proc.wait(timeout=30)
        self.log.close()


LOADED = (
    "() => [...Array(9).keys()].every(i => { "
    "const el = document.querySelector(`[data-testid=preview-${i}] img`); "
    "return el && el.src.includes('/files/') && el.complete && el.naturalWidth > 0; })"
)
LARGE = (
    "() => { const i = document.querySelector('[data-testid=lightbox-image] img[data-large]');"
    " return i && i.complete && i.naturalWidth > 0; }"
)


def instrument_seconds(folder: Path) -> dict[str, float]:
    """In the browser, on the 120k session: the lightbox's large view (rendered, then cached),
    and undo of a breed back to the previous generation's nine previews."""
    from playwright.sync_api import sync_playwright

    server = StudioServer(folder)
    out = {}
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = b.new_page(viewport={"width": 1400, "height": 950})
            page.goto(server.url)
            page.wait_for_function(LOADED, timeout=120_000)
            for key, index in (("lightbox", 4), ("lightbox cached", 4)):
                start = time.perf_counter()
                page.locator(f"[data-testid=preview-{index}]").click()
                page.wait_for_function(LARGE, timeout=60_000)
                out[key] = time.perf_counter() - start
                page.keyboard.press("Escape")
                page.locator("[data-testid=lightbox]").wait_for(state="hidden")
            page.locator("[data-testid=parent-0]").click()
            page.get_by_text("parents: 0 ").wait_for()
            page.locator("[data-testid=next-generation]").click()
            page.get_by_text("generation 1").first.wait_for()
            page.wait_for_function(LOADED, timeout=120_000)
            start = time.perf_counter()
            page.locator("[data-testid=undo]").click()
            page.get_by_text("generation 0").first.wait_for()
            page.wait_for_function(LOADED, timeout=60_000)
            out["undo"] = time.perf_counter() - start
            start = time.perf_counter()  # the same nine by a page load, as undo did before
            page.reload()
            page.get_by_text("generation 0").first.wait_for()
            page.wait_for_function(LOADED, timeout=60_000)
            out["reload"] = time.perf_counter() - start
            b.close()
    finally:
        server.stop()
    return out


def history_seconds(count: int) -> tuple[float, float]:
    """Seconds for the history tree of `count` generations (with a branch) to show every
    thumbnail in the browser: a first visit (previews cached, thumbnails composed) and again."""
    from playwright.sync_api import sync_playwright

    folder = Path(tempfile.mkdtemp(prefix="assemblage-bench-history-"))
    try:
        store = Store(folder)
        s = StudioSession.open(
            store, "bench", settings=StudioSettings(n=32, seed=1, preview=(160, 120))
        )
        for k in range(count - 1):
            if k == count // 2:
                s.goto(s.history()[k // 2].id)  # a branch point half-way
            s.set_parent(k % 9)
            s.breed(seed=k)
        for g in s.history():  # the previews are on disk, as after breeding in the studio
            population = store.population(g.id)
            for i in range(len(population)):
                s.preview_path(i, population)
        store.close()
        server = StudioServer(folder)
        shown = (
            f"() => {{ const i = [...document.querySelectorAll('[data-testid=history-node] img')];"
            f" return i.length === {count} && i.every(x => x.src.includes('/files/thumbs/')"
            " && x.complete && x.naturalWidth > 0); }"
        )
        times = []
        try:
            with sync_playwright() as p:
                b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
                page = b.new_page(viewport={"width": 1400, "height": 950})
                for _ in range(2):
                    start = time.perf_counter()
                    page.goto(server.url + "/history")
                    page.wait_for_function(shown, timeout=120_000)
                    times.append(time.perf_counter() - start)
                b.close()
        finally:
            server.stop()
        return times[0], times[1]
    finally:
        shutil.rmtree(folder, ignore_errors=True)


def turntable_seconds(s: StudioSession) -> tuple[float, int]:
    frames, size, _, _ = TURNTABLE
    start = time.perf_counter()
    s.turntable(0, frames=frames, size=size)
    return time.perf_counter() - start, s.assemblage(0).count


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
            page.locator("[data-testid=parent-0]").click()
            page.locator("[data-testid=parent-1]").click()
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
    extra: dict[str, float] = {}
    browser = Path(CHROMIUM).exists()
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
            s.update_settings(paper=True)  # the paper's scheme, side by side with the Breeder
            paper = median([logic_seconds(s, 10 + seed)[0] for seed in range(3)])
            s.update_settings(paper=False)
            shown, interaction = browser_seconds(folder) if browser else (math.nan, math.nan)
            if target == TURNTABLE[2]:
                extra["turntable"], extra["turntable objects"] = turntable_seconds(s)
            if target == 120_000 and browser:
                s.goto(s.history()[1].id)  # the dense generation, nothing chosen
                extra.update(instrument_seconds(folder))
            s.store.close()
        finally:
            shutil.rmtree(folder, ignore_errors=True)
        rows.append(
            (
                f"~{target // 1000}k (n={n}, mean {count:,} objects)",
                f"{logic:.2f}",
                f"{paper:.2f}",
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
        "(breeding with the Breeder — screening, pool — or the paper's scheme, + assembling + "
        "previews)"
    )
    print(
        table(
            (
                "population",
                "Breeder logic median s",
                "paper mode logic s",
                "browser s (Breeder)",
                "click during render s",
                "target s",
            ),
            rows,
            left=1,
        )
    )
    if browser:
        extra["history first"], extra["history"] = history_seconds(HISTORY[0])
    nan = math.nan
    limit_large, limit_cached = LIGHTBOX
    print("\nStudio as an instrument (browser seconds unless noted)")
    print(
        table(
            ("what", "seconds", "target s"),
            [
                (
                    "lightbox large view, 120k objects",
                    f"{extra.get('lightbox', nan):.2f}",
                    f"{limit_large}",
                ),
                (
                    "lightbox again (cached)",
                    f"{extra.get('lightbox cached', nan):.2f}",
                    f"{limit_cached}",
                ),
                (
                    "undo → previous generation's 9 previews (drawn in place)",
                    f"{extra.get('undo', nan):.2f}",
                    f"{UNDO}",
                ),
                (
                    "the same 9 by a page load (how undo showed them before)",
                    f"{extra.get('reload', nan):.2f}",
                    "—",
                ),
                (
                    f"history tree, {HISTORY[0]} generations, first visit",
                    f"{extra.get('history first', nan):.2f}",
                    "—",
                ),
                (
                    f"history tree, {HISTORY[0]} generations",
                    f"{extra.get('history', nan):.2f}",
                    f"{HISTORY[1]}",
                ),
                (
                    f"turntable {TURNTABLE[0]} frames {TURNTABLE[1][0]}×{TURNTABLE[1][1]}, "
                    f"{int(extra.get('turntable objects', 0)):,} objects (logic)",
                    f"{extra.get('turntable', nan):.2f}",
                    f"{TURNTABLE[3]:.0f}",
                ),
            ],
            left=1,
        )
    )
    for label, key, limit in (
        ("lightbox large view of 120k objects", "lightbox", limit_large),
        ("lightbox cached large view", "lightbox cached", limit_cached),
        ("undo to the previous generation's nine previews", "undo", UNDO),
        (f"history tree of {HISTORY[0]} generations with thumbnails", "history", HISTORY[1]),
        (f"{TURNTABLE[0]}-frame turntable of ~30k objects", "turntable", TURNTABLE[3]),
    ):
        value = extra.get(key, nan)
        checks.append(Check(f"{label}: {value:.2f} s <= {limit} s", value <= limit))
    for c in checks:
        print(c.line())
    return checks


if __name__ == "__main__":
    main()
