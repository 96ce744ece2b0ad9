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
    r = run(
        "breed",
        tmp_path / "g0",
        "--select",
        "2,5",
        "--keep",
        "5",
        "--lock",
        "x,y",
        "--replicate",
        "3:rotation",
        "--seed",
        8,
        "--out",
        tmp_path / "g1",
    )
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
        (
            lambda t: [
                "visualize",
                _bad_genome(
                    t,
                    json.dumps(
                        {"format": "assemblage-genome/1", "chromosomes": {**FIGURE_2, "x": "max(x"}}
                    ),
                ),
                "--out",
                t / "v",
            ],
            "chromosome 'x': expected ','",
        ),
        (
            lambda t: [
                "visualize",
                _bad_genome(
                    t,
                    json.dumps(
                        {"format": "assemblage-genome/1", "chromosomes": {**FIGURE_2, "hue": "x"}}
                    ),
                ),
                "--out",
                t / "v",
            ],
            "unknown chromosome 'hue'",
        ),
        (
            lambda t: [
                "visualize",
                Genome.from_texts(FIGURE_2).save(t / "g.json"),
                "--input",
                _bad_genome(t, "x"),
                "--out",
                t / "v",
            ],
            "unsupported image type '.json'",
        ),
        (
            lambda t: ["breed", t / "nowhere", "--select", "1", "--out", t / "o"],
            "no such population folder",
        ),
        (
            lambda t: [
                "breed",
                Population.random(seed=1).save(t / "p")[0].parent,
                "--select",
                "1,x",
                "--out",
                t / "o",
            ],
            "'x' is not an individual index",
        ),
        (
            lambda t: [
                "breed",
                Population.random(seed=1).save(t / "p")[0].parent,
                "--select",
                "12",
                "--out",
                t / "o",
            ],
            "parent index 12 is out of range",
        ),
        (
            lambda t: [
                "breed",
                Population.random(seed=1).save(t / "p")[0].parent,
                "--select",
                "1",
                "--lock",
                "hue",
                "--out",
                t / "o",
            ],
            "unknown chromosome 'hue'",
        ),
        (
            lambda t: [
                "breed",
                Population.random(seed=1).save(t / "p")[0].parent,
                "--replicate",
                "3-rotation",
                "--out",
                t / "o",
            ],
            "expected INDEX:CHROMOSOME",
        ),
        (
            lambda t: [
                "breed",
                Population.random(seed=1).save(t / "p")[0].parent,
                "--out",
                t / "o",
            ],
            "select at least one parent",
        ),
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
    ok = subprocess.run(
        [exe, "random", "--seed", "1", "--out", tmp_path / "p"], capture_output=True, text=True
    )
    assert ok.returncode == 0, ok.stderr
    bad = subprocess.run(
        [exe, "visualize", tmp_path / "nope.json", "--out", tmp_path / "v"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 1
    assert bad.stderr.strip().count("\n") == 0 and "no such genome file" in bad.stderr
    assert "Traceback" not in bad.stderr


def _commands(group=None, prefix=()):
    """Every leaf command of the CLI as its word path, e.g. ("sessions", "export")."""
    import typer

    group = group or typer.main.get_command(app)
    for name, command in sorted(group.commands.items()):
        if hasattr(command, "commands"):  # a group of subcommands
            yield from _commands(command, (*prefix, name))
        else:
            yield (*prefix, name)


def test_every_command_has_help_with_an_example():
    commands = list(_commands())
    assert len(commands) >= 12 and ("sessions", "import") in commands
    for words in commands:
        r = run(*words, "--help")
        assert r.exit_code == 0, words
        assert "Example:" in r.output and f"assemblage {' '.join(words)}" in r.output, words


def test_readme_commands_exist_with_the_options_they_show():
    """The README's command lines and `--help` stay in sync: each command and option exists."""
    import re

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    commands = set(_commands())
    seen, fenced = 0, False
    for line in readme.splitlines():
        fenced ^= line.startswith("```")
        if not (fenced and line.startswith("assemblage ")):
            continue
        words = line.split("#")[0].split()[1:]
        path = next(
            (c for c in sorted(commands, key=len, reverse=True) if tuple(words[: len(c)]) == c),
            None,
        )
        assert path is not None, f"README shows an unknown command: {line}"
        help_text = re.sub(r"\s+", " ", run(*path, "--help").output)
        for option in (w for w in words if w.startswith("--")):
            assert option in help_text, f"{option} of `{line.strip()}` is not in --help"
        seen += 1
    assert seen >= 10


def test_assemble_and_render_commands(tmp_path):
    g = Genome.from_texts({**FIGURE_2, "size": "0.5", "x": "x", "y": "y"}).save(tmp_path / "g.json")
    r = run("assemble", g, "--n", 16, "--out", tmp_path / "objects.npz")
    assert r.exit_code == 0, r.output
    assert "256 objects, coverage" in r.output
    from assemblage.assemble import Assemblage

    assert Assemblage.load(tmp_path / "objects.npz").count == 256
    r = run(
        "render",
        g,
        "--n",
        16,
        "--width",
        64,
        "--height",
        48,
        "--quality",
        "draft",
        "--scene",
        tmp_path / "s.pov",
        "--out",
        tmp_path / "img.png",
    )
    assert r.exit_code == 0, r.output
    from PIL import Image

    assert Image.open(tmp_path / "img.png").size == (64, 48)
    assert (tmp_path / "s.pov").read_text().count("object{O") == 256


def _image_file(tmp_path, kind):
    from PIL import Image

    if kind == "truncated":
        p = tmp_path / "t.png"
        Image.new("RGB", (64, 64), (9, 9, 9)).save(p)
        p.write_bytes(p.read_bytes()[:60])
    elif kind == "empty":
        p = tmp_path / "zero.png"
        p.write_bytes(b"")
    elif kind == "huge":
        import struct
        import zlib

        def chunk(k, d):
            return struct.pack(">I", len(d)) + k + d + struct.pack(">I", zlib.crc32(k + d))

        p = tmp_path / "huge.png"
        p.write_bytes(
            b"\x89PNG\r\n\x1a\n"
            + chunk(b"IHDR", struct.pack(">IIBBBBB", 90000, 90000, 8, 2, 0, 0, 0))
            + chunk(b"IEND", b"")
        )
    elif kind == "zero-size":
        import struct
        import zlib

        def chunk(k, d):
            return struct.pack(">I", len(d)) + k + d + struct.pack(">I", zlib.crc32(k + d))

        p = tmp_path / "nothing.png"
        p.write_bytes(
            b"\x89PNG\r\n\x1a\n"
            + chunk(b"IHDR", struct.pack(">IIBBBBB", 0, 0, 8, 2, 0, 0, 0))
            + chunk(b"IEND", b"")
        )
    else:  # wrong extension
        p = tmp_path / "photo.docx"
        Image.new("RGB", (4, 4)).save(p, format="PNG")
    return p


@pytest.mark.parametrize("kind", ["truncated", "empty", "huge", "zero-size", "wrong-extension"])
@pytest.mark.parametrize("command", ["render", "assemble", "visualize"])
def test_bad_images_are_one_line_and_exit_1(tmp_path, kind, command):
    g = Genome.from_texts(FIGURE_2).save(tmp_path / "g.json")
    image = _image_file(tmp_path, kind)
    out = tmp_path / (
        "o.png" if command == "render" else "o.npz" if command == "assemble" else "vis"
    )
    r = run(command, g, "--input", image, "--n", 8, "--out", out)
    assert r.exit_code == 1, r.output
    lines = [line for line in r.output.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and str(image) in lines[0], r.output


def test_render_refuses_bad_settings(tmp_path):
    g = Genome.from_texts(FIGURE_2).save(tmp_path / "g.json")
    r = run("render", g, "--quality", "ultra", "--out", tmp_path / "o.png")
    assert r.exit_code == 1 and "expected draft or final" in r.output
    ini = tmp_path / "evil.ini"
    ini.write_text("Post_Frame_Command=rm -rf /\n")
    r = run("render", g, "--ini", ini, "--out", tmp_path / "o.png")
    assert r.exit_code == 1 and "'Post_Frame_Command' is not allowed" in r.output
    lib = tmp_path / "lib.toml"
    lib.write_text('[[objects]]\nprimitive = "blob"\n')
    r = run("assemble", g, "--library", lib, "--out", tmp_path / "o.npz")
    assert r.exit_code == 1 and "unknown primitive 'blob'" in r.output


def test_render_camera_and_model_options(tmp_path):
    g = Genome.from_texts({**FIGURE_2, "size": "0.5", "x": "x", "y": "y"}).save(tmp_path / "g.json")
    r = run(
        "render",
        g,
        "--n",
        8,
        "--quality",
        "draft",
        "--elevation",
        45,
        "--azimuth",
        -60,
        "--width",
        64,
        "--height",
        48,
        "--out",
        tmp_path / "tilted.png",
    )
    assert r.exit_code == 0, r.output
    r = run(
        "render", g, "--n", 8, "--quality", "final", "--with-model", "--out", tmp_path / "x.png"
    )
    assert r.exit_code == 1 and "--with-model needs a 3D model" in r.output
    r = run(
        "render",
        g,
        "--n",
        8,
        "--quality",
        "draft",
        "--renderer",
        "preview",
        "--with-model",
        "--out",
        tmp_path / "x.png",
    )
    assert r.exit_code == 1 and "POV-Ray setting" in r.output


@pytest.mark.parametrize(
    "suffix, command", [(".npz", "assemble"), (".pov", "export"), (".glb", "export")]
)
def test_a_folder_as_output_is_refused_and_leaves_nothing(tmp_path, suffix, command):
    g = Genome.from_texts(FIGURE_2).save(tmp_path / "g.json")
    folder = tmp_path / f"out{suffix}"
    folder.mkdir()
    r = run(command, g, "--n", 4, "--out", folder)
    assert r.exit_code == 1 and "is a folder, expected a file name" in r.output
    assert [p.name for p in tmp_path.iterdir() if ".tmp-" in p.name] == []
