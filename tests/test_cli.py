"""The command line: random, visualize, breed, demo; bad input gives one line and exit != 0."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from assemblage import Genome, Population
from assemblage.cli import app
from tests.conftest import FIGURE_2

runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def test_random_writes_genome_files(tmp_path):
    r = run("random", "--seed", 3, "--count", 9, "--out", tmp_path / "pop")
    assert r.exit_code == 0, r.output
    files = sorted(p.name for p in (tmp_path / "pop").iterdir())
    assert files == [f"{i:02d}.json" for i in range(9)]
    assert Population.load(tmp_path / "pop").individuals == Population.random(9, seed=3).individuals


def test_visualize_writes_the_five_maps_and_the_sheet(tmp_path):
    g = Genome.from_texts(FIGURE_2).save(tmp_path / "g.json")
    r = run("visualize", g, "--n", 64, "--out", tmp_path / "vis")
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in (tmp_path / "vis").iterdir())
    assert names == sorted(["type.png", "rotation.png", "size.png", "x.png", "y.png", "sheet.png"])


def test_breed_scripted_choices(tmp_path):
    run("random", "--seed", 4, "--out", tmp_path / "g0")
    r = run("breed", tmp_path / "g0", "--select", "2,5", "--keep", "5", "--lock", "x,y",
            "--replicate", "3:rotation", "--seed", 8, "--out", tmp_path / "g1")
    assert r.exit_code == 0, r.output
    g0, g1 = Population.load(tmp_path / "g0"), Population.load(tmp_path / "g1")
    expected = g0.breed([2, 5], keep=[5], lock=["x", "y"], replicate=(3, "rotation"), seed=8)
    assert g1.individuals == expected.individuals
    assert g1[0] == g0[5] and g1.generation == 1


def test_demo_is_the_main_job(tmp_path):
    r = run("demo", "--out", tmp_path / "out", "--n", 32)
    assert r.exit_code == 0, r.output
    for gen in ("generation-0", "generation-1"):
        assert len(list((tmp_path / "out" / gen).glob("*.json"))) == 9
        assert len(list((tmp_path / "out" / gen).glob("*/sheet.png"))) == 9


def _bad_genome(tmp_path, text):
    p = tmp_path / "bad.json"
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "args, words",
    [
        (lambda t: ["visualize", t / "missing.json", "--out", t / "v"], "no such genome file"),
        (lambda t: ["visualize", _bad_genome(t, "{oops"), "--out", t / "v"], "not valid JSON"),
        (lambda t: ["visualize", _bad_genome(t, json.dumps({"format": "assemblage-genome/1", "chromosomes": {**FIGURE_2, "x": "max(x"}})), "--out", t / "v"], "chromosome 'x': expected ','"),
        (lambda t: ["visualize", _bad_genome(t, json.dumps({"format": "assemblage-genome/1", "chromosomes": {**FIGURE_2, "hue": "x"}})), "--out", t / "v"], "unknown chromosome 'hue'"),
        (lambda t: ["visualize", Genome.from_texts(FIGURE_2).save(t / "g.json"), "--input", _bad_genome(t, "x"), "--out", t / "v"], "unsupported image type '.json'"),
        (lambda t: ["breed", t / "nowhere", "--select", "1", "--out", t / "o"], "no such population folder"),
        (lambda t: ["breed", Population.random(seed=1).save(t / "p")[0].parent, "--select", "1,x", "--out", t / "o"], "'x' is not an individual index"),
        (lambda t: ["breed", Population.random(seed=1).save(t / "p")[0].parent, "--select", "12", "--out", t / "o"], "parent index 12 is out of range"),
        (lambda t: ["breed", Population.random(seed=1).save(t / "p")[0].parent, "--select", "1", "--lock", "hue", "--out", t / "o"], "unknown chromosome 'hue'"),
        (lambda t: ["breed", Population.random(seed=1).save(t / "p")[0].parent, "--replicate", "3-rotation", "--out", t / "o"], "expected INDEX:CHROMOSOME"),
        (lambda t: ["breed", Population.random(seed=1).save(t / "p")[0].parent, "--out", t / "o"], "select at least one parent"),
    ],
)
def test_bad_input_is_one_clear_line(tmp_path, args, words):
    r = run(*args(tmp_path))
    assert r.exit_code == 1
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1, r.output
    assert lines[0].startswith("error:") and words in lines[0], lines[0]
    assert "Traceback" not in r.output


def test_console_script_exit_status(tmp_path):
    exe = Path(sys.executable).with_name("assemblage")
    ok = subprocess.run([exe, "random", "--seed", "1", "--out", tmp_path / "p"], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run([exe, "visualize", tmp_path / "nope.json", "--out", tmp_path / "v"], capture_output=True, text=True)
    assert bad.returncode == 1
    assert bad.stderr.strip().count("\n") == 0 and "no such genome file" in bad.stderr
    assert "Traceback" not in bad.stderr


def test_every_command_documents_an_example():
    for command in ("random", "visualize", "breed", "demo"):
        r = run(command, "--help")
        assert r.exit_code == 0 and "Example:" in r.output, command
