"""The render farm on a real SLURM cluster: munged, slurmctld, slurmd, sbatch and scancel.

A session-scoped fixture brings up a single-node cluster in a temporary folder (see
`tests/render/slurm_cluster.py`); every render goes through `--cluster slurm` (dask-jobqueue's
SLURMCluster): batch jobs are submitted, started by the scheduler, cancelled with `scancel`, and
each image is compared with its single POV-Ray run. Skipped, with the reason, where the cluster
cannot run (not root, SLURM not installed).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import pytest
from PIL import Image

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.evolution import Population
from assemblage.library import ObjectLibrary
from assemblage.render.farm import (
    BackendSpec,
    DaskBackend,
    RenderCancelled,
    render_population,
    render_scenes,
    validate_cluster_config,
)
from assemblage.render.farm.worker import SCENE_DIR
from assemblage.render.povray import RenderError, run_povray, write_scene
from assemblage.render.request import RenderRequest
from tests.render.slurm_cluster import PARTITION, LocalSlurm, unavailable
from tests.render.threads import render_in_thread

SIZE = (96, 80)  # three 32-row blocks (the last one short)
N = 20
#: SDL that only slows parsing down (pixels unchanged): ~1.5 s per POV-Ray run here.
SLOW = "#declare Farm_I = 0;\n#while (Farm_I < 1200000)\n#declare Farm_I = Farm_I + 1;\n#end\n"


@pytest.fixture(scope="session")
def slurm(tmp_path_factory):
    """A running single-node SLURM cluster; SLURM's client commands point at it meanwhile."""
    reason = unavailable()
    if reason is not None:
        pytest.skip(reason)
    pytest.importorskip("dask_jobqueue")
    cluster = LocalSlurm(tmp_path_factory.mktemp("slurm"), cpus=4).start()
    saved = {k: os.environ.get(k) for k in cluster.environ()}
    os.environ.update(cluster.environ())
    try:
        yield cluster
    finally:
        cluster.stop()
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def write_config(slurm: LocalSlurm, path, *, jobs: int = 2, **changes) -> str:
    """A cluster file for `slurm`: `jobs` one-core jobs of one one-thread worker each."""
    import yaml

    settings = {
        "jobs": jobs,
        "cores": 1,
        "processes": 1,
        "memory": "1GB",
        "queue": PARTITION,
        "walltime": "00:10:00",
        "log_directory": str(slurm.root / "jobs"),
        "local_directory": str(slurm.root / "workers"),
        "worker_timeout": 120,
        "scheduler_options": {"host": "127.0.0.1", "dashboard_address": "127.0.0.1:0"},
    }
    settings.update(changes)
    settings = {k: v for k, v in settings.items() if v is not None}
    path.write_text(yaml.safe_dump({"slurm": settings}))
    return str(path)


def pixels(path) -> np.ndarray:
    with Image.open(path) as image:
        return np.asarray(image).copy()


