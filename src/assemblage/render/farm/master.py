"""The farm's master: submit every slice, merge the rows as they arrive, cancel on error or request.

The paper (§3) renders on a Condor farm: the master submits several jobs per individual, each
renders one slice of the POV-Ray scene, and the master merges the slices as they arrive. Scenes
are written here (`povray.write_scene`), planned (`plan`), run on a back end (`backends`) and
merged (`plan.Merge`); finished images are written as PNGs with POV-Ray's gamma chunks.
"""

from __future__ import annotations

import io
import os
import tempfile
import threading
import uuid
from collections.abc import Callable, Sequence
from contextlib import closing, contextmanager
from pathlib import Path

import numpy as np

from assemblage.render.farm.backends import Backend, InProcessBackend, open_backend
from assemblage.render.farm.plan import Merge, plan_slices, render_block, slice_jobs
from assemblage.render.povray import (
    Lighting,
    RenderError,
    ini_settings,
    ini_size,
    write_scene,
)


@contextmanager
def _backend(scheduler, slices, workers, cluster, cluster_config):
    given = isinstance(scheduler, Backend)
    if scheduler is None and cluster is None and (slices is None or int(slices) <= 1):
        backend: Backend = InProcessBackend()
    else:
        backend = open_backend(
            scheduler, workers=workers, cluster=cluster, cluster_config=cluster_config
        )
    try:
        yield backend
    finally:
        if not given:
            backend.close()


# -- the master: submit, merge as slices arrive -----------------------------------------------
def render_scenes(
    scenes: Sequence[str | os.PathLike],
    paths: Sequence[str | os.PathLike],
    *,
    size: tuple[int, int],
    quality: str = "final",
    ini: dict[str, str] | None = None,
    slices: int | None = None,
    scheduler=None,
    workers: int | None = None,
    cluster: str | None = None,
    cluster_config: str | os.PathLike | dict | None = None,
    on_slice: Callable[[int, int, tuple[int, int], np.ndarray], None] | None = None,
    cancel: threading.Event | Callable[[], bool] | None = None,
    timeout: float | None = None,
    threads: int | None = 1,
    results: list | None = None,
) -> list[Path]:
    """Render POV-Ray scene files to PNGs in slices, all scenes' slices submitted at once.

    Parameters
    ----------
    scenes, paths : one scene file and one output PNG per image.
    size : (width, height) of every image; ini : POV-Ray INI overrides (allowed keys only).
    slices : slices per image (default: adapted to the back end's workers, `plan_slices`).
    scheduler, workers, cluster, cluster_config : the back end (`open_backend`); by default
        in-process for one slice, else a LocalCluster for this render.
    on_slice : called as `on_slice(image_index, slice_index, (start, stop), image)` whenever a
        slice has been merged; `image` (height, width, channels) uint8 is the image so far.
    cancel : an Event or callable; once set/true the render stops with RenderCancelled.
    timeout : seconds one slice may take; threads : POV-Ray threads per slice (+WT).
    results : if a list, the SliceResult of every slice is appended (timings, benchmarks).

    The merged images are bit-identical to single renders (slices start on POV-Ray's 32-row
    blocks, or `Render_Block_Size` when the INI sets it).
    """
    if len(scenes) != len(paths):
        raise RenderError(f"{len(scenes)} scenes but {len(paths)} output paths")
    if not scenes:
        return []
    width, height = int(size[0]), int(size[1])
    settings = ini_settings(ini)
    block = render_block(settings)
    paths = [Path(p) for p in paths]
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
    if cancel is None:
        cancelled = lambda: False  # noqa: E731
    elif isinstance(cancel, threading.Event):
        cancelled = cancel.is_set
    else:
        cancelled = cancel
    token = uuid.uuid4().hex[:16]
    with _backend(scheduler, slices, workers, cluster, cluster_config) as backend:
        plan = plan_slices(height, backend.workers, slices=slices, block=block)
        jobs = slice_jobs(
            len(scenes), plan, (width, height), quality, tuple(settings.items()), timeout, threads
        )
        merge = Merge(len(scenes), height, len(plan))
        with closing(backend.run([Path(s) for s in scenes], jobs, token, cancelled)) as stream:
            for result in stream:
                i, s = result.job.scene, result.job.slice
                complete = merge.add(result)
                if results is not None:
                    results.append(result)
                if complete:
                    _save_png(merge.images[i], paths[i], merge.infos[i])
                if on_slice is not None:
                    on_slice(i, s.index, (s.start, s.stop), merge.images[i])
    return paths


