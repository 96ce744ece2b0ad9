"""Every canvas test module prepares meshes into a cache folder of its own, never the user's."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="module", autouse=True)
def cache_folder(request, tmp_path_factory):
    folder = tmp_path_factory.mktemp(f"cache-{request.module.__name__.rsplit('.', 1)[-1]}")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("ASSEMBLAGE_CACHE", str(folder))
        yield folder
