"""The main job on the embedded default scene, end to end, the way a robot would run it:
start gra_node, publish the scene like a perception system, wait for the surfaces, ask the
select_end_effector service about a target, print the report, render the markers to a PNG.

    python -m gra_ros.tools.demo [--target cracker_box] [--top-down DEG] [--output out/graspable_surfaces.png]
                                 [--keep-running]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.serialization import deserialize_message

from gra_ros_interfaces.msg import GraspableSurfaceArray
from gra_ros_interfaces.srv import SelectEndEffector

from .. import qos
from ..cdr import surface_array_complete
from ..core.scene_files import load_scene


def _exe(name: str) -> str:
    from ament_index_python.packages import get_package_prefix

    return str(Path(get_package_prefix("gra_ros")) / "lib" / "gra_ros" / name)


def main(argv: list[str] | None = None) -> int:
    from ament_index_python.packages import get_package_share_directory

    share = Path(get_package_share_directory("gra_ros"))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scene", default=str(share / "config" / "scenes" / "default_tabletop.yaml"))
    parser.add_argument("--target", default="cracker_box")
    parser.add_argument("--output", default="out/graspable_surfaces.png")
    parser.add_argument("--timeout", type=float, default=300.0)
    parser.add_argument("--top-down", type=float, default=0.0, metavar="DEG",
                        help="only grasps approaching within DEG of straight down (0: any approach)")
    parser.add_argument("--keep-running", action="store_true", help="leave node and publisher up (Ctrl-C stops)")
    args = parser.parse_args(argv)
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    launched = time.monotonic()
    procs = [
        subprocess.Popen([_exe("gra_node"), "--ros-args", "--params-file", str(share / "config" / "gra.yaml")]),
        subprocess.Popen([_exe("scene_publisher"), args.scene]),
    ]
    rclpy.init()
    node = rclpy.create_node("gra_demo")
    # serialized: each array is ~7 MB, ~0.3 s to deserialise in Python, and the first scene comes out object by
    # object; only the whole one (nothing pending: read from its last bytes) is deserialised
    arrived: list[tuple[float, bytes]] = []
    node.create_subscription(GraspableSurfaceArray, "/gra/surfaces",
                             lambda raw: arrived.append((time.monotonic(), raw)), qos.OUTPUT_LATCHED, raw=True)

    client = node.create_client(SelectEndEffector, "/gra/select_end_effector")
    rc = 0
    try:
        t0 = time.monotonic()
        wanted = set(load_scene(args.scene).objects)
        print(f"[demo] waiting for the node's analysis of all {len(wanted)} objects ...", flush=True)
        surf: GraspableSurfaceArray | None = None

        def whole() -> bool:
            nonlocal surf
            if surf is None and arrived and surface_array_complete(arrived[-1][1]):
                candidate = deserialize_message(arrived[-1][1], GraspableSurfaceArray)
                surf = candidate if wanted <= set(candidate.object_ids) else None
            return surf is not None

        while time.monotonic() - t0 < args.timeout and not whole():
            rclpy.spin_once(node, timeout_sec=0.1)
            dead = [p for p in procs if p.poll() is not None]
            if dead:
                print(f"[demo] {dead[0].args[0]} exited with status {dead[0].returncode}", file=sys.stderr)
                return 1
        if not whole():
            print("[demo] the analysis of the whole scene did not arrive in time", file=sys.stderr)
            return 1
        first, last = arrived[0][0] - launched, arrived[-1][0] - launched
        by_ee: dict[str, int] = {}
        for s in surf.surfaces:
            by_ee[s.end_effector] = by_ee.get(s.end_effector, 0) + 1
        when = (f"the first objects here {first:.1f} s after the node's launch, all of them {last:.1f} s"
                if last - first > 0.05 else f"here {last:.1f} s after the node's launch")
        print(f"[demo] scene_version {surf.scene_version}: {len(surf.surfaces)} graspable subsurfaces {by_ee}; "
              f"{when}")
        client.wait_for_service(timeout_sec=30.0)
        request = SelectEndEffector.Request(target_id=args.target, max_grasps=5, approach_cone_deg=args.top_down)
        request.approach_axis.z = -1.0 if args.top_down else 0.0
        # asked again after 30 s without an answer (twice at most): rmw_fastrtps drops a response to a client its
        # response writer has not matched yet, which a call right after a restart's first output can meet
        for _ in range(3):
            future = client.call_async(request)
            rclpy.spin_until_future_complete(node, future, timeout_sec=30.0)
            if future.done():
                break
        resp = future.result() if future.done() else None
        if resp is None:
            print("[demo] service call timed out", file=sys.stderr)
            return 1
        print(f"[demo] select_end_effector('{args.target}'): success={resp.success} "
              f"selected='{resp.selected_end_effector}' — {resp.message}")
        print(f"  {'end-effector':<18}{'feasible':<10}{'area cm2':>9}{'surfaces':>10}{'grasps':>8}{'time s':>8}")
        for r in resp.reports:
            print(f"  {r.name:<18}{r.feasible!s:<10}{r.graspable_area * 1e4:>9.1f}{r.surface_count:>10}"
                  f"{r.valid_grasp_count:>8}{r.computation_time:>8.2f}  {r.reason}")
        for g in resp.grasps[:5]:  # grasps differing only by the Theta rotation share contacts, not orientation
            p, q = g.pose.position, g.pose.orientation
            a, m = g.approach_direction, g.mount_pose.position
            print(f"  grasp {g.grasp_mode:<10} score {g.score:.2f} aperture {g.aperture * 100:.1f} cm "
                  f"at ({p.x:.3f}, {p.y:.3f}, {p.z:.3f}) orientation xyzw ({q.x:.2f}, {q.y:.2f}, {q.z:.2f}, "
                  f"{q.w:.2f})")
            print(f"        approach ({a.x:.2f}, {a.y:.2f}, {a.z:.2f}) over {g.approach_distance * 100:.0f} cm open "
                  f"to {g.pre_grasp_aperture * 100:.1f} cm, retreat {g.retreat_distance * 100:.0f} cm; "
                  f"{g.mount_frame} at ({m.x:.3f}, {m.y:.3f}, {m.z:.3f})")
        Path(args.output).parent.mkdir(parents=True, exist_ok=True)
        rc = subprocess.call([_exe("render_markers"), "--output", args.output, "--timeout", "30"])
        if args.keep_running:
            print("[demo] node and scene publisher keep running; Ctrl-C to stop", flush=True)
            while True:
                time.sleep(1.0)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
        for p in procs:
            p.send_signal(signal.SIGINT)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                p.kill()
    return rc


if __name__ == "__main__":
    sys.exit(main())
