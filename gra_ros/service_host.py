"""The select_end_effector service served from a process of its own (the request process, ``gra_requests``).

Why a process: rclpy turns a request into Python message objects as it takes it, and a 15 000-candidate database
is ~300 000 of them; the node then read each one into numbers. That is seconds of interpreter time, and in the
node's process it held the GIL that pose intake and the parameter services need (get_parameters waited up to
1.2 s during such a request, against 0.1 s). Here a hidden helper node (``_<name>_requests``, same namespace,
no parameter services) in the request process takes the request, reads it into ``RequestValues`` (a few numpy
arrays) and sends those through a pipe; the node answers them on a thread of its own and sends back the
response's serialised bytes, which the request process returns. The service keeps the node's name,
``<node>/select_end_effector``; requests are answered one at a time, in order.

The request process is a fresh interpreter (never a fork: the node's DDS threads must not be copied) in a process
group of its own (a terminal's Ctrl-C is the node's to handle; the node stops it), joins the node's ROS domain,
ends with the node, and one that dies is started again (a request it was taking gets no answer; the client's own
timeout applies). It imports rclpy and the message types only.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from multiprocessing.connection import Connection
from typing import Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.serialization import deserialize_message, serialize_message
from rclpy.signals import SignalHandlerOptions

from gra_ros_interfaces.srv import SelectEndEffector

from .core.children import name_process, worker_init
from .request_values import RequestValues, request_values
from .runtime import exit_now

PROCESS_NAME = "gra_requests"
RESTART_PAUSE_S = 1.0  # between a request process's end and the next one's start (no crash loop at full speed)
RESTART_PAUSE_MAX_S = 30.0  # the pause doubles up to this while new processes end before they serve


@dataclass(frozen=True, kw_only=True)
class HostNames:
    """Where the request process serves: its helper node, the service's full name, the node's ROS domain."""

    node: str
    namespace: str
    service: str
    domain_id: int


def serve(conn, parent: int, names: HostNames) -> None:
    """The request process: serve ``names.service``; each request goes to the node as ("request", RequestValues)
    and its reply ("response", bytes) is the answer. SIGTERM stops it (after the request being answered)."""
    worker_init(parent, niceness=0)
    name_process(PROCESS_NAME)
    stopping = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stopping.set())

    context = rclpy.Context()
    rclpy.init(args=[], context=context, domain_id=names.domain_id, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node(names.node, namespace=names.namespace, context=context, use_global_arguments=False,
                             start_parameter_services=False)

    def answer(request, response):
        try:
            values = request_values(request)
        except Exception as exc:  # a message rclpy took but this cannot read: an answer, never a dead process
            response.success, response.message = False, f"request rejected: {type(exc).__name__}: {exc}"
            return response
        try:
            conn.send(("request", values))
            _kind, payload = conn.recv()
        except (EOFError, OSError):
            response.success, response.message = False, "the node is shutting down"
            return response
        return deserialize_message(payload, SelectEndEffector.Response)

    node.create_service(SelectEndEffector, names.service, answer)
    executor = SingleThreadedExecutor(context=context)
    executor.add_node(node)
    with contextlib.suppress(OSError):
        conn.send(("ready", os.getpid()))
    try:
        while not stopping.is_set() and context.ok():
            executor.spin_once(timeout_sec=0.1)
    finally:
        executor.shutdown(timeout_sec=0.5)
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    exit_now(0)  # out of the ROS graph now; an interpreter's teardown would only delay the node's own stop


class ServiceHost:
    """The node's side: starts the request process (and again when it ends), answers what it sends with
    ``answer(RequestValues) -> SelectEndEffector.Response`` on a thread of its own. ``answer`` must not raise."""

    def __init__(self, owner: Node, name: str, answer: Callable[[RequestValues], object],
                 log_error: Callable[[str], None], log_info: Callable[[str], None] = lambda _: None,
                 answered: Callable[[], None] = lambda: None) -> None:
        """``answered()`` is called on the answering thread once a response is on its way to the request process
        (what may wait until the client has its answer: drawing it, for one)."""
        self.names = HostNames(node=f"_{owner.get_name()}_requests", namespace=owner.get_namespace(),
                               service=f"{owner.get_fully_qualified_name()}/{name}",
                               domain_id=owner.context.get_domain_id())
        self._answer, self._log_error, self._log_info, self._answered = answer, log_error, log_info, answered
        self._stopping = threading.Event()
        self._answering = threading.Event()
        self._process: subprocess.Popen | None = None
        self._conn = None
        self._thread = threading.Thread(target=self._run, name=f"{name}_requests", daemon=True)
        self.pid: int | None = None  # the request process's, once it is ready

    def launch(self) -> None:
        """Start the first request process now (``start`` then serves it): its interpreter and rclpy start on the
        other core while the node itself is still starting, instead of after it (the service ~0.4 s sooner)."""
        if self._process is None:
            self._spawn()

    def start(self) -> None:
        """Answer on a thread of its own (from now on, requests reach ``answer``), starting the request process
        if ``launch`` has not."""
        self._thread.start()

    def _spawn(self) -> None:
        """A new request process (a fresh interpreter; never a fork) in a process group of its own: a terminal's
        Ctrl-C goes to the node's group, and one arriving while the process imports would kill it with a
        traceback; the node stops it (SIGTERM) instead. It finds the node's modules on the node's sys.path."""
        self._conn, child = multiprocessing.Pipe()
        names = json.dumps(dataclasses.asdict(self.names))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p))
        self._process = subprocess.Popen(
            [sys.executable, "-m", __name__, str(child.fileno()), str(os.getpid()), names],
            pass_fds=(child.fileno(),), process_group=0, env=env, stdin=subprocess.DEVNULL)
        child.close()

    def _run(self) -> None:
        pause = RESTART_PAUSE_S
        launched = self._process is not None  # the first process, started by ``launch``
        while not self._stopping.is_set():
            if not launched:
                self._spawn()
            launched = False
            served = self._serve_one()
            if self._stopping.is_set():
                return
            pause = RESTART_PAUSE_S if served else min(2 * pause, RESTART_PAUSE_MAX_S)
            self._log_error(f"the select_end_effector request process {self._ended()}; starting a new one in "
                            f"{pause:g} s")
            self._stopping.wait(pause)

    def _serve_one(self) -> bool:
        """Answer what the current request process sends until it ends (or the node stops); whether it served."""
        conn, served = self._conn, False
        while not self._stopping.is_set():
            try:
                kind, payload = conn.recv()
            except (EOFError, OSError):
                return served
            if kind == "ready":
                self.pid, served = payload, True
                self._log_info(f"select_end_effector served at {self.names.service} (request process {payload})")
                continue
            self._answering.set()
            try:
                data = serialize_message(self._answer(payload))
            except Exception as exc:  # never a dead answering thread: this request fails with the reason
                self._log_error(f"select_end_effector failed: {exc!r}")
                data = serialize_message(SelectEndEffector.Response(
                    success=False, message=f"internal error: {type(exc).__name__}: {exc}"))
            finally:
                self._answering.clear()
            try:
                conn.send(("response", data))
            except (OSError, ValueError):
                return served
            try:
                self._answered()
            except Exception as exc:  # never a dead answering thread
                self._log_error(f"after select_end_effector's answer: {exc!r}")
        return served

    def _ended(self) -> str:
        process = self._process
        try:
            code = process.wait(1.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(1.0)
            return "stopped responding"
        if code < 0:
            with contextlib.suppress(ValueError):
                return f"ended by {signal.Signals(-code).name}"
        return f"ended with exit status {code}"

    def stop(self, timeout: float = 0.5) -> bool:
        """Stop the request process (it leaves the ROS graph cleanly) and the answering thread; False when a
        request is still being answered (the thread is a daemon)."""
        self._stopping.set()
        process = self._process
        if process is not None and process.poll() is None:
            with contextlib.suppress(OSError):
                process.terminate()  # SIGTERM: its loop ends, it destroys its node and shuts its context down
            try:
                process.wait(max(timeout, 1.0))
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait(1.0)
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.close()
        deadline = time.monotonic() + timeout
        while self._answering.is_set() and time.monotonic() < deadline:
            time.sleep(0.01)
        return not self._answering.is_set()


if __name__ == "__main__":  # the request process: python -m gra_ros.service_host FD PARENT_PID NAMES_JSON
    serve(Connection(int(sys.argv[1])), int(sys.argv[2]), HostNames(**json.loads(sys.argv[3])))
