"""Writing files so that a crash, a kill or a bad path never leaves half a file behind."""

from __future__ import annotations

import os
import threading
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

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
