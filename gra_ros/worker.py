"""The analysis thread: wakes on a request, waits out a burst (debounce), coalesces every request that arrived
meanwhile into one run, and stops promptly.

``request(settle=True)`` is for meshes and parameters (they come in bursts: wait ``debounce()`` seconds first);
poses use ``settle=False`` and run at once. A request that arrives during a run triggers exactly one more run, so
nothing is lost and nothing queues up. ``stop()`` wakes the thread; a run in progress finishes on its own (the
thread is a daemon, so it never holds the process), and ``stopping`` lets the run skip its publishing.
"""

from __future__ import annotations

import threading
import time
from typing import Callable


class AnalysisWorker:
    def __init__(self, run: Callable[[], None], debounce: Callable[[], float],
                 on_error: Callable[[BaseException], None], name: str = "gra_analysis") -> None:
        self._run, self._debounce, self._on_error = run, debounce, on_error
        self._wake = threading.Condition()
        self._dirty = False
        self._settle = False
        self._stop = False
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def request(self, settle: bool = True) -> None:
        with self._wake:
            self._dirty = True
            self._settle = self._settle or settle
            self._wake.notify()

    @property
    def superseded(self) -> bool:
        """A newer request is waiting (its run publishes everything again): skip optional work now."""
        with self._wake:
            return self._dirty or self._stop

    @property
    def stopping(self) -> bool:
        with self._wake:
            return self._stop

    def stop(self, timeout: float = 1.0) -> bool:
        """Ask the thread to end; True when it has ended within ``timeout`` (else a run is still finishing)."""
        with self._wake:
            self._stop = True
            self._wake.notify_all()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        return not self._thread.is_alive()

    def _next(self) -> bool:
        """Wait for a request (and, if it settles, for the burst to pass); False when stopping."""
        with self._wake:
            while not self._dirty and not self._stop:
                self._wake.wait()
            if self._stop:
                return False
            if self._settle:
                # every new request restarts nothing: the debounce runs from the first request of the burst
                self._wake.wait_for(lambda: self._stop, timeout=max(0.0, float(self._debounce())))
                if self._stop:
                    return False
            self._dirty = self._settle = False  # requests from here on trigger another run: none is lost
            return True

    def _loop(self) -> None:
        while self._next():
            try:
                self._run()
            except Exception as exc:  # never let the worker die: the last good result stays published
                if not self.stopping:
                    self._on_error(exc)


class RunLog:
    """One line per analysis: INFO after a mesh or parameter change, DEBUG for pose-driven ones, with an INFO
    summary of those every ``period`` seconds (a 100 Hz tracker must not flood the log)."""

    def __init__(self, info: Callable[[str], None], debug: Callable[[str], None], period: float = 30.0) -> None:
        self._info, self._debug, self._period = info, debug, period
        self._count, self._since = 0, time.monotonic()

    def record(self, line: str, structural: bool) -> None:
        if structural:
            self._info(line)
            return
        self._debug(line)
        self._count += 1
        elapsed = time.monotonic() - self._since
        if elapsed >= self._period:
            self._info(f"{self._count} pose-driven analyses in the last {elapsed:.0f} s; latest: {line}")
            self._count, self._since = 0, time.monotonic()
