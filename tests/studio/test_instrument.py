"""The studio as an artist's instrument, in Debian's chromium against the real server process:
previews that fit the window, the lightbox, toggles and keys, comparison, backgrounds, the history
tree, undo, renders that persist and resume, stable downloads, friendly error pages, uploads."""

from __future__ import annotations

import io
import signal
import urllib.error
import urllib.request

import pytest
from PIL import Image

from assemblage.store import Store
from assemblage.studio.session import StudioSession
from tests.studio.test_e2e import CHROMIUM, Server, wait_for_previews

pytestmark = pytest.mark.skipif(
    not __import__("pathlib").Path(CHROMIUM).exists(),
    reason="Debian chromium is installed by scripts/setup.sh",
)


def fetch(url: str) -> tuple[int, bytes, str]:
    try:
        with urllib.request.urlopen(url, timeout=120) as r:
            return r.status, r.read(), r.headers.get("content-type", "")
    except urllib.error.HTTPError as e:
        return e.code, e.read(), e.headers.get("content-type", "")


def chosen(page) -> str:
    return page.locator("[data-testid=chosen]").text_content()


@pytest.fixture
def server(studio_data):
    s = Server(studio_data, "e2e").start()
    yield s
    s.kill(signal.SIGTERM)


def test_previews_fit_and_the_lightbox_toggles_keys_and_comparison(server, browser):
    for w, h in ((1400, 950), (1920, 1080)):
        page = browser.new_page(viewport={"width": w, "height": h})
        page.goto(server.url)
        wait_for_previews(page)
        for i in range(9):  # all nine previews and their toggles are visible without scrolling
            for testid in (f"preview-{i}", f"parent-{i}", f"keep-{i}"):
                box = page.locator(f"[data-testid={testid}]").bounding_box()
                assert box["y"] >= 0 and box["y"] + box["height"] <= h, (w, h, testid, box)
                assert box["x"] + box["width"] <= w
        assert page.evaluate("document.scrollingElement.scrollHeight") <= h + 1
        # the utility classes are styled by UnoCSS (the Tailwind play script, which scanned the
        # page again on every change, is not loaded): sizes, gaps and colours as Tailwind's
        styled = page.evaluate(
            "() => { const s = (q) => getComputedStyle(document.querySelector(q));"
            " return [s('[data-testid=title]').fontSize, s('[data-testid=stats-0]').fontSize,"
            " s('[data-testid=card-0]').paddingTop, s('.q-header').backgroundColor,"
            " !!document.querySelector('script[src*=tailwindcss]')]; }"
        )
        assert styled[:3] == ["18px", "12px", "4px"], styled
        assert styled[3] not in ("", "rgba(0, 0, 0, 0)") and not styled[4], styled
        page.close()

    page = browser.new_page(viewport={"width": 1400, "height": 950})
    page.goto(server.url)
    wait_for_previews(page)
    page.locator("[data-testid=preview-3]").click()  # opens the lightbox, does not pick
    lightbox = page.locator("[data-testid=lightbox]")
    lightbox.wait_for()
    page.wait_for_selector("[data-testid=lightbox-image] img[data-large]", timeout=60_000)
    page.wait_for_function(  # the draft first (no antialiasing), then the view itself
        "() => { const i = document.querySelector("
        "'[data-testid=lightbox-image] img[data-large=final]');"
        " return i && i.complete && i.naturalWidth > 0; }",
        timeout=60_000,
    )
    size = page.evaluate(
        "() => { const i = document.querySelector('[data-testid=lightbox-image] img');"
        " return [i.naturalWidth, i.naturalHeight]; }"
    )
    assert size == [1280, 960]
    assert chosen(page).startswith("parents: — ")
    image = page.locator("[data-testid=lightbox-image]")
    image.hover()
    page.mouse.wheel(0, -300)
    page.wait_for_function(
        "() => parseFloat(document.querySelector('[data-testid=lightbox-image]').dataset.zoom) > 1"
    )
    before = page.evaluate(
        "document.querySelector('[data-testid=lightbox-image] img').style.transform"
    )
    box = image.bounding_box()
    page.mouse.move(box["x"] + 200, box["y"] + 200)
    page.mouse.down()
    page.mouse.move(box["x"] + 320, box["y"] + 260, steps=4)
    page.mouse.up()
    after = page.evaluate(
        "document.querySelector('[data-testid=lightbox-image] img').style.transform"
    )
    assert after != before and "translate(" in after  # panned
    page.locator("[data-testid=lightbox-parent]").click()  # a parent from the lightbox
    page.get_by_text("parents: 3 ").wait_for()
    page.keyboard.press("Escape")
    lightbox.wait_for(state="hidden")

    page.keyboard.press("Digit3")  # key 3 toggles individual #2 (keys are 1-based)
    page.get_by_text("parents: 2, 3 ").wait_for()
    page.keyboard.press("Shift+Digit5")  # shift: keep
    page.get_by_text("parents: 2, 3 · keep: 4").wait_for()
    page.locator("[data-testid=parent-0]").click()  # the explicit toggle beside the preview
    page.get_by_text("parents: 0, 2, 3 · keep: 4").wait_for()

    page.locator("[data-testid=compare]").click()
    page.locator("[data-testid=comparison]").wait_for()
    for i in (0, 2, 3):
        page.locator(f"[data-testid=compare-{i}]").wait_for()
    page.locator("[data-testid=compare-input]").wait_for()
    page.wait_for_function(
        "() => [...document.querySelectorAll('[data-testid^=compare-] img')]"
        ".filter(i => i.src.includes('/files/large/')).length === 3",
        timeout=60_000,
    )
    page.keyboard.press("Escape")

    old = page.locator("[data-testid=preview-0] img").first.get_attribute("src")
    page.locator("[data-testid=background]").click()
    page.get_by_role("option", name="white").click()
    page.wait_for_function(
        f"() => {{ const i = document.querySelector('[data-testid=preview-0] img');"
        f" return i && i.src.includes('/files/') && !i.src.endsWith('{old[-30:]}'); }}",
        timeout=60_000,
    )
    wait_for_previews(page)
    src = page.locator("[data-testid=preview-0] img").first.get_attribute("src")
    status, data, _ = fetch(server.url + src)
    assert status == 200 and Image.open(io.BytesIO(data)).convert("RGB").getpixel((0, 0)) == (
        255,
        255,
        255,
    )
    assert chosen(page).startswith("parents: 0, 2, 3")  # a setting does not lose the choices


