"""The node's pieces without DDS: parameter spec and settings, the analysis worker, input intake, the outputs'
builder, the planner's typed request errors and render_markers' scene bookkeeping."""

from __future__ import annotations

import gc
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from geometry_msgs.msg import Pose
from rclpy.serialization import deserialize_message, serialize_message
from scenes import box_on_table, scene
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from gra_ros.cdr import ObjectMeshDecoder
from gra_ros.conversions import mesh_to_msg, pose_to_msg
from gra_ros.core.analysis import analyze
from gra_ros.core.errors import PoseError
from gra_ros.core.planner import GraspPlanner, RequestError, SelectionRequest
from gra_ros.core.scene import SceneSnapshot
from gra_ros.core.scene_files import primitive_mesh
from gra_ros.core.transforms import RigidTransform
from gra_ros.diagnostics import Health
from gra_ros.intake import Intake, IntakeLimits
from gra_ros.params import BY_NAME, ParameterError, Settings, coerce_changes
from gra_ros.publishing import CHECK_SAMPLE, OutputBuilder
from gra_ros.scene_model import SceneModel
from gra_ros.tools.render_markers import SceneMeshes
from gra_ros.worker import AnalysisWorker
from gra_ros_interfaces.msg import GraspableSurfaceArray, ObjectMesh, ObjectPoses


# ---------------------------------------------------------------- parameters
def test_integers_are_accepted_for_doubles_and_bad_values_named() -> None:
    assert coerce_changes({"theta_deg": 20}) == {"theta_deg": 20.0}
    assert isinstance(coerce_changes({"theta_deg": 20})["theta_deg"], float)
    for change, words in [({"theta_deg": 500}, "theta_deg = 500.0 is outside [1, 180]"),
                          ({"n_samples": 2.5}, "n_samples must be integer"),
                          ({"theta_deg": "abc"}, "theta_deg must be double"),
                          ({"theta_deg": float("nan")}, "finite"),
                          ({"theta_deg": True}, "theta_deg must be double"),
                          ({"no_such": 1}, "unknown parameter 'no_such'")]:
        with pytest.raises(ParameterError, match=words.replace("[", r"\[").replace("]", r"\]")):
            coerce_changes(change)


def test_start_values_checked_in_one_place() -> None:
    s = Settings.create({"theta_deg": 20, "n_samples": 100})
    assert s["theta_deg"] == 20.0 and s["n_samples"] == 100 and [e.name for e in s.effectors]
    with pytest.raises(ParameterError, match="frame_id must be a non-empty"):
        Settings.create({"frame_id": ""})
    with pytest.raises(ParameterError, match="max_epsilon_deg"):
        Settings.create({"max_epsilon_deg": 5.0, "initial_epsilon_deg": 10.0})
    with pytest.raises(ParameterError, match="unknown parameters"):
        Settings.create({"thetadeg": 20.0})


def test_rotations_per_assignment_reach_alg2_and_need_a_new_analysis() -> None:
    """The speed / area knob of Alg. 2 (``rotations_per_assignment``, ``curved_rotations_per_assignment``): an
    integer in [1, 64], into ``ConstraintParameters``, and a change of it is a new analysis."""
    base = Settings.create()
    assert (base.gra.constraints.rotations_per_assignment, base.gra.constraints.curved_rotations_per_assignment) \
        == (6, 2)
    fewer = base.changed(coerce_changes({"rotations_per_assignment": 3, "curved_rotations_per_assignment": 1}))
    assert (fewer.gra.constraints.rotations_per_assignment, fewer.gra.constraints.curved_rotations_per_assignment) \
        == (3, 1)
    assert fewer.needs_analysis(base) and fewer.gra != base.gra
    for change, words in [({"rotations_per_assignment": 0}, "outside [1, 64]"),
                          ({"curved_rotations_per_assignment": 65}, "outside [1, 64]"),
                          ({"rotations_per_assignment": 2.5}, "must be integer")]:
        with pytest.raises(ParameterError, match=words.replace("[", r"\[").replace("]", r"\]")):
            coerce_changes(change)


