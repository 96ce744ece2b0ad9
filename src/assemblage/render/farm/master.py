"""The farm's master: submit every slice, merge the rows as they arrive, cancel on error or request.

The paper (§3) renders on a Condor farm: the master submits several jobs per individual, each
renders one slice of the POV-Ray scene, and the master merges the slices as they arrive. Scenes
are written here (`povray.write_scene`), planned (`plan`), run on a back end (`backends`) and
merged (`plan.Merge`); finished images are written as PNGs with POV-Ray's gamma chunks. Slices
lost with their workers are run again; the first failing slice ends the render with its error;
a cancel stops it (RenderCancelled). Each progress callback gets its own copy of the image.
"""

from __future__ import annotations

import functools
import io
import logging
import os
import tempfile
import threading
import uuid
from collections.abc import Callable, Sequence
from contextlib import closing, contextmanager
from pathlib import Path

import numpy as np

from assemblage.render.camera import Camera, object_bounds
from assemblage.render.farm.backends import Backend, BackendSpec, InProcessBackend
from assemblage.render.farm.cull import object_rows, slice_members
from assemblage.render.farm.plan import (
    LostSlice,
    Merge,
    SliceJob,
    plan_slices,
    render_block,
    slice_jobs,
)
from assemblage.render.farm.worker import RenderCancelled
from assemblage.render.povray import (
    RenderError,
    bounding_switches,
    write_scene,
    write_slice_scenes,
)
from assemblage.render.request import RenderRequest

#: Passes over slices lost with their workers before a render gives up.
RETRIES = 2
#: Where a render runs: a Backend (left open), its spec or a scheduler name (opened and closed
#: by the render), or None (in-process for one slice, else a LocalCluster for this render).
BackendLike = Backend | BackendSpec | str | None
#: Called as `on_slice(image_index, slice_index, (start, stop), image)` after each merge.
OnSlice = Callable[[int, int, tuple[int, int], np.ndarray], None]

log = logging.getLogger(__name__)


@contextmanager
def _opened(backend: BackendLike, slices: int | None):
    """The back end a render runs on; one it opened itself is closed after the render."""
    if isinstance(backend, Backend):
        yield backend
        return
    spec = BackendSpec(backend) if isinstance(backend, str) else backend or BackendSpec()
    unnamed = spec.scheduler is None and spec.cluster is None
    opened = InProcessBackend() if unnamed and (slices or 1) <= 1 else spec.open()
    try:
        yield opened
    finally:
        opened.close()


def _cancelled(cancel: threading.Event | Callable[[], bool] | None) -> Callable[[], bool]:
    if cancel is None:
        return lambda: False
    if isinstance(cancel, threading.Event):
        return cancel.is_set
    return cancel


def render_scenes(
    scenes: Sequence[str | os.PathLike],
    paths: Sequence[str | os.PathLike],
    request: RenderRequest,
    *,
    backend: BackendLike = None,
    on_slice: OnSlice | None = None,
    cancel: threading.Event | Callable[[], bool] | None = None,
    results: list | None = None,
) -> list[Path]:
    """Render POV-Ray scene files to PNGs in slices, all scenes' slices submitted at once.

    Parameters
    ----------
    scenes, paths : one scene file and one output PNG per image.
    request : size, quality, ini, slices, timeout and threads of the render (the scenes already
        hold the camera, lighting and model).
    backend : where the slices run (see `BackendLike`).
    on_slice : called as `on_slice(image_index, slice_index, (start, stop), image)` whenever a
        slice has been merged; `image` (height, width, channels) uint8 is the image so far.
    cancel : an Event or callable; once set/true the render stops with RenderCancelled.
    results : if a list, the SliceResult of every slice is appended (timings, benchmarks).

    The merged images are bit-identical to single renders (slices start on POV-Ray's 32-row
    blocks, or `Render_Block_Size` when the INI sets it). A slice lost with its worker(s) is run
    again (up to `RETRIES` more passes); a failing slice raises its error once and cancels the
    rest.
    """
    if len(scenes) != len(paths):
        raise RenderError(f"{len(scenes)} scenes but {len(paths)} output paths")
    if not scenes:
        return []
    block = render_block(request.settings)
    with _opened(backend, request.slices) as farm:
        plan = plan_slices(request.size[1], farm.workers, slices=request.slices, block=block)
        jobs = slice_jobs(
            len(scenes),
            plan,
            request.size,
            request.quality,
            request.ini,
            request.timeout,
            request.threads,
        )
        return _render(
            farm,
            [Path(s) for s in scenes],
            jobs,
            len(plan),
            paths,
            request,
            cancel,
            on_slice,
            results,
        )


