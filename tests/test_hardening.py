"""Hardening (issue 14): each defect of hostile or unlucky input, shown fixed.

Every test here failed before its fix; the bad-input corpus and its property tests are in
`test_hardening_corpus.py`, the farm's TLS and the studio's access checks in their own files.
"""

from __future__ import annotations

import os
import threading
import warnings

import numpy as np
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


# -- 7. atomic writes --------------------------------------------------------------------------
def _half_then_fail(monkeypatch, target_module, name):
    """Make `target_module.name(src, dst)` write half a file at dst, then fail (a full disk)."""

    def broken(src, dst, *args, **kwargs):
        with open(dst, "wb") as f:
            f.write(b"\x89PNG half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(target_module, name, broken)


def test_povray_result_replaces_the_output_atomically(tmp_path, monkeypatch):
    import errno
    import shutil

    from assemblage.render import povray

    if shutil.which("povray") is None:
        pytest.skip("povray is installed by scripts/setup.sh")
    scene = tmp_path / "s.pov"
    scene.write_text("camera { location <0, 0, -3> look_at 0 }\nsphere { 0, 1 pigment { rgb 1 } }")
    out = tmp_path / "out.png"
    out.write_bytes(b"the previous image")

    def cross_device(*args):
        raise OSError(errno.EXDEV, "Invalid cross-device link")

    monkeypatch.setattr(os, "rename", cross_device)  # the temporary folder on another disk
    _half_then_fail(monkeypatch, shutil, "copyfile")
    _half_then_fail(monkeypatch, shutil, "copy2")
    with pytest.raises(OSError):
        povray.run_povray(scene, out, size=(16, 16))
    assert out.read_bytes() == b"the previous image"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.png", "s.pov"]


def test_cli_png_writes_are_atomic(tmp_path, monkeypatch):
    from PIL import Image
    from typer.testing import CliRunner

    from assemblage import Genome
    from assemblage.cli import app

    g = Genome.from_texts({"type": "x", "rotation": "y", "size": "0.5", "x": "x", "y": "y"})
    g.save(tmp_path / "g.json")
    out = tmp_path / "quick.png"
    out.write_bytes(b"the previous image")

    def broken_save(self, fp, *args, **kwargs):
        with open(fp, "wb") as f:
            f.write(b"\x89PNG half")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(Image.Image, "save", broken_save)
    monkeypatch.setenv("ASSEMBLAGE_NO_GL", "1")
    args = ["render", tmp_path / "g.json", "--n", 8, "--width", 32, "--height", 24]
    r = CliRunner().invoke(app, [str(a) for a in [*args, "--quality", "draft", "--out", out]])
    assert r.exit_code != 0
    assert out.read_bytes() == b"the previous image"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.json", "quick.png"]


# -- 8. the image size limit -------------------------------------------------------------------
def png_header(width: int, height: int) -> bytes:
    """A PNG that declares width × height RGB pixels (its pixel data is one empty IDAT)."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return (
            struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
        )

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", b"") + chunk(b"IEND", b"")


@pytest.mark.parametrize("side", [11_000, 20_000])  # Pillow warns (121M) and errs (400M)
def test_a_large_image_meets_our_pixel_limit(tmp_path, side):
    from assemblage import ImageCanvas

    path = tmp_path / "large.png"
    path.write_bytes(png_header(side, side))
    with pytest.raises(InputError, match="pixels is larger than the limit of 120,000,000"):
        ImageCanvas.open(path)


def test_an_image_below_our_limit_opens_whatever_pillow_thinks(tmp_path, monkeypatch):
    from PIL import Image

    from assemblage import ImageCanvas

    path = tmp_path / "small.png"
    Image.new("RGB", (40, 40), (200, 10, 10)).save(path)
    monkeypatch.setattr(Image, "MAX_IMAGE_PIXELS", 1000)  # 1,600 pixels: Pillow warns
    assert ImageCanvas.open(path).size == (40, 40)


# -- 9. child processes ------------------------------------------------------------------------
HANGING = "import time\ntime.sleep(600)\n"

PARENT = """
import sys
from pathlib import Path
import numpy as np
from assemblage.canvas import uvlayout
uvlayout.WORKER = Path(sys.argv[1])
v = np.eye(3, dtype=np.float32)
print("started", flush=True)
uvlayout.xatlas_layout(v, np.array([[0, 1, 2]]), timeout=600)
"""


def _children_of(pid: int) -> list[int]:
    from pathlib import Path

    found = []
    for status in Path("/proc").glob("[0-9]*/status"):
        try:
            fields = dict(
                line.split(":\t", 1) for line in status.read_text().splitlines() if ":\t" in line
            )
        except OSError:
            continue
        if fields.get("PPid", "").strip() == str(pid):
            found.append(int(status.parent.name))
    return found


def _alive(pid: int) -> bool:
    from pathlib import Path

    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads /proc (Linux)")
def test_xatlas_child_dies_with_a_killed_parent_and_has_its_own_session(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    hang = tmp_path / "hang.py"
    hang.write_text(HANGING)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    parent = subprocess.Popen(
        [sys.executable, "-c", PARENT, str(hang)], stdout=subprocess.PIPE, env=env
    )
    try:
        assert parent.stdout.readline().strip() == b"started"
        deadline = time.monotonic() + 30
        while not (children := _children_of(parent.pid)) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert children, "the xatlas child did not start"
        child = children[0]
        while "hang.py" not in open(f"/proc/{child}/cmdline").read():  # setpriv has exec'd
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert os.getsid(child) == child != os.getsid(parent.pid)  # a session of its own
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        deadline = time.monotonic() + 10
        while _alive(child) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not _alive(child), "the xatlas child outlived its killed parent"
    finally:
        if parent.poll() is None:
            parent.kill()
        for pid in _children_of(parent.pid):
            os.kill(pid, signal.SIGKILL)
        parent.wait()
        parent.stdout.close()


def test_no_preexec_fn_in_child_processes():
    """preexec_fn runs Python between fork and exec: unsafe in a process with threads."""
    import ast
    from pathlib import Path

    import assemblage

    for path in Path(assemblage.__file__).parent.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.keyword):
                assert node.arg != "preexec_fn", f"{path.name}: preexec_fn"


def test_the_no_opengl_preview_fallback_has_a_timeout(tmp_path, monkeypatch):
    from assemblage import Genome, ImageCanvas, ObjectLibrary, assemble
    from assemblage.defaults import bundled_image
    from assemblage.errors import RenderError
    from assemblage.render import preview

    slow = tmp_path / "povray"
    slow.write_text("#!/bin/sh\nsleep 600\n")
    slow.chmod(0o755)
    monkeypatch.setenv("ASSEMBLAGE_POVRAY", str(slow))

    def no_gl():
        raise preview.PreviewUnavailable("no OpenGL here")

    monkeypatch.setattr(preview, "default_renderer", no_gl)
    monkeypatch.setattr(preview, "FALLBACK_TIMEOUT", 1.0)
    g = Genome.from_texts({"type": "x", "rotation": "y", "size": "0.5", "x": "x", "y": "y"})
    a = assemble(g, ImageCanvas.open(bundled_image("astronaut")), ObjectLibrary.default(), 8)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the fallback's one-line notice (once per process)
        result = _in_thread(lambda: preview.render_preview(a, size=(32, 24)), timeout=60)
    assert isinstance(result, RenderError) and "did not finish within 1 s" in str(result)


# -- 10. the preview cache key -----------------------------------------------------------------
def test_a_preview_is_stored_under_the_key_of_the_settings_it_was_made_with(tmp_path, monkeypatch):
    import json

    from assemblage.store import Store
    from assemblage.studio import session as session_module
    from assemblage.studio.session import StudioSession, StudioSettings

    store = Store(tmp_path)
    s = StudioSession.open(store, "k", settings=StudioSettings(n=16, seed=1, preview=(32, 24)))
    used = []
    real_assemble, real_canvas = session_module.assemble, s.canvas

    def assemble(genome, canvas, library, n, **options):
        used.append(n)
        return real_assemble(genome, canvas, library, n, **options)

    def canvas(*args):  # the person changes the grid while the preview is being made
        if not used:
            StudioSession(store, "k").update_settings(n=24)
            s.reload()
        return real_canvas(*args)

    monkeypatch.setattr(session_module, "assemble", assemble)
    monkeypatch.setattr(
        session_module, "preview_image", lambda a, size, **_: np.zeros((24, 32, 3), "u1")
    )
    monkeypatch.setattr(s, "canvas", canvas)
    png, stats = s.preview_path(0)
    assert used == [16]
    old = StudioSettings(n=16, seed=1, preview=(32, 24))
    state = session_module._State(old, s.library_doc, s.input_id)
    assert png.stem == s._key(s.population[0], [32, 24], "black", 0, state=state)
    assert json.loads(png.with_suffix(".json").read_text())["count"] == stats["count"]
    store.close()


# -- 11. library mesh paths and recorded checksums ---------------------------------------------
@pytest.mark.parametrize("where", ["../outside.obj", "ABSOLUTE", "link.obj"])
def test_a_library_file_cannot_name_a_mesh_outside_its_folder(tmp_path, where):
    from assemblage.library import LibraryError, ObjectLibrary

    (tmp_path / "outside.obj").write_text(TETRA)
    folder = tmp_path / "library"
    folder.mkdir()
    (folder / "link.obj").symlink_to(tmp_path / "outside.obj")
    name = str(tmp_path / "outside.obj") if where == "ABSOLUTE" else where
    (folder / "lib.toml").write_text(f'[[objects]]\nmesh = "{name}"\n')
    with pytest.raises(LibraryError, match="object 1: mesh .*(relative to|outside) the library"):
        ObjectLibrary.load(folder / "lib.toml")


def test_a_library_mesh_inside_the_folder_still_loads(tmp_path):
    from assemblage.library import ObjectLibrary

    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "t.obj").write_text(TETRA)
    (tmp_path / "lib.toml").write_text('[[objects]]\nmesh = "meshes/../meshes/t.obj"\n')
    assert ObjectLibrary.load(tmp_path / "lib.toml").names == ["t"]


def test_an_npz_library_mesh_is_checked_against_its_recorded_sha256(tmp_path):
    from assemblage import Genome, ImageCanvas, assemble
    from assemblage.assemble import Assemblage
    from assemblage.defaults import bundled_image
    from assemblage.library import ObjectLibrary, load_mesh, primitive

    mesh = tmp_path / "t.obj"
    mesh.write_text(TETRA)
    library = ObjectLibrary((primitive("cube"), load_mesh(mesh)))
    g = Genome.from_texts({"type": "x", "rotation": "y", "size": "0.5", "x": "x", "y": "y"})
    a = assemble(g, ImageCanvas.open(bundled_image("astronaut")), library, 8)
    a.save(tmp_path / "a.npz")
    assert Assemblage.load(tmp_path / "a.npz").library.names == ["cube", "t"]
    mesh.write_text(TETRA.replace("v 0 0 1", "v 0 0 2"))  # another file at the recorded path
    with pytest.raises(InputError, match="'t.obj' has changed since the assemblage was made"):
        Assemblage.load(tmp_path / "a.npz")
