"""POV-Ray scenes of assemblages, streamed to a file, and running `povray` on them.

Each library object is declared once (a native shape where POV-Ray has one, `mesh2` otherwise)
and every placed object references it with its own transform and colour. Nothing a person typed
(library names, file names, genome text) is written into the scene: objects are named `O0`, `O1`,
... and comments carry only sanitised text.
"""

# SDL is made of braces: %-formatting writes it as it reads, where format() would double them.
# ruff: noqa: UP031

from __future__ import annotations

import contextlib
import io
import operator
import os
import re
import shutil
import subprocess
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TextIO

import numpy as np

from assemblage import process
from assemblage.errors import RenderError
from assemblage.fileio import atomic_path, read_text
from assemblage.library import LibraryObject
from assemblage.render.camera import Camera, object_bounds
from assemblage.render.shading import Lighting, key_light, object_mesh  # Lighting: also here

#: Command-line switches of the quality presets (paper: low-quality renders while breeding).
QUALITY = {
    "draft": ("+Q4", "-A"),
    "final": ("+Q9", "+A0.3", "+AM2"),
}
#: INI keys a person may override (POV-Ray's own names); anything else is refused, since INI
#: files can also run shell commands, read or write arbitrary files and choose the output.
INI_KEYS = {
    "width",
    "height",
    "quality",
    "antialias",
    "antialias_threshold",
    "antialias_depth",
    "sampling_method",
    "jitter",
    "jitter_amount",
    "antialias_gamma",
    "display_gamma",
    "file_gamma",
    "bits_per_color",
    "output_alpha",
    "work_threads",
    "radiosity_quality",
    "max_image_buffer_memory",
    "render_block_size",
    "render_pattern",
}
_CHUNK = 16384
#: The colour channels a scene can hold (rounded to 3 decimals in float32, as the writer rounds
#: them) and their text: looked up, where formatting them was a third of the objects' numbers.
_LEVELS = np.arange(1001, dtype=np.float32) / np.float32(1000)
_LEVEL_TEXT = np.array(["%.3g" % float(v) for v in _LEVELS], dtype=object)
#: The largest depth shift that breaks ties between coincident surfaces, in scene extents (see
#: `object_line_chunks`).
TIE_STEP = 1e-6
#: Scenes with at least this many objects are bounded with POV-Ray's BSP tree (+BM2) and sliced
#: renders give each slice a scene of its own objects only (`render.farm.cull`). The BSP tree
#: finds the same nearest surface in a culled scene as in the whole one, where the default
#: bounding hierarchy's single-precision boxes let near-coincident surfaces resolve in the order
#: the hierarchy visits them (measured: hundreds of pixels differ). Below it, one whole scene
#: per render, as before.
BSP_FROM = 20_000


def bounding_switches(count: int) -> tuple[str, ...]:
    """POV-Ray switches for the bounding of a scene of `count` objects (see `BSP_FROM`)."""
    return ("+BM2",) if count >= BSP_FROM else ()


_SAFE = re.compile(r"[^A-Za-z0-9 _.,:()-]")


def sanitise(text: str, limit: int = 80) -> str:
    """Text safe inside a `//` comment: one line, no characters SDL could act on."""
    return _SAFE.sub("_", str(text).replace("\n", " ").replace("\r", " "))[:limit]


