"""The Breeder: paper mode is the paper's scheme bit for bit; screening, pool and learning."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from assemblage import BreedingSettings, ImageCanvas, ObjectLibrary, Population, assemble
from assemblage.breeder import FEATURES, START, Breeder, fit_preference, predict_coverage
from assemblage.defaults import bundled_image
from assemblage.errors import EvolutionError

FAST = BreedingSettings(pool=18, candidates=60, screen_n=32)


@pytest.fixture(scope="module")
def canvas():
    return ImageCanvas.open(bundled_image())


def _docs(pop):
    return [json.dumps(g.to_dict(), sort_keys=True) for g in pop]


@pytest.mark.parametrize("seed", [1, 7, 2011])
def test_paper_mode_is_population_bit_for_bit(canvas, seed):
    b = Breeder(canvas, settings=BreedingSettings.paper(), seed=seed)
    start = b.start()
    pop = Population.random(9, seed=seed)
    assert start == pop and _docs(start) == _docs(pop)
    got = b.next([2, 5], keep=[5], lock=["x"], replicate=(3, "rotation"), seed=seed + 1)
    want = pop.breed([2, 5], keep=[5], lock=["x"], replicate=(3, "rotation"), seed=seed + 1)
    assert got == want and _docs(got) == _docs(want)
    assert b.next([0, 1], seed=4) == want.breed([0, 1], seed=4)


def test_population_ignores_the_breeders_fields():
    wild = BreedingSettings(strength=1.0, pool=50, min_coverage=0.5)
    pop = Population.random(9, seed=3, settings=wild)
    assert pop == Population.random(9, seed=3)
    assert pop.breed([1, 2], seed=5) == Population.random(9, seed=3).breed([1, 2], seed=5)


def test_same_seed_same_generation(canvas):
    runs = []
    for _ in range(2):
        b = Breeder(canvas, settings=FAST, seed=5)
        b.start()
        runs.append((b.population, b.next([0, 3], keep=[3]), b.next([1, 2])))
    for one, two in zip(*runs, strict=True):
        assert _docs(one) == _docs(two)


def test_generation_zero_is_viable_and_diverse(canvas):
    lib = ObjectLibrary.default()
    b = Breeder(canvas, lib, settings=FAST, seed=2)
    pop = b.start()
    paper = Population.random(9, seed=2)
    covered = [assemble(g, canvas, lib, 64).coverage for g in pop]
    assert sum(c >= 0.05 for c in covered) >= 8, covered
    assert b.report["viable"] >= 9 and not b.report["short"]
    assert len(set(pop)) == 9
    paper_covered = [assemble(g, canvas, lib, 64).coverage for g in paper]
    assert np.median(covered) > np.median(paper_covered)


def test_screening_never_fails_when_nothing_passes(canvas):
    # coverage can never reach the screening's ask (1.25 × 100 %): no candidate is viable
    settings = BreedingSettings(pool=9, candidates=20, screen_n=16, min_coverage=1.0)
    b = Breeder(canvas, settings=settings, seed=1)
    pop = b.start()
    assert len(pop) == 9 and b.report["short"] and b.report["viable"] == 0
    assert b.report["screened"] <= START * 20  # generation 0's larger budget, still a count
    nxt = b.next([0, 1], keep=[0])
    assert len(nxt) == 9 and b.report["short"] and nxt[0] == pop[0]
    assert b.report["screened"] <= 20


def test_strength_and_errors(canvas):
    b = Breeder(canvas, settings=FAST, seed=1)
    with pytest.raises(EvolutionError, match="not started"):
        b.next([0])
    b.start()
    with pytest.raises(EvolutionError, match="out of range"):
        b.next([12])
    with pytest.raises(EvolutionError, match="strength"):
        BreedingSettings(strength=2.0)


def test_history_branch_and_json_round_trip(canvas):
    b = Breeder(canvas, settings=FAST, seed=3)
    g0 = b.start()
    g1 = b.next([0, 1], keep=[1])
    b.branch(0)
    g1b = b.next([4])
    assert [n.parent for n in b.history] == [None, 0, 0]
    assert b.history[0].children == [1, 2] and g1b != g1
    doc = json.loads(json.dumps(b.to_dict()))
    again = Breeder.from_dict(doc, canvas)
    assert [n.population for n in again.history] == [g0, g1, g1b]
    assert again.current == 2 and again.picks()[0][0].shape[1] == len(FEATURES)
    assert again.next([0], seed=9) == b.next([0], seed=9)


def test_selection_like_objects_are_accepted(canvas):
    class Selection:
        parents = (0, 2)
        keep = (2,)
        locked = ("x",)
        replicate = None

    b = Breeder(canvas, settings=BreedingSettings.paper(), seed=4)
    pop = b.start()
    assert b.next(Selection(), seed=3) == pop.breed([0, 2], keep=[2], lock=["x"], seed=3)


def test_preference_model_learns_a_linear_taste():
    rng = np.random.default_rng(0)
    w = rng.normal(size=6)
    picks = []
    for _ in range(4):
        shown = rng.normal(size=(9, 6))
        order = np.argsort(-(shown @ w))
        picks.append((shown[order[:2]], shown[order[2:]]))
    model = fit_preference(picks)
    test = rng.normal(size=(200, 6))
    agree = np.corrcoef(model(test), test @ w)[0, 1]
    assert agree > 0.8


def test_learnt_ranking_prefers_what_the_person_picks(canvas):
    """A taste that always picks the most covered: the learnt model ranks coverage up."""
    b = Breeder(canvas, settings=FAST, seed=11)
    b.start()
    for _ in range(3):
        cov = b.history[b.current].features[:, FEATURES.index("coverage")]
        best = [int(i) for i in np.argsort(-cov)[:2]]
        b.next(best, keep=best[:1])
    assert b.report["learnt"]
    model = b._model()
    features = np.concatenate([n.features for n in b.history])
    cov = features[:, FEATURES.index("coverage")]
    assert np.corrcoef(model(features), cov)[0, 1] > 0.5
    shown = b.history[b.current].features[:, FEATURES.index("coverage")]
    first = b.history[0].features[:, FEATURES.index("coverage")]
    assert np.median(shown) > np.median(first)


def test_cli_breeds_with_the_breeder_and_records_the_picks(tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    def run(*args):
        r = CliRunner().invoke(app, [str(a) for a in args])
        assert r.exit_code == 0, r.output
        return r.output

    run("random", "--out", tmp_path / "pop")  # a drawn 63-bit seed must load again
    image = bundled_image()
    out = run("breed", tmp_path / "pop", "--select", "2,5", "--input", image, "--pool", 12)
    assert "viable" in out
    for k in (1, 2):
        run("breed", tmp_path / f"pop-{k:02d}", "--select", "0,1", "--keep", "1", "--seed", k)
    doc = json.loads((tmp_path / "pop-03" / "breeder.json").read_text())
    run_doc = doc["run"]
    assert doc["input"] == str(image.resolve()) and run_doc["settings"]["pool"] == 12
    assert [g["picks"] and g["picks"]["select"] for g in run_doc["generations"]] == [
        None,
        [2, 5],
        [0, 1],
        [0, 1],
    ]
    assert run_doc["generations"][-1]["report"]["learnt"]
    assert Population.load(tmp_path / "pop-03").generation == 3
    paper = tmp_path / "paper"
    run("breed", tmp_path / "pop-01", "--select", "1", "--paper", "--seed", 3, "--out", paper)
    want = Population.load(tmp_path / "pop-01").breed([1], seed=3)
    assert Population.load(paper) == want and not (paper / "breeder.json").exists()


def test_old_generations_become_the_history(canvas):
    """An old session's generations (plain populations and their choices) continue as a run."""
    g0 = Population.random(9, seed=6)
    g1 = g0.breed([1, 2], keep=[2], seed=7)
    b = Breeder(canvas, settings=FAST, seed=6)
    b.adopt(g0)
    b.adopt(g1, parent=0, picks={"select": [1, 2], "keep": [2]})
    assert [n.population for n in b.history] == [g0, g1] and b.population == g1
    chosen, passed_over = b.picks()[0]
    assert chosen.shape == (2, len(FEATURES)) and passed_over.shape == (7, len(FEATURES))
    nxt = b.next([0, 4], keep=[0])
    assert nxt.generation == 2 and nxt[0] == g1[0] and b.history[-1].parent == 1


