"""`assemblage sessions list|export|import`."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from assemblage.cli import app
from assemblage.store import Store
from assemblage.studio.session import StudioSession, StudioSettings

runner = CliRunner()


def test_list_export_import(tmp_path):
    store = Store(tmp_path / "a")
    s = StudioSession.open(store, "portrait", settings=StudioSettings(n=16, seed=4))
    s.toggle_parent(1)
    s.breed(seed=3)
    store.close()
    r = runner.invoke(app, ["sessions", "list", "--data", str(tmp_path / "a")])
    assert r.exit_code == 0 and "portrait" in r.output and "generation 1" in r.output
    out = tmp_path / "portrait.json"
    r = runner.invoke(
        app, ["sessions", "export", "portrait", "--out", str(out), "--data", str(tmp_path / "a")]
    )
    assert r.exit_code == 0, r.output
    assert json.loads(out.read_text())["format"] == "assemblage-session/1"
    r = runner.invoke(
        app, ["sessions", "import", str(out), "--name", "copy", "--data", str(tmp_path / "b")]
    )
    assert r.exit_code == 0, r.output
    other = Store(tmp_path / "b")
    assert StudioSession(other, "copy").population.generation == 1
    other.close()


def test_errors_are_one_line(tmp_path):
    for args, words in (
        (
            ["sessions", "export", "nope", "--out", str(tmp_path / "x.json")],
            "no session named 'nope'",
        ),
        (["sessions", "import", str(tmp_path / "missing.json")], "no such file"),
    ):
        r = runner.invoke(app, [*args, "--data", str(tmp_path)])
        assert r.exit_code == 1 and words in r.output and len(r.output.strip().splitlines()) == 1, (
            r.output
        )
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something-else"}')
    r = runner.invoke(app, ["sessions", "import", str(bad), "--data", str(tmp_path)])
    assert r.exit_code == 1 and "not an exported session" in r.output
