"""Render farm: POV-Ray renders cut into row slices, run on Dask or in-process, merged bit-exact.

    plan_slices(height, workers)        rows → slices starting on 32-row blocks (bit-exact merge)
    render_population(assemblages, …)   every individual's slices submitted at once
    render_sliced(assemblage, path, …)  one image (what `render_povray(slices=…)` calls)
    render_scenes(scene_files, …)       the same for scenes already written

Each takes a `RenderRequest` (render/request.py: size, quality, INI settings, camera, lighting,
model, slices, ...) and a `backend`: a `Backend`, or a `BackendSpec` (scheduler, workers,
cluster, cluster_config) that the render opens and closes.

Modules, one concept each:

    plan       the slice plan, slice jobs and results, the merge (pure, no I/O)
    worker     one slice rendered by POV-Ray; the registry of a render's POV-Ray processes
    backends   Backend: InProcessBackend, DaskBackend (LocalCluster, address, dask-jobqueue),
               FakeBackend (synthetic rows for tests); BackendSpec names one as a value
    cluster    cluster configuration files and dask-jobqueue clusters
    master     submit, merge as slices arrive, rerun lost slices, cancel

A worker that dies loses nothing (Dask reruns its slices, the master reruns slices whose scene
was lost with every worker, and the merge is still bit-exact); a failing slice raises its POV-Ray
error once and cancels the rest; cancelling (a `cancel` event or callable, KeyboardInterrupt)
kills every POV-Ray process of the render on every worker and removes its files.

Exceptions (defined in errors.py): `RenderError` ← `RenderCancelled`.
"""

from assemblage.render.farm import backends, cluster, master, plan, worker
from assemblage.render.farm.backends import (
    Backend,
    BackendSpec,
    DaskBackend,
    FakeBackend,
    InProcessBackend,
    open_backend,
    synthetic_image,
)
from assemblage.render.farm.cluster import (
    JOBQUEUE,
    OWN_KEYS,
    cluster_keys,
    jobqueue_cluster,
    read_cluster_config,
    validate_cluster_config,
)
from assemblage.render.farm.master import render_population, render_scenes, render_sliced
from assemblage.render.farm.plan import (
    BLOCK,
    PER_WORKER,
    LostSlice,
    Merge,
    Slice,
    SliceJob,
    SliceResult,
    merge_slices,
    plan_slices,
    slice_count,
)
from assemblage.render.farm.worker import (
    ProcessRegistry,
    RenderCancelled,
    forget_scenes,
    render_slice,
)

__all__ = [
    "BLOCK",
    "JOBQUEUE",
    "OWN_KEYS",
    "PER_WORKER",
    "Backend",
    "BackendSpec",
    "DaskBackend",
    "FakeBackend",
    "InProcessBackend",
    "LostSlice",
    "Merge",
    "ProcessRegistry",
    "RenderCancelled",
    "Slice",
    "SliceJob",
    "SliceResult",
    "backends",
    "cluster",
    "cluster_keys",
    "forget_scenes",
    "jobqueue_cluster",
    "master",
    "merge_slices",
    "open_backend",
    "plan",
    "plan_slices",
    "read_cluster_config",
    "render_population",
    "render_scenes",
    "render_slice",
    "render_sliced",
    "slice_count",
    "synthetic_image",
    "validate_cluster_config",
    "worker",
]
