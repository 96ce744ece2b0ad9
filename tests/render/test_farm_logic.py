"""The farm's own logic without POV-Ray or Dask: merge, progress, lost slices, failures, cancel.

Every render here runs on `FakeBackend`, which returns rows of `synthetic_image` (or fails,
loses or delays the slices it is told to); the real binary and real workers are in test_farm.py.
"""

from __future__ import annotations

import subprocess
import threading
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from PIL import Image

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.render import RenderRequest, render_povray
from assemblage.render.farm import (
    BackendSpec,
    FakeBackend,
    InProcessBackend,
    Merge,
    ProcessRegistry,
    RenderCancelled,
    SliceJob,
    SliceResult,
    merge_slices,
    plan_slices,
    render_scenes,
    render_slice,
    synthetic_image,
)
from assemblage.render.farm.master import RETRIES
from assemblage.render.povray import RenderError

SIZE = (48, 130)  # 130 rows: four full 32-row blocks and a short one


def pixels(path) -> np.ndarray:
    with Image.open(path) as image:
        return np.asarray(image).copy()


@pytest.fixture
def scene_files(tmp_path):
    """Placeholder scene files (the fake back end never reads them)."""

    def make(count: int):
        files = []
        for i in range(count):
            f = tmp_path / f"scene-{i}.pov"
            f.write_text("// not read\n")
            files.append(f)
        return files

    return make


def render(fake, scene_files, tmp_path, *, count=1, slices=4, size=SIZE, **kwargs):
    paths = [tmp_path / f"out-{i}.png" for i in range(count)]
    return render_scenes(
        scene_files(count),
        paths,
        RenderRequest(size=size, quality="draft", slices=slices),
        backend=fake,
        **kwargs,
    )


# -- the merge (pure) -------------------------------------------------------------------------
@settings(max_examples=100, deadline=None)
@given(
    height=st.integers(1, 400),
    width=st.integers(1, 9),
    slices=st.integers(1, 20),
    seed=st.integers(0, 2**16),
)
def test_merge_puts_every_slice_row_back_bit_exact(height, width, slices, seed):
    image = synthetic_image(3, (width, height))
    plan = plan_slices(height, slices=slices)
    order = np.random.default_rng(seed).permutation(len(plan))
    results = [
        SliceResult(
            SliceJob(0, plan[k], (width, height), "draft"), image[plan[k].start : plan[k].stop]
        )
        for k in order
    ]
    np.testing.assert_array_equal(merge_slices(results, height), image)


def test_merge_counts_slices_per_image_and_refuses_wrong_rows():
    plan = plan_slices(64, slices=2)
    images = [synthetic_image(i, (5, 64)) for i in range(2)]
    merge = Merge(2, 64, len(plan))
    done = []
    for s in plan:
        for i in range(2):
            job = SliceJob(i, s, (5, 64), "draft")
            done.append(merge.add(SliceResult(job, images[i][s.start : s.stop])))
    assert done == [False, False, True, True]
    assert all(np.array_equal(merge.images[i], images[i]) for i in range(2))
    assert merge.add(SliceResult(SliceJob(0, plan[0], (5, 64), "draft"), images[0][:32]))
    with pytest.raises(RenderError, match="expected 32 rows of uint8"):
        merge.add(SliceResult(SliceJob(0, plan[0], (5, 64), "draft"), images[0][:31]))


@pytest.mark.parametrize("count, slices, shuffle", [(1, 1, None), (1, 4, 7), (3, 5, 11)])
def test_fake_render_merges_bit_exact_in_any_order(scene_files, tmp_path, count, slices, shuffle):
    fake = FakeBackend(shuffle=shuffle)
    paths = render(fake, scene_files, tmp_path, count=count, slices=slices)
    for i, path in enumerate(paths):
        np.testing.assert_array_equal(pixels(path), synthetic_image(i, SIZE))
        with Image.open(path) as image:  # the slices' PNG chunks are kept
            assert image.info.get("Software") == "FakeBackend"
    assert len(fake.finished) == count * min(slices, 5) and fake.abandoned == []
    assert fake.reaped == fake.tokens and len(fake.tokens) == 1
    assert not fake.closed  # a Backend that is given is left open


# -- progress ---------------------------------------------------------------------------------
def test_progress_is_called_per_slice_with_a_fresh_image_each_time(scene_files, tmp_path):
    seen = []
    render(
        FakeBackend(),
        scene_files,
        tmp_path,
        count=2,
        slices=4,
        on_slice=lambda i, k, rows, image: seen.append((i, k, rows, image)),
    )
    assert sorted((i, k) for i, k, _, _ in seen) == [(i, k) for i in range(2) for k in range(4)]
    assert len({id(image) for *_, image in seen}) == len(seen)  # by identity: every update
    for i in range(2):
        mine = [(rows, image) for j, _, rows, image in seen if j == i]
        filled = [int(image.any(axis=(1, 2)).sum()) for _, image in mine]
        assert filled == sorted(filled) and filled[-1] == SIZE[1]  # moves with every slice
        covered = 0
        for rows, image in mine:  # each image holds exactly the rows merged until then
            covered += rows[1] - rows[0]
            assert int(image.any(axis=(1, 2)).sum()) == covered
            np.testing.assert_array_equal(
                image[rows[0] : rows[1]], synthetic_image(i, SIZE)[rows[0] : rows[1]]
            )


