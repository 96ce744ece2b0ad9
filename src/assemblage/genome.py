"""A genome: five named expression trees (type, rotation, size, x, y), its file format, lineage."""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from assemblage.errors import GenomeError, ParseError
from assemblage.gp.evaluate import Domain, evaluate, shared_domain
from assemblage.gp.generate import DEFAULT_CONFIG, GPConfig, generator, random_tree
from assemblage.gp.text import format_tree, parse
from assemblage.gp.tree import Tree

#: The chromosomes of the paper (§4.1), in order.
CHROMOSOMES: tuple[str, ...] = ("type", "rotation", "size", "x", "y")
FORMAT = "assemblage-genome/1"
#: Largest genome file read, in bytes.
MAX_FILE_BYTES = 4 * 1024 * 1024


def check_chromosome(name: str) -> str:
    """Canonical chromosome name, or a GenomeError naming the valid ones."""
    key = str(name).strip().lower()
    aliases = {"x-position": "x", "y-position": "y", "xposition": "x", "yposition": "y"}
    key = aliases.get(key, key)
    if key not in CHROMOSOMES:
        raise GenomeError(f"unknown chromosome {name!r} (expected one of {', '.join(CHROMOSOMES)})")
    return key


@dataclass(frozen=True, eq=False)
class Genome:
    """Five expression trees, one per chromosome, plus lineage metadata.

    Two genomes are equal when their trees are equal; metadata (parents, operator, seed) is
    carried along but does not take part in equality.

    Parameters
    ----------
    trees : mapping of chromosome name to Tree, all five present.
    meta : free-form JSON-compatible metadata; breeding records `parents` (genome ids),
        `operator` and `seed` here.
    """

    trees: Mapping[str, Tree]
    meta: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self):
        trees = dict(self.trees)
        missing = [c for c in CHROMOSOMES if c not in trees]
        extra = [c for c in trees if c not in CHROMOSOMES]
        if extra:
            raise GenomeError(
                f"unknown chromosome {extra[0]!r} (expected one of {', '.join(CHROMOSOMES)})"
            )
        if missing:
            raise GenomeError(f"missing chromosome {missing[0]!r}")
        for c in CHROMOSOMES:
            if not isinstance(trees[c], Tree):
                raise GenomeError(f"chromosome {c!r} is not an expression tree")
        object.__setattr__(self, "trees", {c: trees[c] for c in CHROMOSOMES})
        object.__setattr__(self, "meta", dict(self.meta))

    # -- construction ------------------------------------------------------------------------
    @classmethod
    def from_texts(cls, texts: Mapping[str, str], meta: Mapping[str, Any] | None = None) -> Genome:
        """Parse one expression per chromosome; errors name the chromosome."""
        trees = {}
        for name, text in texts.items():
            key = check_chromosome(name)
            try:
                trees[key] = parse(text)
            except ParseError as e:
                raise GenomeError(f"chromosome {key!r}: {e}") from None
        return cls(trees, meta or {})

    @classmethod
    def random(cls, rng=None, *, config: GPConfig = DEFAULT_CONFIG) -> Genome:
        """Five random trees by half-and-half (the paper's initial population)."""
        rng = generator(rng)
        return cls({c: random_tree(rng, config) for c in CHROMOSOMES}, {"operator": "random"})

    def with_tree(self, name: str, tree: Tree, **meta) -> Genome:
        """A copy with chromosome `name` replaced and metadata updated."""
        trees = dict(self.trees)
        trees[check_chromosome(name)] = tree
        return Genome(trees, {**self.meta, **meta})

    def operator_label(self) -> str:
        """How this genome came about, for captions: `random`, `keep`, `crossover+mutation`, ..."""
        return str(self.meta.get("operator", "unknown"))

    def with_meta(self, **meta) -> Genome:
        """A copy with metadata entries set (None removes an entry)."""
        merged = {**self.meta, **meta}
        return Genome(self.trees, {k: v for k, v in merged.items() if v is not None})

    # -- identity ----------------------------------------------------------------------------
    def texts(self) -> dict[str, str]:
        """Chromosome name -> expression text."""
        return {c: format_tree(t) for c, t in self.trees.items()}

    @property
    def id(self) -> str:
        """Content hash of the five expressions (12 hex digits): equal genomes share an id.

        Computed once per genome (its trees never change): printing five trees on every call was
        ~1.2 ms, ~200 calls per breed with the studio's previews."""
        cached = self.__dict__.get("_id")
        if cached is None:
            blob = json.dumps(self.texts(), sort_keys=True).encode()
            cached = hashlib.sha256(blob).hexdigest()[:12]
            object.__setattr__(self, "_id", cached)
        return cached

    def __getitem__(self, name: str) -> Tree:
        return self.trees[check_chromosome(name)]

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Genome) and all(
            self.trees[c] == other.trees[c] for c in CHROMOSOMES
        )

    def __hash__(self) -> int:
        return hash(tuple(self.trees[c] for c in CHROMOSOMES))

    def __repr__(self) -> str:
        body = ", ".join(f"{c}={format_tree(t)!r}" for c, t in self.trees.items())
        return f"Genome({body})"

    # -- files -------------------------------------------------------------------------------
    def to_dict(self) -> dict:
        """The JSON document of the genome file format."""
        doc = {"format": FORMAT, "id": self.id, "chromosomes": self.texts()}
        if self.meta:
            doc["meta"] = dict(self.meta)
        return doc

    @classmethod
    def from_dict(cls, doc: Any, *, source: str = "genome") -> Genome:
        """Read the genome file format; errors start with `source`."""
        if not isinstance(doc, dict):
            raise GenomeError(f"{source}: expected a JSON object with 'format' and 'chromosomes'")
        fmt = doc.get("format")
        if fmt != FORMAT:
            raise GenomeError(f"{source}: unknown format {fmt!r} (expected {FORMAT!r})")
        chromosomes = doc.get("chromosomes")
        if not isinstance(chromosomes, dict):
            raise GenomeError(f"{source}: 'chromosomes' must be an object of name: expression text")
        for name, text in chromosomes.items():
            if not isinstance(text, str):
                raise GenomeError(f"{source}: chromosome {name!r} must be expression text")
        meta = doc.get("meta", {})
        if not isinstance(meta, dict):
            raise GenomeError(f"{source}: 'meta' must be an object")
        try:
            return cls.from_texts(chromosomes, meta)
        except GenomeError as e:
            raise GenomeError(f"{source}: {e}") from None

    @classmethod
    def load(cls, path: str | os.PathLike) -> Genome:
        """Read a genome file (`.json`)."""
        path = Path(path)
        try:
            if path.is_dir():
                raise GenomeError(f"{path}: is a folder, expected a genome file")
            if path.exists() and not path.is_file():  # a named pipe or a device never ends
                raise GenomeError(f"{path}: not a regular file, expected a genome file")
            size = path.stat().st_size
            if size > MAX_FILE_BYTES:
                raise GenomeError(f"{path}: {size} bytes is too large for a genome file")
            raw = path.read_bytes()
        except FileNotFoundError:
            raise GenomeError(f"{path}: no such genome file") from None
        except PermissionError:
            raise GenomeError(f"{path}: permission denied") from None
        except IsADirectoryError:
            raise GenomeError(f"{path}: is a folder, expected a genome file") from None
        try:
            doc = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            raise GenomeError(f"{path}: not a text file (expected genome JSON)") from None
        except json.JSONDecodeError as e:
            raise GenomeError(
                f"{path}: not valid JSON ({e.msg} at line {e.lineno}, column {e.colno})"
            ) from None
        return cls.from_dict(doc, source=str(path))

    def save(self, path: str | os.PathLike) -> Path:
        """Write the genome file atomically (a crash never leaves half a file)."""
        from assemblage.fileio import write_atomic

        return write_atomic(path, json.dumps(self.to_dict(), indent=2) + "\n")

    # -- evaluation --------------------------------------------------------------------------
    def evaluate(
        self, canvas, n: int, *, avg_window: int = 5, memory_budget: int | None = None
    ) -> dict[str, np.ndarray]:
        """Evaluate the five chromosomes over an n×n grid on `canvas`.

        `memory_budget` (bytes; default `gp.evaluate`'s, 1 GiB or `$ASSEMBLAGE_GP_MEMORY_MB`)
        bounds what evaluation allocates: a genome that needs more raises a GenomeError.

        Returns
        -------
        dict of chromosome name -> (n, n) float32 array clipped to [0, 1].
        """
        return evaluate_genomes(
            [self], canvas, n, avg_window=avg_window, memory_budget=memory_budget
        )[0]


def domain_for(canvas, n: int, *, avg_window: int = 5) -> Domain:
    """The evaluation domain of `canvas` at grid size n (a canvas of None gives default maps).

    Built once per canvas, n and window and then reused (`gp.evaluate.shared_domain`).
    """
    maps = canvas.feature_maps(n) if canvas is not None else None
    return shared_domain(n, maps, avg_window=avg_window)


def evaluate_genomes(
    genomes: Sequence[Genome],
    canvas,
    n: int,
    *,
    avg_window: int = 5,
    domain: Domain | None = None,
    memory_budget: int | None = None,
) -> list[dict[str, np.ndarray]]:
    """Evaluate many genomes at once; identical subtrees anywhere in them are computed once.

    Returns one dict per genome, as `Genome.evaluate`.
    """
    domain = domain if domain is not None else domain_for(canvas, n, avg_window=avg_window)
    trees = [g.trees[c] for g in genomes for c in CHROMOSOMES]
    arrays = evaluate(trees, domain, memory_budget=memory_budget, clip=(0.0, 1.0))
    k = len(CHROMOSOMES)
    return [
        dict(zip(CHROMOSOMES, arrays[i * k : (i + 1) * k], strict=True))
        for i in range(len(genomes))
    ]
