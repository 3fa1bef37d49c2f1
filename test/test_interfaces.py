"""Every gra_ros_interfaces type imports, round-trips through rclpy serialization, and crosses DDS between processes."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest


def _mesh_msg():
    from geometry_msgs.msg import Point
    from shape_msgs.msg import Mesh, MeshTriangle

    m = Mesh()
    m.vertices = [Point(x=0.0, y=0.0, z=0.0), Point(x=1.0, y=0.0, z=0.0), Point(x=0.0, y=1.0, z=0.5)]
    m.triangles = [MeshTriangle(vertex_indices=[0, 1, 2])]
    return m


def _samples():
    from geometry_msgs.msg import Point, Pose, Vector3

    from gra_ros_interfaces.msg import (
        EndEffectorReport,
        Grasp,
        GraspableSurface,
        GraspableSurfaceArray,
        ObjectMesh,
        ObjectPoses,
    )
    from gra_ros_interfaces.srv import SelectEndEffector

    pose = Pose()
    pose.position.x, pose.orientation.z, pose.orientation.w = 0.25, 0.6, 0.8
    surf = GraspableSurface(object_id="box", end_effector="parallel_gripper", grasp_mode="fingertip",
                            contact_index=1, assignment_id=3, normal=Vector3(x=1.0), area=0.0036, region=_mesh_msg())
    grasp = Grasp(end_effector="reflex_hand", grasp_mode="tripod", pose=pose, aperture=0.07,
                  contacts=[Point(x=0.1), Point(y=0.2)], score=0.9)
    return [
        ObjectMesh(id="box", operation=ObjectMesh.REMOVE, is_obstacle=True, mesh=_mesh_msg(), has_initial_pose=True,
                   initial_pose=pose),
        ObjectPoses(ids=["a", "b"], poses=[pose, Pose()]),
        surf,
        GraspableSurfaceArray(scene_version=7, computation_time=0.01, surfaces=[surf]),
        grasp,
        EndEffectorReport(name="reflex_hand", feasible=False, reason="boxed in", graspable_area=0.0,
                          surface_count=0, valid_grasp_count=0, computation_time=0.2),
        SelectEndEffector.Request(target_id="box", end_effectors=["a"], candidate_grasps=[grasp], max_grasps=5),
        SelectEndEffector.Response(success=True, message="ok", selected_end_effector="a",
                                   reports=[EndEffectorReport(name="a")], grasps=[grasp], scene_version=9),
    ]


@pytest.mark.parametrize("index", range(8))
def test_roundtrip_serialization(index: int) -> None:
    from rclpy.serialization import deserialize_message, serialize_message

    msg = _samples()[index]
    data = serialize_message(msg)
    back = deserialize_message(data, type(msg))
    assert back == msg
    assert len(data) > 4


def test_constants() -> None:
    from gra_ros_interfaces.msg import ObjectMesh

    assert (ObjectMesh.ADD, ObjectMesh.REMOVE) == (0, 1)


LISTENER = textwrap.dedent(
    """
    import sys, rclpy
    from rclpy.qos import QoSProfile, DurabilityPolicy, ReliabilityPolicy
    from gra_ros_interfaces.msg import ObjectMesh
    rclpy.init()
    node = rclpy.create_node("listener")
    got = []
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    node.create_subscription(ObjectMesh, "objects", got.append, qos)
    print("ready", flush=True)
    end = node.get_clock().now().nanoseconds + 20e9
    while not got and node.get_clock().now().nanoseconds < end:
        rclpy.spin_once(node, timeout_sec=0.1)
    if got:
        m = got[0]
        print(f"got {m.id} {len(m.mesh.vertices)} {len(m.mesh.triangles)} {m.mesh.vertices[2].z}", flush=True)
    node.destroy_node(); rclpy.shutdown()
    sys.exit(0 if got else 3)
    """
)


@pytest.mark.ros
def test_two_processes_exchange_an_object_mesh(ros_domain: int) -> None:
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy

    from gra_ros_interfaces.msg import ObjectMesh

    listener = subprocess.Popen([sys.executable, "-c", LISTENER], stdout=subprocess.PIPE, text=True)
    try:
        assert listener.stdout is not None
        assert listener.stdout.readline().strip() == "ready"
        rclpy.init()
        try:
            node = rclpy.create_node("talker")
            qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
            pub = node.create_publisher(ObjectMesh, "objects", qos)
            pub.publish(ObjectMesh(id="cracker_box", mesh=_mesh_msg()))
            out, _ = listener.communicate(timeout=30)
            node.destroy_node()
        finally:
            rclpy.shutdown()
        assert listener.returncode == 0, out
        assert "got cracker_box 3 1 0.5" in out
    finally:
        if listener.poll() is None:
            listener.kill()
