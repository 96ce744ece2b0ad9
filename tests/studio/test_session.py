"""The studio's logic without the UI: choices, breeding, history, branches, previews, renders."""

from __future__ import annotations

import json
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from assemblage import Population
from assemblage.errors import AssemblageError, InputError
from assemblage.evolution import BreedingSettings, Selection
from assemblage.library import LibraryError
from assemblage.render.farm import InProcessBackend
from assemblage.store import Store
from assemblage.studio.session import StudioSession, StudioSettings
from tests.paths import MESHES


@pytest.fixture
def session(tmp_path):
    store = Store(tmp_path / "data")
    s = StudioSession.open(store, "test", settings=StudioSettings(n=24, seed=3, preview=(80, 60)))
    yield s
    store.close()


def test_choices_are_committed_and_survive_a_reopen(session, tmp_path):
    session.toggle_parent(2)
    session.toggle_parent(5)
    session.toggle_keep(5)
    session.set_evolving(["type", "size"])
    session.set_replicate(3, "rotation")
    again = StudioSession(Store(tmp_path / "data"), "test")  # a new process would see this
    sel = again.selection
    assert (
        sel.parents == (2, 5)
        and sel.keep == (5,)
        and sel.locked == ("rotation", "x", "y")
        and sel.replicate == (3, "rotation")
    )


def choose(session):
    session.toggle_parent(1)
    session.toggle_parent(4)
    session.toggle_keep(4)
    session.set_evolving(["type", "rotation", "size"])


def test_breeding_follows_the_choices(session):
    before = session.population
    choose(session)
    session.breed(seed=9)
    after = session.population
    assert after.generation == 1 and after[0] == before[4]
    for g in after[1:]:  # locked: x and y come unchanged from a parent
        assert (g["x"], g["y"]) in {(p["x"], p["y"]) for p in (before[1], before[4])}
    assert session.report()["screened"] > 0
    assert session.selection == Selection()


def test_paper_mode_is_population_breed(session):
    session.update_settings(paper=True)
    assert session.settings.breeding() == BreedingSettings.paper()
    before = session.population
    choose(session)
    session.breed(seed=9)
    after = session.population
    expected = before.breed([1, 4], keep=[4], lock=["x", "y"], seed=9)
    assert after.individuals == expected.individuals
    session.restart(seed=42)
    assert session.population.individuals == Population.random(9, seed=42).individuals
    # Locks hold for "this generation" only (README): the next one starts with nothing chosen.
    assert session.selection == Selection()


def test_history_go_back_and_branch(session):
    first = session.generation_id
    session.toggle_parent(0)
    session.breed(seed=1)
    second = session.generation_id
    session.goto(first)
    assert session.population.generation == 0
    assert session.selection == Selection()  # a fresh start on the old generation
    assert session.chosen_then()["parents"] == (0,)  # what was chosen there is still recorded
    session.toggle_parent(7)
    session.breed(seed=2)
    gens = session.history()
    assert len(gens) == 3
    assert [g.parent_id for g in gens] == [None, first, first]  # a branch from generation 0
    assert session.store.population(second).individuals != session.population.individuals
    lineage = session.lineage(0)
    assert lineage[0]["generation"] == 1 and lineage[0]["parents"][0]["index"] == 7


def test_breeding_errors_are_clear(session):
    with pytest.raises(AssemblageError, match="select at least one parent"):
        session.breed()
    with pytest.raises(AssemblageError, match="out of range"):
        session.toggle_parent(12)


def test_previews_are_cached_with_their_stats(session):
    path, stats = session.preview_path(0)
    assert Image.open(path).size == (80, 60)
    assert set(stats) == {"count", "coverage"} and stats["count"] == session.assemblage(0).count
    mtime = path.stat().st_mtime_ns
    assert session.preview_path(0)[0].stat().st_mtime_ns == mtime


