"""Exceptions (and warnings) raised by assemblage; each message is one line naming what is wrong.

AssemblageError                 base: the CLI and the studio show str(error) as one line
├── ParseError                  genome text that is not an expression of the function set
├── GenomeError                 a genome file or genome value that is not valid
├── InputError                  an input image or mesh that cannot be used
│   ├── LibraryError            an object library (file, entry or mesh) that cannot be used
│   └── LayoutError             a parametrisation method that failed on a mesh (the next is tried)
├── EvolutionError              a breeding request that cannot be carried out
├── OutputError                 an output path that cannot be written (e.g. a folder)
├── ExportError                 an export that cannot be written (format, option, size, tool)
│   └── MeshTooLargeError       a merged mesh above the hard size limit (unless forced)
├── RenderError                 POV-Ray or the preview could not render (binary, scene, settings)
│   ├── PreviewUnavailable      no OpenGL context for previews
│   └── RenderCancelled         a render cancelled by its event, callable or an interrupt
└── StoreError                  a session store problem: unknown session, bad name, bad import

UserWarning
├── ExportSizeWarning           a merged mesh large enough to be slow to write and open
└── PreviewFallbackWarning      previews rendered with POV-Ray because OpenGL is unavailable

The modules that raise them import the names from here, so `from assemblage.store import
StoreError`, `from assemblage.render.povray import RenderError` etc. keep working.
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


class LibraryError(InputError):
    """An object library (file, entry or mesh) that cannot be used."""


class LayoutError(InputError):
    """A parametrisation method that failed on this mesh (the next method is tried)."""


class EvolutionError(AssemblageError, ValueError):
    """A breeding request that cannot be carried out (bad index, nothing to vary, ...)."""


class OutputError(AssemblageError, ValueError):
    """An output path that cannot be written (a folder where a file is expected, ...)."""


class ExportError(AssemblageError, ValueError):
    """An export that cannot be written (unknown format, bad option, too large, missing tool)."""


class MeshTooLargeError(ExportError):
    """A merged mesh above the hard size limit (pass `force=True` / `--force` to write it)."""


class RenderError(AssemblageError):
    """POV-Ray could not render the scene (missing binary, scene error, bad settings, timeout)."""


class PreviewUnavailable(RenderError):
    """No OpenGL context could be made for previews (no EGL, no driver, or disabled)."""


class RenderCancelled(RenderError):
    """The render was cancelled (by its `cancel` event or callable, or by an interrupt)."""


class StoreError(AssemblageError):
    """A session store problem: unknown session, bad name, bad import file."""


class ExportSizeWarning(UserWarning):
    """A merged mesh large enough that writing and opening it will be slow."""


class PreviewFallbackWarning(UserWarning):
    """Previews are rendered with POV-Ray because no OpenGL context could be made."""
