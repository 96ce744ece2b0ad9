"""Expression trees as immutable prefix-ordered token tuples, with subtree access and replacement.

A token is a function name (`"max"`, `"+"`), a terminal name (`"x"`, `"image"`) or a float
constant. Trees compare and hash by their tokens, so identical expressions are equal anywhere.
Depth counts edges: a lone terminal has depth 0.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence

from assemblage.gp.primitives import FUNCTIONS, TERMINALS, arity

Token = str | float

#: Children of each function name (terminals and constants have none), looked up per token.
_ARITY: dict[str, int] = {name: f.arity for name, f in FUNCTIONS.items()}
#: Every name a token may be.
_KNOWN = frozenset(FUNCTIONS) | frozenset(TERMINALS)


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
        tokens = tuple(t if type(t) is str else _constant(t) for t in tokens)
        if not tokens:
            raise ValueError("a tree needs at least one token")
        for t in tokens:
            if type(t) is str and t not in _KNOWN:
                raise ValueError(f"unknown primitive {t!r}")
        self.tokens: tuple[Token, ...] = tokens
        self._ends: tuple[int, ...] | None = None
        self._depths: tuple[int, ...] | None = None
        self._hash: int | None = None
        if self._subtree_ends()[0] != len(tokens):
            raise ValueError("tokens do not form exactly one tree")

    @classmethod
    def _spliced(cls, tokens: Sequence[Token], *, names: bool = False) -> Tree:
        """A tree of tokens known to form exactly one tree (cut from trees, spliced of them, or
        grown by the generator): its structure is not walked until it is asked for. With
        `names`, the tokens are normalised and their names checked as `Tree(...)` does."""
        if names:
            tokens = tuple(t if type(t) is str else _constant(t) for t in tokens)
            for t in tokens:
                if type(t) is str and t not in _KNOWN:
                    raise ValueError(f"unknown primitive {t!r}")
        tree = object.__new__(cls)
        tree.tokens = tuple(tokens)
        tree._ends = tree._depths = tree._hash = None
        return tree

    # -- structure ---------------------------------------------------------------------------
    def _subtree_ends(self) -> tuple[int, ...]:
        if self._ends is None:
            tokens = self.tokens
            ends = [0] * len(tokens)
            stack: list[int] = []
            get = _ARITY.get
            for i in range(len(tokens) - 1, -1, -1):
                t = tokens[i]
                k = get(t, 0) if type(t) is str else 0
                if k == 0:
                    end = i + 1
                else:
                    if len(stack) < k:
                        raise ValueError("tokens do not form exactly one tree")
                    end = stack[-k]  # the last child's end: the deepest of the k popped
                    del stack[-k:]
                ends[i] = end
                stack.append(end)
            if len(stack) != 1:
                raise ValueError("tokens do not form exactly one tree")
            self._ends = tuple(ends)
        return self._ends

    def node_depths(self) -> tuple[int, ...]:
        """Depth of every node (root = 0), in prefix order."""
        if self._depths is None:
            depths = [0] * len(self.tokens)
            stack = [0]  # depth of the next node to read
            get = _ARITY.get
            for i, t in enumerate(self.tokens):
                d = stack.pop()
                depths[i] = d
                k = get(t, 0) if type(t) is str else 0
                if k:
                    stack.extend([d + 1] * k)
            self._depths = tuple(depths)
        return self._depths

    def subtree_end(self, i: int) -> int:
        """Index one past the last token of the subtree rooted at node `i`."""
        ends = self._ends
        return (ends if ends is not None else self._subtree_ends())[i]

    def subtree(self, i: int) -> Tree:
        """The subtree rooted at node `i`."""
        end = self.subtree_end(i)
        out = Tree._spliced(self.tokens[i:end])
        out._ends = tuple(e - i for e in self._ends[i:end])
        return out

    def replace(self, i: int, other: Tree) -> Tree:
        """A new tree with the subtree at node `i` replaced by `other`."""
        return Tree._spliced(self.tokens[:i] + other.tokens + self.tokens[self.subtree_end(i) :])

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


def _constant(t) -> Token:
    """A token that is not a plain str as the tree keeps it: a name given as a str subclass
    becomes a plain str (equal, same hash), anything else a float."""
    return str(t) if isinstance(t, str) else float(t)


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