def test_generalisation_keeps_the_population_on_a_new_input(session, tmp_path):
    genomes = session.population.individuals
    a = np.zeros((30, 30, 3), np.uint8)
    a[:, :15] = 255
    p = tmp_path / "other.png"
    Image.fromarray(a).save(p)
    session.set_input(p.read_bytes(), "other.png")
    assert session.input_name == "other.png" and session.population.individuals == genomes
    assert session.assemblage(0).canvas.extent == (1.0, 1.0)


@pytest.mark.parametrize(
    "data, name, words",
    [
        (b"not an image", "photo.png", "not a readable image"),
        (b"x", "../../etc/cron.d/evil.sh", "not an image or mesh"),
        (b"x", "notes.txt", "not an image or mesh"),
        (b"\x89PNG\r\n\x1a\n" + b"\x00" * 20, "trunc.png", "the uploaded file"),
    ],
)
def test_bad_uploads_leave_the_session_intact(session, data, name, words):
    before = (session.input_id, session.population.individuals)
    with pytest.raises(InputError, match=words):
        session.set_input(data, name)
    assert (session.input_id, session.population.individuals) == before
    leftovers = [
        p for p in session.store.files.rglob("*") if p.is_file() and "inputs" not in p.parts
    ]
    assert not [p for p in leftovers if "upload" in p.name]


def test_oversized_upload_is_refused(session, monkeypatch):
    # The module the class was defined in (NiceGUI's user simulation may re-import modules).
    monkeypatch.setitem(StudioSession.set_input.__globals__, "MAX_UPLOAD", 100)
    with pytest.raises(InputError, match="larger than the upload limit"):
        session.set_input(b"x" * 101, "big.png")


def test_import_genome_and_downloads(session, tmp_path):
    g = session.population[2]
    doc = json.dumps(g.to_dict()).encode()
    with pytest.raises(AssemblageError, match="already in this generation"):
        session.import_genome(doc)
    other = StudioSession.open(session.store, "other", settings=StudioSettings(n=24, seed=99))
    other.import_genome(doc)
    assert other.population[8] == g and other.population.generation == 1
    with pytest.raises(InputError, match="not a genome file"):
        other.import_genome(b"\xff\xfe")
    for suffix in (".json", ".png", ".pov"):
        path = session.export(0, suffix)
        assert path.exists() and path.suffix == suffix
    assert "object{O" in session.export(0, ".pov").read_text() or session.assemblage(0).count == 0


def test_final_render_is_recorded(session):
    session.toggle_parent(0)
    path = session.final_render(0, size=(48, 36), quality="draft")
    assert Image.open(path).size == (48, 36)
    r = session.renders()[0]
    assert r["status"] == "done" and (session.store.files / r["file"]) == path


def test_final_render_reports_each_slice(session):
    seen = []
    path = session.final_render(
        0,
        size=(40, 100),
        quality="draft",
        slices=3,
        on_slice=lambda i, rows, image: seen.append(rows),
    )
    assert sorted(seen)[0][0] == 0 and sum(b - a for a, b in seen) == 100  # every row, once
    assert Image.open(path).size == (40, 100)


def test_a_cancelled_final_render_is_recorded(session):
    import threading

    from assemblage.render.farm import RenderCancelled

    cancel = threading.Event()
    cancel.set()
    with pytest.raises(RenderCancelled):
        session.final_render(1, size=(40, 100), quality="draft", slices=3, cancel=cancel)
    assert session.renders()[0]["status"] == "cancelled"
    assert not list((session.store.files / "renders").glob("*.png")) or all(
        r["status"] == "done" for r in session.renders() if r["file"]
    )


def test_checkbox_choices_are_idempotent(session):
    session.set_parent(3, True)
    session.set_parent(3, True)
    session.set_keep(3, True)
    assert session.selection.parents == (3,) and session.selection.keep == (3,)
    session.set_parent(3, False)
    session.set_keep(3, False)
    session.set_keep(3, False)
    assert session.selection.parents == () and session.selection.keep == ()
    with pytest.raises(AssemblageError, match="out of range"):
        session.set_keep(9, True)


