"""Expression trees as immutable prefix-ordered token tuples, with subtree access and replacement.

A token is a function name (`"max"`, `"+"`), a terminal name (`"x"`, `"image"`) or a float
constant. Trees compare and hash by their tokens, so identical expressions are equal anywhere.
Depth counts edges: a lone terminal has depth 0.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

from assemblage.gp.primitives import FUNCTIONS, TERMINALS, arity

Token = str | float


class Tree:
    """An expression tree in prefix order.

    Parameters
    ----------
    tokens : sequence of str | float
        Function and terminal names (lower case, canonical) and float constants, in prefix order.
        The sequence must form exactly one complete tree.
    """

    __slots__ = ("tokens", "_ends", "_depths", "_hash")

    def __init__(self, tokens: Sequence[Token]):
        tokens = tuple(float(t) if not isinstance(t, str) else t for t in tokens)
        if not tokens:
            raise ValueError("a tree needs at least one token")
        for t in tokens:
            if isinstance(t, str) and t not in FUNCTIONS and t not in TERMINALS:
                raise ValueError(f"unknown primitive {t!r}")
        self.tokens: tuple[Token, ...] = tokens
        self._ends: tuple[int, ...] | None = None
        self._depths: tuple[int, ...] | None = None
        self._hash: int | None = None
        if self._subtree_ends()[0] != len(tokens):
            raise ValueError("tokens do not form exactly one tree")

    # -- structure ---------------------------------------------------------------------------
    def _subtree_ends(self) -> tuple[int, ...]:
        if self._ends is None:
            ends = [0] * len(self.tokens)
            stack: list[int] = []
            for i in range(len(self.tokens) - 1, -1, -1):
                k = arity(self.tokens[i])
                if k == 0:
                    ends[i] = i + 1
                else:
                    if len(stack) < k:
                        raise ValueError("tokens do not form exactly one tree")
                    for _ in range(k):
                        end = stack.pop()
                    ends[i] = end
                stack.append(ends[i])
            if len(stack) != 1:
                raise ValueError("tokens do not form exactly one tree")
            self._ends = tuple(ends)
        return self._ends

    def node_depths(self) -> tuple[int, ...]:
        """Depth of every node (root = 0), in prefix order."""
        if self._depths is None:
            depths = [0] * len(self.tokens)
            stack = [0]  # depth of the next node to read
            for i, t in enumerate(self.tokens):
                d = stack.pop()
                depths[i] = d
                stack.extend([d + 1] * arity(t))
            self._depths = tuple(depths)
        return self._depths

    def subtree_end(self, i: int) -> int:
        """Index one past the last token of the subtree rooted at node `i`."""
        return self._subtree_ends()[i]

    def subtree(self, i: int) -> Tree:
        """The subtree rooted at node `i`."""
        return Tree(self.tokens[i : self.subtree_end(i)])

    def replace(self, i: int, other: Tree) -> Tree:
        """A new tree with the subtree at node `i` replaced by `other`."""
        return Tree(self.tokens[:i] + other.tokens + self.tokens[self.subtree_end(i) :])

    def subtree_height(self, i: int) -> int:
        """Height of the subtree rooted at node `i` (0 for a leaf)."""
        depths = self.node_depths()
        return max(depths[i : self.subtree_end(i)]) - depths[i]

    @property
    def size(self) -> int:
        """Number of nodes."""
        return len(self.tokens)

    @property
    def depth(self) -> int:
        """Longest root-to-leaf path, in edges."""
        return max(self.node_depths())

    def children(self, i: int = 0) -> list[int]:
        """Indices of the children of node `i`."""
        out = []
        j = i + 1
        for _ in range(arity(self.tokens[i])):
            out.append(j)
            j = self.subtree_end(j)
        return out

    def __iter__(self) -> Iterator[Token]:
        return iter(self.tokens)

    def __len__(self) -> int:
        return len(self.tokens)

    # -- value semantics --------------------------------------------------------------------
    def __eq__(self, other: object) -> bool:
        return isinstance(other, Tree) and self.tokens == other.tokens

    def __hash__(self) -> int:
        if self._hash is None:
            self._hash = hash(self.tokens)
        return self._hash

    def __repr__(self) -> str:
        return f"Tree({format_tree(self)!r})"

    def __str__(self) -> str:
        return format_tree(self)


# -- text form (parsing is in gp/text.py) -------------------------------------------------------
def format_tree(tree: Tree) -> str:
    """Write a tree in the paper's notation with canonical names."""
    out: list[str] = []
    _format(tree.tokens, 0, out)
    return "".join(out)


def format_constant(value: float) -> str:
    """Shortest decimal text that parses back to `value`."""
    text = repr(float(value))
    return "0.0" if text == "-0.0" else text


def _format(tokens, i: int, out: list[str]) -> int:
    token = tokens[i]
    if not isinstance(token, str):
        out.append(format_constant(token))
        return i + 1
    f = FUNCTIONS.get(token)
    out.append(token)
    if f is None:
        return i + 1
    out.append("(")
    j = i + 1
    for k in range(f.arity):
        if k:
            out.append(", ")
        j = _format(tokens, j, out)
    out.append(")")
    return j