# -- scene writing --------------------------------------------------------------------------------
def write_scene(
    assemblage,
    path: str | os.PathLike | TextIO,
    *,
    camera: Camera | None = None,
    size: tuple[int, int] = (1280, 720),
    background=(0.0, 0.0, 0.0),
    lighting: Lighting = Lighting(),
    extra: Iterable[str] = (),
    model: bool | tuple[np.ndarray, np.ndarray] = False,
) -> Path | None:
    """Write a POV-Ray 3.7 scene of `assemblage`, streamed in chunks (never one big string).

    Parameters
    ----------
    camera : the view (default `Camera.for_assemblage` for the aspect of `size`).
    size : (width, height) of the image the scene is framed for.
    extra : further SDL statements written before the objects (trusted, produced by assemblage).
    model : also draw the source mesh, in grey: (vertices (v, 3), faces (f, 3)) in the
        assemblage's world frame, or the mesh canvas it was built on (`MeshCanvas.model()`).
    """
    width, height = size
    camera = camera or Camera.for_assemblage(assemblage, width / height)
    if model is not False and model is not None:
        vertices, faces = source_model(assemblage, model)
        extra = [*extra, model_sdl(vertices, faces)]
    if hasattr(path, "write"):
        _write(assemblage, path, camera, width / height, background, lighting, extra)
        return None
    path = Path(path)
    with (
        atomic_path(path) as tmp,
        open(tmp, "w", encoding="ascii", newline="\n", buffering=1 << 20) as f,
    ):
        _write(assemblage, f, camera, width / height, background, lighting, extra)
    return path


def write_slice_scenes(
    assemblage,
    paths: list[str | os.PathLike],
    members: list[np.ndarray],
    *,
    camera: Camera,
    size: tuple[int, int],
    background=(0.0, 0.0, 0.0),
    lighting: Lighting = Lighting(),
    model: tuple[np.ndarray, np.ndarray] | None = None,
) -> list[Path]:
    """Write one scene per slice, each holding only the objects `members[i]` (indices, in
    order) besides everything `write_scene` writes (camera, lights, library, source model).

    Every object's SDL is formatted once and copied into the scenes that need it, so writing
    the slices of a render costs about as much as writing its whole scene once.
    """
    width, height = size
    extra = [] if model is None else [model_sdl(*model)]
    paths = [Path(p) for p in paths]
    masks = np.zeros((len(paths), len(assemblage)), bool)
    for mask, index in zip(masks, members, strict=True):
        mask[np.asarray(index, np.int64)] = True
    with contextlib.ExitStack() as stack:
        files = []
        for path in paths:
            tmp = stack.enter_context(atomic_path(path))
            f = stack.enter_context(
                open(tmp, "w", encoding="ascii", newline="\n", buffering=1 << 20)
            )
            _header(assemblage, f, camera, width / height, background, lighting, extra)
            files.append(f)
        for start, lines in object_line_chunks(assemblage, camera.basis()[2]):
            for f, mask in zip(files, masks, strict=True):
                index = np.flatnonzero(mask[start : start + len(lines)])
                if len(index) == len(lines):
                    f.write("".join(lines))
                elif len(index):
                    f.write("".join(operator.itemgetter(*index.tolist())(lines)))
    return paths


def _write(
    a, f: TextIO, camera: Camera, aspect: float, background, lighting: Lighting, extra
) -> None:
    _header(a, f, camera, aspect, background, lighting, extra)
    for text in object_lines(a, camera.basis()[2]):
        f.write(text)


def _header(
    a, f: TextIO, camera: Camera, aspect: float, background, lighting: Lighting, extra
) -> None:
    f.write(
        "// assemblage scene: %d objects%s\n"
        % (len(a), f", genome {sanitise(a.meta.get('genome'))}" if a.meta.get("genome") else "")
    )
    f.write("#version 3.7;\n")
    f.write("global_settings { assumed_gamma 1.0 max_trace_level 5 }\n")
    # (r, g, b) or (r, g, b, transmit): transmit 1 leaves the background transparent where an
    # image is written with alpha (Output_Alpha), for compositing behind the render
    keyword = "srgbt" if len(background) == 4 else "srgb"
    f.write("background { %s <%s> }\n" % (keyword, _vec(background, 4)))
    f.write(camera_sdl(camera, aspect))
    f.write(lights_sdl(camera, aspect, lighting))
    f.write("#default { finish { ambient %.4g diffuse 1 } }\n" % lighting.ambient)
    for i, obj in enumerate(a.library):
        f.write(f"// O{i}: {sanitise(obj.name)}\n")
        f.write(f"#declare O{i} = {object_sdl(obj)}\n")
    for line in extra:
        f.write(line if line.endswith("\n") else line + "\n")