def test_a_new_random_population_is_a_new_root(session):
    first = session.generation_id
    session.toggle_parent(0)
    session.breed(seed=1)
    gid = session.restart(seed=42)
    assert session.generation_id == gid and session.population.generation == 0
    assert session.population.individuals != Population.random(9, seed=42).individuals
    assert session.report()["shown_viable"] == 9  # the Breeder's screened generation 0
    info = session.store.generation(gid)
    assert info.parent_id is None and info.choices == {"operator": "random", "seed": 42}
    assert [g.id for g in session.history()][0] == first and len(session.history()) == 3


def test_a_library_mesh_upload_is_kept_in_the_store(session):
    obj = session.library_mesh((MESHES / "cube_no_bottom.obj").read_bytes(), "C:\\\\up\\box.obj")
    assert obj.name == "box" and session.store.files in Path(obj.source).parents
    with pytest.raises(LibraryError, match="not a mesh file"):
        session.library_mesh(b"x", "notes.txt")
    with pytest.raises(LibraryError, match="'broken.obj'"):
        session.library_mesh(b"this is not a mesh", "broken.obj")
    assert not list((session.store.files / "library").glob("*.obj"))[1:]  # the bad one is gone


def test_the_last_render_of_an_individual(session):
    assert session.last_render(0) is None
    path = session.final_render(0, size=(32, 24), quality="draft")
    last = session.last_render(0)
    assert last["path"] == path and last["status"] == "done" and session.last_render(1) is None
    partial = session.partial_render_path(0)
    assert partial.parent == path.parent and partial != session.partial_render_path(0)


def test_undo_the_last_selection_change_and_the_last_breed(session):
    first = session.generation_id
    session.set_parent(1)
    session.set_parent(4)
    session.set_keep(4)
    assert session.undo() == "selection"
    assert session.selection.parents == (1, 4) and session.selection.keep == ()
    session.breed(seed=5)
    bred = session.generation_id
    assert session.can_undo() == "breed"
    assert session.undo() == "breed"
    # Back to the previous generation with its selection; the undone one stays as a branch.
    assert session.generation_id == first and session.selection.parents == (1, 4)
    assert bred in {g.id for g in session.history()}
    assert session.undo() == "selection" and session.selection.parents == (1,)


def test_going_back_and_undoing_it(session):
    first = session.generation_id
    session.set_parent(2)
    session.breed(seed=1)
    second = session.generation_id
    session.set_parent(3)
    session.goto(first)
    assert session.selection == Selection() and session.chosen_then() == {
        "parents": (2,),
        "keep": (),
    }
    assert session.undo() == "goto"
    assert session.generation_id == second and session.selection.parents == (3,)


def test_deleting_a_branch(session):
    first = session.generation_id
    session.set_parent(0)
    session.breed(seed=1)
    branch = session.generation_id
    session.set_parent(1)
    session.breed(seed=2)
    with pytest.raises(AssemblageError, match="open another one first"):
        session.delete_branch(branch)
    session.goto(first)
    assert session.delete_branch(branch) == 2
    assert [g.id for g in session.history()] == [first]
    while session.undo():  # undo entries of the deleted branch are skipped, never a crash
        pass
    assert session.generation_id == first


def test_locks_hold_for_this_generation_only(session):
    session.set_parent(0)
    session.set_evolving(["type"])
    session.breed(seed=4)
    assert session.selection.locked == ()


def test_backgrounds_and_the_large_view(session):
    black, _ = session.preview_path(0)
    session.update_settings(background="white")
    white, stats = session.preview_path(0)
    assert white != black and stats["count"] == session.assemblage(0).count
    corner = np.asarray(Image.open(white))[0, 0]
    assert corner.tolist() == [255, 255, 255]
    session.update_settings(background="source")
    source, _ = session.preview_path(0)
    assert not np.all(np.asarray(Image.open(source)) == [255, 0, 255], axis=-1).any()
    with pytest.raises(AssemblageError, match="background must be one of"):
        session.update_settings(background="plaid")
    large, _ = session.large_view(0)
    assert Image.open(large).size == (1280, 960)


