"""The fast preview renderer (moderngl on EGL): agreement with POV-Ray, golden images, edge cases,
the POV-Ray fallback, one context per process, contact sheets and the CLI."""

from __future__ import annotations

import os
import threading
import warnings

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from assemblage import Genome, Population
from assemblage.assemble import Assemblage, assemble
from assemblage.library import PROXY_FACES, ObjectLibrary, load_mesh, primitive, proxy_mesh
from assemblage.render import Camera, contact_sheet, population_sheet, render_povray, render_preview
from assemblage.render import preview as preview_module
from assemblage.render.preview import (
    PreviewFallbackWarning,
    PreviewRenderer,
    PreviewUnavailable,
    default_renderer,
    reset_default_renderer,
)
from tests.golden import check_golden
from tests.paths import MESHES

SIZE = (320, 240)


def grid_genome(**texts) -> Genome:
    base = {"type": "0", "rotation": "0", "size": "0.5", "x": "x", "y": "y"}
    return Genome.from_texts({**base, **texts})


WAVY = {
    "type": "x",
    "rotation": "*(x, y)",
    "size": "+(0.2, image)",
    "x": "+(x, *(0.02, sin(*(40, y))))",
    "y": "y",
}


def povray(a, tmp_path, size=SIZE, **kw) -> np.ndarray:
    out = render_povray(a, tmp_path / "pov.png", size=size, quality="draft", **kw)
    return np.asarray(Image.open(out).convert("RGB"))


def foreground(image: np.ndarray, background=(0, 0, 0), threshold: int = 8) -> np.ndarray:
    return np.abs(image.astype(np.int16) - np.asarray(background, np.int16)).max(axis=2) > threshold


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max((a | b).sum(), 1))


def sphere_shell(
    k: int = 600, radius: float = 1.0, library: ObjectLibrary | None = None, seed: int = 0
) -> Assemblage:
    """Objects on a sphere's surface, normals outward, zero direction along the parallels."""
    rng = np.random.default_rng(seed)
    i = np.arange(k) + 0.5
    z = 1 - 2 * i / k
    phi = np.pi * (1 + 5**0.5) * i
    normal = np.c_[np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z]
    tangent = np.cross([0.0, 0.0, 1.0], normal)
    tangent[np.linalg.norm(tangent, axis=1) < 1e-6] = (1, 0, 0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    library = library or ObjectLibrary.default()
    return Assemblage(
        kind=rng.integers(0, len(library), k),
        position=radius * normal,
        normal=normal,
        tangent=tangent,
        angle=rng.random(k) * 2 * np.pi,
        scale=rng.uniform(0.08, 0.16, k) * radius,
        colour=rng.uniform(0.35, 1.0, (k, 3)),
        uv=rng.random((k, 2)),
        library=library,
        meta={"canvas": "MeshCanvas", "canvas_bounds": [[-radius] * 3, [radius] * 3]},
    )


@pytest.fixture(scope="module")
def wavy(astronaut):
    return assemble(
        Genome.from_texts(WAVY),
        astronaut,
        ObjectLibrary.from_names(["cube", "sphere", "pyramid", "torus"]),
        48,
    )


@pytest.fixture(scope="module")
def user_mesh_library():
    return ObjectLibrary(
        (primitive("cube"), load_mesh(MESHES / "hand_faceted.obj"), primitive("sphere"))
    )


# -- agreement with POV-Ray -------------------------------------------------------------------
def test_planar_preview_matches_povray_draft(wavy, tmp_path):
    fast, slow = render_preview(wavy, SIZE), povray(wavy, tmp_path)
    assert fast.shape == (240, 320, 3) and fast.dtype == np.uint8
    assert iou(foreground(fast), foreground(slow)) >= 0.9
    both = foreground(fast) & foreground(slow)
    # Same lights: camera-facing tops keep the image colours (POV-Ray also draws shadows).
    assert np.abs(fast[both].mean(0) - slow[both].mean(0)).max() < 12


def test_3d_preview_matches_povray_draft(tmp_path):
    a = sphere_shell()
    cam = Camera.for_assemblage(a, 320 / 240)
    assert cam.projection == "perspective"
    fast, slow = render_preview(a, SIZE), povray(a, tmp_path)
    assert iou(foreground(fast), foreground(slow)) >= 0.9


def test_library_mixing_primitives_and_a_user_mesh_matches_povray(user_mesh_library, tmp_path):
    a = sphere_shell(400, library=user_mesh_library, seed=3)
    assert set(np.unique(a.kind)) == {0, 1, 2}
    fast, slow = render_preview(a, SIZE), povray(a, tmp_path)
    assert iou(foreground(fast), foreground(slow)) >= 0.9
    full = render_preview(a, SIZE, proxy=False)  # the whole hand: nearly the same picture
    assert iou(foreground(full), foreground(fast)) >= 0.9


def test_preview_on_a_real_mesh_canvas_matches_povray(tmp_path):
    mesh = pytest.importorskip("assemblage.canvas.mesh", reason="the mesh canvas is not built yet")
    canvas = mesh.MeshCanvas.open(MESHES / "spot_triangulated.obj")
    a = assemble(grid_genome(size="0.6"), canvas, None, 48)
    assert a.count > 500
    fast, slow = render_preview(a, SIZE), povray(a, tmp_path)
    assert iou(foreground(fast), foreground(slow)) >= 0.9


def test_one_object_lands_where_the_camera_projects_it():
    a = Assemblage(
        kind=[0],
        position=[[0.3, -0.2, 0.1]],
        normal=[[0, 0, 1]],
        tangent=[[1, 0, 0]],
        angle=[0.3],
        scale=[0.1],
        colour=[[1.0, 0.5, 0.25]],
        uv=[[0, 0]],
    )
    for cam in (
        Camera((0.5, -1.5, 1.0), (0, 0, 0), (0, 0, 1), "perspective", fov=40),
        Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), "orthographic", extent=1.2),
    ):
        img = render_preview(a, (200, 150), cam, msaa=0)
        rows, cols = np.nonzero(foreground(img))
        centre = np.array([cols.mean() + 0.5, rows.mean() + 0.5])
        expected = cam.project(np.array([[0.3, -0.2, 0.1]]), (200, 150))[0]
        assert np.linalg.norm(centre - expected) < 1.5, (cam.projection, centre, expected)
    # Seen from above, the top face shows the object's own colour (ambient + key = 1).
    top = render_preview(
        a, (200, 150), Camera((0, 0, 3), (0, 0, 0), (0, 1, 0), "orthographic", extent=1.2)
    )
    y, x = cam.project(np.array([[0.3, -0.2, 0.1]]), (200, 150))[0][::-1].astype(int)
    assert np.abs(top[y, x].astype(int) - (255, 128, 64)).max() <= 6


