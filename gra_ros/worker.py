"""The analysis thread: wakes on a request, waits out a burst (debounce), coalesces every request that arrived
meanwhile into one run, and stops promptly.

``request(settle=True)`` is for meshes and parameters (they come in bursts): the run waits until the inputs have
been quiet for ``debounce()`` seconds, not counting time spent converting a mesh (``holding``), so a latched scene
arriving at start lands in one analysis, never as a partial scene (capped at ``MAX_SETTLE_S``, so a steady
stream of meshes is still analysed). Poses use ``settle=False`` and run at once, with whatever meshes are in.
A request that arrives during a run triggers exactly one more run, so nothing is lost and nothing queues up.
``stop()`` wakes the thread; a run in progress finishes on its own (the thread is a daemon, so it never holds the
process), and ``stopping`` lets the run skip its publishing.
"""

from __future__ import annotations

import threading
import time
from contextlib import contextmanager
from typing import Callable, Iterator

MAX_SETTLE_S = 1.0  # a settling run waits at most this long (or 4 quiet periods) for its burst to end
BURST_WINDOW_S = 2.0  # an expected burst raises the quiet period this long (or 4 of its quiet periods) at most


class AnalysisWorker:
    def __init__(self, run: Callable[[], None], debounce: Callable[[], float],
                 on_error: Callable[[BaseException], None], name: str = "gra_analysis") -> None:
        self._run, self._debounce, self._on_error = run, debounce, on_error
        self._wake = threading.Condition()
        self._dirty = False
        self._settle = False
        self._stop = False
        self._busy = 0  # inputs being converted right now
        self._quiet = 0.0  # the current burst's quiet period when longer than the debounce
        self._quiet_until = 0.0  # monotonic time until which ``_quiet`` applies
        self._urgent = False  # a pose is waiting: stop waiting for quiet
        self._last = 0.0  # monotonic time of the last settling request or finished conversion
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> None:
        self._thread.start()

    def request(self, settle: bool = True) -> None:
        with self._wake:
            self._dirty = True
            if settle:
                self._settle, self._last = True, time.monotonic()
            else:
                self._urgent = True
            self._wake.notify()

    def expect_burst(self, quiet: float) -> None:
        """More input is on its way (a publisher just matched): a settling run waits ``quiet`` s of quiet (it is
        not itself a reason to run) while the burst can still be arriving. Only then: a publisher that matched
        minutes ago must not hold up its first mesh by ``quiet``."""
        with self._wake:
            self._quiet, self._last = max(self._quiet, quiet), time.monotonic()
            self._quiet_until = self._last + max(BURST_WINDOW_S, 4 * quiet)

    @contextmanager
    def holding(self) -> Iterator[None]:
        """An input is being converted (a mesh): a settling run waits for it and for the quiet after it."""
        with self._wake:
            self._busy += 1
        try:
            yield
        finally:
            with self._wake:
                self._busy -= 1
                self._last = time.monotonic()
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
                self._wait_for_quiet()
                if self._stop:
                    return False
            self._dirty = self._settle = self._urgent = False  # requests from here on trigger another run
            return True

    def _wait_for_quiet(self) -> None:
        """(lock held) Until no input was converted or requested for ``debounce()`` s, or MAX_SETTLE_S passed."""
        start = time.monotonic()
        while not self._stop:
            now = time.monotonic()
            debounce = max(0.0, float(self._debounce()), self._quiet if now < self._quiet_until else 0.0)
            quiet = now - self._last
            if self._urgent or now - start >= max(MAX_SETTLE_S, 4 * debounce) or \
                    (self._busy == 0 and quiet >= debounce):
                self._quiet = 0.0
                return
            self._wake.wait(timeout=0.05 if self._busy else max(0.001, debounce - quiet))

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