def test_renders_record_their_progress_and_resume_only_missing_slices(session, monkeypatch):

    rid = session.begin_render(0, size=(40, 128), quality="draft", slices=4)
    row = session.store.render(rid)
    assert len(row["plan"]) == 4 and row["status"] == "running"
    seen = []
    session.run_render(rid, on_slice=lambda k, rows, image: seen.append((k, image)))
    assert len(seen) == 4 and len({id(image) for _, image in seen}) == 4  # a fresh array each
    whole = np.asarray(Image.open(session.renders_of(0)[0]["path"]))

    again = session.begin_render(0, size=(40, 128), quality="draft", slices=4)
    calls = []

    def stop_after_two(k, rows, image):
        calls.append(k)
        if len(calls) == 2:
            raise KeyboardInterrupt  # the studio stops mid-render

    with pytest.raises(KeyboardInterrupt):
        session.run_render(again, on_slice=stop_after_two)
    session.store.finish_render(again, "failed")
    session.store.recover_renders()  # nothing running now; mark it as a restart would
    session.store.finish_render(again, "interrupted", message="interrupted")
    assert session.renders_of(0)[0]["progress"] == 0.5
    rendered = []
    real = InProcessBackend.run

    def spy(self, scenes, jobs, token, cancelled):  # the farm back end the render began on
        rendered.extend(job.slice.index for job in jobs)
        return real(self, scenes, jobs, token, cancelled)

    monkeypatch.setattr(InProcessBackend, "run", spy)
    path = session.resume_render(again)
    assert sorted(rendered) == [2, 3] and session.store.render(again)["status"] == "done"
    assert np.array_equal(np.asarray(Image.open(path)), whole)  # identical to one full render


def test_final_renders_have_the_previews_background(session):
    """White, grey and black are behind the objects of a final render as of a preview; "the
    source dimmed" puts the input, dimmed, where the canvas is (as the preview does)."""
    from assemblage.studio.session import source_backdrop

    corners = {}
    for name in ("white", "grey", "source"):
        session.update_settings(background=name)
        path = session.final_render(0, size=(96, 64), quality="draft", slices=2)
        image = np.asarray(Image.open(path))
        assert image.shape == (64, 96, 3)
        corners[name] = image[0, 0].tolist()
    assert corners["white"] == [255, 255, 255] and abs(corners["grey"][0] - 128) <= 2
    assert corners["source"] == [0, 0, 0]  # outside the (square) image: black
    backdrop = source_backdrop(session.assemblage(0), (96, 64), session.input_path)
    inside = backdrop.sum(-1) > 0
    # where the render has no object (alpha 0) it is the dimmed source exactly; objects differ
    diff = np.abs(image.astype(int) - backdrop.astype(int)).max(-1)
    assert inside.any() and (diff[inside] == 0).mean() > 0.05 and (diff[inside] > 8).any()


def test_render_sizes_follow_the_input(session):
    assert session.default_render_size(1280) == (1280, 1280)  # the astronaut is square
    assert module_render_size(16 / 9, 1920) == (1920, 1080)
    assert module_render_size(0.5, (4961, 3508)) == (3508, 4961)


def module_render_size(aspect, preset):
    from assemblage.studio.session import render_size

    return render_size(aspect, preset)


def test_downloads_are_stable_and_the_png_is_large(session):
    first = session.export(0, ".png")
    assert Image.open(first).size == (1280, 960)
    assert session.export(0, ".png") == first and first.exists()
    assert "large preview" in session.png_label(0)


def test_a_turntable(session):
    path = session.turntable(0, frames=6, size=(64, 48))
    with Image.open(path) as gif:
        assert gif.n_frames == 6 and gif.size == (64, 48)
    assert session.turntable(0, frames=6, size=(64, 48)) == path  # cached


