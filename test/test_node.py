"""gra_node as users run it: a real process, real DDS on loopback, real meshes in, markers/surfaces/service out."""

from __future__ import annotations

import copy
import math
import re
import signal
import sqlite3
import time

import numpy as np
import pytest
from geometry_msgs.msg import Vector3
from node_harness import GraHarness, box_mesh, pose, table_and_boxes, vertices_of
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import Marker, MarkerArray

from gra_ros import replay
from gra_ros.core.store import DiskStore
from gra_ros_interfaces.msg import Grasp, GraspableSurfaceArray

pytestmark = pytest.mark.ros


@pytest.fixture
def gra(tmp_path, ros_domain):
    h = GraHarness(tmp_path, {"max_faces": 5000})
    yield h
    h.close()


def test_scene_in_markers_and_surfaces_out(gra: GraHarness) -> None:
    table_and_boxes(gra, {"a": (0.0, 0.0), "b": (0.3, 0.0)})
    msg = gra.wait_version_covering({"table", "a", "b"})
    assert msg.header.frame_id == "world" and msg.scene_version >= 3 and msg.computation_time > 0
    ees = {s.end_effector for s in msg.surfaces}
    assert ees == {"parallel_gripper", "reflex_hand"}
    assert {s.object_id for s in msg.surfaces} == {"a", "b"}  # the table is an obstacle, never a target
    for s in msg.surfaces:
        v = np.array([[p.x, p.y, p.z] for p in s.region.vertices])
        idx = np.array([list(t.vertex_indices) for t in s.region.triangles])
        assert s.area > 0 and idx.min() == 0 and idx.max() == len(v) - 1  # indexed, every vertex used
        assert abs(math.hypot(s.normal.x, s.normal.y, s.normal.z) - 1) < 1e-6
        assert v[:, 2].min() > -1e-6  # nothing below the table top: the bottom faces are pruned
    gra.wait_for(lambda: gra.markers and len(gra.markers[-1].markers) == len(msg.surfaces) + 1, 10, "markers")
    markers = gra.markers[-1].markers
    assert markers[0].action == Marker.DELETEALL
    assert all(m.type == Marker.TRIANGLE_LIST and m.header.frame_id == "world" for m in markers[1:])
    assert {m.ns.split("/")[0] for m in markers[1:]} == ees
    colours = {m.ns.split("/")[0]: (round(m.color.r, 2), round(m.color.g, 2), round(m.color.b, 2))
               for m in markers[1:] if m.id == 0}
    assert len(set(colours.values())) == 2
    assert len({(m.ns, m.id) for m in markers[1:]}) == len(markers) - 1  # unique ids per namespace
    for m in markers[1:]:  # points in the object frame under the object's pose: on the object, above the table
        p = m.pose.position
        world = np.array([[q.x, q.y, q.z] for q in m.points]) + np.array([p.x, p.y, p.z])  # boxes are not rotated here
        x_expected = 0.3 if m.text.startswith("b ") else 0.0
        assert np.abs(world[:, 0] - x_expected).max() < 0.035 and world[:, 2].min() > 0.0, m.text
    assert "does not encode" not in gra.log()  # the serialised-pieces fast path passed its self-check here


def test_moved_object_gives_new_version_within_a_second(gra: GraHarness) -> None:
    table_and_boxes(gra, {"a": (0.0, 0.0), "b": (0.3, 0.0)})
    before = gra.wait_version_covering({"table", "a", "b"})
    # analysed, not only published: a node that ran on this scene before publishes its stored outputs first
    gra.wait_for(lambda: re.search(rf"scene_version {before.scene_version}: \d+ objects", gra.log()), 30,
                 "the analysis of that version")
    old_b = vertices_of(before, "b")
    t0 = time.monotonic()
    gra.move({"b": pose(0.3, 0.2, 0.05)})
    elapsed = gra.wait_for(lambda: gra.surfaces[-1].scene_version > before.scene_version, 5, "a new version")
    assert elapsed < 1.0, f"pose -> new surfaces took {elapsed:.2f} s"
    after = gra.latest_surfaces()
    new_b = vertices_of(after, "b")
    assert np.allclose(new_b[:, 1].mean() - old_b[:, 1].mean(), 0.2, atol=0.01)
    assert np.allclose(np.sort(vertices_of(after, "a"), axis=0), np.sort(vertices_of(before, "a"), axis=0))
    assert time.monotonic() - t0 < 5


