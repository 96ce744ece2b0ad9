"""The studio breeds with the Breeder: viable previews, its state in the store, old sessions,
undo and branches in what it learns, the strength and "suggest" controls, the "short" report."""

from __future__ import annotations

import shutil

import pytest

from assemblage.store import Store
from assemblage.studio.session import StudioSession, StudioSettings
from tests.paths import LEGACY


def open_session(tmp_path, name="breed", **settings):
    store = Store(tmp_path / name)
    defaults = {"n": 64, "seed": 7, "preview": (80, 60)}
    return StudioSession.open(store, name, settings=StudioSettings(**{**defaults, **settings}))


def pick(session, *parents, seed):
    for i in parents:
        session.set_parent(i)
    return session.breed(seed=seed)


def test_nine_previews_all_cover_the_bundled_image(tmp_path):
    s = open_session(tmp_path, n=128)
    for step in range(2):
        coverage = [s.preview_path(i)[1]["coverage"] for i in range(9)]
        assert min(coverage) >= 0.05, (step, coverage)
        assert s.report()["short"] is False and s.report()["shown_viable"] == 9
        pick(s, 0, 4, seed=3)
    s.store.close()


def test_the_breeders_state_is_in_the_store_and_resumes(tmp_path):
    s = open_session(tmp_path)
    pick(s, 1, 2, seed=4)
    pick(s, 0, seed=5)
    state = s.store.breeder_state(s.id)
    assert all(len(v["features"]) == 9 and v["report"]["screened"] > 0 for v in state.values())
    again = StudioSession(Store(tmp_path / "breed"), "breed")  # as a new process would
    b = again.breeder()
    assert [node.population.individuals for node in b.history] == [
        s.store.population(g.id).individuals for g in s.history()
    ]
    assert b.population.individuals == s.population.individuals
    assert len(b.picks()) == 2
    s.store.close()


def test_a_legacy_session_becomes_the_breeders_history_and_continues(tmp_path):
    shutil.copytree(LEGACY / "round1" / "store", tmp_path / "old")
    store = Store(tmp_path / "old")
    name = store.sessions()[0]["name"]
    s = StudioSession(store, name)
    assert all(v["features"] is None for v in store.breeder_state(s.id).values())
    b = s.breeder()  # adopted: features computed once and recorded
    assert len(b.history) == len(s.history())
    assert all(v["features"] is not None for v in store.breeder_state(s.id).values())
    s.set_parent(0)
    gid = s.breed(seed=11)
    assert s.generation_id == gid and len(s.population) == 9
    assert s.report()["screened"] > 0
    store.close()


def test_an_undone_generation_stays_in_what_is_learnt_until_its_branch_is_deleted(tmp_path):
    s = open_session(tmp_path)
    root = s.generation_id
    undone = pick(s, 0, seed=1)
    assert s.undo() == "breed" and s.generation_id == root
    s.clear_selection()
    pick(s, 3, 5, seed=2)
    assert len(s.breeder().picks()) == 2  # the undone branch still counts
    assert s.picked_generations() == 2
    s.delete_branch(undone)
    assert len(s.breeder().picks()) == 1
    s.store.close()


def test_strength_changes_what_is_bred(tmp_path):
    bred = {}
    for strength in (0.0, 1.0):
        s = open_session(tmp_path, name=f"s{int(strength)}", strength=strength)
        pick(s, 0, 1, seed=8)
        bred[strength] = s.population.individuals
        s.store.close()
    assert bred[0.0] != bred[1.0]


@pytest.mark.parametrize("suggest", [True, False])
def test_suggest_ranks_by_the_learnt_taste_once_there_are_two_generations_of_picks(
    tmp_path, suggest
):
    s = open_session(tmp_path, suggest=suggest)
    pick(s, 0, 1, seed=1)
    assert s.report()["learnt"] is False
    pick(s, 2, seed=2)
    assert s.report()["learnt"] is False  # one generation of picks before this breed
    pick(s, 4, 5, seed=3)
    assert s.report()["learnt"] is suggest
    s.store.close()


def test_suggest_changes_what_is_bred(tmp_path):
    bred = {}
    for suggest in (True, False):
        s = open_session(tmp_path, name=f"g{int(suggest)}", suggest=suggest)
        for k, parents in enumerate(((0, 1), (2,), (4, 5))):
            pick(s, *parents, seed=k)
        bred[suggest] = s.population.individuals
        s.store.close()
    assert bred[True] != bred[False]


def test_too_few_viable_candidates_is_reported_never_a_failure(tmp_path):
    s = open_session(tmp_path, min_coverage=0.95)
    assert s.report()["short"] is True and len(s.population) == 9
    pick(s, 0, seed=1)
    assert s.report()["short"] is True and len(s.population) == 9
    s.store.close()


def test_the_breeder_screens_with_the_sessions_size_and_window(tmp_path):
    s = open_session(tmp_path, size_max=4.0, avg_window=9)
    b = s.breeder()
    assert (b.size_max, b.avg_window) == (4.0, 9)
    pick(s, 1, 2, seed=4)
    again = StudioSession(Store(tmp_path / "breed"), "breed").breeder()  # rebuilt from the store
    assert (again.size_max, again.avg_window) == (4.0, 9)
    s.store.close()


def test_features_of_another_feature_set_are_computed_again(tmp_path):
    from assemblage.breeder import FEATURES

    s = open_session(tmp_path)
    pick(s, 1, 2, seed=4)
    first = s.history()[0].id
    s.store.set_breeder_state(first, [[0.5] * (len(FEATURES) - 1)] * 9)  # an older, narrower set
    again = StudioSession(Store(tmp_path / "breed"), "breed")
    again.breeder()
    features = again.store.breeder_state(again.id)[first]["features"]
    assert len(features) == 9 and all(len(row) == len(FEATURES) for row in features)
    s.store.close()
