"""A breeding run over one canvas and library: viable, diverse generations and a learnt taste.

A `Breeder` owns the tree of generations of one run. Each step breeds many candidates from the
person's choices (the paper's operators, `Population.breed`), screens them on a cheap
low-resolution assembly (enough coverage and objects, no near-duplicate of a parent, a kept
individual or another candidate, by footprints and kinds), and shows the nine that spread out
most over the pool (farthest-point on their footprint rasters, refined by swaps). The pool
mixes three kinds of offspring: varied in every chromosome, in one chromosome only (a change of
one aspect a person can judge; never the rotation alone while screening, which would reject it
as its parent's footprints and kinds), and wild ones (stronger variation, with x and y
exchanged), for the exploration slots. Once the person has picked in a few generations, a small
preference model fitted to the picks (chosen vs shown-but-not-chosen) ranks the pool, and those
it expects to please more than the best kept one are shown beside at least `explore`
exploration slots ("suggest"), spread by the coverage of small blocks (what a person sees of a
density) so that they are not the kept one in other speckles.

Screening is the Breeder's cost: all candidates of a batch are measured together (one pass over
all their objects, one stack of rasters, each point's bilinear weights computed once for its
size, type and rotation) and judged together (their near-duplicate distances in two passes),
the maps of chromosomes met before (offspring inherit most of theirs) are not evaluated again, a
candidate whose maps equal those of one met before (other trees, the same values) is not
measured, the types only where a size places an object, the coverage at the previews' n
predicted only for candidates that may still pass (not near-duplicates), and what only the
features need (rotations, colours) is looked up for the candidates whose features are asked
for. Candidates' trees are grown through `gp.generate.FastGenerator` (NumPy's scalar draws
without its per-call overhead). The saving pays for a pool of four viable candidates per slot.

Everything is driven by seeded generators and bounded by candidate counts, never by time, so the
same seed gives the same generation on any machine. With `BreedingSettings.paper()` a Breeder is
exactly the paper's scheme: `start()` is `Population.random(size, seed=s)` and `next(...,
seed=t)` is `population.breed(..., seed=t)`, bit for bit.
"""

from __future__ import annotations

import weakref
from collections import OrderedDict
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import cached_property

import numpy as np
from scipy.linalg import cho_factor, cho_solve

from assemblage.assemble import SIZE_MAX_CELLS
from assemblage.canvas.base import CanvasInfo
from assemblage.errors import EvolutionError
from assemblage.evolution import DEFAULT_SIZE, BreedingSettings, Population
from assemblage.footprint import canvas_rectangle, footprint_raster
from assemblage.genome import CHROMOSOMES, Genome, domain_for
from assemblage.gp.evaluate import evaluate
from assemblage.gp.generate import fast
from assemblage.library import ObjectLibrary
from assemblage.sampling import corner_weights, lerp

FORMAT = "assemblage-breeder/1"
#: Side of the footprint raster that screening, diversity and features use (cells).
RASTER = 64
#: Screening asks this multiple of `min_coverage` of the coverage it predicts at the previews'
#: n (`predict_coverage`): the box raster it measures on errs by about a fifth either way.
MARGIN = 1.25
#: Screening stops once the pool holds this many viable candidates per shown slot (or the
#: pool is full, or the candidate budget is spent): a count, so a seed replays exactly. Four
#: per slot spread the nine further than three (the farthest of more candidates lie farther
#: out), paid for by cheaper candidates.
ENOUGH = 4
#: Generation 0 may screen this multiple of `BreedingSettings.candidates`.
START = 4
#: Side of the map of UV stretch that mesh screening looks objects up in (cells).
STRETCH = 256
#: Weight of the spread among the model's best (rank 0–1 plus SPREAD × distance to the nearest
#: shown one, counted in full from SPREAD_AT share of differing cells).
SPREAD = 0.3
SPREAD_AT = 0.25
#: Suggestions come from the model's FAVOURITES × (its slots) best candidates (of those it
#: prefers to the kept ones), its very best first.
FAVOURITES = 2
#: After the model's very best, a suggestion must add at least FAR × what the farthest
#: exploration pick would add to the spread of the shown (sum of look distances); the slots no
#: favourite can fill so explore.
FAR = 0.8
#: Rounds of single swaps (per shown slot) that refine the exploration slots (`_swap`).
SWAPS = 2
#: Strength added per consecutive generation in which the person liked only individuals kept
#: from before (nothing new pleased: vary more), up to wild.
STALL_STEP = 0.1
#: Strength added for the wild third of the offspring (`Breeder.next`).
WILD = 0.4
#: Shares of a batch of offspring that vary one chromosome only (focused) and wildly (bold);
#: the rest vary every chromosome at the step's strength.
FOCUSED = 1 / 3
BOLD = 1 / 3
#: Share of the wild offspring whose x and y chromosomes trade places (`_transposed`): all of
#: them (half did): a wild one laid out across instead of down spreads the exploration slots
#: further, and costs no more trees to evaluate than one left as it was.
TRANSPOSE = 1.0
#: Generations whose screenings `Breeder` keeps (parents and kept ones are not measured again).
CACHED = 3
#: The chromosomes screening reads for coverage, footprints and kinds (rotation: features only).
SHAPE = ("x", "y", "size", "type")
#: Bytes of chromosome maps at `screen_n` that `Breeder` keeps (offspring inherit most of their
#: trees unchanged): 32 MiB, ~3600 trees at `screen_n` 48.
TREE_MAPS_BYTES = 32 * 2**20
#: Largest number of library kinds the type-mix features distinguish.
KINDS = 8
#: Weight of the kind mix in how different two candidates look (`look_distances`): all
#: cubes against all spheres counts as this share of differing footprint cells.
MIX = 0.25
#: Side of the blocks (raster cells) whose coverage `look_distances(blocks=True)` compares: two
#: rasters of the same density in other speckles differ in many cells, yet look alike.
BLOCK = 4
#: Names of the phenotype features, in the order of `Screened.features`.
FEATURES: tuple[str, ...] = (
    "coverage",
    "objects",
    "unevenness",
    "row_spread",
    "column_spread",
    "edges",
    *(f"block_{i}{j}" for i in range(3) for j in range(3)),
    *(f"kind_{k}" for k in range(KINDS)),
    "kind_entropy",
    "rotation_order",
    "size_mean",
    "size_spread",
    "red",
    "green",
    "blue",
    "brightness_spread",
)


def strength_settings(settings: BreedingSettings) -> BreedingSettings:
    """The variation settings a step uses: `strength` mapped to crossover, mutation and the
    depth of mutation subtrees (gentle 0: pc 0.1, pm 0.005, depth 2; 0.5: pc 0.4, pm ≈ 0.032,
    depth 4; wild 1: pc 0.7, pm 0.2, depth 6); unchanged when `strength` is None."""
    s = settings.strength
    if s is None:
        return settings
    depth = min(2 + int(round(4 * s)), settings.config.max_depth)
    return replace(
        settings,
        crossover=0.1 + 0.6 * s,
        mutation=0.005 * 40.0**s,
        config=replace(settings.config, mutation_depth=depth),
    )


@dataclass(frozen=True)
class Screened:
    """A candidate seen on the low-resolution assembly.

    raster : (RASTER², ) bool — its footprint cells (UV space on a mesh).
    features : (len(FEATURES),) float64 — its phenotype features, computed on first use (most
        rejected candidates never need them).
    mix : (KINDS,) float64 — share of its objects of each library kind (what a person sees of
        the type chromosome, which the footprints barely show), or None.
    blocks : ((RASTER / BLOCK)², ) float32 — covered share of each BLOCK × BLOCK block of the
        raster (computed from it when None).
    halves : the maps every other entry that the coverage predicted at the previews' n is
        measured on, while that prediction is pending (`Breeder._predict`); `coverage` is
        meanwhile the coverage at `screen_n`, which the prediction never exceeds.
    """

    genome: Genome
    coverage: float
    objects: int
    raster: np.ndarray = field(repr=False)
    measure: Callable[[], np.ndarray] | None = field(default=None, repr=False, compare=False)
    mix: np.ndarray | None = field(default=None, repr=False, compare=False)
    blocks: np.ndarray | None = field(default=None, repr=False, compare=False)
    halves: dict | None = field(default=None, repr=False, compare=False)

    @cached_property
    def features(self) -> np.ndarray:
        f = self.measure()
        object.__setattr__(self, "measure", None)  # let the assembly go
        return f

    @property
    def measured(self) -> bool:
        """Whether its features are computed (`features` is set)."""
        return "features" in self.__dict__

    def set_features(self, f: np.ndarray) -> None:
        """Set the features computed elsewhere (`Breeder._fill_features`, for many at once)."""
        self.__dict__["features"] = f
        object.__setattr__(self, "measure", None)


@dataclass(frozen=True)
class _Pending:
    """What a screened candidate's features are computed from, when first needed: its objects
    (assembly `index` of its batch's; their colours and angles are looked up then:
    `colours(objects)`, `angles(pendings)`)."""

    genome: Genome
    batch: _Objects
    index: int
    mask: np.ndarray
    weight: np.ndarray
    coverage: float
    n: int
    colours: Callable
    angles: Callable

    @cached_property
    def objects(self) -> _Objects:
        """Its own objects, cut from its batch's when first asked for."""
        return self.batch.part(self.index)

    def __call__(self) -> np.ndarray:
        return _features_of([self])[0]


@dataclass
class Node:
    """One generation of the history tree.

    parent : index of the generation it was bred from (None for a generation 0).
    picks : the choices that made it from the parent: select, keep, lock, replicate.
    features : (size, len(FEATURES)) float64 of its individuals, or None (paper mode).
    report : screening's account: screened, viable, shown_viable, short (fewer viable than
        shown), learnt (whether the preference model ranked the pool), suggested (slots it filled).
    """

    population: Population
    parent: int | None = None
    picks: dict | None = None
    features: np.ndarray | None = None
    report: dict = field(default_factory=dict)
    children: list[int] = field(default_factory=list)