# -- golden images ----------------------------------------------------------------------------
def test_golden_planar_preview(wavy):
    check_golden("preview-planar", render_preview(wavy, SIZE, msaa=4))


def test_golden_3d_preview(user_mesh_library):
    check_golden(
        "preview-sphere",
        render_preview(sphere_shell(400, library=user_mesh_library, seed=3), SIZE, msaa=4),
    )


# -- edge cases -------------------------------------------------------------------------------
def test_empty_assemblage_is_the_background():
    empty = Assemblage(
        **{
            k: np.zeros((0, d)) if d else np.zeros(0)
            for k, d in (
                ("kind", 0),
                ("position", 3),
                ("normal", 3),
                ("tangent", 3),
                ("angle", 0),
                ("scale", 0),
                ("colour", 3),
                ("uv", 2),
            )
        }
    )
    img = render_preview(empty, (64, 48), background=(0.2, 0.4, 1.0))
    assert img.shape == (48, 64, 3)
    assert (img == (51, 102, 255)).all()


def test_250k_objects(astronaut):
    a = assemble(grid_genome(), astronaut, None, 500)
    assert a.count == 250_000
    img = render_preview(a, SIZE)
    on_white = render_preview(a, SIZE, background=(1, 1, 1))
    # Tiling cubes cover the canvas (no background shows through); the source's colours stay.
    covered = (img == on_white).all(axis=2)
    assert covered[10:230, 50:270].mean() > 0.99 and covered[:, :30].mean() == 0
    src = np.asarray(
        Image.fromarray((astronaut.rgb * 255).astype(np.uint8)).resize(
            (232, 232), Image.Resampling.BOX
        )
    )
    centre = img[4:236, 44:276].astype(float)
    np.testing.assert_allclose(centre.mean((0, 1)), src.mean((0, 1)), atol=8)