def test_unchanged_end_effector_files_keep_the_same_effectors_and_need_no_analysis(tmp_path) -> None:
    s = Settings.create()
    again = s.changed({"end_effector_files": [""]})
    assert again.effectors is s.effectors and not again.needs_analysis(s)
    assert not s.changed({"n_samples": 100, "theta_deg": 30.0, "seed": 3}).needs_analysis(s)
    assert s.changed({"normal_tolerance_deg": 25.0}).needs_analysis(s)

    # the same files under other names: same content, same effectors
    from gra_ros.params import effector_paths

    copies = []
    for p in effector_paths([""]):
        dst = tmp_path / p.split("/")[-1]
        dst.write_bytes(Path(p).read_bytes())
        copies.append(str(dst))
    assert s.changed({"end_effector_files": copies}).effectors is s.effectors


@pytest.mark.parametrize(("content", "words"), [
    (b"\xff\xfe\x00bad", "UnicodeDecodeError|utf-8"),
    (b"name: [unclosed", "end_effector"),
    (b"just a string", "end_effector|mapping|must"),
])
def test_any_broken_end_effector_file_is_a_refusal(tmp_path, content, words) -> None:
    bad = tmp_path / "bad.yaml"
    bad.write_bytes(content)
    with pytest.raises(ParameterError, match=words):
        Settings.create().changed({"end_effector_files": [str(bad)]})
    with pytest.raises(ParameterError, match=r"missing\.yaml: end-effector file not found"):
        Settings.create().changed({"end_effector_files": [str(tmp_path / "missing.yaml")]})


def test_the_persistent_cache_directory_is_checked_on_change_and_can_be_turned_off(tmp_path, monkeypatch) -> None:
    monkeypatch.setenv("ROS_HOME", str(tmp_path / "ros_home"))
    s = Settings.create()
    assert s.disk_cache_path == tmp_path / "ros_home" / "gra_ros" / "cache"
    assert s.changed({"disk_cache_mb": 0.0}).disk_cache_path is None
    moved = s.changed({"disk_cache_dir": str(tmp_path / "elsewhere")})
    assert moved.disk_cache_path == tmp_path / "elsewhere" and moved.disk_cache_path.is_dir()
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    with pytest.raises(ParameterError, match=r"disk_cache_dir .* cannot be used"):
        s.changed({"disk_cache_dir": str(blocker / "cache")})
    assert not moved.needs_analysis(s)  # where results are kept does not change them


def test_frame_id_and_scene_file_are_read_only() -> None:
    assert BY_NAME["frame_id"].descriptor().read_only and BY_NAME["scene_file"].descriptor().read_only
    assert not BY_NAME["theta_deg"].descriptor().read_only


# ---------------------------------------------------------------- worker
def test_worker_coalesces_requests_and_stops_promptly() -> None:
    runs, started, release = [], threading.Event(), threading.Event()

    def run() -> None:
        runs.append(time.monotonic())
        started.set()
        release.wait(5.0)

    w = AnalysisWorker(run, lambda: 0.0, lambda exc: None)
    w.start()
    w.request()
    assert started.wait(2.0)
    for _ in range(5):  # five requests during one run: exactly one more run
        w.request(settle=False)
    assert w.superseded
    release.set()
    deadline = time.monotonic() + 2.0
    while len(runs) < 2 and time.monotonic() < deadline:
        time.sleep(0.01)
    time.sleep(0.2)
    assert len(runs) == 2
    t0 = time.monotonic()
    assert w.stop(1.0) and time.monotonic() - t0 < 0.5


def test_an_expected_burst_waits_for_its_quiet_only_while_it_can_be_arriving(monkeypatch) -> None:
    """A publisher that just matched makes the next mesh's run wait for the burst's quiet; one that matched long
    ago (its latched objects are in) does not hold up a later mesh beyond the debounce."""
    import gra_ros.worker as worker

    runs: list[float] = []
    w = AnalysisWorker(lambda: runs.append(time.monotonic()), lambda: 0.01, lambda exc: None)
    w.start()

    def delay() -> float:
        t0, n = time.monotonic(), len(runs)
        w.request()
        deadline = t0 + 3.0
        while len(runs) == n and time.monotonic() < deadline:
            time.sleep(0.005)
        return runs[-1] - t0

    w.expect_burst(0.4)
    assert delay() >= 0.35  # the burst's quiet
    monkeypatch.setattr(worker, "BURST_WINDOW_S", 0.0, raising=False)
    w.expect_burst(0.25)  # its window (4 quiet periods) ends 1 s from now
    time.sleep(1.1)
    assert delay() < 0.15  # the debounce only (0.25 s: the burst's quiet, long after it)
    assert w.stop(1.0)


