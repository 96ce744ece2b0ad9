"""What runs where a slice is rendered: one POV-Ray run per slice, and the render's processes.

`render_slice` renders one `SliceJob` from a scene file and returns only its rows. Every POV-Ray
process it starts is registered in a `ProcessRegistry` under its render's token, so that a cancel
(`reap`) kills exactly that render's processes, including one that starts after the cancel came.
An `InProcessBackend` owns one registry; a Dask worker holds one in its `extensions` (the `dask_*`
functions are the tasks and `client.run` calls the farm sends there).
"""

from __future__ import annotations

import os
import resource
import signal
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from assemblage.errors import RenderCancelled, RenderError
from assemblage.render.farm.plan import SliceJob, SliceResult
from assemblage.render.povray import run_povray

#: Folder of a worker's scene cache, under its local directory.
SCENE_DIR = "assemblage-scenes"
#: Name of the registry in a Dask worker's `extensions`.
EXTENSION = "assemblage-farm"


class ProcessRegistry:
    """The POV-Ray processes of the renders running in this process, by render token.

    Also remembers cancelled tokens (so a slice that starts after its cancel is refused and a
    process started after it is killed at once) and counts the scene files written per token.
    """

    #: Cancelled tokens remembered; the oldest half is forgotten beyond this.
    MEMORY = 1000

    def __init__(self):
        self._lock = threading.Lock()
        self._live: dict[str, set] = {}
        self._cancelled: dict[str, float] = {}
        self._scene_writes: dict[str, int] = {}

    def __repr__(self) -> str:
        return f"ProcessRegistry(live={sum(len(p) for p in self._live.values())})"

    def cancelled(self, token: str) -> bool:
        """Whether render `token` was cancelled here."""
        with self._lock:
            return token in self._cancelled

    def register(self, token: str, proc) -> None:
        """Record `proc` as a process of render `token`; kill it if that render is cancelled."""
        with self._lock:
            if token not in self._cancelled:
                self._live.setdefault(token, set()).add(proc)
                return
        _killpg(proc)

    def unregister(self, token: str, proc) -> None:
        with self._lock:
            live = self._live.get(token)
            if live is not None:
                live.discard(proc)
                if not live:
                    self._live.pop(token, None)

    def reap(self, token: str, workdir: str | None = None) -> int:
        """Cancel render `token`: kill its POV-Ray processes (now and any started later), delete
        its scene files under `workdir`. Returns the number of processes killed."""
        with self._lock:
            self._cancelled[token] = time.monotonic()
            if len(self._cancelled) > self.MEMORY:  # keep the memory of old renders bounded
                for old in sorted(self._cancelled, key=self._cancelled.get)[: self.MEMORY // 2]:
                    self._cancelled.pop(old, None)
            procs = self._live.pop(token, set())
        for proc in procs:
            _killpg(proc)
        deadline = time.monotonic() + 2.0
        while procs and time.monotonic() < deadline and any(p.poll() is None for p in procs):
            time.sleep(0.01)
        forget_scenes(token, workdir)
        return len(procs)

    def cached_scene(self, data: bytes, token: str, scene: int, workdir: str) -> Path:
        """The scene's file in the cache under `workdir`, written on first use (once here)."""
        folder = Path(workdir) / SCENE_DIR
        path = folder / f"{token}-{scene}.pov"
        with self._lock:
            if not path.exists():
                folder.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
                tmp.write_bytes(data)
                os.replace(tmp, path)
                self._scene_writes[token] = self._scene_writes.get(token, 0) + 1
        return path

    def scene_writes(self, token: str | None = None) -> int:
        """Scene files written here for render `token` (all renders: None)."""
        with self._lock:
            if token is None:
                return sum(self._scene_writes.values())
            return self._scene_writes.get(token, 0)


def forget_scenes(token: str, workdir: str | None = None) -> None:
    """Delete the scene files of render `token` in `workdir` (a worker's scene cache)."""
    if workdir is None:
        return
    folder = Path(workdir) / SCENE_DIR
    for path in folder.glob(f"{token}-*.pov"):
        path.unlink(missing_ok=True)


def _killpg(proc) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def render_slice(
    scene: str | os.PathLike,
    token: str,
    job: SliceJob,
    workdir: str | None = None,
    *,
    registry: ProcessRegistry | None = None,
) -> SliceResult:
    """Render one slice job of render `token` from a scene file; returns only the slice's rows.

    Its POV-Ray process is registered in `registry` (a private one when not given) while it runs;
    a slice of a cancelled render raises RenderCancelled.
    """
    from PIL import Image

    registry = registry if registry is not None else ProcessRegistry()
    if registry.cancelled(token):
        raise RenderCancelled("render cancelled")
    started = time.perf_counter()
    procs: list = []

    def on_start(proc) -> None:
        procs.append(proc)
        registry.register(token, proc)

    before = children_cpu()
    with tempfile.TemporaryDirectory(prefix="assemblage-slice-", dir=workdir) as tmp:
        out = Path(tmp) / "slice.png"
        try:
            run_povray(
                scene,
                out,
                size=job.size,
                quality=job.quality,
                ini=dict(job.ini),
                rows=job.slice.rows,
                timeout=job.timeout,
                threads=job.threads,
                on_start=on_start,
                tmpdir=workdir,
                switches=job.switches,
            )
        except RenderError:
            if registry.cancelled(token):
                raise RenderCancelled("render cancelled") from None
            raise
        finally:
            for proc in procs:
                registry.unregister(token, proc)
        with Image.open(out) as image:
            image.load()
            info = {k: image.info[k] for k in ("gamma", "srgb", "Software") if k in image.info}
            full = np.asarray(image)
    if full.dtype != np.uint8 or full.shape[0] != job.size[1]:
        raise RenderError(
            f"povray wrote a {full.shape[1]}×{full.shape[0]} {full.dtype} image for a "
            f"{job.size[0]}×{job.size[1]} 8-bit slice"
        )
    rows = np.ascontiguousarray(full[job.slice.start : job.slice.stop])
    return SliceResult(
        job, rows, info, time.perf_counter() - started, children_cpu() - before, str(os.getpid())
    )


def children_cpu() -> float:
    """CPU seconds (user + system) of this process's finished child processes."""
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


# -- on a Dask worker -------------------------------------------------------------------------
def worker_registry(worker) -> ProcessRegistry:
    """The registry of a Dask worker (one per worker process, kept in its `extensions`)."""
    return worker.extensions.setdefault(EXTENSION, ProcessRegistry())


def dask_slice(scene_bytes: bytes, token: str, job: SliceJob) -> SliceResult:
    """The Dask task: cache the scattered scene on this worker's disk once, render the slice."""
    from distributed import get_worker

    worker = get_worker()
    registry = worker_registry(worker)
    path = registry.cached_scene(scene_bytes, token, job.source, worker.local_directory)
    result = render_slice(path, token, job, worker.local_directory, registry=registry)
    result.worker = worker.address
    return result


def dask_reap(token: str, dask_worker=None) -> int:
    """`client.run` on every worker: cancel render `token` there (see `ProcessRegistry.reap`)."""
    return worker_registry(dask_worker).reap(token, dask_worker.local_directory)


def dask_scene_writes(token: str | None = None, dask_worker=None) -> int:
    """`client.run` on every worker: scene files it wrote for render `token` (all: None)."""
    return worker_registry(dask_worker).scene_writes(token)


def dask_children_cpu() -> float:
    """`client.run` on every worker: CPU seconds of its finished POV-Ray processes."""
    return children_cpu()
