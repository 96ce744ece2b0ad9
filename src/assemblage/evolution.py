"""User-guided breeding (paper §3, §4.2): a population, one breeding step, chromosome replication.

One step takes the person's choices — parents, individuals to keep, chromosomes locked for this
generation, an optional chromosome to replicate — and a seed, and returns the next generation:
kept individuals first, unchanged, then offspring. Every offspring records its lineage
(`parents`: genome ids, `operator`), and no two individuals of a generation are equal.
"""

from __future__ import annotations

import os
import re
import secrets
from collections.abc import Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path

import numpy as np

from assemblage.errors import EvolutionError, GenomeError
from assemblage.genome import CHROMOSOMES, Genome, check_chromosome
from assemblage.gp.generate import DEFAULT_CONFIG, GPConfig, fast
from assemblage.gp.variation import cx_subtree, mut_one, mut_subtree

#: Population size of the paper.
DEFAULT_SIZE = 9
_FILE = re.compile(r"^(\d+)\.json$")
_ATTEMPTS = 200


@dataclass(frozen=True)
class BreedingSettings:
    """Probabilities of variation (paper's Fig. 10 note), the tree limits and the breeder's fields.

    crossover : probability of subtree crossover per homologous chromosome pair.
    mutation : probability per node that its subtree is replaced by a random one.
    config : the primitives and tree limits.

    The remaining fields steer a `Breeder` (breeder.py) only; `Population` ignores them, so its
    results never change. `BreedingSettings.paper()` turns them all off (the paper's scheme).

    strength : gentle (0) ↔ wild (1) variation, mapped to crossover, mutation and mutation
        subtree depth by `Breeder`; None uses `crossover` and `mutation` as they are.
    screen : screen candidates for viability on a cheap low-resolution assembly.
    screen_n : grid size of that assembly (up to screen_n² objects).
    min_coverage : least share of the canvas (or surface) a viable candidate covers.
    min_objects : least number of objects a viable candidate places at `screen_n`.
    distinct : least share of differing footprint-raster cells between a candidate and each
        parent, kept individual and other candidate (below it they are near-duplicates).
    pool : number of viable candidates the shown offspring are chosen from, for diversity
        (farthest-point on their footprints); 0 takes the first ones.
    candidates : most candidates screened per generation (a count, never a time: the same seed
        gives the same generation on any machine).
    learning : rank the pool by a preference model fitted to the person's picks ("suggest").
    learn_after : generations with picks needed before the model ranks the pool.
    explore : slots of every generation left to exploration while the model ranks the pool.
    """

    crossover: float = 0.25
    mutation: float = 0.01
    config: GPConfig = DEFAULT_CONFIG
    strength: float | None = 0.5
    screen: bool = True
    screen_n: int = 48
    min_coverage: float = 0.05
    min_objects: int = 20
    distinct: float = 0.03
    pool: int = 36
    candidates: int = 144
    learning: bool = True
    learn_after: int = 2
    explore: int = 2

    def __post_init__(self):
        for name in ("crossover", "mutation", "min_coverage", "distinct"):
            p = getattr(self, name)
            if not 0.0 <= p <= 1.0:
                raise EvolutionError(f"{name} probability must be in [0, 1], got {p}")
        if self.strength is not None and not 0.0 <= self.strength <= 1.0:
            raise EvolutionError(
                f"strength must be in [0, 1] (gentle to wild), got {self.strength}"
            )
        for name, least in (
            ("screen_n", 4),
            ("min_objects", 0),
            ("pool", 0),
            ("candidates", 1),
            ("learn_after", 1),
            ("explore", 0),
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                raise EvolutionError(f"{name} must be a whole number ≥ {least}, got {value!r}")

    @classmethod
    def paper(cls, config: GPConfig = DEFAULT_CONFIG) -> BreedingSettings:
        """The paper's exact scheme (pm 0.01, pc 0.25): no screening, pool, strength or learning."""
        return cls(
            crossover=0.25,
            mutation=0.01,
            config=config,
            strength=None,
            screen=False,
            pool=0,
            learning=False,
        )

    @property
    def is_paper(self) -> bool:
        """Whether a `Breeder` with these settings is the paper's scheme (a plain `Population`)."""
        return self.strength is None and not self.screen and not self.pool and not self.learning

    def to_dict(self) -> dict:
        """JSON-compatible fields (the tree limits too), read back by `from_dict`."""
        doc = {f.name: getattr(self, f.name) for f in fields(self) if f.name != "config"}
        doc["config"] = {
            f.name: list(v) if isinstance(v := getattr(self.config, f.name), tuple) else v
            for f in fields(self.config)
            if f.init
        }
        return doc

    @classmethod
    def from_dict(cls, doc: dict) -> BreedingSettings:
        """Settings from `to_dict`'s document; unknown keys are an EvolutionError naming them."""
        if not isinstance(doc, dict):
            raise EvolutionError("breeding settings must be a JSON object")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(doc) - known)
        if unknown:
            raise EvolutionError(f"unknown breeding setting {unknown[0]!r}")
        values = dict(doc)
        if "config" in values:
            try:
                config = {
                    k: tuple(v) if isinstance(v, list) else v for k, v in values["config"].items()
                }
                values["config"] = GPConfig(**config)
            except (TypeError, ValueError, AttributeError) as e:
                raise EvolutionError(f"breeding settings: bad tree limits ({e})") from None
        try:
            return cls(**values)
        except TypeError as e:
            raise EvolutionError(f"breeding settings: {e}") from None