def _render(
    farm: Backend,
    files: list[Path],
    jobs: list[SliceJob],
    slices: int,
    paths: Sequence[str | os.PathLike],
    request: RenderRequest,
    cancel,
    on_slice: OnSlice | None,
    results: list | None,
    resume: dict | None = None,
) -> list[Path]:
    """Run `jobs` (`slices` per image) on `farm`, merge, save each image to its path;
    `resume` maps an image's index to (its image so far, the slices already in it), whose jobs
    the caller has left out."""
    height = request.size[1]
    paths = [Path(p) for p in paths]
    for p in paths:
        p.parent.mkdir(parents=True, exist_ok=True)
    cancelled = _cancelled(cancel)
    render = uuid.uuid4().hex[:16]
    merge = Merge(len(paths), height, slices)
    for i, (image, done) in (resume or {}).items():
        if merge.preset(i, image, done):
            _save_png(merge.images[i], paths[i], merge.infos[i])
    for attempt in range(RETRIES + 1):
        if not jobs:
            return paths
        lost: list[LostSlice] = []
        # A fresh token per pass: the end of a pass forgets its token on the workers.
        token = render if attempt == 0 else f"{render}-{attempt}"
        with closing(farm.run(files, jobs, token, cancelled)) as stream:
            for outcome in stream:
                if isinstance(outcome, LostSlice):
                    lost.append(outcome)
                    continue
                i, s = outcome.job.scene, outcome.job.slice
                complete = merge.add(outcome)
                if results is not None:
                    results.append(outcome)
                if complete:
                    _save_png(merge.images[i], paths[i], merge.infos[i])
                if on_slice is not None:  # a copy: the caller may keep it
                    on_slice(i, s.index, (s.start, s.stop), merge.images[i].copy())
        if not lost:
            return paths
        if cancelled():
            raise RenderCancelled("render cancelled")
        if attempt == RETRIES:
            break
        jobs = [x.job for x in lost]
        log.warning("rendering %d lost slice(s) again: %s", len(lost), lost[0].reason)
    first = lost[0]
    raise RenderError(
        f"slice {first.job.slice.index} of image {first.job.scene} was lost "
        f"{RETRIES + 1} times ({first.reason}); render again"
    )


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
    request: RenderRequest | None = None,
    *,
    backend: BackendLike = None,
    cameras: Sequence | None = None,
    scenes: Sequence[str | os.PathLike] | None = None,
    on_slice: OnSlice | None = None,
    cancel: threading.Event | Callable[[], bool] | None = None,
    results: list | None = None,
    resume: Sequence | None = None,
) -> list[Path]:
    """Render every individual of a population with all their slices submitted at once (paper
    §3: "several jobs for each individual of the population").

    Parameters
    ----------
    assemblages, paths : one Assemblage and one output PNG per individual.
    request : the render's settings (default `RenderRequest()`).
    cameras : one Camera per individual (default: `request.camera`, or each framed on its own
        assemblage).
    scenes : also keep each individual's `.pov` scene at these paths.
    backend, on_slice, cancel, results : as in `render_scenes`
        (`on_slice(individual, slice, rows, image)`).
    resume : per individual, None or (its image so far (height, width, channels) uint8, the
        indices of the slices of the plan already in it): a render cut off and resumed on the
        same back end, whose done slices are not rendered again (the plan must be the one the
        first run used: the same size, `request.slices` and back end).
    """
    request = request if request is not None else RenderRequest()
    if len(assemblages) != len(paths):
        raise RenderError(f"{len(assemblages)} assemblages but {len(paths)} output paths")
    cameras = list(cameras) if cameras is not None else [request.camera] * len(assemblages)
    if scenes is not None and len(scenes) != len(assemblages):
        raise RenderError(f"{len(assemblages)} assemblages but {len(scenes)} scene paths")
    if not assemblages:
        return []
    block = render_block(request.settings)
    with (
        tempfile.TemporaryDirectory(prefix="assemblage-farm-") as tmp,
        _opened(backend, request.slices) as farm,
    ):
        plan = plan_slices(request.size[1], farm.workers, slices=request.slices, block=block)
        files: list[Path] = []
        jobs: list[SliceJob] = []
        for i, (a, camera) in enumerate(zip(assemblages, cameras, strict=True)):
            camera = camera or Camera.for_assemblage(a, request.aspect)
            kept = None if scenes is None else Path(scenes[i])
            jobs += _write_scenes(a, i, camera, plan, request, Path(tmp), files, kept)
        done, skip = {}, set()
        for i, r in enumerate(resume or ()):
            if r is None:
                continue
            image, indices = r
            indices = {int(k) for k in indices}
            if not indices <= {s.index for s in plan}:
                raise RenderError(
                    f"image {i} resumes slices {sorted(indices)} of a plan of {len(plan)}"
                )
            done[i] = (image, [s for s in plan if s.index in indices])
            skip |= {(i, k) for k in indices}
        jobs = [j for j in jobs if (j.scene, j.slice.index) not in skip]
        jobs.sort(key=lambda job: (job.slice.index, job.scene))  # every image's first slice first
        return _render(
            farm, files, jobs, len(plan), paths, request, cancel, on_slice, results, done
        )