def test_the_source_behind_the_objects_lines_up_with_the_canvas(session):
    """With the 'source' background, empty pixels show the input, dimmed, where the canvas is."""
    from assemblage import Genome, assemble
    from assemblage.studio.session import behind_source

    empty = Genome.from_texts({"type": "x", "rotation": "y", "size": "0", "x": "x", "y": "y"})
    a = assemble(empty, session.canvas(), session.library(), 16)
    assert a.count == 0
    w, h = 320, 240
    keyed = np.zeros((h, w, 3), np.uint8)
    keyed[:] = (255, 0, 255)
    out = behind_source(a, keyed, session.input_path).astype(float)
    shown = out.sum(-1) > 0
    rows, cols = np.nonzero(shown)
    # The astronaut is square: a centred square of the image's height (top-down framing).
    assert abs((rows.max() - rows.min()) - (cols.max() - cols.min())) <= 2
    assert abs((cols.min() + cols.max()) / 2 - w / 2) <= 2
    with Image.open(session.input_path) as src:
        size = (cols.max() - cols.min() + 1, rows.max() - rows.min() + 1)
        want = np.asarray(src.convert("L").resize(size), float)
    got = out[rows.min() : rows.max() + 1, cols.min() : cols.max() + 1].mean(-1)
    assert np.corrcoef(got.ravel(), want.ravel())[0, 1] > 0.95


def test_previews_are_made_once_in_the_pool_image_first(session):
    """Previews asked for twice while being made are made once; the image is there before its
    stats, and a view asked for in the caller's thread waits for the pool's."""
    jobs = session.start_previews()
    again = [session.preview_job(i) for i in range(len(jobs))]
    assert all(a is b or a.done.done() for a, b in zip(again, jobs, strict=True))
    for i, job in enumerate(jobs):
        path, stats = job.done.result(timeout=120)
        assert job.image.result() == path and path.exists()
        assert session.preview_path(i) == (path, stats)  # from disk now
        assert stats["count"] == session.assemblage(i).count
        assert stats["coverage"] == pytest.approx(session.assemblage(i).coverage)


def test_placement_is_prepared_before_it_is_the_sessions(tmp_path, monkeypatch):
    import threading

    from assemblage.canvas import mesh as mesh_module
    from assemblage.errors import PreparationCancelled

    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    store = Store(tmp_path / "data")
    s = StudioSession.open(
        store,
        "mesh",
        input_path=MESHES / "spot_control_mesh.obj",
        settings=StudioSettings(n=16, seed=2, preview=(80, 60)),
    )
    stop = threading.Event()
    stop.set()
    mesh_module._memory.clear()
    with pytest.raises(PreparationCancelled):  # the person cancelled: nothing changes
        s.set_placement("spherical", "z", cancel=stop)
    assert (s.settings.placement, s.settings.up) == ("auto", "auto")
    seen = []
    report = s.set_placement("cylindrical", "z", progress=lambda f, what: seen.append(f))
    assert report["placement"] == "cylindrical" and report["up"] == "z"
    assert seen and seen[-1] == 1.0
    assert (s.settings.placement, s.settings.up) == ("cylindrical", "z")
    assert s.canvas().placement == "cylindrical"
    with pytest.raises(InputError, match="placement must be one of"):
        s.set_placement("planar")
    view = s.source_view((64, 48))  # the model, rendered, for the page
    image = np.asarray(Image.open(view))
    assert image.shape == (48, 64, 3) and (image.sum(-1) > 0).mean() > 0.05
    mesh_module._memory.clear()  # not prepared yet in this process (earlier tests opened it)
    with pytest.raises(PreparationCancelled):  # an upload cancelled keeps the input
        s.set_input((MESHES / "hand_lowres.obj").read_bytes(), "hand.obj", cancel=stop)
    assert s.input_name == "spot_control_mesh.obj"
    store.close()


def test_the_preview_pool_waits_while_a_large_view_is_made(tmp_path):
    store = Store(tmp_path / "data")
    s = StudioSession.open(store, "pool", settings=StudioSettings(n=32, seed=3, preview=(80, 60)))
    with s._quiet:
        s._foreground += 1  # as large_view does while the person waits for it
    job = s.preview_job(0)
    assert not job.image.done() and not job.done.done()
    time.sleep(0.5)
    assert not job.image.done()  # deferred: the large view has the cores
    with s._quiet:
        s._foreground -= 1
        s._quiet.notify_all()
    png, stats = job.done.result(timeout=120)
    assert png.exists() and stats["coverage"] is not None
    path, large = s.large_view(1)  # made at once, and the counter is back to zero after it
    assert path.exists() and s._foreground == 0
    store.close()


