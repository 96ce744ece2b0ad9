"""Exceptions raised by assemblage; each message is one line naming what is wrong.

AssemblageError                 base: the CLI and the studio show str(error) as one line
├── ParseError                  genome text that is not an expression of the function set
├── GenomeError                 a genome file or genome value that is not valid
├── InputError                  an input image or mesh that cannot be used
├── EvolutionError              a breeding request that cannot be carried out
└── OutputError                 an output path that cannot be written (e.g. a folder)
"""

from __future__ import annotations


class AssemblageError(Exception):
    """Base class of every error that assemblage reports to a person."""


class ParseError(AssemblageError, ValueError):
    """Text that is not an expression; carries the 0-based `position` of the problem."""

    def __init__(self, message: str, text: str, position: int):
        self.reason = message
        self.text = text
        self.position = position
        snippet = text if len(text) <= 60 else text[:57] + "..."
        super().__init__(f"{message} at position {position} in {snippet!r}")


class GenomeError(AssemblageError, ValueError):
    """A genome or genome file that is not valid."""


class InputError(AssemblageError, ValueError):
    """An input file (image or mesh) that cannot be used."""


class EvolutionError(AssemblageError, ValueError):
    """A breeding request that cannot be carried out (bad index, nothing to vary, ...)."""


class OutputError(AssemblageError, ValueError):
    """An output path that cannot be written (a folder where a file is expected, ...)."""