def test_worker_stop_during_debounce_and_during_a_run() -> None:
    w = AnalysisWorker(lambda: None, lambda: 30.0, lambda exc: None)  # a 30 s debounce
    w.start()
    w.request()
    time.sleep(0.1)
    t0 = time.monotonic()
    assert w.stop(1.0) and time.monotonic() - t0 < 0.3

    busy = threading.Event()
    w = AnalysisWorker(lambda: (busy.set(), time.sleep(3.0)), lambda: 0.0, lambda exc: None)
    w.start()
    w.request()
    assert busy.wait(2.0)
    t0 = time.monotonic()
    assert not w.stop(0.2) and w.stopping and time.monotonic() - t0 < 0.5  # the run finishes on its own


def test_worker_survives_a_failing_run() -> None:
    errors, calls = [], []

    def run() -> None:
        calls.append(1)
        if len(calls) == 1:
            raise np.linalg.LinAlgError("Eigenvalues did not converge")

    w = AnalysisWorker(run, lambda: 0.0, errors.append)
    w.start()
    w.request()
    time.sleep(0.2)
    w.request()
    time.sleep(0.2)
    assert len(calls) == 2 and len(errors) == 1 and w.stop(1.0)


# ---------------------------------------------------------------- intake
def _add(oid: str, extents=(0.05, 0.05, 0.05), at=None, op=ObjectMesh.ADD) -> ObjectMesh:
    msg = ObjectMesh(id=oid, operation=op, mesh=mesh_to_msg(primitive_mesh({"box": list(extents)})))
    if at is not None:
        msg.has_initial_pose, msg.initial_pose = True, pose_to_msg(RigidTransform(np.eye(3), at))
    msg.header.frame_id = "world"
    return msg


def test_a_message_on_both_subscriptions_is_applied_once() -> None:
    intake = Intake(SceneModel(), IntakeLimits)
    add, remove = _add("a", at=[0, 0, 0]), ObjectMesh(id="a", operation=ObjectMesh.REMOVE)
    key_add, key_remove = (123, 1, "a", 0), (124, 2, "a", 1)
    assert not intake.seen(key_add) and intake.object(add).changed
    assert intake.seen(key_add)  # the volatile copy
    assert not intake.seen(key_remove) and intake.object(remove).changed
    assert intake.seen(key_remove)  # the second REMOVE is never applied: no "unknown object" error
    assert not intake.seen(None) and not intake.seen(None)  # no identity: never treated as a copy


def test_an_identical_add_changes_nothing_and_a_held_pose_is_not_an_error() -> None:
    model = SceneModel()
    intake = Intake(model, IntakeLimits)
    assert intake.object(_add("a", at=[0, 0, 0])).changed
    version = model.version
    same = intake.object(_add("a", at=[0, 0, 0]))
    assert not same.changed and not same.errors and model.version == version
    held = intake.poses(ObjectPoses(ids=["ghost"], poses=[Pose()]))
    assert not held.errors and not held.changed


def test_health_reports_the_poses_delay_and_the_nodes_own_wait_per_period() -> None:
    health = Health("gra_ros: gra_node")
    health.pose_received(delay_s=0.04, wait_s=0.01)
    health.pose_received(delay_s=None, wait_s=0.12)  # unstamped: only the wait in the node is known
    health.pose_received(delay_s=0.03, wait_s=0.02)
    first = health.status(cache_mib=1.0)
    values = {kv.key: kv.value for kv in first.values}
    assert (values["pose_intake_delay_max_s"], values["pose_wait_max_s"]) == ("0.0400", "0.1200")
    assert first.level == first.OK  # the stamped delay stayed under 0.1 s
    values = {kv.key: kv.value for kv in health.status(cache_mib=1.0).values}
    assert (values["pose_intake_delay_max_s"], values["pose_wait_max_s"]) == ("0.0000", "0.0000")  # a new period
    junk = [[i] for i in range(200_000)]  # tracked objects for a full collection to traverse
    gc.collect()
    values = {kv.key: kv.value for kv in health.status(cache_mib=1.0).values}
    health.close()
    del junk
    assert float(values["gc_pause_max_s"]) > 0.0