def test_a_large_view_never_waits_for_itself_and_previews_come_before_stats(tmp_path, monkeypatch):
    import assemblage.studio.session as module

    monkeypatch.setattr(module, "FOREGROUND_WAIT", 600.0)  # a wait would outlast the test
    store = Store(tmp_path / "data")
    s = StudioSession.open(store, "pool", settings=StudioSettings(n=24, seed=5, preview=(64, 48)))
    done = []
    worker = threading.Thread(target=lambda: done.append(s.large_view(2)), daemon=True)
    worker.start()
    worker.join(timeout=120)
    assert done and done[0][0].exists() and done[0][1]["coverage"] is not None
    assert s._foreground == 0
    order = []
    real_draw, real_measure = s._draw_view, s._measure_view
    monkeypatch.setattr(
        s, "_draw_view", lambda job, i, *a: (order.append(("image", i)), real_draw(job, i, *a))[1]
    )
    monkeypatch.setattr(
        s, "_measure_view", lambda *a: (order.append(("stats",)), real_measure(*a))[1]
    )
    jobs = s.start_previews()
    for job in jobs:
        job.done.result(timeout=120)
    kinds = [o[0] for o in order]
    # every image is started before the first stats are measured
    assert kinds.index("stats") == len(jobs)
    assert sorted(o[1] for o in order if o[0] == "image") == list(range(len(jobs)))
    store.close()


def test_the_trace_is_off_unless_named_and_then_times_each_view(tmp_path, monkeypatch):
    from assemblage.studio import trace

    monkeypatch.delenv(trace.TRACE_ENV, raising=False)
    with trace.span("nothing"):
        pass
    path = tmp_path / "trace.txt"
    monkeypatch.setenv(trace.TRACE_ENV, str(path))
    monkeypatch.setattr(trace, "_file", None)
    store = Store(tmp_path / "data")
    s = StudioSession.open(store, "t", settings=StudioSettings(n=16, seed=2, preview=(48, 36)))
    s.preview_path(0)
    store.close()
    trace._file.close()
    monkeypatch.setattr(trace, "_file", None)
    lines = path.read_text().splitlines()
    spans = [line.split()[2] for line in lines]
    assert spans == ["assemble", "draw", "png", "coverage"]
    assert all(float(line.split()[3]) >= 0 for line in lines)
    # each span says how much of its time was its thread's CPU (the rest: waiting)
    cpu = [float(line.split()[4].removeprefix("cpu=")) for line in lines]
    assert all(0 <= c for c in cpu) and all(line.split()[4].startswith("cpu=") for line in lines)


def test_a_large_view_shows_a_draft_first_then_the_antialiased_view(tmp_path, monkeypatch):
    import assemblage.studio.session as module

    monkeypatch.setattr(module, "DRAFT_KEPT", 0.0)
    store = Store(tmp_path / "data")
    s = StudioSession.open(store, "draft", settings=StudioSettings(n=32, seed=3, preview=(80, 60)))
    job = s.large_view_job(1)
    seen = []  # the draft as written (read in the view's thread, before the view is drawn)

    def read_draft(future):
        with Image.open(future.result()) as im:
            seen.append((im.format, im.size, np.asarray(im.convert("RGB"))))

    job.draft.add_done_callback(read_draft)
    draft = job.draft.result(timeout=120)
    path, _ = job.done.result(timeout=120)
    assert draft != path and draft.parent == path.parent
    with Image.open(path) as im:
        final = np.asarray(im.convert("RGB"))
    assert final.shape == (960, 1280, 3)
    for _ in range(100):  # the draft is removed once the view has replaced it on the page
        if not draft.exists():
            break
        time.sleep(0.05)
    assert not draft.exists()
    # the draft is the same view without antialiasing: edges differ, the picture does not
    plain = module.preview_image(s.assemblage(1), module.LARGE_VIEW)
    assert plain.shape == final.shape and not np.array_equal(plain, final)
    assert np.abs(plain.astype(int) - final.astype(int)).mean() < 8
    # the draft is a JPEG (a tenth of a stored PNG's bytes, quick to write) of that picture
    ((kind, size, shown),) = seen
    assert kind == "JPEG" and size == (1280, 960)
    assert np.abs(plain.astype(int) - shown.astype(int)).mean() < 4
    # a view on disk: its draft is the view itself, at once
    again = s.large_view_job(1)
    assert again.draft.result(timeout=1) == again.image.result(timeout=1) == path
    # previews have no draft (their draft is their image)
    preview = s.preview_job(0)
    assert preview.draft.result(timeout=120) == preview.image.result(timeout=120)
    store.close()


