"""Publish a scene YAML the way a perception system would: ObjectMesh (latched) per object, then ObjectPoses.

    ros2 run gra_ros scene_publisher config/scenes/default_tabletop.yaml [--rate 1.0] [--once]
"""

from __future__ import annotations

import argparse
import sys
import time

import rclpy
from rclpy.executors import SingleThreadedExecutor

from gra_ros_interfaces.msg import ObjectMesh, ObjectPoses

from .. import qos, runtime
from ..conversions import mesh_to_msg, pose_to_msg
from ..core.errors import GraError
from ..core.scene import SceneSnapshot
from ..core.scene_files import load_scene


def publish_scene(node, scene: SceneSnapshot, objects_pub, poses_pub) -> None:
    for o in scene.objects.values():
        msg = ObjectMesh(id=o.id, operation=ObjectMesh.ADD, is_obstacle=o.is_obstacle, mesh=mesh_to_msg(o.mesh),
                         has_initial_pose=True, initial_pose=pose_to_msg(o.pose))
        msg.header.frame_id = scene.frame_id
        msg.header.stamp = node.get_clock().now().to_msg()
        objects_pub.publish(msg)
    poses = ObjectPoses(ids=list(scene.objects), poses=[pose_to_msg(o.pose) for o in scene.objects.values()])
    poses.header.frame_id = scene.frame_id
    poses.header.stamp = node.get_clock().now().to_msg()
    poses_pub.publish(poses)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("scene", help="scene YAML file")
    parser.add_argument("--mesh-dir", action="append", default=[], help="extra folder to look meshes up in")
    parser.add_argument("--rate", type=float, default=1.0, help="ObjectPoses republish rate, Hz (default 1)")
    parser.add_argument("--once", action="store_true", help="publish, wait for the node to take it, exit")
    parser.add_argument("--wait", type=float, default=3.0, help="with --once: seconds to linger (default 3)")
    args, ros_args = parser.parse_known_args(argv if argv is not None else sys.argv[1:])
    try:
        scene = load_scene(args.scene, args.mesh_dir)
    except GraError as exc:
        return runtime.fail("scene_publisher", str(exc))
    stop = runtime.init(ros_args)
    node = rclpy.create_node("scene_publisher")
    objects_pub = node.create_publisher(ObjectMesh, "objects", qos.OBJECTS_LATCHED)
    poses_pub = node.create_publisher(ObjectPoses, "object_poses", qos.POSES)
    node.get_logger().info(f"publishing {len(scene.objects)} objects from {args.scene}")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    try:
        publish_scene(node, scene, objects_pub, poses_pub)
        end = time.monotonic() + args.wait
        period = 1.0 / max(args.rate, 1e-3)
        while not stop.is_set() and rclpy.ok() and not (args.once and time.monotonic() > end):
            next_pose = time.monotonic() + period
            runtime.spin(executor, stop, until=lambda t=next_pose: time.monotonic() >= t)
            poses = ObjectPoses(ids=list(scene.objects), poses=[pose_to_msg(o.pose) for o in scene.objects.values()])
            poses.header.frame_id = scene.frame_id
            poses.header.stamp = node.get_clock().now().to_msg()
            poses_pub.publish(poses)
    finally:
        executor.shutdown(timeout_sec=1.0)
        runtime.shutdown(node)
    return 0


if __name__ == "__main__":
    sys.exit(main())
