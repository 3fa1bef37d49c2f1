"""What every helper process of the node does first (the analysis workers, the answer processes, the request
process): leave Ctrl-C to its parent, end with its parent, run at a chosen priority; and where the analysis
workers and answer processes start from (``helper_context``). Kept free of heavy imports so that a light helper
starts fast."""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import select
import signal
import sys
import threading
from multiprocessing import forkserver, resource_tracker
from multiprocessing.context import BaseContext
from typing import Callable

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

    threading.Thread(target=exit_with, args=(parent,), name="gra_parent_watch", daemon=True).start()


def exit_with(parent: int, cancel: int | None = None) -> None:
    """End this process once process ``parent`` has ended (a grandparent too: the helpers forked by the fork server
    are its children, not the node's); return instead once the file descriptor ``cancel`` turns readable. A
    pidfd turns readable when its process ends, whoever reaps it."""
    waited = [] if cancel is None else [cancel]
    try:
        fd = os.pidfd_open(parent)
    except ProcessLookupError:
        os._exit(0)
    except OSError:  # no pidfd (a kernel before 5.3): ask for the process every half second
        while _alive(parent):
            if select.select(waited, [], [], 0.5)[0]:
                return
        os._exit(0)
    ready = select.select([fd, *waited], [], [])[0]
    os.close(fd)
    if fd in ready:
        os._exit(0)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # there, another user's
        pass
    return True


def name_process(name: str) -> None:
    """Show this process as ``name`` (15 characters at most) in ps, top and psutil's ``name()``."""
    with contextlib.suppress(OSError), open("/proc/self/comm", "w") as comm:
        comm.write(name[:15])


HELPER_PRELOAD = "gra_ros.core.helper_state"  # what the fork server imports before it forks any helper


class _Server:
    """The helpers' fork server of this process, started once (``start_helper_server``)."""

    lock = threading.Lock()
    thread: threading.Thread | None = None
    ready = threading.Event()
    context: BaseContext | None = None
    pid: int | None = None  # the server process's (multiprocessing keeps it privately)


def start_helper_server() -> None:
    """Start the helpers' fork server now (once per process; ``helper_context`` waits for it to be ready). It is
    started when the first helper is wanted: a restart whose analysis is all in the persistent cache starts it
    only after its first output (for the answer processes), so its imports never delay that output."""
    with _Server.lock:
        if _Server.thread is None:
            server = _launch()
            _Server.thread = threading.Thread(target=_probe, args=(server,), name="gra_helper_server", daemon=True)
            _Server.thread.start()


def _launch() -> BaseContext | None:
    """Start the fork server process (it then imports ``HELPER_PRELOAD``); None where that fails. It gets this
    process's module path and no other (PYTHONPATH, PYTHONSAFEPATH: a server started from a source checkout's
    directory would import that checkout instead), and SIGINT blocked: a terminal's Ctrl-C reaches the whole
    process group, and the server ignores SIGINT only after its imports (so do the helpers it forks until they
    ignore it themselves). The environment is changed only while the server is spawned."""
    try:
        server = multiprocessing.get_context("forkserver")
        server.set_forkserver_preload([HELPER_PRELOAD])
        env = {"PYTHONPATH": os.pathsep.join(p for p in sys.path if p), "PYTHONSAFEPATH": "1"}
        saved = {key: os.environ.get(key) for key in env}
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            resource_tracker.ensure_running()  # first: it unblocks SIGINT (and SIGTERM) on its way out
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            os.environ.update(env)
            forkserver.ensure_running()
            _Server.pid = getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None)
        finally:
            for key, value in saved.items():
                if value is None:
                    os.environ.pop(key, None)
                else:
                    os.environ[key] = value
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        return server
    except Exception:  # any failure here leaves the helpers spawned, as they always could be
        return None


def _probe(server: BaseContext | None) -> None:
    """Fork one helper that checks it runs this process's code: once it has started, the server has imported
    what the helpers use, and every later start takes milliseconds. Where that fails, helpers are spawned."""
    context: BaseContext = multiprocessing.get_context("spawn")
    try:
        if server is not None:
            probe = server.Process(target=_same_code, args=(__file__,), name="gra_helper_probe", daemon=True)
            mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            try:
                probe.start()
            finally:
                signal.pthread_sigmask(signal.SIG_SETMASK, mask)
            probe.join(30.0)
            if probe.exitcode == 0:
                context = server
            elif probe.exitcode is None:
                probe.kill()
    except Exception:  # any failure here leaves the helpers spawned, as they always could be
        pass
    finally:
        _Server.context = context
        _Server.ready.set()


def _same_code(expected: str) -> None:
    """The probe helper: exit status 0 where this module is the file ``expected`` (the server imported the same
    copy of gra_ros as the process that started it), 3 where not."""
    sys.exit(0 if os.path.realpath(__file__) == os.path.realpath(expected) else 3)


def helper_context(cancelled: Callable[[], bool] = lambda: False) -> BaseContext | None:
    """The multiprocessing context the analysis workers and answer processes start from: a fork server, spawned
    once (a fresh interpreter, so none of the node's DDS threads is ever copied), that has imported their modules
    and loaded their kernels (``helper_state``) and forks each helper from that state. A helper is ready in
    milliseconds instead of importing the core itself (~0.9 CPU-s each when spawned) and shares the server's pages
    until it writes them. Waits until the server is up (call it outside locks a stop takes); None if
    ``cancelled()`` is or turns true meanwhile (then no server is started for it). Where the server cannot start,
    the spawn context, as before."""
    if cancelled():
        return None
    start_helper_server()
    while not _Server.ready.wait(0.05):
        if cancelled():
            return None
    return None if cancelled() else _Server.context


def stop_helper_server() -> None:
    """End the fork server now (its node is stopping). It ends by itself once the node and its helpers have, and
    while it imports a thread of its own ends it when the node ends; but with numba's cache cold, compiling a
    kernel holds the GIL that thread needs for seconds, and the server holds the node's stdout and stderr until it
    ends. It never handles SIGTERM."""
    if _Server.pid is not None:
        with contextlib.suppress(OSError):
            os.kill(_Server.pid, signal.SIGTERM)
