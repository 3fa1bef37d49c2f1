"""gra_node: wiring only. Parameters (``params``), input checks (``intake``), the analysis thread (``worker``),
the outputs (``publishing``), QoS (``qos``) and the planner (``core.planner``) each live in their own module.

Topics (default node name ``gra``): subscribes ``objects`` (ObjectMesh) and ``object_poses`` (ObjectPoses);
publishes ``~/graspable_surfaces`` (MarkerArray), ``~/surfaces`` (GraspableSurfaceArray) and
``~/input_errors`` (std_msgs/String, one line per rejected input) and ``~/grasp_markers`` (MarkerArray, the last
answer's grasps); serves ``~/select_end_effector``.
"""

from __future__ import annotations

import importlib
import math
import sys
import time
from concurrent.futures import ThreadPoolExecutor

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.parameter import Parameter
from std_msgs.msg import Header, String
from visualization_msgs.msg import MarkerArray

from . import qos, replay, runtime
from .cdr import ObjectMeshDecoder
from .conversions import fill_response, selection_request
from .core import jit, proximity, touch
from .core.analysis import AnalysisResult
from .core.children import stop_helper_server
from .core.errors import GraError
from .core.planner import GraspPlanner, RequestError
from .diagnostics import Health
from .intake import ErrorThrottle, Intake, IntakeLimits, Outcome, message_key
from .markers import grasp_markers
from .params import SPECS, Settings, coerce_changes, integers_as_doubles, load_scene_file, start_overrides
from .publishing import OutputPublisher
from .request_values import RequestValues
from .scene_model import SceneModel
from .service_host import ServiceHost
from .worker import AnalysisWorker, RunLog

try:
    from gra_ros_interfaces.msg import ObjectMesh, ObjectPoses
    from gra_ros_interfaces.srv import SelectEndEffector
except ImportError:  # pragma: no cover - exercised only on a broken install
    sys.stderr.write("gra_node: the gra_ros_interfaces package is not built or not sourced. Build both packages, "
                     "e.g.\n  colcon build --base-paths src/gra_ros src/gra_ros/gra_ros_interfaces\n"
                     "then `source install/setup.bash`.\n")
    raise


BURST_QUIET_S = 0.5  # after a publisher of objects matches, an analysis waits for this much quiet on the inputs


class GraNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("gra", **kwargs)
        self._settings = Settings.create(start_overrides(self))  # ParameterError: the node does not start
        for spec in SPECS:
            self.declare_parameter(spec.name, self._settings[spec.name], spec.descriptor(), ignore_override=True)
        self._pending: Settings | None = None  # validated in the on-set callback, applied in the post-set one
        self.add_pre_set_parameters_callback(integers_as_doubles)
        self.add_on_set_parameters_callback(self._validate_parameters)
        self.add_post_set_parameters_callback(self._apply_parameters)

        s = self._settings
        self._scene = SceneModel(s["frame_id"], s["pose_tolerance_m"], math.radians(s["pose_tolerance_deg"]),
                                 s["pending_pose_timeout_s"])
        self._intake = Intake(self._scene, lambda: IntakeLimits(
            max_faces=self._settings["max_faces"], max_vertices=self._settings["max_vertices"],
            bound=self._settings["workspace_bound_m"]))
        self._mesh_decoder = ObjectMeshDecoder()  # ``objects`` arrives as bytes (two subscriptions, one thread)
        if self._mesh_decoder.warning:  # said once, at start
            self.get_logger().warning(self._mesh_decoder.warning)
        self._throttle = ErrorThrottle()
        self._planner = GraspPlanner()
        self._planner.limit_memory(s["cache_mb"])
        self._use_disk(s)
        self._planner.use_processes(s["analysis_processes"])
        self._planner.answer_in(s["answer_processes"])
        self._latest: AnalysisResult | None = None  # immutable; replaced whole by the worker
        self._previous: AnalysisResult | None = None  # worker thread only
        self._failed: set[tuple] = set()  # (object id, state) whose failure was reported (worker thread only)
        self._structural = True  # the next analysis follows a mesh or parameter change (logged at INFO)
        self._first_version: int | None = None  # the first scene's version (set at start or by the worker)
        self._output_key: str | None = None  # where its outputs go in the persistent cache (worker)
        self._replayed = None  # the stored outputs published for it, until its analysis is done
        self._behind_since: float | None = None  # when the first run that left objects to the background started
        self._whole_once = False  # whether an analysis had every object (a start's first scene comes out in parts)
        self._run_log = RunLog(self.get_logger().info, self.get_logger().debug)
        self._worker = AnalysisWorker(self._analyse_once, lambda: self._settings["debounce_s"],
                                      lambda exc: self.get_logger().error(
                                          f"analysis failed, last good result kept: {exc!r}"))
        # a new object's cold work goes to the worker processes; the moves of the others are published meanwhile
        self._planner.work_behind(lambda: self._worker.request(settle=False))

        self._health = Health(f"gra_ros: {self.get_fully_qualified_name()}")
        self._diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", qos.INPUT_ERRORS)
        self._input_errors = self.create_publisher(String, "~/input_errors", qos.INPUT_ERRORS)
        self._outputs = OutputPublisher(self, lambda: self._worker.superseded)
        self._grasp_markers = self.create_publisher(MarkerArray, "~/grasp_markers", qos.OUTPUT_LATCHED)
        self._drawing = ThreadPoolExecutor(max_workers=1, thread_name_prefix="grasp_markers")  # off the answer's path
        self._to_draw: tuple | None = None  # (answering thread) the last answer's grasps, drawn once it is sent
        self._answered = False  # (drawing thread) whether an answer was drawn yet
        inputs = MutuallyExclusiveCallbackGroup()
        # a publisher that matches brings its latched objects as a burst: analyse them together, not piecemeal
        matched = SubscriptionEventCallbacks(matched=lambda info: info.current_count_change > 0
                                             and self._worker.expect_burst(BURST_QUIET_S))
        for profile in (qos.OBJECTS_LATCHED, qos.OBJECTS_VOLATILE):
            self.create_subscription(ObjectMesh, "objects", self._on_object, profile, callback_group=inputs,
                                     event_callbacks=matched, raw=True)
        self.create_subscription(ObjectPoses, "object_poses", self._on_poses, qos.POSES, callback_group=inputs)
        # requests are taken in a process of their own and answered on a thread of their own: a long one never
        # holds up intake or parameters
        self._requests = ServiceHost(self, "select_end_effector", self._on_select, self.get_logger().error,
                                     self.get_logger().info, answered=self._draw_answer)
        self._requests.launch()  # its process starts while this one goes on starting; answers begin below
        self.create_timer(0.5, self._housekeeping, callback_group=inputs)
        self.create_timer(1.0, lambda: self._diagnostics.publish(self._health.array(
            self.get_clock().now().to_msg(), self._planner.cache_bytes() / 2**20)), callback_group=inputs)

        if s["scene_file"]:
            count = self._scene.load(load_scene_file(s["scene_file"], s["frame_id"], s["max_faces"],
                                                     self._planner.disk))
            self.get_logger().info(f"loaded scene file {s['scene_file']}: {count} objects")
            self._replay_stored(self._scene.snapshot(), s)  # here, before the threads and processes start
            if self._replayed is None:  # its analysis may have cold work: the workers' fork server starts now
                self._planner.start_helpers()
            self._worker.request()
        # what the stored outputs could do without (numba, scipy), imported now on this thread, before the
        # threads that use them start: no import of theirs ever runs on two threads at once
        jit.materialize_all()
        importlib.import_module("scipy.sparse")
        importlib.import_module("scipy.spatial")
        self._worker.start()
        self._requests.start()
        if not s["scene_file"]:
            # objects come later (from perception): the answer processes get ready meanwhile, not in the first
            # call after the first scene (~1.4 s). With a scene file they start after its first output is out
            self._planner.start_answers()
        self.get_logger().info(f"ready: frame '{s['frame_id']}', end-effectors {[e.name for e in s.effectors]}, "
                               f"{len(self._scene.ids())} objects")

    # ---------------------------------------------------------------- parameters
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
        self._planner.limit_memory(new["cache_mb"])
        self._use_disk(new)
        self._planner.use_processes(new["analysis_processes"])
        self._planner.answer_in(new["answer_processes"])
        if new.needs_analysis(old):
            self._scene.touch()  # the output changes: a new scene_version
            self._structural = True
            self._worker.request()

    def _use_disk(self, settings: Settings) -> None:
        self._planner.use_disk(settings.disk_cache_path, int(settings["disk_cache_mb"] * (1 << 20)),
                               lambda message: self.get_logger().warning(message))

    # ---------------------------------------------------------------- inputs
    def _report(self, outcome: Outcome) -> None:
        for reason in outcome.errors:
            self.get_logger().warning(f"rejected input: {reason}", throttle_duration_sec=1.0)
            if self._throttle.admit(time.monotonic()):
                self._input_errors.publish(String(data=reason))
        if outcome.note:
            self.get_logger().debug(outcome.note)
        if outcome.changed:
            self._structural = self._structural or outcome.settle
            self._worker.request(settle=outcome.settle)

    def _housekeeping(self) -> None:
        """Every 0.5 s: expire held poses on time, summarise throttled errors."""
        self._report(self._intake.expire())
        summary = self._throttle.summary()
        if summary:
            self._input_errors.publish(String(data=summary))

    def _on_object(self, data: bytes, info) -> None:
        try:
            msg = self._mesh_decoder.decode(data)  # its mesh as arrays (cdr.py), or rclpy's message
        except Exception as exc:  # bytes no decoder reads: an input error, never a dead callback
            self._report(Outcome(errors=(f"ObjectMesh could not be decoded ({type(exc).__name__}: {exc}); the "
                                         "previous scene is kept",)))
            return
        if self._intake.seen(message_key(info, msg)):  # the same message on the second subscription: once
            return
        with self._worker.holding():  # an analysis waiting for the burst to settle waits for this mesh too
            outcome = self._intake.object(msg)
        self._report(outcome)

    def _on_poses(self, msg: ObjectPoses, info) -> None:
        now = time.time_ns()  # the middleware's reception time is system time, like an unsimulated header.stamp
        stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        delay = max(0.0, (self.get_clock().now().nanoseconds - stamp) * 1e-9) if stamp else None
        received = info.get("received_timestamp", 0) if info else 0
        self._health.pose_received(delay_s=delay, wait_s=max(0.0, (now - received) * 1e-9) if received else 0.0)
        self._report(self._intake.poses(msg))

    # ---------------------------------------------------------------- analysis (worker thread)
    def _analyse_once(self) -> None:
        started = time.monotonic()
        structural, self._structural = self._structural, False
        snapshot, settings = self._scene.snapshot(), self._settings
        if self._first_version is None:  # this process's first scene: its outputs may be stored from a run before
            self._replay_stored(snapshot, settings)
        read, written = self._planner.disk_counts()
        result = self._planner.analyse(snapshot, settings.effectors, settings.gra, self._previous)
        read, written = (now - then for now, then in zip(self._planner.disk_counts(), (read, written), strict=True))
        self._previous = self._latest = result
        if self._worker.stopping:
            return
        self._report_failures(result)
        self._health.analysed(snapshot.version, len(snapshot.objects), result.timings["total"],
                              len(result.failures))
        published = self._outputs.last
        replayed = self._replayed if snapshot.version == self._first_version else None
        self._outputs.publish(result, settings["marker_simplify_m"], replayed)
        self._replayed = None
        self._note_background(snapshot.version, result.pending, started, self._outputs.last is not published)
        if self._output_key is not None and snapshot.version == self._first_version and not result.pending \
                and self._outputs.last is not published and snapshot.objects:
            # the first scene, complete and published in full: for the next start on it (``replay``)
            replay.save(self._planner.disk, self._output_key, self._outputs.last)
            self._output_key = None
        self._whole_once = self._whole_once or not result.pending
        if self._whole_once:  # (not while a start's first scene comes out: its workers need the cores)
            self._planner.prepare_answers(snapshot)  # new meshes go to the answer processes now, not in a call
            if not settings["answer_processes"]:
                self._planner.checker(snapshot)  # BVHs and the broad phase of this scene, built here, not in a call
            proximity.compile_kernels()  # pruning's and the fingers' kernels: here, not in the first service call
            touch.compile_kernels()
        counts = {e: len(result.subsurfaces(e)) for e in result.end_effectors}
        waiting = f", still analysed in the background {sorted(result.pending)}" if result.pending else ""
        self._run_log.record(f"scene_version {snapshot.version}: {len(snapshot.objects)} objects, surfaces {counts}, "
                             f"recomputed {sorted(result.recomputed)}{waiting}, "
                             f"{result.timings['total'] * 1000:.0f} ms"
                             + (f"; persistent cache: {read} read, {written} written" if read or written else ""),
                             structural)

    def _note_background(self, version: int, pending: frozenset[str], started: float, sent: bool) -> None:
        """Say (INFO) when the objects left to the background are all analysed and published (``sent``: this run
        published its ``~/surfaces``; a newer analysis waiting skips that, and publishes it), and how long that
        took from the start of the run that left the first of them (a cold start's objects come out one after
        the other: this is the whole scene's time)."""
        if pending:
            if self._behind_since is None:
                self._behind_since = started
            return
        if self._behind_since is not None and sent:
            self.get_logger().info(f"scene_version {version}: every object analysed and published, "
                                   f"{time.monotonic() - self._behind_since:.2f} s after the run that left the "
                                   "first of them to the background")
            self._behind_since = None

    def _replay_stored(self, snapshot, settings: Settings) -> None:
        """Publish the outputs stored for exactly this scene and settings by an earlier run, if any (``replay``);
        else remember the key, to store this run's outputs of it. The first scene's (a scene file's: at start)."""
        t0 = time.perf_counter()
        self._first_version = snapshot.version
        try:
            key = replay.output_key(snapshot, settings)
            pair = replay.load(self._planner.disk, key)
            if pair is None:
                self._output_key = key
                return
            self._outputs.replay(pair, time.perf_counter() - t0)
            self._replayed = pair  # its analysis publishes nothing more of it
        except Exception as exc:  # an accelerator, never a reason not to start: the analysis publishes anyway
            self.get_logger().warning(f"stored outputs not published: {exc!r}")
            return
        self.get_logger().info(f"scene_version {snapshot.version}: published the outputs stored for this very "
                               f"scene and settings ({(time.perf_counter() - t0) * 1000:.0f} ms, persistent "
                               "cache); analysing it for the service")

    def _report_failures(self, result: AnalysisResult) -> None:
        """An object whose analysis failed is reported once per state (mesh and pose), then skipped quietly."""
        failed = {(oid, result.object_states.get(oid)) for oid in result.failures}
        for oid, _state in failed - self._failed:
            reason = f"object '{oid}' skipped: {result.failures[oid]}; the other objects are analysed as usual"
            self.get_logger().error(reason)
            self._input_errors.publish(String(data=reason))
        self._failed = failed

    # ---------------------------------------------------------------- service
    def _on_select(self, request: RequestValues) -> SelectEndEffector.Response:
        t0 = time.monotonic()
        try:
            return self._answer(request, SelectEndEffector.Response())
        finally:
            self._health.answered(time.monotonic() - t0)

    def _answer(self, request: RequestValues, response: SelectEndEffector.Response) -> SelectEndEffector.Response:
        snapshot, settings = self._scene.snapshot(), self._settings
        response.scene_version = snapshot.version
        self._to_draw = None  # a failed answer draws nothing
        try:
            selection = self._planner.select(snapshot, settings.effectors, settings.gra,
                                             selection_request(request, settings), latest=self._latest)
            limit = request.max_grasps or settings["max_grasps"]
            header = Header(frame_id=snapshot.frame_id, stamp=self.get_clock().now().to_msg())
            effectors = {e.name: e for e in settings.effectors}
            self._to_draw = (list(selection.grasps[:limit]), effectors, header)  # once the answer is sent
            return fill_response(response, selection, limit)
        except RequestError as exc:
            self.get_logger().warning(f"select_end_effector: {exc}")
            response.success, response.message = False, str(exc)
        except Exception as exc:  # never an uncaught exception in a service: the node keeps running
            self.get_logger().error(f"select_end_effector failed: {exc!r}")
            response.success, response.message = False, f"internal error: {type(exc).__name__}: {exc}"
        return response

    def _draw_answer(self) -> None:
        """(answering thread, the response sent) Draw its grasps on the drawing thread: ~140 markers of Python
        objects for 20 grasps, which held the GIL beside the response's own serialisation when drawn at once."""
        job, self._to_draw = self._to_draw, None
        if job is not None:
            self._drawing.submit(self._draw, *job)

    def _draw(self, grasps, effectors, header) -> None:
        """~/grasp_markers of one answer (on the drawing thread, in the answers' order)."""
        try:
            self._grasp_markers.publish(grasp_markers(grasps, effectors, header))
        except Exception as exc:  # a display failure never touches the answers
            self.get_logger().error(f"~/grasp_markers not published: {exc!r}")
        if not self._answered:  # after the first answer: what it imported and built lives as long as the node
            self._answered = True
            runtime.freeze_long_lived()

    def stop(self, timeout: float = 1.0) -> bool:
        """Stop the analysis and request threads; False if one is still busy (it publishes nothing more)."""
        self._planner.close()  # first: an analysis waiting for its workers returns at once
        stop_helper_server()  # the node is going: its helpers' fork server too, even mid-import
        worker = self._worker.stop(timeout)
        requests = self._requests.stop(timeout / 2)
        self._drawing.shutdown(wait=False, cancel_futures=True)
        self._health.close()
        return requests and worker


def main(args: list[str] | None = None) -> int:
    # The analysis thread makes thousands of short shapely/numpy calls that release the GIL; when another thread
    # holds it, each re-acquisition can wait up to the switch interval (5 ms by default). A shorter one bounds it.
    sys.setswitchinterval(0.0005)
    return runtime.run_node("gra_node", GraNode, args)


if __name__ == "__main__":
    sys.exit(main())
