"""Previews asked for side by side from several threads draw in up to `SHARED_CONTEXTS`
contexts at once (the studio's preview workers), each its own worker thread: the same pictures
as one at a time; a second context that cannot be made leaves the first to draw alone."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from assemblage import Genome, ImageCanvas
from assemblage.assemble import assemble
from assemblage.defaults import bundled_image
from assemblage.render import preview as preview_module
from assemblage.render import render_preview
from assemblage.render.preview import PreviewUnavailable, reset_default_renderer
from tests.render.scenes import DOTS


@pytest.fixture(scope="module")
def scenes():
    canvas = ImageCanvas.open(bundled_image())
    return [assemble(Genome.from_texts(DOTS), canvas, None, n) for n in (40, 64, 96, 128)]


@pytest.fixture
def fresh():
    """The shared renderers made anew for the test, and closed after it."""
    reset_default_renderer()
    try:
        preview_module.default_renderer()
    except PreviewUnavailable as e:
        pytest.skip(f"no OpenGL: {e}")
    yield
    reset_default_renderer()


def draw(out: dict, scenes, i: int) -> threading.Thread:
    """A thread (not started) that puts scene i's preview in `out`."""
    return threading.Thread(target=lambda: out.setdefault(i, render_preview(scenes[i], (160, 120))))


def side_by_side(monkeypatch, scenes):
    """Render each scene from its own thread, every render waiting in its renderer until two are
    drawing at once (so two leases are held together): {scene index: image}."""
    together = threading.Barrier(2, timeout=30)
    original = preview_module.PreviewRenderer._render
    used = []

    def waiting(self, *args):
        used.append(self)
        try:
            together.wait()
        except threading.BrokenBarrierError:
            pass  # the last one alone
        return original(self, *args)

    monkeypatch.setattr(preview_module.PreviewRenderer, "_render", waiting)
    out = {}
    threads = [draw(out, scenes, i) for i in range(len(scenes))]
    for t in threads[:2]:
        t.start()
    for t in threads[:2]:
        t.join()
    together.reset()
    for t in threads[2:]:
        t.start()
    for t in threads[2:]:
        t.join()
    monkeypatch.undo()
    return out, used


def test_two_contexts_draw_the_pictures_of_one(fresh, monkeypatch, scenes):
    alone = [render_preview(a, (160, 120)) for a in scenes]
    assert len(preview_module._shared) == 1  # one at a time: the first context only
    out, used = side_by_side(monkeypatch, scenes)
    assert len(preview_module._shared) == preview_module.SHARED_CONTEXTS == 2
    assert len(set(map(id, used))) == 2
    for i, image in enumerate(alone):
        np.testing.assert_array_equal(out[i], image)
    # made once: later previews side by side lease the same two
    again, used = side_by_side(monkeypatch, scenes)
    assert {id(r) for r in used} <= {id(r) for r in preview_module._shared}
    assert all(r.contexts_created == 1 for r in preview_module._shared)
    assert preview_module.shared_renderers() == 2


def test_a_second_context_that_fails_leaves_the_first(fresh, monkeypatch, scenes):
    calls = []

    def fail():
        calls.append(1)
        raise PreviewUnavailable("no second context (test)")

    monkeypatch.setattr(preview_module, "_context_factory", fail)
    assert preview_module.shared_renderers() == 1 and len(calls) == 1
    alone = [render_preview(a, (160, 120)) for a in scenes[:2]]
    out = {}
    threads = [draw(out, scenes, i) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    monkeypatch.undo()
    assert len(calls) == 1  # not tried again
    assert len(preview_module._shared) == 1
    for i in range(2):
        np.testing.assert_array_equal(out[i], alone[i])


def test_reset_closes_every_shared_renderer(fresh):
    assert preview_module.shared_renderers() == 2
    renderers = list(preview_module._shared)
    reset_default_renderer()
    assert not preview_module._shared and all(r.ctx is None for r in renderers)