def test_held_pose_expires_on_time_and_is_never_applied_late() -> None:
    model = SceneModel(pending_timeout=0.2)
    intake = Intake(model, IntakeLimits)
    intake.poses(ObjectPoses(ids=["late"], poses=[pose_to_msg(RigidTransform(np.eye(3), [0.3, 0, 0]))]))
    assert not intake.expire().errors
    time.sleep(0.3)
    out = intake.expire()
    assert len(out.errors) == 1 and "pose for 'late' dropped" in out.errors[0]

    # a mesh after expiry (no expire() call in between) does not take the stale pose: it waits for a new one
    intake.poses(ObjectPoses(ids=["late2"], poses=[pose_to_msg(RigidTransform(np.eye(3), [0.3, 0, 0]))]))
    time.sleep(0.3)
    assert not intake.object(_add("late2")).changed
    assert "late2" not in model.snapshot().objects


def test_a_mesh_sent_again_is_the_same_mesh_and_limits_still_apply() -> None:
    """A second instance of a model (and the fast decoder's arrays of it) is the mesh object the first one made;
    a tighter limit still rejects it, and an inward-wound mesh is reported each time it is sent."""
    limit = [IntakeLimits()]
    model = SceneModel()
    intake = Intake(model, lambda: limit[0])
    assert intake.object(_add("a", at=[0, 0, 0])).changed and intake.object(_add("b", at=[0.2, 0, 0])).changed
    decoded = ObjectMeshDecoder()
    for _ in range(2):  # decoded as arrays (checked when the decoder was made)
        assert intake.object(decoded.decode(serialize_message(_add("c", at=[0.4, 0, 0])))).changed
        model.remove("c")
    assert decoded.trusted
    objects = model.snapshot().objects
    assert objects["a"].mesh is objects["b"].mesh
    assert intake.object(_add("c", at=[0.4, 0, 0])).changed and model.snapshot().objects["c"].mesh is objects["a"].mesh
    inward = _add("d", at=[0.6, 0, 0])
    for t in inward.mesh.triangles:
        t.vertex_indices = t.vertex_indices[::-1].copy()
    for _ in range(2):
        out = intake.object(inward)
        assert "wound inward" in out.errors[0]
        model.remove("d")
    limit[0] = IntakeLimits(max_faces=5)
    assert "more than max_faces=5" in intake.object(_add("e", at=[0, 0, 0])).errors[0]


def test_intake_rejections_name_the_problem() -> None:
    intake = Intake(SceneModel(), lambda: IntakeLimits(max_faces=5))
    assert "more than max_faces=5" in intake.object(_add("big")).errors[0]
    assert "empty id" in intake.object(_add("")).errors[0]
    wrong = _add("a", at=[0, 0, 0])
    wrong.header.frame_id = "camera"
    assert "frame 'camera'" in intake.object(wrong).errors[0]


# ---------------------------------------------------------------- outputs and planner
def test_output_builder_serialises_and_keeps_only_live_regions(end_effectors) -> None:
    snap = scene(box_on_table("a", [0.06, 0.06, 0.1]), box_on_table("b", [0.06, 0.06, 0.1], x=0.3))
    result = analyze(snap, end_effectors)
    out = OutputBuilder()
    header = Header(frame_id="world")
    markers = deserialize_message(out.markers(result, header, 0.001).data, MarkerArray)
    surfaces = deserialize_message(out.surfaces(result, header, 0.001).data, GraspableSurfaceArray)
    assert markers.markers[0].action == Marker.DELETEALL
    assert len(markers.markers) - 1 == len(surfaces.surfaces) == len(result.subsurfaces()) > 0
    assert len(out) == len(result.subsurfaces())

    # 'b' removed: its cached messages go at the next publish
    smaller = analyze(scene(box_on_table("a", [0.06, 0.06, 0.1])), end_effectors)
    out.markers(smaller, header, 0.001)
    assert len(out) == len(smaller.subsurfaces()) < len(result.subsurfaces())


