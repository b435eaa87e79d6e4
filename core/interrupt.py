"""Ctrl-C and SIGTERM as a request a long loop answers between its steps.

``with stop_requests() as stopped: ... if stopped(): ...``: inside, SIGINT and SIGTERM only
set a flag, so a step is never cut in half and the loop can checkpoint a consistent state.
A second Ctrl-C interrupts at once. Outside the main thread it changes nothing.
"""

from __future__ import annotations

import contextlib
import signal
import threading


@contextlib.contextmanager
def stop_requests():
    received: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield lambda: False
        return

    def handler(signum, frame):
        if received:  # asked twice: stop now
            raise KeyboardInterrupt
        received.append(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield lambda: bool(received)
    finally:
        for s, h in old.items():
            signal.signal(s, h)
