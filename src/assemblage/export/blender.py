""".blend export, and the bridge to Blender (`bpy`) that it and Cycles renders share.

Blender runs as a Python module (`bpy`, the optional extra `assemblage[blender]`, whose wheels
exist for Python 3.11 only). `bpy` is a process-wide singleton, slow to import and able to take
its process down, so every Blender job runs in a child process
(`python -m assemblage.export.blender_worker JOB.json`) with a timeout. The parent computes
everything (transforms, colours, camera, light) with the project's own code and hands it over as
data: arrays in an `.npz`, settings and names in JSON. No text of a person's (file or library
names) ever becomes code that Blender runs. A failed job is one `ExportError` line.

The scene of a `.blend` file (`write_blend`):

- "Assemblage": one point cloud of the objects with the point attributes `kind` (int, the library
  index), `rotation` (quaternion), `scale` (float, the object's size), `colour` (linear RGBA,
  exactly the object's colour: the project's `srgb_to_linear`) and `position`;
- its geometry-nodes modifier "Assemblage instances": Instance on Points picks the library object
  `kind` from the collection "Library" (Collection Info, separate children), turned by `rotation`
  and scaled by `scale`; the point attributes pass on to the instances;
- the collection "Library" (excluded from the view layer, so it is not drawn at the origin): one
  mesh per library object, "k00 <name>", "k01 <name>", ..., split along sharp edges with custom
  normals (`render.shading.object_mesh`), with the material "instance colour": a Principled BSDF
  (diffuse: no specular, roughness 1) whose base colour is an Attribute node reading `colour`
  from the instancer;
- "Camera" and "Key light" as in the POV-Ray scene (`Camera.for_assemblage`, `povray.key_light`:
  a sun from the key light's direction), the world giving POV-Ray's ambient light but black to the
  camera, the Standard view transform (sRGB out, as POV-Ray's), Cycles as the render engine;
- for an assemblage on a 3D model, "Source model": the model itself in grey, in its own
  collection, hidden in renders unless `model=True` (the viewport shows it);
- the empty "Y up", parent of the point cloud, camera, light and model: the assemblage's
  coordinates are Y-up (as glTF, USD and OBJ), Blender is Z-up, and this root turns one into the
  other as Blender's importers do, so a .blend, an imported .glb or .usdc and an imported source
  model line up: a point (x, y, z) of the assemblage is at (x, −z, y) in Blender.
"""

from __future__ import annotations

import importlib.util
import json
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from assemblage.export.common import (
    ExportError,
    atomic_path,
    check_assemblage,
    quaternions,
)
from assemblage.render.shading import object_mesh, srgb_to_linear

#: The Python that Blender 4.5's wheels are built for.
BPY_PYTHON = (3, 11)
#: Seconds a Blender job may take unless told otherwise.
TIMEOUT_S = 300.0
#: Grey of the source model (sRGB, as POV-Ray's `--with-model`).
MODEL_GREY = (0.62, 0.62, 0.62)
#: Cycles samples of the render presets.
SAMPLES = {"draft": 16, "final": 128}


class BlenderUnavailable(ExportError):
    """Blender's Python module (bpy) is not installed, or cannot be on this Python."""


def bpy_missing() -> str | None:
    """Why Blender cannot be used here (one line), or None when `bpy` is installed."""
    if sys.version_info[:2] != BPY_PYTHON:
        want, have = "%d.%d" % BPY_PYTHON, "%d.%d" % sys.version_info[:2]  # noqa: UP031
        return f"Blender's Python module (bpy 4.5) exists for Python {want} only, not {have}"
    if importlib.util.find_spec("bpy") is None:
        return "Blender's Python module is not installed: pip install 'assemblage[blender]'"
    return None


def require_bpy(what: str) -> None:
    """Raise `BlenderUnavailable` naming `what` needs Blender, when it cannot run here."""
    reason = bpy_missing()
    if reason is not None:
        raise BlenderUnavailable(f"{what} needs Blender: {reason}")


def write_blend(
    assemblage,
    path: str | os.PathLike,
    *,
    size: tuple[int, int] = (1280, 720),
    camera=None,
    model: bool = False,
    source=None,
    timeout: float = TIMEOUT_S,
) -> Path:
    """Write `assemblage` as a Blender scene ready to render (see the module docstring).

    Parameters
    ----------
    size : (width, height) of the render the camera is framed for.
    camera : the view (default `Camera.for_assemblage`, the POV-Ray scene's).
    model : also render the source model (it is in the file, hidden in renders, either way).
    source : the source model of a mesh assemblage, given by the caller who has the canvas: a
        (vertices (v, 3), faces (f, 3)) pair or the mesh canvas (its `model()`); None: none.
    timeout : seconds Blender may take.
    """
    path = Path(path)
    if path.suffix.lower() != ".blend":
        raise ExportError(f"{path}: a Blender file name ends in .blend")
    require_bpy(".blend export")
    with tempfile.TemporaryDirectory(prefix="assemblage-blender-") as tmp, atomic_path(path) as out:
        job = write_job(
            assemblage,
            Path(tmp),
            size=size,
            camera=camera,
            model=model,
            source=source,
            blend=Path(out),
        )
        run_job(job, timeout=timeout)
    return path