class Breeder:
    """A breeding run over one canvas and library.

    Parameters
    ----------
    canvas : the input the genomes are assembled on (image or mesh canvas).
    library : the object library (default cube, sphere, pyramid).
    n : grid size of the full assembly (the previews); screening uses `settings.screen_n`.
    settings : variation, screening, pool and learning (`BreedingSettings.paper()`: the paper).
    seed : seed of the run: generation 0, and every step given no seed of its own.
    size : individuals per generation (the paper's nine).
    size_max, avg_window : the assembly settings the previews use (`assemble`'s largest object
        in grid cells, `Genome.evaluate`'s `avg` window in grid cells at `n`); screening
        assembles with them (the window scaled to `screen_n`), so it judges what is shown.
    """

    def __init__(
        self,
        canvas,
        library: ObjectLibrary | None = None,
        n: int = 128,
        settings: BreedingSettings | None = None,
        seed: int | None = 1,
        *,
        size: int = DEFAULT_SIZE,
        size_max: float = SIZE_MAX_CELLS,
        avg_window: int = 5,
    ):
        from assemblage.evolution import new_seed

        self.canvas = canvas
        self.library = library if library is not None else ObjectLibrary.default()
        self.n = int(n)
        self.settings = settings if settings is not None else BreedingSettings()
        self.seed = new_seed() if seed is None else int(seed)
        self.size = int(size)
        if self.size < 1:
            raise EvolutionError(f"population size must be at least 1, got {size}")
        if not (isinstance(size_max, (int, float)) and 0 < size_max < float("inf")):
            raise EvolutionError(
                f"size_max must be a positive number of grid cells, got {size_max!r}"
            )
        if isinstance(avg_window, bool) or int(avg_window) != avg_window or avg_window < 1:
            raise EvolutionError(f"avg_window must be a whole number ≥ 1, got {avg_window!r}")
        self.size_max = float(size_max)
        self.avg_window = int(avg_window)
        self.nodes: list[Node] = []
        self._look: dict | None = None
        self._cache: dict[Genome, Screened] = {}
        self._tree_maps: OrderedDict[tuple, np.ndarray] = OrderedDict()
        self._halves: np.ndarray | None = None
        self._suggested = 0
        self.current: int | None = None

    # -- the tree ----------------------------------------------------------------------------
    @property
    def history(self) -> list[Node]:
        """The tree of generations, in the order they were made (`Node.parent` links them)."""
        return list(self.nodes)

    @property
    def population(self) -> Population:
        """The current generation."""
        if self.current is None:
            raise EvolutionError("the breeding run has not started (call start())")
        return self.nodes[self.current].population

    @property
    def report(self) -> dict:
        """Screening's account of the current generation (see `Node.report`)."""
        return dict(self.nodes[self.current].report) if self.current is not None else {}

    def branch(self, generation: int) -> Population:
        """Continue from an earlier generation (an index into `history`); returns it."""
        k = int(generation)
        if not 0 <= k < len(self.nodes):
            raise EvolutionError(f"no generation {k} in the history (0–{len(self.nodes) - 1})")
        self.current = k
        return self.nodes[k].population

    def adopt(self, population: Population, *, parent: int | None = None, picks=None) -> int:
        """Add an existing generation (an old session's, a population folder) to the history and
        make it current; its features are computed when screening is on. Returns its index."""
        features = None
        if self._screening:
            seen = self._screen(list(population))
            self._fill_features(seen)
            features = np.stack([s.features for s in seen])
        return self._add(Node(population, parent, _picks_doc(picks), features))

    # -- steps -------------------------------------------------------------------------------
    def start(self) -> Population:
        """Generation 0: random genomes, screened and spread out (paper: `Population.random`)."""
        s = self.settings
        if s.is_paper:
            pop = Population.random(self.size, seed=self.seed, settings=s)
            return self.nodes[self._add(Node(pop))].population
        rng = fast(np.random.default_rng(self.seed))  # local: drawn from through it only
        seen: set[Genome] = set()

        def batch(count: int) -> list[Genome]:
            out = []
            for _ in range(count * 20):
                if len(out) == count:
                    break
                g = Genome.random(rng, config=s.config)
                if g not in seen:
                    seen.add(g)
                    out.append(g)
            return out

        # random genomes pass far more rarely than offspring (on a thin mesh a few in a hundred):
        # generation 0, made once per run, may screen START times the candidates
        shown, report, features = self._choose(
            batch, [], [], ranked=False, budget=START * s.candidates
        )
        genomes = [
            g.with_meta(operator="random", parents=[], generation=0, seed=self.seed) for g in shown
        ]
        pop = Population(tuple(genomes), 0, self.seed, s)
        node = Node(pop, None, None, np.stack(features) if features else None, report)
        return self.nodes[self._add(node)].population

    def next(
        self,
        select: Sequence[int] | object = (),
        *,
        keep: Sequence[int] = (),
        lock: Sequence[str] = (),
        replicate: tuple[int, str] | None = None,
        seed: int | None = None,
    ) -> Population:
        """The next generation from the person's choices (as `Population.breed`).

        `select` may also be a Selection-like object with `.parents`, `.keep`, `.locked` and
        `.replicate`. Without a seed, one is derived from the run's seed and the history, so a
        run replays exactly.
        """
        if hasattr(select, "parents"):
            sel = select
            select = list(sel.parents)
            keep = list(getattr(sel, "keep", keep) or ())
            lock = list(getattr(sel, "locked", lock) or ())
            replicate = getattr(sel, "replicate", replicate)
        parent = self.population
        if seed is None:
            seed = int(np.random.default_rng([self.seed, len(self.nodes)]).integers(2**63))
        seed = int(seed)
        picks = {
            "select": [int(i) for i in select],
            "keep": [int(i) for i in keep],
            "lock": list(lock),
            "replicate": None if replicate is None else [int(replicate[0]), str(replicate[1])],
        }
        s = self.settings
        if s.is_paper:
            pop = parent.breed(
                select, keep=keep, lock=lock, replicate=replicate, seed=seed, settings=s
            )
            return self.nodes[self._add(Node(pop, self.current, picks))].population

        stalled = self._stalled(picks)
        level = None if s.strength is None else min(1.0, s.strength + STALL_STEP * stalled)
        vary = strength_settings(s if level is None else replace(s, strength=level))
        # the wild third of the offspring (for the exploration slots to spread over)
        wild = (
            None
            if level is None
            else strength_settings(replace(s, strength=min(1.0, level + WILD)))
        )
        # The first call checks the choices (and raises their errors) before any screening.
        first = parent.breed(
            select, keep=keep, lock=lock, replicate=replicate, seed=seed, settings=vary
        )
        kept = [g for g in first if g.meta.get("operator") == "keep"]
        room = self.size - len(kept)
        rng = np.random.default_rng(seed)
        seen = set(parent.individuals)
        pending = [g for g in first if g.meta.get("operator") != "keep"]

        free = [c for c in CHROMOSOMES if c not in set(lock)]
        swap_xy = "x" in free and "y" in free and replicate is None
        if replicate is not None or len(free) < 2 or not select:
            free = []  # replication or a single free chromosome: nothing to focus on
        # Focus only on chromosomes screening sees: an offspring that varies the rotation alone
        # has its parent's footprints and kinds, a near-duplicate screening always rejects (a
        # wasted breeding and measurement). Rotations still vary in the other offspring.
        focusable = [c for c in free if c in SHAPE] if s.screen and s.distinct > 0 else free

        def offspring(count: int, focus: str | None, settings=vary) -> list[Genome]:
            more = parent.breed(
                select,
                keep=keep,
                lock=list(lock) + [c for c in free if c != focus] if focus else lock,
                replicate=replicate,
                seed=int(rng.integers(2**63)),
                size=len(kept) + max(count, 1),
                settings=settings,
            )
            return [g for g in more if g.meta.get("operator") != "keep"]

        def batch(count: int) -> list[Genome]:
            out = []
            nonlocal pending
            for _ in range(20):
                while pending and len(out) < count:
                    g = pending.pop(0)
                    if g not in seen:
                        seen.add(g)
                        out.append(g)
                if len(out) == count:
                    break
                need = count - len(out)
                # a third varies every chromosome at once; a third only one (drawn per call):
                # an offspring that changes one aspect (the kinds, the sizes, the layout) and
                # keeps the rest is what a person can judge and the model learn from; a third
                # varies wildly (WILD stronger), for the exploration slots to spread over
                focused = int(need * FOCUSED) if focusable else 0
                bold = int(need * BOLD) if wild is not None else 0
                try:
                    pending = offspring(need - focused - bold, None)
                except EvolutionError:
                    break
                try:  # one chromosome alone may not make enough distinct ones: no matter
                    if focused:
                        focus = focusable[int(rng.integers(len(focusable)))]
                        pending += offspring(focused, focus)
                    if bold:
                        pending += [
                            _transposed(g) if swap_xy and rng.random() < TRANSPOSE else g
                            for g in offspring(bold, None, wild)
                        ]
                except EvolutionError:
                    pass
            return out

        parents = [parent.individuals[i] for i in dict.fromkeys(picks["select"])]
        kept_seen = self._screen(kept, cached=True)
        shown, report, features = self._choose(
            batch,
            self._screen(parents, cached=True) + kept_seen,
            kept_seen,
            ranked=True,
            room=room,
        )
        report["stalled"] = stalled
        if s.strength is not None:
            report["strength"] = round(float(min(1.0, s.strength + STALL_STEP * stalled)), 6)
        genomes = [g.with_meta(generation=parent.generation + 1, seed=seed) for g in kept + shown]
        pop = Population(tuple(genomes), parent.generation + 1, seed, s)
        all_features = np.stack([c.features for c in kept_seen] + list(features))
        node = Node(pop, self.current, picks, all_features, report)
        return self.nodes[self._add(node)].population

    def _stalled(self, picks: dict) -> int:
        """Consecutive steps, ending with this one (`picks` on the current generation), in which
        every individual the person liked (kept, else selected) was one kept from before."""
        count, node, step = 0, self.current, picks
        while node is not None and step:
            pop = self.nodes[node].population
            liked = step.get("keep") or step.get("select") or []
            liked = [i for i in liked if 0 <= i < len(pop)]
            if not liked or any(pop[i].meta.get("operator") != "keep" for i in liked):
                break
            count += 1
            step, node = self.nodes[node].picks, self.nodes[node].parent
        return count

    # -- screening, pool, choice -------------------------------------------------------------
    @property
    def _screening(self) -> bool:
        s = self.settings
        return s.screen or s.pool > 0 or s.learning

    def _choose(
        self,
        batch,
        reference,
        shown_already,
        *,
        ranked: bool,
        room: int | None = None,
        budget: int | None = None,
    ):
        """Screen candidates from `batch(count)` until the pool is full or the candidate budget
        is spent; choose `room` of them. Returns (genomes, report, features of the chosen)."""
        s = self.settings
        room = self.size if room is None else room
        budget = s.candidates if budget is None else budget
        # everything kept: nothing to screen; else stop early once enough passed (adaptive)
        want = max(min(s.pool, int(ENOUGH * room)), room) if room > 0 else 0
        pool: list[Screened] = []
        rejected: list[Screened] = []
        screened = 0
        others = _Stack(list(reference), len(reference) + budget)
        # A candidate with the shape chromosomes of one met already has its footprints and
        # kinds: a near-duplicate, dropped unmeasured (an offspring whose variation fell in its
        # rotation, or whose crossover exchanged equal subtrees)
        copies = s.screen and s.distinct > 0
        shapes = {_shape_of(c.genome) for c in reference if c.genome is not None}
        # Other trees may give the same maps (a mutation under a branch that never wins, an
        # equivalent expression): the same maps measure the same, so a candidate whose maps
        # are those of one met before (shown, or screened in this step) fails as that one
        # did or is its exact copy: dropped unmeasured too
        met = _MapsMet()
        if copies:
            known = [c.genome for c in reference if c.genome is not None]
            for maps in self._maps(known, SHAPE) if known else []:
                met.add(maps)
        while len(pool) < want and screened < budget:
            genomes = batch(min(max(want - len(pool), room, 9), budget - screened))
            if not genomes:
                break
            screened += len(genomes)
            if copies:
                genomes = [g for g in genomes if _shape_of(g) not in shapes]
            if not genomes:
                continue
            maps = self._maps(genomes, SHAPE)
            if copies:
                fresh = [met.add(m) for m in maps]
                genomes = [g for g, f in zip(genomes, fresh, strict=True) if f]
                maps = [m for m, f in zip(maps, fresh, strict=True) if f]
                if not genomes:
                    continue
            screened_now = self._measure(genomes, maps, lazy=True, defer=s.screen)
            passed = self._judge(screened_now, others) if s.screen else None
            for i, c in enumerate(screened_now):
                if passed is not None and not passed[i]:
                    rejected.append(c)
                else:
                    pool.append(c)
                    others.add(c)
                    shapes.add(_shape_of(c.genome))
        viable = len(pool)
        if viable < room:  # too few pass: the best of the rest, most covering first
            self._predict(rejected)
            rejected.sort(
                key=lambda c: (
                    -min(c.coverage / max(s.min_coverage * MARGIN, 1e-9), 1.0),
                    -c.objects,
                )
            )
            pool += rejected[: room - viable]
        model = self._model() if (ranked and s.learning) else None
        chosen = self._spread(pool, room, shown_already, model)
        report = {
            "screened": screened,
            "viable": viable,
            "shown_viable": sum(1 for i in chosen if i < viable) if s.screen else len(chosen),
            "short": bool(s.screen and viable < room),
            "learnt": model is not None,
            "suggested": self._suggested,
        }
        picked = [pool[i] for i in chosen]
        self._fill_features(picked + list(shown_already))
        self._remember(picked + list(shown_already))
        return [c.genome for c in picked], report, [c.features for c in picked]

    def _remember(self, shown: list[Screened]) -> None:
        """Keep the screenings of a generation's individuals for the next steps (`_screen`'s
        cache), those of the last CACHED generations."""
        self._predict(shown)
        for c in shown:  # the newest last: the oldest go first
            self._cache.pop(c.genome, None)
            self._cache[c.genome] = c
        while len(self._cache) > CACHED * self.size:
            del self._cache[next(iter(self._cache))]

    def _judge(self, batch: list[Screened], others: _Stack) -> list[bool]:
        """Which of a batch pass screening, in order (`_viable` of each against `others` and
        the batch's candidates before it that passed, as one step after another would judge
        them), with the near-duplicate distances of the whole batch computed at once."""
        s = self.settings
        least = s.min_coverage * MARGIN
        out = [False] * len(batch)
        # a coverage not yet predicted is never below the prediction: those below `least`
        # fail whatever it says
        idx = [j for j, c in enumerate(batch) if c.coverage >= least and c.objects >= s.min_objects]
        if not idx:
            return out
        close = s.distinct > 0
        rasters = np.stack([batch[j].raster for j in idx])
        mixes = np.stack([_mix_of(batch[j]) for j in idx])
        start = (
            others.distances(rasters, mixes).min(1) < s.distinct
            if close and len(others)
            else np.zeros(len(idx), bool)
        )
        # those left unpredicted that may pass after all: predicted now, judged on it
        self._predict([batch[j] for j, near in zip(idx, start, strict=True) if not near])
        among = (
            _Stack([batch[j] for j in idx], len(idx)).distances(rasters, mixes) if close else None
        )
        passed: list[int] = []
        for a, j in enumerate(idx):
            c = batch[j]
            if start[a] or c.coverage < least:
                continue
            if among is not None and passed and (among[a, passed] < s.distinct).any():
                continue
            passed.append(a)
            out[j] = True
        return out

    def _viable(self, c: Screened, others: _Stack | Sequence[Screened]) -> bool:
        s = self.settings
        if not isinstance(others, _Stack):
            others = _Stack(list(others), len(others))
        if c.coverage < s.min_coverage * MARGIN or c.objects < s.min_objects:
            return False
        if len(others):  # share of differing cells, counted on packed bits (no float matmul)
            d = others.differing(c.raster) / c.raster.size
            if c.mix is not None:
                d = d + MIX * 0.5 * np.abs(others.mixes - c.mix).sum(1)
            if (d < s.distinct).any():
                return False
        return True

    def _spread(self, pool: list[Screened], room: int, shown: list[Screened], model):
        """Indices of `room` pool members: the model's suggestions first (only candidates it
        expects to please more than the best kept one, at most all but `explore` slots, each
        after its very best adding at least FAR × what the farthest exploration pick would add
        to the spread), then farthest-point over the footprints from everything shown so far,
        refined by swaps (`_swap`). Near-duplicates of a shown one (by `look_distances`:
        footprints and kinds) come last. The number of suggestions is left in `_suggested`."""
        self._suggested = 0
        if room <= 0 or not pool:
            return []
        if self.settings.pool == 0:
            return list(range(min(room, len(pool))))
        # spread and near-duplicates by how they look: footprints and kinds
        d = look_distances(pool, pool)
        chosen: list[int] = []
        to_shown = None
        if shown:
            to_shown = look_distances(pool, shown)
            near, total = to_shown.min(1), to_shown.sum(1)
        else:
            near, total = np.full(len(pool), np.inf), np.zeros(len(pool))
        if model is not None:
            # The model's favourites, spread (maximal marginal relevance): each weighs its rank
            # against its distance from the nearest shown one by blocks (the model's favourites
            # are often the kept one in other speckles, which differ in many cells and look the
            # same). The favourites resemble each other and the parents' offspring, so after
            # the very best a suggestion must also add FAR of what the farthest exploration
            # pick would add to the spread: a slot none fills explores
            exploit = min(max(0, room - self.settings.explore), len(pool))
            seen = look_distances(pool, pool, blocks=True)
            like = (
                look_distances(pool, shown, blocks=True).min(1)
                if shown
                else np.full(len(pool), np.inf)
            )
            self._fill_features(list(pool) + list(shown))
            scores = model(np.stack([c.features for c in pool]))
            liked = np.ones(len(pool), bool)
            if shown:
                # suggest only what the model expects to please more than the kept ones (it
                # ranks them against the pool): the rest of the slots explore
                best_kept = float(model(np.stack([c.features for c in shown])).max())
                liked = scores > best_kept
            order = np.argsort(-scores, kind="stable")
            rank = np.zeros(len(pool))
            rank[order] = np.arange(len(pool), 0, -1) / len(pool)  # 1 best … 1/len worst
            # the FAVOURITES × slots best liked ones, near-duplicates of a shown one last
            close = (near < 2 * self.settings.distinct) | (like < self.settings.distinct)
            favourites = [i for i in order if liked[i] and not close[i]]
            favourites += [i for i in order if liked[i] and close[i]]
            allowed = np.zeros(len(pool), bool)
            allowed[favourites[: FAVOURITES * exploit]] = True
            while len(chosen) < exploit:
                dup = (near < 2 * self.settings.distinct) | (like < self.settings.distinct)
                value = rank + SPREAD * np.minimum(like / SPREAD_AT, 1.0) - 10.0 * dup
                value[~allowed] = -np.inf
                value[chosen] = -np.inf
                if chosen:
                    farthest = np.where(dup, -np.inf, total)
                    farthest[chosen] = -np.inf
                    value[total < FAR * farthest.max()] = -np.inf
                i = int(np.argmax(value))
                if not np.isfinite(value[i]):
                    break
                chosen.append(i)
                near, total = np.minimum(near, d[i]), total + d[i]
                like = np.minimum(like, seen[i])
        elif not shown:
            total = d.mean(1)  # the first: the one farthest from the pool as a whole
        # farthest-point on the rasters for the mean pairwise distance the previews are judged
        # by (sum of distances to all shown), near-duplicates of a shown one last; coverage
        # breaks ties (a black preview is far from the covered ones only by its coverage)
        cover = np.array([c.coverage for c in pool])
        fixed = len(chosen)
        while len(chosen) < min(room, len(pool)):
            score = total + 1e-3 * cover - 10.0 * (near < 2 * self.settings.distinct)
            score[chosen] = -np.inf
            i = int(np.argmax(score))
            chosen.append(i)
            near, total = np.minimum(near, d[i]), total + d[i]
        self._suggested = fixed
        return self._swap(chosen, fixed, d, to_shown)

    def _swap(self, chosen: list[int], fixed: int, d: np.ndarray, to_shown) -> list[int]:
        """Improve the exploration slots (`chosen[fixed:]`) by single swaps with the rest of
        the pool while the sum of pairwise distances over everything shown grows (greedy
        farthest-point leaves a few percent of it; the swaps cost a few vector sums). A swap
        never brings in a near-duplicate of another shown one."""
        k = len(d)
        if fixed >= len(chosen) or len(chosen) >= k:
            return chosen
        chosen = list(chosen)
        base = to_shown.sum(1) if to_shown is not None else np.zeros(k)
        close = 2 * self.settings.distinct
        for _ in range(SWAPS * len(chosen)):
            inside = np.zeros(k, bool)
            inside[chosen] = True
            total = base + d[:, chosen].sum(1)  # distance of each to all shown and chosen
            best, gain = None, 1e-9
            for slot in range(fixed, len(chosen)):
                e = chosen[slot]
                others = [j for j in chosen if j != e]
                # a candidate's total without e, against e's own
                value = total - d[:, e] - (total[e] - d[e, e])
                near = d[:, others].min(1) if others else np.full(k, np.inf)
                if to_shown is not None:
                    near = np.minimum(near, to_shown.min(1))
                value[inside | (near < close)] = -np.inf
                c = int(np.argmax(value))
                if value[c] > gain:
                    best, gain = (slot, c), value[c]
            if best is None:
                break
            chosen[best[0]] = best[1]
        return chosen

    def _screen(
        self,
        genomes: list[Genome],
        *,
        cached: bool = False,
        lazy: bool = False,
        defer: bool = False,
    ) -> list[Screened]:
        """Measure each genome's objects at `screen_n`, read straight from its maps: no
        `assemble`, no `canvas.place` (on a mesh the layout's stretch, inside and colour are
        looked up in maps of the canvas made once, see `_lookups`). All candidates are measured
        together (`_measure`), and chromosomes met before are not evaluated again (`_maps`).
        With `cached`, genomes shown in the last generations (parents, kept ones) are not
        measured again: the same genome on the same canvas measures the same. With `lazy`,
        the coverage at the previews' n is predicted only for candidates that may pass screening
        (see `_measure`); with `defer` too, for none (`_judge` predicts what it needs)."""
        if not genomes:
            return []
        if cached:
            known = [self._cache.get(g) for g in genomes]
            fresh = iter(
                self._screen([g for g, k in zip(genomes, known, strict=True) if k is None])
            )
            return [k if k is not None else next(fresh) for k in known]
        return self._measure(genomes, self._maps(genomes, SHAPE), lazy=lazy, defer=defer)

    def _maps(self, genomes: list[Genome], chromosomes: Sequence[str] = CHROMOSOMES) -> list[dict]:
        """Each genome's chromosome maps at `screen_n` (as `evaluate_genomes` gives them). Most
        offspring inherit most chromosomes unchanged from a parent, and the parents' own were
        evaluated when they were screened: the maps of the last trees are kept (`TREE_MAPS_BYTES`)
        (read-only) and only trees not among them are evaluated, in one merged program."""
        n, window = self.settings.screen_n, self.screen_window
        cache = self._tree_maps
        keys = [(n, window, g.trees[c]) for g in genomes for c in chromosomes]
        missing = list(dict.fromkeys(k for k in keys if k not in cache))
        if missing:
            domain = domain_for(self.canvas, n, avg_window=window)
            arrays = evaluate([k[2] for k in missing], domain, clip=(0.0, 1.0))
            for k, a in zip(missing, arrays, strict=True):
                a.flags.writeable = False
                cache[k] = a
        for k in dict.fromkeys(keys):  # the ones used now are the newest
            cache.move_to_end(k)
        values = [cache[k] for k in keys]
        held = len(cache) * n * n * 4  # float32 maps, all at screen_n
        while held > TREE_MAPS_BYTES and cache:  # the oldest go (those in use are in values)
            cache.popitem(last=False)
            held -= n * n * 4
        c = len(chromosomes)
        return [
            dict(zip(chromosomes, values[i * c : (i + 1) * c], strict=True))
            for i in range(len(genomes))
        ]

    @property
    def screen_window(self) -> int:
        """`avg_window` at `screen_n`: the same share of the canvas as at the previews' n."""
        n = self.settings.screen_n
        return max(1, int(round(self.avg_window * n / max(self.n, n))))

    def _measure(
        self,
        genomes: list[Genome],
        maps: list[dict],
        *,
        lazy: bool = False,
        defer: bool = False,
    ) -> list[Screened]:
        """Measure genomes on their screening maps, all at once (one pass over all their
        objects, one raster stack); the coverage is the prediction at the previews' n from the
        assemblies at `screen_n` and `screen_n / 2` (the maps every other entry, see
        `predict_coverage`). With `lazy` (screening on), the prediction waits for candidates
        that fail screening whatever it says (a coverage at `screen_n` below the least,
        which the prediction never exceeds, or too few objects): `_predict` makes it when it
        is needed after all (too few passed). With `defer` too, every prediction waits: the
        caller (`_judge`) makes those it needs once it has found the near-duplicates."""
        n = self.settings.screen_n
        k = len(genomes)
        objects = self._objects(maps)
        masks = self._cells(objects, k)
        weight = self._lookups()["weight_flat"]
        total = float(weight.sum())
        flat = masks.reshape(k, -1)
        if total > 0:
            cover = (flat * weight).sum(1) / total
        else:
            cover = np.zeros(k)
        counts = objects.counts
        kinds = np.minimum(objects.kind, KINDS - 1) + KINDS * objects.owner
        mixes = np.bincount(kinds, minlength=k * KINDS).reshape(k, KINDS)
        mixes = mixes / np.maximum(counts, 1)[:, None]
        halves = None
        if self.n > n >= 8 and total > 0:
            halves = [{c: m[c][::2, ::2] for c in SHAPE} for m in maps]
            s = self.settings
            now = np.ones(k, bool)
            if lazy and s.screen:  # those that may pass: the rest wait (`_predict`)
                now = (cover >= s.min_coverage * MARGIN) & (counts >= s.min_objects)
                if defer:
                    now[:] = False
            predicted = self._coarse_coverage([h for h, w in zip(halves, now, strict=True) if w])
            at = np.cumsum(now) - 1
        blocks = _raster_blocks(masks)
        grid = weight.reshape(RASTER, RASTER)
        out = []
        for i, g in enumerate(genomes):
            cov, pending = float(cover[i]), None
            if halves is not None:
                if now[i]:
                    cov = predict_coverage(cov, float(predicted[at[i]]), n, self.n)
                else:
                    pending = halves[i]
            out.append(
                Screened(
                    g,
                    cov,
                    int(counts[i]),
                    flat[i],
                    _Pending(g, objects, i, masks[i], grid, cov, n, self._colours, self._angles),
                    mixes[i],
                    blocks[i],
                    pending,
                )
            )
        return out

    def _coarse_coverage(self, halves: list[dict]) -> np.ndarray:
        """(len(halves),) coverage of the assemblies from maps at `screen_n / 2`."""
        if not halves:
            return np.zeros(0)
        weight = self._lookups()["weight_flat"]
        coarse = self._cells(self._objects(halves), len(halves)).reshape(len(halves), -1)
        return (coarse * weight).sum(1) / float(weight.sum())

    def _predict(self, candidates: Sequence[Screened]) -> None:
        """Make the coverage predictions that `_measure(lazy=True)` left pending, at once."""
        todo = [c for c in {id(c): c for c in candidates}.values() if c.halves is not None]
        if not todo:
            return
        n = self.settings.screen_n
        coarse = self._coarse_coverage([c.halves for c in todo])
        for c, at_half in zip(todo, coarse, strict=True):
            cov = predict_coverage(c.coverage, float(at_half), n, self.n)
            object.__setattr__(c, "coverage", cov)
            object.__setattr__(c, "halves", None)
            if isinstance(c.measure, _Pending):
                object.__setattr__(c, "measure", replace(c.measure, coverage=cov))

    def _fill_features(self, candidates: Sequence[Screened]) -> None:
        """Compute the features of those candidates that lack them, all in one pass."""
        todo = [c for c in {id(c): c for c in candidates}.values() if not c.measured]
        self._predict(todo)  # the coverage is a feature
        waiting = [c for c in todo if isinstance(c.measure, _Pending)]
        if waiting:
            for c, f in zip(waiting, _features_of([c.measure for c in waiting]), strict=True):
                c.set_features(f)
        for c in todo:
            if not c.measured:
                _ = c.features

    def _colours(self, o: _Objects) -> np.ndarray:
        """(k, 3) float32 colours of screened objects, as `assemble` gives them."""
        look = self._lookups()
        if o.stretch is None:
            rgb = np.asarray(self.canvas.colour(o.u, o.v), dtype=np.float32).reshape(-1, 3)
        elif look["colourless"]:  # a mesh without colours: every object its kind's
            rgb = None
        else:
            rgb = look["colour"].reshape(-1, 3)[_map_cells(look["colour"].shape[0], o.u, o.v)]
        return _object_colours(self.library, o.kind, rgb)

    def _angles(self, pending: Sequence[_Pending]) -> np.ndarray:
        """The angles of screened candidates' objects (their `objects` joined, in order): their
        rotation maps (evaluated now: a candidate's rotation is needed only for its features,
        and most are rejected first) read where the objects lie, with the bilinear weights
        screening computed for their sizes and types."""
        maps = self._maps([p.genome for p in pending], ("rotation",))
        n = maps[0]["rotation"].shape[0]
        counts = [len(p.objects) for p in pending]
        owner = np.repeat(np.arange(len(pending)), counts)
        grid = np.stack([m["rotation"] for m in maps])
        if all(p.objects.weights is not None for p in pending):
            w = _Weights.joined([p.objects.weights for p in pending], owner)
            return np.float32(2 * np.pi) * w.sample(grid)
        u = np.concatenate([p.objects.u for p in pending])
        v = np.concatenate([p.objects.v for p in pending])
        return np.float32(2 * np.pi) * sample_flat(n, u, v, owner, grid)[0]

    def _objects(self, maps: list[dict]) -> _Objects:
        """The objects `assemble` would place from each genome's maps (kind, scale in world
        units, canvas (u, v)), without placing them, all genomes' in one set of arrays (`owner`
        says whose); on a mesh those the layout map says fall outside it are dropped, as
        `canvas.place` drops them. Colours and angles: `_colours`, `_angles`. Each point's
        bilinear weights are computed once: the sizes, the types and (for the features) the
        rotations are all sampled at the same points."""
        k = len(maps)
        n = maps[0]["x"].shape[0]
        u = np.stack([m["x"] for m in maps]).reshape(-1)
        v = np.stack([m["y"] for m in maps]).reshape(-1)
        w = _Weights.at(n, u, v, np.repeat(np.arange(k), n * n))
        # the sizes first: where nothing is placed (size 0, or outside a mesh's layout) the
        # types are not sampled (each point's sample is its own: the same values)
        s = w.sample(np.stack([m["size"] for m in maps]))
        at = (s > 0).nonzero()[0]
        u, v, s, w = u[at], v[at], s[at], w.cut(at)
        owner = at // (n * n)
        stretch = None
        look = self._lookups()
        if "stretch" in look:
            grid = look["stretch"]
            stretch = grid.reshape(-1).take(_map_cells(grid.shape[0], u, v))
            at = (stretch > 0).nonzero()[0]
            u, v, s, owner, stretch, w = u[at], v[at], s[at], owner[at], stretch[at], w.cut(at)
        t = w.sample(np.stack([m["type"] for m in maps]))
        counts = np.bincount(owner, minlength=k)
        size = len(self.library)
        kind = np.minimum((t * np.float32(size)).astype(np.int32), size - 1)
        scale = s.astype(np.float64) * (self.size_max * self.canvas.unit / n)
        return _Objects(kind, None, scale, None, u, v, stretch, owner, counts, w)

    def _cells(self, o: _Objects, k: int) -> np.ndarray:
        """(k, RASTER, RASTER) bool footprint cells of each genome's objects: on an image the
        top view of axis-aligned squares of each footprint's area; on a mesh the same in UV
        space, each scaled by the layout's UV-per-world stretch where it lies."""
        if self._halves is None:  # the library's footprints, measured once (vertex extents)
            self._halves = _print_halves(self.library)
        halves = self._halves[o.kind] * o.scale
        if o.stretch is None:  # an image: u across, v down its rectangle
            w, h = self.canvas.extent
            cell = max(w, h, 1e-9) / RASTER
            cols, rows = max(1, int(round(w / cell))), max(1, int(round(h / cell)))
            px, py = o.u * (w / cell), o.v * (h / cell)
            cells = _box_cells(px, py, halves / cell, rows, cols, o.owner, k)
            if cells.shape[1:] == (RASTER, RASTER):
                return cells
            out = np.zeros((k, RASTER, RASTER), bool)
            rr, cc = min(rows, RASTER), min(cols, RASTER)
            out[:, :rr, :cc] = cells[:, :rr, :cc]
            return out
        half = halves * o.stretch * RASTER
        return _box_cells(o.u * RASTER, (1.0 - o.v) * RASTER, half, RASTER, RASTER, o.owner, k)

    def _lookups(self) -> dict:
        """Maps of this canvas that screening looks objects up in (made once per canvas):
        `weights` (RASTER, RASTER) of the raster's cells; on a mesh also `stretch` (STRETCH,
        STRETCH) UV per world unit (0 outside the layout) and `colour` (STRETCH, STRETCH, 3)
        (NaN where the mesh has none)."""
        if self._look is not None:
            return self._look
        try:
            look = _LOOKUPS.get(self.canvas)
        except TypeError:  # a canvas that is not hashable or takes no weak reference
            look = None
        if look is not None:
            self._look = look
            return look
        if getattr(self.canvas.info, "kind", "image") != "mesh":
            look = {"weights": _square(np.ones(self._image_shape()))}
        else:
            c = (np.arange(STRETCH, dtype=np.float64) + 0.5) / STRETCH
            u, v = np.meshgrid(c, 1.0 - c)
            placed = self.canvas.place(u.ravel(), v.ravel())
            colour = placed["colour"].reshape(STRETCH, STRETCH, 3).astype(np.float32)
            if addresses_layout(self.canvas):
                weights = _uv_raster(_empty_on(self.canvas, self.library), self.canvas, None)[1]
                stretch = _stretch_map(self.canvas, STRETCH)
            else:  # x, y address the surface itself: grid space, grid units per world unit
                weights = np.ones((RASTER, RASTER))
                inside = placed["valid"].reshape(STRETCH, STRETCH)
                stretch = np.where(inside, 1.0 / self.canvas.unit, 0.0)
            look = {"weights": weights, "stretch": stretch, "colour": colour}
        look["weight_flat"] = look["weights"].reshape(-1)
        look["colourless"] = "colour" in look and bool(np.isnan(look["colour"][..., 0]).all())
        try:
            _LOOKUPS[self.canvas] = look
        except TypeError:  # kept by this Breeder only
            pass
        self._look = look
        return look

    def _image_shape(self) -> tuple[int, int]:
        w, h = self.canvas.extent
        cell = max(w, h, 1e-9) / RASTER
        return max(1, int(round(h / cell))), max(1, int(round(w / cell)))

    # -- learning ----------------------------------------------------------------------------
    def picks(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """(chosen (c, F), not chosen (u, F)) features of every generation the person picked in."""
        out = []
        for node in self.nodes:
            if node.parent is None or not node.picks:
                continue
            parent = self.nodes[node.parent]
            if parent.features is None:
                continue
            liked = set(node.picks.get("select", [])) | set(node.picks.get("keep", []))
            liked = {i for i in liked if 0 <= i < len(parent.features)}
            others = [i for i in range(len(parent.features)) if i not in liked]
            if liked and others:
                out.append((parent.features[sorted(liked)], parent.features[others]))
        return out

    def _model(self):
        """The preference model fitted to the picks, or None before `learn_after` generations."""
        picks = self.picks()
        if len(picks) < self.settings.learn_after:
            return None
        return fit_preference(picks)

    # -- state -------------------------------------------------------------------------------
    def _add(self, node: Node) -> int:
        self.nodes.append(node)
        k = len(self.nodes) - 1
        if node.parent is not None:
            self.nodes[node.parent].children.append(k)
        self.current = k
        return k

    def to_dict(self) -> dict:
        """The run as JSON: settings, seed and every generation with its picks and features."""
        return {
            "format": FORMAT,
            "n": self.n,
            "size": self.size,
            "size_max": self.size_max,
            "avg_window": self.avg_window,
            "seed": self.seed,
            "settings": self.settings.to_dict(),
            "current": self.current,
            "generations": [
                {
                    "parent": node.parent,
                    "generation": node.population.generation,
                    "seed": node.population.seed,
                    "picks": node.picks,
                    "report": node.report,
                    "genomes": [g.to_dict() for g in node.population],
                    "features": None
                    if node.features is None
                    else [[round(float(v), 6) for v in row] for row in node.features],
                }
                for node in self.nodes
            ],
        }

    @classmethod
    def from_dict(cls, doc: dict, canvas, library: ObjectLibrary | None = None) -> Breeder:
        """A run from `to_dict`'s document, on `canvas` (features are read, not recomputed)."""
        if not isinstance(doc, dict) or doc.get("format") != FORMAT:
            raise EvolutionError(f"not a breeding run (expected format {FORMAT!r})")
        settings = BreedingSettings.from_dict(doc.get("settings", {}))
        b = cls(
            canvas,
            library,
            doc.get("n", 128),
            settings,
            doc.get("seed"),
            size=doc.get("size", DEFAULT_SIZE),
            size_max=doc.get("size_max", SIZE_MAX_CELLS),
            avg_window=doc.get("avg_window", 5),
        )
        for entry in doc.get("generations", []):
            genomes = tuple(Genome.from_dict(g, source="breeding run") for g in entry["genomes"])
            pop = Population(genomes, int(entry.get("generation", 0)), entry.get("seed"), settings)
            features = entry.get("features")
            features = None if features is None else np.asarray(features, dtype=np.float64)
            b._add(
                Node(
                    pop,
                    entry.get("parent"),
                    entry.get("picks"),
                    features,
                    dict(entry.get("report") or {}),
                )
            )
        current = doc.get("current")
        b.current = None if current is None else int(current)
        return b


def predict_coverage(at_n: float, at_half: float, n: int, display_n: int) -> float:
    """The coverage an assembly will have at `display_n`, from its coverage at `n` and `n / 2`.

    Objects are 2 grid cells wide, so where the positions fill an area the coverage does not
    depend on n, while along a line it falls as 1/n (and on a point as 1/n²). Fitting
    `c(n) = a + b / n` through the two measurements (b ≥ 0: a thin part only shrinks) and
    reading it at `display_n` predicts what the previews show; an area stays as it is, a line
    measured at n = 48 keeps 48/128 of its coverage at 128, a point (falls faster) goes to 0.
    """
    if display_n <= n:
        return float(at_n)
    thin = max(at_half - at_n, 0.0) * n  # b of the fit: (c(n/2) - c(n)) = b / n
    return float(max(at_n - thin * (1.0 / n - 1.0 / display_n), 0.0))


# -- phenotype features and the preference model ---------------------------------------------
def _features_of(pending: Sequence[_Pending]) -> np.ndarray:
    """(len(pending), len(FEATURES)) float64: `phenotype_features` of screened candidates (all
    on one canvas, at one n), computed for all at once (one colour lookup, one raster stack,
    segment sums over their objects); equal to it up to the order of summation."""
    k = len(pending)
    first = pending[0]
    n, weight = first.n, first.weight
    parts = [p.objects for p in pending]
    counts = np.array([len(o) for o in parts], dtype=np.int64)
    owner = np.repeat(np.arange(k), counts)
    joined = _Objects(
        np.concatenate([o.kind for o in parts]),
        None,
        np.concatenate([o.scale for o in parts]),
        None,
        np.concatenate([o.u for o in parts]),
        np.concatenate([o.v for o in parts]),
        None if parts[0].stretch is None else np.concatenate([o.stretch for o in parts]),
        owner,
        counts,
    )
    colour = first.colours(joined) if len(joined) else np.zeros((0, 3), np.float32)
    angle = first.angles(pending) if len(joined) else np.zeros(0, np.float32)
    inside = weight > 0
    m = np.stack([p.mask for p in pending]).astype(np.float64) * inside
    r = m.shape[1]
    blocks = _block_means_each(m, inside, 4).reshape(k, -1)
    unevenness = blocks.std(1) / (blocks.mean(1) + 1e-6)
    rows = _profile_each(m, inside, 2)
    cols = _profile_each(m, inside, 1)
    edges = (np.abs(np.diff(m, axis=1)).sum((1, 2)) + np.abs(np.diff(m, axis=2)).sum((1, 2))) / (
        2 * r * r
    )
    thirds = _block_means_each(m, inside, 3).reshape(k, -1)
    some = counts > 0
    per = np.maximum(counts, 1).astype(np.float64)
    kinds = (
        np.bincount(
            np.minimum(joined.kind, KINDS - 1) + KINDS * owner, minlength=k * KINDS
        ).reshape(k, KINDS)
        / per[:, None]
    )
    logs = np.log(np.where(kinds > 0, kinds, 1.0))
    entropy = -(kinds * logs).sum(1) / np.log(KINDS)
    order = np.hypot(
        np.bincount(owner, weights=np.cos(angle), minlength=k) / per,
        np.bincount(owner, weights=np.sin(angle), minlength=k) / per,
    )
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    top = np.zeros(k)
    if some.any():
        top[some] = np.maximum.reduceat(joined.scale, starts[some])
    rel = joined.scale / np.maximum(top, 1e-12)[owner]
    size_mean = np.bincount(owner, weights=rel, minlength=k) / per
    size_spread = np.sqrt(
        np.bincount(owner, weights=(rel - size_mean[owner]) ** 2, minlength=k) / per
    )
    w = joined.scale.astype(np.float64) ** 2
    wsum = np.bincount(owner, weights=w, minlength=k)
    w = np.where((wsum > 0)[owner], w / np.where(wsum > 0, wsum, 1.0)[owner], 1.0 / per[owner])
    rgb = np.stack(
        [np.bincount(owner, weights=colour[:, c] * w, minlength=k) for c in range(3)], axis=1
    )
    lum = colour @ np.float32([0.299, 0.587, 0.114])
    mean_lum = np.bincount(owner, weights=w * lum, minlength=k)
    bright = np.sqrt(np.bincount(owner, weights=w * (lum - mean_lum[owner]) ** 2, minlength=k))
    objects = np.log1p(counts) / np.log1p(n * n)
    coverage = np.array([p.coverage for p in pending], dtype=np.float64)
    out = np.column_stack(
        [
            coverage,
            objects,
            unevenness,
            rows,
            cols,
            edges,
            thirds,
            np.where(some[:, None], kinds, 0.0),
            np.where(some, entropy, 0.0),
            np.where(some, order, 0.0),
            np.where(some, size_mean, 0.0),
            np.where(some, size_spread, 0.0),
            np.where(some[:, None], rgb, 0.0),
            np.where(some, bright, 0.0),
        ]
    )
    return out.astype(np.float64)


def _block_means_each(m: np.ndarray, inside: np.ndarray, k: int) -> np.ndarray:
    """`_block_means` of a stack of rasters (count, R, R): (count, k, k)."""
    r = m.shape[1] - m.shape[1] % k
    s = r // k
    mm = m[:, :r, :r].reshape(-1, k, s, k, s).sum((2, 4))
    ii = inside[:r, :r].reshape(k, s, k, s).sum((1, 3))
    return np.where(ii > 0, mm / np.maximum(ii, 1), 0.0)


def _profile_each(m: np.ndarray, inside: np.ndarray, axis: int) -> np.ndarray:
    """`_profile` of a stack of rasters (count, R, R): the spread of each one's row (axis 2)
    or column (axis 1) coverage profile."""
    counts = inside.sum(axis - 1)
    valid = counts > 0
    if not valid.any():
        return np.zeros(m.shape[0])
    prof = m.sum(axis)[:, valid] / counts[valid]
    return prof.std(1)


def phenotype_features(a, mask: np.ndarray, weight: np.ndarray, coverage: float, n: int):
    """(len(FEATURES),) float64 features of an assemblage and its footprint raster.

    mask, weight : (R, R) footprint cells and their weights (0 outside a mesh's layout).
    """
    m = mask.astype(np.float64) * (weight > 0)
    inside = weight > 0
    r = mask.shape[0]
    blocks = _block_means(m, inside, 4)
    unevenness = float(blocks.std() / (blocks.mean() + 1e-6))
    rows = _profile(m, inside, 1)
    cols = _profile(m, inside, 0)
    edges = float(
        (np.abs(np.diff(m, axis=0)).sum() + np.abs(np.diff(m, axis=1)).sum()) / (2 * r * r)
    )
    thirds = _block_means(m, inside, 3).reshape(-1)
    k = len(a)
    if k:
        kinds = np.bincount(np.minimum(a.kind, KINDS - 1), minlength=KINDS)[:KINDS] / k
        p = kinds[kinds > 0]
        entropy = float(-(p * np.log(p)).sum() / np.log(KINDS))
        order = float(np.hypot(np.cos(a.angle).mean(), np.sin(a.angle).mean()))
        rel = a.scale / max(float(a.scale.max()), 1e-12)
        size_mean, size_spread = float(rel.mean()), float(rel.std())
        w = a.scale.astype(np.float64) ** 2
        w = w / w.sum() if w.sum() > 0 else np.full(k, 1.0 / k)
        rgb = (a.colour * w[:, None]).sum(0)
        lum = a.colour @ np.float32([0.299, 0.587, 0.114])
        bright = float(np.sqrt((w * (lum - (w * lum).sum()) ** 2).sum()))
    else:
        kinds = np.zeros(KINDS)
        entropy = order = size_mean = size_spread = bright = 0.0
        rgb = np.zeros(3)
    objects = np.log1p(k) / np.log1p(n * n)
    return np.array(
        [
            coverage,
            objects,
            unevenness,
            rows,
            cols,
            edges,
            *thirds,
            *kinds,
            entropy,
            order,
            size_mean,
            size_spread,
            *rgb,
            bright,
        ],
        dtype=np.float64,
    )


def fit_preference(picks, *, ridge: float = 1.0, iterations: int = 25):
    """A linear preference model fitted to picks (Bradley–Terry, logistic on differences).

    picks : list of (chosen (c, F), not chosen (u, F)) feature arrays, one per generation.
    Returns a function of (k, F) features → (k,) scores (higher: more to the person's taste).
    Refit from the stored features each time (no state to pickle).
    """
    everything = np.concatenate([np.concatenate([c, u]) for c, u in picks])
    mean = everything.mean(0)
    std = everything.std(0)
    std = np.where(std > 1e-9, std, 1.0)
    diffs = [((c[:, None, :] - u[None, :, :]) / std).reshape(-1, c.shape[1]) for c, u in picks]
    x = np.concatenate(diffs + [-d for d in diffs])
    y = np.concatenate([np.ones(sum(len(d) for d in diffs)), np.zeros(sum(len(d) for d in diffs))])
    # later generations weigh more: the person's taste sharpens as the run goes on
    ages = np.concatenate([np.full(len(d), i + 1.0) for i, d in enumerate(diffs)])
    sw = np.concatenate([ages, ages])
    sw = sw / sw.mean()
    w = np.zeros(x.shape[1])
    for _ in range(iterations):
        p = 1.0 / (1.0 + np.exp(-np.clip(x @ w, -30, 30)))
        grad = _gram(x.T, (sw * (p - y))[None, :])[:, 0] + ridge * w
        hess = _gram((x * (sw * p * (1 - p))[:, None]).T, x.T) + ridge * np.eye(len(w))
        # Cholesky (the Hessian is positive definite): LAPACK's general solver threads even at
        # this size, and on a busy machine its threads' wait costs 100× the solve itself
        step = cho_solve(cho_factor(hess), grad)
        w -= step
        if np.abs(step).max() < 1e-6:
            break

    def score(features: np.ndarray) -> np.ndarray:
        return ((np.asarray(features, dtype=np.float64) - mean) / std) @ w

    score.weights = w
    return score


# -- rasters ---------------------------------------------------------------------------------
def _kind_mix(kind: np.ndarray) -> np.ndarray:
    """(KINDS,) share of the objects of each library kind (zeros without objects)."""
    counts = np.bincount(np.minimum(kind, KINDS - 1), minlength=KINDS)[:KINDS]
    return counts / max(len(kind), 1)


def look_distances(
    a: Sequence[Screened], b: Sequence[Screened], *, blocks: bool = False
) -> np.ndarray:
    """(len(a), len(b)) how different candidates look: the share of differing footprint cells
    plus `MIX` × the total-variation distance of their kind mixes (cubes turned to spheres on
    the same footprints are a different assemblage to a person, not a near-duplicate). With
    `blocks`, the mean difference of the coverage of BLOCK × BLOCK blocks instead of the cells:
    the same density in other speckles differs in many cells but looks the same to a person,
    other shapes differ in both."""
    if blocks:
        ba = np.stack([_blocks_of(c) for c in a])
        bb = np.stack([_blocks_of(c) for c in b])
        cells = np.abs(ba[:, None, :] - bb[None, :, :]).mean(2, dtype=np.float64)
    else:
        cells = _distances(np.stack([c.raster for c in a]), np.stack([c.raster for c in b]))
    ma = np.stack([_mix_of(c) for c in a])
    mb = np.stack([_mix_of(c) for c in b])
    return cells + MIX * 0.5 * np.abs(ma[:, None, :] - mb[None, :, :]).sum(2)


def _raster_blocks(masks: np.ndarray) -> np.ndarray:
    """(k, (RASTER / BLOCK)²) float32 covered share of each block of k rasters (k, RASTER²)."""
    m = np.asarray(masks, dtype=np.float32).reshape(-1, RASTER, RASTER)
    g = RASTER // BLOCK
    return m.reshape(-1, g, BLOCK, g, BLOCK).mean((2, 4)).reshape(len(m), g * g)


def _blocks_of(c: Screened) -> np.ndarray:
    return c.blocks if c.blocks is not None else _raster_blocks(c.raster)[0]


def _shape_of(genome: Genome) -> tuple:
    """The chromosomes a genome's footprints and kinds follow from (`SHAPE`)."""
    return tuple(genome.trees[c] for c in SHAPE)


class _MapsMet:
    """The screening maps (`SHAPE`) of the candidates met in one step, by their contents."""

    def __init__(self):
        self._by_hash: dict[int, list[dict]] = {}

    def add(self, maps: dict) -> bool:
        """Record a candidate's maps; False when equal maps were met before."""
        key = hash(tuple(maps[c].tobytes() for c in SHAPE))
        same = self._by_hash.setdefault(key, [])
        for other in same:
            if all(np.array_equal(other[c], maps[c]) for c in SHAPE):
                return False
        same.append(maps)
        return True


#: Most words of packed rasters that `_Stack.distances` XORs at once.
STACK_CHUNK = 1 << 18


class _Stack:
    """The rasters and kind mixes of screened candidates, stacked as they come (the
    near-duplicate test compares each new candidate with all of them at once). The rasters are
    kept packed, 64 cells to a word: the cells in which they differ from a new one are the bits
    of a XOR, counted by `_popcount` (~3× faster than comparing the booleans; a float product
    would be BLAS's, whose threads cost far more than the product on a busy machine)."""

    def __init__(self, first: Sequence[Screened], capacity: int):
        cells = len(first[0].raster) if first else RASTER * RASTER
        words = -(-cells // 64)
        self._bits = np.zeros((max(capacity, len(first), 1), words), np.uint64)
        self._mixes = np.zeros((len(self._bits), KINDS))
        self._k = 0
        for c in first:
            self.add(c)

    def add(self, c: Screened) -> None:
        if self._k == len(self._bits):  # more than planned: room for as many again
            self._bits = np.concatenate([self._bits, np.zeros_like(self._bits)])
            self._mixes = np.concatenate([self._mixes, np.zeros_like(self._mixes)])
        self._bits[self._k] = _packed(c.raster, self._bits.shape[1])
        self._mixes[self._k] = _mix_of(c)
        self._k += 1

    def __len__(self) -> int:
        return self._k

    def distances(self, rasters: np.ndarray, mixes: np.ndarray) -> np.ndarray:
        """(m, len) how different m rasters (m, cells) with kind mixes (m, KINDS) look from
        each stacked one: the share of differing cells plus MIX × half the L1 distance of the
        mixes (`Breeder._viable`'s measure, the same numbers, for many at once)."""
        m, k, words = len(rasters), self._k, self._bits.shape[1]
        packed = np.zeros((m, words * 8), np.uint8)
        bits = np.packbits(rasters, axis=1)
        packed[:, : bits.shape[1]] = bits
        packed = packed.view(np.uint64)
        counts = np.empty((m, k), np.int64)
        step = max(1, STACK_CHUNK // max(k * words, 1))  # rows at a time: bounded temporaries
        for r in range(0, m, step):
            x = self._bits[None, :k] ^ packed[r : r + step, None, :]
            counts[r : r + step] = _popcount(x).sum(2, dtype=np.int64)
        kinds = np.abs(mixes[:, None, :] - self.mixes[None, :, :]).sum(2)
        return counts / rasters.shape[1] + MIX * 0.5 * kinds

    def differing(self, raster: np.ndarray) -> np.ndarray:
        """(len,) int64 number of cells in which each stacked raster differs from `raster`."""
        words = _packed(raster, self._bits.shape[1])
        return _popcount(self._bits[: self._k] ^ words).sum(1, dtype=np.int64)

    @property
    def mixes(self) -> np.ndarray:
        return self._mixes[: self._k]


def _packed(raster: np.ndarray, words: int) -> np.ndarray:
    """(words,) uint64: a boolean raster's cells as bits (zeros past its end)."""
    out = np.zeros(words * 8, np.uint8)
    bits = np.packbits(raster)
    out[: len(bits)] = bits
    return out.view(np.uint64)


_M1, _M2, _M4 = (np.uint64(m) for m in (0x5555555555555555, 0x3333333333333333, 0x0F0F0F0F0F0F0F0F))
_H01 = np.uint64(0x0101010101010101)
_S1, _S2, _S4, _S56 = (np.uint64(s) for s in (1, 2, 4, 56))


def _popcount(x: np.ndarray) -> np.ndarray:
    """Set bits of each uint64 (the classic SWAR sum of bit pairs, nibbles and bytes)."""
    x = x - ((x >> _S1) & _M1)
    x = (x & _M2) + ((x >> _S2) & _M2)
    x = (x + (x >> _S4)) & _M4
    return (x * _H01) >> _S56


def _mix_of(c: Screened) -> np.ndarray:
    return c.mix if c.mix is not None else np.zeros(KINDS)


def _distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) share of differing cells between boolean rasters (rows of a and b)."""
    fa, fb = a.astype(np.float32), b.astype(np.float32)
    both = _gram(fa, fb)
    return (fa.sum(1)[:, None] + fb.sum(1)[None, :] - 2 * both) / a.shape[1]


#: Most multiply-adds of one matrix product `_gram` hands to BLAS (OpenBLAS runs smaller ones
#: on the calling thread: 65536 × its multithread threshold of 4).
SINGLE_THREAD_MACS = 1 << 18


def _gram(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a @ b.T, as a sum of products over slices of the shared axis small enough that BLAS
    computes each on the calling thread. Screening's products are small (36 × 36 × 4096);
    a threaded BLAS on a busy machine spends ~100× the product itself waking its threads
    (0.4 ms → 25–200 ms measured with four processes on two cores)."""
    k = a.shape[1]
    step = max(1, SINGLE_THREAD_MACS // max(a.shape[0] * b.shape[0], 1))
    if step >= k:
        return a @ b.T
    out = np.zeros((a.shape[0], b.shape[0]), dtype=np.result_type(a, b))
    for s in range(0, k, step):
        out += a[:, s : s + step] @ b[:, s : s + step].T
    return out


def _square(mask: np.ndarray) -> np.ndarray:
    """Pad or crop a raster to RASTER × RASTER (images of other aspect ratios)."""
    out = np.zeros((RASTER, RASTER), dtype=mask.dtype)
    h, w = min(mask.shape[0], RASTER), min(mask.shape[1], RASTER)
    out[:h, :w] = mask[:h, :w]
    return out


def _block_means(m: np.ndarray, inside: np.ndarray, k: int) -> np.ndarray:
    r = m.shape[0] - m.shape[0] % k
    s = r // k
    mm = m[:r, :r].reshape(k, s, k, s).sum((1, 3))
    ii = inside[:r, :r].reshape(k, s, k, s).sum((1, 3))
    return np.where(ii > 0, mm / np.maximum(ii, 1), 0.0)


def _profile(m: np.ndarray, inside: np.ndarray, axis: int) -> float:
    """Spread of the row (axis 1) or column (axis 0) coverage profile."""
    counts = inside.sum(axis)
    prof = np.where(counts > 0, m.sum(axis) / np.maximum(counts, 1), 0.0)
    return float(prof[counts > 0].std()) if (counts > 0).any() else 0.0


def footprint_cells(a, canvas, *, weights: np.ndarray | None = None, exact: bool = True):
    """The footprint raster that screening, diversity and the features see.

    Returns (mask (RASTER, RASTER) bool, weights (RASTER, RASTER) float64): on an image the
    top view of the footprints (padded to a square) and weight 1 on the image; on a mesh the
    footprints in UV space, each scaled by its face's UV-per-world stretch, and each cell's
    world area per UV area (0 outside the layout). `weights` from an earlier call on the same
    canvas are reused. `exact=False` draws each footprint as the axis-aligned square of the
    same area (what screening uses: ~10× faster).
    """
    if a.canvas.kind != "mesh":
        if exact:
            mask, _ = footprint_raster(a, RASTER, colours=False)
        else:
            (x0, y0), (x1, y1) = canvas_rectangle(a)
            cell = max(x1 - x0, y1 - y0, 1e-9) / RASTER
            cols = max(1, int(round((x1 - x0) / cell)))
            rows = max(1, int(round((y1 - y0) / cell)))
            px = (a.position[:, 0] - x0) / cell
            py = (y1 - a.position[:, 1]) / cell
            mask = _box_cells(px, py, _half_sides(a) / cell, rows, cols)
        if weights is None:
            weights = _square(np.ones(mask.shape))
        return _square(mask), weights
    if not addresses_layout(canvas):  # x, y address the surface: its raster in grid space
        half = _half_sides(a) / canvas.unit * RASTER
        mask = _box_cells(a.uv[:, 0] * RASTER, (1.0 - a.uv[:, 1]) * RASTER, half, RASTER, RASTER)
        return mask, weights if weights is not None else np.ones((RASTER, RASTER))
    return _uv_raster(a, canvas, weights, exact)


def addresses_layout(canvas) -> bool:
    """Whether a mesh canvas's grid values are (u, v) in its layout (`uv` placement, the paper's),
    so footprints are drawn in the layout; with `surface`, `cylindrical` or `spherical` placement
    they address the surface itself and the raster is drawn in grid space."""
    info = getattr(canvas, "info", None)
    return getattr(info, "placement", None) in (None, "uv")


def _half_sides(a) -> np.ndarray:
    """(k,) half side of the axis-aligned square with each footprint's area (world units)."""
    return _print_halves(a.library)[a.kind] * a.scale


def _print_halves(library) -> np.ndarray:
    """(K,) half side of the square with each library kind's footprint area, at scale 1."""
    prints = np.array([o.footprint for o in library], dtype=np.float64)
    hx, hy, round_ = prints[:, 0], prints[:, 1], prints[:, 2] > 0
    return np.where(round_, np.sqrt(np.pi * hx * hy) / 2, np.sqrt(hx * hy))


def _box_cells(px, py, half, rows: int, cols: int, owner=None, count: int = 1) -> np.ndarray:
    """(rows, cols) bool: cells whose centre lies in an axis-aligned square of half side `half`
    around (px, py), all in cell units (a summed difference image: no per-object loop). With
    `owner` (which of `count` rasters each square belongs to): (count, rows, cols), all in one
    pass."""
    w = cols + 1
    size = (rows + 1) * w
    k = 1 if owner is None else int(count)
    lo, hi = py - half, py + half
    lo -= 0.5
    hi -= 0.5
    i0 = _clipped(np.ceil(lo, out=lo), 0, rows) * w
    i1 = _clipped(np.floor(hi, out=hi) + 1, 0, rows) * w
    lo, hi = px - half, px + half
    lo -= 0.5
    hi -= 0.5
    j0 = _clipped(np.ceil(lo, out=lo), 0, cols)
    j1 = _clipped(np.floor(hi, out=hi) + 1, 0, cols)
    if owner is not None:  # each raster's corners in a block of its own
        base = owner.astype(np.int64)
        base *= size
        i0 += base
        i1 += base
    # + at the upper-left and lower-right corners, − at the other two: two counts. An empty
    # square (i1 = i0 or j1 = j0 once clipped; never less) adds and takes the same corners
    p = len(i0)
    corners = np.empty(2 * p, np.int64)
    np.add(i0, j0, out=corners[:p])
    np.add(i1, j1, out=corners[p:])
    diff = np.bincount(corners, minlength=k * size)
    np.add(i0, j1, out=corners[:p])
    np.add(i1, j0, out=corners[p:])
    diff -= np.bincount(corners, minlength=k * size)
    diff = diff.astype(np.int32).reshape(k, rows + 1, w)
    # summed in place (a cumsum told dtype=int32 runs ~10× slower, buffered), the same sums
    np.cumsum(diff, 1, out=diff)
    cells = np.cumsum(diff, 2, out=diff)[:, :rows, :cols] > 0
    return cells if owner is not None else cells[0]


def _clipped(a: np.ndarray, lo: int, hi: int) -> np.ndarray:
    """Whole-number floats clipped to [lo, hi], as int64 (in place where it can; the two
    ufuncs, not `np.clip`, whose argument checks cost more than the pass on small arrays)."""
    np.maximum(a, lo, out=a)
    np.minimum(a, hi, out=a)
    return a.astype(np.int64)


def _map_cells(g: int, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Flat indices into a (g, g) map of the canvas of the cells under points (u, v) in
    [0, 1] (v up, the map's rows down), clamped to the border cells."""
    row = ((1.0 - v) * g).astype(np.int64)
    col = (u * g).astype(np.int64)
    np.maximum(row, 0, out=row)
    np.minimum(row, g - 1, out=row)
    np.maximum(col, 0, out=col)
    np.minimum(col, g - 1, out=col)
    row *= g
    row += col
    return row


def _stretch_map(canvas, g: int) -> np.ndarray:
    """(g, g) float64: sqrt(UV area / world area) of the face under each cell (0 outside)."""
    world, uvarea = canvas._p["world_area"], canvas._p["uv_area"]
    c = (np.arange(g, dtype=np.float64) + 0.5) / g
    u, v = np.meshgrid(c, 1.0 - c)
    face, _ = canvas.locate(u, v)
    at = np.maximum(face, 0)
    ratio = np.sqrt(uvarea[at] / np.maximum(world[at], 1e-300))
    return np.where(face >= 0, ratio, 0.0).reshape(g, g)


def _uv_raster(a, canvas, weights, exact: bool = True) -> tuple[np.ndarray, np.ndarray]:
    from assemblage.assemble import Assemblage

    world, uvarea = canvas._p["world_area"], canvas._p["uv_area"]
    if weights is None:
        density = np.where(uvarea > 0, world / np.where(uvarea > 0, uvarea, 1.0), 0.0)
        c = (np.arange(RASTER, dtype=np.float64) + 0.5) / RASTER
        u, v = np.meshgrid(c, 1.0 - c)
        face, _ = canvas.locate(u, v)
        inside = face >= 0
        weights = np.where(inside, density[np.where(inside, face, 0)], 0.0).reshape(RASTER, RASTER)
    if not len(a):
        return np.zeros((RASTER, RASTER), bool), weights
    face, _ = canvas.locate(a.uv[:, 0], a.uv[:, 1])
    at = np.maximum(face, 0)
    stretch = np.where(face >= 0, np.sqrt(uvarea[at] / np.maximum(world[at], 1e-300)), 0.0)
    ok = (stretch > 0) & (a.scale > 0)  # a zero footprint would divide by zero
    if not exact:
        half = _half_sides(a)[ok] * stretch[ok] * RASTER
        u, v = a.uv[ok, 0] * RASTER, (1.0 - a.uv[ok, 1]) * RASTER
        return _box_cells(u, v, half, RASTER, RASTER), weights
    flat = Assemblage(
        kind=a.kind[ok],
        position=np.c_[a.uv[ok], np.zeros(int(ok.sum()))],
        normal=a.normal[ok],
        tangent=a.tangent[ok],
        angle=a.angle[ok],
        scale=a.scale[ok] * stretch[ok],
        colour=a.colour[ok],
        uv=a.uv[ok],
        library=a.library,
        canvas=CanvasInfo("image", bounds=((0.0, 0.0, 0.0), (1.0, 1.0, 0.0))),
    )
    mask, _ = footprint_raster(flat, RASTER, colours=False)
    return _square(mask), weights


@dataclass(frozen=True)
class _Objects:
    """What screening knows of assemblies' objects (see `Breeder._objects`): the arrays
    `phenotype_features` reads (kind, angle, scale, colour) and where they lie; with `owner`
    and `counts`, those of several assemblies, each one's in a run of its own."""

    kind: np.ndarray
    angle: np.ndarray | None
    scale: np.ndarray
    colour: np.ndarray | None
    u: np.ndarray
    v: np.ndarray
    stretch: np.ndarray | None
    owner: np.ndarray | None = None
    counts: np.ndarray | None = None
    #: the points' bilinear weights on the stack of the assemblies' maps (`part`: on its own)
    weights: _Weights | None = None

    def __len__(self) -> int:
        return len(self.kind)

    def part(self, i: int) -> _Objects:
        """The objects of assembly `i` alone (views)."""
        start = int(self.counts[:i].sum())
        at = slice(start, start + int(self.counts[i]))

        def cut(a):
            return None if a is None else a[at]

        return _Objects(
            self.kind[at],
            cut(self.angle),
            self.scale[at],
            cut(self.colour),
            self.u[at],
            self.v[at],
            cut(self.stretch),
            weights=None if self.weights is None else self.weights.cut(at).moved(-i),
        )


@dataclass(frozen=True)
class _Weights:
    """Bilinear weights of points on a stack of (n, n) grids (`sampling.corner_weights`):
    each point's upper-left corner as a flat index into the stack (`i00`: its own grid's
    block of `cells` entries included), its weights along x and y, and the steps to its
    right and lower corners. Sampling through them is `sample_flat`'s arithmetic, bit for bit.
    """

    i00: np.ndarray
    fx: np.ndarray
    fy: np.ndarray
    dx: int
    dy: int
    cells: int

    @classmethod
    def at(cls, n: int, u, v, owner: np.ndarray | None = None) -> _Weights:
        """Weights of points (u, v) on (n, n) grids, point i on grid `owner[i]` of a stack
        (all on the first without `owner`)."""
        i00, fx, fy, dx, dy = corner_weights((n, n), u, v)
        if owner is not None:
            i00 += np.asarray(owner, dtype=np.intp) * (n * n)
        return cls(i00, fx, fy, dx, dy, n * n)

    def cut(self, at) -> _Weights:
        """The weights of the points `at` (indices or a slice)."""
        return replace(self, i00=self.i00[at], fx=self.fx[at], fy=self.fy[at])

    def moved(self, grids: int) -> _Weights:
        """The same points on the grid `grids` further along the stack (back where < 0)."""
        return replace(self, i00=self.i00 + grids * self.cells)

    @classmethod
    def joined(cls, parts: Sequence[_Weights], owner: np.ndarray) -> _Weights:
        """Points on the first grid of a stack each (`parts`), part i's on grid `owner` of
        part i's points (`owner`: one entry per point)."""
        first = parts[0]
        i00 = np.concatenate([p.i00 for p in parts])
        i00 += np.asarray(owner, dtype=np.intp) * first.cells
        fx = np.concatenate([p.fx for p in parts])
        fy = np.concatenate([p.fy for p in parts])
        return replace(first, i00=i00, fx=fx, fy=fy)

    def sample(self, grids: np.ndarray) -> np.ndarray:
        """(P,) float32 samples of a stack of grids (k, n, n) at the points."""
        flat = grids.reshape(-1).astype(np.float32, copy=False)
        i00, dx = self.i00, self.dx
        i10 = i00 + self.dy
        a, b = flat.take(i00), flat.take(i00 + dx)
        return lerp(a, b, flat.take(i10), flat.take(i10 + dx), self.fx, self.fy)


def sample_each(n: int, u: np.ndarray, v: np.ndarray, *grids: np.ndarray) -> list[np.ndarray]:
    """Bilinear samples of k (n, n) grids, each at points of its own: u, v (k, P) float32 in
    [0, 1], grids (k, n, n) → one (k, P) float32 per grid (see `sample_flat`)."""
    k, p = u.shape
    owner = np.repeat(np.arange(k), p)
    return [s.reshape(k, p) for s in sample_flat(n, u.reshape(-1), v.reshape(-1), owner, *grids)]


def sample_flat(n: int, u, v, owner: np.ndarray, *grids: np.ndarray) -> list[np.ndarray]:
    """Bilinear samples of k (n, n) grids at points (u[i], v[i]) of grid owner[i]: one (P,)
    float32 per stack of grids (k, n, n). The arithmetic of `sampling.Bilinear` (pixel
    centres, clamped to the border cells), bit for bit, in one pass over all the grids' points
    (screening samples dozens of small assemblies)."""
    w = _Weights.at(n, u, v, owner)
    return [w.sample(grid) for grid in grids]


#: Lookup maps of each canvas that screening uses (`Breeder._lookups`), while it lives.
_LOOKUPS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _object_colours(library, kind: np.ndarray, rgb: np.ndarray | None) -> np.ndarray:
    """Colours as `assemble` gives them: the library's fixed colour of a kind where it has one,
    the kind's palette colour where the canvas has none (NaN; `rgb` None: none anywhere)."""
    from assemblage.assemble import kind_palette

    fixed = library.colours()
    has_fixed = ~np.isnan(fixed[:, 0])
    table = np.where(has_fixed[:, None], fixed, kind_palette(len(library)))  # per kind
    if rgb is None:
        return table.take(kind, axis=0)
    rgb = np.asarray(rgb, dtype=np.float32)
    other = has_fixed[kind] | np.isnan(rgb[:, 0])  # a fixed kind, or no canvas colour
    if other.all():
        return table.take(kind, axis=0)
    rgb = rgb.copy()
    if other.any():
        rgb[other] = table[kind[other]]
    return rgb


def _empty_on(canvas, library):
    """An assemblage without objects on `canvas`."""
    from assemblage.assemble import Assemblage

    z = {k: np.zeros((0, 3), np.float32) for k in ("position", "normal", "tangent", "colour")}
    return Assemblage(
        kind=np.zeros(0, np.int32),
        angle=np.zeros(0, np.float32),
        scale=np.zeros(0, np.float32),
        uv=np.zeros((0, 2), np.float32),
        **z,
        library=library,
        canvas=canvas.info,
    )


def _transposed(g: Genome) -> Genome:
    """The genome with its x and y chromosomes exchanged: the same structures laid out across
    instead of down (a crossover between chromosomes, which homologous crossover never makes)."""
    out = g.with_tree("x", g["y"]).with_tree("y", g["x"])
    return out.with_meta(operator=f"{g.meta.get('operator', 'mutation')}+transpose")


def _picks_doc(picks) -> dict | None:
    if picks is None:
        return None
    if hasattr(picks, "parents"):
        return {
            "select": list(picks.parents),
            "keep": list(getattr(picks, "keep", ()) or ()),
            "lock": list(getattr(picks, "locked", ()) or ()),
            "replicate": getattr(picks, "replicate", None),
        }
    return dict(picks)


__all__ = [
    "Breeder",
    "FEATURES",
    "Node",
    "Screened",
    "fit_preference",
    "footprint_cells",
    "phenotype_features",
    "predict_coverage",
    "strength_settings",
]
