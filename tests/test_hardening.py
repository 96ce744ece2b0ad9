"""Hardening (issue 14): each defect of hostile or unlucky input, shown fixed.

Every test here failed before its fix; the bad-input corpus and its property tests are in
`test_hardening_corpus.py`, the farm's TLS and the studio's access checks in their own files.
"""

from __future__ import annotations

import os
import threading

import pytest

from assemblage.canvas import meshio
from assemblage.errors import InputError

TETRA = "v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nvt 0 0\nvt 1 0\nvt 0 1\nvt 1 1\n" + (
    "f 1/1 3/3 2/2\nf 1/1 2/2 4/4\nf 1/1 4/4 3/3\nf 2/2 3/3 4/4\n"
)


def _obj(folder, mtllib: str, name: str = "m.obj"):
    path = folder / name
    path.write_text(f"mtllib {mtllib}\n{TETRA}")
    return path


def _in_thread(fn, timeout: float = 20.0):
    """fn() in a daemon thread: (result or exception), or a failure when it hangs."""
    out: list = []

    def run():
        try:
            out.append(fn())
        except BaseException as e:  # noqa: BLE001 — handed back to the test
            out.append(e)

    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(timeout)
    assert out, f"hung for more than {timeout} s"
    return out[0]


# -- 1. side files of meshes ---------------------------------------------------------------
def test_mtllib_device_is_not_read(tmp_path):
    path = _obj(tmp_path, "/dev/zero")
    result = _in_thread(lambda: meshio.content_hash(path))
    assert isinstance(result, str)  # not followed: /dev/zero is outside the folder
    assert len(meshio.read_mesh(path).faces) == 4


def test_mtllib_named_pipe_is_refused_without_hanging(tmp_path):
    os.mkfifo(tmp_path / "pipe.mtl")
    path = _obj(tmp_path, "pipe.mtl")
    for fn in (meshio.content_hash, meshio.read_mesh):
        result = _in_thread(lambda fn=fn: fn(path))
        assert isinstance(result, InputError), result
        assert "pipe.mtl" in str(result) and "regular file" in str(result)


def test_mtllib_outside_the_folder_is_not_followed(tmp_path):
    (tmp_path / "secret.mtl").write_text("newmtl a\nKd 1 0 0\n")
    inner = tmp_path / "inner"
    inner.mkdir()
    path = _obj(inner, "../secret.mtl")
    before = meshio.content_hash(path)
    (tmp_path / "secret.mtl").write_text("newmtl a\nKd 0 1 0\n")
    assert meshio.content_hash(path) == before


def test_side_file_over_the_size_cap_is_refused(tmp_path, monkeypatch):
    monkeypatch.setattr(meshio, "MAX_SIDE_BYTES", 1000)
    (tmp_path / "big.mtl").write_bytes(b"#" * 5000)
    path = _obj(tmp_path, "big.mtl")
    with pytest.raises(InputError, match="big.mtl.*limit of 1,000"):
        meshio.content_hash(path)
    with pytest.raises(InputError, match="big.mtl.*limit of 1,000"):
        meshio.read_mesh(path)


def test_side_file_inside_the_folder_still_counts(tmp_path):
    (tmp_path / "a.mtl").write_text("newmtl a\nKd 1 0 0\n")
    path = _obj(tmp_path, "a.mtl")
    before = meshio.content_hash(path)
    (tmp_path / "a.mtl").write_text("newmtl a\nKd 0 1 0\n")
    assert meshio.content_hash(path) != before


# -- 2. session import ---------------------------------------------------------------------
@pytest.fixture
def exported(tmp_path):
    """(an exported session document, a second store holding one session already)."""
    from assemblage.store import Store
    from assemblage.studio.session import StudioSession, StudioSettings

    source = Store(tmp_path / "source")
    StudioSession.open(source, "s", settings=StudioSettings(n=16, seed=1))
    doc = source.export_session("s")
    source.close()
    target = Store(tmp_path / "target")
    StudioSession.open(target, "mine", settings=StudioSettings(n=16, seed=2))
    yield doc, target
    target.close()


def _embed(doc, data: bytes, suffix: str):
    import base64
    import hashlib

    doc["input"].update(
        data=base64.b64encode(data).decode(), sha256=hashlib.sha256(data).hexdigest(), suffix=suffix
    )


def _refused(target, doc, match: str):
    from assemblage.store import StoreError
    from assemblage.studio.session import import_session

    before = sorted((target.files / "inputs").iterdir())
    with pytest.raises(StoreError, match=match) as e:
        import_session(target, doc, name="imported")
    assert "\n" not in str(e.value)
    assert [r["name"] for r in target.sessions()] == ["mine"]
    assert sorted((target.files / "inputs").iterdir()) == before
    return e.value


def test_import_refuses_an_html_input(exported):
    doc, target = exported
    _embed(doc, b"<html><script>alert(1)</script></html>", ".html")
    _refused(target, doc, "not an image or mesh")
    from assemblage.store import StoreError

    with pytest.raises(StoreError, match="not an image or mesh"):  # the store itself too
        target.import_session(doc, name="imported")


def test_import_checks_the_input_by_content(exported):
    doc, target = exported
    _embed(doc, b"<html><script>alert(1)</script></html>", ".png")
    _refused(target, doc, "not a readable image")


def test_import_refuses_a_library_entry_without_primitive_or_mesh(exported):
    doc, target = exported
    doc["library"]["objects"].append({"name": "nothing"})
    _refused(target, doc, "exactly one of 'primitive' or 'mesh'")
    doc["library"]["objects"][-1] = {"primitive": "dodecahedron"}
    _refused(target, doc, "unknown primitive")


def test_import_refuses_a_huge_seed(exported):
    doc, target = exported
    doc["generations"][0]["seed"] = 2**70
    _refused(target, doc, r"seed 1180591620717411303424 is not a whole number in \[0, 2\*\*63\)")
    doc["generations"][0]["seed"] = 1
    doc["settings"]["seed"] = 2**70
    _refused(target, doc, "seed must be a whole number")


def test_import_caps_generations_and_individuals(exported):
    import copy

    doc, target = exported
    many = copy.deepcopy(doc)
    many["generations"][0]["individuals"] *= 20
    _refused(target, many, "180 individuals, more than the limit of 64")
    many = copy.deepcopy(doc)
    many["generations"] = many["generations"] * 10_001
    _refused(target, many, "10,001 generations, more than the limit of 10,000")


# -- 6. SQLite errors ------------------------------------------------------------------------
def test_a_failed_transaction_reports_the_real_error(tmp_path):
    from assemblage.store import Store, StoreError

    store = Store(tmp_path)
    pages = store._db.execute("PRAGMA page_count").fetchone()[0]
    store._db.execute(f"PRAGMA max_page_count = {pages}")
    with pytest.raises(StoreError, match="database or disk is full"):
        with store.atomic() as db:
            db.execute("INSERT INTO schema_migrations VALUES (?, ?)", ("x" * 1_000_000, 1.0))
    assert store.migrations()  # the store still works
    store.close()


def test_a_damaged_database_is_a_store_error(tmp_path):
    from assemblage.store import Store, StoreError

    (tmp_path / "studio.sqlite3").write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="database error"):
        Store(tmp_path)