def camera_sdl(camera: Camera, aspect: float) -> str:
    """The camera block, with explicit right/up/direction vectors (no `look_at`, which would
    re-derive them in POV-Ray's left-handed convention and mirror the image)."""
    r, u, fwd = camera.basis()
    if camera.projection == "orthographic":
        w, h = camera.view_size(aspect)
        return "camera { orthographic location <%s> direction <%s> right <%s> up <%s> }\n" % (
            _vec(camera.position),
            _vec(fwd),
            _vec(r * w),
            _vec(u * h),
        )
    t = 2 * np.tan(np.radians(camera.fov) / 2)
    return "camera { perspective location <%s> direction <%s> right <%s> up <%s> }\n" % (
        _vec(camera.position),
        _vec(fwd),
        _vec(r * t * aspect),
        _vec(u * t),
    )


def lights_sdl(camera: Camera, aspect: float, lighting: Lighting) -> str:
    """The key light (`shading.key_light`, as the preview lights its scene)."""
    key, intensity = key_light(camera, aspect, lighting)
    shadow = "" if lighting.shadows else " shadowless"
    return "light_source { <%s> color rgb %.4g%s }\n" % (_vec(key), intensity, shadow)


def object_sdl(obj: LibraryObject) -> str:
    """SDL of one library object in its unit box (+z up): the primitive's own shape where POV-Ray
    has one, else its mesh with the shading normals."""
    if obj.shape is not None and obj.shape.sdl is not None:
        return obj.shape.sdl  # a native shape (library.SHAPES)
    vertices, normals, faces = object_mesh(obj)
    return mesh2_sdl(vertices, faces, normals)


def source_model(assemblage, model) -> tuple[np.ndarray, np.ndarray]:
    """The mesh to draw under a mesh assemblage's objects, as given by the caller (who has the
    canvas): a (vertices (v, 3), faces (f, 3)) pair, or the canvas itself (its `model()`)."""
    if isinstance(model, tuple | list):
        vertices, faces = model
        return vertices, faces
    info = getattr(assemblage, "canvas", None)
    if info is None or info.kind != "mesh":
        raise RenderError("only an assemblage built on a mesh can show its source model")
    if not callable(getattr(model, "model", None)):
        raise RenderError(
            "give the source model to draw: model=canvas.model() (vertices, faces) or the canvas"
        )
    vertices, faces = model.model()
    return vertices, faces


def model_sdl(vertices: np.ndarray, faces: np.ndarray, colour=(0.62, 0.62, 0.62)) -> str:
    """The source model as a grey `mesh2` object."""
    return "object { %s pigment { srgb <%s> } }" % (mesh2_sdl(vertices, faces), _vec(colour, 4))


def mesh2_sdl(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray | None = None) -> str:
    """A `mesh2` block; numbers only, written with NumPy's formatter in bulk.

    normals : (v, 3) unit vertex normals (smooth shading, indexed as the vertices); without them
        POV-Ray shades each triangle flat.
    """
    out = io.StringIO()
    out.write("mesh2 {\n vertex_vectors { %d,\n" % len(vertices))
    np.savetxt(
        out, np.asarray(vertices, np.float64), fmt="<%.7g,%.7g,%.7g>", delimiter="", newline=",\n"
    )
    if normals is not None:
        out.write(" }\n normal_vectors { %d,\n" % len(normals))
        np.savetxt(
            out,
            np.asarray(normals, np.float64),
            fmt="<%.6g,%.6g,%.6g>",
            delimiter="",
            newline=",\n",
        )
    out.write(" }\n face_indices { %d,\n" % len(faces))
    np.savetxt(out, np.asarray(faces, np.int64), fmt="<%d,%d,%d>", delimiter="", newline=",\n")
    out.write(" }\n}")
    return out.getvalue()