def test_render_povray_routes_slices_to_the_farm_backend(tmp_path):
    g = Genome.from_texts({"type": "x", "rotation": "y", "size": "0.6", "x": "x", "y": "y"})
    a = assemble(g, ImageCanvas.open(bundled_image()), None, 8)
    rows = []
    out = render_povray(
        a,
        tmp_path / "a.png",
        size=SIZE,
        quality="draft",
        slices=3,
        scheduler=FakeBackend(),
        on_slice=lambda k, r, image: rows.append(r),
        scene=tmp_path / "kept.pov",
    )
    np.testing.assert_array_equal(pixels(out), synthetic_image(0, SIZE))
    assert sorted(rows) == [(0, 32), (32, 96), (96, 130)]
    assert "#version 3.7;" in (tmp_path / "kept.pov").read_text()


def test_a_resumed_render_runs_only_its_missing_slices_and_merges_bit_exact(tmp_path):
    from assemblage.render.farm import render_sliced

    g = Genome.from_texts({"type": "x", "rotation": "y", "size": "0.6", "x": "x", "y": "y"})
    a = assemble(g, ImageCanvas.open(bundled_image()), None, 8)
    request = RenderRequest(size=SIZE, quality="draft", slices=4)
    whole = synthetic_image(0, SIZE)
    plan = plan_slices(SIZE[1], slices=4)
    so_far = np.zeros_like(whole)
    for s in plan[:2]:  # slices 0 and 1 were done before the studio stopped
        so_far[s.start : s.stop] = whole[s.start : s.stop]
    fake = FakeBackend()
    seen = []
    out = render_sliced(
        a,
        tmp_path / "resumed.png",
        request,
        backend=fake,
        resume=(so_far, [0, 1]),
        on_slice=lambda k, rows, image: seen.append(k),
    )
    assert sorted(j.slice.index for j in fake.started) == [2, 3] and sorted(seen) == [2, 3]
    np.testing.assert_array_equal(pixels(out), whole)
    nothing_left = FakeBackend()
    out = render_sliced(
        a, tmp_path / "all.png", request, backend=nothing_left, resume=(whole, range(4))
    )
    assert nothing_left.started == [] and np.array_equal(pixels(out), whole)
    with pytest.raises(RenderError, match="resumes slices"):
        render_sliced(a, tmp_path / "x.png", request, backend=FakeBackend(), resume=(whole, [7]))


# -- lost slices, failures, cancel ------------------------------------------------------------
def test_a_lost_slice_is_rendered_again(scene_files, tmp_path):
    fake = FakeBackend(lose={(1, 2)})
    seen = []
    paths = render(
        fake,
        scene_files,
        tmp_path,
        count=2,
        slices=4,
        on_slice=lambda i, k, rows, image: seen.append((i, k)),
    )
    for i, path in enumerate(paths):
        np.testing.assert_array_equal(pixels(path), synthetic_image(i, SIZE))
    assert len(fake.tokens) == 2 and fake.tokens[0] != fake.tokens[1]  # a second pass
    assert [(j.scene, j.slice.index) for j in fake.started].count((1, 2)) == 2
    assert sorted(seen) == [(i, k) for i in range(2) for k in range(4)]  # reported once


def test_a_slice_lost_every_time_fails_clearly(scene_files, tmp_path):
    fake = FakeBackend(lose={1: RETRIES + 1})
    with pytest.raises(RenderError, match=r"slice 1 of image 0 was lost 3 times .*render again"):
        render(fake, scene_files, tmp_path, slices=4)
    assert len(fake.tokens) == RETRIES + 1
    assert not (tmp_path / "out-0.png").exists()


def test_a_failing_slice_raises_its_error_once_and_cancels_the_rest(scene_files, tmp_path):
    error = RenderError("povray: Parse Error: No matching } in 'sphere' (scene line 9)")
    fake = FakeBackend(fail={(0, 2): error})
    calls = []
    with pytest.raises(RenderError) as caught:
        render(
            fake,
            scene_files,
            tmp_path,
            count=2,
            slices=4,
            on_slice=lambda i, k, rows, image: calls.append((i, k)),
        )
    assert caught.value is error and not isinstance(caught.value, RenderCancelled)
    ran = [(j.scene, j.slice.index) for j in fake.started]
    assert ran == [(0, 0), (1, 0), (0, 1), (1, 1), (0, 2)]  # slice-major; nothing after it
    assert [(j.scene, j.slice.index) for j in fake.abandoned] == [(1, 2), (0, 3), (1, 3)]
    assert calls == ran[:-1] and fake.reaped == fake.tokens  # cleaned up, once
    assert not any(p.exists() for p in tmp_path.glob("out-*.png"))


def test_a_default_failure_reads_like_povray(scene_files, tmp_path):
    with pytest.raises(RenderError, match=r"^povray: Parse Error: fake failure in slice 0"):
        render(FakeBackend(fail={0}), scene_files, tmp_path, slices=2)


