"""Final renders: an assemblage to a PNG with POV-Ray, in one run or in slices on the farm.

`render_povray` is the one entry point; it writes the scene and runs POV-Ray once
(`povray.run_povray`), or hands the render to the farm (`farm.render_sliced`), the one place
that plans, runs and merges slices. The dependency points one way: final → farm → povray.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path

import numpy as np

from assemblage.render.camera import Camera
from assemblage.render.farm import render_sliced
from assemblage.render.povray import Lighting, ini_settings, ini_size, run_povray, write_scene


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
    scheduler=None,
    on_slice: Callable[[int, tuple[int, int], np.ndarray], None] | None = None,
    model: bool = False,
    **farm_options,
) -> Path:
    """Render an assemblage to a PNG with POV-Ray, in one run or in slices on a render farm.

    Parameters
    ----------
    ini : a person's INI overrides (file or dict of allowed keys), applied after the preset.
    scene : also keep the `.pov` scene at this path.
    slices, scheduler : render in row slices (`render/farm.py`), bit-identical to one run:
        `slices` per image (None: adapted to the workers) on `scheduler` "none" (in-process),
        "local" (a LocalCluster; the default once slices are asked for), "tcp://host:8786" or a
        farm Backend. Leaving both None renders in one POV-Ray run.
    on_slice : with slices, called as `on_slice(index, (start, stop), image_so_far)`.
    model : also render the source mesh itself, in grey, under the objects (paper Fig. 11 a).
    farm_options : further options of `farm.render_sliced` (workers, cancel, cluster, ...).
    """
    if slices is not None or scheduler is not None or on_slice is not None or farm_options:
        return render_sliced(
            assemblage,
            path,
            size=size,
            quality=quality,
            camera=camera,
            ini=ini,
            background=background,
            lighting=lighting,
            timeout=timeout,
            scene=scene,
            slices=slices,
            scheduler=scheduler,
            on_slice=on_slice,
            model=model,
            **farm_options,
        )
    settings = ini_settings(ini)
    size = ini_size(settings, size)
    with tempfile.TemporaryDirectory(prefix="assemblage-scene-") as tmp:
        scene_path = Path(scene) if scene is not None else Path(tmp) / "scene.pov"
        write_scene(
            assemblage,
            scene_path,
            camera=camera,
            size=size,
            background=background,
            lighting=lighting,
            model=model,
        )
        return run_povray(
            scene_path, path, size=size, quality=quality, ini=settings, timeout=timeout
        )