def object_lines(a, forward=None) -> Iterable[str]:
    """The placed objects as SDL text, in chunks of many lines (see `object_line_chunks`)."""
    for _, _, text in _object_text_chunks(a, forward):
        yield text


def object_line_chunks(a, forward=None) -> Iterable[tuple[int, list[str]]]:
    """The placed objects as SDL lines, one per object: (first index, lines) per chunk.

    Objects lying flat on the image plane (normal +z, zero direction +x) use the short form
    `scale s rotate z*deg translate <x,y,z>`; others a full `matrix`.

    forward : (3,) the camera's viewing direction, or None. When given, object `i` is moved
        `(i + 1) / k · TIE_STEP · extent` away from the camera (k objects), so that no two
        objects' surfaces are ever at exactly the same depth and POV-Ray never has to break a
        tie between coincident surfaces by the order it happens to test them in (which differs
        between a whole scene and a slice's share of it). All shifts together stay below a
        millionth of the scene; the coordinates along `forward` are written precisely enough
        to keep them.
    """
    for start, _, text in _object_text_chunks(a, forward):
        yield start, text.splitlines(keepends=True)


def _object_text_chunks(a, forward=None) -> Iterable[tuple[int, int, str]]:
    """`object_line_chunks` as (first index, objects, their lines as one text) per chunk.

    A chunk's text is one %-format of the line's format repeated once per object over all its
    numbers (the kind as a float: `%d` writes it as the integer): no tuple or list per object,
    so the cyclic garbage collector, whose full passes grew faster than the object count (at a
    million objects a fifth of the time), has nothing to scan.
    """
    k = len(a)
    if not k:
        return
    lo, hi = object_bounds(a)
    extent = float(np.max(hi - lo)) or 1.0
    decimals = max(0, 4 - int(np.floor(np.log10(extent))))
    step = TIE_STEP * extent / k
    fine = max(decimals, int(np.ceil(-np.log10(step))) + 1)
    axis = np.zeros(3) if forward is None else np.asarray(forward, float).reshape(3)
    fmts = [f"%.{fine}f" if abs(c) > 1e-12 else f"%.{decimals}f" for c in axis]
    pos_fmt = ",".join(fmts)
    flat = (np.abs(a.normal[:, 2] - 1) < 1e-6) & (np.abs(a.tangent[:, 0] - 1) < 1e-6)
    heads = {
        True: "object{O%d scale %.4g rotate z*%.2f translate<",
        False: "object{O%d matrix<%.4g,%.4g,%.4g,%.4g,%.4g,%.4g,%.4g,%.4g,%.4g,",
    }
    tails = {True: ">pigment{srgb<%s,%s,%s>}}\n", False: ">pigment{srgb<%.3g,%.3g,%.3g>}}\n"}
    matrices = None
    for start in range(0, k, _CHUNK):
        sl = slice(start, min(start + _CHUNK, k))
        kind = a.kind[sl].astype(np.float64)
        colour = np.round(np.clip(a.colour[sl], 0, 1), 3)
        shift = np.arange(start + 1, sl.stop + 1, dtype=np.float64)[:, None] * (step * axis)
        position = a.position[sl].astype(np.float64) + shift
        short = bool(flat[sl].all())
        if short:
            cols = [
                kind,
                a.scale[sl].astype(np.float64),
                np.degrees(a.angle[sl].astype(np.float64)) % 360.0,
                position,
            ]
        else:
            if matrices is None:
                matrices = a.matrices()
            m = matrices[sl].astype(np.float64)  # (c, 3, 4): columns are x, y, z axes, position
            # POV-Ray's matrix <a,b,c, d,e,f, g,h,i, tx,ty,tz> maps p to p·M: rows = images of
            # x, y, z.
            cols = [kind, m[:, :, 0], m[:, :, 1], m[:, :, 2], position]
        numbers = np.column_stack(cols)
        # each channel's text looked up where it is one of the levels, bit for bit (always, for
        # a float32 rounded as above; else the chunk's channels are formatted as numbers)
        level = np.clip(np.rint(colour * np.float32(1000)), 0, 1000).astype(np.intp)
        looked_up = np.array_equal(_LEVELS[level].view(np.uint32), colour.view(np.uint32))
        if looked_up:
            values = np.empty((len(numbers), numbers.shape[1] + 3), dtype=object)
            values[:, :-3] = numbers
            values[:, -3:] = _LEVEL_TEXT[level]
        else:
            values = np.column_stack([numbers, colour.astype(np.float64)])
        fmt = heads[short] + pos_fmt + tails[looked_up]
        count = sl.stop - start
        yield start, count, (fmt * count) % tuple(values.reshape(-1).tolist())