@pytest.mark.parametrize("kind", ["event", "callable"])
def test_cancel_stops_further_work(scene_files, tmp_path, kind):
    event = threading.Event()
    cancel = event if kind == "event" else event.is_set
    fake = FakeBackend()
    merged = []

    def on_slice(i, k, rows, image):
        merged.append(k)
        if len(merged) == 2:
            event.set()

    with pytest.raises(RenderCancelled):
        render(fake, scene_files, tmp_path, slices=5, on_slice=on_slice, cancel=cancel)
    assert merged == [0, 1] and len(fake.finished) == 2
    assert len(fake.abandoned) == 3 and fake.reaped == fake.tokens
    assert not (tmp_path / "out-0.png").exists()


def test_cancel_from_another_thread_interrupts_a_slow_slice(scene_files, tmp_path):
    cancel = threading.Event()
    fake = FakeBackend(delay=30)
    timer = threading.Timer(0.2, cancel.set)
    timer.start()
    began = time.monotonic()
    try:
        with pytest.raises(RenderCancelled):
            render(fake, scene_files, tmp_path, slices=2, cancel=cancel)
    finally:
        timer.cancel()
    assert time.monotonic() - began < 5 and fake.finished == []


def test_a_cancel_during_a_rerun_pass_is_not_retried(scene_files, tmp_path):
    event = threading.Event()
    fake = FakeBackend(lose={0})
    with pytest.raises(RenderCancelled):
        render(
            fake,
            scene_files,
            tmp_path,
            slices=3,
            on_slice=lambda i, k, rows, image: k == 2 and event.set(),
            cancel=event,
        )
    assert len(fake.tokens) == 1 and len(fake.finished) == 2  # the pass ended, no second one


# -- the request and the back-end spec --------------------------------------------------------
def test_render_request_checks_and_normalises_its_fields():
    r = RenderRequest(size=(640, 480), ini={"Width": "320", "Height": "200", "Jitter": "off"})
    assert r.size == (320, 200) and r.ini == (
        ("Width", "320"),
        ("Height", "200"),
        ("Jitter", "off"),
    )
    assert r.settings == {"Width": "320", "Height": "200", "Jitter": "off"} and r.aspect == 1.6
    with pytest.raises(AttributeError):
        r.size = (1, 1)  # frozen
    with pytest.raises(RenderError, match="'Output_File_Name' is not allowed"):
        RenderRequest(ini={"Output_File_Name": "x.png"})
    with pytest.raises(RenderError, match="unknown quality 'best'"):
        RenderRequest(quality="best")
    with pytest.raises(RenderError, match="slices must be at least 1"):
        RenderRequest(slices=0)
    with pytest.raises(RenderError, match=r"\(m, 3\) vertices and \(f, 3\) faces"):
        RenderRequest(model=(np.zeros((4, 2)), np.zeros((2, 3), int)))
    v, f = np.zeros((3, 3), np.float32), np.array([[0, 1, 2]])
    assert RenderRequest(model=(v, f)).model[0].shape == (3, 3)


def test_backend_spec_names_one_back_end():
    with BackendSpec("none", workers=3).open() as backend:
        assert isinstance(backend, InProcessBackend) and backend.workers == 3
    with pytest.raises(RenderError, match="expected none, local or an address"):
        BackendSpec("somewhere").open()
    with pytest.raises(RenderError, match="not both"):
        BackendSpec("tcp://127.0.0.1:9", cluster="slurm", cluster_config={}).open()
    with pytest.raises(RenderError, match="needs a cluster kind"):
        BackendSpec(cluster_config="c.toml").open()


def test_without_a_backend_one_slice_runs_in_process(scene_files, tmp_path, monkeypatch):
    opened = []

    def run(self, *args):
        opened.append(self)
        yield from ()

    monkeypatch.setattr(InProcessBackend, "run", run)
    render(None, scene_files, tmp_path, slices=1)  # nothing comes back: only the choice matters
    assert len(opened) == 1


# -- the process registry ---------------------------------------------------------------------
def test_registry_kills_the_processes_of_a_cancelled_render():
    registry = ProcessRegistry()
    running = subprocess.Popen(["sleep", "30"], start_new_session=True)
    late = subprocess.Popen(["sleep", "30"], start_new_session=True)
    try:
        registry.register("r1", running)
        assert registry.reap("r1") == 1 and running.wait(5) == -9
        registry.register("r1", late)  # started after the cancel: killed at once
        assert late.wait(5) == -9 and registry.cancelled("r1") and not registry.cancelled("r2")
    finally:
        for p in (running, late):
            if p.poll() is None:
                p.kill()
                p.wait()


def test_a_slice_of_a_cancelled_render_is_refused(tmp_path):
    registry = ProcessRegistry()
    registry.reap("gone")
    job = SliceJob(0, plan_slices(32)[0], (8, 32), "draft")
    with pytest.raises(RenderCancelled):
        render_slice(tmp_path / "never-read.pov", "gone", job, registry=registry)