def test_coverage_prediction_follows_area_line_and_point():
    """An area keeps its coverage, a line keeps n/N of it, a point (1/n²) is predicted gone."""
    assert predict_coverage(0.4, 0.4, 48, 128) == pytest.approx(0.4)
    line = 0.3 * 48 / 128
    assert predict_coverage(0.3, 0.6, 48, 128) == pytest.approx(line)
    assert predict_coverage(0.1, 0.4, 48, 128) == 0.0
    assert predict_coverage(0.3, 0.9, 48, 32) == 0.3  # the previews no finer than screening
    assert predict_coverage(0.5, 0.2, 48, 128) == 0.5  # coarser covers less: nothing thin


def test_screened_coverage_predicts_the_previews_on_a_thin_mesh():
    """On the hand (fingers: thin UV islands) the predicted coverage is close to the one at n."""
    from assemblage import Genome, MeshCanvas
    from assemblage.canvas.mesh import surface_coverage

    hand = MeshCanvas.open(
        Path(__file__).parent / "data" / "meshes" / "hand_lowres.obj", placement="uv"
    )
    lib = ObjectLibrary.default()
    b = Breeder(hand, lib, n=128, seed=1)
    rng = np.random.default_rng(5)
    genomes = [Genome.random(rng) for _ in range(30)]
    predicted = np.array([c.coverage for c in b._screen(genomes)])
    true = np.array([surface_coverage(assemble(g, hand, lib, 128), hand) for g in genomes])
    coarse = Breeder(hand, lib, n=48, seed=1)  # no prediction: the screening assembly itself
    measured = np.array([c.coverage for c in coarse._screen(genomes)])
    assert np.abs(predicted - true).mean() < 0.6 * np.abs(measured - true).mean()


