"""Expression-based genetic programming: trees, text form, generation, variation, evaluation."""

from assemblage.gp.evaluate import Domain, evaluate
from assemblage.gp.generate import (
    DEFAULT_CONFIG,
    GPConfig,
    gen_full,
    gen_grow,
    gen_ramped,
    random_tree,
)
from assemblage.gp.primitives import FUNCTIONS, TERMINALS
from assemblage.gp.text import format_tree, parse
from assemblage.gp.tree import Tree
from assemblage.gp.variation import cx_subtree, mut_one, mut_subtree

__all__ = [
    "DEFAULT_CONFIG",
    "Domain",
    "FUNCTIONS",
    "GPConfig",
    "TERMINALS",
    "Tree",
    "cx_subtree",
    "evaluate",
    "format_tree",
    "gen_full",
    "gen_grow",
    "gen_ramped",
    "mut_one",
    "mut_subtree",
    "parse",
    "random_tree",
]
