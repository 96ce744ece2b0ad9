"""POV-Ray scenes and renders with the real `povray` binary."""

from __future__ import annotations

import subprocess

import numpy as np
import pytest
from PIL import Image

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.library import LibraryObject, ObjectLibrary, primitive
from assemblage.render.camera import Camera
from assemblage.render.final import render_povray
from assemblage.render.povray import (
    RenderError,
    read_ini,
    run_povray,
    sanitise,
    write_scene,
)
from tests.golden import check_golden
from tests.paths import MESHES


def grid_genome(**texts) -> Genome:
    base = {"type": "0", "rotation": "0", "size": "0.5", "x": "x", "y": "y"}
    return Genome.from_texts({**base, **texts})


def render(a, tmp_path, size=(160, 120), quality="draft", **kw) -> np.ndarray:
    out = render_povray(a, tmp_path / "r.png", size=size, quality=quality, **kw)
    return np.asarray(Image.open(out).convert("RGB"))


@pytest.fixture(scope="module")
def quadrants(tmp_path_factory):
    """80×60 image: red top-left, green top-right, blue bottom-left, white bottom-right."""
    a = np.zeros((60, 80, 3), np.uint8)
    a[:30, :40] = (255, 0, 0)
    a[:30, 40:] = (0, 255, 0)
    a[30:, :40] = (0, 0, 255)
    a[30:, 40:] = (255, 255, 255)
    p = tmp_path_factory.mktemp("img") / "quadrants.png"
    Image.fromarray(a).save(p)
    return ImageCanvas.open(p)