def test_cli_random_screens_generation_zero_and_breed_continues_it(tmp_path):
    from typer.testing import CliRunner

    from assemblage.cli import app

    def run(*args):
        r = CliRunner().invoke(app, [str(a) for a in args])
        assert r.exit_code == 0, r.output
        return r.output

    image = bundled_image()
    out = run("random", "--input", image, "--n", 64, "--seed", 4, "--out", tmp_path / "pop")
    assert "viable" in out
    pop = Population.load(tmp_path / "pop")
    doc = json.loads((tmp_path / "pop" / "breeder.json").read_text())
    assert doc["input"] == str(image.resolve()) and doc["run"]["n"] == 64
    assert pop == Breeder(ImageCanvas.open(image), n=64, seed=4).start()
    lib = ObjectLibrary.default()
    covered = [assemble(g, ImageCanvas.open(image), lib, 64).coverage for g in pop]
    assert sum(c >= 0.05 for c in covered) >= 8
    run("breed", tmp_path / "pop", "--select", "0,1", "--keep", "0", "--seed", 2)
    run_doc = json.loads((tmp_path / "pop-01" / "breeder.json").read_text())["run"]
    assert [g["picks"] and g["picks"]["select"] for g in run_doc["generations"]] == [None, [0, 1]]
    run("random", "--input", image, "--paper", "--seed", 4, "--out", tmp_path / "paper")
    assert Population.load(tmp_path / "paper") == Population.random(9, seed=4)
    assert not (tmp_path / "paper" / "breeder.json").exists()


def _grid_genome(size: str, image_term: str = "0.5"):
    from assemblage import Genome

    return Genome.from_texts(
        {"type": image_term, "rotation": "0", "size": size, "x": "x", "y": "y"}
    )


@pytest.mark.parametrize("size_max", [1.0, 5.0])
def test_screening_uses_the_previews_size_max(canvas, size_max):
    # screening must predict the coverage of previews assembled with the session's size_max;
    # judged with the default size (2 cells) it is far off on the same genomes
    from assemblage import Genome

    lib = ObjectLibrary.default()
    rng = np.random.default_rng(5)
    genomes = [Genome.random(rng) for _ in range(16)]
    shown = np.array([assemble(g, canvas, lib, 96, size_max=size_max).coverage for g in genomes])
    b = Breeder(canvas, lib, n=96, settings=FAST, seed=1, size_max=size_max)
    seen = np.array([c.coverage for c in b._screen(genomes)])
    default = Breeder(canvas, lib, n=96, settings=FAST, seed=1)
    other = np.array([c.coverage for c in default._screen(genomes)])
    err, err_default = np.abs(seen - shown).mean(), np.abs(other - shown).mean()
    assert err < 0.1 and err < 0.5 * err_default, (err, err_default)


def test_screening_uses_the_previews_avg_window(canvas):
    from assemblage.genome import evaluate_genomes

    g = _grid_genome("avg(x, y)")
    b = Breeder(canvas, n=128, settings=FAST, seed=1, avg_window=24)
    assert b.screen_window == 6  # the same share of the canvas at screen_n 32 as 24 at 128
    want = evaluate_genomes([g], canvas, 32, avg_window=6)[0]["size"]
    other = evaluate_genomes([g], canvas, 32, avg_window=5)[0]["size"]
    assert not np.allclose(want, other)
    feats = b._screen([g])[0].features
    again = Breeder(canvas, n=128, settings=FAST, seed=1)._screen([g])[0].features
    assert not np.allclose(feats, again)
    doc = json.loads(json.dumps(b.to_dict()))
    back = Breeder.from_dict(doc, canvas)
    assert (back.size_max, back.avg_window) == (b.size_max, 24)
    with pytest.raises(EvolutionError, match="size_max"):
        Breeder(canvas, size_max=0)
    with pytest.raises(EvolutionError, match="avg_window"):
        Breeder(canvas, avg_window=0)


def test_strength_grows_while_nothing_new_pleases(canvas):
    b = Breeder(canvas, n=64, settings=FAST, seed=3)
    b.start()
    b.next([0, 1], keep=[0])  # an offspring liked: not stalled
    assert b.report["stalled"] == 0 and b.report["strength"] == 0.5
    b.next([0, 3], keep=[0])  # the kept one liked again, nothing new
    assert b.report["stalled"] == 1 and b.report["strength"] == pytest.approx(0.6)
    b.next([0], keep=[0])
    assert b.report["stalled"] == 2 and b.report["strength"] == pytest.approx(0.7)
    b.next([4, 0], keep=[4])  # something new liked: back to the setting
    assert b.report["stalled"] == 0 and b.report["strength"] == 0.5


def test_raster_distances_in_single_thread_slices():
    from assemblage.breeder import SINGLE_THREAD_MACS, _distances, _gram

    rng = np.random.default_rng(3)
    a, b = rng.random((36, 4096)) > 0.6, rng.random((5, 4096)) > 0.3
    want = (a[:, None, :] != b[None, :, :]).mean(2)
    assert np.array_equal(_distances(a, b), want.astype(np.float32))
    x = rng.random((40, 900))
    assert 40 * 40 * 900 > SINGLE_THREAD_MACS  # sliced
    assert np.allclose(_gram(x, x), x @ x.T, rtol=1e-12, atol=1e-9)


class _Unhashable(ImageCanvas):
    """A canvas that compares by value (so it is not hashable)."""

    def __eq__(self, other):
        return isinstance(other, ImageCanvas) and other.path == self.path

    __hash__ = None


def test_screening_on_an_unhashable_canvas(canvas):
    odd = _Unhashable(canvas.rgb, canvas.luminance)
    b = Breeder(odd, n=64, settings=FAST, seed=2)
    want = Breeder(canvas, n=64, settings=FAST, seed=2)
    assert b.start() == want.start()


