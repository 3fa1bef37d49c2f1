"""Render a live node's graspable-surface MarkerArray (and the scene meshes, grey) to a PNG.

    ros2 run gra_ros render_markers --output surfaces.png [--topic /gra/graspable_surfaces] [--node /gra]
                                   [--timeout 60]

The object meshes come from ``objects`` (latched) and, when the node loaded a ``scene_file`` itself, from that file;
the objects drawn are those of the node's latest analysis (``<node>/surfaces``'s object_ids).
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import time
from pathlib import Path

import numpy as np
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.serialization import deserialize_message
from visualization_msgs.msg import Marker, MarkerArray

from gra_ros_interfaces.msg import GraspableSurfaceArray, ObjectMesh, ObjectPoses

from .. import qos, runtime
from ..conversions import pose_from_msg
from ..core.errors import GraError
from ..core.scene import SceneSnapshot
from ..core.scene_files import load_scene
from ..params import share_dir


def render(markers: MarkerArray, objects: dict[str, tuple[np.ndarray, bool]], output: str,
           title: str = "") -> tuple[int, int]:
    """Draw the objects ((F, 3, 3) scene-frame triangles, obstacles skipped) grey and the markers in colour;
    returns (subsurfaces drawn, objects drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(10, 8), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    everything = []
    drawn = 0
    for tris, is_obstacle in objects.values():
        if is_obstacle or not len(tris):
            continue
        drawn += 1
        ax.add_collection3d(Poly3DCollection(tris, facecolor=(0.75, 0.75, 0.75, 0.25), edgecolor="none"))
        everything.append(tris.reshape(-1, 3))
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
    return count, drawn


class SceneMeshes:
    """The object meshes to draw, in the scene frame: from ``objects`` (ADD with or without an initial pose,
    REMOVE), posed by ``object_poses``, and from the node's ``scene_file`` when it loaded one itself."""

    def __init__(self) -> None:
        self.meshes: dict[str, tuple[np.ndarray, np.ndarray, bool]] = {}  # id -> (vertices, faces, is_obstacle)
        self.poses: dict = {}

    def on_object(self, msg: ObjectMesh) -> None:
        if msg.operation == ObjectMesh.REMOVE:
            self.meshes.pop(msg.id, None)
            self.poses.pop(msg.id, None)
            return
        v = np.array([[p.x, p.y, p.z] for p in msg.mesh.vertices], dtype=float).reshape(-1, 3)
        f = np.array([list(t.vertex_indices) for t in msg.mesh.triangles], dtype=np.int64).reshape(-1, 3)
        if len(f) and (f.min() < 0 or f.max() >= len(v)):
            return  # the node rejects it too
        self.meshes[msg.id] = (v, f, msg.is_obstacle)
        if msg.has_initial_pose:
            with contextlib.suppress(GraError):
                self.poses[msg.id] = pose_from_msg(msg.initial_pose)

    def on_poses(self, msg: ObjectPoses) -> None:
        for oid, p in zip(msg.ids, msg.poses, strict=False):
            with contextlib.suppress(GraError):
                self.poses[oid] = pose_from_msg(p)

    def add_scene(self, scene: SceneSnapshot) -> None:
        for o in scene.objects.values():
            self.meshes.setdefault(o.id, (o.mesh.vertices, o.mesh.faces, o.is_obstacle))
            self.poses.setdefault(o.id, o.pose)

    def posed(self) -> dict[str, tuple[np.ndarray, bool]]:
        """id -> ((F, 3, 3) scene-frame triangles, is_obstacle) of every object that has a pose."""
        return {oid: (self.poses[oid].apply(v)[f], obstacle) for oid, (v, f, obstacle) in self.meshes.items()
                if oid in self.poses}


def marked_objects(markers: MarkerArray) -> set[str]:
    """The object ids the markers are on (each marker's text starts with its object id)."""
    return {m.text.split(" ")[0] for m in markers.markers if m.action == Marker.ADD and m.text}


def node_scene_file(node, executor, gra: str, timeout: float) -> str:
    """The live node's scene_file parameter ('' when it has none or does not answer)."""
    from rcl_interfaces.srv import GetParameters

    client = node.create_client(GetParameters, f"{gra}/get_parameters")
    if not client.wait_for_service(timeout_sec=timeout):
        return ""
    future = client.call_async(GetParameters.Request(names=["scene_file"]))
    executor.spin_until_future_complete(future, timeout_sec=timeout)
    values = future.result().values if future.result() else []
    return values[0].string_value if values else ""


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--output", "-o", default="graspable_surfaces.png")
    parser.add_argument("--topic", default="/gra/graspable_surfaces")
    parser.add_argument("--node", default="/gra", help="the gra_node whose scene_file is drawn too (default /gra)")
    parser.add_argument("--timeout", type=float, default=60.0, help="seconds to wait for a non-empty MarkerArray")
    args, ros_args = parser.parse_known_args(argv if argv is not None else sys.argv[1:])
    stop = runtime.init(ros_args)
    node = rclpy.create_node("render_markers")
    got: list[MarkerArray] = []
    surfaces: list[bytes] = []  # the node's latest GraspableSurfaceArray, serialized (only object_ids is read)
    parsed: dict[int, set[str]] = {}  # object_ids of the latest of them, deserialised once, not every spin step
    scene = SceneMeshes()
    node.create_subscription(MarkerArray, args.topic, got.append, qos.OUTPUT_LATCHED)
    node.create_subscription(GraspableSurfaceArray, f"{args.node}/surfaces", surfaces.append, qos.OUTPUT_LATCHED,
                             raw=True)

    def analysed() -> set[str]:
        """The objects of the node's latest analysis: what is drawn (a latched ADD that a REMOVE followed, or a
        REMOVE still in flight, is not)."""
        if not surfaces:
            return set()
        raw = surfaces[-1]
        if id(raw) not in parsed:
            parsed.clear()
            parsed[id(raw)] = set(deserialize_message(raw, GraspableSurfaceArray).object_ids)
        return parsed[id(raw)]

    node.create_subscription(ObjectMesh, "objects", scene.on_object, qos.OBJECTS_LATCHED)
    node.create_subscription(ObjectPoses, "object_poses", scene.on_poses, qos.POSES)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    end = time.monotonic() + args.timeout
    try:
        runtime.spin(executor, stop, until=lambda: time.monotonic() > end or bool(got and len(got[-1].markers) > 1))
        if got:
            scene_file = node_scene_file(node, executor, args.node, 5.0)
            if scene_file:
                path = Path(scene_file)
                scene.add_scene(load_scene(path if path.is_file() else share_dir() / scene_file))
            # the latched objects may still be arriving (large messages): wait until every object of the node's
            # analysis has a mesh and a pose
            runtime.spin(executor, stop, until=lambda: time.monotonic() > end or (
                bool(surfaces) and analysed() | marked_objects(got[-1]) <= set(scene.posed())))
    except GraError as exc:
        return runtime.fail("render_markers", f"scene_file: {exc}", 1)
    finally:
        executor.shutdown(timeout_sec=1.0)
        runtime.shutdown(node)
    if stop.is_set():
        return 0
    if not got:
        return runtime.fail("render_markers", f"no MarkerArray on {args.topic} within {args.timeout:.0f} s", 1)
    wanted = analysed() | marked_objects(got[-1])
    missing = sorted(wanted - set(scene.posed()))
    if missing:
        sys.stderr.write(f"render_markers: no mesh or pose for {missing}: drawn without them\n")
    posed = scene.posed()
    n, drawn = render(got[-1], {k: v for k, v in posed.items() if k in wanted or not surfaces}, args.output)
    print(f"wrote {args.output} ({n} subsurfaces on {drawn} objects)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
