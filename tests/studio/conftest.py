"""Fixtures of the browser tests: a studio store with a small session, Debian's chromium."""

from __future__ import annotations

import pytest

from assemblage.store import Store
from assemblage.studio.session import StudioSession, StudioSettings
from tests.studio.test_e2e import CHROMIUM, FLAGS


@pytest.fixture
def studio_data(tmp_path):
    store = Store(tmp_path)
    StudioSession.open(store, "e2e", settings=StudioSettings(n=32, seed=11, preview=(160, 120)))
    store.close()
    return tmp_path


@pytest.fixture
def browser():
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=FLAGS)
        yield b
        b.close()