def test_the_preview_pool_runs_at_the_studios_own_priority(tmp_path):
    """The pool's threads are not made nicer than the process: on a busy machine that gave
    every other process (the browser's busy-work too) three times their share, and the nine
    previews took twice as long, while a click was handled as fast either way."""
    import os

    store = Store(tmp_path / "data")
    s = StudioSession.open(store, "nice", settings=StudioSettings(n=16, seed=3, preview=(48, 36)))
    pool = s._preview_pool()
    own = os.getpriority(os.PRIO_PROCESS, threading.get_native_id())
    seen = pool.submit(0, lambda: os.getpriority(os.PRIO_PROCESS, threading.get_native_id()))
    assert seen.result(timeout=30) == own
    store.close()


def test_the_preview_pool_starts_no_job_beside_a_more_urgent_one():
    """While an image is being made the other worker waits rather than measure stats (the last
    of nine images kept the cores); a more urgent job still starts beside a less urgent one, a
    job may wait for a more urgent one without a deadlock, and deferred jobs of one kind run one
    at a time (the other core is the page's)."""
    from assemblage.studio.session import IMAGE, STATS, THUMBNAIL, _ViewPool

    pool = _ViewPool(2, "test-pool")
    release_image, release_thumb = threading.Event(), threading.Event()
    started = []

    def job(name, release=None):
        started.append(name)
        if release is not None:
            assert release.wait(30)
        return name

    image = pool.submit(IMAGE, job, "image", release_image)
    while "image" not in started:
        time.sleep(0.01)
    stats = pool.submit(STATS, job, "stats")
    time.sleep(0.3)
    assert started == ["image"] and not stats.done()  # a worker is free, and waits
    release_image.set()
    assert image.result(timeout=30) == "image" and stats.result(timeout=30) == "stats"

    thumb = pool.submit(THUMBNAIL, job, "thumb", release_thumb)
    while "thumb" not in started:
        time.sleep(0.01)
    urgent = pool.submit(IMAGE, job, "urgent")  # beside the running thumbnail, at once
    assert urgent.result(timeout=30) == "urgent" and not thumb.done()
    # a thumbnail waiting for a preview's stats (as one composed from previews does) starts
    # once the other is done (one deferred job of a kind at a time), and its stats beside it
    waiting = pool.submit(THUMBNAIL, lambda: pool.submit(STATS, job, "inner").result(timeout=30))
    time.sleep(0.3)
    assert not waiting.done() and started == ["image", "stats", "thumb", "urgent"]
    release_thumb.set()
    assert thumb.result(timeout=30) == "thumb" and waiting.result(timeout=30) == "inner"
    # stats one at a time: the second waits for the first, a free worker notwithstanding
    release_stats = threading.Event()
    first = pool.submit(STATS, job, "first", release_stats)
    while "first" not in started:
        time.sleep(0.01)
    second = pool.submit(STATS, job, "second")
    time.sleep(0.3)
    assert "second" not in started
    release_stats.set()
    assert first.result(timeout=30) == "first" and second.result(timeout=30) == "second"
