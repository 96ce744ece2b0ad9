"""Render farm: POV-Ray renders cut into row slices, run on Dask or in-process, merged bit-exact.

The paper (§3) renders on a Condor farm: the master submits several jobs per individual, each
renders one slice of the POV-Ray scene, and the master merges the slices as they arrive. Here:

    plan_slices(height, workers)        rows → slices starting on 32-row blocks (bit-exact merge)
    render_population(assemblages, …)   every individual's slices submitted at once
    render_sliced(assemblage, path, …)  one image (what `render_povray(slices=…)` calls)
    render_scenes(scene_files, …)       the same for scenes already written

Back ends share one small interface, `Backend.run(scenes, jobs, token, cancelled)`, which runs slice
jobs and yields their results in completion order (cf. httpx's transports):

    Backend
    ├── InProcessBackend   threads of this process, no Dask (tests, fallback)
    └── DaskBackend        any `distributed.Client`:
                           .local(n)            a LocalCluster of n one-thread workers
                           .connect(address)    a running scheduler, e.g. tcp://host:8786
                           .jobqueue(kind, f)   dask-jobqueue HTCondor (the paper's Condor) / SLURM

Each scene is shipped to the workers once (scattered by broadcast, written to each worker's disk
once) and each task returns only its rows. A worker that dies loses nothing (Dask reruns its
slices and the merge is still bit-exact); a failing slice raises its POV-Ray error once and
cancels the rest; cancelling (a `cancel` event or callable, KeyboardInterrupt) kills every
POV-Ray process of the render on every worker and removes its files.

Exceptions: `RenderError` (render/povray.py) ← `RenderCancelled`.
"""

from __future__ import annotations

import inspect
import io
import logging
import os
import resource
import signal
import tempfile
import threading
import time
import uuid
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from contextlib import closing, contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from assemblage.errors import RenderCancelled
from assemblage.fileio import read_text, toml
from assemblage.render.povray import (
    Lighting,
    RenderError,
    ini_settings,
    ini_size,
    run_povray,
    write_scene,
)

#: POV-Ray's render block (rows and columns); slice starts on its multiples merge bit-exactly.
BLOCK = 32
#: Slices per worker when the count is not given: enough that uneven rows balance, few enough
#: that re-parsing the scene for every slice stays cheap (see the README's scaling model).
PER_WORKER = 2
#: Cluster kinds of dask-jobqueue and their classes.
JOBQUEUE = {"htcondor": "HTCondorCluster", "slurm": "SLURMCluster"}
#: Keys of a cluster configuration file read by assemblage itself (the rest go to dask-jobqueue).
OWN_KEYS = {
    "jobs": "number of batch jobs to submit (default 1)",
    "worker_timeout": "seconds to wait for the first worker (default 600)",
}

log = logging.getLogger(__name__)


# -- slice plan -----------------------------------------------------------------------------------
@dataclass(frozen=True)
class Slice:
    """Rows `start:stop` (0-based, half-open) of an image; slice `index` of its plan."""

    index: int
    start: int
    stop: int

    @property
    def rows(self) -> tuple[int, int]:
        """POV-Ray's +SR/+ER (1-based, inclusive)."""
        return self.start + 1, self.stop

    def __len__(self) -> int:
        return self.stop - self.start