def test_late_subscriber_gets_latched_outputs(gra: GraHarness) -> None:
    table_and_boxes(gra, {"a": (0.0, 0.0)})
    first = gra.wait_version_covering({"table", "a"})
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from visualization_msgs.msg import MarkerArray

    from gra_ros_interfaces.msg import GraspableSurfaceArray

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = rclpy.create_node("late", context=ctx)
    got: dict[str, object] = {}
    from node_harness import LATCHED

    node.create_subscription(GraspableSurfaceArray, "/gra/surfaces", lambda m: got.__setitem__("s", m), LATCHED)
    node.create_subscription(MarkerArray, "/gra/graspable_surfaces", lambda m: got.__setitem__("m", m), LATCHED)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    end = time.monotonic() + 15
    while len(got) < 2 and time.monotonic() < end:
        ex.spin_once(timeout_sec=0.1)
    ex.shutdown()
    node.destroy_node()
    rclpy.shutdown(context=ctx)
    assert got["s"].scene_version == first.scene_version
    assert len(got["m"].markers) == len(first.surfaces) + 1


def test_service_for_both_end_effectors(gra: GraHarness) -> None:
    table_and_boxes(gra, {"a": (0.0, 0.0)})
    gra.wait_version_covering({"table", "a"})
    resp = gra.call(target_id="a", max_grasps=7)
    assert resp.success, resp.message
    assert {r.name for r in resp.reports} == {"parallel_gripper", "reflex_hand"}
    assert resp.selected_end_effector == resp.reports[0].name and resp.reports[0].feasible
    assert 0 < len(resp.grasps) <= 7
    assert all(g.end_effector == resp.selected_end_effector for g in resp.grasps)
    scores = [g.score for g in resp.grasps]
    assert scores == sorted(scores, reverse=True)
    for g in resp.grasps:  # contacts on the 6 x 6 x 10 cm box at the origin
        for c in g.contacts:
            assert abs(c.x) <= 0.0301 and abs(c.y) <= 0.0301 and -1e-6 <= c.z <= 0.1001
    only = gra.call(target_id="a", end_effectors=["parallel_gripper"])
    assert only.success and [r.name for r in only.reports] == ["parallel_gripper"]


def test_service_returns_executable_grasps_within_the_cone_and_draws_them(gra: GraHarness) -> None:
    table_and_boxes(gra, {"a": (0.0, 0.0)})
    gra.wait_version_covering({"table", "a"})
    resp = gra.call(target_id="a", max_grasps=4, approach_axis=Vector3(z=-1.0), approach_cone_deg=30.0,
                    retreat_distance=0.05)
    assert resp.success and resp.grasps, resp.message
    mounts = {"parallel_gripper": "robotiq_85_base_link", "reflex_hand": "reflex_mount"}
    for g in resp.grasps:
        d = np.array([g.approach_direction.x, g.approach_direction.y, g.approach_direction.z])
        assert abs(np.linalg.norm(d) - 1.0) < 1e-9 and d[2] <= -np.cos(np.radians(30.0)) + 1e-9
        assert g.approach_distance == pytest.approx(0.10) and g.retreat_distance == pytest.approx(0.05)
        pre, at = g.pre_grasp_pose.position, g.pose.position
        assert np.allclose([pre.x, pre.y, pre.z], np.array([at.x, at.y, at.z]) - 0.10 * d, atol=1e-9)
        assert g.mount_frame == mounts[g.end_effector] and g.pre_grasp_aperture >= g.aperture
        assert [g.retreat_direction.x, g.retreat_direction.y, g.retreat_direction.z] == [0.0, 0.0, 1.0]
    gra.wait_for(lambda: gra.grasp_markers, what="~/grasp_markers")
    markers = gra.grasp_markers[-1].markers
    assert markers[0].action == Marker.DELETEALL
    arrows = [m for m in markers if m.type == Marker.ARROW and m.action == Marker.ADD]
    assert len(arrows) == len(resp.grasps), [(m.ns, m.type, m.action) for m in markers]
    assert all(m.header.frame_id == "world" for m in markers)
    assert {m.ns for m in markers if m.type == Marker.CUBE} == {f"grasp_{k}/boxes" for k in range(len(resp.grasps))}
    bad = gra.call(target_id="a", approach_cone_deg=30.0)
    assert not bad.success and "approach_axis" in bad.message, bad.message