def test_new_objects_markers_from_numpy_decode_as_the_ordinary_ones(end_effectors) -> None:
    """A first output past its checked sample, and after it a new object's markers, are encoded from their
    triangles (no Point objects); the arrays decode to what rclpy serialises of the plainly built markers."""
    from gra_ros.markers import result_to_markers

    header = Header(frame_id="world")
    boxes = analyze(scene(*(box_on_table(f"b{i}", [0.05, 0.06, 0.08], x=0.2 * i) for i in range(4))), end_effectors)
    first = OutputBuilder().markers(boxes, header, 0.001)  # checked on its first markers, the rest from numpy
    assert first.warning is None and len(boxes.subsurfaces()) > CHECK_SAMPLE + 1
    plain = serialize_message(result_to_markers(boxes, header))
    assert deserialize_message(first.data, MarkerArray) == deserialize_message(plain, MarkerArray)

    out = OutputBuilder()
    out.markers(analyze(scene(box_on_table("a", [0.06, 0.06, 0.1])), end_effectors), header, 0.001)
    bigger = analyze(scene(box_on_table("a", [0.06, 0.06, 0.1]), box_on_table("c", [0.05, 0.07, 0.03], x=0.3)),
                     end_effectors)
    fast = out.markers(bigger, header, 0.001)
    assert fast.warning is None and out._tails.trusted
    plain = serialize_message(result_to_markers(bigger, header))
    assert deserialize_message(fast.data, MarkerArray) == deserialize_message(plain, MarkerArray)
    assert any(m.text.startswith("c ") for m in deserialize_message(fast.data, MarkerArray).markers)

    # the new object's markers were written without building a Marker each (once both encoders are checked)
    from gra_ros.markers import MarkerHead

    heads = [e.marker for key, e in out._cache.items() if key[0] == "c"]
    assert heads and all(isinstance(m, MarkerHead) for m in heads)


def test_a_first_surfaces_output_checked_on_its_smallest_elements_decodes_as_the_ordinary_one(end_effectors) -> None:
    """The fast path of ~/surfaces is checked on the smallest elements of a first output (not its first ones, which
    may be large), then trusted for the rest: the whole array decodes to the plainly built message."""
    from gra_ros.conversions import object_frame_mesh, subsurface_to_msg

    header = Header(frame_id="world")
    boxes = analyze(scene(*(box_on_table(f"b{i}", [0.05 + 0.01 * i, 0.06, 0.08], x=0.2 * i) for i in range(4))),
                    end_effectors)
    subsurfaces = boxes.subsurfaces()
    sizes = [s.triangles.shape[0] for s in subsurfaces]
    assert len(subsurfaces) > CHECK_SAMPLE + 1 and sorted(sizes)[:CHECK_SAMPLE] != sizes[:CHECK_SAMPLE]
    out = OutputBuilder()
    first = out.surfaces(boxes, header, 0.001)
    assert first.warning is None and out._surfaces.trusted
    plain = GraspableSurfaceArray(header=header, scene_version=boxes.scene_version,
                                  computation_time=float(boxes.timings["total"]),
                                  object_ids=sorted(boxes.object_states), pending_ids=sorted(boxes.pending),
                                  surfaces=[subsurface_to_msg(s, object_frame_mesh(s.triangles, pose).in_scene(pose))
                                            for s, pose in ((s, boxes.object_poses[s.object_id]) for s in subsurfaces)])
    assert deserialize_message(first.data, GraspableSurfaceArray) == \
        deserialize_message(serialize_message(plain), GraspableSurfaceArray)


def test_planner_refuses_bad_requests_with_typed_errors(end_effectors) -> None:
    planner = GraspPlanner()
    params = Settings.create().gra
    snap = scene(box_on_table("a", [0.06, 0.06, 0.1]))
    for snapshot, req, words in [
        (SceneSnapshot.of([]), SelectionRequest(target_id="a"),
         "the scene is empty"),
        (snap, SelectionRequest(target_id="zz"), "unknown target_id 'zz'"),
        (snap, SelectionRequest(target_id="table"), "is an obstacle"),
        (snap, SelectionRequest(target_id="a", end_effectors=("claw",)), "unknown end-effectors"),
    ]:
        with pytest.raises(RequestError, match=words):
            planner.select(snapshot, end_effectors, params, req)
    sel = planner.select(snap, end_effectors, params, SelectionRequest(target_id="a", n_samples=100))
    assert sel.selected and sel.grasps