def write_job(
    assemblage,
    folder: Path,
    *,
    size: tuple[int, int],
    camera=None,
    model: bool = False,
    source=None,
    lighting=None,
    blend: Path | None = None,
    render: Path | None = None,
    samples: int = SAMPLES["final"],
) -> Path:
    """Write a Blender job into `folder`: `scene.npz` (arrays) and `job.json` (settings, names).

    Arrays of `scene.npz`: `kind` (k,) int32, `position` (k, 3) float32, `rotation` (k, 4)
    float32 quaternions (w, x, y, z: Blender's order), `scale` (k,) float32, `colour` (k, 4)
    float32 linear RGBA; per library object j `vertices_j` (v, 3) float32, `normals_j` (v, 3)
    float32, `faces_j` (f, 3) int32; for a mesh assemblage `model_vertices`, `model_faces`.
    """
    from assemblage.render.camera import Camera
    from assemblage.render.povray import Lighting, key_light, source_model

    a = assemblage
    check_assemblage(a)
    width, height = (int(v) for v in size)
    if width < 1 or height < 1:
        raise ExportError(f"image size must be positive, not {width}x{height}")
    aspect = width / height
    camera = camera or Camera.for_assemblage(a, aspect)
    lighting = lighting or Lighting()
    quat = quaternions(a.frames())  # (k, 4) x, y, z, w
    arrays = {
        "kind": a.kind.astype(np.int32),
        "position": a.position.astype(np.float32),
        "rotation": np.ascontiguousarray(quat[:, [3, 0, 1, 2]]),
        "scale": a.scale.astype(np.float32),
        "colour": np.c_[srgb_to_linear(a.colour), np.ones(len(a), np.float32)].astype(np.float32),
    }
    for j, obj in enumerate(a.library):
        vertices, normals, faces = object_mesh(obj)
        arrays[f"vertices_{j}"] = vertices
        arrays[f"normals_{j}"] = normals
        arrays[f"faces_{j}"] = faces.astype(np.int32)
    has_model = source is not None
    if has_model:
        vertices, faces = source_model(a, source)
        arrays["model_vertices"] = np.asarray(vertices, np.float32)
        arrays["model_faces"] = np.asarray(faces, np.int32)
    np.savez(folder / "scene.npz", **arrays)

    right, up, forward = camera.basis()
    w, h = camera.view_size(aspect)
    lo, hi = a.bounds()
    if has_model:
        lo = np.minimum(lo, arrays["model_vertices"].min(0))
        hi = np.maximum(hi, arrays["model_vertices"].max(0))
    near, far = camera.depth_range(lo, hi)
    key, intensity = key_light(camera, aspect, lighting)
    target = np.asarray(camera.target)
    job = {
        "format": "assemblage-blender-job/1",
        "arrays": str(folder / "scene.npz"),
        "names": [str(obj.name) for obj in a.library],
        "size": [width, height],
        "camera": {
            "position": list(camera.position),
            "right": right.tolist(),
            "up": up.tolist(),
            "forward": forward.tolist(),
            "projection": camera.projection,
            "ortho_scale": float(max(w, h)),
            "fov": float(camera.fov),
            "near": float(near),
            "far": float(far),
        },
        "light": {
            "direction": ((target - key) / np.linalg.norm(target - key)).tolist(),
            "strength": float(intensity),
            "ambient": float(lighting.ambient),
            "shadows": bool(lighting.shadows),
        },
        "model": {
            "present": has_model,
            "render": bool(model),
            "colour": srgb_to_linear(np.array(MODEL_GREY)).tolist(),
        },
        "samples": int(samples),
        "blend": str(blend) if blend is not None else None,
        "render": str(render) if render is not None else None,
    }
    path = folder / "job.json"
    path.write_text(json.dumps(job), encoding="utf-8")
    return path


def run_job(job: Path, *, timeout: float | None = TIMEOUT_S, error=ExportError) -> None:
    """Run a Blender job in a child process; its failure becomes one `error` line."""
    command = [sys.executable, "-m", "assemblage.export.blender_worker", str(job)]
    env = {**os.environ, "PYTHONPATH": _pythonpath()}
    try:
        run = subprocess.run(
            command, capture_output=True, text=True, timeout=timeout, env=env, check=False
        )
    except subprocess.TimeoutExpired:
        raise error(f"Blender did not finish within {timeout:g} s") from None
    if run.returncode != 0:
        raise error(f"Blender failed: {worker_error(run.stderr, run.returncode)}")


def worker_error(stderr: str, returncode: int) -> str:
    """The one line a failed worker reported (its `error:` line), else its last line."""
    lines = [line.strip() for line in stderr.splitlines() if line.strip()]
    for line in reversed(lines):
        m = re.match(r"error: (.*)", line)
        if m:
            return m.group(1)
    return (lines[-1] if lines else "no message") + f" (exit status {returncode})"


def _pythonpath() -> str:
    """PYTHONPATH of the child: this package's source first, so it runs the same code."""
    import assemblage

    here = str(Path(assemblage.__file__).resolve().parents[1])
    rest = os.environ.get("PYTHONPATH", "")
    return os.pathsep.join([here, rest]) if rest else here
