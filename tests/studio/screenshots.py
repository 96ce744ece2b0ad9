"""Screenshots of the studio in Debian's chromium at 1400×950 (and 1920×1080): the breeding
view, the lightbox, the history tree and a render in progress.

    PYTHONPATH=src .venv/bin/python -m tests.studio.screenshots out/shots [--docs]

`--docs` also writes the breeding view to docs/studio.png (the README shows it).
"""

from __future__ import annotations

import shutil
import signal
import sys
import tempfile
from pathlib import Path

from assemblage.store import Store
from assemblage.studio.session import StudioSession, StudioSettings
from tests.studio.test_e2e import CHROMIUM, FLAGS, Server, wait_for_previews


def main(out: Path, docs: bool = False) -> None:
    from playwright.sync_api import sync_playwright

    out.mkdir(parents=True, exist_ok=True)
    data = Path(tempfile.mkdtemp(prefix="assemblage-shots-"))
    store = Store(data)
    s = StudioSession.open(store, "studio", settings=StudioSettings(n=128, seed=5))
    for parents in ([1, 4], [0], [2, 3]):  # a little history with a branch
        for p in parents:
            s.set_parent(p)
        s.breed(seed=sum(parents))
    s.goto(s.history()[1].id)
    s.set_parent(6)
    s.breed(seed=99)
    store.close()
    server = Server(data, "studio").start()
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
            for w, h in ((1400, 950), (1920, 1080)):
                page = browser.new_page(viewport={"width": w, "height": h})
                page.goto(server.url)
                wait_for_previews(page, timeout=180_000)
                page.locator("[data-testid=parent-2]").click()
                page.locator("[data-testid=parent-5]").click()
                page.locator("[data-testid=keep-5]").click()
                page.locator("[data-testid=evolve-x]").click()
                page.wait_for_timeout(500)
                page.screenshot(path=str(out / f"breeding-{w}x{h}.png"))
                if w == 1400:
                    if docs:
                        shutil.copy(out / f"breeding-{w}x{h}.png", "docs/studio.png")
                    page.locator("[data-testid=preview-4]").click()
                    page.wait_for_selector("[data-testid=lightbox-image] img[data-large=final]")
                    page.wait_for_timeout(300)
                    page.screenshot(path=str(out / "lightbox.png"))
                    page.keyboard.press("Escape")
                    page.goto(server.url + "/history")
                    page.wait_for_function(
                        "() => [...document.querySelectorAll('[data-testid=history-node] img')]"
                        ".every(i => i.src.includes('/files/thumbs/') && i.naturalWidth > 0)",
                        timeout=180_000,
                    )
                    page.screenshot(path=str(out / "history.png"))
                    page.goto(server.url + "/individual/4")
                    page.locator("[data-testid=render-preset]").click()
                    page.get_by_text("screen (1920)", exact=True).click()
                    page.locator("[data-testid=render]").click()
                    page.wait_for_function(
                        "() => document.querySelector('[data-testid=render-status]')"
                        ".textContent.match(/slice [1-9]/)",
                        timeout=300_000,
                    )
                    page.wait_for_timeout(800)
                    page.screenshot(path=str(out / "render.png"))
                    page.locator("[data-testid=cancel]").click()
                page.close()
            browser.close()
    finally:
        server.kill(signal.SIGTERM)
        shutil.rmtree(data, ignore_errors=True)


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "out/shots"), "--docs" in sys.argv)
