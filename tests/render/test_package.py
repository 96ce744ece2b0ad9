"""The render package loads its names on first use: light imports stay light, threads never race."""

from __future__ import annotations

import subprocess
import sys

import pytest

import assemblage.render as render


def run(code: str) -> str:
    done = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=False
    )
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_preview_alone_does_not_import_the_farm():
    out = run(
        "import sys, assemblage.render.preview\n"
        "print('assemblage.render.farm' in sys.modules, 'dask' in sys.modules)"
    )
    assert out == "False False"


def test_every_exported_name_resolves_to_its_module_object():
    from assemblage.render import final, preview

    assert render.render_povray is final.render_povray
    assert render.render_preview is preview.render_preview
    assert sorted(render.__all__) == sorted(set(render.__all__))
    for name in render.__all__:
        assert getattr(render, name) is not None
        assert name in dir(render)


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        render.nope  # noqa: B018


def test_threads_importing_different_renderers_first_all_succeed():
    code = (
        "import threading, importlib\n"
        "names = ['assemblage.render.final', 'assemblage.render.preview',\n"
        "         'assemblage.render.farm', 'assemblage.render.sheet', 'assemblage.render']\n"
        "errors = []\n"
        "def load(name):\n"
        "    try:\n"
        "        module = importlib.import_module(name)\n"
        "        if name == 'assemblage.render':\n"
        "            module.render_povray, module.render_preview, module.BackendSpec\n"
        "    except Exception as error:\n"
        "        errors.append(repr(error))\n"
        "threads = [threading.Thread(target=load, args=(n,)) for n in names * 2]\n"
        "[t.start() for t in threads]; [t.join() for t in threads]\n"
        "print(errors)\n"
    )
    assert run(code) == "[]"
