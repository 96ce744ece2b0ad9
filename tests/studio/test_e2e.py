"""End to end in a real headless browser (Debian's chromium through Playwright) against the real
server process: breed, open an individual, reload, and survive a SIGKILL."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from assemblage.store import Store
from assemblage.studio.session import StudioSession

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

pytestmark = pytest.mark.skipif(
    not Path(CHROMIUM).exists(), reason="Debian chromium is installed by scripts/setup.sh"
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """`assemblage studio` as a child process on a free port of 127.0.0.1."""

    def __init__(self, data: Path, session: str):
        self.data, self.session = data, session
        self.port = free_port()
        self.proc: subprocess.Popen | None = None

    def start(self) -> Server:
        exe = [
            sys.executable,
            "-m",
            "assemblage",
            "studio",
            "--data",
            str(self.data),
            "--session",
            self.session,
            "--port",
            str(self.port),
        ]
        self.log = open(self.data / f"server-{time.time_ns()}.log", "w")
        # NiceGUI treats a process with PYTEST_* variables as its own screen test: drop them.
        env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTEST", "NICEGUI"))}
        self.proc = subprocess.Popen(
            exe, stdout=self.log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, env=env
        )
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"studio exited: {Path(self.log.name).read_text()[-2000:]}")
            try:
                with socket.create_connection(("127.0.0.1", self.port), timeout=0.5):
                    return self
            except OSError:
                time.sleep(0.2)
        raise RuntimeError("studio did not start within 60 s")

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def kill(self, sig=signal.SIGKILL) -> None:
        if self.proc is not None and self.proc.poll() is None:
            os.kill(self.proc.pid, sig)
            self.proc.wait(timeout=30)
        self.log.close()


def wait_for_previews(page, timeout=60_000):
    for i in range(9):
        page.wait_for_function(
            f"() => {{ const el = document.querySelector('[data-testid=preview-{i}] img');"
            " return el && el.src.includes('/files/'); }",
            timeout=timeout,
        )
        page.wait_for_function(
            f"() => document.querySelector('[data-testid=stats-{i}]')"
            ".textContent.includes('objects')",
            timeout=timeout,
        )


def preview_sources(page) -> list[str]:
    return [
        page.locator(f"[data-testid=preview-{i}] img").first.get_attribute("src") for i in range(9)
    ]


def test_breed_open_reload(studio_data, browser):
    server = Server(studio_data, "e2e").start()
    try:
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.goto(server.url)
        page.get_by_text("generation 0").first.wait_for()
        wait_for_previews(page)
        first = preview_sources(page)
        page.locator("[data-testid=parent-2]").click()
        page.locator("[data-testid=parent-5]").click()
        page.get_by_text("parents: 2, 5").wait_for()
        page.locator("[data-testid=next-generation]").click()
        page.get_by_text("generation 1").first.wait_for()
        wait_for_previews(page)
        second = preview_sources(page)
        assert len(set(second)) == 9 and second != first
        stats = [page.locator(f"[data-testid=stats-{i}]").text_content() for i in range(9)]

        page.locator("[data-testid=open-4]").click()
        page.wait_for_url("**/individual/4")
        page.get_by_text("function visualiser").wait_for()
        page.wait_for_function(
            "() => document.querySelector('[data-testid=sheet] img').src.includes('/files/')",
            timeout=60_000,
        )
        assert (
            "crossover" in page.content() or "mutation" in page.content()
        )  # the lineage shows the operator

        page.goto(server.url)
        page.get_by_text("generation 1").first.wait_for()
        wait_for_previews(page)
        assert preview_sources(page) == second  # the same generation after a reload
        assert [page.locator(f"[data-testid=stats-{i}]").text_content() for i in range(9)] == stats
        page.locator("[data-testid=keep-7]").click()
        page.get_by_text("keep: 7").wait_for()
        page.reload()
        page.get_by_text("parents: — · keep: 7").wait_for()  # the selection survived the reload
    finally:
        server.kill(signal.SIGTERM)


def test_sigkill_right_after_breeding_loses_nothing(studio_data, browser):
    server = Server(studio_data, "e2e").start()
    try:
        page = browser.new_page()
        page.goto(server.url)
        page.get_by_text("generation 0").first.wait_for()
        page.locator("[data-testid=parent-1]").click()
        page.locator("[data-testid=parent-3]").click()
        page.locator("[data-testid=keep-3]").click()
        page.get_by_text("parents: 1, 3 · keep: 3").wait_for()
        page.locator("[data-testid=next-generation]").click()
        page.get_by_text("generation 1").first.wait_for()
        page.locator("[data-testid=parent-6]").click()
        page.get_by_text("parents: 6").wait_for()
    finally:
        server.kill(signal.SIGKILL)  # no chance to flush anything
    store = Store(studio_data)
    s = StudioSession(store, "e2e")
    genomes, selection, generation = s.population.individuals, s.selection, s.population.generation
    store.close()
    assert generation == 1 and selection.parents == (6,)

    again = Server(studio_data, "e2e").start()
    try:
        page = browser.new_page()
        page.goto(again.url)
        page.get_by_text("generation 1").first.wait_for()
        page.get_by_text("parents: 6").wait_for()
        store = Store(studio_data)
        s = StudioSession(store, "e2e")
        assert s.population.individuals == genomes and s.selection == selection
        store.close()
    finally:
        again.kill(signal.SIGTERM)