def _save_png(image: np.ndarray, path: Path, info: dict) -> None:
    """Write the merged image, with POV-Ray's gamma and sRGB chunks, atomically."""
    import struct

    from PIL import Image, PngImagePlugin

    meta = PngImagePlugin.PngInfo()
    if "gamma" in info:
        meta.add(b"gAMA", struct.pack(">I", int(round(float(info["gamma"]) * 100000))))
    if "srgb" in info:
        meta.add(b"sRGB", struct.pack("B", int(info["srgb"])))
    if "Software" in info:
        meta.add_text("Software", str(info["Software"]))
    buffer = io.BytesIO()
    Image.fromarray(image).save(buffer, format="PNG", pnginfo=meta)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    tmp.write_bytes(buffer.getvalue())
    os.replace(tmp, path)


def render_population(
    assemblages: Sequence,
    paths: Sequence[str | os.PathLike],
    *,
    size: tuple[int, int] = (1280, 720),
    quality: str = "final",
    cameras: Sequence | None = None,
    ini: str | os.PathLike | dict[str, str] | None = None,
    background=(0.0, 0.0, 0.0),
    lighting: Lighting = Lighting(),
    scenes: Sequence[str | os.PathLike] | None = None,
    model: bool = False,
    **options,
) -> list[Path]:
    """Render every individual of a population with all their slices submitted at once (paper
    §3: "several jobs for each individual of the population").

    Parameters
    ----------
    assemblages, paths : one Assemblage and one output PNG per individual.
    cameras : one Camera per individual (default: each framed on its own assemblage).
    ini : INI overrides (file or dict); Width/Height there override `size`.
    scenes : also keep each individual's `.pov` scene at these paths.
    model : also render each mesh assemblage's source model underneath (see `write_scene`).
    **options : slices, scheduler, workers, cluster, cluster_config, on_slice, cancel, timeout,
        threads, results — as in `render_scenes` (`on_slice(individual, slice, rows, image)`).
    """
    settings = ini_settings(ini)
    size = ini_size(settings, size)
    if len(assemblages) != len(paths):
        raise RenderError(f"{len(assemblages)} assemblages but {len(paths)} output paths")
    cameras = list(cameras) if cameras is not None else [None] * len(assemblages)
    with tempfile.TemporaryDirectory(prefix="assemblage-farm-") as tmp:
        files = (
            [Path(s) for s in scenes]
            if scenes is not None
            else [Path(tmp) / f"scene-{i}.pov" for i in range(len(assemblages))]
        )
        for a, camera, f in zip(assemblages, cameras, files, strict=True):
            write_scene(
                a,
                f,
                camera=camera,
                size=size,
                background=background,
                lighting=lighting,
                model=model,
            )
        return render_scenes(files, paths, size=size, quality=quality, ini=settings, **options)


def render_sliced(
    assemblage,
    path: str | os.PathLike,
    *,
    camera=None,
    scene: str | os.PathLike | None = None,
    on_slice: Callable[[int, tuple[int, int], np.ndarray], None] | None = None,
    **options,
) -> Path:
    """Render one assemblage in slices (what `render_povray(..., slices=, scheduler=)` calls).

    `on_slice(slice_index, (start, stop), image)` is called as each slice is merged; the other
    options are those of `render_population`.
    """
    callback = (
        None if on_slice is None else (lambda _i, index, rows, image: on_slice(index, rows, image))
    )
    return render_population(
        [assemblage],
        [path],
        cameras=[camera],
        scenes=None if scene is None else [scene],
        on_slice=callback,
        **options,
    )[0]