def wait_until(condition, timeout: float, step: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if condition():
            return True
        time.sleep(step)
    return bool(condition())


def povrays(slurm: LocalSlurm) -> list[psutil.Process]:
    """POV-Ray processes running in the cluster's jobs."""
    out = []
    for proc in slurm.processes():
        try:
            if proc.name() == "povray" and proc.status() != psutil.STATUS_ZOMBIE:
                out.append(proc)
        except psutil.Error:
            pass
    return out


def scene_of(povray: psutil.Process, slurm: LocalSlurm) -> int:
    """Which scene a running POV-Ray renders: its `scene.pov` is a hard link of the worker's
    cached `{token}-{scene}.pov`."""
    inode = os.stat(os.path.join(povray.cwd(), "scene.pov")).st_ino
    cache = (slurm.root / "workers").rglob(f"{SCENE_DIR}/*.pov")
    (cached,) = [p for p in cache if p.stat().st_ino == inode]
    return int(cached.stem.rsplit("-", 1)[1])


@pytest.fixture(scope="module")
def population():
    canvas = ImageCanvas.open(bundled_image())
    library = ObjectLibrary.default()
    return [assemble(g, canvas, library, N) for g in Population.random(9, seed=5)]


@pytest.fixture(scope="module")
def slow_scenes(population, tmp_path_factory):
    """Two scene files that take ~1.5 s per POV-Ray run (slow SDL, same pixels) and their
    single-run references (final quality)."""
    d = tmp_path_factory.mktemp("slow")
    scenes, references = [], []
    for i, a in enumerate(population[:2]):
        scene = write_scene(a, d / f"slow-{i}.pov", size=SIZE, extra=[SLOW])
        scenes.append(scene)
        ref = run_povray(scene, d / f"ref-{i}.png", size=SIZE, quality="final")
        references.append(pixels(ref))
    return scenes, references


def test_population_of_nine_final_renders_bit_identical(slurm, population, tmp_path):
    references = [
        pixels(
            run_povray(
                write_scene(a, tmp_path / f"s{i}.pov", size=SIZE),
                tmp_path / f"r{i}.png",
                size=SIZE,
                quality="final",
            )
        )
        for i, a in enumerate(population)
    ]
    spec = BackendSpec(cluster="slurm", cluster_config=write_config(slurm, tmp_path / "c.yaml"))
    before = slurm.job_count()
    results: list = []
    with spec.open() as backend:
        assert len(slurm.jobs()) == 2  # two batch jobs submitted through sbatch
        paths = render_population(
            population,
            [tmp_path / f"{i}.png" for i in range(9)],
            RenderRequest(size=SIZE, quality="final"),
            backend=backend,
            results=results,
        )
        states = {j["state"] for j in slurm.jobs()}
        workers = backend.client.scheduler_info()["workers"]
    assert slurm.job_count() == before + 2
    assert states == {"RUNNING"}
    for path, reference in zip(paths, references, strict=True):
        np.testing.assert_array_equal(pixels(path), reference)
    assert {r.worker for r in results} <= set(workers)  # every slice ran in a SLURM job
    assert len(results) == 9 * 3  # three blocks each: the plan for two workers
    assert wait_until(lambda: slurm.jobs() == [], 30), slurm.jobs()  # close cancelled them
    assert povrays(slurm) == []


def test_scancel_of_a_job_mid_render_reruns_its_slices_elsewhere(slurm, slow_scenes, tmp_path):
    """The first job holds the only copy of the scenes (the second joins after they were
    shipped, as batch jobs do); `scancel` it mid-slice: every slice still renders, in the
    other job, and the images are those of single runs."""
    scenes, references = slow_scenes
    config = write_config(slurm, tmp_path / "c.yaml", jobs=1)
    results: list = []
    with BackendSpec(cluster="slurm", cluster_config=config).open() as backend:
        thread, box = render_in_thread(
            render_scenes,
            scenes=scenes,
            paths=[tmp_path / "a.png", tmp_path / "b.png"],
            request=RenderRequest(size=SIZE, quality="final", slices=3),
            backend=backend,
            results=results,
        )
        try:
            assert wait_until(lambda: povrays(slurm), 90), f"no slice started\n{slurm.logs()}"
            (first,) = [j["id"] for j in slurm.jobs()]
            backend.client.cluster.scale(jobs=2)  # a second job joins late
            assert wait_until(lambda: len(backend.client.scheduler_info()["workers"]) == 2, 90)
            (victim,) = [p for p in povrays(slurm) if p.environ()["SLURM_JOB_ID"] == first]
            start = int(next(a for a in victim.cmdline() if a.startswith("+SR"))[3:]) - 1
            scene = scene_of(victim, slurm)
            slurm.command("scancel", first)
            assert wait_until(lambda: not victim.is_running(), 15), "POV-Ray outlived its job"
            assert wait_until(lambda: all(j["id"] != first for j in slurm.jobs()), 30)
            thread.join(180)
            assert not thread.is_alive(), "the render did not finish after scancel"
            assert "error" not in box, box.get("error")
        finally:
            thread.join(60)
        survivors = set(backend.client.scheduler_info()["workers"])
        assert len(survivors) == 1 and len(slurm.jobs()) == 1  # the other job runs on
    for path, reference in zip(box["value"], references, strict=True):
        np.testing.assert_array_equal(pixels(path), reference)
    (rerun,) = [r for r in results if (r.job.scene, r.job.slice.start) == (scene, start)]
    assert rerun.worker in survivors  # the killed slice was rendered again in the other job
    assert wait_until(lambda: slurm.jobs() == [], 30), slurm.jobs()


def test_cancel_event_leaves_no_job_and_no_povray(slurm, slow_scenes, tmp_path):
    scenes, _ = slow_scenes
    cancel = threading.Event()
    config = write_config(slurm, tmp_path / "c.yaml")
    thread, box = render_in_thread(
        render_scenes,
        scenes=scenes,
        paths=[tmp_path / "a.png", tmp_path / "b.png"],
        request=RenderRequest(size=SIZE, quality="final"),
        backend=BackendSpec(cluster="slurm", cluster_config=config),  # opened by the render
        cancel=cancel,
    )
    try:
        assert wait_until(lambda: len(povrays(slurm)) == 2, 90), "slices did not start"
        running = povrays(slurm)
        cancel.set()
        thread.join(60)
        assert not thread.is_alive(), "cancel did not stop the render"
        assert isinstance(box.get("error"), RenderCancelled), box
        assert wait_until(lambda: not any(p.is_running() for p in running), 5)
        assert wait_until(lambda: slurm.jobs() == [], 30), slurm.jobs()
        assert wait_until(lambda: povrays(slurm) == [], 5)
        assert not (tmp_path / "a.png").exists()
    finally:
        cancel.set()
        thread.join(60)


def test_ctrl_c_of_a_cli_render_leaves_no_job_and_no_povray(slurm, tmp_path):
    genome = tmp_path / "g.json"
    Genome.from_texts({"type": "x", "rotation": "y", "size": "0.6", "x": "x", "y": "y"}).save(
        genome
    )
    ini = tmp_path / "slow.ini"  # supersample every pixel: slices take many seconds
    ini.write_text("Antialias_Threshold=0.0\nAntialias_Depth=6\n")
    log = open(tmp_path / "cli.log", "wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "assemblage", "render", str(genome), "--n", "32"]
        + ["--width", "320", "--height", "240", "--quality", "final", "--ini", str(ini)]
        + ["--cluster", "slurm", "--cluster-config", write_config(slurm, tmp_path / "c.yaml")]
        + ["--out", str(tmp_path / "out.png")],
        stdout=log,
        stderr=subprocess.STDOUT,
        stdin=subprocess.DEVNULL,
    )
    try:
        assert wait_until(lambda: len(povrays(slurm)) == 2, 120), (
            "slices did not start\n" + (tmp_path / "cli.log").read_text()
        )
        running = povrays(slurm)
        proc.send_signal(signal.SIGINT)  # Ctrl-C
        assert proc.wait(60) == 1
        output = (tmp_path / "cli.log").read_text()
        assert "render cancelled" in output and "Traceback" not in output, output
        assert wait_until(lambda: not any(p.is_running() for p in running), 5)
        assert wait_until(lambda: slurm.jobs() == [], 30), slurm.jobs()
        assert povrays(slurm) == []
        assert not (tmp_path / "out.png").exists()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
        log.close()


@pytest.mark.parametrize(
    "changes, message",
    [
        ({"partition": "render"}, "unknown slurm setting 'partition'"),
        ({"memory": "lots"}, "memory = 'lots' is not a size"),
        ({"walltime": "forever"}, "walltime = 'forever' is not a SLURM time limit"),
        ({"cores": 0}, "cores = 0 is not a whole number"),
        ({"queue": "nowhere"}, r"SLURM refuses the job \(check queue\).*[Pp]artition"),
        ({"memory": "900GB"}, r"SLURM refuses the job \(check .*memory"),
    ],
    ids=["unknown-key", "memory", "walltime", "cores", "queue", "too-much-memory"],
)
def test_bad_cluster_file_refused_before_anything_is_submitted(slurm, tmp_path, changes, message):
    config = write_config(slurm, tmp_path / "bad.yaml", **changes)
    before = slurm.job_count()
    with pytest.raises(RenderError, match=message) as caught:
        DaskBackend.jobqueue("slurm", config)
    assert "\n" not in str(caught.value) and str(caught.value).startswith(config)
    assert slurm.job_count() == before  # no job was ever submitted
    assert slurm.jobs() == []


def test_cli_bad_cluster_file_is_one_line_and_submits_nothing(slurm, tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    genome = tmp_path / "g.json"
    Genome.from_texts({"type": "x", "rotation": "y", "size": "0.6", "x": "x", "y": "y"}).save(
        genome
    )
    config = write_config(slurm, tmp_path / "bad.yaml", queue_name="render")
    before = slurm.job_count()
    result = CliRunner().invoke(
        app,
        [
            "render",
            str(genome),
            "--n",
            "8",
            "--width",
            "64",
            "--height",
            "48",
            "--cluster",
            "slurm",
            "--cluster-config",
            config,
            "--out",
            str(tmp_path / "x.png"),
        ],
    )
    assert result.exit_code == 1
    assert "unknown slurm setting 'queue_name'" in result.output
    assert "Traceback" not in result.output
    assert slurm.job_count() == before


def test_studio_final_render_uses_the_cluster_file(slurm, tmp_path):
    from assemblage.store import Store
    from assemblage.studio.session import StudioSession, StudioSettings

    s = StudioSession.open(
        Store(tmp_path / "data"), "slurm", settings=StudioSettings(n=N, seed=3, preview=(80, 60))
    )
    spec = BackendSpec(cluster="slurm", cluster_config=write_config(slurm, tmp_path / "c.yaml"))
    assert str(spec) == f"slurm ({tmp_path / 'c.yaml'})"  # what the studio shows as its farm
    path = s.final_render(0, size=SIZE, quality="final", scheduler=spec)
    scene = write_scene(s.assemblage(0), tmp_path / "one.pov", size=SIZE)
    reference = pixels(run_povray(scene, tmp_path / "one.png", size=SIZE, quality="final"))
    np.testing.assert_array_equal(pixels(path), reference)
    assert s.renders()[0]["status"] == "done"
    assert wait_until(lambda: slurm.jobs() == [], 30), slurm.jobs()

    cancel = threading.Event()  # the studio's cancel, while the jobs are still starting
    thread, box = render_in_thread(
        s.final_render, index=1, size=SIZE, quality="final", scheduler=spec, cancel=cancel
    )
    try:
        assert wait_until(lambda: slurm.jobs() != [], 30), "no job was submitted"
        cancel.set()
        thread.join(60)
        assert not thread.is_alive(), "cancel did not stop the studio's render"
        assert isinstance(box.get("error"), RenderCancelled), box
        assert s.renders()[0]["status"] == "cancelled"
        assert wait_until(lambda: slurm.jobs() == [], 30), slurm.jobs()
        assert povrays(slurm) == []
    finally:
        cancel.set()
        thread.join(60)


def test_cli_studio_refuses_a_bad_cluster_file_before_it_starts(tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    pytest.importorskip("dask_jobqueue")
    bad = tmp_path / "c.toml"
    bad.write_text('cores = 1\nmemory = "1GB"\npartition = "render"\n')
    runner = CliRunner()
    result = runner.invoke(
        app, ["studio", "--data", str(tmp_path), "--cluster", "slurm", "--cluster-config", str(bad)]
    )
    assert result.exit_code == 1 and "unknown slurm setting 'partition'" in result.output
    result = runner.invoke(app, ["studio", "--data", str(tmp_path), "--cluster", "slurm"])
    assert result.exit_code == 1 and "needs --cluster-config" in result.output


# -- without a running cluster ----------------------------------------------------------------
def test_importing_dask_jobqueue_keeps_ctrl_c():
    """dask_jobqueue's runner replaces SIGINT with a silent sys.exit() when imported."""
    pytest.importorskip("dask_jobqueue")
    code = (
        "import signal\n"
        "from assemblage.render.farm import cluster\n"
        "cluster.cluster_keys('slurm')\n"
        "assert signal.getsignal(signal.SIGINT) is signal.default_int_handler\n"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr


@pytest.mark.parametrize("walltime", ["90", "30:00", "01:00:00", "2-12", "2-12:30", "1-00:00:00"])
def test_slurm_walltime_formats(walltime):
    pytest.importorskip("dask_jobqueue")
    settings = {"cores": 1, "memory": "1GB", "walltime": walltime}
    assert validate_cluster_config("slurm", settings)["walltime"] == walltime
    with pytest.raises(RenderError, match="walltime = '1h' is not a SLURM time limit"):
        validate_cluster_config("slurm", {**settings, "walltime": "1h"})


def test_slurm_without_sbatch_is_refused_with_a_hint(tmp_path, monkeypatch):
    pytest.importorskip("dask_jobqueue")
    monkeypatch.setenv("PATH", str(tmp_path))  # no sbatch here
    settings = {
        "cores": 1,
        "memory": "1GB",
        "scheduler_options": {"host": "127.0.0.1", "dashboard_address": "127.0.0.1:0"},
    }
    with pytest.raises(RenderError, match="needs SLURM's sbatch on PATH"):
        DaskBackend.jobqueue("slurm", settings)
