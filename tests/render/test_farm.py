"""The render farm with the real `povray` binary and real Dask processes on 127.0.0.1.

A module-scoped fixture starts a `dask scheduler` and two `dask worker` processes (each a nanny
with one one-thread worker process); every process a test starts is ended by pid in a finalizer.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from multiprocessing import resource_tracker
from pathlib import Path

import numpy as np
import psutil
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.library import ObjectLibrary
from assemblage.render import farm
from assemblage.render.farm import (
    BLOCK,
    DaskBackend,
    InProcessBackend,
    RenderCancelled,
    Slice,
    SliceJob,
    open_backend,
    plan_slices,
    read_cluster_config,
    render_scenes,
)
from assemblage.render.final import render_povray
from assemblage.render.povray import RenderError, run_povray, write_scene
from assemblage.render.request import RenderRequest
from tests.render.threads import render_in_thread

SIZE = (160, 130)  # 130 rows: four full 32-row blocks and a short one
VENV_BIN = Path(sys.executable).parent
#: SDL that only slows parsing down (pixels unchanged): ~1.5 s per POV-Ray run here.
SLOW = "#declare Farm_I = 0;\n#while (Farm_I < 1200000)\n#declare Farm_I = Farm_I + 1;\n#end\n"


def pixels(path) -> np.ndarray:
    with Image.open(path) as image:
        return np.asarray(image).copy()


# -- scenes and single-process references -----------------------------------------------------
@pytest.fixture(scope="module")
def assemblage_small():
    g = Genome.from_texts(
        {
            "type": "x",
            "rotation": "*(x, y)",
            "size": "+(0.2, image)",
            "x": "+(x, *(0.02, sin(*(40, y))))",
            "y": "y",
        }
    )
    canvas = ImageCanvas.open(bundled_image())
    return assemble(g, canvas, ObjectLibrary.from_names(["cube", "sphere", "pyramid", "torus"]), 40)


@pytest.fixture(scope="module")
def scenes(assemblage_small, tmp_path_factory):
    """Scene files: `good`, `slow` (same pixels, slow to parse), `bad` (a parse error), `other`."""
    d = tmp_path_factory.mktemp("scenes")
    good = write_scene(assemblage_small, d / "good.pov", size=SIZE)
    slow = write_scene(assemblage_small, d / "slow.pov", size=SIZE, extra=[SLOW])
    bad = write_scene(assemblage_small, d / "bad.pov", size=SIZE, extra=["sphere { <0, 0, 0> }"])
    other = write_scene(assemblage_small, d / "other.pov", size=SIZE, background=(0.2, 0.3, 0.4))
    return {"good": good, "slow": slow, "bad": bad, "other": other, "dir": d}


@pytest.fixture(scope="module")
def reference(scenes):
    """Single-process renders (POV-Ray's default threads, no slices) of each scene and preset."""
    cache: dict = {}

    def get(name="good", quality="final", ini=None):
        key = (name, quality, tuple(sorted((ini or {}).items())))
        if key not in cache:
            out = scenes["dir"] / f"ref-{name}-{quality}-{len(cache)}.png"
            cache[key] = pixels(run_povray(scenes[name], out, size=SIZE, quality=quality, ini=ini))
        return cache[key]

    return get


# -- the slice plan ---------------------------------------------------------------------------
@settings(max_examples=200, deadline=None)
@given(
    height=st.integers(1, 5000),
    workers=st.integers(1, 128),
    slices=st.one_of(st.none(), st.integers(1, 300)),
)
def test_slice_plan_covers_every_row_once_from_block_starts(height, workers, slices):
    plan = plan_slices(height, workers, slices=slices)
    assert [s.index for s in plan] == list(range(len(plan)))
    assert plan[0].start == 0 and plan[-1].stop == height
    for a, b in zip(plan, plan[1:], strict=False):
        assert a.stop == b.start  # contiguous: every row exactly once
    assert all(s.start % BLOCK == 0 and len(s) > 0 for s in plan)
    blocks = -(-height // BLOCK)
    sizes = [-(-len(s) // BLOCK) for s in plan]
    assert max(sizes) - min(sizes) <= 1 + (plan[-1].stop % BLOCK != 0)
    if slices is not None:
        assert len(plan) == min(slices, blocks)


def test_slice_count_adapts_to_the_workers():
    assert len(plan_slices(720, 1)) == 1
    assert len(plan_slices(720, 2)) == 2 * farm.PER_WORKER
    assert len(plan_slices(720, 8)) == 16
    assert len(plan_slices(720, 64)) == 23  # capped: 720 rows hold 23 blocks
    assert len(plan_slices(720, 64, slices=5)) == 5
    assert plan_slices(130, 1, slices=4) == [
        Slice(0, 0, 32),
        Slice(1, 32, 64),
        Slice(2, 64, 96),
        Slice(3, 96, 130),
    ]
    assert [s.rows for s in plan_slices(64, 1, slices=2)] == [(1, 32), (33, 64)]
    with pytest.raises(RenderError, match="slices must be at least 1"):
        plan_slices(720, 2, slices=0)


# -- POV-Ray's slice facts, in-process back end ----------------------------------------------
@pytest.mark.parametrize(
    "quality, ini",
    [
        ("draft", None),
        ("final", None),
        ("final", {"Sampling_Method": "1"}),
    ],
    ids=["draft", "final-AM2", "final-AM1"],
)
def test_in_process_slices_merge_bit_identical(scenes, reference, tmp_path, quality, ini):
    out = render_scenes(
        [scenes["good"]],
        [tmp_path / "m.png"],
        RenderRequest(size=SIZE, quality=quality, ini=ini, slices=4),
        backend=InProcessBackend(workers=2),
    )[0]
    np.testing.assert_array_equal(pixels(out), reference("good", quality, ini))


def test_slices_off_the_blocks_differ_with_am1(scenes, reference, tmp_path):
    """Why the plan starts slices on 32-row blocks: adaptive +AM1 differs at other edges."""
    ini = {"Sampling_Method": "1"}
    merged = np.zeros_like(reference("good", "final", ini))
    edges = [0, 20, 50, 77, 111, 130]
    for i, (a, b) in enumerate(zip(edges, edges[1:], strict=False)):
        job = SliceJob(0, Slice(i, a, b), SIZE, "final", tuple(ini.items()))
        merged[a:b] = farm.render_slice(scenes["good"], "facts", job).pixels
    assert not np.array_equal(merged, reference("good", "final", ini))


def test_partial_render_writes_full_height_with_black_rows(scenes, tmp_path):
    img = pixels(
        run_povray(scenes["other"], tmp_path / "p.png", size=SIZE, quality="draft", rows=(33, 64))
    )
    assert img.shape[:2] == (SIZE[1], SIZE[0])
    assert not img[:32].any() and not img[64:].any() and img[32:64].any()


def test_progress_callback_sees_each_slice_once_as_it_merges(scenes, reference, tmp_path):
    seen = []

    def on_slice(individual, index, rows, image):
        seen.append((individual, index, rows))
        assert image.shape == (SIZE[1], SIZE[0], 3)
        assert image[rows[0] : rows[1]].any()

    render_scenes(
        [scenes["good"]],
        [tmp_path / "m.png"],
        RenderRequest(size=SIZE, quality="draft", slices=3),
        backend="none",
        on_slice=on_slice,
    )
    assert sorted(seen) == [(0, 0, (0, 32)), (0, 1, (32, 96)), (0, 2, (96, 130))]


def test_render_povray_with_slices_in_process(assemblage_small, tmp_path):
    whole = render_povray(assemblage_small, tmp_path / "a.png", size=SIZE, quality="draft")
    rows = []
    sliced = render_povray(
        assemblage_small,
        tmp_path / "b.png",
        size=SIZE,
        quality="draft",
        slices=3,
        scheduler="none",
        on_slice=lambda i, r, image: rows.append(r),
        scene=tmp_path / "kept.pov",
    )
    np.testing.assert_array_equal(pixels(sliced), pixels(whole))
    assert len(rows) == 3 and (tmp_path / "kept.pov").exists()
    with Image.open(sliced) as image:  # POV-Ray's gamma and sRGB chunks are kept
        assert image.info.get("gamma") == pytest.approx(0.45455) and "srgb" in image.info


def test_in_process_scene_error_is_one_clear_line(scenes, tmp_path):
    with pytest.raises(RenderError) as caught:
        render_scenes(
            [scenes["bad"]],
            [tmp_path / "m.png"],
            RenderRequest(size=SIZE, quality="draft", slices=4),
            backend=InProcessBackend(workers=2),
        )
    message = str(caught.value)
    assert "\n" not in message and message.startswith("povray: ") and "Parse Error" in message
    assert not (tmp_path / "m.png").exists()


def test_in_process_cancel_leaves_no_process_or_file(scenes, tmp_path, monkeypatch):
    temp = tmp_path / "tmp"
    temp.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(temp))
    cancel = threading.Event()
    me = psutil.Process()

    def povrays():
        return [c for c in me.children(recursive=True) if _name(c) == "povray"]

    def cancel_when_running():
        deadline = time.monotonic() + 30
        while not povrays() and time.monotonic() < deadline:
            time.sleep(0.02)
        cancel.set()

    watcher = threading.Thread(target=cancel_when_running)
    watcher.start()
    began = time.monotonic()
    try:
        with pytest.raises(RenderCancelled):
            render_scenes(
                [scenes["slow"]],
                [tmp_path / "m.png"],
                RenderRequest(size=SIZE, quality="draft", slices=4),
                backend=InProcessBackend(workers=2),
                cancel=cancel,
            )
    finally:
        cancel.set()
        watcher.join(30)
    assert time.monotonic() - began < 20
    assert povrays() == []
    assert list(temp.iterdir()) == []  # scene, slice and POV-Ray folders all removed


# -- a real Dask scheduler and two workers ----------------------------------------------------
def _name(proc) -> str:
    try:
        return proc.name()
    except psutil.Error:
        return ""


def _end(procs) -> None:
    """End processes by pid: SIGTERM, then SIGKILL whatever is left (and their children)."""
    family = []
    for p in procs:
        try:
            family += [p] + p.children(recursive=True)
        except psutil.Error:
            pass
    for p in family:
        try:
            p.send_signal(signal.SIGTERM)
        except psutil.Error:
            pass
    _, alive = psutil.wait_procs(family, timeout=10)
    for p in alive:
        try:
            p.kill()
        except psutil.Error:
            pass
    psutil.wait_procs(alive, timeout=5)


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory, request):
    """A `dask scheduler` and two nanny-managed workers: (client, local directories, nannies)."""
    from distributed import Client

    root = tmp_path_factory.mktemp("dask")
    started: list[psutil.Process] = []
    logs = []

    def start(*args, name):
        log = open(root / f"{name}.log", "wb")
        logs.append(log)
        proc = subprocess.Popen(
            [str(VENV_BIN / "dask"), *args],
            stdout=log,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            cwd=root,
        )
        started.append(psutil.Process(proc.pid))
        return proc

    client = None

    def finish():
        if client is not None:
            client.close()
        _end(started)
        for log in logs:
            log.close()

    request.addfinalizer(finish)
    info = root / "scheduler.json"
    loopback = [
        "--host",
        "127.0.0.1",
        "--no-dashboard",
        "--dashboard-address",
        "127.0.0.1:0",
    ]  # nothing on 0.0.0.0
    start("scheduler", *loopback, "--port", "0", "--scheduler-file", str(info), name="scheduler")
    deadline = time.monotonic() + 60
    while not (info.exists() and info.stat().st_size) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert info.exists(), (root / "scheduler.log").read_text()
    dirs, nannies = [], []
    for i in range(2):
        d = root / f"worker-{i}"
        dirs.append(d)
        start(
            "worker",
            "--scheduler-file",
            str(info),
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--nanny",
            *loopback,
            "--local-directory",
            str(d),
            "--death-timeout",
            "60",
            name=f"worker-{i}",
        )
        nannies.append(started[-1])
    client = Client(scheduler_file=str(info), timeout=30)
    client.wait_for_workers(2, timeout=90)
    assert json.loads(info.read_text())["address"].startswith("tcp://127.0.0.1:")
    return Cluster(client, dirs, nannies)


class Cluster:
    def __init__(self, client, dirs, nannies):
        self.client, self.dirs, self.nannies = client, dirs, nannies

    def povrays(self) -> list[psutil.Process]:
        """The POV-Ray processes running under the workers (children of the worker processes)."""
        out = []
        for nanny in self.nannies:
            try:
                out += [c for c in nanny.children(recursive=True) if _name(c) == "povray"]
            except psutil.Error:
                pass
        return [p for p in out if _alive(p)]


def _alive(proc) -> bool:
    try:
        return proc.is_running() and proc.status() != psutil.STATUS_ZOMBIE
    except psutil.Error:
        return False


def wait_until(condition, timeout: float, step: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step)
    return bool(condition())


def leftovers(dirs) -> list[Path]:
    """Files the farm left in the workers' local directories (scene caches, slice folders)."""
    found = []
    for d in dirs:
        found += [
            p
            for p in d.rglob("*")
            if p.name.startswith(("assemblage-", ".assemblage")) or p.suffix == ".pov"
        ]
    return [p for p in found if p.name != farm.worker.SCENE_DIR]


def test_dask_workers_merge_bit_identical_and_get_each_scene_once(
    dask_cluster, scenes, reference, tmp_path
):
    client, dirs = dask_cluster.client, dask_cluster.dirs
    backend = DaskBackend(client)
    assert backend.workers == 2
    writes_before = sum(client.run(farm.worker.dask_scene_writes).values())
    results: list = []
    out = render_scenes(
        [scenes["good"]],
        [tmp_path / "m.png"],
        RenderRequest(size=SIZE, quality="final", slices=5),
        backend=backend,
        results=results,
    )[0]
    np.testing.assert_array_equal(pixels(out), reference("good", "final"))
    assert sorted(r.job.slice.index for r in results) == [0, 1, 2, 3, 4]
    assert all(
        r.pixels.shape == (len(r.job.slice), SIZE[0], 3) for r in results
    )  # only the rows travel
    used = {r.worker for r in results}
    writes = sum(client.run(farm.worker.dask_scene_writes).values()) - writes_before
    assert writes == len(used)  # shipped and written once per worker, not once per slice
    assert leftovers(dirs) == []


def test_population_render_submits_every_individual_at_once(
    dask_cluster, scenes, reference, tmp_path
):
    client = dask_cluster.client
    seen = []
    paths = render_scenes(
        [scenes["good"], scenes["other"]],
        [tmp_path / "a.png", tmp_path / "b.png"],
        RenderRequest(size=SIZE, quality="draft", slices=3),
        backend=DaskBackend(client),
        on_slice=lambda i, k, rows, image: seen.append((i, k)),
    )
    np.testing.assert_array_equal(pixels(paths[0]), reference("good", "draft"))
    np.testing.assert_array_equal(pixels(paths[1]), reference("other", "draft"))
    assert sorted(seen) == [(i, k) for i in range(2) for k in range(3)]


def test_killed_worker_loses_nothing(dask_cluster, scenes, reference, tmp_path):
    client = dask_cluster.client
    thread, box = render_in_thread(
        render_scenes,
        scenes=[scenes["slow"]],
        paths=[tmp_path / "m.png"],
        request=RenderRequest(size=SIZE, quality="final", slices=4),
        backend=DaskBackend(client),
    )
    try:
        assert wait_until(lambda: any(dask_cluster.povrays()), 60), "no slice started"
        victim_povray = dask_cluster.povrays()[0]
        victim_pid = (
            victim_povray.ppid()
        )  # the worker process running that slice (its nanny's child)
        assert psutil.Process(victim_pid).ppid() in {n.pid for n in dask_cluster.nannies}
        os.kill(victim_pid, signal.SIGKILL)  # the worker process itself; its nanny restarts it
        thread.join(120)
        assert not thread.is_alive(), "the render did not finish after a worker was killed"
        assert "error" not in box, box.get("error")
        np.testing.assert_array_equal(pixels(box["value"][0]), reference("good", "final"))
        assert wait_until(lambda: not _alive(victim_povray), 5)  # died with its worker
    finally:
        thread.join(60)
    client.wait_for_workers(2, timeout=90)  # the nanny brought the worker back


def test_scene_error_is_one_line_and_workers_stay_healthy(
    dask_cluster, scenes, reference, tmp_path
):
    client, dirs = dask_cluster.client, dask_cluster.dirs
    thread, box = render_in_thread(
        render_scenes,
        scenes=[scenes["bad"]],
        paths=[tmp_path / "m.png"],
        request=RenderRequest(size=SIZE, quality="draft", slices=4, timeout=60),
        backend=DaskBackend(client),
    )
    thread.join(90)
    assert not thread.is_alive(), "a failing scene hung the render"
    error = box.get("error")
    assert isinstance(error, RenderError) and not isinstance(error, RenderCancelled), error
    assert (
        "\n" not in str(error) and str(error).startswith("povray: ") and "Parse Error" in str(error)
    )
    assert wait_until(lambda: dask_cluster.povrays() == [], 5)
    assert not (tmp_path / "m.png").exists()
    out = render_scenes(
        [scenes["good"]],
        [tmp_path / "ok.png"],
        RenderRequest(size=SIZE, quality="draft", slices=4),
        backend=DaskBackend(client),
    )[0]
    np.testing.assert_array_equal(pixels(out), reference("good", "draft"))
    assert leftovers(dirs) == []


def test_cancel_kills_every_povray_on_the_workers(dask_cluster, scenes, tmp_path):
    client, dirs = dask_cluster.client, dask_cluster.dirs
    client.wait_for_workers(2, timeout=90)
    cancel = threading.Event()
    thread, box = render_in_thread(
        render_scenes,
        scenes=[scenes["slow"]],
        paths=[tmp_path / "m.png"],
        request=RenderRequest(size=SIZE, quality="final", slices=4),
        backend=DaskBackend(client),
        cancel=cancel,
    )
    try:
        assert wait_until(lambda: len(dask_cluster.povrays()) == 2, 60), (
            "slices did not start on both workers"
        )
        running = dask_cluster.povrays()
        cancel.set()
        thread.join(30)
        assert not thread.is_alive(), "cancel did not stop the render"
        assert isinstance(box.get("error"), RenderCancelled), box
        assert wait_until(lambda: not any(_alive(p) for p in running), 3)
        assert wait_until(lambda: dask_cluster.povrays() == [], 5)
        assert wait_until(lambda: leftovers(dirs) == [], 5), leftovers(dirs)
    finally:
        cancel.set()
        thread.join(60)


# -- LocalCluster back end (the default once slices are asked for) ----------------------------
def test_local_cluster_backend(assemblage_small, tmp_path):
    # multiprocessing's resource tracker, which the cluster's start launches once per process,
    # is this process's own helper and outlives the cluster: started first, it is not ended here
    # (ending it made a later test's multiprocessing warn that it had died and relaunch it).
    resource_tracker.ensure_running()
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    try:
        whole = render_povray(assemblage_small, tmp_path / "a.png", size=SIZE, quality="final")
        sliced = render_povray(
            assemblage_small,
            tmp_path / "b.png",
            size=SIZE,
            quality="final",
            slices=4,
            scheduler="local",
            workers=2,
        )
        np.testing.assert_array_equal(pixels(sliced), pixels(whole))
    finally:
        _end([p for p in me.children(recursive=True) if p.pid not in before])
    assert {p.pid for p in me.children(recursive=True)} <= before  # the cluster's processes ended


def test_open_backend_names():
    assert isinstance(open_backend("none"), InProcessBackend)
    with pytest.raises(RenderError, match="expected none, local or an address"):
        open_backend("somewhere")
    with pytest.raises(RenderError, match="needs a configuration file"):
        open_backend(cluster="htcondor")
    with pytest.raises(RenderError, match="cannot reach the Dask scheduler"):
        DaskBackend.connect("tcp://127.0.0.1:9", timeout=1)


# -- dask-jobqueue clusters from a configuration file (no batch system needed) ---------------
def test_htcondor_config_builds_the_job_script(tmp_path):
    pytest.importorskip("dask_jobqueue")
    path = tmp_path / "condor.toml"
    path.write_text(
        'jobs = 4\ncores = 2\nmemory = "4GB"\ndisk = "2GB"\n'
        'job_extra_directives = ["+AssemblageJob = True"]\n'
    )
    with pytest.raises(
        RenderError, match="job_extra_directives .* is not a table of submit-file attributes"
    ):
        read_cluster_config("htcondor", path)  # HTCondor takes a table; SLURM takes a list
    path.write_text(
        'jobs = 4\ncores = 2\nmemory = "4GB"\ndisk = "2GB"\n'
        'job_extra_directives = { "+AssemblageJob" = "True" }\n'
        '[scheduler_options]\nhost = "127.0.0.1"\ndashboard_address = "127.0.0.1:0"\n'
    )
    settings = read_cluster_config("htcondor", path)
    assert settings["jobs"] == 4
    cluster = farm.jobqueue_cluster("htcondor", settings)
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "MY.DaskWorkerCores = 2" in script and "+AssemblageJob = True" in script, script
    assert "distributed.cli.dask_worker tcp://127.0.0.1:" in script and "--nanny" in script


def test_slurm_config_from_yaml_section(tmp_path):
    pytest.importorskip("dask_jobqueue")
    path = tmp_path / "slurm.yaml"
    path.write_text(
        "slurm:\n  cores: 8\n  memory: 16GB\n  queue: render\n  walltime: '01:00:00'\n"
        "  scheduler_options: {host: 127.0.0.1, dashboard_address: '127.0.0.1:0'}\n  "
        "job_extra_directives: ['--exclusive']\n"
    )
    cluster = farm.jobqueue_cluster("slurm", read_cluster_config("slurm", path))
    try:
        script = cluster.job_script()
    finally:
        cluster.close()
    assert "#SBATCH --exclusive" in script
    assert (
        "#SBATCH -p render" in script
        and "#SBATCH --cpus-per-task=8" in script
        and "#SBATCH -t 01:00:00" in script
    )


@pytest.mark.parametrize(
    "text, message",
    [
        ('cores = 2\nmemory = "4GB"\nqueue_name = "x"\n', "unknown htcondor setting 'queue_name'"),
        ('cores = 0\nmemory = "4GB"\n', "cores = 0 is not a whole number"),
        ('cores = 2\nmemory = "lots"\n', "memory = 'lots' is not a size"),
        ('memory = "4GB"\n', "htcondor needs 'cores'"),
        ('cores = 2\nmemory = "4GB"\njobs = "many"\n', "jobs = 'many' is not a whole number"),
        ("cores = [2\n", "not valid TOML"),
    ],
)
def test_cluster_config_errors_name_the_key(tmp_path, text, message):
    pytest.importorskip("dask_jobqueue")
    path = tmp_path / "c.toml"
    path.write_text(text)
    with pytest.raises(RenderError, match=message.replace("(", r"\(").replace("[", r"\[")):
        read_cluster_config("htcondor", path)


def test_cluster_config_file_kinds(tmp_path):
    with pytest.raises(RenderError, match="no such cluster configuration"):
        read_cluster_config("htcondor", tmp_path / "missing.toml")
    (tmp_path / "c.ini").write_text("cores=2")
    with pytest.raises(RenderError, match=r"\.toml, \.yaml or \.yml"):
        read_cluster_config("htcondor", tmp_path / "c.ini")
    with pytest.raises(RenderError, match="expected htcondor or slurm"):
        farm.validate_cluster_config("pbs", {})


def test_missing_dask_jobqueue_fails_at_first_use_with_a_hint(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "dask_jobqueue", None)  # import fails as if not installed
    path = tmp_path / "c.toml"
    path.write_text('cores = 2\nmemory = "4GB"\n')
    with pytest.raises(
        RenderError, match=r"needs dask-jobqueue: pip install 'assemblage\[cluster\]'"
    ):
        read_cluster_config("htcondor", path)


# -- the command line -------------------------------------------------------------------------
def test_cli_render_with_slices_in_process(tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    genome = tmp_path / "g.json"
    Genome.from_texts({"type": "x", "rotation": "y", "size": "0.6", "x": "x", "y": "y"}).save(
        genome
    )
    runner = CliRunner()
    common = [
        "render",
        str(genome),
        "--n",
        "24",
        "--width",
        "96",
        "--height",
        "80",
        "--quality",
        "draft",
    ]
    whole = runner.invoke(app, [*common, "--renderer", "povray", "--out", str(tmp_path / "a.png")])
    assert whole.exit_code == 0, whole.output
    sliced = runner.invoke(
        app,
        [
            *common,
            "--renderer",
            "povray",
            "--slices",
            "3",
            "--scheduler",
            "none",
            "--out",
            str(tmp_path / "b.png"),
        ],
    )
    assert sliced.exit_code == 0, sliced.output
    np.testing.assert_array_equal(pixels(tmp_path / "b.png"), pixels(tmp_path / "a.png"))
    bad = runner.invoke(
        app, [*common, "--slices", "3", "--scheduler", "nowhere", "--out", str(tmp_path / "c.png")]
    )
    assert bad.exit_code == 1 and "expected none, local or an address" in bad.output
    preview = runner.invoke(
        app, [*common, "--renderer", "preview", "--slices", "2", "--out", str(tmp_path / "d.png")]
    )
    assert preview.exit_code == 1 and "farm settings" in preview.output
