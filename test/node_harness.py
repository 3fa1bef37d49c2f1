"""Drive a real gra_node process over DDS from the test process (no mocks): publishers for the inputs,
latched subscribers for the outputs, a service client, and the node's own log."""

from __future__ import annotations

import signal
import subprocess
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import rclpy
from conftest import INSTALL, product_env
from geometry_msgs.msg import Point, Pose
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from shape_msgs.msg import Mesh, MeshTriangle
from std_msgs.msg import String
from visualization_msgs.msg import MarkerArray

from gra_ros_interfaces.msg import GraspableSurfaceArray, ObjectMesh, ObjectPoses
from gra_ros_interfaces.srv import SelectEndEffector

GRA_NODE = INSTALL / "gra_ros" / "lib" / "gra_ros" / "gra_node"
DROPPED_LOOK_S = 0.5  # s between looks into the node's log for a response rmw_fastrtps could not send
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
OBJECTS_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


def box_mesh(extents, faces_per_side: int = 1) -> Mesh:
    import trimesh

    m = trimesh.creation.box(extents=extents)
    for _ in range(faces_per_side - 1):
        m = m.subdivide()
    msg = Mesh()
    msg.vertices = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in m.vertices]
    msg.triangles = [MeshTriangle(vertex_indices=[int(a), int(b), int(c)]) for a, b, c in m.faces]
    return msg


def pose(x: float = 0.0, y: float = 0.0, z: float = 0.0, q=(0.0, 0.0, 0.0, 1.0)) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = x, y, z
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q
    return p