def test_kinds_changed_on_the_same_footprints_are_no_near_duplicate(canvas):
    """Cubes turned to spheres where they stood look different to a person: screening keeps
    such an offspring (the footprints alone would call it a near-duplicate of its parent)."""
    from assemblage import Genome
    from assemblage.breeder import MIX, look_distances

    texts = {"type": "0.1", "rotation": "x", "size": "0.8", "x": "x", "y": "y"}
    cubes = Genome.from_texts(texts)
    spheres = Genome.from_texts({**texts, "type": "0.5"})
    b = Breeder(canvas, n=64, settings=FAST, seed=1)
    a, c = b._screen([cubes, spheres])
    assert np.count_nonzero(a.raster != c.raster) / a.raster.size < FAST.distinct
    assert a.mix[0] == 1.0 and c.mix[1] == 1.0
    assert look_distances([a], [c])[0, 0] >= MIX
    assert b._viable(c, [a])
    assert not b._viable(c, [c])


def test_swaps_only_add_to_the_spread(canvas):
    """The exploration slots' swaps never lower the sum of pairwise distances of the shown."""
    from assemblage.breeder import Screened, look_distances

    rng = np.random.default_rng(4)
    b = Breeder(canvas, n=64, settings=FAST, seed=1)
    for trial in range(5):
        pool = [
            Screened(None, 0.5, 100, rng.random(64 * 64) < rng.uniform(0.1, 0.9), None, mix)
            for mix in rng.dirichlet(np.ones(8), size=30)
        ]
        shown = pool[:2]
        pool = pool[2:]
        d = look_distances(pool, pool)
        to_shown = look_distances(pool, shown)
        start = list(rng.choice(len(pool), 7, replace=False))
        out = b._swap(start, 1, d, to_shown)
        assert out[:1] == start[:1] and len(set(out)) == 7

        def spread(idx, d=d, to_shown=to_shown):
            return d[np.ix_(idx, idx)].sum() / 2 + to_shown[idx].sum()

        assert spread(out) >= spread(start) - 1e-9
        assert trial or spread(out) > spread(start)  # random starts leave room to improve


def test_offspring_vary_one_chromosome_and_transpose(canvas):
    """The pool holds offspring that vary a single chromosome of a parent, and wild ones with
    x and y exchanged; the user's locks still hold for all of them."""
    from assemblage import CHROMOSOMES

    seen: list = []
    b = Breeder(canvas, n=64, settings=FAST, seed=6)
    pop = b.start()
    original = b._maps

    def spy(genomes, chromosomes=CHROMOSOMES):
        seen.extend(genomes)
        return original(genomes, chromosomes)

    b._maps = spy
    b.next([0, 1], keep=[0], lock=["rotation"])
    parents = [pop[0], pop[1]]
    assert all(g["rotation"] in (p["rotation"] for p in parents) for g in seen)
    one = [g for g in seen if any(sum(g[c] != p[c] for c in CHROMOSOMES) == 1 for p in parents)]
    assert one, "no offspring varying one chromosome"
    assert any("transpose" in g.meta.get("operator", "") for g in seen)


def test_batched_sampling_equals_bilinear_bit_for_bit():
    from assemblage.breeder import sample_each
    from assemblage.sampling import Bilinear

    rng = np.random.default_rng(3)
    for n in (1, 2, 7, 48):
        u = rng.random((5, 300)).astype(np.float32)
        v = rng.random((5, 300)).astype(np.float32)
        u[0, :3], v[1, :3] = [0.0, 1.0, 0.5 / n], [1.0, 0.0, 1e-7]  # borders and centres
        grids = [rng.random((5, n, n)).astype(np.float32) for _ in range(2)]
        got = sample_each(n, u, v, *grids)
        for k in range(5):
            want = Bilinear((n, n), u[k], v[k]).sample(grids[0][k], grids[1][k])
            for g, w in zip(got, want, strict=True):
                assert np.array_equal(g[k], w)


def test_box_cells_of_many_rasters_equal_each_one_alone():
    from assemblage.breeder import _box_cells

    rng = np.random.default_rng(4)
    owner = np.sort(rng.integers(0, 4, 500))
    px, py = rng.uniform(-3, 40, 500), rng.uniform(-3, 30, 500)
    half = rng.uniform(0, 4, 500)
    many = _box_cells(px, py, half, 27, 36, owner, 5)
    assert many.shape == (5, 27, 36) and not many[4].any()  # the fifth holds no squares
    for k in range(5):
        mine = owner == k
        assert np.array_equal(many[k], _box_cells(px[mine], py[mine], half[mine], 27, 36))


@pytest.mark.parametrize("kind", ["image", "mesh"])
def test_features_of_many_candidates_equal_each_ones(canvas, kind):
    """Screening measures all candidates of a batch together and their features in one pass:
    the same as each alone (features up to the order of summation), whatever the batch."""
    from dataclasses import replace

    from assemblage import Genome, MeshCanvas
    from assemblage.breeder import phenotype_features

    if kind == "mesh":
        canvas = MeshCanvas.open(Path(__file__).parent / "data" / "meshes" / "hand_lowres.obj")
    rng = np.random.default_rng(8)
    genomes = [Genome.random(rng) for _ in range(12)] + [_grid_genome("0")]  # one places none
    together = Breeder(canvas, n=96, settings=FAST, seed=1)._screen(genomes)
    for g, c in zip(genomes, together, strict=True):
        alone = Breeder(canvas, n=96, settings=FAST, seed=1)._screen([g])[0]
        assert (alone.coverage, alone.objects) == (c.coverage, c.objects)
        assert np.array_equal(alone.raster, c.raster) and np.array_equal(alone.mix, c.mix)
        p = alone.measure
        o = replace(p.objects, colour=p.colours(p.objects), angle=p.angles([p]))
        want = phenotype_features(o, p.mask, p.weight, p.coverage, p.n)
        np.testing.assert_allclose(c.features, want, rtol=1e-9, atol=1e-6)
        assert c.measure is None  # the assembly is let go once measured
    assert together[-1].objects == 0 and not together[-1].raster.any()