def new_seed() -> int:
    """A fresh seed to record when the person gave none."""
    return secrets.randbits(63)


@dataclass(frozen=True)
class Selection:
    """The person's choices on a generation, from which the next one is bred.

    parents : indices of the parents (one or more, in the order chosen).
    keep : indices of individuals copied unchanged into the next generation.
    locked : chromosomes not varied in the step (canonical names).
    replicate : (index, chromosome) whose chromosome is copied into every offspring, or None.

    Construction checks the types and chromosome names; `validate(size)` checks the indices
    against a population. `to_dict` / `from_dict` is the one serialisation (store, session
    exports, studio).
    """

    parents: tuple[int, ...] = ()
    keep: tuple[int, ...] = ()
    locked: tuple[str, ...] = ()
    replicate: tuple[int, str] | None = None

    def __post_init__(self):
        object.__setattr__(self, "parents", _indices(self.parents, "parents"))
        object.__setattr__(self, "keep", _indices(self.keep, "keep"))
        if isinstance(self.locked, str) or not isinstance(self.locked, (list, tuple)):
            raise EvolutionError(f"locked must be a list of chromosomes, not {self.locked!r}")
        object.__setattr__(self, "locked", tuple(check_chromosome(c) for c in self.locked))
        rep = self.replicate
        if rep is not None:
            if not isinstance(rep, (list, tuple)) or len(rep) != 2:
                raise EvolutionError(f"replicate must be [index, chromosome], not {rep!r}")
            (index,) = _indices([rep[0]], "replicate")
            object.__setattr__(self, "replicate", (index, check_chromosome(rep[1])))

    def validate(self, size: int) -> Selection:
        """This selection if every index lies in a population of `size`, else EvolutionError."""
        for key in ("parents", "keep"):
            bad = [i for i in getattr(self, key) if not 0 <= i < size]
            if bad:
                raise EvolutionError(f"{key} must be indices 0–{size - 1}, got {bad[0]}")
        if self.replicate is not None and not 0 <= self.replicate[0] < size:
            raise EvolutionError(
                f"replicate must be [index, chromosome] with an index 0–{size - 1}, "
                f"got {self.replicate[0]}"
            )
        return self

    def to_dict(self) -> dict:
        """JSON-ready: `{"parents": [i, …], "keep": [i, …], "locked": [c, …], "replicate": [i, c]}`
        (`replicate` None when unset)."""
        return {
            "parents": list(self.parents),
            "keep": list(self.keep),
            "locked": list(self.locked),
            "replicate": list(self.replicate) if self.replicate is not None else None,
        }

    @classmethod
    def from_dict(cls, d) -> Selection:
        """A selection from `to_dict`'s form (missing keys: empty); EvolutionError if malformed."""
        if not isinstance(d, dict):
            raise EvolutionError(f"a selection must be an object, not {type(d).__name__}")
        unknown = set(d) - {"parents", "keep", "locked", "replicate"}
        if unknown:
            raise EvolutionError(f"a selection has no field {sorted(unknown)[0]!r}")
        return cls(
            d.get("parents") or (),
            d.get("keep") or (),
            d.get("locked") or (),
            d.get("replicate") or None,
        )


