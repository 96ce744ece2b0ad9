"""The SQLite store: migrations, sessions, generations, selections, renders, export/import."""

from __future__ import annotations

import ast
import re
import sqlite3
from pathlib import Path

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
    assert store.migrations() == [
        "0001-initial",
        "0002-render-progress-and-undo",
        "0003-breeder-state",
    ]
    mode = sqlite3.connect(store.path).execute("PRAGMA journal_mode").fetchone()[0]
    assert mode == "wal"
    Store(tmp_path / "data").close()  # reopening applies nothing twice
    assert store.migrations() == [
        "0001-initial",
        "0002-render-progress-and-undo",
        "0003-breeder-state",
    ]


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
    assert store.renders(sid)[0]["status"] == "interrupted"  # shown with "resume"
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


def test_a_new_generation_with_its_selection_becomes_current_in_one_step(store, monkeypatch):
    sid = make_session(store)
    g0 = store.session("s")["current_generation"]
    nxt = store.population(g0).breed([0], seed=3)
    g1 = store.add_generation(
        sid,
        nxt,
        parent_id=g0,
        choices={"parents": [0]},
        selection=Selection(locked=("x",)),
        make_current=True,
    )
    assert store.session("s")["current_generation"] == g1
    assert store.selection(g1) == Selection(locked=("x",))

    def fail(*_):
        raise StoreError("disk full")

    monkeypatch.setattr(store, "set_current_generation", fail)
    with pytest.raises(StoreError, match="disk full"):
        store.add_generation(sid, nxt, parent_id=g1, choices={}, make_current=True)
    assert [g.id for g in store.generations(sid)] == [g0, g1]  # nothing half-written


def test_the_current_generation_must_belong_to_the_session(store):
    sid = make_session(store, "a")
    make_session(store, "b", seed=2)
    g_b = store.session("b")["current_generation"]
    with pytest.raises(StoreError, match="not part of session"):
        store.set_current_generation(sid, g_b)
    with pytest.raises(StoreError, match="not part of session"):
        store.update_session("a", current_generation=g_b)
    assert store.session("a")["current_generation"] != g_b
    g0 = store.session("a")["current_generation"]
    g1 = store.add_generation(
        sid, store.population(g0).breed([1], seed=4), parent_id=g0, choices={}
    )
    store.update_session("a", current_generation=g1, settings={"n": 48})
    assert store.session("a")["current_generation"] == g1
    assert store.session("a")["settings"] == {"n": 48}
    with pytest.raises(StoreError, match="no generation"):
        store.set_selection(10_000, Selection())


def test_settings_library_and_input_updates(store):
    make_session(store)
    iid = store.add_input(b"other pixels", "other.png", ".png")
    store.set_input("s", iid)
    store.set_settings("s", {"n": 64})
    store.set_library("s", {"objects": [{"name": "sphere", "primitive": "sphere"}]})
    s = store.session("s")
    assert s["input_id"] == iid and s["settings"] == {"n": 64}
    assert s["library"]["objects"][0]["primitive"] == "sphere"
    with pytest.raises(StoreError, match="no session named"):
        store.set_settings("missing", {})


SQL_CALLS = {"execute", "executemany", "executescript", "atomic"}
SQL_STATEMENT = re.compile(
    r"^\s*(SELECT\b.*\bFROM|INSERT\s+INTO|UPDATE\s+\w+\s+SET|DELETE\s+FROM|"
    r"(CREATE|DROP|ALTER)\s+(TABLE|INDEX)|PRAGMA\s+\w+|(BEGIN|COMMIT|ROLLBACK)\b\W*$)",
    re.S,  # upper case, as every statement of store.py is written; English text is not SQL
)


def sql_outside_the_store(path: Path, source: str) -> list[str]:
    """Statement runs, transactions and SQL text passed to any call in one module's source."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if not isinstance(node, ast.Call):
            continue
        name = node.func.attr if isinstance(node.func, ast.Attribute) else None
        if name in SQL_CALLS:
            found.append(f"{path}:{node.lineno} .{name}(")
        texts = [
            c.value
            for arg in node.args
            for c in ast.walk(arg)
            if isinstance(c, ast.Constant) and isinstance(c.value, str)
        ]
        found += [f"{path}:{node.lineno} {t[:40]!r}" for t in texts if SQL_STATEMENT.match(t)]
    if re.search(r"^\s*(import|from) sqlite3\b", source, re.M):
        found.append(f"{path} imports sqlite3")
    return found


def test_sql_lives_only_in_the_store():
    """No module but store.py runs statements or opens transactions (sqlite-utils' rule)."""
    import assemblage

    root = Path(assemblage.__file__).parent
    modules = {p.relative_to(root): p.read_text(encoding="utf-8") for p in root.rglob("*.py")}
    store_text = modules.pop(Path("store.py"))
    found = [f for path, source in modules.items() for f in sql_outside_the_store(path, source)]
    assert found == []
    assert "SET current_generation" not in "".join(modules.values())
    assert store_text.count("SET current_generation") == 1  # one place moves a session


def test_the_sql_check_sees_what_the_ui_used_to_do():
    ui = (
        "with s.store.atomic() as db:\n"
        "    db.execute('UPDATE sessions SET current_generation = ? WHERE id = ?', (1, 2))\n"
    )
    assert len(sql_outside_the_store(Path("app.py"), ui)) == 3
    harmless = "t.replace('a', 'b')\nerror('select at least one parent from the list')"
    assert sql_outside_the_store(Path("ok.py"), harmless) == []
    assert len(sql_outside_the_store(Path("x.py"), "q('SELECT 1 FROM sessions')")) == 1


def test_round1_exports_and_stores_keep_their_selections(tmp_path):
    import json
    import shutil

    from tests.paths import LEGACY

    doc = json.loads((LEGACY / "round1" / "session.json").read_text())
    store = Store(tmp_path / "fresh")
    store.import_session(doc, name="again")
    again = store.export_session("again")
    assert [g["selection"] for g in again["generations"]] == [
        g["selection"] for g in doc["generations"]
    ]
    assert [g["choices"] for g in again["generations"]] == [
        g["choices"] for g in doc["generations"]
    ]
    store.close()
    shutil.copytree(LEGACY / "round1" / "store", tmp_path / "old")
    old = Store(tmp_path / "old")
    # The round-1 store takes the named migrations: render progress and undo, breeder state.
    assert old.migrations() == [
        "0001-initial",
        "0002-render-progress-and-undo",
        "0003-breeder-state",
    ]
    assert all(r["plan"] == [] and r["done"] == [] for r in old.renders(1))
    for s in old.sessions():
        sid = old.session(s["name"])["id"]
        for g in old.generations(sid):
            sel = old.selection(g.id)
            assert Selection.from_dict(sel.to_dict()) == sel.validate(len(old.population(g.id)))
    old.close()