def test_screening_maps_reused_for_inherited_chromosomes(canvas):
    """Trees screened before are not evaluated again, and their maps are the ones a fresh
    evaluation gives (read-only, so no later step can change them)."""
    from assemblage import Genome
    from assemblage.breeder import SHAPE
    from assemblage.genome import evaluate_genomes

    b = Breeder(canvas, n=96, settings=FAST, seed=1)
    rng = np.random.default_rng(9)
    first = [Genome.random(rng) for _ in range(4)]
    b._screen(first)  # rotation is evaluated only for features
    held = len(b._tree_maps)
    assert held == len({g.trees[c] for g in first for c in SHAPE})
    child = first[0].with_tree("size", first[1]["size"])  # nothing new to evaluate
    b._maps([child], SHAPE)
    assert len(b._tree_maps) == held
    maps = b._maps([child])[0]
    assert len(b._tree_maps) == held + 1  # its rotation now
    want = evaluate_genomes([child], canvas, FAST.screen_n, avg_window=b.screen_window)[0]
    for c in want:
        assert np.array_equal(maps[c], want[c]) and not maps[c].flags.writeable


def screened(raster, score):
    """A screened candidate of the raster, 500 objects of one kind, the model's score `score`."""
    from assemblage.breeder import Screened

    c = Screened(None, float(raster.mean()), 500, raster, None, np.eye(8)[0])
    c.set_features(np.array([score]))
    return c


def test_suggestions_are_not_the_kept_one_in_other_speckles(canvas, monkeypatch):
    """The model's favourites are spread by how they look: the kept one's density in other
    speckles (many differing cells, the same look) counts as close; another shape does not."""
    import assemblage.breeder as breeder_module

    rng = np.random.default_rng(12)
    cells = 64 * 64

    def speckles():
        return rng.random(cells) < 0.8

    shape = np.zeros((64, 64), bool)
    shape[:32] = True  # the top half covered, the bottom empty: another layout
    kept = screened(speckles(), 0.5)
    pool = [screened(speckles(), 1.0), screened(speckles(), 0.99), screened(shape.ravel(), 0.98)]
    pool += [screened(rng.random(cells) < 0.1, 0.1 - 0.01 * i) for i in range(8)]  # disliked
    b = Breeder(canvas, settings=replace(FAST, explore=2), seed=1)

    def model(features):
        return features[:, 0]

    chosen = b._spread(pool, 4, [kept], model)
    assert chosen[0] == 0 and 1 not in chosen[: b._suggested]  # no speckled copy suggested
    # by rank and spread alone (no FAR rule): the other shape before a speckled copy
    monkeypatch.setattr(breeder_module, "FAR", 0.0)
    chosen = b._spread(pool, 4, [kept], model)
    assert chosen[:2] == [0, 2]


def test_screening_maps_kept_within_their_bytes(canvas, monkeypatch):
    import assemblage.breeder as breeder
    from assemblage import Genome

    rng = np.random.default_rng(10)
    genomes = [Genome.random(rng) for _ in range(6)]
    want = [c.coverage for c in Breeder(canvas, n=96, settings=FAST, seed=1)._screen(genomes)]
    side = FAST.screen_n
    monkeypatch.setattr(breeder, "TREE_MAPS_BYTES", 7 * side * side * 4)
    b = Breeder(canvas, n=96, settings=FAST, seed=1)
    assert [c.coverage for c in b._screen(genomes)] == want  # a batch larger than the cache
    assert len(b._tree_maps) == 7


def test_offspring_never_focus_on_the_rotation_alone_while_screening(canvas, monkeypatch):
    """An offspring varying only its rotation keeps its parent's footprints and kinds, so
    screening would reject it as a near-duplicate: the focused offspring vary one chromosome
    that screening sees (the rotation still varies in the others)."""
    from assemblage import CHROMOSOMES

    free_sets: list[frozenset] = []
    original = Population.breed

    def spy(self, *args, **kw):
        free_sets.append(frozenset(CHROMOSOMES) - set(kw.get("lock") or ()))
        return original(self, *args, **kw)

    monkeypatch.setattr(Population, "breed", spy)
    b = Breeder(canvas, n=64, settings=FAST, seed=3)
    b.start()
    for _ in range(3):
        b.next([0, 1], keep=[0])
    focused = [f for f in free_sets if len(f) == 1]
    assert focused, "no focused offspring"
    assert frozenset({"rotation"}) not in focused
    assert any(len(f) == len(CHROMOSOMES) for f in free_sets)  # the rotation varies elsewhere

    # without screening nothing rejects them: the rotation may be the focus again
    free_sets.clear()
    b = Breeder(canvas, n=64, settings=replace(FAST, screen=False), seed=3)
    b.start()
    for _ in range(12):
        b.next([0, 1], keep=[0])
    assert frozenset({"rotation"}) in free_sets