def test_service_prunes_candidate_grasps(gra: GraHarness) -> None:
    table_and_boxes(gra, {"a": (0.0, 0.0)})
    gra.wait_version_covering({"table", "a"})
    generated = gra.call(target_id="a", end_effectors=["parallel_gripper"], max_grasps=3)
    assert generated.grasps
    # the same grasps as a database in the object frame (box at z = 0.05), plus one floating in the air
    db = []
    for g in generated.grasps:
        g.pose.position.z -= 0.05
        for c in g.contacts:
            c.z -= 0.05
        db.append(g)
    air = Grasp(end_effector="parallel_gripper", grasp_mode="fingertip", pose=pose(0.5, 0.5, 0.5), aperture=0.06)
    air.contacts = [type(db[0].contacts[0])(x=0.5, y=0.47, z=0.5), type(db[0].contacts[0])(x=0.5, y=0.53, z=0.5)]
    resp = gra.call(target_id="a", end_effectors=["parallel_gripper"], candidate_grasps=[*db, air])
    assert resp.success, resp.message
    assert resp.reports[0].valid_grasp_count == len(db)
    assert all(abs(g.pose.position.x) < 0.2 for g in resp.grasps)
    # a candidate with one contact for a two-contact mode is a client error: named in the answer, node unharmed
    air.contacts = air.contacts[:1]
    bad = gra.call(target_id="a", end_effectors=["parallel_gripper"], candidate_grasps=[*db, air])
    assert not bad.success and f"candidate_grasps[{len(db)}]" in bad.message and "2 contacts" in bad.message, \
        bad.message
    still_serving = gra.call(target_id="a", end_effectors=["parallel_gripper"], candidate_grasps=[db[0]])
    assert still_serving.success and still_serving.reports[0].valid_grasp_count == 1, still_serving.message


BAD_REQUESTS = [
    ({"target_id": "nope"}, "unknown target_id 'nope'"),
    ({"target_id": "table"}, "is an obstacle"),
    ({"target_id": "a", "end_effectors": ["suction_cup"]}, "unknown end-effectors ['suction_cup']"),
]


def test_service_rejects_bad_requests(gra: GraHarness) -> None:
    """Each bad request in turn, on one node: refused with the reason; a good one is answered after them."""
    table_and_boxes(gra, {"a": (0.0, 0.0)})
    gra.wait_version_covering({"table", "a"})
    for fields, words in BAD_REQUESTS:
        resp = gra.call(**fields)
        assert not resp.success and words in resp.message, (fields, resp.message)
    assert gra.call(target_id="a", end_effectors=["parallel_gripper"], max_grasps=1).success


def test_service_on_empty_scene(gra: GraHarness) -> None:
    resp = gra.call(target_id="a")
    assert not resp.success and "scene is empty" in resp.message


def _bad_meshes():
    from geometry_msgs.msg import Point
    from shape_msgs.msg import Mesh, MeshTriangle

    nan = box_mesh([0.05, 0.05, 0.05])
    nan.vertices[3] = Point(x=float("nan"), y=0.0, z=0.0)
    out_of_range = box_mesh([0.05, 0.05, 0.05])
    out_of_range.triangles[2] = MeshTriangle(vertex_indices=[0, 1, 99])
    too_many = box_mesh([0.05, 0.05, 0.05], faces_per_side=5)  # 12 * 4^4 = 3072 faces > max_faces=1000
    return {"nan": (nan, "NaN"), "index": (out_of_range, "outside 0..7"), "empty": (Mesh(), "empty"),
                  "too_many": (too_many, "more than max_faces")}


def test_bad_meshes_rejected_scene_kept(tmp_path, ros_domain) -> None:
    """Each bad mesh in turn tries to replace the good 'a', on one node: each is rejected with its reason (published
    and logged), the scene stays the one before all of them, the service answers on it, the node keeps running."""
    h = GraHarness(tmp_path, {"max_faces": 1000})
    try:
        table_and_boxes(h, {"a": (0.0, 0.0)})
        before = h.wait_version_covering({"table", "a"})
        for n, (kind, (mesh, words)) in enumerate(_bad_meshes().items()):
            if n:
                time.sleep(1.05)  # the log says a rejection at most once a second (~/input_errors each one)
            h.add("a", mesh, pose(0.0, 0.0, 0.05))
            h.wait_for(lambda w=words: any(w in e for e in h.errors), 10, f"an input error naming '{words}' ({kind})")
            assert any(words in e and "'a'" in e and "previous scene is kept" in e for e in h.errors), kind
            assert words in h.log(), kind  # logged, not only published
            resp = h.call(target_id="a", end_effectors=["parallel_gripper"], max_grasps=1)
            assert resp.success and resp.scene_version == before.scene_version, (kind, resp.message)
            assert h.proc.poll() is None, kind
    finally:
        assert h.close() == 0


