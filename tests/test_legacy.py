"""Old work keeps opening: stores, session exports, genome files, `.npz` files of old versions."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from assemblage import Assemblage, Genome, ImageCanvas, ObjectLibrary, Population, assemble
from assemblage.store import Store
from assemblage.studio.session import StudioSession, import_session
from tests.paths import LEGACY

ROUND1 = LEGACY / "round1"
EXPECTED = json.loads((ROUND1 / "expected.json").read_text())


@pytest.mark.parametrize("folder", ["population", "population-1"])
def test_genome_files_load_with_their_ids(folder):
    pop = Population.load(ROUND1 / folder)
    assert [g.id for g in pop] == EXPECTED[folder]
    for path in sorted((ROUND1 / folder).glob("*.json")):
        assert Genome.load(path).id in EXPECTED[folder]


def test_npz_opens_and_the_genome_still_makes_it():
    a = Assemblage.load(ROUND1 / "objects.npz")
    want = EXPECTED["objects"]
    assert a.count == want["count"] and int(a.kind.sum()) == want["kind_sum"]
    assert float(np.float64(a.position.sum())) == pytest.approx(want["position_sum"], rel=1e-6)
    genome = next(g for g in Population.load(ROUND1 / "population-1") if g.id == want["genome"])
    again = assemble(
        genome, ImageCanvas.open(ROUND1 / "input.png"), ObjectLibrary.default(), n=want["n"]
    )
    for name in ("kind", "position", "normal", "angle", "scale", "uv"):
        np.testing.assert_allclose(getattr(again, name), getattr(a, name), atol=1e-6, err_msg=name)
    # NumPy's float32 sin, exp, log… differ by an ulp between processors (AVX-512's SVML
    # against AVX2: the .npz was made on the one, CI may run on the other), and a uv one ulp off
    # moves the bilinear colour by the image's gradient times 6e-8 (1.1e-6 on an AVX2 EPYC):
    # still well under an 8-bit level (3.9e-3)
    np.testing.assert_allclose(again.colour, a.colour, atol=1e-4, err_msg="colour")


@pytest.fixture
def old_store(tmp_path):
    shutil.copytree(ROUND1 / "store", tmp_path / "store")
    store = Store(tmp_path / "store")
    yield store
    store.close()


def test_store_resumes_and_continues(old_store):
    want = EXPECTED["store"]
    s = StudioSession(old_store, want["session"])
    assert len(s.history()) == want["generations"]
    assert s.generation_id == want["current"]
    assert [g.id for g in s.population] == want["current_ids"]
    sel = want["current_selection"]
    assert (list(s.selection.parents), list(s.selection.keep), list(s.selection.locked)) == (
        sel["parents"],
        sel["keep"],
        sel["locked"],
    )
    s.toggle_parent(5)
    gid = s.breed(seed=5)
    assert len(s.history()) == want["generations"] + 1 and s.generation_id == gid
    png, stats = s.preview_path(0)
    assert png.stat().st_size > 0 and stats["count"] >= 0


def test_session_export_imports(tmp_path):
    doc = json.loads((ROUND1 / "session.json").read_text())
    store = Store(tmp_path / "fresh")
    try:
        name = import_session(store, doc, name="again")
        s = StudioSession(store, name)
        assert len(s.history()) == EXPECTED["store"]["generations"]
        assert [g.id for g in s.population] == EXPECTED["store"]["current_ids"]
    finally:
        store.close()
