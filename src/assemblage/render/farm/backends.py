"""Back ends of the render farm: where slice jobs run, behind one small interface.

    Backend                `run(scenes, jobs, token, cancelled)` yields results as they complete
    ├── InProcessBackend   threads of this process, no Dask (tests, fallback)
    ├── DaskBackend        any `distributed.Client`:
    │                      .local(n)            a LocalCluster of n one-thread workers
    │                      .connect(address)    a running scheduler, e.g. tcp://host:8786
    │                      .jobqueue(kind, f)   dask-jobqueue HTCondor (the paper's Condor) / SLURM
    └── FakeBackend        synthetic rows, no POV-Ray: failures, lost slices, delays (tests)

`BackendSpec` names a back end as a value (scheduler, workers, cluster, cluster_config).

Each scene is shipped to Dask workers once (scattered by broadcast, written to each worker's disk
once) and each task returns only its rows. Leaving `run` early kills the render's POV-Ray
processes wherever they run (see `worker.ProcessRegistry`).
"""

from __future__ import annotations

import logging
import os
import time
from abc import ABC, abstractmethod
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor
from concurrent.futures import wait as wait_futures
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from assemblage.render.farm import cluster as clusters
from assemblage.render.farm.plan import LostSlice, SliceJob, SliceResult
from assemblage.render.farm.worker import (
    ProcessRegistry,
    RenderCancelled,
    dask_reap,
    dask_slice,
    render_slice,
)
from assemblage.render.povray import RenderError