class GraHarness:
    def __init__(self, tmp: Path, params: dict | None = None, name: str = "harness", namespace: str = "",
                 ros_args: list[str] | None = None) -> None:
        """``namespace``: where the node runs (e.g. '/left', also pass ``-r __ns:=/left`` in ``ros_args``)."""
        self.log_path = tmp / "gra_node.log"
        args = [str(GRA_NODE), "--ros-args", *(ros_args or [])]
        for k, v in (params or {}).items():
            args += ["-p", f"{k}:={v}"]
        self._log = open(self.log_path, "w")  # noqa: SIM115 - closed in close()
        env = product_env(PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")
        self.proc = subprocess.Popen(args, stdout=self._log, stderr=subprocess.STDOUT, env=env)
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = rclpy.create_node(name, context=self.context)
        self.lock = threading.Lock()
        self.surfaces: list[GraspableSurfaceArray] = []
        self.markers: list[MarkerArray] = []
        self.errors: list[str] = []
        gra = f"{namespace}/gra"
        self.node.create_subscription(GraspableSurfaceArray, f"{gra}/surfaces", self._keep(self.surfaces), LATCHED)
        self.node.create_subscription(MarkerArray, f"{gra}/graspable_surfaces", self._keep(self.markers), LATCHED)
        self.grasp_markers: list[MarkerArray] = []
        self.node.create_subscription(MarkerArray, f"{gra}/grasp_markers", self._keep(self.grasp_markers), LATCHED)
        self.node.create_subscription(String, f"{gra}/input_errors", lambda m: self._add(self.errors, m.data), 50)
        self.objects = self.node.create_publisher(ObjectMesh, f"{namespace}/objects", OBJECTS_QOS)
        self.poses = self.node.create_publisher(ObjectPoses, f"{namespace}/object_poses", 10)
        self.client = self.node.create_client(SelectEndEffector, f"{namespace}/gra/select_end_effector")
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._spinning = threading.Event()
        self._spinning.set()
        self._spin = threading.Thread(target=self._spin_until_closed, daemon=True)
        self._spin.start()
        # not rclpy's wait_for_service, which looks every 0.25 s (ros2/rclpy#58): 0.12 s more per set-up on average
        self.wait_for(self.client.service_is_ready, 30.0, "gra_node to come up (its select_end_effector service)")

    def _spin_until_closed(self) -> None:
        """Spin in short steps so close() can stop the thread before anything it uses is destroyed (rclpy does not
        support destroying a node or context that another thread is still waiting on)."""
        while self._spinning.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _add(self, store: list, item) -> None:
        with self.lock:
            store.append(item)

    def _keep(self, store: list) -> Callable:
        return lambda m: self._add(store, m)

    def log(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def wait_for(self, predicate: Callable[[], bool], timeout: float = 30.0, what: str = "condition") -> float:
        start = time.monotonic()
        while time.monotonic() - start < timeout:
            with self.lock:
                if predicate():
                    return time.monotonic() - start
            assert self.proc.poll() is None, f"gra_node exited ({self.proc.returncode}):\n{self.log()}"
            time.sleep(0.01)
        raise AssertionError(f"timed out waiting for {what}\n--- node log ---\n{self.log()[-4000:]}")

    def latest_surfaces(self) -> GraspableSurfaceArray | None:
        with self.lock:
            return self.surfaces[-1] if self.surfaces else None

    def add(self, oid: str, mesh: Mesh, p: Pose | None = None, obstacle: bool = False, frame: str = "world") -> None:
        msg = ObjectMesh(id=oid, operation=ObjectMesh.ADD, is_obstacle=obstacle, mesh=mesh)
        msg.header.frame_id = frame
        if p is not None:
            msg.has_initial_pose, msg.initial_pose = True, p
        self.objects.publish(msg)

    def remove(self, oid: str) -> None:
        self.objects.publish(ObjectMesh(id=oid, operation=ObjectMesh.REMOVE))

    def move(self, poses: dict[str, Pose], frame: str = "world") -> None:
        msg = ObjectPoses(ids=list(poses), poses=list(poses.values()))
        msg.header.frame_id = frame
        self.poses.publish(msg)

    def call(self, timeout: float = 60.0, **fields) -> SelectEndEffector.Response:
        """The response to a request; asked again (once) if the node logged that rmw_fastrtps could not send it:
        it drops a response whose client its response writer has not matched yet (CI saw it once, for a call made
        right after a restart's first output, 2.6 s after the service came up)."""
        dropped = "failed to send response"
        seen = self.log().count(dropped)
        future = self.client.call_async(SelectEndEffector.Request(**fields))
        end = time.monotonic() + timeout
        asked_again, next_look = False, time.monotonic() + DROPPED_LOOK_S
        while not future.done() and time.monotonic() < end:
            time.sleep(0.01)
            if not asked_again and time.monotonic() >= next_look:  # the whole log is read: not every poll
                next_look = time.monotonic() + DROPPED_LOOK_S
                if self.log().count(dropped) > seen:
                    asked_again = True
                    future = self.client.call_async(SelectEndEffector.Request(**fields))
        assert future.done(), "service call timed out\n" + self.log()[-3000:]
        return future.result()

    def wait_version_covering(self, ids: set[str], timeout: float = 60.0) -> GraspableSurfaceArray:
        self.wait_for(lambda: bool(self.surfaces) and set(self.surfaces[-1].object_ids) == ids
                      and not self.surfaces[-1].pending_ids, timeout,
                      f"an analysis covering exactly {sorted(ids)}, none of them still pending")
        return self.latest_surfaces()

    def close(self, sig: int = signal.SIGINT) -> int:
        """Stop the test-side node, then signal gra_node and return its exit status (-9 if it had to be killed)."""
        try:
            self._spinning.clear()
            self._spin.join(timeout=10.0)
            assert not self._spin.is_alive(), "the harness's spin thread did not stop"
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
            rclpy.shutdown(context=self.context)
        finally:
            if self.proc.poll() is None:
                self.proc.send_signal(sig)
            try:
                rc = self.proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
                rc = -9
            self._log.close()
        return rc


def table_and_boxes(h: GraHarness, boxes: dict[str, tuple[float, float]]) -> None:
    """A table top (obstacle) at z = 0 and 6 x 6 x 10 cm boxes standing on it at the given (x, y)."""
    h.add("table", box_mesh([1.0, 1.0, 0.05]), pose(z=-0.025), obstacle=True)
    for oid, (x, y) in boxes.items():
        h.add(oid, box_mesh([0.06, 0.06, 0.1]), pose(x, y, 0.05))


def vertices_of(msg: GraspableSurfaceArray, oid: str) -> np.ndarray:
    pts = [[p.x, p.y, p.z] for s in msg.surfaces if s.object_id == oid for p in s.region.vertices]
    return np.array(pts).reshape(-1, 3)
