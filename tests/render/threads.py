"""Running a render in a thread, so a test can cancel, kill or interrupt it meanwhile."""

from __future__ import annotations

import threading


def render_in_thread(fn, **kwargs):
    """Run fn(**kwargs) in a thread; returns (thread, box) where box gets 'value' or 'error'."""
    box: dict = {}

    def target():
        try:
            box["value"] = fn(**kwargs)
        except BaseException as e:  # handed to the test
            box["error"] = e

    thread = threading.Thread(target=target, daemon=True)
    thread.start()
    return thread, box
