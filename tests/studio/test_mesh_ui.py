"""A mesh input in the studio, in Debian's chromium against the real server: its long
preparation shows progress and can be cancelled from the page (nothing changes), placement and
up axis are chosen on the setup page, and the comparison shows the model as the input."""

from __future__ import annotations

import signal
import time

import pytest

from assemblage.store import Store
from assemblage.studio.session import StudioSession
from tests.paths import MESHES
from tests.studio.test_e2e import CHROMIUM, Server, wait_for_previews

pytestmark = pytest.mark.skipif(
    not __import__("pathlib").Path(CHROMIUM).exists(),
    reason="Debian chromium is installed by scripts/setup.sh",
)

STATUS = "[data-testid=prepare-status]"


def status(page) -> str:
    return page.locator(STATUS).text_content() or ""


def choose(page, testid: str, label: str) -> None:
    page.locator(f"[data-testid={testid}]").click()
    page.get_by_role("option", name=label).click()


def test_mesh_preparation_progress_cancel_placement_and_the_model_compared(
    studio_data, browser, tmp_path, monkeypatch
):
    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))  # nothing prepared yet
    server = Server(studio_data, "e2e").start()
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 950})
        page.goto(server.url + "/setup")
        files = page.locator("[data-testid=upload-input] input[type=file]")
        files.set_input_files(str(MESHES / "hand_closed.obj"))  # tens of seconds to prepare
        page.wait_for_function(
            f"() => /preparing hand_closed.obj: .+\\(\\d+%\\)/"
            f".test(document.querySelector('{STATUS}').textContent)",
            timeout=120_000,
        )
        assert page.locator("[data-testid=prepare-progress]").is_visible()
        page.locator("[data-testid=prepare-cancel]").click()
        page.get_by_text("cancelled; nothing changed").wait_for(timeout=60_000)
        assert "hand_closed" not in page.locator("[data-testid=input-name]").text_content()

        files.set_input_files(str(MESHES / "spot_control_mesh.obj"))  # small: prepared quickly
        page.get_by_text("spot_control_mesh.obj").first.wait_for(timeout=120_000)
        page.wait_for_function(
            "() => document.querySelector('[data-testid=input-name]')"
            ".textContent.includes('spot_control_mesh.obj')",
            timeout=120_000,
        )
        choose(page, "setting-placement", "cylindrical: angle × height")
        page.get_by_text("preparing cylindrical placement: ready").wait_for(timeout=120_000)
        choose(page, "setting-up", "z (scans, CAD)")
        page.get_by_text("preparing cylindrical placement: ready").wait_for(timeout=120_000)
        page.wait_for_function(
            f"() => document.querySelector('{STATUS}').textContent.endsWith('ready')"
        )
        # "ready" was on screen already from the placement: wait for the up axis to land.
        store = Store(studio_data)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            s = StudioSession(store, "e2e")
            if (s.settings.placement, s.settings.up) == ("cylindrical", "z"):
                break
            time.sleep(0.2)
        assert (s.settings.placement, s.settings.up) == ("cylindrical", "z")
        assert s.input_name == "spot_control_mesh.obj" and s.canvas().placement == "cylindrical"
        store.close()

        page.goto(server.url + "/")
        wait_for_previews(page, 120_000)
        page.locator("[data-testid=parent-0]").click()
        page.locator("[data-testid=parent-1]").click()
        page.locator("[data-testid=compare]").click()
        shown = page.locator("[data-testid=compare-input] img")
        shown.wait_for(timeout=60_000)
        page.wait_for_function(
            "() => { const i = document.querySelector('[data-testid=compare-input] img');"
            " return i && i.src.includes('/files/views/') && i.complete && i.naturalWidth > 0; }",
            timeout=60_000,
        )
        page.screenshot(path=str(tmp_path / "compare-mesh.png"))
    finally:
        server.kill(signal.SIGTERM)
