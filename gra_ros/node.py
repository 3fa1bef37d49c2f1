"""The gra_node: one scene model, live re-analysis on a worker thread, MarkerArray + typed outputs, and the
select_end_effector service.

Topics (default node name ``gra``): subscribes ``objects`` (ObjectMesh) and ``object_poses`` (ObjectPoses);
publishes ``~/graspable_surfaces`` (MarkerArray), ``~/surfaces`` (GraspableSurfaceArray) and
``~/input_errors`` (std_msgs/String, one line per rejected input); serves ``~/select_end_effector``.
"""

from __future__ import annotations

import gc
import glob
import math
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header, String
from visualization_msgs.msg import Marker, MarkerArray

from .core.analysis import AnalysisResult, GraParameters, analyze
from .core.clustering import ClusteringCache, ClusteringParameters
from .core.collision import SceneCollisionChecker
from .core.constraints import ConstraintParameters
from .core.errors import GraError
from .core.grasps import candidate_problem
from .core.mcg import EndEffector, load_end_effectors
from .core.proximity import compile_kernels
from .core.scene_files import load_scene
from .core.selection import select_end_effector
from .core.surfaces import GraspableSubsurface
from .core.transforms import RigidTransform
from .scene import SceneModel

try:
    from gra_ros_interfaces.msg import GraspableSurfaceArray, ObjectMesh, ObjectPoses
    from gra_ros_interfaces.srv import SelectEndEffector
except ImportError:  # pragma: no cover - exercised only on a broken install
    sys.stderr.write(
        "gra_node: the gra_ros_interfaces package is not built or not sourced. Build both packages, e.g.\n"
        "  colcon build --base-paths src/gra_ros src/gra_ros/gra_ros_interfaces\n"
        "then `source install/setup.bash`.\n"
    )
    raise

from .cdr import ElementBytes, MarkerArrayAssembler, SurfaceArrayAssembler, marker_tail
from .conversions import (
    ObjectFrameMesh,
    grasp_from_msg,
    grasp_to_msg,
    mesh_from_msg,
    object_frame_mesh,
    pose_from_msg,
    subsurface_to_msg,
)
from .markers import result_to_markers, subsurface_marker

LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL,
                     history=HistoryPolicy.KEEP_LAST)
OBJECTS_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
POSES_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)


def _share_dir() -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("gra_ros"))
    except Exception:  # running from a source tree
        return Path(__file__).resolve().parents[1]


def _float(desc: str, lo: float, hi: float) -> ParameterDescriptor:
    return ParameterDescriptor(description=desc,
                               floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)])


def _int(desc: str, lo: int, hi: int) -> ParameterDescriptor:
    return ParameterDescriptor(description=desc, integer_range=[IntegerRange(from_value=lo, to_value=hi, step=1)])