def test_msaa_smooths_edges(wavy):
    plain, smooth = render_preview(wavy, SIZE, msaa=0), render_preview(wavy, SIZE, msaa=4)
    assert iou(foreground(plain), foreground(smooth)) >= 0.9
    assert len(np.unique(smooth.reshape(-1, 3), axis=0)) > len(
        np.unique(plain.reshape(-1, 3), axis=0)
    )


# -- proxies ----------------------------------------------------------------------------------
def test_proxies_are_low_polygon_and_cached(user_mesh_library):
    cube, hand, sphere = user_mesh_library
    v, f = proxy_mesh(sphere)
    assert len(f) == 20 and len(sphere.faces) > 1000
    # Same mean silhouette as the sphere of radius 0.5 (Cauchy: surface area / 4 = π r²).
    t = v[f].astype(float)
    area = np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum() / 2
    assert area / 4 == pytest.approx(np.pi * 0.25, rel=1e-4)
    v, f = proxy_mesh(hand)
    assert 0.5 * PROXY_FACES <= len(f) <= PROXY_FACES < len(hand.faces)
    assert proxy_mesh(hand) is proxy_mesh(hand)  # cached
    assert proxy_mesh(cube)[1] is cube.faces  # already small enough


# -- one context, threads, fallback -----------------------------------------------------------
def test_one_context_serves_every_render_and_any_thread(wavy):
    renderer = default_renderer()
    first = render_preview(wavy, (80, 60))
    second = render_preview(wavy, (80, 60))
    out = {}
    worker = threading.Thread(
        target=lambda: out.setdefault("image", render_preview(wavy, (80, 60)))
    )
    worker.start()
    worker.join()
    assert default_renderer() is renderer and renderer.contexts_created == 1
    np.testing.assert_array_equal(first, second)
    np.testing.assert_array_equal(first, out["image"])


def test_a_private_renderer_has_its_own_context(wavy):
    made = []

    def factory():
        made.append(preview_module.create_context())
        return made[-1]

    renderer = PreviewRenderer(factory)
    try:
        a = renderer.render(wavy, (80, 60))
        b = renderer.render(wavy, (80, 60))
    finally:
        renderer.close()
    assert len(made) == 1 and renderer.renders == 2
    np.testing.assert_array_equal(a, b)


def test_framebuffers_of_a_few_sizes_are_kept(wavy):
    renderer = default_renderer()
    for w in range(40, 100, 10):
        assert render_preview(wavy, (w, 30)).shape == (30, w, 3)
    assert len(renderer._framebuffers) <= preview_module._FRAMEBUFFERS


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork()")
def test_a_forked_child_falls_back_instead_of_hanging(wavy):
    parent = render_preview(wavy, (64, 48))  # OpenGL is set up in this process
    pid = os.fork()
    if pid == 0:  # the child: Mesa's threads are gone, so a context would hang
        code = 1
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                child = render_preview(wavy, (64, 48))
            fell_back = any(issubclass(w.category, PreviewFallbackWarning) for w in caught)
            code = 0 if fell_back and iou(foreground(child), foreground(parent)) >= 0.9 else 3
        finally:
            os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0


@pytest.fixture
def no_gl(monkeypatch):
    """Context creation fails, as on a machine without EGL."""

    def fail():
        raise PreviewUnavailable("no EGL OpenGL context (test)")

    reset_default_renderer()
    monkeypatch.setattr(preview_module, "_context_factory", fail)
    yield
    monkeypatch.undo()
    reset_default_renderer()


def test_without_egl_previews_fall_back_to_povray_draft(no_gl, wavy, tmp_path):
    with pytest.warns(PreviewFallbackWarning, match="POV-Ray draft"):
        img = render_preview(wavy, (160, 120))
    np.testing.assert_array_equal(img, povray(wavy, tmp_path, size=(160, 120)))
    with pytest.raises(PreviewUnavailable):
        render_preview(wavy, (160, 120), fallback="raise")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        png = wavy._repr_png_()  # Jupyter: the footprint view, silently
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_environment_switch_disables_opengl(monkeypatch):
    monkeypatch.setenv(preview_module.NO_GL_ENV, "1")
    with pytest.raises(PreviewUnavailable, match=preview_module.NO_GL_ENV):
        preview_module.create_context()


def test_repr_png_is_a_preview(wavy):
    png = wavy._repr_png_()
    import io

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"))
    assert image.shape == (360, 480, 3) and foreground(image).mean() > 0.3


