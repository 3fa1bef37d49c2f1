"""gra_node's health on ``/diagnostics`` (diagnostic_msgs/DiagnosticArray, once a second), the way
rqt_robot_monitor and diagnostic_aggregator expect it: one DiagnosticStatus named ``gra_ros: <node>``.

Values: scene_version, objects, analyses (since start), last_analysis_s, pose_intake_delay_max_s (the largest
delay between an ObjectPoses' header.stamp and its callback in the last period: what the sender, the transport and
a busy node add to a tracker's poses), pose_wait_max_s (the part of it spent in this node: from the message's
arrival at the node's middleware to its callback), gc_pause_max_s (the longest garbage collection in the period:
it holds every thread of the node), requests (answered since start), request_max_s (slowest in the period),
failed_objects, cache_mib, rss_mib. WARN when an object is skipped or poses waited more than 0.1 s.
"""

from __future__ import annotations

import gc
import resource
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

INTAKE_WARN_S = 0.1


def rss_mib() -> float:
    """Resident set size now, MiB (Linux /proc; the peak from getrusage elsewhere)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * resource.getpagesize() / 2**20
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class Health:
    """Counters filled by the callbacks and threads; ``status()`` reads and resets the per-period maxima."""

    def __init__(self, name: str) -> None:
        self.name = name
        self._lock = threading.Lock()
        self.scene_version = 0
        self.objects = 0
        self.analyses = 0
        self.last_analysis_s = 0.0
        self.requests = 0
        self.failed_objects = 0
        self._intake_max = 0.0
        self._wait_max = 0.0
        self._request_max = 0.0
        self._gc_max = 0.0
        self._gc_started = 0.0
        gc.callbacks.append(self._on_gc)

    def close(self) -> None:
        """Stop timing the garbage collector (the node is being destroyed)."""
        if self._on_gc in gc.callbacks:
            gc.callbacks.remove(self._on_gc)

    def _on_gc(self, phase: str, _info: dict) -> None:
        # runs inside the collection, on whichever thread triggered it: no lock (it could be held by that thread)
        if phase == "start":
            self._gc_started = time.perf_counter()
        elif self._gc_started:
            self._gc_max = max(self._gc_max, time.perf_counter() - self._gc_started)

    def pose_received(self, *, delay_s: float | None, wait_s: float) -> None:
        """One ObjectPoses: ``delay_s`` from its header.stamp (None when unstamped), ``wait_s`` in this node."""
        with self._lock:
            if delay_s is not None:
                self._intake_max = max(self._intake_max, delay_s)
            self._wait_max = max(self._wait_max, wait_s)

    def analysed(self, version: int, objects: int, seconds: float, failed: int) -> None:
        with self._lock:
            self.scene_version, self.objects, self.failed_objects = version, objects, failed
            self.analyses += 1
            self.last_analysis_s = seconds

    def answered(self, seconds: float) -> None:
        with self._lock:
            self.requests += 1
            self._request_max = max(self._request_max, seconds)

    def status(self, cache_mib: float) -> DiagnosticStatus:
        with self._lock:
            intake, wait, request, pause = self._intake_max, self._wait_max, self._request_max, self._gc_max
            self._intake_max = self._wait_max = self._request_max = self._gc_max = 0.0
            values = {
                "scene_version": self.scene_version, "objects": self.objects, "analyses": self.analyses,
                "last_analysis_s": f"{self.last_analysis_s:.3f}", "pose_intake_delay_max_s": f"{intake:.4f}",
                "pose_wait_max_s": f"{wait:.4f}", "gc_pause_max_s": f"{pause:.4f}",
                "requests": self.requests, "request_max_s": f"{request:.3f}", "failed_objects": self.failed_objects,
                "cache_mib": f"{cache_mib:.1f}", "rss_mib": f"{rss_mib():.1f}",
            }
            failed = self.failed_objects
        level, message = DiagnosticStatus.OK, "ok"
        if failed:
            level, message = DiagnosticStatus.WARN, f"{failed} objects skipped (see ~/input_errors)"
        elif intake > INTAKE_WARN_S:
            level, message = DiagnosticStatus.WARN, f"poses waited up to {intake:.2f} s for intake"
        return DiagnosticStatus(level=level, name=self.name, message=message, hardware_id="",
                                values=[KeyValue(key=k, value=str(v)) for k, v in values.items()])

    def array(self, stamp, cache_mib: float) -> DiagnosticArray:
        msg = DiagnosticArray(status=[self.status(cache_mib)])
        msg.header.stamp = stamp
        return msg