def test_render_is_upright_and_keeps_the_colours(quadrants, tmp_path):
    a = assemble(grid_genome(), quadrants, None, 40)  # tiling cubes
    img = render(a, tmp_path, size=(160, 120)).astype(int)
    h, w, _ = img.shape
    corners = {
        "top-left": img[h // 4, w // 4],
        "top-right": img[h // 4, 3 * w // 4],
        "bottom-left": img[3 * h // 4, w // 4],
        "bottom-right": img[3 * h // 4, 3 * w // 4],
    }
    expected = {
        "top-left": (255, 0, 0),
        "top-right": (0, 255, 0),
        "bottom-left": (0, 0, 255),
        "bottom-right": (255, 255, 255),
    }
    for where, rgb in expected.items():
        assert np.abs(corners[where] - rgb).max() <= 6, (where, corners[where])


def test_dense_assemblage_has_the_mean_colour_of_the_source(astronaut, tmp_path):
    a = assemble(grid_genome(), astronaut, None, 96)
    img = render(a, tmp_path, size=(192, 192)).astype(float) / 255
    source = (
        np.asarray(
            Image.fromarray((astronaut.rgb * 255).astype(np.uint8)).resize(
                (192, 192), Image.Resampling.BOX
            )
        )
        / 255
    )
    # The camera frames the canvas with a small margin: compare the central 90 %.
    c = slice(10, -10)
    np.testing.assert_allclose(
        img[c, c].mean(axis=(0, 1)), source[c, c].mean(axis=(0, 1)), atol=0.03
    )


def test_golden_planar_render(astronaut, tmp_path):
    g = Genome.from_texts(
        {
            "type": "x",
            "rotation": "*(x, y)",
            "size": "+(0.2, image)",
            "x": "+(x, *(0.02, sin(*(40, y))))",
            "y": "y",
        }
    )
    a = assemble(g, astronaut, ObjectLibrary.from_names(["cube", "sphere", "pyramid", "torus"]), 48)
    check_golden("planar-draft", render(a, tmp_path, size=(160, 160)))


def test_final_quality_and_ini_overrides(astronaut, tmp_path):
    a = assemble(grid_genome(type="x", rotation="y"), astronaut, None, 16)
    ini = tmp_path / "user.ini"
    ini.write_text("; smaller and no antialiasing\nWidth=64\nHeight=48\nAntialias=Off\n")
    img = render(a, tmp_path, size=(160, 120), quality="final", ini=ini)
    assert img.shape == (48, 64, 3)


def test_scene_is_compact_and_streamed(astronaut, tmp_path):
    a = assemble(grid_genome(type="x", rotation="y"), astronaut, None, 64)
    path = write_scene(a, tmp_path / "s.pov", size=(320, 240))
    text = path.read_text()
    assert text.count("object{O") == a.count
    assert text.count("#declare O") == 3  # each library object once
    assert "box {" in text and "sphere {" in text and "mesh2 {" in text
    assert path.stat().st_size / a.count <= 150


def test_general_orientations_use_a_matrix(tmp_path):
    rng = np.random.default_rng(0)
    k = 50
    normal = rng.normal(size=(k, 3))
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    tangent = np.cross(normal, [0.3, 0.5, 0.8])
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    from assemblage.assemble import Assemblage

    a = Assemblage(
        kind=rng.integers(0, 3, k),
        position=rng.normal(size=(k, 3)),
        normal=normal,
        tangent=tangent,
        angle=rng.random(k) * 6,
        scale=rng.random(k) * 0.3 + 0.05,
        colour=rng.random((k, 3)),
        uv=rng.random((k, 2)),
        meta={"canvas": "MeshCanvas"},
    )
    path = write_scene(a, tmp_path / "m.pov", size=(120, 90))
    assert path.read_text().count(" matrix<") == k
    run_povray(path, tmp_path / "m.png", size=(120, 90))
    img = np.asarray(Image.open(tmp_path / "m.png"))
    assert img.max() > 0  # something was drawn: the perspective camera frames the objects


def test_camera_matrix_matches_povray_projection(tmp_path):
    """A sphere projected with Camera.project lands where POV-Ray draws it."""
    from assemblage.assemble import Assemblage

    a = Assemblage(
        kind=[1],
        position=[[0.3, -0.2, 0.1]],
        normal=[[0, 0, 1]],
        tangent=[[1, 0, 0]],
        angle=[0],
        scale=[0.1],
        colour=[[1, 1, 1]],
        uv=[[0, 0]],
    )
    for cam in (
        Camera((0.5, -1.5, 1.0), (0, 0, 0), (0, 0, 1), "perspective", fov=40),
        Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), "orthographic", extent=1.2),
    ):
        out = render_povray(a, tmp_path / "p.png", size=(200, 150), quality="draft", camera=cam)
        img = np.asarray(Image.open(out).convert("L")).astype(float)
        rows, cols = np.nonzero(img > 20)
        centre = np.array([cols.mean() + 0.5, rows.mean() + 0.5])
        expected = cam.project(np.array([[0.3, -0.2, 0.1]]), (200, 150))[0]
        assert np.linalg.norm(centre - expected) < 2.0, (cam.projection, centre, expected)


HOSTILE = 'cube } #include "/etc/passwd" #declare X = 1; //\n#system("rm -rf /")'


def test_hostile_library_names_cannot_inject_sdl(tmp_path):
    cube = primitive("cube")
    evil = LibraryObject(
        HOSTILE, cube.vertices, cube.faces, primitive=None, source=str(tmp_path / 'ev"il\n.obj')
    )
    lib = ObjectLibrary((evil, primitive("sphere")))
    from assemblage.assemble import Assemblage

    a = Assemblage(
        kind=[0, 1],
        position=[[0, 0, 0], [0.3, 0, 0]],
        normal=[[0, 0, 1]] * 2,
        tangent=[[1, 0, 0]] * 2,
        angle=[0, 0],
        scale=[0.2, 0.2],
        colour=[[1, 0, 0]] * 2,
        uv=[[0, 0]] * 2,
        library=lib,
        meta={"genome": HOSTILE},
    )
    path = write_scene(a, tmp_path / "h.pov", size=(64, 48))
    text = path.read_text()
    assert "#include" not in text and "#system" not in text and 'passwd"' not in text
    assert 'ev"il' not in text
    for line in text.splitlines():
        if line.startswith("//"):
            assert all(ch not in line for ch in '{}";')
    run_povray(path, tmp_path / "h.png", size=(64, 48))  # still a valid scene
    assert "\n" not in sanitise("a\nb") and sanitise('x"}{#') == "x____"


def test_paths_with_spaces_and_quotes(astronaut, tmp_path):
    a = assemble(grid_genome(), astronaut, None, 8)
    folder = tmp_path / 'my "renders" +W9 folder'
    out = render_povray(
        a, folder / "out file.png", size=(40, 30), quality="draft", scene=folder / "scene +I.pov"
    )
    assert out.exists() and Image.open(out).size == (40, 30)
    assert (folder / "scene +I.pov").exists()


def test_missing_povray_binary_says_how_to_install(astronaut, tmp_path, monkeypatch):
    monkeypatch.setenv("ASSEMBLAGE_POVRAY", "povray-that-does-not-exist")
    with pytest.raises(RenderError, match="apt-get install povray"):
        render_povray(assemble(grid_genome(), astronaut, None, 4), tmp_path / "x.png", size=(8, 8))


def test_scene_errors_are_one_clear_line(tmp_path):
    bad = tmp_path / "bad.pov"
    bad.write_text(
        "#version 3.7;\ncamera { location <0,0,-3> look_at 0 }\n"
        "sphere { <0,0,0>, 1 pigment { colour Nope } }\n"
    )
    with pytest.raises(RenderError) as info:
        run_povray(bad, tmp_path / "bad.png", size=(16, 16))
    message = str(info.value)
    assert message.startswith("povray: ") and "\n" not in message
    assert "Nope" in message or "identifier" in message or "Parse Error" in message
    assert not (tmp_path / "bad.png").exists()


def test_timeout_leaves_no_povray_behind(tmp_path):
    slow = tmp_path / "slow.pov"
    slow.write_text(
        "#version 3.7;\ncamera { location <0,0,-3> look_at 0 }\nlight_source { <0,5,-5> rgb 1 }\n"
        "#declare i = 0; #while (i < 20000000) #declare i = i + 1; #end\n"
        "sphere { 0, 1 pigment { rgb 1 } }\n"
    )
    started = []
    with pytest.raises(RenderError, match="did not finish"):
        run_povray(slow, tmp_path / "slow.png", size=(16, 16), timeout=1.0, on_start=started.append)
    pid = started[0].pid
    assert started[0].poll() is not None
    assert (
        subprocess.run(
            ["ps", "-o", "pid=", "-g", str(pid)], capture_output=True, text=True
        ).stdout.strip()
        == ""
    )


@pytest.mark.parametrize(
    "text, words",
    [
        ("Pre_Scene_Command=touch /tmp/pwned\n", "'Pre_Scene_Command' is not allowed"),
        ("Output_File_Name=/etc/x.png\n", "'Output_File_Name' is not allowed"),
        ("Library_Path=/\n", "'Library_Path' is not allowed"),
        ("Width 800\n", "expected Key=Value"),
        ("Width=80 0\n", "is not a plain number"),
        ("Quality=$(reboot)\n", "is not a plain number"),
    ],
)
def test_ini_overrides_are_restricted(tmp_path, text, words):
    p = tmp_path / "x.ini"
    p.write_text(text)
    with pytest.raises(
        RenderError, match=words.replace("(", r"\(").replace(")", r"\)").replace("$", r"\$")
    ):
        read_ini(p)
    assert read_ini_ok(tmp_path) == {"Width": "320", "Antialias": "On"}


def read_ini_ok(tmp_path):
    p = tmp_path / "ok.ini"
    p.write_text("[settings]\nWidth=320 ; comment\n\nAntialias=On\n")
    return read_ini(p)


def test_source_model_rendered_underneath(tmp_path, monkeypatch):
    from assemblage.canvas.mesh import MeshCanvas

    monkeypatch.setenv("ASSEMBLAGE_CACHE", str(tmp_path / "cache"))
    canvas = MeshCanvas.open(MESHES / "spot_triangulated.obj")
    g = Genome.from_texts({"type": "0", "rotation": "0", "size": "0.4", "x": "x", "y": "y"})
    a = assemble(g, canvas, None, 24)
    text_path = write_scene(a, tmp_path / "m.pov", size=(120, 90), model=canvas.model())
    text = text_path.read_text()
    assert text.count("mesh2 {") == 2 and "srgb <0.62,0.62,0.62>" in text  # pyramid + the model
    bare = np.asarray(
        Image.open(
            render_povray(a, tmp_path / "bare.png", size=(120, 90), quality="draft")
        ).convert("RGB")
    )
    shown = np.asarray(
        Image.open(
            render_povray(a, tmp_path / "model.png", size=(120, 90), quality="draft", model=canvas)
        ).convert("RGB")
    )
    grey = lambda img: ((np.ptp(img.astype(int), axis=2) < 8) & (img.mean(axis=2) > 40)).mean()  # noqa: E731
    assert (
        grey(shown) > grey(bare) + 0.05
        and (shown.sum(axis=2) > 0).mean() > (bare.sum(axis=2) > 0).mean()
    )
    planar = assemble(
        grid_genome(),
        ImageCanvas.open(__import__("assemblage.defaults", fromlist=["x"]).bundled_image()),
        None,
        8,
    )
    with pytest.raises(RenderError, match="built on a mesh"):
        write_scene(planar, tmp_path / "p.pov", model=True)
    with pytest.raises(RenderError, match="give the source model"):
        write_scene(a, tmp_path / "m.pov", model=True)  # nothing re-opens the mesh from a path


def test_camera_options_frame_the_view(astronaut):
    a = assemble(grid_genome(), astronaut, None, 8)
    top = Camera.for_assemblage(a, 4 / 3)
    assert top.projection == "orthographic"
    tilted = Camera.for_assemblage(a, 4 / 3, elevation=40)
    assert tilted.projection == "perspective"
    r, u, f = tilted.basis()
    assert f[2] < -0.5 and abs(np.degrees(np.arcsin(-f[2])) - 40) < 1e-6
    # The fitted distance keeps every corner of the canvas inside the image.
    lo, hi = a.bounds()
    corners = np.array([[x, y, 0.0] for x in (lo[0], hi[0]) for y in (lo[1], hi[1])])
    px = tilted.project(corners, (400, 300))
    assert (
        px[:, 0].min() >= 0
        and px[:, 0].max() <= 400
        and px[:, 1].min() >= 0
        and px[:, 1].max() <= 300
    )
    assert px[:, 0].min() < 40 or px[:, 1].min() < 30  # and it is not needlessly far


def reference_lines(a, forward) -> list[str]:
    """Each object's SDL line formatted on its own, one %-format per object (what the scene
    writer's chunks, one format per chunk, must equal)."""
    from assemblage.render import povray
    from assemblage.render.camera import object_bounds

    lo, hi = object_bounds(a)
    extent = float(np.max(hi - lo)) or 1.0
    decimals = max(0, 4 - int(np.floor(np.log10(extent))))
    step = povray.TIE_STEP * extent / len(a)
    fine = max(decimals, int(np.ceil(-np.log10(step))) + 1)
    pos = ",".join(f"%.{fine}f" if abs(c) > 1e-12 else f"%.{decimals}f" for c in forward)
    flat = (np.abs(a.normal[:, 2] - 1) < 1e-6) & (np.abs(a.tangent[:, 0] - 1) < 1e-6)
    matrices = a.matrices().astype(np.float64)
    lines = []
    for i in range(len(a)):
        position = a.position[i].astype(np.float64) + (i + 1) * (step * np.asarray(forward))
        colour = np.round(np.clip(a.colour[i], 0, 1), 3).astype(np.float64).tolist()
        chunk = slice(i - i % povray._CHUNK, i - i % povray._CHUNK + povray._CHUNK)
        if flat[chunk].all():  # a chunk of flat objects uses the short form
            degrees = float(np.degrees(np.float64(a.angle[i])) % 360.0)
            head = "object{O%d scale %.4g rotate z*%.2f " % (a.kind[i], a.scale[i], degrees)  # noqa: UP031
        else:
            m = matrices[i]
            head = "object{O%d matrix<%s," % (  # noqa: UP031
                a.kind[i],
                ",".join("%.4g" % v for v in [*m[:, 0], *m[:, 1], *m[:, 2]]),  # noqa: UP031
            )
        tail = ">pigment{srgb<%.3g,%.3g,%.3g>}}\n" % tuple(colour)  # noqa: UP031
        translate = "translate<" if flat[chunk].all() else ""
        lines.append(head + translate + pos % tuple(position.tolist()) + tail)
    return lines


def test_object_lines_are_each_objects_own_format(monkeypatch):
    """Chunks of flat objects, of general frames and of both (7 objects each): every line is
    the object's own, and the whole text their concatenation."""
    from assemblage.assemble import Assemblage
    from assemblage.render import povray

    monkeypatch.setattr(povray, "_CHUNK", 7)
    rng = np.random.default_rng(1)
    k = 40
    normal = np.tile([0.0, 0.0, 1.0], (k, 1))
    tangent = np.tile([1.0, 0.0, 0.0], (k, 1))
    tilted = rng.normal(size=(8, 3))
    normal[20:28] = tilted / np.linalg.norm(tilted, axis=1, keepdims=True)
    tangent[20:28] = np.cross(normal[20:28], [0.3, 0.5, 0.8])
    tangent[20:28] /= np.linalg.norm(tangent[20:28], axis=1, keepdims=True)
    a = Assemblage(
        kind=rng.integers(0, 3, k),
        position=rng.normal(size=(k, 3)),
        normal=normal,
        tangent=tangent,
        angle=rng.uniform(-7, 7, k),
        scale=rng.random(k) * 0.3 + 0.05,
        colour=rng.uniform(-0.2, 1.2, (k, 3)),
        uv=rng.random((k, 2)),
    )
    forward = np.array([0.0, 0.0, -1.0])
    expected = reference_lines(a, forward)
    chunks = list(povray.object_line_chunks(a, forward))
    assert [start for start, _ in chunks] == list(range(0, k, 7))
    assert [line for _, lines in chunks for line in lines] == expected
    assert "".join(povray.object_lines(a, forward)) == "".join(expected)
    assert sum(" matrix<" in line for line in expected) == 14  # the chunks holding 20…27


def test_colour_channels_not_among_the_levels_are_formatted_as_numbers(monkeypatch):
    """The channels' text is looked up only where a channel is bit for bit one of the levels; a
    chunk with another value formats its channels (the same text either way)."""
    from assemblage.assemble import Assemblage
    from assemblage.render import povray

    rng = np.random.default_rng(2)

    k = 30
    a = Assemblage(
        kind=rng.integers(0, 3, k),
        position=rng.normal(size=(k, 3)),
        normal=np.tile([0.0, 0.0, 1.0], (k, 1)),
        tangent=np.tile([1.0, 0.0, 0.0], (k, 1)),
        angle=rng.uniform(-7, 7, k),
        scale=rng.random(k) * 0.3 + 0.05,
        colour=rng.uniform(0, 1, (k, 3)),
        uv=rng.random((k, 2)),
    )
    forward = np.array([0.0, 0.0, -1.0])
    looked_up = "".join(povray.object_lines(a, forward))
    assert looked_up == "".join(reference_lines(a, forward))
    levels = povray._LEVELS.copy()
    levels[1:] = np.nextafter(levels[1:], np.float32(2))  # no channel matches a level now
    monkeypatch.setattr(povray, "_LEVELS", levels)
    assert "".join(povray.object_lines(a, forward)) == looked_up