def test_history_tree_undo_and_a_fresh_start_on_return(server, browser):
    page = browser.new_page(viewport={"width": 1400, "height": 950})
    page.goto(server.url)
    wait_for_previews(page)
    first = page.locator("[data-testid=preview-0] img").first.get_attribute("src")
    page.locator("[data-testid=parent-1]").click()
    page.locator("[data-testid=parent-4]").click()
    page.locator("[data-testid=evolve-x]").click()  # lock x for this generation
    page.get_by_text("locked this generation: x-position").wait_for()
    page.get_by_text("parents: 1, 4 ").wait_for()
    page.locator("[data-testid=next-generation]").click()
    page.get_by_text("generation 1").first.wait_for()
    page.get_by_text("all chromosomes evolve").wait_for()  # locks were for that generation
    wait_for_previews(page)

    page.locator("[data-testid=undo]").click()  # undo the breed
    page.get_by_text("generation 0").first.wait_for()
    page.get_by_text("parents: 1, 4 ").wait_for()  # with its selection
    wait_for_previews(page)
    assert page.locator("[data-testid=preview-0] img").first.get_attribute("src") == first
    page.locator("[data-testid=parent-7]").click()
    page.get_by_text("parents: 1, 4, 7").wait_for()
    page.locator("[data-testid=undo]").click()  # undo the last selection change
    page.get_by_text("parents: 1, 4 ").wait_for()

    page.locator("[data-testid=next-generation]").click()  # a second child of generation 0
    page.get_by_text("generation 1").first.wait_for()
    page.goto(server.url + "/history")
    nodes = page.locator("[data-testid=history-node]")
    nodes.first.wait_for()
    assert nodes.count() == 3
    page.locator("[data-testid=branch-point]").wait_for()  # generation 0 has two branches
    page.wait_for_function(
        "() => [...document.querySelectorAll('[data-testid=history-node] img')]"
        ".every(i => i.src.includes('/files/thumbs/'))",
        timeout=60_000,
    )
    store = Store(server.data)
    s = StudioSession(store, "e2e")
    root, undone, current = (g.id for g in s.history())
    store.close()
    page.locator(f"[data-testid=history-node][data-generation='{root}']").click()
    page.get_by_text("generation 0").first.wait_for()
    page.get_by_text("parents: — · keep: —").wait_for()  # a fresh start
    page.locator("[data-testid=chosen-then-1]").wait_for()  # the old choices, shown
    page.locator("[data-testid=chosen-then-4]").wait_for()

    page.goto(server.url + "/history")
    page.locator(f"[data-testid=delete-branch-{undone}]").click()
    page.locator("[data-testid=confirm-delete]").click()
    page.wait_for_function(
        "() => document.querySelectorAll('[data-testid=history-node]').length === 2"
    )
    gens = [
        int(page.locator("[data-testid=history-node]").nth(k).get_attribute("data-generation"))
        for k in range(2)
    ]
    assert gens == [root, current]