def test_request_motion_fields_are_checked_and_zero_means_the_parameters() -> None:
    from geometry_msgs.msg import Vector3

    from gra_ros.conversions import motion_limits
    from gra_ros_interfaces.srv import SelectEndEffector

    settings = Settings.create({"approach_distance": 0.12, "retreat_distance": 0.07})
    plain = motion_limits(SelectEndEffector.Request(target_id="a"), settings)
    assert (plain.approach_distance, plain.retreat_distance, plain.limited) == (0.12, 0.07, False)
    own = motion_limits(SelectEndEffector.Request(approach_distance=0.05, approach_axis=Vector3(z=-2.0),
                                                  approach_cone_deg=30.0), settings)
    assert own.approach_distance == 0.05 and own.limited and np.allclose(own.cone_axis, [0, 0, -1])
    for fields, words in [({"approach_cone_deg": 30.0}, "needs a finite, non-zero approach_axis"),
                          ({"approach_cone_deg": -1.0}, "approach_cone_deg = -1.0 must be in [0, 180]"),
                          ({"approach_distance": -0.1}, "approach_distance = -0.1 must be in [0, 1] m"),
                          ({"retreat_distance": float("nan")}, "retreat_distance = nan must be"),
                          ({"retreat_distance": 1e300}, "retreat_distance = 1e+300 must be"),
                          ({"approach_cone_deg": 10.0, "approach_axis": Vector3(x=float("inf"))}, "approach_axis")]:
        with pytest.raises(RequestError) as err:
            motion_limits(SelectEndEffector.Request(**fields), settings)
        assert words in str(err.value), str(err.value)
    with pytest.raises(ParameterError, match="retreat must be one of"):
        Settings.create().changed(coerce_changes({"retreat": "sideways"}))


# ---------------------------------------------------------------- render_markers
def test_render_scene_uses_initial_poses_and_survives_remove() -> None:
    meshes = SceneMeshes()
    meshes.on_object(_add("a", at=[0.5, 0.0, 0.0]))
    meshes.on_object(_add("b"))  # no pose yet: not drawn
    tris, _ = meshes.posed()["a"]
    assert abs(tris[..., 0].mean() - 0.5) < 1e-9 and "b" not in meshes.posed()
    meshes.on_object(ObjectMesh(id="a", operation=ObjectMesh.REMOVE))
    meshes.on_object(ObjectMesh(id="never_added", operation=ObjectMesh.REMOVE))
    meshes.on_poses(ObjectPoses(ids=["b"], poses=[pose_to_msg(RigidTransform(np.eye(3), [0, 0.2, 0]))]))
    assert set(meshes.posed()) == {"b"}


def _reference_candidate(m):
    """A candidate Grasp message read field by field (the way the node read them before request values)."""
    from gra_ros.core.grasps import Grasp

    p, o = m.pose.position, m.pose.orientation
    contacts = np.array([[c.x, c.y, c.z] for c in m.contacts], dtype=np.float64).reshape(-1, 3)
    return Grasp(m.end_effector, m.grasp_mode, RigidTransform.from_pose([p.x, p.y, p.z], [o.x, o.y, o.z, o.w]),
                 float(m.aperture), contacts, float(m.score))


def _candidate_msgs(n: int, seed: int) -> list:
    from geometry_msgs.msg import Point

    from gra_ros_interfaces.msg import Grasp as GraspMsg

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        m = GraspMsg(end_effector=["", "parallel_gripper", "reflex_hand"][i % 3],
                     grasp_mode=["pinch", "power", "nope"][i % 2 + (i % 7 == 0)],
                     aperture=float(rng.uniform(0, 0.1)), score=float(rng.uniform()))
        m.pose.position.x, m.pose.position.y, m.pose.position.z = (float(v) for v in rng.normal(0, 0.1, 3))
        q = rng.normal(size=4) * rng.choice([1e-3, 1.0, 1e120])  # any scale: normalised on the way in
        m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z, m.pose.orientation.w = (float(v) for v in q)
        m.contacts = [Point(x=float(a), y=float(b), z=float(c)) for a, b, c in rng.normal(0, 0.05, (i % 4, 3))]
        out.append(m)
    return out