# -- contact sheets ---------------------------------------------------------------------------
def test_contact_sheet_lays_out_three_columns():
    tiles = [np.full((24, 32, 3), 40 * i, np.uint8) for i in range(7)]
    sheet = contact_sheet(tiles, [f"#{i}" for i in range(7)])
    assert sheet.mode == "RGB" and sheet.width == 10 + 3 * (32 + 10)
    assert sheet.height == 10 + 3 * (24 + 22 + 10)
    with pytest.raises(ValueError):
        contact_sheet(tiles, ["one label"])


def test_population_sheet_shows_nine_labelled_previews(astronaut):
    pop = Population.random(9, seed=5)
    sheet = population_sheet(pop, astronaut, None, 32, size=(96, 72))
    assert sheet.size == (10 + 3 * 106, 10 + 28 + 3 * (72 + 22 + 10))


# -- command line -----------------------------------------------------------------------------
runner = CliRunner()


def cli(*args):
    from assemblage.cli import app

    return runner.invoke(app, [str(a) for a in args])


def test_cli_draft_renders_use_the_preview(tmp_path, monkeypatch):
    import assemblage.render.final as pov

    g = grid_genome(type="x").save(tmp_path / "g.json")

    def no_povray(*args, **kwargs):
        raise AssertionError("POV-Ray was called for a preview")

    monkeypatch.setattr(pov, "render_povray", no_povray)
    r = cli(
        "render",
        g,
        "--n",
        24,
        "--quality",
        "draft",
        "--width",
        160,
        "--height",
        120,
        "--out",
        tmp_path / "p.png",
    )
    assert r.exit_code == 0, r.output
    assert Image.open(tmp_path / "p.png").size == (160, 120)
    monkeypatch.undo()
    r = cli(
        "render",
        g,
        "--n",
        24,
        "--quality",
        "draft",
        "--renderer",
        "povray",
        "--width",
        160,
        "--height",
        120,
        "--out",
        tmp_path / "q.png",
    )
    assert r.exit_code == 0, r.output
    a, b = (np.asarray(Image.open(tmp_path / f).convert("RGB")) for f in ("p.png", "q.png"))
    assert iou(foreground(a), foreground(b)) >= 0.9


@pytest.mark.parametrize(
    "args, message",
    [
        (("--quality", "final", "--renderer", "preview"), "final renders use POV-Ray or Cycles"),
        (("--quality", "draft", "--renderer", "opengl"), "expected preview, povray or cycles"),
        (("--quality", "draft", "--renderer", "preview", "--scene", "s.pov"), "--renderer povray"),
    ],
)
def test_cli_renderer_choices_are_checked(tmp_path, args, message):
    g = grid_genome().save(tmp_path / "g.json")
    r = cli("render", g, "--n", 8, *args, "--out", tmp_path / "p.png")
    assert r.exit_code == 1 and message in r.output and "Traceback" not in r.output


def test_cli_sheet(tmp_path):
    Population.random(9, seed=2).save(tmp_path / "pop")
    r = cli(
        "sheet",
        tmp_path / "pop",
        "--n",
        24,
        "--width",
        96,
        "--height",
        72,
        "--out",
        tmp_path / "sheet.png",
    )
    assert r.exit_code == 0, r.output
    assert Image.open(tmp_path / "sheet.png").size == (10 + 3 * 106, 10 + 28 + 3 * (72 + 22 + 10))
    r = cli("sheet", tmp_path / "missing", "--out", tmp_path / "s.png")
    assert r.exit_code == 1 and "no such population folder" in r.output


def test_draws_without_the_gil_match_moderngl(wavy, monkeypatch):
    """The draw calls and rasteriser waits made through ctypes (`_native_gl`, which releases
    the GIL) give the same pixels as moderngl's own calls, with and without MSAA."""
    if preview_module._native_gl() is None:
        pytest.skip("no libGL to call through ctypes")
    calls = []
    real = preview_module._native_gl
    monkeypatch.setattr(preview_module, "_native_gl", lambda: calls.append(1) or real())
    native = [render_preview(wavy, (160, 120)), render_preview(wavy, (640, 480), msaa=4)]
    assert calls and default_renderer()._native_ok  # the shared renderer draws through ctypes
    monkeypatch.setattr(preview_module, "_native_gl", real)
    monkeypatch.setattr(preview_module, "_native", False)
    plain = [render_preview(wavy, (160, 120)), render_preview(wavy, (640, 480), msaa=4)]
    for a, b in zip(native, plain, strict=True):
        np.testing.assert_array_equal(a, b)