def test_packed_raster_distances_equal_the_boolean_counts():
    from assemblage.breeder import Screened, _Stack

    rng = np.random.default_rng(5)
    for cells in (64 * 64, 100, 7):
        rasters = [rng.random(cells) < rng.uniform(0, 1) for _ in range(20)]
        stack = _Stack([Screened(None, 0.5, 9, r) for r in rasters[:3]], 4)
        for r in rasters[3:]:  # grows past its capacity
            stack.add(Screened(None, 0.5, 9, r))
        probe = rng.random(cells) < 0.5
        want = [np.count_nonzero(r != probe) for r in rasters]
        assert stack.differing(probe).tolist() == want
        assert len(stack) == 20


def test_suggestions_are_only_ones_the_model_prefers_to_the_kept(canvas):
    """A suggestion is a candidate the model expects to please more than the kept one: one it
    likes less never takes a suggested slot, however far from the shown ones it lies (it may
    still come in an exploration slot)."""
    rng = np.random.default_rng(8)
    cells = 64 * 64

    top = np.zeros((64, 64), bool)
    top[:32] = True
    kept = screened(top.ravel(), 0.5)
    a, b = top.copy(), top.copy()
    a[32:34] = True  # the kept one's layout, a little more of it: liked, close
    b[30:32] = False
    pool = [screened(a.ravel(), 1.0), screened(b.ravel(), 0.9), screened(~top.ravel(), 0.45)]
    pool += [screened(rng.random(cells) < 0.05, 0.05 - 0.001 * i) for i in range(6)]
    breeder = Breeder(canvas, settings=replace(FAST, explore=2), seed=1)
    chosen = breeder._spread(pool, 4, [kept], lambda f: f[:, 0])
    suggested = breeder._suggested
    assert chosen[0] == 0 and 1 <= suggested <= 2
    assert set(chosen[:suggested]) <= {0, 1}
    assert 2 in chosen[suggested:]  # the far one explores


def test_a_suggestion_that_adds_little_to_the_spread_explores_instead(canvas, monkeypatch):
    """After the model's very best, a favourite that is nearly a shown one (here the kept
    layout with some rows less) gives its slot to exploration; a liked one of another layout,
    as far from the shown as exploration would go, is suggested."""
    import assemblage.breeder as breeder_module

    rng = np.random.default_rng(9)
    cells = 64 * 64
    top = np.zeros((64, 64), bool)
    top[:32] = True
    left = np.zeros((64, 64), bool)
    left[:, :32] = True
    kept = screened(top.ravel(), 0.5)
    more, less = top.copy(), top.copy()
    more[32:40] = True
    less[24:32] = False
    pool = [screened(more.ravel(), 1.0), screened(less.ravel(), 0.95), screened(left.ravel(), 0.9)]
    pool += [screened(rng.random(cells) < 0.05, 0.05 - 0.001 * i) for i in range(6)]
    breeder = Breeder(canvas, settings=replace(FAST, explore=1), seed=1)
    chosen = breeder._spread(pool, 4, [kept], lambda f: f[:, 0])
    assert breeder._suggested == 2 and chosen[:2] == [0, 2]
    assert 1 not in chosen  # a near-copy of the kept one: neither suggested nor explored

    # without the rule (FAR 0) the near-copy is suggested, for its rank
    monkeypatch.setattr(breeder_module, "FAR", 0.0)
    chosen = breeder._spread(pool, 4, [kept], lambda f: f[:, 0])
    assert breeder._suggested == 3 and 1 in chosen[:3]


def test_map_cells_and_clipping_equal_the_two_dimensional_lookup():
    """The flat map lookups and the two-ufunc clip give what the row/column lookup with
    `np.clip` gave, at the borders (u, v of 0 and 1) and past them."""
    from assemblage.breeder import _clipped, _map_cells

    rng = np.random.default_rng(11)
    g = 16
    grid = rng.random((g, g))
    u = np.concatenate([rng.random(200), [0.0, 1.0, 0.0, 1.0, -0.1, 1.1]]).astype(np.float32)
    v = np.concatenate([rng.random(200), [0.0, 0.0, 1.0, 1.0, 1.2, -0.3]]).astype(np.float32)
    row = np.clip(((1.0 - v) * g).astype(np.int64), 0, g - 1)
    col = np.clip((u * g).astype(np.int64), 0, g - 1)
    assert np.array_equal(grid.reshape(-1).take(_map_cells(g, u, v)), grid[row, col])
    x = np.floor(rng.normal(5, 10, 300))
    assert np.array_equal(_clipped(x.copy(), 0, 9), np.clip(x, 0, 9).astype(np.int64))


def _record_measures(monkeypatch) -> list:
    """The genomes the Breeder measures from now on, in order (a list that fills)."""
    measured = []
    measure = Breeder._measure

    def recording(self, genomes, maps, **options):
        measured.extend(genomes)
        return measure(self, genomes, maps, **options)

    monkeypatch.setattr(Breeder, "_measure", recording)
    return measured