def test_request_values_give_the_candidates_of_the_message_bit_for_bit_and_name_a_bad_one() -> None:
    """The request process sends a request as arrays (``request_values``); the node's candidates from them are
    those read message by message, and a bad pose is refused with the same words and index."""
    from gra_ros.conversions import selection_request
    from gra_ros.request_values import request_values
    from gra_ros_interfaces.srv import SelectEndEffector

    settings = Settings.create()
    msgs = _candidate_msgs(300, seed=4)
    request = SelectEndEffector.Request(target_id="t", end_effectors=["reflex_hand"], candidate_grasps=msgs,
                                        max_grasps=7, approach_cone_deg=30.0)
    request.approach_axis.z = -1.0
    values = request_values(request)
    assert values.target_id == "t" and values.end_effectors == ("reflex_hand",) and values.max_grasps == 7
    for plain in (selection_request(request, settings), selection_request(values, settings)):
        got, want = plain.candidates.grasps(), [_reference_candidate(m) for m in msgs]
        assert len(got) == len(want) == 300
        for g, w in zip(got, want, strict=True):
            assert (g.end_effector, g.grasp_mode, g.aperture, g.score) == (w.end_effector, w.grasp_mode, w.aperture,
                                                                           w.score)
            assert g.pose.matrix.tobytes() == w.pose.matrix.tobytes() and g.contacts.tobytes() == w.contacts.tobytes()
        assert plain.limits.cone_axis.tolist() == [0.0, 0.0, -1.0] and plain.max_grasps == 7

    for index, field, value in ((17, "x", float("nan")), (40, None, 0.0)):
        bad = _candidate_msgs(60, seed=5)
        if field:
            setattr(bad[index].pose.position, field, value)
        else:
            o = bad[index].pose.orientation
            o.x = o.y = o.z = o.w = value
        with pytest.raises(PoseError) as want:
            _reference_candidate(bad[index])
        with pytest.raises(RequestError) as got:
            selection_request(SelectEndEffector.Request(target_id="t", candidate_grasps=bad), settings)
        assert str(got.value) == f"request rejected: candidate_grasps[{index}]: {want.value}"


def test_packed_candidates_are_screened_as_grasp_by_grasp(end_effectors) -> None:
    """``candidate_problem`` on a packed database (screened all at once) finds the same first bad grasp, with
    the same words, as grasp by grasp; ``for_effector`` keeps what the tuple filter kept."""
    from gra_ros.conversions import selection_request
    from gra_ros.core.grasps import candidate_problem
    from gra_ros_interfaces.srv import SelectEndEffector

    settings = Settings.create()
    rng = np.random.default_rng(9)
    for trial in range(12):
        msgs = _candidate_msgs(80, seed=trial)
        for m in msgs:  # mostly well-formed: fingertip grasps with their 2 contacts near the hand
            m.grasp_mode, m.end_effector = "fingertip", ["", "parallel_gripper"][trial % 2]
            p = m.pose.position
            m.contacts = m.contacts[:0] + [type(p)(x=p.x + 0.01 * k, y=p.y, z=p.z) for k in (1, -1)]
        spoil = rng.choice(80, size=trial % 4, replace=False)
        for k, i in enumerate(spoil.tolist()):
            if k == 0:
                msgs[i].contacts = msgs[i].contacts[:1]
            elif k == 1:
                msgs[i].contacts[0].y = float("inf")
            else:
                msgs[i].contacts[1].x += 0.5 + trial
        packed = selection_request(SelectEndEffector.Request(target_id="t", candidate_grasps=msgs), settings)
        grasps = packed.candidates.grasps()
        assert candidate_problem(packed.candidates, end_effectors) == candidate_problem(grasps, end_effectors)
        assert bool(candidate_problem(grasps, end_effectors)) == (trial % 4 > 0)
        for e in end_effectors:
            kept = packed.candidates.for_effector(e.name).grasps()
            want = [g for g in grasps if g.end_effector in ("", e.name)]
            assert [g.pose.matrix.tobytes() + g.contacts.tobytes() for g in kept] == \
                [g.pose.matrix.tobytes() + g.contacts.tobytes() for g in want]