def test_renders_persist_across_reloads_tabs_and_restarts(studio_data, browser):
    server = Server(studio_data, "e2e").start()
    page = browser.new_page(viewport={"width": 1400, "height": 950})
    try:
        page.goto(server.url + "/individual/2")
        assert page.locator("input[data-testid=render-width]").input_value() == "1280"
        assert page.locator("input[data-testid=render-height]").input_value() == "1280"
        page.locator("input[data-testid=render-width]").fill("640")
        page.locator("input[data-testid=render-height]").fill("4096")
        page.locator("[data-testid=render]").click()
        page.wait_for_function(
            "() => /slice [1-6] of 8/.test(document.querySelector("
            "'[data-testid=render-status]').textContent)",
            timeout=120_000,
        )
        first = page.locator("[data-testid=render-image] img").first.get_attribute("src")
        page.reload()  # the render is still there, with its progress
        page.wait_for_function(
            "() => /slice [1-8] of 8|done/.test(document.querySelector("
            "'[data-testid=render-status]').textContent)"
        )
        other = browser.new_page()
        other.goto(server.url + "/individual/2")
        other.wait_for_function(
            "() => /slice|done/.test(document.querySelector("
            "'[data-testid=render-status]').textContent)"
        )
        other.close()
        page.wait_for_function(
            f"() => {{ const i = document.querySelector('[data-testid=render-image] img');"
            f" return i && i.src !== '{first}'; }}",
            timeout=120_000,
        )  # the progressive image moved on
        value = float(page.locator("[data-testid=render-progress]").get_attribute("aria-valuenow"))
        assert value > 0
    finally:
        server.kill(signal.SIGKILL)  # the studio stops mid-render
    store = Store(studio_data)
    (r,) = store.renders(StudioSession(store, "e2e").id)
    store.close()
    if r["status"] == "done":
        pytest.skip("the render finished before the studio was stopped")
    done_before = len(r["done"])

    again = Server(studio_data, "e2e").start()
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 950})
        page.goto(again.url + "/individual/2")
        page.get_by_text("interrupted at").wait_for()
        page.locator("[data-testid=resume]").click()
        page.wait_for_function(
            "() => document.querySelector('[data-testid=render-status]')"
            ".textContent.startsWith('done')",
            timeout=300_000,
        )
        assert float(
            page.locator("[data-testid=render-progress]").get_attribute("aria-valuenow")
        ) == pytest.approx(1.0)
        full = page.locator("[data-testid=render-full]").get_attribute("href")
        download = page.locator("[data-testid=render-download]").get_attribute("href")
        for _ in range(2):  # stable URLs: fetched any number of times
            for url in (full, download):
                status_code, data, _ = fetch(again.url + url)
                assert status_code == 200 and Image.open(io.BytesIO(data)).size == (640, 4096)
        store = Store(studio_data)
        (r,) = store.renders(StudioSession(store, "e2e").id)
        store.close()
        assert r["status"] == "done" and len(r["done"]) == 8 and done_before >= 1
    finally:
        again.kill(signal.SIGTERM)


def test_downloads_error_pages_and_uploads(server, browser):
    page = browser.new_page(viewport={"width": 1400, "height": 950})
    page.goto(server.url + "/individual/0")
    link = page.locator("[data-testid=download-png]")
    assert "large preview 1280×960" in link.text_content()
    href = link.get_attribute("href")
    for _ in range(2):  # the same URL works every time
        status, data, _ = fetch(server.url + href)
        assert status == 200 and Image.open(io.BytesIO(data)).size == (1280, 960)
    status, data, _ = fetch(
        server.url + page.locator("[data-testid=download-json]").get_attribute("href")
    )
    assert status == 200 and b"assemblage-genome/1" in data
    status, data, _ = fetch(
        server.url + page.locator("[data-testid=download-gif]").get_attribute("href")
    )
    with Image.open(io.BytesIO(data)) as gif:
        assert status == 200 and gif.n_frames == 60 and gif.size == (640, 480)

    page.goto(server.url + "/individual/abc")  # was FastAPI's raw 422 JSON
    page.locator("[data-testid=not-found]").wait_for()
    assert "has no individual abc" in page.content()
    status, data, kind = fetch(server.url + "/no/such/page")
    assert status == 404 and "text/html" in kind

    page.goto(server.url + "/setup")
    page.locator("[data-testid=swatch-0]").wait_for()  # colour swatches beside the pickers
    for key in ("n", "population"):  # labels are not cut
        label = page.locator(f"label:has([data-testid=setting-{key}]) .q-field__label")
        assert label.evaluate("e => e.scrollWidth <= e.clientWidth + 1")
    page.locator("[data-testid=upload-input] input[type=file]").set_input_files(
        files=[{"name": "broken.png", "mimeType": "image/png", "buffer": b"not an image"}]
    )
    page.get_by_text("broken.png").first.wait_for()
    page.get_by_text("not a readable image").wait_for()
    page.wait_for_function(
        "() => document.querySelectorAll('[data-testid=upload-input] .q-uploader__file')"
        ".length === 0",
        timeout=10_000,
    )  # the widget is reset, not showing the refused file as uploaded
