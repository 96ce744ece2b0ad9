"""The breeding page's Breeder controls in Debian's chromium against the real server process:
strength and "suggest" reach what is bred, the "short" notice, paper mode, and undo to the
previous generation's nine previews without a page load."""

from __future__ import annotations

import signal
import time

import pytest

from assemblage.store import Store
from assemblage.studio.session import StudioSession, StudioSettings
from tests.studio.test_e2e import CHROMIUM, Server, wait_for_previews

pytestmark = pytest.mark.skipif(
    not __import__("pathlib").Path(CHROMIUM).exists(),
    reason="Debian chromium is installed by scripts/setup.sh",
)


def settings_of(folder) -> StudioSettings:
    store = Store(folder)
    try:
        return StudioSession(store, "e2e").settings
    finally:
        store.close()


@pytest.fixture
def server(studio_data):
    s = Server(studio_data, "e2e").start()
    yield s
    s.kill(signal.SIGTERM)


def test_strength_and_suggest_steer_the_next_generation_and_undo_stays_on_the_page(
    server, browser, studio_data
):
    page = browser.new_page(viewport={"width": 1400, "height": 950})
    page.goto(server.url)
    wait_for_previews(page)
    status = page.locator("[data-testid=suggest-status]")
    assert "(0 so far)" in status.text_content()
    assert page.locator("[data-testid=short-notice]").count() == 0
    box = page.locator("[data-testid=strength]").bounding_box()
    page.mouse.click(box["x"] + box["width"] - 1, box["y"] + box["height"] / 2)  # wild
    deadline = time.monotonic() + 10
    while settings_of(studio_data).strength != 1.0 and time.monotonic() < deadline:
        time.sleep(0.2)
    assert settings_of(studio_data).strength == 1.0
    page.locator("[data-testid=suggest]").click()
    page.get_by_text("off: the nine spread out").wait_for()
    assert settings_of(studio_data).suggest is False

    first = page.locator("[data-testid=preview-0] img").first.get_attribute("src")
    page.locator("[data-testid=parent-2]").click()
    page.get_by_text("parents: 2 ").wait_for()
    page.locator("[data-testid=next-generation]").click()
    page.get_by_text("generation 1").first.wait_for()
    wait_for_previews(page)
    store = Store(studio_data)
    s = StudioSession(store, "e2e")
    assert s.settings.breeding().strength == 1.0 and not s.settings.breeding().learning
    assert s.report()["screened"] > 0 and len(s.population) == 9
    store.close()

    page.evaluate("window.notReloaded = true")
    page.evaluate("window.slider = document.querySelector('[data-testid=strength]')")
    page.locator("[data-testid=undo]").click()
    page.get_by_text("generation 0").first.wait_for()
    wait_for_previews(page)
    assert page.evaluate("window.notReloaded === true")  # drawn again in place, no page load
    # controls that look the same are kept, not drawn again (new sliders kept the browser busy)
    assert page.evaluate("document.querySelector('[data-testid=strength]') === window.slider")
    assert "off: the nine spread out" in status.text_content()
    assert page.locator("[data-testid=preview-0] img").first.get_attribute("src") == first
    page.get_by_text("parents: 2 ").wait_for()  # with its selection
    page.close()


def test_the_short_notice_shows_when_screening_finds_too_few(tmp_path, browser):
    store = Store(tmp_path)
    StudioSession.open(
        store,
        "e2e",
        settings=StudioSettings(n=32, seed=11, preview=(160, 120), min_coverage=0.95),
    )
    store.close()
    server = Server(tmp_path, "e2e").start()
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 950})
        page.goto(server.url)
        wait_for_previews(page)  # never a failure or a hang: the best available are shown
        notice = page.locator("[data-testid=short-notice]")
        notice.wait_for()
        assert "passed screening" in notice.text_content()
        page.locator("[data-testid=parent-0]").click()
        page.get_by_text("parents: 0 ").wait_for()
        page.locator("[data-testid=next-generation]").click()
        page.get_by_text("generation 1").first.wait_for()
        wait_for_previews(page)
        page.locator("[data-testid=short-notice]").wait_for()
        page.close()
    finally:
        server.kill(signal.SIGTERM)


def test_paper_mode_in_settings(server, browser, studio_data):
    page = browser.new_page(viewport={"width": 1400, "height": 950})
    page.goto(server.url + "/setup")
    page.locator("[data-testid=setting-pool]").fill("18")
    page.locator("[data-testid=setting-paper]").click()
    page.get_by_text("save settings").click()
    page.get_by_text("settings saved").wait_for()
    st = settings_of(studio_data)
    assert st.paper and st.pool == 18
    page.goto(server.url)
    wait_for_previews(page)
    page.locator("[data-testid=paper-mode]").wait_for()
    assert page.locator("[data-testid=strength]").count() == 0
    page.close()