def test_a_copy_of_a_shown_ones_shape_is_dropped_unmeasured(canvas, monkeypatch):
    """A candidate whose footprint and kind chromosomes are a parent's (its rotation varied)
    is its parent's near-duplicate: counted as screened, rejected without being measured."""
    from assemblage.gp import mut_one

    b = Breeder(canvas, n=96, settings=FAST, seed=1)
    b.start()
    parent = b.population[0]
    copy = parent.with_tree("rotation", mut_one(parent["rotation"], rng=np.random.default_rng(1)))
    other = b.population[1].with_tree("rotation", parent["rotation"])
    measured = _record_measures(monkeypatch)
    reference = b._screen([parent], cached=True)
    batches = iter([[copy, other]])
    shown, report, _ = b._choose(lambda count: next(batches, []), reference, [], ranked=False)
    assert copy not in measured and other in measured
    assert report["screened"] == 2 and copy not in shown


def test_a_candidate_with_the_maps_of_one_met_before_is_dropped_unmeasured(canvas, monkeypatch):
    """Other trees with the same screening maps measure the same: a candidate whose maps are a
    shown one's (or an earlier candidate's) is counted as screened and dropped unmeasured."""
    from assemblage.gp import Tree

    b = Breeder(canvas, n=96, settings=FAST, seed=1)
    b.start()
    parent = b.population[0]

    def same_x(g, bound):  # min(x, bound) with x in [0, 1] once clipped: the same map
        return g.with_tree("x", Tree(["min", *g["x"].tokens, bound]))

    first, again = same_x(b.population[1], 1.5), same_x(b.population[1], 2.5)
    copy = same_x(parent, 1.5)
    measured = _record_measures(monkeypatch)
    reference = b._screen([parent], cached=True)
    batches = iter([[copy, first], [again]])
    shown, report, _ = b._choose(lambda count: next(batches, []), reference, [], ranked=False)
    assert copy not in measured and first in measured and again not in measured
    assert report["screened"] == 3 and copy not in shown and again not in shown


def test_a_batch_is_judged_as_one_candidate_after_another(canvas):
    """`_judge` gives each candidate of a batch `_viable`'s verdict against the stacked ones
    and the batch's earlier passes, with the coverage predicted as eager screening does."""
    from assemblage import Genome
    from assemblage.breeder import _Stack

    settings = replace(FAST, distinct=0.2)
    rng = np.random.default_rng(4)
    genomes = [Genome.random(rng) for _ in range(24)]
    genomes += [g.with_tree("rotation", genomes[0]["rotation"]) for g in genomes[1:4]]
    b = Breeder(canvas, n=96, settings=settings, seed=1)
    first = b._screen(genomes[:6])
    lazy = b._screen(genomes[6:], lazy=True, defer=True)
    assert all(c.halves is not None for c in lazy)  # every prediction waits for _judge
    stack = _Stack(first, 40)
    got = b._judge(lazy, stack)
    eager = Breeder(canvas, n=96, settings=settings, seed=1)._screen(genomes[6:])
    others = _Stack(first, 40)
    want = []
    for c in eager:
        want.append(b._viable(c, others))
        if want[-1]:
            others.add(c)
    assert got == want and 0 < sum(got) < len(got)
    for c, e, ok in zip(lazy, eager, got, strict=True):
        if ok:
            assert c.halves is None and c.coverage == e.coverage


def test_screening_without_a_near_duplicate_threshold(canvas):
    """With `distinct` 0 nothing is a near-duplicate (copies of the same maps pass too)."""
    b = Breeder(canvas, n=64, settings=replace(FAST, distinct=0.0), seed=2)
    b.start()
    pop = b.next([0, 1], keep=[0])
    assert len(pop) == 9 and b.report["viable"] >= 1


def test_stack_distances_equal_each_rows_measure():
    from assemblage.breeder import MIX, Screened, _Stack

    rng = np.random.default_rng(6)
    for cells in (64 * 64, 100, 7):
        rasters = rng.random((15, cells)) < rng.uniform(0, 1, (15, 1))
        mixes = rng.dirichlet(np.ones(8), 15)
        first = [Screened(None, 0.5, 9, r, mix=m) for r, m in zip(rasters, mixes, strict=True)]
        stack = _Stack(first, 15)
        probes, probe_mixes = rasters[[2, 3]] ^ (rng.random((2, cells)) < 0.1), mixes[[5, 6]]
        got = stack.distances(probes, probe_mixes)
        for row, p, m in zip(got, probes, probe_mixes, strict=True):
            want = stack.differing(p) / cells + MIX * 0.5 * np.abs(stack.mixes - m).sum(1)
            assert np.array_equal(row, want)


def _painted_squares(px, py, half, rows, cols):
    """The box raster painted square by square: cells whose centre lies in a square."""
    out = np.zeros((rows, cols), bool)
    cy, cx = np.arange(rows) + 0.5, np.arange(cols) + 0.5
    for x, y, h in zip(px, py, half, strict=True):
        out |= (np.abs(cy - y) <= h)[:, None] & (np.abs(cx - x) <= h)[None, :]
    return out


