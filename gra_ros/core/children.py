"""What every helper process of the node does first (the analysis workers, the answer processes, the request
process): leave Ctrl-C to its parent, end with its parent, run at a chosen priority. Kept free of heavy imports so
that a light helper starts fast."""

from __future__ import annotations

import contextlib
import os
import signal
import threading
import time

WORKER_NICENESS = 10  # workers yield the cores to the node's own threads (pose intake, publishing, requests)


def worker_init(parent: int, niceness: int = WORKER_NICENESS) -> None:
    """A worker leaves Ctrl-C to its parent (which stops it), and ends when its parent (pid ``parent``) is gone: a
    node killed with SIGKILL cannot stop its workers, which would live on, orphaned, holding their memory. It runs
    at a lower priority than its parent (``niceness``): cold work in the background must not take the CPU from
    pose intake."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if niceness:
        with contextlib.suppress(OSError):
            os.nice(niceness)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, name="gra_parent_watch", daemon=True).start()


def name_process(name: str) -> None:
    """Show this process as ``name`` (15 characters at most) in ps, top and psutil's ``name()``."""
    with contextlib.suppress(OSError), open("/proc/self/comm", "w") as comm:
        comm.write(name[:15])