BAD_POSES = [
    ("zero_quaternion", "zero length"),
    ("nan_quaternion", "finite"),
    ("wrong_frame", "frame 'camera' but this node works in frame 'world'"),
    ("unknown_remove", "REMOVE of unknown object 'ghost'"),
    ("mismatched", "2 ids but 1 poses"),
]


def test_bad_poses_and_ids_rejected(gra: GraHarness) -> None:
    """Each bad pose update or id in turn, on one node: rejected with its reason, nothing changes, the service
    answers on the scene before them."""
    from gra_ros_interfaces.msg import ObjectPoses

    table_and_boxes(gra, {"a": (0.0, 0.0)})
    before = gra.wait_version_covering({"table", "a"})
    for kind, words in BAD_POSES:
        if kind == "zero_quaternion":
            gra.move({"a": pose(0.1, 0, 0.05, (0.0, 0.0, 0.0, 0.0))})
        elif kind == "nan_quaternion":
            gra.move({"a": pose(0.1, 0, 0.05, (float("nan"), 0.0, 0.0, 1.0))})
        elif kind == "wrong_frame":
            gra.move({"a": pose(0.1, 0, 0.05)}, frame="camera")
        elif kind == "unknown_remove":
            gra.remove("ghost")
        else:
            gra.poses.publish(ObjectPoses(ids=["a", "table"], poses=[pose()]))
        gra.wait_for(lambda w=words: any(w in e for e in gra.errors), 10, f"an input error naming '{words}'")
        time.sleep(0.3)
        assert gra.latest_surfaces().scene_version == before.scene_version, kind  # nothing changed
        resp = gra.call(target_id="a", end_effectors=["parallel_gripper"], max_grasps=1)
        assert resp.success and resp.scene_version == before.scene_version, (kind, resp.message)


def test_add_replaces_remove_removes_and_pose_waits_for_mesh(gra: GraHarness) -> None:
    table_and_boxes(gra, {"a": (0.0, 0.0)})
    gra.wait_version_covering({"table", "a"})
    gra.move({"late": pose(0.3, 0.0, 0.05)})  # the pose first (held: not an error) ...
    time.sleep(0.5)
    assert not any("'late'" in e for e in gra.errors), gra.errors
    gra.add("late", box_mesh([0.06, 0.06, 0.1]))  # ... then the mesh, without a pose: it takes the held one
    msg = gra.wait_version_covering({"table", "a", "late"})
    assert abs(vertices_of(msg, "late")[:, 0].mean() - 0.3) < 0.01
    gra.add("a", box_mesh([0.04, 0.04, 0.1]), pose(0.0, 0.0, 0.05))  # replace 'a' with a thinner box
    gra.wait_for(lambda: np.abs(vertices_of(gra.surfaces[-1], "a")[:, :2]).max() < 0.0201, 30, "the replaced 'a'")
    gra.remove("late")
    gra.wait_version_covering({"table", "a"})


def test_bad_parameter_rejected_old_value_kept(gra: GraHarness) -> None:
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import GetParameters, SetParameters

    set_client = gra.node.create_client(SetParameters, "/gra/set_parameters")
    get_client = gra.node.create_client(GetParameters, "/gra/get_parameters")
    assert set_client.wait_for_service(timeout_sec=10)

    def call(client, req):
        fut = client.call_async(req)
        end = time.monotonic() + 10
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.01)
        return fut.result()

    bad = [Parameter(name="theta_deg", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=500.0)),
           Parameter(name="max_epsilon_deg",
                     value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=-1.0)),
           Parameter(name="end_effector_files", value=ParameterValue(
               type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=["/no/such/file.yaml"]))]
    for p in bad:
        result = call(set_client, SetParameters.Request(parameters=[p])).results[0]
        assert not result.successful and result.reason, p.name
    values = call(get_client, GetParameters.Request(names=["theta_deg", "end_effector_files"])).values
    assert values[0].double_value == 15.0 and list(values[1].string_array_value) == [""]
    good = Parameter(name="theta_deg", value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=30.0))
    assert call(set_client, SetParameters.Request(parameters=[good])).results[0].successful