def slice_count(
    height: int, workers: int = 1, *, per_worker: int = PER_WORKER, block: int = BLOCK
) -> int:
    """Slices of an image of `height` rows for `workers` parallel workers: one for a single
    worker, else `per_worker` per worker, never more than there are `block`-row blocks."""
    blocks = -(-int(height) // block)
    wanted = 1 if workers <= 1 else int(workers) * per_worker
    return max(1, min(wanted, blocks))


def plan_slices(
    height: int,
    workers: int = 1,
    *,
    slices: int | None = None,
    per_worker: int = PER_WORKER,
    block: int = BLOCK,
) -> list[Slice]:
    """Cut `height` rows into contiguous slices whose starts are multiples of `block`.

    Parameters
    ----------
    workers : parallel workers the slices are for (see `slice_count`).
    slices : the count asked for instead (an override; capped at the number of blocks).

    Returns the slices top to bottom; together they cover every row exactly once, and their
    sizes differ by at most one block.
    """
    if height < 1:
        raise RenderError(f"image height {height} must be at least 1 row")
    if block < 1:
        raise RenderError(f"render block size {block} must be at least 1")
    blocks = -(-int(height) // block)
    if slices is not None:
        if int(slices) < 1:
            raise RenderError(f"slices must be at least 1, not {slices}")
        k = min(int(slices), blocks)
    else:
        k = slice_count(height, workers, per_worker=per_worker, block=block)
    edges = [min(height, (i * blocks // k) * block) for i in range(k)] + [height]
    return [Slice(i, edges[i], edges[i + 1]) for i in range(k)]


# -- jobs and their results -------------------------------------------------------------------
@dataclass(frozen=True)
class SliceJob:
    """One task: render `slice` of scene number `scene` of the current render."""

    scene: int
    slice: Slice
    size: tuple[int, int]
    quality: str
    ini: tuple[tuple[str, str], ...] = ()
    timeout: float | None = None
    threads: int | None = 1


@dataclass
class SliceResult:
    """What a task sends back: only the rows of its slice.

    pixels : (len(slice), width, channels) uint8
    info : PNG metadata POV-Ray wrote (gamma, sRGB intent, software), kept on the merged file.
    seconds : wall time of the task; cpu : CPU seconds of its POV-Ray process (exact when the
        worker runs one task at a time, as the farm's own workers do).
    """

    job: SliceJob
    pixels: np.ndarray
    info: dict = field(default_factory=dict)
    seconds: float = 0.0
    cpu: float = 0.0
    worker: str = ""


# -- worker side ------------------------------------------------------------------------------
# Every POV-Ray process a task starts is registered under its render's token, so that a cancel
# (sent to every worker with `reap`) kills exactly that render's processes, including one that
# starts after the cancel arrived. These live per worker process.
_LOCK = threading.Lock()
_LIVE: dict[str, set] = {}
_CANCELLED: dict[str, float] = {}
_SCENE_WRITES: dict[str, int] = {}
_SCENE_DIR = "assemblage-scenes"


def reap(token: str, workdir: str | None = None) -> int:
    """Cancel render `token` in this process: kill its POV-Ray processes (now and any started
    later), delete its scene files under `workdir`. Returns the number of processes killed."""
    with _LOCK:
        _CANCELLED[token] = time.monotonic()
        if len(_CANCELLED) > 1000:  # keep the memory of old renders bounded
            for old in sorted(_CANCELLED, key=_CANCELLED.get)[:500]:
                _CANCELLED.pop(old, None)
        procs = _LIVE.pop(token, set())
    for proc in procs:
        _killpg(proc)
    deadline = time.monotonic() + 2.0
    while procs and time.monotonic() < deadline and any(p.poll() is None for p in procs):
        time.sleep(0.01)
    forget_scenes(token, workdir)
    return len(procs)


def forget_scenes(token: str, workdir: str | None = None) -> None:
    """Delete the scene files of render `token` in `workdir` (a worker's scene cache)."""
    if workdir is None:
        return
    folder = Path(workdir) / _SCENE_DIR
    for path in folder.glob(f"{token}-*.pov"):
        path.unlink(missing_ok=True)


def scene_writes(token: str | None = None) -> int:
    """How many scene files this process wrote for render `token` (all renders: None)."""
    return _SCENE_WRITES.get(token, 0) if token is not None else sum(_SCENE_WRITES.values())


def _killpg(proc) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError):
        pass


def _register(token: str, proc) -> None:
    with _LOCK:
        if token not in _CANCELLED:
            _LIVE.setdefault(token, set()).add(proc)
            return
    _killpg(proc)


def _unregister(token: str, proc) -> None:
    with _LOCK:
        live = _LIVE.get(token)
        if live is not None:
            live.discard(proc)
            if not live:
                _LIVE.pop(token, None)


def _cached_scene(data: bytes, token: str, scene: int, workdir: str) -> Path:
    """The scene's file in this worker's cache, written on first use (once per worker)."""
    folder = Path(workdir) / _SCENE_DIR
    path = folder / f"{token}-{scene}.pov"
    with _LOCK:
        if not path.exists():
            folder.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            tmp.write_bytes(data)
            os.replace(tmp, path)
            _SCENE_WRITES[token] = _SCENE_WRITES.get(token, 0) + 1
    return path


def render_slice(
    scene: str | os.PathLike, token: str, job: SliceJob, workdir: str | None = None
) -> SliceResult:
    """Render one slice job of render `token` from a scene file; returns only the slice's rows."""
    from PIL import Image

    with _LOCK:
        if token in _CANCELLED:
            raise RenderCancelled("render cancelled")
    started = time.perf_counter()
    procs: list = []

    def on_start(proc) -> None:
        procs.append(proc)
        _register(token, proc)

    before = _children_cpu()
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
            )
        except RenderError:
            with _LOCK:
                if token in _CANCELLED:
                    raise RenderCancelled("render cancelled") from None
            raise
        finally:
            for proc in procs:
                _unregister(token, proc)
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
        job, rows, info, time.perf_counter() - started, _children_cpu() - before, str(os.getpid())
    )


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _dask_slice(scene_bytes: bytes, token: str, job: SliceJob) -> SliceResult:
    """The Dask task: cache the scattered scene on this worker's disk once, render the slice."""
    from distributed import get_worker

    worker = get_worker()
    path = _cached_scene(scene_bytes, token, job.scene, worker.local_directory)
    result = render_slice(path, token, job, worker.local_directory)
    result.worker = worker.address
    return result


def _dask_reap(token: str, dask_worker=None) -> int:
    return reap(token, dask_worker.local_directory if dask_worker is not None else None)


def _dask_scene_writes(token: str | None = None) -> int:
    return scene_writes(token)


def _dask_children_cpu() -> float:
    return _children_cpu()


# -- back ends --------------------------------------------------------------------------------
class Backend(ABC):
    """Where slice jobs run. Subclasses implement `run`; `workers` sizes the slice plan."""

    #: Parallel slots (worker threads) the slice plan is made for.
    workers: int = 1

    @abstractmethod
    def run(
        self,
        scenes: Sequence[Path],
        jobs: Sequence[SliceJob],
        token: str,
        cancelled: Callable[[], bool],
    ) -> Iterator[SliceResult]:
        """Run every job on its scene and yield the results in the order they complete.

        Raises the first job's error (a RenderError as POV-Ray put it), or RenderCancelled once
        `cancelled()` is true. Leaving the iterator early (an error, a close, an interrupt)
        cancels the remaining jobs and kills their POV-Ray processes before it returns.
        """

    def close(self) -> None:
        """Release what the back end started (clusters, threads)."""

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class InProcessBackend(Backend):
    """Slices run by `workers` threads of this process, each one POV-Ray at a time; no Dask."""

    def __init__(self, workers: int = 1):
        if int(workers) < 1:
            raise RenderError(f"workers must be at least 1, not {workers}")
        self.workers = int(workers)

    def __repr__(self) -> str:
        return f"InProcessBackend(workers={self.workers})"

    def run(self, scenes, jobs, token, cancelled):
        pool = ThreadPoolExecutor(self.workers, thread_name_prefix="assemblage-slice")
        pending = set()
        try:
            pending = {pool.submit(render_slice, scenes[job.scene], token, job) for job in jobs}
            while pending:
                if cancelled():
                    raise RenderCancelled("render cancelled")
                done, pending = wait_futures(pending, timeout=0.05, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        finally:
            for future in pending:
                future.cancel()
            reap(token)
            pool.shutdown(wait=True, cancel_futures=True)


class DaskBackend(Backend):
    """Slices as Dask tasks on a `distributed.Client`'s workers (one task per worker thread)."""

    def __init__(
        self,
        client,
        *,
        owned: Sequence = (),
        expected_workers: int | None = None,
        worker_timeout: float | None = None,
    ):
        self.client = client
        self._owned = list(owned)
        self._expected = expected_workers
        self._worker_timeout = worker_timeout

    def __repr__(self) -> str:
        return f"DaskBackend({self.client.scheduler.address!r}, workers={self.workers})"

    @property
    def workers(self) -> int:
        infos = self.client.scheduler_info().get("workers", {}).values()
        threads = sum(int(w.get("nthreads", 1)) for w in infos)
        return max(threads, self._expected or 0, 1)

    # constructors ------------------------------------------------------------------------------
    @classmethod
    def local(cls, workers: int | None = None) -> DaskBackend:
        """A LocalCluster on this machine: `workers` one-thread worker processes (default: one
        per CPU core), on 127.0.0.1 only, without a dashboard."""
        Client, LocalCluster = _distributed("Client", "LocalCluster")
        n = int(workers) if workers else (os.cpu_count() or 1)
        if n < 1:
            raise RenderError(f"workers must be at least 1, not {workers}")
        cluster = LocalCluster(
            n_workers=n,
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address=None,
            silence_logs=logging.ERROR,
            scheduler_kwargs={
                "dashboard_address": "127.0.0.1:0"
            },  # its HTTP server on loopback too
        )
        try:
            client = Client(cluster)
        except BaseException:
            cluster.close()
            raise
        return cls(client, owned=[client, cluster])

    @classmethod
    def connect(cls, address: str, *, timeout: float = 30) -> DaskBackend:
        """A running Dask scheduler, e.g. `tcp://host:8786` (its workers need assemblage and povray)."""
        (Client,) = _distributed("Client")
        try:
            client = Client(address, timeout=timeout)
        except (OSError, TimeoutError) as e:
            raise RenderError(f"cannot reach the Dask scheduler at {address}: {e}") from None
        return cls(client, owned=[client])

    @classmethod
    def jobqueue(cls, kind: str, config: str | os.PathLike | dict) -> DaskBackend:
        """A dask-jobqueue cluster (`kind` htcondor or slurm) from a configuration file or dict;
        submits `jobs` batch jobs (see `read_cluster_config`)."""
        (Client,) = _distributed("Client")
        settings = (
            read_cluster_config(kind, config)
            if not isinstance(config, dict)
            else validate_cluster_config(kind, config)
        )
        own = {k: settings.pop(k) for k in list(settings) if k in OWN_KEYS}
        cluster = jobqueue_cluster(kind, settings)
        try:
            jobs = int(own.get("jobs", 1))
            cluster.scale(jobs=jobs)
            client = Client(cluster)
        except BaseException:
            cluster.close()
            raise
        cores = int(settings.get("cores") or _jobqueue_default(kind, "cores") or 1)
        return cls(
            client,
            owned=[client, cluster],
            expected_workers=jobs * cores,  # worker threads
            worker_timeout=float(own.get("worker_timeout", 600)),
        )

    def close(self) -> None:
        for thing in self._owned:
            try:
                thing.close()
            except Exception as e:  # closing is best effort; say what failed
                log.warning("closing %r failed: %s", thing, e)
        self._owned.clear()

    # the interface ----------------------------------------------------------------------------
    def run(self, scenes, jobs, token, cancelled):
        (as_completed,) = _distributed("as_completed")
        client = self.client
        if self._worker_timeout is not None and not client.scheduler_info().get("workers"):
            try:
                client.wait_for_workers(1, timeout=self._worker_timeout)
            except TimeoutError:
                raise RenderError(
                    f"no Dask worker joined within {self._worker_timeout:g} s (are the batch jobs queued? "
                    "check condor_q / squeue)"
                ) from None
        shipped: list = []
        futures: list = []
        try:
            for i, scene in enumerate(scenes):
                shipped.append(client.scatter(Path(scene).read_bytes(), broadcast=True, hash=False))
            for job in jobs:
                futures.append(
                    client.submit(
                        _dask_slice,
                        shipped[job.scene],
                        token,
                        job,
                        pure=False,
                        key=f"assemblage-slice-{token}-{job.scene}-{job.slice.index}",
                    )
                )
            ready = as_completed(futures)
            left = len(futures)
            while left:
                if cancelled():
                    raise RenderCancelled("render cancelled")
                batch = ready.next_batch(block=False) if ready.has_ready() else []
                if not batch:
                    time.sleep(0.02)
                    continue
                for future in batch:
                    left -= 1
                    yield _result(future)
        finally:
            if futures or shipped:
                self._cancel(futures + shipped, token)

    def _cancel(self, futures: list, token: str) -> None:
        client = self.client
        try:
            client.cancel([f for f in futures if not f.done()], force=True)
        except Exception as e:
            log.warning("cancelling slices failed: %s", e)
        try:  # kill this render's POV-Ray processes on every worker and drop its scene files
            client.run(_dask_reap, token, on_error="return")
        except Exception as e:
            log.warning("stopping slices on the workers failed: %s", e)


def _result(future) -> SliceResult:
    status = future.status
    if status == "finished":
        return future.result()
    if status == "cancelled":
        raise RenderCancelled("render cancelled (its slices were cancelled on the scheduler)")
    if status == "lost":
        raise RenderError("a slice's scene was lost with every worker that held it; render again")
    error = future.exception()
    if isinstance(error, RenderError):
        raise error
    if type(error).__name__ == "KilledWorker":
        raise RenderError(f"a slice failed because its workers kept dying ({error})") from None
    raise RenderError(f"a slice failed on its worker: {type(error).__name__}: {error}") from None


def _distributed(*names: str):
    try:
        import distributed
    except ImportError:
        raise RenderError(
            "the render farm needs Dask: pip install 'dask[distributed]' (or use scheduler='none')"
        ) from None
    return tuple(getattr(distributed, n) for n in names)


def open_backend(
    scheduler=None,
    *,
    workers: int | None = None,
    cluster: str | None = None,
    cluster_config: str | os.PathLike | dict | None = None,
) -> Backend:
    """The back end named by `scheduler`: "none" (in-process), "local" (LocalCluster, the
    default), a scheduler address ("tcp://host:8786"), or a Backend (returned as it is); or a
    dask-jobqueue cluster when `cluster` ("htcondor" or "slurm") and `cluster_config` are given."""
    if isinstance(scheduler, Backend):
        return scheduler
    if cluster is not None:
        if scheduler not in (None, "local"):
            raise RenderError(
                f"give either a scheduler ({scheduler}) or a cluster ({cluster}), not both"
            )
        if cluster_config is None:
            raise RenderError(
                f"cluster {cluster!r} needs a configuration file (--cluster-config FILE)"
            )
        return DaskBackend.jobqueue(cluster, cluster_config)
    if cluster_config is not None:
        raise RenderError(
            "a cluster configuration needs a cluster kind (--cluster htcondor or slurm)"
        )
    name = "local" if scheduler is None else str(scheduler).strip()
    if name.lower() == "none":
        return InProcessBackend(workers or 1)
    if name.lower() == "local":
        return DaskBackend.local(workers)
    if "://" in name:
        return DaskBackend.connect(name)
    raise RenderError(
        f"scheduler {name!r}: expected none, local or an address like tcp://host:8786"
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


# -- cluster configuration --------------------------------------------------------------------
def _jobqueue_class(kind: str):
    name = JOBQUEUE.get(str(kind).lower())
    if name is None:
        raise RenderError(f"cluster {kind!r}: expected {' or '.join(JOBQUEUE)}")
    try:
        import dask_jobqueue
    except ImportError:
        raise RenderError(
            f"--cluster {kind} needs dask-jobqueue: pip install 'assemblage[cluster]' (or pip install dask-jobqueue)"
        ) from None
    return getattr(dask_jobqueue, name)


def cluster_keys(kind: str) -> set[str]:
    """Keys a `kind` configuration may hold: the jobqueue class's and its job's parameters."""
    cls = _jobqueue_class(kind)
    from dask_jobqueue.core import Job, JobQueueCluster

    names: set[str] = set()
    for fn in (JobQueueCluster.__init__, cls.job_cls.__init__, Job.__init__):
        names |= {
            p.name
            for p in inspect.signature(fn).parameters.values()
            if p.kind not in (p.VAR_KEYWORD, p.VAR_POSITIONAL)
        }
    return (
        names
        - {
            "self",
            "job_cls",
            "loop",
            "asynchronous",
            "scheduler_cls",
            "scheduler",
            "n_workers",
            "security",
            "config_name",
            "name",
        }
    ) | set(OWN_KEYS)


def read_cluster_config(kind: str, path: str | os.PathLike) -> dict:
    """Read and validate a cluster configuration file (.toml, .yaml or .yml).

    The file holds dask-jobqueue's keyword arguments (`cores`, `memory`, `processes`, `queue`,
    `walltime`, `job_extra_directives`, `scheduler_options`, ...) at the top level or in a table
    named after the kind (`[htcondor]`), plus `jobs` (how many batch jobs to submit).
    """
    path = Path(path)
    text = read_text(path, "cluster configuration file", error=RenderError)
    suffix = path.suffix.lower()
    try:
        if suffix == ".toml":
            data = toml().loads(text)
        elif suffix in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text)
        else:
            raise RenderError(f"{path}: a cluster configuration is a .toml, .yaml or .yml file")
    except RenderError:
        raise
    except Exception as e:  # the parsers' own errors name the line
        raise RenderError(
            f"{path}: not valid {suffix[1:].upper()}: {str(e).splitlines()[0]}"
        ) from None
    return validate_cluster_config(kind, data, where=str(path))


def validate_cluster_config(kind: str, data, *, where: str = "cluster configuration") -> dict:
    """Check a configuration mapping's keys and values; returns the kind's settings (a new dict)."""
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise RenderError(f"{where}: expected a table of settings, found {type(data).__name__}")
    kind = str(kind).lower()
    section = data.get(kind)
    if isinstance(section, dict):
        data = section
    allowed = cluster_keys(kind)
    out = {}
    for key, value in data.items():
        if key not in allowed:
            raise RenderError(
                f"{where}: unknown {kind} setting {key!r} (allowed: {', '.join(sorted(allowed))})"
            )
        out[key] = _check_value(where, kind, key, value)
    for key in ("cores", "memory"):
        if key not in out and _jobqueue_default(kind, key) is None:
            raise RenderError(f'{where}: {kind} needs {key!r} (e.g. cores = 4, memory = "8GB")')
    return out


#: Settings that dask-jobqueue takes as a table (HTCondor submit-file attributes).
_TABLES = {("htcondor", "job_extra_directives"), ("htcondor", "job_extra")}


def _check_value(where: str, kind: str, key: str, value):
    def bad(expected: str):
        return RenderError(f"{where}: {key} = {value!r} is not {expected}")

    if (kind, key) in _TABLES:
        if not (
            isinstance(value, dict)
            and all(isinstance(v, (str, int, float, bool)) for v in value.values())
        ):
            raise bad('a table of submit-file attributes, e.g. { "+MyGroup" = "render" }')
        return value
    if key in ("cores", "processes", "jobs"):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise bad("a whole number ≥ 1")
    elif key in ("memory", "disk"):
        from dask.utils import parse_bytes

        try:
            if isinstance(value, bool) or parse_bytes(value) <= 0:
                raise ValueError
        except (ValueError, TypeError):
            raise bad('a size such as "8GB"') from None
    elif key in ("worker_timeout", "death_timeout"):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or value <= 0:
            raise bad("a number of seconds > 0")
    elif key in ("scheduler_options", "worker_extra_args_dict"):
        if not isinstance(value, dict):
            raise bad("a table")
    elif key.endswith(("_directives", "_args", "_prologue", "_epilogue")) or key in (
        "job_script_prologue",
    ):
        if not (isinstance(value, list) and all(isinstance(v, str) for v in value)):
            raise bad("a list of strings")
    elif not isinstance(value, (str, int, float, bool, list, dict)) and value is not None:
        raise bad("a string, number, list or table")
    return value


def _jobqueue_default(kind: str, key: str):
    import dask.config

    return dask.config.get(f"jobqueue.{kind}.{key}", None)


def jobqueue_cluster(kind: str, settings: dict):
    """The dask-jobqueue cluster object for `settings` (validated), without submitting any job.

    Its `job_script()` shows the batch script each job will run.
    """
    cls = _jobqueue_class(kind)
    settings = {k: v for k, v in settings.items() if k not in OWN_KEYS}
    try:
        return cls(**settings)
    except (ValueError, TypeError, KeyError) as e:
        raise RenderError(f"{kind} cluster: {e}") from None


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
    lower = {k.lower(): v for k, v in settings.items()}
    bits = lower.get("bits_per_color")
    if bits is not None and str(bits) != "8":
        raise RenderError(
            f"sliced renders are 8 bits per colour (the INI asks for {bits}); render with slices=1"
        )
    try:
        block = int(lower.get("render_block_size", BLOCK))
    except ValueError:
        raise RenderError("INI Render_Block_Size must be a whole number") from None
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
        jobs = [
            SliceJob(i, s, (width, height), quality, tuple(settings.items()), timeout, threads)
            for s in plan
            for i in range(len(scenes))
        ]  # slice-major: every individual's first slice first, so the studio sees all start
        images: list[np.ndarray | None] = [None] * len(scenes)
        infos: list[dict] = [{} for _ in scenes]
        left = [len(plan)] * len(scenes)
        with closing(backend.run([Path(s) for s in scenes], jobs, token, cancelled)) as stream:
            for result in stream:
                i, s = result.job.scene, result.job.slice
                rows = result.pixels
                if images[i] is None:
                    images[i] = np.zeros((height,) + rows.shape[1:], np.uint8)
                images[i][s.start : s.stop] = rows
                infos[i] = infos[i] or result.info
                left[i] -= 1
                if results is not None:
                    results.append(result)
                if left[i] == 0:
                    _save_png(images[i], paths[i], infos[i])
                if on_slice is not None:
                    on_slice(i, s.index, (s.start, s.stop), images[i])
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
        for a, camera, f in zip(assemblages, cameras, files):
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
