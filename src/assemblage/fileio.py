"""Writing files so that a crash, a kill or a bad path never leaves half a file behind."""

from __future__ import annotations

import os
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from assemblage.errors import OutputError


@contextmanager
def atomic_path(path: str | os.PathLike, *, error: type[Exception] = OutputError) -> Iterator[Path]:
    """Yield a temporary path beside `path` (same suffix) that replaces `path` on success and is
    removed on failure. A folder at `path` is refused with `error`, naming `path`."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{path}: is a folder, expected a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp-{os.getpid()}-{threading.get_ident()}{path.suffix}")
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_atomic(path: str | os.PathLike, data: bytes | str) -> Path:
    """Write bytes (or UTF-8 text) to `path` atomically; returns the path."""
    with atomic_path(path) as tmp:
        if isinstance(data, str):
            tmp.write_text(data, encoding="utf-8")
        else:
            tmp.write_bytes(data)
    return Path(path)


#: Largest settings file (library, INI, cluster configuration) read.
MAX_TEXT_BYTES = 1024 * 1024


def read_text(
    path: str | os.PathLike,
    what: str,
    *,
    error: type[Exception] = OutputError,
    limit: int = MAX_TEXT_BYTES,
) -> str:
    """A small UTF-8 settings file, or `error` with one line naming `path` and `what` it should
    be (a noun without article: "INI file")."""
    path = Path(path)
    a_what = ("an " if what[:1].lower() in "aeiou" or what.startswith("INI") else "a ") + what
    try:
        if path.is_dir():
            raise error(f"{path}: is a folder, expected {a_what}")
        if path.exists() and not path.is_file():  # a named pipe or a device never ends
            raise error(f"{path}: not a regular file, expected {a_what}")
        if path.stat().st_size > limit:
            raise error(f"{path}: too large for {a_what} (more than {limit:,} bytes)")
        with open(path, "rb") as f:
            data = f.read(limit + 1)
        if len(data) > limit:
            raise error(f"{path}: too large for {a_what} (more than {limit:,} bytes)")
        return data.decode("utf-8")
    except FileNotFoundError:
        raise error(f"{path}: no such {what}") from None
    except UnicodeDecodeError:
        raise error(f"{path}: not a text file (expected {a_what})") from None
    except OSError as e:
        raise error(f"{path}: cannot read {a_what} ({e.strerror or e})") from None


def toml():
    """The TOML reader: `tomllib` (Python ≥ 3.11) or `tomli`."""
    try:
        import tomllib
    except ModuleNotFoundError:  # Python 3.10
        import tomli as tomllib
    return tomllib