def test_a_stored_output_pair_replays_as_the_same_outputs_stamped_now(end_effectors, tmp_path) -> None:
    """Both outputs stored with the places of their stamps (``replay``), read back and restamped, decode to exactly
    what the builder makes of the same analysis with the new header and computation_time; a stored pair that does
    not fit its bytes is dropped, not replayed."""
    import struct

    from gra_ros import replay
    from gra_ros.cdr import restamped, surface_array_offsets
    from gra_ros.core.store import DiskStore
    from gra_ros.publishing import OutputPair

    def header(sec: int, nanosec: int) -> Header:
        h = Header(frame_id="world")
        h.stamp.sec, h.stamp.nanosec = sec, nanosec
        return h

    result = analyze(scene(*(box_on_table(f"b{i}", [0.05, 0.06, 0.08], x=0.2 * i) for i in range(4))), end_effectors)
    out = OutputBuilder()
    markers, surfaces = out.markers(result, header(100, 5), 0.001), out.surfaces(result, header(100, 5), 0.001)
    pair = OutputPair(markers=markers.data, marker_stamps=markers.stamps, surfaces=surfaces.data,
                      surface_stamps=surfaces.stamps, computation_time_at=surface_array_offsets("world")[1])
    assert pair.replayable and len(pair.marker_stamps) == len(result.subsurfaces()) + 1 > CHECK_SAMPLE + 1

    warnings: list[str] = []
    store = DiskStore(tmp_path, 1 << 26, warnings.append)
    assert replay.save(store, "pair", pair)
    back = replay.load(store, "pair")
    assert back == pair and not warnings

    fresh = OutputBuilder()  # the same analysis built anew as of the replay
    expected_markers = deserialize_message(fresh.markers(result, header(200, 7), 0.001).data, MarkerArray)
    expected_surfaces = deserialize_message(fresh.surfaces(result, header(200, 7), 0.001).data, GraspableSurfaceArray)
    expected_surfaces.computation_time = 0.25
    replayed = restamped(back.markers, back.marker_stamps, 200, 7)
    assert deserialize_message(bytes(replayed), MarkerArray) == expected_markers
    replayed = restamped(back.surfaces, back.surface_stamps, 200, 7)
    struct.pack_into("<d", replayed, back.computation_time_at, 0.25)
    assert deserialize_message(bytes(replayed), GraspableSurfaceArray) == expected_surfaces
    assert expected_markers.markers[1].header.stamp.sec == 200 and expected_surfaces.header.stamp.nanosec == 7

    # offsets past the bytes: dropped with a warning
    store.put("broken", "outputs", {**replay.encode(pair), "marker_stamps": np.array([len(pair.markers)])})
    assert replay.load(store, "broken") is None and not store.contains("broken") and warnings
    # an output made the ordinary way (no stamp offsets) is never stored
    assert not replay.save(store, "plain", OutputPair(markers=pair.markers, marker_stamps=(), surfaces=pair.surfaces,
                                                      surface_stamps=pair.surface_stamps, computation_time_at=20))


def test_the_stored_outputs_key_is_the_exact_scene_and_every_setting(tmp_path) -> None:
    """The key of a scene's stored outputs changes with any object's pose by one bit, its mesh, its obstacle flag,
    the scene_version, the frame and any parameter; equal scenes built apart give one key."""
    from gra_ros import replay

    def snap(x: float = 0.1, extents=(0.05, 0.05, 0.05), obstacle: bool = False, version: int = 3,
             frame: str = "world") -> SceneSnapshot:
        box = box_on_table("a", list(extents), x=x)
        box = type(box)(box.id, box.mesh, box.pose, obstacle)
        return SceneSnapshot.of([box_on_table("b", [0.04, 0.04, 0.04], x=-0.2), box], frame, version)

    settings = Settings.create({})
    key = replay.output_key(snap(), settings)
    assert replay.output_key(snap(), Settings.create({})) == key
    changed = [snap(x=float(np.nextafter(0.1, 1.0))), snap(extents=(0.05, 0.05, 0.051)), snap(obstacle=True),
               snap(version=4), snap(frame="map")]
    keys = {replay.output_key(s, settings) for s in changed}
    keys.add(replay.output_key(snap(), settings.changed(coerce_changes({"marker_simplify_m": 0.002}))))
    keys.add(replay.output_key(snap(), settings.changed(coerce_changes({"normal_tolerance_deg": 14.0}))))
    assert key not in keys and len(keys) == len(changed) + 2


def test_the_node_module_imports_no_numba_scipy_or_trimesh_until_they_are_needed() -> None:
    """A restart publishes its stored outputs before any kernel runs: importing the node must not import numba
    (0.3 s), scipy.spatial (0.2 s) or trimesh (0.3 s); a kernel's first call then brings numba in."""
    import subprocess
    import sys

    code = ("import sys; import gra_ros.node; heavy = ('numba', 'scipy', 'trimesh');"
            "print(sorted(m for m in heavy if m in sys.modules));"
            "from gra_ros.core import proximity; proximity.compile_kernels(); print('numba' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.split() == ["[]", "True"], out.stdout + out.stderr
