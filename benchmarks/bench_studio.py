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


#: In every page the bench opens: the time of the newest pointerdown on each data-testid, and
#: `__when(predicate)`, a Promise of the page's clock (ms) at the first moment the predicate
#: holds (NaN after two minutes without), checked on every DOM change and image load (and every
#: 50 ms), so the bench times what
#: the page shows on the page's own clock instead of Playwright's polling and actionability
#: round trips (on a loaded machine 0.3–1 s of a click's "latency" was Playwright's).
PAGE_CLOCK = """
window.__downs = {};
document.addEventListener('pointerdown', (e) => {
  const el = e.target.closest && e.target.closest('[data-testid]');
  if (el) window.__downs[el.dataset.testid] = e.timeStamp;
}, true);
window.__when = (pred, limit = 120000) => new Promise((resolve) => {
  let over = false, obs = null, timer = null;
  const start = performance.now();
  const check = () => {
    if (over) return;
    let ok = false;
    try { ok = pred(); } catch (e) { ok = false; }
    const late = performance.now() - start > limit;  // never a hang: NaN after `limit` ms
    if (!ok && !late) return;
    over = true;
    const t = ok ? performance.now() : NaN;
    if (obs) obs.disconnect();
    clearInterval(timer);
    document.removeEventListener('load', check, true);
    resolve(t);
  };
  obs = new MutationObserver(check);
  obs.observe(document, {subtree: true, childList: true, attributes: true, characterData: true});
  document.addEventListener('load', check, true);
  timer = setInterval(check, 50);
  check();
});
"""


def new_page(browser, width: int = 1400, height: int = 950):
    page = browser.new_page(viewport={"width": width, "height": height})
    page.add_init_script(PAGE_CLOCK)
    return page


def timed(page, testid: str, predicate: str, action=None) -> tuple[float, float]:
    """Click `testid` (or run `action`) and wait until `predicate` (JS source of a function)
    holds: (seconds on the page's clock from the pointerdown on `testid` to the predicate,
    seconds Playwright took from the click call to seeing it)."""
    page.evaluate(f"() => {{ window.__done = window.__when({predicate}); }}")
    start = time.perf_counter()
    if action is None:
        page.locator(f"[data-testid={testid}]").click()
    else:
        action()
    done = page.evaluate("window.__done")
    outer = time.perf_counter() - start
    down = page.evaluate(f"window.__downs[{testid!r}]")
    return (done - down) / 1000.0, outer


def titled(generation: int, then: str) -> str:
    """JS predicate: the page's title says `generation` and `then` (a predicate) holds."""
    return (
        "() => { const t = document.querySelector('[data-testid=title]');"
        f" return !!t && t.textContent.trim() === 'generation {generation}' && ({then})(); }}"
    )


#: The nine previews shown: each card holds one image (a Quasar image keeps the one it showed
#: before, first, beside the new one until that has loaded: asking for the first image found
#: the old generation's, at once), a file of the store's, loaded.
LOADED = (
    "() => [...Array(9).keys()].every(i => { "
    "const all = document.querySelectorAll(`[data-testid=preview-${i}] img`); "
    "const el = all.length === 1 && all[0]; "
    "return el && el.src.includes('/files/') && el.complete && el.naturalWidth > 0; })"
)
LARGE = (  # a large view shown: its draft (drawn without antialiasing) or the view itself
    "() => { const i = document.querySelector('[data-testid=lightbox-image] img[data-large]');"
    " return i && i.complete && i.naturalWidth > 0; }"
)
#: the antialiased view (any large view but a draft)
LARGE_FINAL = LARGE.replace("[data-large]", "[data-large]:not([data-large=draft])")


