"""Breeding from the person's choices: homologous crossover, locks, keeps, replication, seeds."""

from __future__ import annotations

import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from assemblage import CHROMOSOMES, EvolutionError, Genome, GenomeError, Population, Selection
from assemblage.evolution import BreedingSettings
from assemblage.gp.generate import GPConfig


def marked_population(size=9) -> Population:
    """Individuals whose constants tell their chromosome (hundreds) and individual (units)."""
    genomes = []
    for i in range(size):
        texts = {
            c: f"+(sin(*({k}0{i}.0, x)), cos(+(y, {k}0{i}.5)))"
            for k, c in enumerate(CHROMOSOMES, start=1)
        }
        genomes.append(Genome.from_texts(texts))
    return Population(tuple(genomes))


# Without mutation the only way a chromosome can change is crossover.
NO_MUTATION = BreedingSettings(crossover=1.0, mutation=0.0)


def test_crossover_only_between_homologous_chromosomes():
    pop = marked_population()
    nxt = pop.breed([2, 5], seed=1, settings=NO_MUTATION)
    assert len(nxt) == 9
    for g in nxt:
        for k, c in enumerate(CHROMOSOMES, start=1):
            marks = {t for t in g[c].tokens if isinstance(t, float) and t > 100}
            assert marks, c
            # Every marked constant comes from the same chromosome of parent 2 or parent 5.
            assert all(int(m) // 100 == k and int(m) % 100 in (2, 5) for m in marks), (c, marks)
    # And crossover really happened: some chromosome mixes both parents.
    mixed = [
        g
        for g in nxt
        for c in CHROMOSOMES
        if {int(t) % 100 for t in g[c].tokens if isinstance(t, float) and t > 100} == {2, 5}
    ]
    assert mixed


def test_locked_chromosomes_are_unchanged():
    pop = Population.random(seed=3)
    nxt = pop.breed(
        [0, 1, 2], lock=["x", "y"], seed=4, settings=BreedingSettings(crossover=1.0, mutation=0.2)
    )
    parents = [pop[0], pop[1], pop[2]]
    for g in nxt:
        for c in ("x", "y"):
            assert any(g[c] == p[c] for p in parents)
    assert any(g["rotation"] not in [p["rotation"] for p in parents] for g in nxt)


def test_kept_individuals_come_first_unchanged():
    pop = Population.random(seed=5)
    nxt = pop.breed([2, 5], keep=[5, 7], seed=6)
    assert nxt[0] == pop[5] and nxt[1] == pop[7]
    assert nxt[0].meta["operator"] == "keep" and nxt[0].meta["parents"] == [pop[5].id]


def test_no_two_individuals_of_a_generation_are_equal():
    pop = Population.random(seed=7)
    # One parent, low mutation: duplicates of the parent are certain without the check.
    for seed in range(20):
        nxt = pop.breed([4], seed=seed, settings=BreedingSettings(mutation=0.001))
        assert len(set(nxt)) == len(nxt) == 9
    assert len(set(Population.random(seed=8))) == 9


def test_same_seed_same_generation():
    pop = Population.random(seed=9)
    a = pop.breed([1, 3], keep=[3], lock=["size"], replicate=(2, "rotation"), seed=10)
    b = pop.breed([1, 3], keep=[3], lock=["size"], replicate=(2, "rotation"), seed=10)
    assert a.individuals == b.individuals and [g.meta for g in a] == [g.meta for g in b]
    assert pop.breed([1, 3], seed=11).individuals != a.individuals
    assert Population.random(seed=12).individuals == Population.random(seed=12).individuals


def test_lineage_is_recorded():
    pop = Population.random(seed=13)
    nxt = pop.breed([0, 1], seed=14)
    ids = {pop[0].id, pop[1].id}
    for g in nxt:
        assert set(g.meta["parents"]) <= ids and g.meta["parents"]
        assert g.meta["operator"] in ("crossover+mutation", "mutation")
        assert g.meta["generation"] == 1 and g.meta["seed"] == 14
    assert nxt.generation == 1 and nxt.seed == 14


def test_replication_copies_then_mutates():
    pop = Population.random(seed=15)
    source = pop[3]["rotation"]
    nxt = pop.breed([], replicate=(3, "rotation"), seed=16)
    assert len(set(nxt)) == 9
    for i, g in enumerate(nxt):
        assert g["rotation"] != source  # every copy is mutated ...
        assert g.meta["operator"] == "replication" and pop[3].id in g.meta["parents"]
        for c in CHROMOSOMES:  # ... and nothing else changes
            if c != "rotation":
                assert g[c] == pop[i][c]
    # Each copy differs from the source by exactly one replaced (non-root) subtree.
    for g in nxt:
        assert one_subtree_replaced(source, g["rotation"])


def one_subtree_replaced(source, copy) -> bool:
    s, t = source.tokens, copy.tokens
    for i in range(1, source.size):
        head, tail = s[:i], s[source.subtree_end(i) :]
        if (
            t[:i] == head
            and (not tail or t[-len(tail) :] == tail)
            and len(t) >= len(head) + len(tail) + 1
        ):
            return True
    return source.size == 1


def test_replication_with_parents_reaches_every_offspring():
    pop = marked_population()
    nxt = pop.breed([0, 1], keep=[8], replicate=(6, "size"), seed=17, settings=NO_MUTATION)
    assert nxt[0] == pop[8]  # kept individuals are not touched
    for g in nxt.individuals[1:]:
        marks = {t for t in g["size"].tokens if isinstance(t, float) and t > 100}
        assert marks and all(int(m) % 100 == 6 for m in marks)  # from individual 6's size
        assert g["size"] != pop[6]["size"]


@pytest.mark.parametrize(
    "kwargs, error, words",
    [
        ({"select": []}, EvolutionError, "select at least one parent"),
        ({"select": [9]}, EvolutionError, "parent index 9 is out of range"),
        ({"select": [0], "keep": [-1]}, EvolutionError, "kept individual index -1"),
        ({"select": [0], "lock": ["colour"]}, GenomeError, "unknown chromosome 'colour'"),
        ({"select": [0], "lock": list(CHROMOSOMES)}, EvolutionError, "every chromosome is locked"),
        (
            {"select": [0], "lock": ["x"], "replicate": (1, "x")},
            EvolutionError,
            "both locked and replicated",
        ),
    ],
)
def test_bad_choices_are_clear_errors(kwargs, error, words):
    pop = Population.random(seed=18)
    select = kwargs.pop("select")
    with pytest.raises(error, match=words) as info:
        pop.breed(select, **kwargs)
    assert "\n" not in str(info.value)  # one line, as the CLI and the studio show it


def test_population_folder_round_trip(tmp_path):
    pop = Population.random(seed=19)
    paths = pop.save(tmp_path / "pop")
    assert [p.name for p in paths] == [f"{i:02d}.json" for i in range(9)]
    back = Population.load(tmp_path / "pop")
    assert back.individuals == pop.individuals and back.seed == 19
    nxt = back.breed([0], seed=1)
    nxt.save(tmp_path / "pop2")
    assert Population.load(tmp_path / "pop2").generation == 1


def test_depth_limit_holds_over_many_generations():
    settings = BreedingSettings(
        crossover=1.0, mutation=0.05, config=GPConfig(max_depth=8, init_depth=(2, 6))
    )
    pop = Population.random(seed=20, settings=settings)
    rng = np.random.default_rng(0)
    for k in range(15):
        pop = pop.breed(list(rng.choice(9, 2, replace=False)), seed=k)
        assert all(g[c].depth <= 8 for g in pop for c in CHROMOSOMES)


@pytest.mark.parametrize("value", ["abc", [1], -2, 1.5])
def test_bad_generation_metadata_is_a_clear_error(tmp_path, value):
    import json

    from assemblage.errors import GenomeError

    Population.random(seed=1).save(tmp_path)
    doc = json.loads((tmp_path / "00.json").read_text())
    doc["meta"]["generation"] = value
    (tmp_path / "00.json").write_text(json.dumps(doc))
    with pytest.raises(GenomeError, match="00.json: meta.generation must be"):
        Population.load(tmp_path)


# -- Selection: the person's choices as one value ------------------------------------------------
selections = st.builds(
    Selection,
    st.lists(st.integers(0, 8), max_size=9),
    st.lists(st.integers(0, 8), max_size=9, unique=True),
    st.lists(st.sampled_from(CHROMOSOMES), unique=True).map(tuple),
    st.one_of(st.none(), st.tuples(st.integers(0, 8), st.sampled_from(CHROMOSOMES))),
)


@given(selections)
@settings(max_examples=200, deadline=None)
def test_a_selection_round_trips_through_its_dict_and_json(sel):
    d = sel.to_dict()
    assert Selection.from_dict(d) == sel
    assert Selection.from_dict(json.loads(json.dumps(d))) == sel
    assert sel.validate(9) is sel


@pytest.mark.parametrize(
    "choices",
    [
        {"parents": (2, 5), "keep": (5,), "locked": ("x", "y")},
        {"parents": (0, 3, 6, 7), "replicate": (6, "size")},
        {"parents": (4,), "keep": (1, 4)},
        {"replicate": (2, "rotation"), "keep": (0,)},
    ],
)
def test_a_selection_breeds_exactly_like_the_arguments(choices):
    pop = Population.random(seed=21)
    sel = Selection(**choices)
    by_arguments = pop.breed(
        list(sel.parents),
        keep=list(sel.keep),
        lock=list(sel.locked),
        replicate=sel.replicate,
        seed=8,
    )
    by_selection = pop.breed(sel, seed=8)
    assert by_selection.individuals == by_arguments.individuals
    assert [g.meta for g in by_selection] == [g.meta for g in by_arguments]
    assert [g.to_dict() for g in by_selection] == [g.to_dict() for g in by_arguments]


def test_the_readme_call_is_unchanged_by_selections():
    pop = Population.random(9, seed=1)
    old = pop.breed([2, 5], keep=[5], lock=["x", "y"], seed=2)
    new = pop.breed(Selection(parents=(2, 5), keep=(5,), locked=("x", "y")), seed=2)
    assert [g.id for g in new] == [g.id for g in old]


def test_a_selection_is_checked():
    assert Selection(locked=["X-position", "Type"]).locked == ("x", "type")
    assert Selection(replicate=[3, "size"]).replicate == (3, "size")
    with pytest.raises(EvolutionError, match="parents must be indices 0 or more"):
        Selection(parents=(-1,))
    with pytest.raises(EvolutionError, match="keep must be indices"):
        Selection(keep=(True,))
    with pytest.raises(EvolutionError, match="parents must be a list"):
        Selection(parents="12")
    with pytest.raises(GenomeError, match="unknown chromosome 'colour'"):
        Selection(locked=("colour",))
    with pytest.raises(EvolutionError, match="replicate must be"):
        Selection(replicate=(1,))
    with pytest.raises(EvolutionError, match=r"parents must be indices 0–8, got 9"):
        Selection(parents=(1, 9)).validate(9)
    with pytest.raises(EvolutionError, match="replicate must be"):
        Selection(replicate=(9, "x")).validate(9)
    with pytest.raises(EvolutionError, match="no field 'colour'"):
        Selection.from_dict({"colour": [1]})
    with pytest.raises(EvolutionError, match="must be an object"):
        Selection.from_dict([1, 2])
    with pytest.raises(EvolutionError, match="either a Selection"):
        Population.random(seed=1).breed(Selection(parents=(1,)), keep=[2])
    assert Selection.from_dict({}) == Selection()


def test_selection_is_exported_where_it_always_was():
    from assemblage import Selection as FromPackage
    from assemblage.evolution import Selection as FromEvolution
    from assemblage.store import Selection as FromStore

    assert FromPackage is FromEvolution is FromStore


def test_a_genome_put_into_a_population_makes_the_next_generation():
    pop = Population.random(seed=23)
    newcomer = Population.random(seed=24)[0]
    nxt = pop.with_genome(newcomer, 4)
    assert nxt.generation == 1 and nxt.seed is None and nxt[4] == newcomer
    assert nxt[4].meta["operator"] == "import" and nxt[4].meta["parents"] == [newcomer.id]
    assert [g for i, g in enumerate(nxt) if i != 4] == [g for i, g in enumerate(pop) if i != 4]
    assert pop.with_genome(newcomer)[8] == newcomer  # the last slot by default
    with pytest.raises(EvolutionError, match="already in this generation"):
        pop.with_genome(pop[2])
    with pytest.raises(EvolutionError, match="slot index 9 is out of range"):
        pop.with_genome(newcomer, 9)
