"""Hostile messages against the node's intake and request conversion (no DDS): every generated ObjectMesh,
ObjectPoses and SelectEndEffector request ends in a typed rejection or a valid result, never an exception."""

from __future__ import annotations

import math

import numpy as np
import pytest
from geometry_msgs.msg import Point, Pose
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scenes import box_on_table, scene
from shape_msgs.msg import Mesh, MeshTriangle

from gra_ros.conversions import selection_request
from gra_ros.core.planner import GraspPlanner, RequestError
from gra_ros.intake import Intake, IntakeLimits, Outcome
from gra_ros.params import Settings
from gra_ros.scene_model import SceneModel
from gra_ros_interfaces.msg import Grasp, ObjectMesh, ObjectPoses
from gra_ros_interfaces.srv import SelectEndEffector

HOSTILE = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True, width=64),
    st.sampled_from([0.0, 1e-300, -1e-12, 1e12, 1e100, 1e160, 1e200, -1e308, 0.03, -0.05]),
)
SANE = st.floats(min_value=-0.2, max_value=0.2, allow_nan=False)
COORD = st.one_of(SANE, HOSTILE)
FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@st.composite
def poses(draw) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = (draw(COORD) for _ in range(3))
    q = draw(st.one_of(st.just((0.0, 0.0, 0.0, 1.0)), st.tuples(COORD, COORD, COORD, COORD)))
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = q
    return p


@st.composite
def meshes(draw) -> Mesh:
    n = draw(st.integers(0, 12))
    m = Mesh()
    m.vertices = [Point(x=draw(COORD), y=draw(COORD), z=draw(COORD)) for _ in range(n)]
    index = st.one_of(st.integers(0, n + 3), st.just(2**32 - 1))  # uint32 on the wire
    m.triangles = [MeshTriangle(vertex_indices=[draw(index), draw(index), draw(index)])
                   for _ in range(draw(st.integers(0, 16)))]
    return m


@st.composite
def object_meshes(draw) -> ObjectMesh:
    msg = ObjectMesh(id=draw(st.sampled_from(["", "a", "b", "a" * 300, "ünï", "table"])),
                     operation=draw(st.integers(0, 255)), is_obstacle=draw(st.booleans()), mesh=draw(meshes()))
    msg.has_initial_pose = draw(st.booleans())
    if msg.has_initial_pose:
        msg.initial_pose = draw(poses())
    msg.header.frame_id = draw(st.sampled_from(["", "world", "camera"]))
    return msg


@given(st.lists(st.one_of(object_meshes(), st.builds(lambda: None)), min_size=1, max_size=6))
@FUZZ
def test_hostile_object_meshes_are_rejected_or_taken(messages) -> None:
    model = SceneModel()
    intake = Intake(model, lambda: IntakeLimits(max_faces=10, max_vertices=10))
    for msg in messages:
        if msg is None:
            continue
        out = intake.object(msg)
        assert isinstance(out, Outcome) and all(isinstance(e, str) and e for e in out.errors)
    for o in model.snapshot().objects.values():  # whatever was taken is sane geometry in the workspace
        assert np.all(np.isfinite(o.mesh.vertices)) and np.abs(o.mesh.vertices).max() <= 100.0
        assert np.abs(o.pose.translation).max() <= 100.0


@given(st.lists(st.sampled_from(["a", "b", "ghost", ""]), max_size=5), st.lists(poses(), max_size=5),
       st.sampled_from(["", "world", "map"]))
@FUZZ
def test_hostile_object_poses_are_rejected_or_taken(ids, pose_list, frame) -> None:
    model = SceneModel()
    intake = Intake(model, IntakeLimits)
    ok = ObjectMesh(id="a", operation=ObjectMesh.ADD, has_initial_pose=True)
    ok.mesh.vertices = [Point(x=x, y=y, z=z) for x in (0.0, 0.05) for y in (0.0, 0.05) for z in (0.0, 0.05)]
    ok.mesh.triangles = [MeshTriangle(vertex_indices=f) for f in
                         ([0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                          [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5])]
    ok.initial_pose.orientation.w = 1.0
    assert intake.object(ok).changed
    msg = ObjectPoses(ids=ids, poses=pose_list)
    msg.header.frame_id = frame
    out = intake.poses(msg)
    assert isinstance(out, Outcome)
    a = model.snapshot().objects["a"]
    assert np.all(np.isfinite(a.pose.matrix)) and np.abs(a.pose.translation).max() <= 100.0


@st.composite
def grasps(draw) -> Grasp:
    g = Grasp(end_effector=draw(st.sampled_from(["", "parallel_gripper", "reflex_hand", "claw"])),
              grasp_mode=draw(st.sampled_from(["fingertip", "deep", "tripod", "pinch", "nope"])),
              pose=draw(poses()), aperture=draw(COORD), score=draw(COORD))
    g.contacts = [Point(x=draw(COORD), y=draw(COORD), z=draw(COORD)) for _ in range(draw(st.integers(0, 4)))]
    return g


@pytest.fixture(scope="module")
def world(end_effectors):
    snap = scene(box_on_table("a", [0.06, 0.06, 0.1]))
    planner = GraspPlanner()
    settings_ = Settings.create({"n_samples": 20, "max_candidate_grasps": 5})
    planner.analyse(snap, settings_.effectors, settings_.gra)
    return snap, planner, settings_


@given(target=st.sampled_from(["a", "table", "zz", ""]),
       ees=st.lists(st.sampled_from(["parallel_gripper", "reflex_hand", "claw", ""]), max_size=3),
       candidates=st.lists(grasps(), max_size=7))
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                 HealthCheck.function_scoped_fixture])
def test_hostile_requests_get_an_answer_or_a_reason(world, target, ees, candidates) -> None:
    snap, planner, settings_ = world
    request = SelectEndEffector.Request(target_id=target, end_effectors=ees, candidate_grasps=candidates)
    try:
        sel = planner.select(snap, settings_.effectors, settings_.gra, selection_request(request, settings_))
    except RequestError as exc:
        assert str(exc)
        return
    assert sel.target_id == target
    for r in sel.reports:
        assert math.isfinite(r.graspable_area) and r.valid_grasp_count >= 0
        for g in r.grasps:
            assert np.all(np.isfinite(g.pose.matrix)) and np.all(np.isfinite(g.contacts))
