"""Parse and format expression trees in the paper's notation, e.g. `max(1.79, +(image, x))`.

Names are case-insensitive on input; `format_tree` writes the canonical lower-case names and the
shortest decimal that reads back to the same constant, so `parse(format_tree(t)) == t`.
Parsing is a small recursive-descent reader: no text is ever evaluated as code. Formatting lives
beside the tree (`gp/tree.py`, which prints itself with it) and is re-exported here.
"""

from __future__ import annotations

import math
import re

from assemblage.errors import ParseError
from assemblage.gp.primitives import ALIASES, FUNCTIONS, TERMINALS
from assemblage.gp.tree import Token, Tree
from assemblage.gp.tree import format_constant as format_constant  # re-exported: the text form
from assemblage.gp.tree import format_tree as format_tree  # re-exported: the text form

#: Deepest nesting the parser accepts (far above any depth limit used in evolution).
MAX_NESTING = 200
#: Longest text the parser accepts, in characters.
MAX_LENGTH = 200_000

_NUMBER = re.compile(r"[+-]?(?:\d+\.?\d*|\.\d+)(?:[eE][+-]?\d+)?")
_NAME = re.compile(r"[A-Za-z_][A-Za-z_0-9]*")
_SYMBOLS = "+-*%/×–−"
_NAMES = {name.lower(): name for name in list(FUNCTIONS) + list(TERMINALS)}


def parse(text: str) -> Tree:
    """Read one expression in the paper's notation.

    Raises
    ------
    ParseError
        For unknown names, wrong arity, unbalanced parentheses, stray characters or an empty text;
        the message names the 0-based position.
    """
    if not isinstance(text, str):
        raise ParseError("expected expression text", repr(text), 0)
    if len(text) > MAX_LENGTH:
        raise ParseError(f"expression longer than {MAX_LENGTH} characters", text[:60], MAX_LENGTH)
    reader = _Reader(text)
    tokens: list[Token] = []
    reader.expression(tokens, 0)
    reader.skip_space()
    if reader.pos != len(text):
        raise ParseError(f"unexpected {text[reader.pos]!r} after the expression", text, reader.pos)
    return Tree(tokens)


class _Reader:
    def __init__(self, text: str):
        self.text = text
        self.pos = 0

    def skip_space(self) -> None:
        while self.pos < len(self.text) and self.text[self.pos].isspace():
            self.pos += 1

    def error(self, message: str, pos: int | None = None) -> ParseError:
        return ParseError(message, self.text, self.pos if pos is None else pos)

    def expect(self, char: str, context: str) -> None:
        self.skip_space()
        if self.pos >= len(self.text):
            raise self.error(f"expected {char!r} {context} but the text ended")
        if self.text[self.pos] != char:
            raise self.error(f"expected {char!r} {context}, found {self.text[self.pos]!r}")
        self.pos += 1

    def expression(self, tokens: list[Token], nesting: int) -> None:
        if nesting > MAX_NESTING:
            raise self.error(f"expression nests deeper than {MAX_NESTING} levels")
        self.skip_space()
        text, start = self.text, self.pos
        if start >= len(text):
            raise self.error("expected an expression but the text ended")
        char = text[start]
        number = _NUMBER.match(text, start)
        if number and not (char in "+-" and self._symbol_is_function(start)):
            value = float(number.group())
            if not math.isfinite(value):
                raise self.error(f"constant {number.group()!r} is not finite")
            tokens.append(value)
            self.pos = number.end()
            return
        if char in _SYMBOLS:
            name = ALIASES.get(char, char)
            self.pos += 1
        else:
            match = _NAME.match(text, start)
            if not match:
                raise self.error(f"unexpected {char!r}, expected a name, a number or '('")
            word = match.group()
            name = _NAMES.get(word.lower())
            if name is None:
                raise self.error(f"unknown name {word!r}")
            self.pos = match.end()
        f = FUNCTIONS.get(name)
        if f is None:  # a terminal; tolerate an empty argument list: x()
            self.skip_space()
            if self.pos < len(text) and text[self.pos] == "(":
                save = self.pos
                self.pos += 1
                self.skip_space()
                if self.pos < len(text) and text[self.pos] == ")":
                    self.pos += 1
                else:
                    raise self.error(f"{name!r} takes no arguments", save)
            tokens.append(name)
            return
        tokens.append(name)
        self.expect("(", f"after {name!r}")
        for k in range(f.arity):
            if k:
                self.skip_space()
                if self.pos < len(text) and text[self.pos] == ")":
                    raise self.error(f"{name!r} takes {f.arity} arguments, got {k}")
                self.expect(",", f"between the arguments of {name!r}")
            self.skip_space()
            if self.pos < len(text) and text[self.pos] in ",)":
                raise self.error(f"missing argument {k + 1} of {name!r}")
            self.expression(tokens, nesting + 1)
        self.skip_space()
        if self.pos < len(text) and text[self.pos] == ",":
            raise self.error(f"{name!r} takes {f.arity} argument{'s' * (f.arity > 1)}, got more")
        self.expect(")", f"to close {name!r}")

    def _symbol_is_function(self, start: int) -> bool:
        """A leading '+' or '-' is a function when '(' follows it, else a sign."""
        j = start + 1
        while j < len(self.text) and self.text[j].isspace():
            j += 1
        return j < len(self.text) and self.text[j] == "("