def instrument_seconds(folder: Path) -> dict[str, float]:
    """In the browser, on the 120k session (page clock, from the pointerdown): the lightbox's
    large view (rendered, then cached), and undo of a breed back to the previous generation's
    nine previews; "… (playwright)" the same from Playwright's side."""
    from playwright.sync_api import sync_playwright

    server = StudioServer(folder)
    out = {}
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = new_page(b)
            page.goto(server.url)
            page.wait_for_function(LOADED, timeout=120_000)
            for key in ("lightbox", "lightbox cached"):
                page.evaluate(f"() => {{ window.__final = window.__when({LARGE_FINAL}); }}")
                out[key], out[f"{key} (playwright)"] = timed(page, "preview-4", LARGE)
                final = page.evaluate("window.__final")
                out[f"{key} antialiased"] = (
                    final - page.evaluate("window.__downs['preview-4']")
                ) / 1e3
                page.keyboard.press("Escape")
                page.locator("[data-testid=lightbox]").wait_for(state="hidden")
            page.locator("[data-testid=parent-0]").click()
            page.get_by_text("parents: 0 ").wait_for()
            page.locator("[data-testid=next-generation]").click()
            page.get_by_text("generation 1").first.wait_for()
            page.wait_for_function(LOADED, timeout=120_000)
            out["undo"], out["undo (playwright)"] = timed(page, "undo", titled(0, LOADED))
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


def browser_seconds(folder: Path) -> dict[str, float]:
    """In Debian's chromium, on the page's clock from the pointerdown: "shown", from clicking
    "next generation" to the nine new previews loaded; "click", from a click on a keep toggle
    while the previews render to the page showing it; "… (playwright)" the same from
    Playwright's side (its actionability checks and polling included)."""
    from playwright.sync_api import sync_playwright

    server = StudioServer(folder)
    try:
        with sync_playwright() as p:
            b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            page = new_page(b, 1400, 1000)
            page.goto(server.url)
            page.wait_for_function(LOADED, timeout=120_000)
            page.locator("[data-testid=parent-0]").click()
            page.locator("[data-testid=parent-1]").click()
            page.get_by_text("parents: 0, 1").wait_for()
            page.evaluate(f"() => {{ window.__nine = window.__when({titled(1, LOADED)}); }}")
            start = time.perf_counter()
            page.locator("[data-testid=next-generation]").click()
            page.get_by_text("generation 1").first.wait_for()
            click, click_outer = timed(  # while the previews are still rendering
                page,
                "keep-4",
                "() => (document.querySelector('[data-testid=chosen]') || {})"
                ".textContent?.includes('keep: 4')",
            )
            nine = page.evaluate("window.__nine")
            shown_outer = time.perf_counter() - start
            shown = (nine - page.evaluate("window.__downs['next-generation']")) / 1000.0
            b.close()
        return {
            "shown": shown,
            "click": click,
            "shown (playwright)": shown_outer,
            "click (playwright)": click_outer,
        }
    finally:
        server.stop()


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
            timing = browser_seconds(folder) if browser else {}
            shown, interaction = timing.get("shown", math.nan), timing.get("click", math.nan)
            outer = [timing.get(f"{k} (playwright)", math.nan) for k in ("shown", "click")]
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
                f"{shown:.2f} ({outer[0]:.2f})",
                f"{interaction:.2f} ({outer[1]:.2f})",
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
                "browser s (Breeder; playwright's)",
                "click during render s (playwright's)",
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
    print(
        "\nStudio as an instrument (browser seconds on the page's clock from the pointerdown, "
        "Playwright's round trip in brackets, unless noted)"
    )
    print(
        table(
            ("what", "seconds (playwright's)", "target s"),
            [
                (
                    "lightbox large view, 120k objects",
                    f"{extra.get('lightbox', nan):.2f} "
                    f"({extra.get('lightbox (playwright)', nan):.2f})",
                    f"{limit_large}",
                ),
                (
                    "lightbox: the antialiased view (after the draft)",
                    f"{extra.get('lightbox antialiased', nan):.2f}",
                    "—",
                ),
                (
                    "lightbox again (cached)",
                    f"{extra.get('lightbox cached', nan):.2f} "
                    f"({extra.get('lightbox cached (playwright)', nan):.2f})",
                    f"{limit_cached}",
                ),
                (
                    "undo → previous generation's 9 previews (drawn in place)",
                    f"{extra.get('undo', nan):.2f} ({extra.get('undo (playwright)', nan):.2f})",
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
