"""Main file for NiceGUI's user simulation: the studio on a store folder named by the test."""

import os
from pathlib import Path

from nicegui import ui

from assemblage.studio.app import Studio, register_pages

folder = Path(os.environ["ASSEMBLAGE_TEST_DATA"])
studio = Studio(folder, "ui")
if os.environ.get("ASSEMBLAGE_TEST_SMALL"):
    studio.session.update_settings(n=24, preview=(96, 72))
register_pages(studio)
ui.run(storage_secret="test", reload=False)
