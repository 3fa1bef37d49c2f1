"""Start-up and shutdown shared by gra_ros's executables: ROS initialised without rclpy's signal handlers, and
SIGINT / SIGTERM turned into a stop request that the main loop sees within one spin step.

rclpy's own handler shuts the context down from inside the signal, which left gra_node hanging in the executor's
wait while its analysis thread was busy (2 of 9 Ctrl-Cs) and made the tools print ExternalShutdownException
tracebacks. Here a signal only sets an event; the main loop then stops the worker, destroys the node and shuts
ROS down itself, and the process exits 0. A second signal while stopping exits at once.
"""

from __future__ import annotations

import contextlib
import ctypes
import faulthandler
import gc
import os
import sys
from typing import Callable

import rclpy
from rclpy.signals import SignalHandlerOptions

from . import signals

STOP_LIMIT_S = 5.0  # a node not gone this long after a stop request dumps its threads' stacks and exits (status 1)


class StopRequest:
    """Set by SIGINT / SIGTERM (and by ``set()``): ``signals``' event, which may be set already when a signal
    came while the program was still importing."""

    def __init__(self) -> None:
        self._event = signals.install()

    def set(self) -> None:
        self._event.set()

    def is_set(self) -> bool:
        return self._event.is_set()


def init(args: list[str] | None) -> StopRequest:
    """``rclpy.init`` without its signal handlers; returns the stop request the signals set."""
    stop = StopRequest()
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    return stop


def spin(executor, stop: StopRequest, step: float = 0.1, until: Callable[[], bool] | None = None) -> None:
    """Spin in ``step``-second slices until a signal, ROS shutdown or ``until()``."""
    while not stop.is_set() and rclpy.ok() and not (until and until()):
        executor.spin_once(timeout_sec=step)


def freeze_long_lived() -> None:
    """Move every object alive now into the garbage collector's permanent generation: what a node has built by
    this point (modules imported on first use, compiled kernels, its start-up scene's caches) lives as long as the
    node, and a full collection that traverses it again holds the GIL for 0.1-0.2 s, which delays pose intake and
    everything else. Call it at a few milestones (after the first publish, the first answer). The young
    generations are collected first (cheap); a full collection here would itself be such a pause."""
    if gc.isenabled():
        gc.collect(1)
        gc.freeze()


def shutdown(*nodes) -> None:
    for node in nodes:
        if node is not None:
            node.destroy_node()
    rclpy.try_shutdown()


def fail(program: str, message: str, code: int = 2) -> int:
    """One line on stderr (no traceback) and the exit status."""
    sys.stderr.write(f"{program}: {message}\n")
    return code


def exit_now(code: int) -> None:
    """End the process without interpreter finalisation, after flushing the standard streams: Python's and the C
    library's (output a native library left in a C stdio buffer, as a file or pipe buffers it, is not lost)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(OSError, ValueError):
            stream.flush()
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).fflush(None)
    os._exit(code)


def run_node(program: str, factory: Callable, args: list[str] | None) -> int:
    """A node's whole life: ROS up, the node built (a GraError there, e.g. a bad parameter or scene file, is one
    line and exit 2), spun on one thread until a signal, stopped and destroyed, ROS shut down (that also flushes
    and closes the ROS log file); then the process leaves without interpreter finalisation, status 0: nothing it
    holds needs saving, a worker still inside native code could crash under the teardown, and tearing down an
    interpreter with numba, scipy and shapely loaded was ~0.5 s of every Ctrl-C. A stop that hangs for
    ``STOP_LIMIT_S`` ends the process anyway (status 1, every thread's stack on stderr), and a crash in native
    code (SIGSEGV, SIGBUS, SIGFPE, SIGABRT, SIGILL) prints every thread's Python stack on stderr before the
    process dies, so the log says where."""
    from rclpy.executors import SingleThreadedExecutor

    from .core.errors import GraError

    faulthandler.enable(all_threads=True)
    stop = init(args)
    try:
        node = factory()
    except GraError as exc:
        shutdown()
        return fail(program, f"not started: {exc}")
    # one thread: the callbacks are short (work has threads of its own); rclpy's MultiThreadedExecutor spun hot
    # under a 100 Hz pose stream and slowed the analysis thread 5-10x through the GIL
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        spin(executor, stop)
    finally:
        # a watchdog thread of faulthandler's, which needs no GIL: a stop that hangs (a thread stuck in native
        # code, a middleware call that never returns) still ends, with every thread's stack on stderr saying where
        faulthandler.dump_traceback_later(STOP_LIMIT_S, exit=True)
        finished = node.stop(0.5)
        if not finished:
            node.get_logger().info("stopping while an analysis runs: it is abandoned")
        executor.shutdown(timeout_sec=1.0)
        shutdown(node)
    exit_now(0)
    return 0  # not reached
