"""The select_end_effector service on an executor and thread of its own.

A request can take seconds (a large candidate database, a large N); on the node's own single-threaded executor it
held up pose intake and the parameter services for as long (a 19 s call delayed a pose by 15 s). Here the
service lives on a hidden helper node (``_<name>_requests``, same namespace, no parameter services) whose
executor spins in its own thread; the service keeps the node's name, ``<node>/select_end_effector``. Requests are
answered one at a time, in order; the main executor never waits for one.
"""

from __future__ import annotations

import threading
from typing import Callable

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node


class ServiceHost:
    def __init__(self, owner: Node, srv_type: type, name: str, callback: Callable) -> None:
        self.node = rclpy.create_node(
            f"_{owner.get_name()}_requests", namespace=owner.get_namespace(), context=owner.context,
            use_global_arguments=False, start_parameter_services=False)
        self.service_name = f"{owner.get_fully_qualified_name()}/{name}"
        self.node.create_service(srv_type, self.service_name, callback)
        self._executor = SingleThreadedExecutor(context=owner.context)
        self._executor.add_node(self.node)
        self._running = threading.Event()
        self._thread = threading.Thread(target=self._spin, name=f"{name}_requests", daemon=True)

    def start(self) -> None:
        self._running.set()
        self._thread.start()

    def _spin(self) -> None:
        while self._running.is_set() and self.node.context.ok():
            self._executor.spin_once(timeout_sec=0.1)

    def stop(self, timeout: float = 0.5) -> bool:
        """Stop spinning; False when a request is still being answered (the thread is a daemon)."""
        self._running.clear()
        if self._thread.is_alive():
            self._thread.join(timeout)
        if self._thread.is_alive():
            return False
        self._executor.shutdown(timeout_sec=0.5)
        self.node.destroy_node()
        return True
