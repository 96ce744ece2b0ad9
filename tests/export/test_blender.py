"""Blender as a client: .glb, .usdc and .blend seen by Blender 4.5 (bpy), and Cycles renders.

Every Blender job runs in a child process (bpy is a process-wide singleton): the exporters' own
worker, and `tests/export/blender_probe.py` to look at files. Skipped, with the reason, where
bpy is not installed (scripts/setup.sh installs the extra `blender` on Python 3.11).
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image
from scipy.spatial import cKDTree

from assemblage import Genome, ImageCanvas
from assemblage.assemble import Assemblage, assemble
from assemblage.defaults import bundled_image
from assemblage.export import export
from assemblage.export.blender import BlenderUnavailable, bpy_missing
from assemblage.export.palette import delta_e
from assemblage.library import ObjectLibrary
from assemblage.render.shading import srgb_to_linear
from tests.export.conftest import GENOME
from tests.paths import MESHES

ROOT = Path(__file__).resolve().parents[2]
MISSING = bpy_missing()
needs_bpy = pytest.mark.skipif(MISSING is not None, reason=f"Blender (bpy) missing: {MISSING}")


@pytest.fixture(scope="module")
def small() -> Assemblage:
    """256 objects of the three kinds on the astronaut (n = 16)."""
    return assemble(
        Genome.from_texts(GENOME), ImageCanvas.open(bundled_image()), ObjectLibrary.default(), n=16
    )


def probe(path: Path, tmp_path: Path) -> dict[str, np.ndarray]:
    """What Blender draws of `path` (tests/export/blender_probe.py in a child process)."""
    out = tmp_path / f"{path.name}.probe.npz"
    run = subprocess.run(
        [sys.executable, "-m", "tests.export.blender_probe", str(path), str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert run.returncode == 0 and out.is_file(), run.stderr[-3000:]
    with np.load(out) as data:
        return {name: data[name] for name in data.files}


def in_blender(position: np.ndarray) -> np.ndarray:
    """The assemblage's Y-up coordinates (x, y, z) as Blender's Z-up ones (x, −z, y)."""
    p = np.asarray(position, np.float64)
    return np.c_[p[:, 0], -p[:, 2], p[:, 1]]


def matched(a: Assemblage, position: np.ndarray) -> np.ndarray:
    """(k,) the object of `a` at each of Blender's instance positions (each found once)."""
    distance, index = cKDTree(in_blender(a.position)).query(position)
    assert distance.max() < 1e-4
    assert len(np.unique(index)) == len(a) == len(position)
    return index


@needs_bpy
@pytest.mark.parametrize("suffix", [".glb", ".usdc"])
def test_imports_show_every_object_in_its_palette_colour(small, suffix, tmp_path):
    """Blender's glTF and USD importers: one instance per object where it belongs, coloured by
    the palette materials within the palette's error (all 256 colours fit in a 256 palette; a
    64-colour palette keeps the mean error small)."""
    path = export(small, tmp_path / f"a{suffix}", palette=64)
    seen = probe(path, tmp_path)
    index = matched(small, seen["position"])
    exact = srgb_to_linear(small.colour[index])
    error = delta_e(exact, seen["colour"])
    assert error.mean() < 3 and error.max() < 20, (error.mean(), error.max())


@needs_bpy
def test_blend_has_the_exact_colours_and_every_instance(small, tmp_path):
    path = export(small, tmp_path / "a.blend")
    seen = probe(path, tmp_path)
    matched(small, seen["position"])
    np.testing.assert_array_equal(seen["colour"], srgb_to_linear(small.colour))
    np.testing.assert_allclose(seen["points"], small.position, atol=1e-7)
    assert seen["model"] == -1  # an image has no source model


@needs_bpy
def test_blend_of_a_mesh_assemblage_holds_the_source_model(tmp_path):
    """The model is its own object, in the assemblage's frame, hidden in renders by default."""
    from assemblage import MeshCanvas

    canvas = MeshCanvas.open(MESHES / "hand_lowres.obj")
    a = assemble(Genome.from_texts(GENOME), canvas, ObjectLibrary.default(), n=12)
    seen = probe(export(a, tmp_path / "hand.blend", source=canvas), tmp_path)
    matched(a, seen["position"])
    assert seen["model"] == -len(canvas.faces)


def luminance(path: Path) -> np.ndarray:
    return np.asarray(Image.open(path).convert("L"), np.float64).ravel()


@needs_bpy
def test_cycles_render_looks_like_the_povray_render(small, tmp_path):
    """Same camera, light and colours: luminance correlation with POV-Ray's render and with the
    preview of the same view > 0.8."""
    from assemblage.render import render_povray, render_preview
    from assemblage.render.cycles import render_cycles

    a = assemble(
        Genome.from_texts(GENOME), ImageCanvas.open(bundled_image()), ObjectLibrary.default(), n=32
    )
    cycles = render_cycles(
        a, tmp_path / "c.png", size=(160, 120), samples=8, blend=tmp_path / "c.blend"
    )
    povray = render_povray(a, tmp_path / "p.png", size=(160, 120), quality="draft")
    assert Image.open(cycles).size == (160, 120) and (tmp_path / "c.blend").is_file()
    r = np.corrcoef(luminance(cycles), luminance(povray))[0, 1]
    assert r > 0.8, r
    Image.fromarray(render_preview(a, (160, 120))).save(tmp_path / "v.png")
    r = np.corrcoef(luminance(cycles), luminance(tmp_path / "v.png"))[0, 1]
    assert r > 0.8, r


def test_without_bpy_blender_work_is_one_clear_error(small, tmp_path, monkeypatch):
    import importlib.util

    from assemblage.render.cycles import render_cycles
    from assemblage.render.povray import RenderError

    real = importlib.util.find_spec
    monkeypatch.setattr(
        importlib.util, "find_spec", lambda name, *a: None if name == "bpy" else real(name, *a)
    )
    message = bpy_missing()
    assert message is not None and ("assemblage[blender]" in message or "Python 3.11" in message)
    with pytest.raises(BlenderUnavailable, match=".blend export needs Blender"):
        export(small, tmp_path / "a.blend")
    with pytest.raises(RenderError, match="rendering with Cycles needs Blender"):
        render_cycles(small, tmp_path / "a.png")
    assert not list(tmp_path.iterdir())


def test_cycles_is_not_the_farm_renderer(tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    g = Genome.from_texts(GENOME).save(tmp_path / "g.json")
    for farm in (["--slices", "2"], ["--scheduler", "local"]):
        r = CliRunner().invoke(
            app, ["render", str(g), "--renderer", "cycles", *farm, "--out", str(tmp_path / "o.png")]
        )
        assert r.exit_code == 1 and "POV-Ray is the render farm's renderer" in r.output, r.output


@needs_bpy
def test_export_command_writes_a_blend_framed_for_its_size(tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    g = Genome.from_texts(GENOME).save(tmp_path / "g.json")
    out = tmp_path / "art.blend"
    args = ["export", str(g), "--n", "8", "--width", "64", "--height", "48", "--out", str(out)]
    r = CliRunner().invoke(app, args)
    assert r.exit_code == 0 and out.stat().st_size > 0, r.output
    r = CliRunner().invoke(app, [*args[:-1], str(tmp_path / "a.glb")])
    assert r.exit_code == 1 and "--width and --height" in r.output