# name -> (default, descriptor); config/gra.yaml holds the same defaults
PARAMETERS: dict[str, tuple[object, ParameterDescriptor]] = {
    "frame_id": ("world", ParameterDescriptor(description="the scene frame; inputs in any other frame are rejected")),
    "end_effector_files": ([""], ParameterDescriptor(
        description="end-effector YAML files; [''] = every file in share/gra_ros/config/end_effectors")),
    "scene_file": ("", ParameterDescriptor(description="scene YAML loaded at start ('' = start empty)")),
    "n_samples": (500, _int("N: grasp configurations evaluated per end-effector per request", 1, 100000)),
    "theta_deg": (15.0, _float("Theta: rotation step about the contact normal, degrees", 1.0, 180.0)),
    "max_grasps": (20, _int("grasps returned by the service when the request says 0", 1, 10000)),
    "pose_tolerance_m": (0.001, _float("a pose change below this (and the angle below) is ignored, m", 0.0, 1.0)),
    "pose_tolerance_deg": (0.5, _float("a rotation below this is ignored, degrees", 0.0, 90.0)),
    "max_faces": (2000000, _int("meshes with more faces are rejected", 1, 50000000)),
    "pending_pose_timeout_s": (10.0, _float("how long a pose for an unknown id waits for its mesh, s", 0.0, 3600.0)),
    "initial_epsilon_deg": (0.0, _float("clustering: initial normal threshold, degrees", 0.0, 90.0)),
    "epsilon_step_deg": (5.0, _float("clustering: threshold increment, degrees", 0.1, 45.0)),
    "max_epsilon_deg": (30.0, _float("clustering: largest normal threshold, degrees", 0.0, 90.0)),
    "target_ratio": (0.8, _float("clustering: share of surfaces that must hold a contact", 0.0, 1.0)),
    "normal_tolerance_deg": (20.0, _float("delta: normal mismatch allowed when an end-effector sets none", 0.0, 90.0)),
    "spin_step_deg": (30.0, _float("constraints: sampling of the spin about the first contact's normal", 1.0, 180.0)),
    "pruning_tolerance_m": (0.0005, _float("pruning: geometry this far below a surface still prunes it", 0.0, 0.05)),
    "seed": (0, _int("random seed of grasp sampling (fixed seed: repeatable answers)", 0, 2**31 - 1)),
    "debounce_s": (0.05, _float("after a mesh or parameter change wait this long before analysing, so a burst "
                                "(a whole scene) lands in one analysis, s; pose updates are analysed at once",
                                0.0, 5.0)),
    "marker_simplify_m": (0.001, _float("marker outlines are simplified this much (display only; ~/surfaces is "
                                        "exact), m", 0.0, 0.05)),
}


@dataclass(eq=False)
class _Converted:
    """The messages of one region: its marker (object frame) and mesh (object frame); the GraspableSurface
    message for the subsurface last published with it."""

    region: object
    marker: Marker
    mesh: ObjectFrameMesh | None = None
    subsurface: GraspableSubsurface | None = None  # the subsurface ``element`` was built for
    element: ElementBytes | None = None  # its GraspableSurface message, serialised, for assembling ~/surfaces
    tail: bytes | None = None  # the marker's bytes after its pose, for assembling the MarkerArray


class GraNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("gra", **kwargs)
        for name, (default, desc) in PARAMETERS.items():
            self.declare_parameter(name, default, desc)
        self._config_lock = threading.Lock()
        self._effectors = self._load_effectors(self._param("end_effector_files"))
        self._params = self._gra_params({})
        self._scene = SceneModel(self._param("frame_id"), self._param("pose_tolerance_m"),
                                 math.radians(self._param("pose_tolerance_deg")),
                                 self._param("pending_pose_timeout_s"))
        self._cache = ClusteringCache()
        # converted messages per region, kept while an analysis still uses it (worker thread only)
        self._msg_cache: dict[tuple[int, str, int, float], _Converted] = {}
        self._assembler = SurfaceArrayAssembler()
        self._marker_assembler = MarkerArrayAssembler()
        self._gc_frozen = False
        self._checker: tuple[int, SceneCollisionChecker] | None = None
        self._checker_lock = threading.Lock()
        self._kernels_ready = False  # worker thread only
        self._latest: AnalysisResult | None = None  # immutable, swapped atomically under _latest_lock
        self._latest_lock = threading.Lock()
        self._wake = threading.Condition()
        self._dirty = False
        self._settle = False
        self._stop = False

        self._input_errors = self.create_publisher(String, "~/input_errors", 10)
        self._markers_pub = self.create_publisher(MarkerArray, "~/graspable_surfaces", LATCHED)
        self._surfaces_pub = self.create_publisher(GraspableSurfaceArray, "~/surfaces", LATCHED)
        inputs = MutuallyExclusiveCallbackGroup()
        self.create_subscription(ObjectMesh, "objects", self._on_object, OBJECTS_QOS, callback_group=inputs)
        self.create_subscription(ObjectPoses, "object_poses", self._on_poses, POSES_QOS, callback_group=inputs)
        self.create_service(SelectEndEffector, "~/select_end_effector", self._on_select,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.add_on_set_parameters_callback(self._on_set_parameters)

        scene_file = self._param("scene_file")
        if scene_file:
            self._load_scene_file(scene_file)
        self._worker = threading.Thread(target=self._work, name="gra_analysis", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"ready: frame '{self._scene.frame_id}', end-effectors {[e.name for e in self._effectors]}, "
            f"{len(self._scene.ids())} objects")

    # ---------------------------------------------------------------- configuration
    def _param(self, name: str):
        return self.get_parameter(name).value

    def _load_effectors(self, files: list[str]) -> tuple[EndEffector, ...]:
        paths = [f for f in files if f]
        if not paths:
            paths = sorted(glob.glob(str(_share_dir() / "config" / "end_effectors" / "*.yaml")))
        return load_end_effectors(paths)

    def _gra_params(self, override: dict) -> GraParameters:
        def get(name: str):
            return override.get(name, self._param(name))

        if get("max_epsilon_deg") < get("initial_epsilon_deg"):
            raise GraError("max_epsilon_deg must be >= initial_epsilon_deg")
        clustering = ClusteringParameters(
            initial_epsilon=math.radians(get("initial_epsilon_deg")),
            epsilon_step=math.radians(get("epsilon_step_deg")),
            max_epsilon=math.radians(get("max_epsilon_deg")),
            target_ratio=get("target_ratio"),
        )
        constraints = ConstraintParameters(normal_tolerance=math.radians(get("normal_tolerance_deg")),
                                           spin_step=math.radians(get("spin_step_deg")))
        return GraParameters(clustering, constraints, get("pruning_tolerance_m"))

    def _on_set_parameters(self, params) -> SetParametersResult:
        changes = {p.name: p.value for p in params}
        try:
            if "frame_id" in changes and (not isinstance(changes["frame_id"], str) or not changes["frame_id"]):
                raise GraError("frame_id must be a non-empty string")
            effectors = self._load_effectors(changes["end_effector_files"]) if "end_effector_files" in changes \
                else None
            gra = self._gra_params(changes)
        except (GraError, OSError, TypeError) as exc:
            self.get_logger().warning(f"parameter change rejected, keeping the old values: {exc}")
            return SetParametersResult(successful=False, reason=str(exc))
        with self._config_lock:
            if effectors is not None:
                self._effectors = effectors
            self._params = gra
            if "frame_id" in changes:
                self._scene.frame_id = changes["frame_id"]
            if "pose_tolerance_m" in changes:
                self._scene.translation_tolerance = changes["pose_tolerance_m"]
            if "pose_tolerance_deg" in changes:
                self._scene.rotation_tolerance = math.radians(changes["pose_tolerance_deg"])
        self._request_analysis()
        return SetParametersResult(successful=True)

    def _load_scene_file(self, path: str) -> None:
        p = Path(path)
        if not p.is_absolute() and not p.is_file():
            p = _share_dir() / path
        try:
            snap = load_scene(p, max_faces=self._param("max_faces"))
        except GraError as exc:
            self._reject(f"scene_file '{path}' not loaded: {exc}")
            return
        if snap.frame_id != self._scene.frame_id:
            self._reject(f"scene_file '{path}' is in frame '{snap.frame_id}', not the node's frame_id "
                         f"'{self._scene.frame_id}'; not loaded")
            return
        for o in snap.objects.values():
            self._scene.add(o.id, o.mesh, o.is_obstacle, o.pose)
        self.get_logger().info(f"loaded scene file {p}: {len(snap.objects)} objects")
        self._request_analysis()

    # ---------------------------------------------------------------- inputs
    def _reject(self, reason: str) -> None:
        self.get_logger().warning(f"rejected input: {reason}", throttle_duration_sec=1.0)
        self._input_errors.publish(String(data=reason))

    def _frame_ok(self, header: Header, what: str) -> bool:
        frame = header.frame_id or self._scene.frame_id
        if frame != self._scene.frame_id:
            self._reject(f"{what} is in frame '{frame}' but this node works in frame '{self._scene.frame_id}' "
                         "(parameter frame_id); transform it first")
            return False
        return True

    def _on_object(self, msg: ObjectMesh) -> None:
        if not msg.id:
            self._reject("ObjectMesh with an empty id")
            return
        if msg.operation == ObjectMesh.REMOVE:
            if self._scene.remove(msg.id):
                self._request_analysis()
            else:
                self._reject(f"REMOVE of unknown object '{msg.id}'; known: {self._scene.ids()}")
            return
        if msg.operation != ObjectMesh.ADD:
            self._reject(f"ObjectMesh '{msg.id}': unknown operation {msg.operation} (use ADD=0 or REMOVE=1)")
            return
        if msg.has_initial_pose and not self._frame_ok(msg.header, f"ObjectMesh '{msg.id}'"):
            return
        try:
            mesh = mesh_from_msg(msg.mesh, self._param("max_faces"))
            pose = pose_from_msg(msg.initial_pose) if msg.has_initial_pose else None
        except GraError as exc:
            self._reject(f"ObjectMesh '{msg.id}': {exc}; the previous scene is kept")
            return
        what = self._scene.add(msg.id, mesh, msg.is_obstacle, pose)
        self.get_logger().debug(f"object '{msg.id}' {what} ({mesh.face_count} faces)")
        self._request_analysis()

    def _on_poses(self, msg: ObjectPoses) -> None:
        if not self._frame_ok(msg.header, "ObjectPoses"):
            return
        if len(msg.ids) != len(msg.poses):
            self._reject(f"ObjectPoses has {len(msg.ids)} ids but {len(msg.poses)} poses")
            return
        poses = {}
        for oid, p in zip(msg.ids, msg.poses, strict=True):
            try:
                poses[oid] = pose_from_msg(p)
            except GraError as exc:
                self._reject(f"pose of '{oid}': {exc}; its last good pose is kept")
        moved, waiting, expired = self._scene.set_poses(poses)
        for oid in waiting:  # normal at start-up (poses may overtake meshes): a notice, not a warning
            notice = (f"pose for unknown object '{oid}': held for up to {self._scene.pending_timeout:.0f} s "
                      "waiting for its ObjectMesh")
            self.get_logger().info(notice, throttle_duration_sec=5.0)
            self._input_errors.publish(String(data=notice))
        for oid in expired:
            self._reject(f"pose for '{oid}' dropped: no ObjectMesh with that id arrived within "
                         f"{self._scene.pending_timeout:.0f} s")
        if moved:
            self._request_analysis(settle=False)

    # ---------------------------------------------------------------- analysis worker
    def _request_analysis(self, settle: bool = True) -> None:
        """Wake the worker; ``settle``: wait ``debounce_s`` first (meshes come in bursts, poses do not wait)."""
        with self._wake:
            self._dirty = True
            self._settle = self._settle or settle
            self._wake.notify()

    def _work(self) -> None:
        previous: AnalysisResult | None = None
        while True:
            with self._wake:
                while not self._dirty and not self._stop:
                    self._wake.wait(timeout=1.0)
                if self._stop:
                    return
            try:
                previous = self._analyse_once(previous)
            except Exception as exc:  # never let the worker die: keep serving the last good result
                self.get_logger().error(f"analysis failed, last good result kept: {exc!r}")

    def _analyse_once(self, previous: AnalysisResult | None) -> AnalysisResult | None:
        with self._wake:
            settle = self._settle
        if settle:
            time.sleep(float(self._param("debounce_s")))  # let a burst of meshes land in one snapshot
        with self._wake:
            self._dirty = self._settle = False  # changes arriving from here on trigger another run: none is lost
        snapshot = self._scene.snapshot()
        with self._config_lock:
            effectors, params = self._effectors, self._params
        result = analyze(snapshot, effectors, params, previous=previous, cache=self._cache)
        with self._latest_lock:
            self._latest = result
        self._publish(result)
        self._checker_for(snapshot)  # BVHs of new meshes and the broad phase, built here rather than in a service call
        if not self._kernels_ready:
            compile_kernels()  # database pruning's kernel: compiled here, not in the first service call
            self._kernels_ready = True
        counts = {e: len(result.subsurfaces(e)) for e in result.end_effectors}
        self.get_logger().info(
            f"scene_version {snapshot.version}: {len(snapshot.objects)} objects, surfaces {counts}, "
            f"recomputed {sorted(result.recomputed)}, {result.timings['total'] * 1000:.0f} ms")
        return result

    def _cache_key(self, s: GraspableSubsurface) -> tuple[int, str, int, float]:
        """What a cached marker depends on: the region, the mode and assignment (its text), the simplification."""
        return id(s.region), s.grasp_mode, s.assignment_id, float(self._param("marker_simplify_m"))

    def _entry(self, s: GraspableSubsurface, ee_index: int) -> _Converted:
        """The cached messages of a subsurface's region; the marker (object frame) is built once per region."""
        key = self._cache_key(s)
        hit = self._msg_cache.get(key)
        if hit is None or hit.region is not s.region:
            hit = _Converted(s.region, subsurface_marker(s, ee_index, key[3]))
            self._msg_cache[key] = hit
        return hit

    def _surface_element(self, s: GraspableSubsurface, ee_index: int, pose: RigidTransform) -> ElementBytes:
        """The typed message of a subsurface, serialised: its mesh is kept in the object frame and only re-posed
        (and the message serialised again) when the object moves."""
        hit = self._entry(s, ee_index)
        if hit.mesh is None:
            hit.mesh = object_frame_mesh(s.triangles, pose)
        if hit.subsurface is not s or hit.element is None:
            hit.subsurface, hit.element = s, ElementBytes(subsurface_to_msg(s, hit.mesh.in_scene(pose)))
            if self._assembler.trusted:
                hit.element.release()
        return hit.element

    def _publish(self, result: AnalysisResult) -> None:
        header = Header(frame_id=result.frame_id)
        header.stamp = self.get_clock().now().to_msg()
        index = {ee: i for i, ee in enumerate(result.end_effectors)}
        live = result.subsurfaces()
        entries: dict[int, _Converted] = {}

        def make(s: GraspableSubsurface, ee_index: int) -> Marker:
            entry = self._entry(s, ee_index)
            entries[id(entry.marker)] = entry
            return entry.marker

        markers = result_to_markers(result, header, make).markers
        tails = [marker_tail(markers[0])]
        for m in markers[1:]:
            entry = entries[id(m)]
            if entry.tail is None:
                entry.tail = marker_tail(m)
            tails.append(entry.tail)
        keep = {self._cache_key(s) for s in live}
        for key in [k for k in self._msg_cache if k not in keep]:
            del self._msg_cache[key]
        data, warning = self._marker_assembler.serialize_array(markers, tails)
        if warning:
            self.get_logger().warning(warning)
        self._markers_pub.publish(data)  # first: it is what people watch
        with self._wake:
            superseded = self._dirty
        if superseded:  # a newer scene is waiting and its analysis publishes both: skip this large message
            self.get_logger().debug(f"scene_version {result.scene_version}: ~/surfaces superseded, not published")
            return
        shell = GraspableSurfaceArray(header=header, scene_version=result.scene_version,
                                      computation_time=float(result.timings["total"]),
                                      object_ids=sorted(result.object_states))
        elements = [self._surface_element(s, index[s.end_effector], result.object_poses[s.object_id]) for s in live]
        data, warning = self._assembler.serialize_array(shell, elements)
        if warning:
            self.get_logger().warning(warning)
        self._surfaces_pub.publish(data)
        if self._assembler.trusted:
            for e in elements:
                e.release()
        if not self._gc_frozen:
            # what exists after the first full publish (modules, numba, caches of the start-up scene) lives as
            # long as the node: keep the garbage collector from traversing it again on every full collection
            gc.collect()
            gc.freeze()
            self._gc_frozen = True

    # ---------------------------------------------------------------- service
    def _on_select(self, request: SelectEndEffector.Request, response: SelectEndEffector.Response):
        snapshot = self._scene.snapshot()
        response.scene_version = snapshot.version
        with self._config_lock:
            effectors, params = self._effectors, self._params
        known = {e.name: e for e in effectors}
        if not snapshot.objects:
            response.success = False
            response.message = "the scene is empty: publish ObjectMesh messages on 'objects' (or set scene_file)"
            return response
        if request.target_id not in snapshot.objects:
            response.success = False
            response.message = (f"unknown target_id '{request.target_id}'; objects in the scene: "
                                f"{sorted(snapshot.targets)}")
            return response
        if snapshot.objects[request.target_id].is_obstacle:
            response.success = False
            response.message = (f"'{request.target_id}' is an obstacle and cannot be a target; choose one of "
                                f"{sorted(snapshot.targets)}")
            return response
        unknown = [n for n in request.end_effectors if n not in known]
        if unknown:
            response.success = False
            response.message = f"unknown end-effectors {unknown}; configured: {sorted(known)}"
            return response
        chosen = [known[n] for n in request.end_effectors] if request.end_effectors else list(effectors)
        with self._latest_lock:
            latest = self._latest
        try:
            candidates = [grasp_from_msg(g) for g in request.candidate_grasps]
            problem = candidate_problem(candidates, chosen)
            if problem:
                self.get_logger().warning(f"select_end_effector rejected: {problem}")
                response.success = False
                response.message = f"request rejected: {problem}"
                return response
            # incremental on the worker's latest result: cheap when it is current, correct when it is not
            result = analyze(snapshot, chosen, params, targets=[request.target_id],
                             previous=latest if latest and latest.end_effectors == tuple(e.name for e in chosen)
                             else None, cache=self._cache)
            selection = select_end_effector(
                snapshot, result, request.target_id, chosen, int(self._param("n_samples")),
                math.radians(self._param("theta_deg")), candidates, int(self._param("seed")),
                self._checker_for(snapshot), params.constraints.normal_tolerance)
        except GraError as exc:
            response.success = False
            response.message = f"request rejected: {exc}"
            return response
        limit = request.max_grasps or int(self._param("max_grasps"))
        from gra_ros_interfaces.msg import EndEffectorReport

        response.reports = [EndEffectorReport(
            name=r.name, feasible=r.feasible, reason=r.reason, graspable_area=float(r.graspable_area),
            surface_count=r.surface_count, valid_grasp_count=r.valid_grasp_count,
            computation_time=float(r.computation_time)) for r in selection.reports]
        response.selected_end_effector = selection.selected
        response.grasps = [grasp_to_msg(g) for g in selection.grasps[:limit]]
        response.success = True
        response.message = (f"selected '{selection.selected}' with {len(response.grasps)} grasps"
                            if selection.selected else "no end-effector can grasp "
                            f"'{request.target_id}' here: " + "; ".join(f"{r.name}: {r.reason}"
                                                                      for r in selection.reports))
        return response

    def _checker_for(self, snapshot) -> SceneCollisionChecker:
        """One collision checker per scene version (BVHs are cached per mesh; this reuses the broad phase too)."""
        with self._checker_lock:
            if self._checker is None or self._checker[0] != snapshot.version:
                self._checker = (snapshot.version, SceneCollisionChecker(snapshot))
            return self._checker[1]

    def stop(self) -> None:
        with self._wake:
            self._stop = True
            self._wake.notify()
        self._worker.join(timeout=5.0)


def main(args: list[str] | None = None) -> int:
    # The analysis thread makes thousands of short shapely/numpy calls that release the GIL; when another thread
    # holds it, each re-acquisition can wait up to the switch interval (5 ms by default). A shorter one bounds
    # that wait. (The large slow-down under a 100 Hz pose stream was the multi-threaded executor, see below.)
    sys.setswitchinterval(0.0005)
    rclpy.init(args=args)
    node = None
    try:
        node = GraNode()
        # one thread: the callbacks are short (the analysis has its own thread); rclpy's MultiThreadedExecutor
        # spun hot under a 100 Hz pose stream and slowed the analysis thread 5-10x through the GIL
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except GraError as exc:
        sys.stderr.write(f"gra_node: configuration error: {exc}\n")
        return 2
    finally:
        if node is not None:
            node.stop()
            node.destroy_node()
        if rclpy.ok():
            rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
