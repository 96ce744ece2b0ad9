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
