"""Final renders: an assemblage to a PNG with POV-Ray, in one run or in slices on the farm.

`render_final(assemblage, path, request)` writes the scene and runs POV-Ray once
(`povray.run_povray`), or hands the render to the farm (`farm.render_sliced`), the one place
that plans, runs and merges slices. `render_povray` is the keyword front of the public surface
that builds the `RenderRequest`. The dependency points one way: final → farm → povray.
"""

from __future__ import annotations

import os
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np

from assemblage.errors import RenderError
from assemblage.render.camera import Camera
from assemblage.render.farm import Backend, BackendSpec, render_sliced
from assemblage.render.povray import (
    Lighting,
    bounding_switches,
    ini_settings,
    run_povray,
    source_model,
    write_scene,
)
from assemblage.render.request import RenderRequest


def render_final(
    assemblage,
    path: str | os.PathLike,
    request: RenderRequest | None = None,
    *,
    backend: Backend | BackendSpec | str | None = None,
    scene: str | os.PathLike | None = None,
    on_slice: Callable[[int, tuple[int, int], np.ndarray], None] | None = None,
    cancel: threading.Event | Callable[[], bool] | None = None,
    results: list | None = None,
) -> Path:
    """Render `assemblage` to the PNG `path` as `request` says.

    One POV-Ray run unless the farm is asked for: a `backend`, `request.slices`, an `on_slice`
    callback, a `cancel` or a `results` list (see `farm.render_sliced`). `scene` also keeps the
    `.pov` scene at that path.
    """
    request = request if request is not None else RenderRequest()
    farm = (backend, request.slices, on_slice, cancel, results)
    if any(x is not None for x in farm):
        return render_sliced(
            assemblage,
            path,
            request,
            backend=backend,
            scene=scene,
            on_slice=on_slice,
            cancel=cancel,
            results=results,
        )
    with tempfile.TemporaryDirectory(prefix="assemblage-scene-") as tmp:
        scene_path = Path(scene) if scene is not None else Path(tmp) / "scene.pov"
        write_scene(
            assemblage,
            scene_path,
            camera=request.camera,
            size=request.size,
            background=request.background,
            lighting=request.lighting,
            model=request.model,
        )
        return run_povray(
            scene_path,
            path,
            size=request.size,
            quality=request.quality,
            ini=request.settings,
            timeout=request.timeout,
            switches=bounding_switches(len(assemblage)),
        )


def render_povray(
    assemblage,
    path: str | os.PathLike,
    *,
    size: tuple[int, int] = (1280, 720),
    quality: str = "final",
    camera: Camera | None = None,
    ini: str | os.PathLike | dict[str, str] | None = None,
    background=(0.0, 0.0, 0.0),
    lighting: Lighting = Lighting(),
    timeout: float | None = None,
    scene: str | os.PathLike | None = None,
    slices: int | None = None,
    scheduler: str | Backend | None = None,
    on_slice: Callable[[int, tuple[int, int], np.ndarray], None] | None = None,
    model: bool | tuple[np.ndarray, np.ndarray] | object = False,
    workers: int | None = None,
    cluster: str | None = None,
    cluster_config: str | os.PathLike | dict | None = None,
    cancel: threading.Event | Callable[[], bool] | None = None,
    threads: int | None = 1,
    results: list | None = None,
) -> Path:
    """Render an assemblage to a PNG with POV-Ray, in one run or in slices on a render farm.

    Parameters
    ----------
    ini : a person's INI overrides (file or dict of allowed keys), applied after the preset.
    scene : also keep the `.pov` scene at this path.
    slices, scheduler : render in row slices (`render/farm/`), bit-identical to one run:
        `slices` per image (None: adapted to the workers) on `scheduler` "none" (in-process),
        "local" (a LocalCluster; the default once slices are asked for), "tcp://host:8786" or a
        farm Backend. Leaving both None renders in one POV-Ray run.
    on_slice : with slices, called as `on_slice(index, (start, stop), image_so_far)`.
    model : also render the source mesh itself, in grey, under the objects (paper Fig. 11 a):
        (vertices (m, 3), faces (f, 3)) in the assemblage's world frame, or the mesh canvas it
        was built on (its `model()`).
    workers, cluster, cluster_config : the rest of the farm's back end (`farm.BackendSpec`).
    cancel, threads, results : as in `farm.render_scenes` and `RenderRequest.threads`.
    """
    if model is True:
        raise RenderError(
            "give the source model to draw: model=canvas.model() (vertices, faces) or the canvas"
        )
    if model is not False and model is not None:
        model = source_model(assemblage, model)
    request = RenderRequest(
        size=size,
        quality=quality,
        ini=ini_settings(ini),
        camera=camera,
        background=background,
        lighting=lighting,
        model=model if model is not False else None,
        slices=slices,
        timeout=timeout,
        threads=threads,
    )
    backend = None
    if isinstance(scheduler, Backend):
        backend = scheduler
    elif any(x is not None for x in (scheduler, workers, cluster, cluster_config)):
        backend = BackendSpec(scheduler, workers, cluster, cluster_config)
    return render_final(
        assemblage,
        path,
        request,
        backend=backend,
        scene=scene,
        on_slice=on_slice,
        cancel=cancel,
        results=results,
    )