def test_scene_file_parameter_loads_and_analyses_at_start(tmp_path, ros_domain) -> None:
    scene = tmp_path / "two_boxes.yaml"
    scene.write_text(
        "frame_id: world\nobjects:\n"
        "  - {id: table, primitive: {box: [1.0, 1.0, 0.05]}, obstacle: true, pose: {position: [0, 0, -0.025]}}\n"
        "  - {id: box, primitive: {box: [0.06, 0.06, 0.1]}, pose: {position: [0.1, 0, 0.05]}}\n")
    h = GraHarness(tmp_path, {"scene_file": str(scene)})
    try:
        msg = h.wait_version_covering({"table", "box"})
        assert {s.object_id for s in msg.surfaces} == {"box"}
        assert "loaded scene file" in h.log()
    finally:
        assert h.close() == 0


def test_a_restart_reads_its_analysis_from_the_persistent_cache(tmp_path, ros_domain) -> None:
    """Two runs of the node on one scene file with one cache directory: the first computes and writes, the second
    reads everything and writes nothing, and both publish the same surfaces. The second publishes the first's
    stored outputs at once, stamped as of its own start, and nothing more: its analysis has the same content."""
    scene = tmp_path / "scene.yaml"
    scene.write_text(
        "frame_id: world\nobjects:\n"
        "  - {id: table, primitive: {box: [1.0, 1.0, 0.05]}, obstacle: true, pose: {position: [0, 0, -0.025]}}\n"
        "  - {id: box, primitive: {box: [0.06, 0.06, 0.1]}, pose: {position: [0.1, 0, 0.05]}}\n"
        "  - {id: can, primitive: {cylinder: {radius: 0.033, height: 0.1}}, pose: {position: [-0.1, 0, 0.05]}}\n")
    params = {"scene_file": str(scene), "disk_cache_dir": str(tmp_path / "cache")}
    published, logs, outputs = [], [], []
    for run in ("cold", "warm"):
        (tmp_path / run).mkdir()
        started = time.time()
        h = GraHarness(tmp_path / run, params)
        try:
            published.append(h.wait_version_covering({"table", "box", "can"}))
            h.wait_for(lambda h=h: "persistent cache:" in h.log(), 10.0, "the analysis log line")
            time.sleep(0.5)
            with h.lock:
                outputs.append((list(h.surfaces), list(h.markers)))
            logs.append(h.log())
        finally:
            assert h.close() == 0
    assert re.search(r"persistent cache: 0 read, [1-9]\d* written", logs[0]), logs[0]
    assert re.search(r"persistent cache: [1-9]\d* read, 0 written", logs[1]), logs[1]
    assert published[0].surfaces and published[0].surfaces == published[1].surfaces
    assert (tmp_path / "cache" / "results.sqlite").is_file()

    # the first run stored the pair it published; the restart published it at once, restamped, and its analysis
    # (the same content) published nothing more
    assert "published the outputs stored" not in logs[0] and "published the outputs stored" in logs[1], logs[1]
    (cold_surfaces, cold_markers), (warm_surfaces, warm_markers) = outputs
    with sqlite3.connect(tmp_path / "cache" / "results.sqlite") as db:
        keys = [k for (k,) in db.execute("SELECT key FROM entries WHERE kind = 'outputs'")]
    assert len(keys) == 1
    stored = replay.load(DiskStore(tmp_path / "cache", 1 << 30), keys[0])
    assert deserialize_message(stored.surfaces, GraspableSurfaceArray) == cold_surfaces[-1]
    assert deserialize_message(stored.markers, MarkerArray) == cold_markers[-1]

    def content(msg):
        """The message without its stamps and computation_time."""
        msg = copy.deepcopy(msg)
        for m in getattr(msg, "markers", [msg]):
            m.header.stamp.sec = m.header.stamp.nanosec = 0
        if hasattr(msg, "computation_time"):
            msg.computation_time = 0.0
        return msg

    assert len(warm_surfaces) == len(warm_markers) == 1
    assert content(warm_surfaces[0]) == content(cold_surfaces[-1])
    assert content(warm_markers[0]) == content(cold_markers[-1])
    first = warm_surfaces[0]
    assert started < first.header.stamp.sec + first.header.stamp.nanosec * 1e-9 < time.time()


def test_sigint_exits_cleanly(tmp_path, ros_domain) -> None:
    h = GraHarness(tmp_path)
    table_and_boxes(h, {"a": (0.0, 0.0)})
    h.wait_version_covering({"table", "a"})
    assert h.close(signal.SIGINT) == 0
    assert "Traceback" not in h.log()
