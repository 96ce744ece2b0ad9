"""Timestamped events of the studio's work, for finding where a person's wait goes.

Off unless `$ASSEMBLAGE_STUDIO_TRACE` names a file: then every `span` (breeding, each view's
assembly, drawing, PNG encoding, stats) and every stall of the page's event loop longer than
`LAG` seconds is appended to it as one line, `<unix time> <thread> <what> <seconds> <fields>`
(a span's first field, `cpu=`, is its thread's CPU seconds in it: the rest of its time it
waited, for the GIL, the cores or the OpenGL thread), so the server's lines can be laid beside
the browser's clock (the servers `bench_studio.py` starts inherit the variable)."""

from __future__ import annotations

import asyncio
import os
import threading
import time
from contextlib import contextmanager

#: Environment variable naming the trace file (unset: no trace).
TRACE_ENV = "ASSEMBLAGE_STUDIO_TRACE"
#: Event-loop stalls reported, in seconds (a tick of `LAG_TICK` that came this much late).
LAG, LAG_TICK = 0.05, 0.02

_write_lock = threading.Lock()
_file = None


def enabled() -> bool:
    return bool(os.environ.get(TRACE_ENV))


def event(what: str, seconds: float | None = None, **fields) -> None:
    """Append one line to the trace (nothing when tracing is off)."""
    global _file
    if not enabled():
        return
    extra = " ".join(f"{k}={v}" for k, v in fields.items())
    took = "-" if seconds is None else f"{seconds:.3f}"
    line = f"{time.time():.3f} {threading.current_thread().name} {what} {took} {extra}\n"
    with _write_lock:
        if _file is None:
            _file = open(os.environ[TRACE_ENV], "a", buffering=1)  # noqa: SIM115 (kept open)
        _file.write(line)


@contextmanager
def span(what: str, **fields):
    """Trace how long the block took (when tracing is on)."""
    if not enabled():
        yield
        return
    start, cpu = time.perf_counter(), time.thread_time()
    try:
        yield
    finally:
        event(what, time.perf_counter() - start, cpu=f"{time.thread_time() - cpu:.3f}", **fields)


async def watch_loop() -> None:
    """Report each stall of the running event loop (a tick that came over `LAG` late)."""
    while True:
        start = time.perf_counter()
        await asyncio.sleep(LAG_TICK)
        late = time.perf_counter() - start - LAG_TICK
        if late > LAG:
            event("loop-stall", late)
