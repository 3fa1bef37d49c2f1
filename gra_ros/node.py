"""gra_node: wiring only. Parameters (``params``), input checks (``intake``), the analysis thread (``worker``),
the outputs (``publishing``), QoS (``qos``) and the planner (``core.planner``) each live in their own module.

Topics (default node name ``gra``): subscribes ``objects`` (ObjectMesh) and ``object_poses`` (ObjectPoses);
publishes ``~/graspable_surfaces`` (MarkerArray), ``~/surfaces`` (GraspableSurfaceArray) and
``~/input_errors`` (std_msgs/String, one line per rejected input); serves ``~/select_end_effector``.
"""

from __future__ import annotations

import gc
import math
import sys
import time
from pathlib import Path

from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Header, String
from visualization_msgs.msg import MarkerArray

from . import qos, runtime
from .conversions import candidates_from_msgs, grasp_to_msg
from .core.analysis import AnalysisResult
from .core.errors import GraError
from .core.planner import GraspPlanner, RequestError, SelectionRequest
from .core.proximity import compile_kernels
from .core.scene_files import load_scene
from .intake import Intake, Outcome, message_key
from .params import BY_NAME, SPECS, ParameterError, Settings, coerce_changes, share_dir
from .publishing import OutputBuilder
from .scene_model import SceneModel
from .worker import AnalysisWorker

try:
    from gra_ros_interfaces.msg import EndEffectorReport, GraspableSurfaceArray, ObjectMesh, ObjectPoses
    from gra_ros_interfaces.srv import SelectEndEffector
except ImportError:  # pragma: no cover - exercised only on a broken install
    sys.stderr.write("gra_node: the gra_ros_interfaces package is not built or not sourced. Build both packages, "
                     "e.g.\n  colcon build --base-paths src/gra_ros src/gra_ros/gra_ros_interfaces\n"
                     "then `source install/setup.bash`.\n")
    raise

SUMMARY_PERIOD_S = 30.0  # pose-driven analyses are logged at DEBUG, with an INFO summary this often


class GraNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("gra", **kwargs)
        self._settings = Settings.create(self._start_overrides())  # ParameterError: the node does not start
        for spec in SPECS:
            self.declare_parameter(spec.name, self._settings[spec.name], spec.descriptor(), ignore_override=True)
        self._pending: Settings | None = None  # validated in the on-set callback, applied in the post-set one
        self.add_pre_set_parameters_callback(self._coerce_parameters)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        s = self._settings
        self._scene = SceneModel(s["frame_id"], s["pose_tolerance_m"], math.radians(s["pose_tolerance_deg"]),
                                 s["pending_pose_timeout_s"])
        self._intake = Intake(self._scene, lambda: self._settings["max_faces"])
        self._planner = GraspPlanner()
        self._outputs = OutputBuilder()
        self._latest: AnalysisResult | None = None  # immutable; replaced whole by the worker
        self._previous: AnalysisResult | None = None  # worker thread only
        self._structural = True  # the next analysis follows a mesh or parameter change (logged at INFO)
        self._summary = {"analyses": 0, "since": time.monotonic()}
        self._worker = AnalysisWorker(self._analyse_once, lambda: self._settings["debounce_s"],
                                      lambda exc: self.get_logger().error(
                                          f"analysis failed, last good result kept: {exc!r}"))

        self._input_errors = self.create_publisher(String, "~/input_errors", qos.INPUT_ERRORS)
        self._markers_pub = self.create_publisher(MarkerArray, "~/graspable_surfaces", qos.OUTPUT_LATCHED)
        self._surfaces_pub = self.create_publisher(GraspableSurfaceArray, "~/surfaces", qos.OUTPUT_LATCHED)
        inputs = MutuallyExclusiveCallbackGroup()
        for profile in (qos.OBJECTS_LATCHED, qos.OBJECTS_VOLATILE):
            self.create_subscription(ObjectMesh, "objects", self._on_object, profile, callback_group=inputs)
        self.create_subscription(ObjectPoses, "object_poses", self._on_poses, qos.POSES, callback_group=inputs)
        self.create_service(SelectEndEffector, "~/select_end_effector", self._on_select,
                            callback_group=MutuallyExclusiveCallbackGroup())
        self.create_timer(0.5, lambda: self._report(self._intake.expire()), callback_group=inputs)

        if s["scene_file"]:
            self._load_scene_file(s["scene_file"])
            self._worker.request()
        self._worker.start()
        self.get_logger().info(f"ready: frame '{s['frame_id']}', end-effectors {[e.name for e in s.effectors]}, "
                               f"{len(self._scene.ids())} objects")

    # ---------------------------------------------------------------- parameters
    def _start_overrides(self) -> dict:
        """The -p / --params-file values given for our parameters (rclpy has no public accessor for them)."""
        given = {name: p.value for name, p in getattr(self, "_parameter_overrides", {}).items()}
        unknown = sorted(n for n in given if n not in BY_NAME and n != "use_sim_time")
        if unknown:
            self.get_logger().warning(f"ignoring unknown parameters {unknown}")
        return {n: v for n, v in given.items() if n in BY_NAME}

    def _coerce_parameters(self, params: list[Parameter]) -> list[Parameter]:
        """An integer given for a double parameter (``ros2 param set /gra theta_deg 20``) becomes a double."""
        out = []
        for p in params:
            spec = BY_NAME.get(p.name)
            if spec is not None and spec.kind == "double" and p.type_ == Parameter.Type.INTEGER:
                p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
            out.append(p)
        return out

    def _validate_parameters(self, params: list[Parameter]) -> SetParametersResult:
        try:
            self._pending = self._settings.changed(coerce_changes({p.name: p.value for p in params}))
        except Exception as exc:  # any failure (a bad file, a bad value) is a refusal, never a crash
            reason = str(exc) if isinstance(exc, GraError) else f"{type(exc).__name__}: {exc}"
            self.get_logger().warning(f"parameter change refused, old values kept: {reason}")
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _apply_parameters(self, _params: list[Parameter]) -> None:
        new, old = self._pending, self._settings
        if new is None:
            return
        self._settings, self._pending = new, None
        self._scene.translation_tolerance = new["pose_tolerance_m"]
        self._scene.rotation_tolerance = math.radians(new["pose_tolerance_deg"])
        self._scene.pending_timeout = new["pending_pose_timeout_s"]
        if new.needs_analysis(old):
            self._scene.touch()  # the output changes: a new scene_version
            self._structural = True
            self._worker.request()

    def _load_scene_file(self, path: str) -> None:
        p = Path(path)
        if not p.is_absolute() and not p.is_file():
            p = share_dir() / path
        try:
            snap = load_scene(p, max_faces=self._settings["max_faces"])
        except GraError as exc:
            raise ParameterError(f"scene_file '{path}': {exc}") from exc
        if snap.frame_id != self._scene.frame_id:
            raise ParameterError(f"scene_file '{path}' is in frame '{snap.frame_id}', not the node's frame_id "
                                 f"'{self._scene.frame_id}'")
        for o in snap.objects.values():
            self._scene.add(o.id, o.mesh, o.is_obstacle, o.pose)
        self.get_logger().info(f"loaded scene file {p}: {len(snap.objects)} objects")

    # ---------------------------------------------------------------- inputs
    def _report(self, outcome: Outcome) -> None:
        for reason in outcome.errors:
            self.get_logger().warning(f"rejected input: {reason}", throttle_duration_sec=1.0)
            self._input_errors.publish(String(data=reason))
        if outcome.note:
            self.get_logger().debug(outcome.note)
        if outcome.changed:
            self._structural = self._structural or outcome.settle
            self._worker.request(settle=outcome.settle)

    def _on_object(self, msg: ObjectMesh, info) -> None:
        if not self._intake.seen(message_key(info, msg)):  # the same message on the second subscription: once
            self._report(self._intake.object(msg))

    def _on_poses(self, msg: ObjectPoses) -> None:
        self._report(self._intake.poses(msg))

    # ---------------------------------------------------------------- analysis (worker thread)
    def _analyse_once(self) -> None:
        structural, self._structural = self._structural, False
        snapshot, settings = self._scene.snapshot(), self._settings
        result = self._planner.analyse(snapshot, settings.effectors, settings.gra, self._previous)
        self._previous = self._latest = result
        if self._worker.stopping:
            return
        self._publish(result, settings["marker_simplify_m"])
        self._planner.checker(snapshot)  # BVHs and the broad phase of this scene, built here, not in a call
        compile_kernels()  # database pruning's kernel (once): here, not in the first service call
        self._log_analysis(result, snapshot, structural)

    def _publish(self, result: AnalysisResult, simplify: float) -> None:
        header = Header(frame_id=result.frame_id)
        header.stamp = self.get_clock().now().to_msg()
        for name, build, pub in (("markers", self._outputs.markers, self._markers_pub),
                                 ("surfaces", self._outputs.surfaces, self._surfaces_pub)):
            if name == "surfaces" and self._worker.superseded:
                return  # a newer scene is waiting and its analysis publishes both: skip the large message
            out = build(result, header, simplify)
            if out.warning:
                self.get_logger().warning(out.warning)
            pub.publish(out.data)
        if not gc.isenabled() or gc.get_freeze_count():
            return
        # what exists after the first full publish (modules, numba, the start-up scene's caches) lives as long as
        # the node: keep the garbage collector from traversing it again on every full collection
        gc.collect()
        gc.freeze()

    def _log_analysis(self, result: AnalysisResult, snapshot, structural: bool) -> None:
        counts = {e: len(result.subsurfaces(e)) for e in result.end_effectors}
        line = (f"scene_version {snapshot.version}: {len(snapshot.objects)} objects, surfaces {counts}, "
                f"recomputed {sorted(result.recomputed)}, {result.timings['total'] * 1000:.0f} ms")
        if structural:
            self.get_logger().info(line)
            return
        self.get_logger().debug(line)
        self._summary["analyses"] += 1
        elapsed = time.monotonic() - self._summary["since"]
        if elapsed >= SUMMARY_PERIOD_S:
            self.get_logger().info(f"{self._summary['analyses']} pose-driven analyses in the last {elapsed:.0f} s; "
                                   f"latest: {line}")
            self._summary = {"analyses": 0, "since": time.monotonic()}

    # ---------------------------------------------------------------- service
    def _on_select(self, request: SelectEndEffector.Request, response: SelectEndEffector.Response):
        snapshot, settings = self._scene.snapshot(), self._settings
        response.scene_version = snapshot.version
        try:
            selection = self._planner.select(snapshot, settings.effectors, settings.gra, SelectionRequest(
                target_id=request.target_id, end_effectors=tuple(request.end_effectors),
                candidates=candidates_from_msgs(request.candidate_grasps),
                n_samples=settings["n_samples"], theta=math.radians(settings["theta_deg"]), seed=settings["seed"],
            ), latest=self._latest)
        except RequestError as exc:
            self.get_logger().warning(f"select_end_effector: {exc}")
            response.success, response.message = False, str(exc)
            return response
        limit = request.max_grasps or settings["max_grasps"]
        response.reports = [EndEffectorReport(
            name=r.name, feasible=r.feasible, reason=r.reason, graspable_area=float(r.graspable_area),
            surface_count=r.surface_count, valid_grasp_count=r.valid_grasp_count,
            computation_time=float(r.computation_time)) for r in selection.reports]
        response.selected_end_effector = selection.selected
        response.grasps = [grasp_to_msg(g) for g in selection.grasps[:limit]]
        response.success = True
        response.message = (f"selected '{selection.selected}' with {len(response.grasps)} grasps"
                            if selection.selected else f"no end-effector can grasp '{request.target_id}' here: "
                            + "; ".join(f"{r.name}: {r.reason}" for r in selection.reports))
        return response

    def stop(self, timeout: float = 1.0) -> bool:
        """Stop the analysis thread; False if a run is still finishing (it publishes nothing more)."""
        return self._worker.stop(timeout)


def main(args: list[str] | None = None) -> int:
    # The analysis thread makes thousands of short shapely/numpy calls that release the GIL; when another thread
    # holds it, each re-acquisition can wait up to the switch interval (5 ms by default). A shorter one bounds it.
    sys.setswitchinterval(0.0005)
    stop = runtime.init(args)
    node = None
    try:
        node = GraNode()
    except GraError as exc:  # a bad parameter or scene file: one line, no traceback
        runtime.shutdown(node)
        return runtime.fail("gra_node", f"not started: {exc}")
    # one thread: the callbacks are short (the analysis has its own thread); rclpy's MultiThreadedExecutor
    # spun hot under a 100 Hz pose stream and slowed the analysis thread 5-10x through the GIL
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        runtime.spin(executor, stop)
    finally:
        finished = node.stop(0.5)
        if not finished:
            node.get_logger().info("stopping while an analysis runs: it is abandoned")
        executor.shutdown(timeout_sec=1.0)
        runtime.shutdown(node)
    if not finished:
        # the analysis thread is inside numpy / GEOS / FCL code: interpreter finalisation under it can crash, and
        # nothing it holds needs saving (outputs are published, the scene is in the inputs): leave now, rc 0
        runtime.exit_now(0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
