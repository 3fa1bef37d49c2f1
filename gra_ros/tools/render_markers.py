"""Render a live node's graspable-surface MarkerArray (and the scene meshes, grey) to a PNG.

    ros2 run gra_ros render_markers --output surfaces.png [--topic /gra/graspable_surfaces] [--timeout 60]
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from gra_ros_interfaces.msg import ObjectMesh, ObjectPoses

from ..conversions import pose_from_msg


def render(markers: MarkerArray, objects: dict, poses: dict, output: str, title: str = "") -> int:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(10, 8), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    everything = []
    for oid, msg in objects.items():
        if msg.is_obstacle:
            continue
        v = np.array([[p.x, p.y, p.z] for p in msg.mesh.vertices])
        f = np.array([list(t.vertex_indices) for t in msg.mesh.triangles])
        if oid in poses:
            v = poses[oid].apply(v)
        tris = v[f]
        ax.add_collection3d(Poly3DCollection(tris, facecolor=(0.75, 0.75, 0.75, 0.25), edgecolor="none"))
        everything.append(v)
    count = 0
    for m in markers.markers:
        if m.type != Marker.TRIANGLE_LIST or m.action != Marker.ADD or not m.points:
            continue
        pts = pose_from_msg(m.pose).apply(np.array([[p.x, p.y, p.z] for p in m.points])).reshape(-1, 3, 3)
        ax.add_collection3d(Poly3DCollection(pts, facecolor=(m.color.r, m.color.g, m.color.b, 0.9),
                                             edgecolor="none"))
        everything.append(pts.reshape(-1, 3))
        count += 1
    if everything:
        allp = np.concatenate(everything)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        c, r = (lo + hi) / 2, (hi - lo).max() / 2
        ax.set_xlim(c[0] - r, c[0] + r)
        ax.set_ylim(c[1] - r, c[1] + r)
        ax.set_zlim(c[2] - r, c[2] + r)
    ax.view_init(elev=35, azim=-60)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title or f"{count} graspable subsurfaces")
    fig.tight_layout()
    fig.savefig(output)
    plt.close(fig)
    return count


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", "-o", default="graspable_surfaces.png")
    parser.add_argument("--topic", default="/gra/graspable_surfaces")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for a non-empty MarkerArray")
    args, ros_args = parser.parse_known_args(argv if argv is not None else sys.argv[1:])
    rclpy.init(args=ros_args)
    node = rclpy.create_node("render_markers")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    got: list[MarkerArray] = []
    objects: dict = {}
    poses: dict = {}
    node.create_subscription(MarkerArray, args.topic, got.append, latched)
    node.create_subscription(ObjectMesh, "objects", lambda m: objects.__setitem__(m.id, m),
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))

    def on_poses(msg: ObjectPoses) -> None:
        for oid, p in zip(msg.ids, msg.poses, strict=False):
            poses[oid] = pose_from_msg(p)

    node.create_subscription(ObjectPoses, "object_poses", on_poses, 10)
    end = time.monotonic() + args.timeout
    try:
        while time.monotonic() < end and not (got and len(got[-1].markers) > 1):
            rclpy.spin_once(node, timeout_sec=0.2)
        for _ in range(10):
            rclpy.spin_once(node, timeout_sec=0.1)
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    if not got:
        sys.stderr.write(f"render_markers: no MarkerArray on {args.topic} within {args.timeout:.0f} s\n")
        return 1
    n = render(got[-1], objects, poses, args.output)
    print(f"wrote {args.output} ({n} subsurfaces)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