log = logging.getLogger(__name__)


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
        """Run every job on its scene and yield the outcomes in the order they complete: a
        SliceResult, or a LostSlice for a job whose result was lost (the master runs it again).

        Raises the first job's error (a RenderError as POV-Ray put it), or RenderCancelled once
        `cancelled()` is true. Leaving the iterator early (an error, a close, an interrupt)
        cancels the remaining jobs and kills their POV-Ray processes before it returns; every
        run ends by forgetting `token` (its processes and files) wherever the jobs ran.
        """

    def close(self) -> None:  # noqa: B027 (optional: most back ends hold nothing)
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
        #: The POV-Ray processes of this back end's renders.
        self.registry = ProcessRegistry()

    def __repr__(self) -> str:
        return f"InProcessBackend(workers={self.workers})"

    def run(self, scenes, jobs, token, cancelled):
        pool = ThreadPoolExecutor(self.workers, thread_name_prefix="assemblage-slice")
        pending = set()
        try:
            pending = {
                pool.submit(render_slice, scenes[job.source], token, job, registry=self.registry)
                for job in jobs
            }
            while pending:
                if cancelled():
                    raise RenderCancelled("render cancelled")
                done, pending = wait_futures(pending, timeout=0.05, return_when=FIRST_COMPLETED)
                for future in done:
                    yield future.result()
        finally:
            for future in pending:
                future.cancel()
            self.registry.reap(token)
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
    def connect(cls, address: str, *, timeout: float = 30, security=None) -> DaskBackend:
        """A running Dask scheduler, e.g. `tcp://host:8786`, or `tls://host:8786` with
        `security` (a security file, see `cluster.read_security`, or Dask's `Security`); its
        workers need assemblage and povray."""
        (Client,) = _distributed("Client")
        security = _security(security)
        tls = address.lower().startswith("tls://")
        if tls and security is None:
            raise RenderError(
                f"scheduler {address}: a tls:// farm needs its certificates "
                "(--security FILE: a TOML file of ca, cert and key)"
            )
        if security is not None and not tls:
            raise RenderError(f"scheduler {address}: --security is for tls:// schedulers")
        try:
            client = Client(address, timeout=timeout, security=security)
        except (OSError, TimeoutError, ValueError) as e:
            reason = str(e).splitlines()[0] if str(e) else type(e).__name__
            raise RenderError(f"cannot reach the Dask scheduler at {address}: {reason}") from None
        return cls(client, owned=[client])

    @classmethod
    def jobqueue(cls, kind: str, config: str | os.PathLike | dict, *, security=None) -> DaskBackend:
        """A dask-jobqueue cluster (`kind` htcondor or slurm) from a configuration file or dict;
        submits `jobs` batch jobs (see `read_cluster_config`). `security` (or the file's own
        `security` key) makes the whole cluster speak TLS."""
        (Client,) = _distributed("Client")
        settings = clusters.cluster_settings(kind, config)
        if security is not None:
            settings["security"] = _security(security)
        cluster = clusters.jobqueue_cluster(kind, settings)
        try:
            where = "cluster configuration" if isinstance(config, dict) else str(config)
            clusters.check_submission(kind, cluster, where=where)  # refused before any job
            cluster.scale(jobs=int(settings.get("jobs", 1)))
            client = Client(cluster)
        except BaseException:
            cluster.close()
            raise
        return cls(
            client,
            owned=[client, cluster],
            expected_workers=clusters.worker_threads(kind, settings),
            worker_timeout=float(settings.get("worker_timeout", 600)),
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
        if self._worker_timeout is not None:
            self._wait_for_a_worker(cancelled)
        shipped: list = []
        futures: list = []
        try:
            uses = Counter(job.source for job in jobs)
            for i, scene in enumerate(scenes):
                # A scene several slices render goes to every worker once; a slice's own scene
                # goes to one worker (its task fetches it from there).
                data = Path(scene).read_bytes() if uses[i] else b""
                shipped.append(client.scatter(data, broadcast=uses[i] > 1, hash=False))
            for job in jobs:
                futures.append(
                    client.submit(
                        dask_slice,
                        shipped[job.source],
                        token,
                        job,
                        pure=False,
                        key=f"assemblage-slice-{token}-{job.scene}-{job.slice.index}",
                    )
                )
            job_of = {f.key: job for f, job in zip(futures, jobs, strict=True)}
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
                    job = job_of[future.key]
                    if future.status == "cancelled" and not cancelled():
                        # The scheduler drops the slices of a scene lost with every worker that
                        # held it (a batch job ended before the others joined): run them again.
                        yield LostSlice(job, "its scene was lost with the workers that held it")
                        continue
                    yield _result(future, job)
        finally:
            if futures or shipped:
                self._cancel(futures + shipped, token)

    def _wait_for_a_worker(self, cancelled: Callable[[], bool]) -> None:
        """Wait up to the worker timeout for a first worker (batch jobs may queue a while),
        honouring a cancel meanwhile."""
        deadline = time.monotonic() + self._worker_timeout
        while True:
            if cancelled():
                raise RenderCancelled("render cancelled (before any worker joined)")
            try:
                self.client.wait_for_workers(1, timeout=0.25)
                return
            except TimeoutError:
                if time.monotonic() >= deadline:
                    raise RenderError(
                        f"no Dask worker joined within {self._worker_timeout:g} s "
                        "(are the batch jobs queued? check condor_q / squeue)"
                    ) from None

    def _cancel(self, futures: list, token: str) -> None:
        client = self.client
        try:
            client.cancel([f for f in futures if not f.done()], force=True)
        except Exception as e:
            log.warning("cancelling slices failed: %s", e)
        try:  # kill this render's POV-Ray processes on every worker and drop its scene files
            client.run(dask_reap, token, on_error="return")
        except Exception as e:
            log.warning("stopping slices on the workers failed: %s", e)


def _result(future, job: SliceJob) -> SliceResult | LostSlice:
    status = future.status
    if status == "finished":
        return future.result()
    if status == "cancelled":
        raise RenderCancelled("render cancelled (its slices were cancelled on the scheduler)")
    if status == "lost":
        return LostSlice(job, "its scene was lost with every worker that held it")
    error = future.exception()
    if isinstance(error, RenderError):
        raise error
    if type(error).__name__ == "KilledWorker":
        raise RenderError(f"a slice failed because its workers kept dying ({error})") from None
    raise RenderError(f"a slice failed on its worker: {type(error).__name__}: {error}") from None


def _security(value):
    """Dask's `Security` from a security file's path, or `value` itself (None: no TLS)."""
    if value is None or not isinstance(value, (str, os.PathLike)):
        return value
    return clusters.read_security(value)


def _distributed(*names: str):
    try:
        import distributed
    except ImportError:
        raise RenderError(
            "the render farm needs Dask: pip install 'dask[distributed]' (or use scheduler='none')"
        ) from None
    return tuple(getattr(distributed, n) for n in names)


def synthetic_image(scene: int, size: tuple[int, int]) -> np.ndarray:
    """The image `FakeBackend` renders for scene number `scene`: (height, width, 3) uint8, every
    row different from its neighbours and no row all black (so a missing row shows)."""
    width, height = int(size[0]), int(size[1])
    r = np.arange(height, dtype=np.int64)[:, None]
    c = np.arange(width, dtype=np.int64)[None, :]
    channels = [(r * 7 + scene * 31 + 1) % 256, (c * 3 + scene * 17) % 256, (r + 2 * c) % 256]
    return np.stack([np.broadcast_to(x, (height, width)) for x in channels], axis=-1).astype(
        np.uint8
    )


def _slice_keys(spec) -> dict[tuple[int, int] | int, int]:
    """{(scene, slice index) or slice index: count} from a set, sequence or mapping."""
    if spec is None:
        return {}
    if isinstance(spec, dict):
        return dict(spec)
    return {key: 1 for key in spec}


class FakeBackend(Backend):
    """A back end without POV-Ray or Dask, for tests (cf. httpx's `MockTransport`).

    Jobs run one after another in the calling thread and return synthetic rows.

    Parameters
    ----------
    results : what scene `i` renders to: a callable `(scene, size) -> (height, width, channels)
        uint8` image, or a sequence of such images by scene (default `synthetic_image`).
    fail : slices that fail with a POV-Ray-like RenderError: slice indices or (scene, slice)
        pairs, or a mapping from those to the exception to raise.
    lose : slices whose result is lost (a LostSlice) instead: slice indices or (scene, slice)
        pairs (lost once), or a mapping from those to how many times.
    delay : seconds each slice takes (the cancel is checked while it waits).
    shuffle : a seed: results come back in a random order instead of the submitted one.
    workers : parallel slots the slice plan is made for.

    Records what happened: `started` and `finished` (SliceJobs), `abandoned` (jobs left unrun
    when a run was left early), `tokens` (one per run) and `reaped` (tokens cleaned up).
    """

    def __init__(
        self,
        results=None,
        *,
        fail=None,
        lose=None,
        delay: float = 0.0,
        shuffle: int | None = None,
        workers: int = 2,
    ):
        self.results = results
        self.fail = dict(fail) if isinstance(fail, dict) else {k: None for k in (fail or ())}
        self.lose = _slice_keys(lose)
        self.delay = float(delay)
        self.shuffle = shuffle
        self.workers = int(workers)
        self.started: list[SliceJob] = []
        self.finished: list[SliceJob] = []
        self.abandoned: list[SliceJob] = []
        self.tokens: list[str] = []
        self.reaped: list[str] = []
        self.closed = False

    def __repr__(self) -> str:
        return f"FakeBackend(workers={self.workers}, fail={set(self.fail)}, lose={self.lose})"

    def image(self, scene: int, size: tuple[int, int]) -> np.ndarray:
        """The whole image scene number `scene` renders to."""
        if self.results is None:
            return synthetic_image(scene, size)
        if callable(self.results):
            return np.asarray(self.results(scene, size))
        return np.asarray(self.results[scene])

    def _match(self, table: dict, job: SliceJob):
        for key in ((job.scene, job.slice.index), job.slice.index):
            if key in table:
                return key
        return None

    def run(self, scenes, jobs, token, cancelled):
        self.tokens.append(token)
        order = list(jobs)
        if self.shuffle is not None:
            order = [order[i] for i in np.random.default_rng(self.shuffle).permutation(len(order))]
        left = list(order)
        try:
            for job in order:
                if cancelled():
                    raise RenderCancelled("render cancelled")
                self.started.append(job)
                end = time.monotonic() + self.delay
                while time.monotonic() < end:
                    if cancelled():
                        raise RenderCancelled("render cancelled")
                    time.sleep(min(0.005, max(end - time.monotonic(), 0)))
                left.remove(job)
                failing = self._match(self.fail, job)
                if failing is not None:
                    error = self.fail[failing]
                    raise error or RenderError(
                        f"povray: Parse Error: fake failure in slice {job.slice.index} "
                        f"of scene {job.scene}"
                    )
                lost = self._match(self.lose, job)
                if lost is not None and self.lose[lost] > 0:
                    self.lose[lost] -= 1
                    yield LostSlice(job, "lost with its fake worker")
                    continue
                rows = self.image(job.scene, job.size)[job.slice.start : job.slice.stop]
                self.finished.append(job)
                yield SliceResult(
                    job,
                    np.ascontiguousarray(rows, dtype=np.uint8),
                    {"gamma": 0.45455, "Software": "FakeBackend"},
                    self.delay,
                    0.0,
                    "fake",
                )
        finally:
            self.abandoned.extend(left)
            self.reaped.append(token)

    def close(self) -> None:
        self.closed = True


@dataclass(frozen=True)
class BackendSpec:
    """Where a farm render runs, as a value (what `--scheduler`, `--workers`, `--cluster` and
    `--cluster-config` say); `open()` starts that back end.

    Attributes
    ----------
    scheduler : "none" (threads of this process), "local" (a LocalCluster; the default), or a
        Dask scheduler address such as "tcp://host:8786".
    workers : workers of a LocalCluster (default: one per core) or threads of "none".
    cluster : "htcondor" or "slurm": a dask-jobqueue cluster instead of a scheduler.
    cluster_config : that cluster's configuration file (.toml, .yaml) or a mapping.
    security : TLS certificates for a `tls://` scheduler or a jobqueue cluster: a security file
        (TOML of ca, cert, key; `cluster.read_security`) or Dask's `Security`.
    """

    scheduler: str | None = None
    workers: int | None = None
    cluster: str | None = None
    cluster_config: str | os.PathLike | dict | None = None
    security: str | os.PathLike | Any | None = None

    def __str__(self) -> str:
        if self.cluster is not None:
            config = self.cluster_config
            return f"{self.cluster} ({'settings' if isinstance(config, dict) else config})"
        if self.scheduler in (None, "local"):
            return "local" + (f", {self.workers} workers" if self.workers else "")
        return str(self.scheduler)

    def open(self) -> Backend:
        """Start the back end (the caller closes it: `with spec.open() as backend:`)."""
        scheduler, cluster, config = self.scheduler, self.cluster, self.cluster_config
        if cluster is not None:
            if scheduler not in (None, "local"):
                raise RenderError(
                    f"give either a scheduler ({scheduler}) or a cluster ({cluster}), not both"
                )
            if config is None:
                raise RenderError(
                    f"cluster {cluster!r} needs a configuration file (--cluster-config FILE)"
                )
            return DaskBackend.jobqueue(cluster, config, security=self.security)
        if config is not None:
            raise RenderError(
                "a cluster configuration needs a cluster kind (--cluster htcondor or slurm)"
            )
        name = "local" if scheduler is None else str(scheduler).strip()
        if name.lower() == "none":
            return InProcessBackend(self.workers or 1)
        if name.lower() == "local":
            return DaskBackend.local(self.workers)
        if "://" in name:
            return DaskBackend.connect(name, security=self.security)
        raise RenderError(
            f"scheduler {name!r}: expected none, local or an address like tcp://host:8786"
        )


def open_backend(
    scheduler: str | Backend | None = None,
    *,
    workers: int | None = None,
    cluster: str | None = None,
    cluster_config: str | os.PathLike | dict | None = None,
) -> Backend:
    """The back end named by `scheduler`: "none" (in-process), "local" (LocalCluster, the
    default), a scheduler address ("tcp://host:8786"), or a Backend (returned as it is); or a
    dask-jobqueue cluster when `cluster` ("htcondor" or "slurm") and `cluster_config` are given
    (see `BackendSpec`)."""
    if isinstance(scheduler, Backend):
        return scheduler
    return BackendSpec(scheduler, workers, cluster, cluster_config).open()
