"""Final renders with Blender's Cycles: a second ray tracer for one machine (POV-Ray is the farm's).

The scene is the one `.blend` export writes (`assemblage.export.blender`): the same camera, key
light and ambient light as the POV-Ray scene, every object in its exact colour, rendered in a
child process that imports Blender's Python module (the optional extra `assemblage[blender]`).
Cycles adds what POV-Ray's scene leaves out: light bouncing between objects.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from assemblage.fileio import atomic_path
from assemblage.render.camera import Camera
from assemblage.render.povray import Lighting, RenderError


def render_cycles(
    assemblage,
    path: str | os.PathLike,
    *,
    size: tuple[int, int] = (1280, 720),
    quality: str = "final",
    samples: int | None = None,
    camera: Camera | None = None,
    lighting: Lighting = Lighting(),
    model: bool = False,
    source=None,
    blend: str | os.PathLike | None = None,
    timeout: float | None = None,
) -> Path:
    """Render `assemblage` to a PNG with Cycles (CPU).

    Parameters
    ----------
    size : (width, height) in pixels.
    quality : "draft" (16 samples) or "final" (128 samples); `samples` overrides it.
    camera : the view (default `Camera.for_assemblage`, as the preview and POV-Ray).
    model : also render the source model of a mesh assemblage, in grey.
    source : that source model, from the caller who has the canvas: a (vertices, faces) pair or
        the mesh canvas; needed with `model`.
    blend : also keep the scene as a `.blend` file here.
    timeout : seconds Cycles may take (default: no limit).

    Raises
    ------
    RenderError
        Blender is not installed, or Cycles failed (one line).
    """
    from assemblage.export.blender import (
        SAMPLES,
        BlenderUnavailable,
        require_bpy,
        run_job,
        write_job,
    )
    from assemblage.export.common import ExportError

    if quality not in SAMPLES:
        raise RenderError(f"quality {quality!r}: expected {' or '.join(SAMPLES)}")
    samples = SAMPLES[quality] if samples is None else int(samples)
    if samples < 1:
        raise RenderError(f"Cycles needs at least one sample, not {samples}")
    path = Path(path)
    try:
        require_bpy("rendering with Cycles")
    except BlenderUnavailable as e:
        raise RenderError(str(e)) from None
    with tempfile.TemporaryDirectory(prefix="assemblage-cycles-") as tmp:
        tmp = Path(tmp)
        image = tmp / "render.png"  # a plain name: Blender reads '#' in a path as frame digits
        try:
            job = write_job(
                assemblage,
                tmp,
                size=size,
                camera=camera,
                model=model,
                source=source,
                lighting=lighting,
                blend=tmp / "scene.blend" if blend is not None else None,
                render=image,
                samples=samples,
            )
        except ExportError as e:
            raise RenderError(str(e)) from None
        run_job(job, timeout=timeout, error=RenderError)
        with atomic_path(path, error=RenderError) as out:
            shutil.copyfile(image, out)
        if blend is not None:
            with atomic_path(blend, error=RenderError) as out:
                shutil.copyfile(tmp / "scene.blend", out)
    return path
