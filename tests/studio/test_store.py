"""The SQLite store: migrations, sessions, generations, selections, renders, export/import."""

from __future__ import annotations

import sqlite3

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from assemblage import CHROMOSOMES, Population
from assemblage.store import Selection, Store, StoreError
from tests.paths import MESHES


@pytest.fixture
def store(tmp_path):
    s = Store(tmp_path / "data")
    yield s
    s.close()


def make_session(store, name="s", seed=1):
    iid = store.add_input(b"pixels", "photo.png", ".png")
    return store.create_session(
        name,
        input_id=iid,
        settings={"n": 32},
        library={"objects": [{"name": "cube", "primitive": "cube"}]},
        population=Population.random(seed=seed),
    )


def test_wal_and_migrations_are_recorded(store, tmp_path):
    assert store.migrations() == ["0001-initial"]
    mode = sqlite3.connect(store.path).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"
    Store(tmp_path / "data").close()  # reopening applies nothing twice
    assert store.migrations() == ["0001-initial"]


def test_generations_round_trip(store):
    sid = make_session(store)
    s = store.session("s")
    g0 = s["current_generation"]
    pop = store.population(g0)
    assert pop.individuals == Population.random(seed=1).individuals and pop.generation == 0
    nxt = pop.breed([0, 1], seed=5)
    g1 = store.add_generation(sid, nxt, parent_id=g0, choices={"parents": [0, 1]})
    back = store.population(g1)
    assert back.individuals == nxt.individuals and [g.meta for g in back] == [g.meta for g in nxt]
    assert store.generation(g1).parent_id == g0 and store.generation(g1).number == 1
    assert store.find_individual(sid, pop[3].id) == (g0, 3)


@given(
    st.lists(st.integers(0, 8), max_size=9, unique=True),
    st.lists(st.integers(0, 8), max_size=9, unique=True),
    st.lists(st.sampled_from(CHROMOSOMES), unique=True),
    st.one_of(st.none(), st.tuples(st.integers(0, 8), st.sampled_from(CHROMOSOMES))),
)
@settings(max_examples=40, deadline=None)
def test_selections_round_trip(tmp_path_factory, parents, keep, locked, replicate):
    store = Store(tmp_path_factory.mktemp("sel"))
    make_session(store)
    gid = store.session("s")["current_generation"]
    sel = Selection(tuple(parents), tuple(keep), tuple(locked), replicate)
    store.set_selection(gid, sel)
    assert store.selection(gid) == sel
    exported = store.export_session("s")["generations"][0]["selection"]
    assert exported == sel.to_dict() and Selection.from_dict(exported) == sel
    other = Store(tmp_path_factory.mktemp("imported"))
    other.import_session(store.export_session("s"))
    assert other.selection(other.session("s")["current_generation"]) == sel
    store.close()
    other.close()


def test_atomic_rolls_back_on_error(store):
    make_session(store)
    with pytest.raises(RuntimeError):
        with store.atomic() as db:
            db.execute("UPDATE sessions SET settings = '{}'")
            raise RuntimeError("boom")
    assert store.session("s")["settings"] == {"n": 32}


def test_inputs_are_content_addressed(store):
    a = store.add_input(b"same", "../../etc/passwd", ".png")
    b = store.add_input(b"same", "other.png", ".png")
    assert a == b
    path = store.input_path(a)
    assert path.parent == store.files / "inputs" and path.read_bytes() == b"same"
    assert "/" not in store.input_info(a)["filename"]
    with pytest.raises(StoreError):
        store.add_input(b"x", "a", "../x")


def test_session_names_and_duplicates(store):
    make_session(store, "ok name-1")
    with pytest.raises(StoreError, match="exists already"):
        make_session(store, "ok name-1")
    for bad in ("", "../up", "a/b", "x" * 65, " lead"):
        with pytest.raises(StoreError, match="session name"):
            make_session(store, bad)
    with pytest.raises(StoreError, match="no session named"):
        store.session("missing")