@pytest.mark.parametrize("count", [0, 1, 7, 300])
def test_box_cells_equal_squares_painted_one_by_one(count):
    """The summed-difference raster (one count of corners, sums in place) paints what a loop
    over the squares paints: at the borders, past them, with empty squares, none at all."""
    from assemblage.breeder import _box_cells

    rng = np.random.default_rng(count)
    rows, cols = 23, 31
    px, py = rng.uniform(-4, cols + 4, count), rng.uniform(-4, rows + 4, count)
    half = rng.uniform(0, 3, count) * (rng.random(count) < 0.8)  # some empty
    px[: count // 4] = np.round(px[: count // 4]) + 0.5  # edges on cell centres
    half[: count // 8] = 0.5
    got = _box_cells(px.copy(), py.copy(), half.copy(), rows, cols)
    assert got.dtype == bool and np.array_equal(got, _painted_squares(px, py, half, rows, cols))


@pytest.mark.parametrize("mesh", [False, True])
def test_lazy_coverage_prediction_equals_the_eager_one(canvas, mesh):
    """Screening predicts the coverage at the previews' n only for candidates that may pass;
    the others keep their coverage at screen_n (never below the prediction) and fail whatever
    it says, and get the same prediction as eager screening when it is asked for."""
    from assemblage import Genome, MeshCanvas

    if mesh:
        canvas = MeshCanvas.open(
            Path(__file__).parent / "data" / "meshes" / "hand_lowres.obj", placement="uv"
        )
    settings = BreedingSettings(min_coverage=0.15)
    rng = np.random.default_rng(11)
    genomes = [Genome.random(rng) for _ in range(40)]
    eager = Breeder(canvas, n=128, settings=settings, seed=1)._screen(genomes)
    b = Breeder(canvas, n=128, settings=settings, seed=1)
    lazy = b._screen(genomes, lazy=True)
    pending = [c for c in lazy if c.halves is not None]
    assert 0 < len(pending) < len(lazy)
    least = settings.min_coverage * 1.25
    for c, e in zip(lazy, eager, strict=True):
        if c.halves is None:
            assert c.coverage == e.coverage
        else:
            assert c.coverage >= e.coverage
            assert c.coverage < least or c.objects < settings.min_objects
            assert not b._viable(c, [])
    b._predict(pending[:2])
    assert all(c.halves is None for c in pending[:2]) and pending[2].halves is not None
    b._fill_features(lazy)  # the coverage is a feature: predicted first
    assert [c.coverage for c in lazy] == [e.coverage for e in eager]
    assert all(c.halves is None for c in lazy)
    b._fill_features(eager)
    assert all(np.array_equal(c.features, e.features) for c, e in zip(lazy, eager, strict=True))


def test_object_colours_as_assemble_gives_them():
    """A fixed kind's library colour, else the canvas colour, else (NaN, or a mesh without
    colours: None) the kind's palette colour; the result a fresh array."""
    from assemblage.assemble import kind_palette
    from assemblage.breeder import _object_colours
    from assemblage.library import primitive

    library = ObjectLibrary([primitive("cube"), primitive("sphere", colour=(0.9, 0.1, 0.2))])
    rng = np.random.default_rng(2)
    kind = rng.integers(0, 2, 200)
    rgb = rng.random((200, 3), dtype=np.float32)
    rgb[rng.random(200) < 0.3] = np.nan
    want = rgb.copy()
    want[kind == 1] = np.float32([0.9, 0.1, 0.2])
    gone = np.isnan(want[:, 0])
    want[gone] = kind_palette(2)[kind[gone]]
    got = _object_colours(library, kind, rgb)
    assert got.dtype == np.float32 and np.array_equal(got, want)
    assert got is not rgb and np.isnan(rgb).any()  # the canvas colours untouched
    palette = np.where(kind[:, None] == 1, np.float32([0.9, 0.1, 0.2]), kind_palette(2)[kind])
    assert np.array_equal(_object_colours(library, kind, None), palette)
    assert np.array_equal(_object_colours(library, kind, np.full((200, 3), np.nan)), palette)
    assert _object_colours(library, kind[:0], None).shape == (0, 3)


@pytest.mark.parametrize("mesh", [False, True])
def test_screened_objects_equal_sampling_every_point_then_dropping(canvas, mesh):
    """Screening samples the types only where a size places an object (inside a mesh's
    layout): the same objects as sampling every point and dropping the empty ones."""
    from assemblage import Genome, MeshCanvas
    from assemblage.breeder import _map_cells, sample_each

    if mesh:
        canvas = MeshCanvas.open(
            Path(__file__).parent / "data" / "meshes" / "hand_lowres.obj", placement="uv"
        )
    b = Breeder(canvas, n=128, seed=1)
    rng = np.random.default_rng(3)
    genomes = [Genome.random(rng) for _ in range(12)]
    maps = b._maps(genomes, ("x", "y", "size", "type"))
    got = b._objects(maps)
    n = maps[0]["x"].shape[0]
    u = np.stack([m["x"] for m in maps]).reshape(12, -1)
    v = np.stack([m["y"] for m in maps]).reshape(12, -1)
    s, t = sample_each(n, u, v, *(np.stack([m[c] for m in maps]) for c in ("size", "type")))
    keep = s > 0
    if mesh:
        grid = b._lookups()["stretch"]
        keep &= grid.reshape(-1).take(_map_cells(grid.shape[0], u, v)) > 0
    assert np.array_equal(got.counts, keep.sum(1)) and 0 < len(got) < keep.size
    assert np.array_equal(got.u, u[keep]) and np.array_equal(got.v, v[keep])
    kind = np.minimum((t[keep] * np.float32(3)).astype(np.int32), 2)
    assert np.array_equal(got.kind, kind)
    assert np.array_equal(got.owner, np.repeat(np.arange(12), keep.sum(1)))
