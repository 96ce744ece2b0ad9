"""Fixtures of the preview tests."""

import pytest

from assemblage.render.preview import PreviewUnavailable, default_renderer


@pytest.fixture(scope="module")
def renderer():
    """The process' preview renderer (the test skipped where no OpenGL context can be made)."""
    try:
        return default_renderer()
    except PreviewUnavailable as e:
        pytest.skip(f"no OpenGL: {e}")