def _vec(v, digits: int = 7) -> str:
    return ",".join(f"{float(c):.{digits}g}" for c in np.asarray(v, float).reshape(-1))


# -- running POV-Ray ------------------------------------------------------------------------------
def povray_binary() -> str:
    """Path of the `povray` executable, or a RenderError that says how to install it."""
    exe = shutil.which(os.environ.get("ASSEMBLAGE_POVRAY", "povray"))
    if exe is None:
        raise RenderError(
            "povray not found: install POV-Ray 3.7 (Debian/Ubuntu: apt-get install povray), "
            "or run `make setup`"
        )
    return exe


def read_ini(path: str | os.PathLike) -> dict[str, str]:
    """Read a person's INI overrides (`Key=Value` lines) keeping only the allowed keys.

    Raises RenderError naming the first key that is not allowed or a line that is not `Key=Value`.
    """
    path = Path(path)
    text = read_text(path, "INI file", error=RenderError)
    settings: dict[str, str] = {}
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.split(";", 1)[0].strip()
        if not line or (line.startswith("[") and line.endswith("]")):
            continue
        if "=" not in line:
            raise RenderError(f"{path}:{number}: expected Key=Value, found {sanitise(line, 40)!r}")
        key, value = (s.strip() for s in line.split("=", 1))
        check_setting(key, value, f"{path}:{number}")
        settings[key] = value
    return settings


def check_setting(key, value, where: str = "INI") -> None:
    """Refuse an INI override that is not an allowed rendering setting with a plain value."""
    key, value = str(key), str(value)
    if key.lower() not in INI_KEYS:
        raise RenderError(
            f"{where}: setting {sanitise(key, 40)!r} is not allowed "
            f"(allowed: {', '.join(sorted(INI_KEYS))})"
        )
    if not re.fullmatch(r"[A-Za-z0-9_.+-]{1,32}", value):
        raise RenderError(
            f"{where}: value {sanitise(value, 40)!r} of {sanitise(key, 40)} "
            "is not a plain number or word"
        )


def ini_settings(ini) -> dict[str, str]:
    """INI overrides from a file path or a dict, checked either way."""
    if ini is None:
        return {}
    if isinstance(ini, (str, os.PathLike)):
        return read_ini(ini)
    settings = {str(k): str(v) for k, v in dict(ini).items()}
    for k, v in settings.items():
        check_setting(k, v)
    return settings


def ini_size(settings: dict, size: tuple[int, int]) -> tuple[int, int]:
    """The image size after INI overrides (`Width`, `Height`, any case)."""
    lower = {k.lower(): v for k, v in settings.items()}
    try:
        return int(lower.get("width", size[0])), int(lower.get("height", size[1]))
    except ValueError:
        raise RenderError("INI Width and Height must be whole numbers of pixels") from None


def povray_args(
    size: tuple[int, int],
    quality: str,
    *,
    rows: tuple[int, int] | None = None,
    threads: int | None = None,
) -> list[str]:
    """Command-line switches for an image of `size` in a quality preset (rows: 1-based,
    inclusive)."""
    if quality not in QUALITY:
        raise RenderError(f"unknown quality {quality!r} (expected {' or '.join(QUALITY)})")
    w, h = size
    if not (1 <= w <= 32768 and 1 <= h <= 32768):
        raise RenderError(f"image size {w}×{h} is outside 1…32768 pixels")
    args = [f"+W{w}", f"+H{h}", *QUALITY[quality], "-D", "+FN8", "-V", "-P", "+GS", "-GR"]
    if rows is not None:
        args += [f"+SR{rows[0]}", f"+ER{rows[1]}"]
    if threads:
        args.append(f"+WT{int(threads)}")
    return args


