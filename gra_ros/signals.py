"""Ctrl-C and SIGTERM as a stop request, caught from an executable's first line.

An executable's imports (rclpy, trimesh, numba) take seconds on a busy machine, and trimesh's optional imports
catch BaseException: a Ctrl-C that came during them was swallowed and the tool then ran on, deaf to it. The entry
points (``entry.py``) therefore install this handler before importing anything heavy; ``runtime.StopRequest``
reads the same event, so a signal that came early stops the program as soon as its main loop starts. Only the
standard library is imported here.
"""

from __future__ import annotations

import os
import signal
import threading

_STOP = threading.Event()


def _handle(signum: int, _frame: object) -> None:
    if _STOP.is_set():  # asked twice: do not wait for anything
        os._exit(0)
    _STOP.set()


def install() -> threading.Event:
    """Route SIGINT and SIGTERM to the stop event (again: harmless); returns it."""
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handle)
    return _STOP