def _indices(values, key: str) -> tuple[int, ...]:
    """A tuple of individual indices (whole numbers ≥ 0), or EvolutionError naming `key`."""
    if isinstance(values, (str, bytes)) or not isinstance(values, (list, tuple)):
        raise EvolutionError(f"{key} must be a list of indices, not {values!r}")
    out = []
    for i in values:
        if isinstance(i, bool) or not isinstance(i, (int, np.integer)) or i < 0:
            raise EvolutionError(f"{key} must be indices 0 or more, not {i!r}")
        out.append(int(i))
    return tuple(out)


@dataclass(frozen=True)
class Population:
    """One generation: an ordered list of distinct genomes.

    generation : 0 for a random population, +1 per breeding step.
    seed : the seed of the step that made it (replaying it gives the same generation).
    """

    individuals: tuple[Genome, ...]
    generation: int = 0
    seed: int | None = None
    settings: BreedingSettings = field(default_factory=BreedingSettings, compare=False)

    def __post_init__(self):
        object.__setattr__(self, "individuals", tuple(self.individuals))

    def __len__(self) -> int:
        return len(self.individuals)

    def __getitem__(self, i: int) -> Genome:
        return self.individuals[i]

    def __iter__(self):
        return iter(self.individuals)

    # -- creation ----------------------------------------------------------------------------
    @classmethod
    def random(
        cls,
        size: int = DEFAULT_SIZE,
        *,
        seed: int | None = None,
        settings: BreedingSettings | None = None,
    ) -> Population:
        """`size` distinct random genomes (ramped half-and-half per chromosome)."""
        if size < 1:
            raise EvolutionError(f"population size must be at least 1, got {size}")
        settings = settings or BreedingSettings()
        seed = new_seed() if seed is None else int(seed)
        rng = fast(np.random.default_rng(seed))  # local: its scalar draws the quick way
        seen: set[Genome] = set()
        out: list[Genome] = []
        while len(out) < size:
            g = Genome.random(rng, config=settings.config)
            if g in seen:
                continue
            seen.add(g)
            out.append(g.with_meta(operator="random", parents=[], generation=0, seed=seed))
        return cls(tuple(out), 0, seed, settings)

    # -- breeding ----------------------------------------------------------------------------
    def breed(
        self,
        select: Selection | Sequence[int] = (),
        *,
        keep: Sequence[int] = (),
        lock: Sequence[str] = (),
        replicate: tuple[int, str] | None = None,
        seed: int | None = None,
        size: int | None = None,
        settings: BreedingSettings | None = None,
    ) -> Population:
        """The next generation from the person's choices.

        Parameters
        ----------
        select : a `Selection` (then `keep`, `lock` and `replicate` stay unset), or the indices
            of the parents (one or more). Offspring come in pairs from subtree
            crossover of two parents (per chromosome with `settings.crossover`), then per-node
            mutation; with a single parent, mutation only.
        keep : indices of individuals copied unchanged into the next generation (first).
        lock : chromosomes not varied in this step (inherited unchanged from a parent).
        replicate : (index, chromosome): that individual's chromosome is copied into every
            offspring and each copy mutated (paper §4.2). Without parents, the offspring are the
            current individuals (except kept ones) with the replicated chromosome.
        seed : seed of this step (a fresh one is drawn and recorded when None).
        size : size of the next generation (default: this one's).
        """
        if isinstance(select, Selection):
            if keep or lock or replicate is not None:
                raise EvolutionError(
                    "give either a Selection or parents with keep/lock/replicate, not both"
                )
            select, keep, lock, replicate = (
                select.parents,
                select.keep,
                select.locked,
                select.replicate,
            )
        settings = settings or self.settings
        size = len(self) if size is None else int(size)
        select = [self._index(i, "parent") for i in select]
        keep = list(dict.fromkeys(self._index(i, "kept individual") for i in keep))
        locked = {check_chromosome(c) for c in lock}
        free = [c for c in CHROMOSOMES if c not in locked]
        rep = None
        if replicate is not None:
            rep = (
                self._index(replicate[0], "replicated individual"),
                check_chromosome(replicate[1]),
            )
            if rep[1] in locked:
                raise EvolutionError(f"chromosome {rep[1]!r} is both locked and replicated")
        if not select and rep is None:
            raise EvolutionError("select at least one parent (or replicate a chromosome)")
        if len(keep) > size:
            raise EvolutionError(f"cannot keep {len(keep)} individuals in a generation of {size}")
        if not free:
            if len(keep) < size:
                raise EvolutionError(
                    "every chromosome is locked: nothing can vary to make new individuals"
                )
        seed = new_seed() if seed is None else int(seed)
        rng = fast(np.random.default_rng(seed))  # local: its scalar draws the quick way
        generation = self.generation + 1

        out: list[Genome] = []
        seen: set[Genome] = set()
        for i in keep:
            g = self.individuals[i]
            if g in seen:
                continue
            seen.add(g)
            out.append(
                g.with_meta(operator="keep", parents=[g.id], generation=generation, seed=seed)
            )

        bases = [i for i in range(len(self)) if i not in keep]
        slot = 0
        pending: list[Genome] = []
        attempts = 0
        while len(out) < size:
            if attempts > _ATTEMPTS * size:
                raise EvolutionError(
                    "could not produce enough distinct individuals with these choices"
                )
            attempts += 1
            if not pending:
                pending = self._offspring(select, bases, slot, free, rep, rng, settings)
                slot += 1
            child = pending.pop(0)
            if child in seen:
                vary = [rep[1]] if (rep is not None and not select) else free
                c = vary[int(rng.integers(len(vary)))]
                child = child.with_tree(c, mut_one(child[c], rng=rng, config=settings.config))
                if child in seen:
                    continue
            seen.add(child)
            out.append(child.with_meta(generation=generation, seed=seed))
        return Population(tuple(out), generation, seed, settings)

    def _offspring(self, select, bases, slot, free, rep, rng, settings) -> list[Genome]:
        """One or two new genomes (a crossover pair), before the duplicate check."""
        config = settings.config
        if select:
            a = (
                self.individuals[select[slot % len(select)]]
                if len(select) > 1
                else self.individuals[select[0]]
            )
            if len(select) > 1:
                others = [s for s in select if self.individuals[s] != a] or select
                b = self.individuals[others[int(rng.integers(len(others)))]]
            else:
                b = a
            t1, t2 = dict(a.trees), dict(b.trees)
            crossed = False
            for c in free:
                if a is not b and rng.random() < settings.crossover:
                    t1[c], t2[c] = cx_subtree(a[c], b[c], rng=rng, max_depth=config.max_depth)
                    crossed = True
            for t in (t1, t2):
                for c in free:
                    t[c] = mut_subtree(t[c], rng=rng, probability=settings.mutation, config=config)
            operator = "crossover+mutation" if crossed else "mutation"
            parents = list(dict.fromkeys([a.id, b.id]))
            children = [Genome(t1, {"operator": operator, "parents": parents})]
            if a is not b:
                children.append(
                    Genome(t2, {"operator": operator, "parents": list(reversed(parents))})
                )
        else:
            base = self.individuals[bases[slot % len(bases)]] if bases else self.individuals[rep[0]]
            children = [Genome(base.trees, {"operator": "replication", "parents": [base.id]})]
        if rep is not None:
            src = self.individuals[rep[0]]
            out = []
            for child in children:
                tree = mut_one(src[rep[1]], rng=rng, config=config)
                parents = list(dict.fromkeys(child.meta["parents"] + [src.id]))
                op = child.meta["operator"]
                op = op if op == "replication" else f"{op}+replication"
                out.append(
                    child.with_tree(rep[1], tree, parents=parents, operator=op, replicated=rep[1])
                )
            children = out
        return children

    def with_genome(
        self, genome: Genome, slot: int | None = None, *, settings: BreedingSettings | None = None
    ) -> Population:
        """The next generation: this one with `genome` put in `slot` (default: the last).

        The newcomer records `operator="import"` and itself as parent; the generation has no seed.
        """
        slot = len(self) - 1 if slot is None else self._index(slot, "slot")
        if genome in self.individuals:
            raise EvolutionError("that genome is already in this generation")
        generation = self.generation + 1
        individuals = list(self.individuals)
        individuals[slot] = genome.with_meta(
            operator="import", parents=[genome.id], generation=generation
        )
        return Population(tuple(individuals), generation, None, settings or self.settings)

    def _index(self, i, what: str) -> int:
        try:
            k = int(i)
        except (TypeError, ValueError):
            raise EvolutionError(f"{what} index {i!r} is not a number") from None
        if not 0 <= k < len(self):
            raise EvolutionError(f"{what} index {k} is out of range (0–{len(self) - 1})")
        return k

    # -- folders -----------------------------------------------------------------------------
    def save(self, folder: str | os.PathLike) -> list[Path]:
        """Write one genome file per individual, `00.json`, `01.json`, … (0-based index)."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        width = max(2, len(str(len(self) - 1)))
        for old in folder.glob("*.json"):
            if _FILE.match(old.name):
                old.unlink()
        return [g.save(folder / f"{i:0{width}d}.json") for i, g in enumerate(self.individuals)]

    @classmethod
    def load(
        cls, folder: str | os.PathLike, *, settings: BreedingSettings | None = None
    ) -> Population:
        """Read a population folder written by `save` (files named by 0-based index)."""
        folder = Path(folder)
        if not folder.is_dir():
            raise GenomeError(f"{folder}: no such population folder")
        files = sorted((int(m.group(1)), p) for p in folder.iterdir() if (m := _FILE.match(p.name)))
        if not files:
            raise GenomeError(f"{folder}: no genome files (expected 00.json, 01.json, …)")
        indices = [i for i, _ in files]
        if indices != list(range(len(files))):
            missing = sorted(set(range(max(indices) + 1)) - set(indices))
            raise GenomeError(
                f"{folder}: genome files are not numbered 0…{len(files) - 1} "
                f"(missing {missing[0]:02d}.json)"
            )
        genomes = [Genome.load(p) for _, p in files]
        generation = max(
            _whole(g.meta.get("generation"), p, "generation")
            for g, (_, p) in zip(genomes, files, strict=True)
        )
        seed = genomes[0].meta.get("seed")
        seed = None if seed is None else _whole(seed, files[0][1], "seed")
        return cls(tuple(genomes), generation, seed, settings or BreedingSettings())


def _whole(value, path, key: str) -> int:
    """A metadata number of a genome file, or a GenomeError naming the file and the key."""
    if value is None:
        return 0
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise GenomeError(f"{path}: meta.{key} must be a whole number, not {type(value).__name__}")
    try:
        number = int(value)
    except (TypeError, ValueError):
        raise GenomeError(f"{path}: meta.{key} must be a whole number, not {value!r}") from None
    if (isinstance(value, float) and number != value) or number < 0:  # exact for 63-bit ints
        raise GenomeError(f"{path}: meta.{key} must be a non-negative whole number, not {value!r}")
    return number