def run_povray(
    scene: str | os.PathLike,
    output: str | os.PathLike,
    *,
    size: tuple[int, int],
    quality: str = "draft",
    ini: dict[str, str] | None = None,
    rows: tuple[int, int] | None = None,
    timeout: float | None = None,
    threads: int | None = None,
    on_start: Callable[[subprocess.Popen], None] | None = None,
    tmpdir: str | os.PathLike | None = None,
    switches: Iterable[str] = (),
) -> Path:
    """Render `scene` to the PNG `output` with POV-Ray; errors become one clear RenderError line.

    POV-Ray runs in a private temporary folder (under `tmpdir` when given) with plain file names,
    so no path a person chose is ever parsed by POV-Ray's option reader; the result is moved to
    `output`. On Linux POV-Ray is killed when the calling thread's process dies (no orphans).
    Note POV-Ray reads `rows` values of 0…1 as fractions of the height: `rows=(1, 1)` renders all.
    `switches` are further command-line switches chosen by assemblage (`bounding_switches`).
    """
    exe = povray_binary()
    scene, output = Path(scene), Path(output)
    with tempfile.TemporaryDirectory(prefix="assemblage-pov-", dir=tmpdir) as tmp:
        work = Path(tmp)
        local_scene = work / "scene.pov"
        try:
            os.link(scene, local_scene)
        except OSError:
            shutil.copyfile(scene, local_scene)
        args = [
            exe,
            "+Iscene.pov",
            "+Oimage.png",
            *povray_args(size, quality, rows=rows, threads=threads),
            *switches,
        ]
        if ini:
            (work / "settings.ini").write_text("".join(f"{k}={v}\n" for k, v in ini.items()))
            args.append("settings.ini")
        env = {k: v for k, v in os.environ.items() if not k.startswith("POV")}
        env["HOME"] = tmp  # POV-Ray looks for user configuration under $HOME/.povray
        proc = process.start(  # own session, killed with this process: no orphans
            args,
            cwd=work,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            env=env,
        )
        if on_start is not None:
            on_start(proc)
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            _kill(proc)
            raise RenderError(f"povray did not finish within {timeout:g} s") from None
        except BaseException:
            _kill(proc)
            raise
        produced = work / "image.png"
        if proc.returncode != 0 or not produced.exists():
            raise RenderError(
                povray_error(
                    err.decode("utf-8", "replace") + out.decode("utf-8", "replace"), proc.returncode
                )
            )
        # copied beside `output` and renamed over it: never half an image at `output`, also when
        # the temporary folder is on another file system (where a move copies in place)
        with atomic_path(output, error=RenderError) as part:
            shutil.copyfile(produced, part)
    return output


def _kill(proc: subprocess.Popen) -> None:
    process.kill_group(proc)


def povray_error(text: str, returncode: int | None = None) -> str:
    """The one line of POV-Ray's output that says what went wrong."""
    lines = [line.strip() for line in text.splitlines() if line.strip()]
    for pattern in (r"Parse Error: .*", r"Possible Parse Error: .*", r"Error: .*", r".*[Ee]rror.*"):
        for i, line in enumerate(lines):
            m = re.search(pattern, line)
            if m and "Render failed" not in line:
                where = re.search(r"File '([^']*)' line (\d+)", line) or (
                    re.search(r"File '([^']*)' line (\d+)", lines[i - 1]) if i else None
                )
                place = f" (scene line {where.group(2)})" if where else ""
                return f"povray: {m.group(0).strip()}{place}"
    status = f" (exit status {returncode})" if returncode is not None else ""
    return f"povray failed{status}" + (f": {lines[-1]}" if lines else "")