def _write_scenes(
    a,
    index: int,
    camera: Camera,
    plan: Sequence,
    request: RenderRequest,
    folder: Path,
    files: list[Path],
    kept: Path | None,
) -> list[SliceJob]:
    """Write image `index`'s scene(s), append them to `files`, return the image's jobs.

    One scene per slice, holding only the objects that can touch its rows (`cull`), when the
    plan has several slices and the assemblage is large (`povray.BSP_FROM`); else one whole
    scene that every slice renders. `kept` also keeps the whole scene there.
    """
    common = dict(
        camera=camera, size=request.size, background=request.background, lighting=request.lighting
    )
    switches = bounding_switches(len(a))
    job = functools.partial(
        SliceJob,
        index,
        size=request.size,
        quality=request.quality,
        ini=request.ini,
        timeout=request.timeout,
        threads=request.threads,
        switches=switches,
    )
    if kept is not None:
        write_scene(a, kept, model=request.model if request.model is not None else False, **common)
    if len(plan) > 1 and switches:
        rows = object_rows(
            a.position,
            a.scale,
            camera,
            request.size,
            lighting=request.lighting,
            scene_box=_scene_box(a, request.model),
        )
        parts = [folder / f"scene-{index}-{s.index}.pov" for s in plan]
        write_slice_scenes(a, parts, slice_members(rows, plan), model=request.model, **common)
        first = len(files)
        files += parts
        return [job(s, file=first + k) for k, s in enumerate(plan)]
    if kept is not None:
        whole = kept
    else:
        whole = folder / f"scene-{index}.pov"
        write_scene(a, whole, model=request.model if request.model is not None else False, **common)
    files.append(whole)
    return [job(s, file=len(files) - 1) for s in plan]


def _scene_box(a, model) -> tuple[np.ndarray, np.ndarray]:
    """The box around everything that can receive a shadow: the objects and the source model."""
    lo, hi = object_bounds(a)
    if model is not None and len(model[0]):
        vertices = np.asarray(model[0], float)
        lo, hi = np.minimum(lo, vertices.min(0)), np.maximum(hi, vertices.max(0))
    return lo, hi


def render_sliced(
    assemblage,
    path: str | os.PathLike,
    request: RenderRequest | None = None,
    *,
    backend: BackendLike = None,
    scene: str | os.PathLike | None = None,
    on_slice: Callable[[int, tuple[int, int], np.ndarray], None] | None = None,
    cancel: threading.Event | Callable[[], bool] | None = None,
    results: list | None = None,
    resume: tuple[np.ndarray, Sequence[int]] | None = None,
) -> Path:
    """Render one assemblage in slices (what `render_povray(..., slices=, scheduler=)` calls).

    `on_slice(slice_index, (start, stop), image)` is called as each slice is merged; `scene`
    keeps the `.pov` file; `resume` = (image so far, indices of its done slices) renders only
    the other slices (see `render_population`); the rest is as in `render_scenes`.
    """
    callback = (
        None if on_slice is None else (lambda _i, index, rows, image: on_slice(index, rows, image))
    )
    return render_population(
        [assemblage],
        [path],
        request,
        backend=backend,
        scenes=None if scene is None else [scene],
        on_slice=callback,
        cancel=cancel,
        results=results,
        resume=None if resume is None else [resume],
    )[0]
