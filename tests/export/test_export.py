"""Choosing the format by extension, clear errors, and the `assemblage export` command."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from assemblage import AssemblageError, Genome
from assemblage.cli import app
from assemblage.export import FORMATS, ExportError, export, merged
from tests.export.conftest import GENOME

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


@pytest.mark.parametrize("name", ["a.fbx", "a", "a.glb.txt"])
def test_unknown_extension_is_one_clear_line(planar, tmp_path, name):
    with pytest.raises(ExportError) as e:
        export(planar, tmp_path / name)
    message = str(e.value)
    assert "\n" not in message and "unsupported export format" in message and ".glb" in message
    assert isinstance(e.value, AssemblageError)


def test_extension_is_case_insensitive(planar, tmp_path):
    assert export(planar, tmp_path / "A.GLB").stat().st_size > 0


def test_option_of_another_format_is_refused(planar, tmp_path):
    with pytest.raises(ExportError, match="'force' does not apply to .glb"):
        export(planar, tmp_path / "a.glb", force=True)


def test_a_folder_is_not_a_file_name(planar, tmp_path):
    (tmp_path / "a.glb").mkdir()
    with pytest.raises(ExportError, match="is a folder"):
        export(planar, tmp_path / "a.glb")


@pytest.fixture()
def genome_file(tmp_path):
    return Genome.from_texts(GENOME).save(tmp_path / "g.json")


@pytest.mark.parametrize("suffix", sorted(FORMATS))
def test_cli_exports_every_format(suffix, genome_file, tmp_path):
    out = tmp_path / f"art{suffix}"
    r = run("export", genome_file, "--n", 12, "--out", out)
    assert r.exit_code == 0, r.output
    assert out.stat().st_size > 0
    assert "objects → " in r.output


def test_cli_exports_a_saved_assemblage_with_a_library(planar, tmp_path):
    saved = planar.save(tmp_path / "objects.npz")
    library = tmp_path / "lib.toml"
    library.write_text(
        '[[objects]]\nprimitive = "cube"\n[[objects]]\nprimitive = "sphere"\n'
        '[[objects]]\nprimitive = "cone"\n'
    )
    r = run("export", saved, "--library", library, "--out", tmp_path / "a.usda")
    assert r.exit_code == 0, r.output
    assert "k2_cone" in (tmp_path / "a.usda").read_text()


def test_cli_bad_extension_fails_before_the_work(genome_file, tmp_path):
    r = run("export", genome_file, "--n", 12, "--out", tmp_path / "art.fbx")
    assert r.exit_code == 1
    assert "unsupported export format '.fbx'" in r.output
    assert "Traceback" not in r.output


def test_cli_warns_and_refuses_large_merged_meshes(genome_file, tmp_path, monkeypatch):
    monkeypatch.setattr(merged, "WARN_TRIANGLES", 10)
    r = run("export", genome_file, "--n", 12, "--out", tmp_path / "a.stl")
    assert r.exit_code == 0, r.output
    assert "warning:" in r.output and "triangles" in r.output
    monkeypatch.setattr(merged, "MAX_TRIANGLES", 100)
    r = run("export", genome_file, "--n", 12, "--out", tmp_path / "b.stl")
    assert r.exit_code == 1 and "--force" in r.output
    r = run("export", genome_file, "--n", 12, "--force", "--out", tmp_path / "b.stl")
    assert r.exit_code == 0, r.output


def test_export_help_has_an_example():
    r = run("export", "--help")
    assert r.exit_code == 0 and "Example:" in r.output


@pytest.mark.parametrize("suffix", [".glb", ".usdc", ".ply"])
@pytest.mark.parametrize("name", ["colour", "position"])
def test_non_finite_values_are_refused_before_writing(planar, tmp_path, suffix, name):
    from dataclasses import replace

    values = getattr(planar, name).copy()
    values[3, 1] = np.nan
    bad = replace(planar, **{name: values})
    with pytest.raises(
        ExportError,
        match=f"1 of {len(planar):,} objects have a non-finite {name} .first: object 3.",
    ):
        export(bad, tmp_path / f"a{suffix}")
    assert not (tmp_path / f"a{suffix}").exists()
