"""Several arrays carved out of one huge-page-aligned allocation: a million objects' outputs
paid for by a few large page faults instead of thousands of small ones.

Memory fresh from the system costs a page fault per page at its first write. A million objects'
arrays are 4 to 12 MB each; allocated one by one they start wherever the allocator puts them, so
much of each lies outside the 2 MB-aligned ranges the kernel can back with huge pages, and is
faulted in 4 KB at a time (on this project's virtual machines ~5 µs a fault, 3-4× the cost per
byte of a huge page). Carved from one block that starts on a 2 MB boundary, they are backed by
huge pages wherever the system gives them (NumPy advises huge pages for allocations from 4 MB).

The arrays are views of the block, C-contiguous, each starting on a cache line; the block lives
as long as any of them does.

    position, colour = carve(((k, 3), np.float32), ((k, 3), np.float32))
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["HUGE_PAGE", "MIN_BYTES", "carve"]

#: Size (and alignment) of a huge page.
HUGE_PAGE = 2 << 20
#: Smallest total (bytes) carved from one block; below it each array is allocated on its own.
MIN_BYTES = 4 << 20
#: Alignment of each array in the block.
LINE = 64


def carve(*specs: tuple[tuple[int, ...], np.dtype]) -> list[np.ndarray]:
    """Uninitialised C-contiguous arrays of the given (shape, dtype), from one block aligned on
    a huge page where they total at least `MIN_BYTES` (plain `np.empty` arrays otherwise)."""
    sizes = [math.prod(shape) * np.dtype(dtype).itemsize for shape, dtype in specs]
    total = sum(-(-size // LINE) * LINE for size in sizes)
    if total < MIN_BYTES:
        return [np.empty(shape, dtype) for shape, dtype in specs]
    raw = np.empty(total + HUGE_PAGE, np.uint8)
    at = -raw.ctypes.data % HUGE_PAGE
    out = []
    for (shape, dtype), size in zip(specs, sizes, strict=True):
        out.append(raw[at : at + size].view(dtype).reshape(shape))
        at += -(-size // LINE) * LINE
    return out
