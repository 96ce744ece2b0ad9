"""The studio's pages through NiceGUI's user simulation (no browser)."""

from __future__ import annotations

import asyncio
from pathlib import Path

from nicegui.testing.user_simulation import user_simulation

from assemblage.store import Store
from assemblage.studio.session import StudioSession

MAIN = Path(__file__).with_name("ui_main.py")


def simulate(tmp_path, monkeypatch, scenario):
    monkeypatch.setenv("ASSEMBLAGE_TEST_DATA", str(tmp_path))
    monkeypatch.setenv("ASSEMBLAGE_TEST_SMALL", "1")

    async def main():
        async with user_simulation(main_file=MAIN) as user:
            await scenario(user)

    asyncio.run(main())


def test_select_breed_and_see_the_next_generation(tmp_path, monkeypatch):
    async def scenario(user):
        await user.open("/")
        await user.should_see("generation 0")
        user.find(marker="parent-2").click()
        user.find(marker="parent-5").click()
        user.find(marker="keep-5").click()
        user.find(marker="evolve-x").click()  # lock x-position this generation
        await user.should_see("parents: 2, 5 · keep: 5")
        for i in range(9):  # previews appear one by one, in the background
            await user.should_see(marker=f"stats-{i}", retries=200)
        await asyncio.sleep(0.5)
        user.find(marker="next-generation").click()
        await user.should_see("generation 1", retries=100)

    simulate(tmp_path, monkeypatch, scenario)
    store = Store(tmp_path)
    s = StudioSession(store, "ui")
    assert s.population.generation == 1
    first = store.generations(s.id)[0]
    assert first.id != s.generation_id
    before = store.population(first.id)
    assert s.population[0] == before[5]  # kept
    assert store.selection(first.id).parents == (2, 5)
    assert all(g["x"] in {before[2]["x"], before[5]["x"]} for g in s.population)  # x was locked
    store.close()


def test_individual_and_history_pages(tmp_path, monkeypatch):
    async def scenario(user):
        await user.open("/individual/3")
        await user.should_see("individual #3")
        await user.should_see("function visualiser")
        await user.should_see("lineage")
        await user.open("/history")
        await user.should_see("generation 0")
        await user.should_see("random population")
        await user.open("/individual/42")
        await user.should_see("has no individual 42")
        await user.open("/setup")
        await user.should_see("object library (type order, saved as you edit)")
        await user.should_see("now: astronaut.png")

    simulate(tmp_path, monkeypatch, scenario)


def test_breeding_without_parents_notifies(tmp_path, monkeypatch):
    async def scenario(user):
        await user.open("/")
        user.find(marker="next-generation").click()
        await user.should_see("select at least one parent")

    simulate(tmp_path, monkeypatch, scenario)


def _upload(user, marker, name, data):
    from nicegui.elements.upload_files import SmallFileUpload

    (element,) = user.find(marker=marker).elements
    return element.handle_uploads(
        [SmallFileUpload(name=name, content_type="application/octet-stream", _data=data)]
    )


def test_bad_uploads_notify_and_write_nothing_outside_the_store(tmp_path, monkeypatch):
    import assemblage.studio.app as studio_app

    monkeypatch.setattr(studio_app, "MAX_UPLOAD", 1000)
    outside = tmp_path.parent / "evil.png"

    async def scenario(user):
        await user.open("/setup")
        await _upload(user, "upload-input", "../../evil.png", b"not an image at all")
        await user.should_see("not a readable image")
        await _upload(user, "upload-input", "notes.txt", b"hello")
        await user.should_see("not an image or mesh")
        await _upload(user, "upload-input", "huge.png", b"x" * 5000)
        await user.should_see("larger than the upload limit")
        await _upload(user, "upload-mesh", "../../../tmp/evil.obj", b"garbage")
        await user.should_see("evil.obj")
        await _upload(user, "upload-genome", "g.json", b"{broken")
        await user.should_see("not a genome file")
        await user.should_see("now: astronaut.png")  # the session is intact

    simulate(tmp_path, monkeypatch, scenario)
    assert not outside.exists()
    store = Store(tmp_path)
    s = StudioSession(store, "ui")
    assert s.input_name == "astronaut.png" and s.population.generation == 0
    inputs = list((tmp_path / "files" / "inputs").iterdir())
    assert len(inputs) == 1  # only the bundled astronaut
    store.close()


def test_a_good_upload_switches_the_input(tmp_path, monkeypatch):
    import io

    from PIL import Image

    buffer = io.BytesIO()
    Image.new("RGB", (40, 30), (200, 30, 30)).save(buffer, format="PNG")

    async def scenario(user):
        await user.open("/setup")
        await _upload(user, "upload-input", "red.png", buffer.getvalue())
        await user.should_see("input: red.png")

    simulate(tmp_path, monkeypatch, scenario)
    store = Store(tmp_path)
    assert StudioSession(store, "ui").input_name == "red.png"
    store.close()


def test_final_render_from_the_individual_view(tmp_path, monkeypatch):
    async def scenario(user):
        await user.open("/individual/1")
        await user.should_see("final render (POV-Ray)")
        for marker, value in (("render-width", 48), ("render-height", 64), ("render-slices", 2)):
            (element,) = user.find(marker=marker).elements
            element.set_value(value)
        (quality,) = user.find(marker="render-quality").elements
        quality.set_value("draft")
        user.find(marker="render").click()
        await user.should_see("done:", retries=200)

    simulate(tmp_path, monkeypatch, scenario)
    store = Store(tmp_path)
    s = StudioSession(store, "ui")
    (render,) = s.renders()
    assert render["status"] == "done" and (render["width"], render["height"]) == (48, 64)
    store.close()


def test_library_edits_are_saved_at_once(tmp_path, monkeypatch):
    async def scenario(user):
        await user.open("/setup")
        (select,) = user.find(marker="library-add").elements
        select.set_value("torus")
        user.find(marker="library-add-button").click()
        await user.should_see(marker="library-3")

    simulate(tmp_path, monkeypatch, scenario)
    store = Store(tmp_path)
    assert StudioSession(store, "ui").library().names == ["cube", "sphere", "pyramid", "torus"]
    store.close()
