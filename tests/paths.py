"""Where the tests' data lives: inside the repository only (a clone has nothing beside it)."""

from pathlib import Path

DATA = Path(__file__).resolve().parent / "data"
#: Third-party test meshes with their attribution in `SOURCES.md`.
MESHES = DATA / "meshes"
#: Files written by earlier versions of assemblage, which must keep opening.
LEGACY = DATA / "legacy"