def test_renders_and_recovery(store):
    sid = make_session(store)
    gid = store.session("s")["current_generation"]
    r = store.add_render(sid, gid, 2, "abc", 64, 48, "draft")
    assert store.renders(sid)[0]["status"] == "running"
    assert store.recover_renders() == 1  # a server killed mid-render
    assert store.renders(sid)[0]["status"] == "failed"
    store.finish_render(r, "done", file="renders/x.png")
    assert store.renders(sid)[0]["file"] == "renders/x.png"


def test_export_import(store, tmp_path):
    sid = make_session(store)
    g0 = store.session("s")["current_generation"]
    g1 = store.add_generation(
        sid, store.population(g0).breed([1], seed=2), parent_id=g0, choices={"parents": [1]}
    )
    store.set_selection(g1, Selection((0, 4), (4,), ("x",), (2, "size")))
    store.update_session("s", current_generation=g1)
    doc = store.export_session("s")
    other = Store(tmp_path / "other")
    name = other.import_session(doc)
    assert name == "s"
    s2 = other.session("s")
    assert (
        other.population(s2["current_generation"]).individuals == store.population(g1).individuals
    )
    assert other.selection(s2["current_generation"]) == Selection((0, 4), (4,), ("x",), (2, "size"))
    assert other.input_path(s2["input_id"]).read_bytes() == b"pixels"
    with pytest.raises(StoreError, match="exists already"):
        other.import_session(doc)
    with pytest.raises(StoreError, match="not an exported session"):
        other.import_session({"format": "x"})
    doc["input"]["data"] = "AAAA"
    with pytest.raises(StoreError, match="checksum"):
        other.import_session(doc, name="damaged")
    other.close()


def test_imports_are_checked_and_library_meshes_travel_with_the_session(tmp_path):
    import base64
    import copy
    from pathlib import Path

    from assemblage.library import ObjectLibrary, load_mesh, primitive
    from assemblage.studio.session import StudioSession, StudioSettings, import_session

    store = Store(tmp_path / "a")
    s = StudioSession.open(store, "meshy", settings=StudioSettings(n=16, seed=1))
    mesh = MESHES / "cube_no_bottom.obj"
    kept = store.library_file(mesh.read_bytes(), ".obj")
    s.set_library(ObjectLibrary((primitive("cube"), load_mesh(kept, name="box"))))
    doc = store.export_session("meshy")
    assert doc["library"]["objects"][1]["mesh"] == kept.name and base64.b64decode(
        doc["library"]["objects"][1]["data"]
    )

    other = Store(tmp_path / "b")
    import_session(other, doc)
    moved = StudioSession(other, "meshy").library()
    assert (
        moved.names == ["cube", "box"]
        and (tmp_path / "b" / "files") in Path(moved[1].source).parents
    )

    evil = copy.deepcopy(doc)
    evil["library"]["objects"][1] = {"mesh": "/etc/passwd.obj"}
    with pytest.raises(StoreError, match="not embedded"):
        import_session(other, evil, name="evil")
    bad = copy.deepcopy(doc)
    bad["settings"]["n"] = "abc"
    with pytest.raises(StoreError, match="wrong type"):
        import_session(other, bad, name="bad")
    bad = copy.deepcopy(doc)
    bad["generations"][0]["selection"]["parents"] = [99]
    with pytest.raises(StoreError, match="indices"):
        import_session(other, bad, name="bad")
    assert [r["name"] for r in other.sessions()] == ["meshy"]
    store.close()
    other.close()


def test_a_library_mesh_outside_the_store_is_refused(tmp_path):

    from assemblage.studio.session import StudioSession, StudioSettings

    store = Store(tmp_path / "a")
    s = StudioSession.open(store, "x", settings=StudioSettings(n=16, seed=1))
    outside = MESHES / "cube_no_bottom.obj"
    store.update_session("x", library={"objects": [{"name": "box", "mesh": str(outside)}]})
    s.reload()
    with pytest.raises(StoreError, match="not kept in the session store"):
        s.library()
    store.close()
