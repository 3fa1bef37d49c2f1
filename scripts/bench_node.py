#!/usr/bin/env python3
"""gra_node benchmark on the default scene (a benchmark, not a test): a real node process, real DDS on loopback.

    scripts/bench_node [--json PATH] [--moves 20] [--calls 20] [--flood-s 60] [--flood-hz 100]

- pose -> markers: publish a 2 cm move of one object, time until the next MarkerArray arrives (p50, p95); a second
  series moves an object whose move changes a neighbour's cut (--cut-object), so that neighbour is solved again;
  the outputs are subscribed raw (serialized), so the times are arrival times, not this Python client's
  deserialisation (RViz deserialises in C++); the Python deserialisation time of one MarkerArray is reported
  beside;
- service: select_end_effector on a target with N = 500 (p50, p95), once the node is idle (every call is in
  ``service_s``);
- stall: while a --stall-candidates request is answered, get_parameters latency (p50, max) and one
  pose -> markers latency (the node must stay responsive during any call);
- flood: poses at 100 Hz for 60 s (the object walks half a circle, ending 6 cm from its start); afterwards: is the
  final pose in the outputs, did a backlog build up (settling after the flood slower than two output cycles),
  node RSS at start and end.
The in-run baseline is the same node's cold analysis of the whole scene (ratios printed beside).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


class LazySurfaces:
    """A GraspableSurfaceArray received serialized, deserialised on first use (it is large)."""

    def __init__(self, raw: bytes) -> None:
        self.raw = raw
        self._msg = None

    def __getattr__(self, name: str):
        if self._msg is None:
            self._msg = self.peek()
        return getattr(self._msg, name)

    def peek(self):
        """The message, deserialised without keeping it: as Python objects one takes ~150 MB (the 94 of a flood
        held 15.7 GB)."""
        if self._msg is not None:
            return self._msg
        from rclpy.serialization import deserialize_message

        from gra_ros_interfaces.msg import GraspableSurfaceArray

        return deserialize_message(self.raw, GraspableSurfaceArray)


# a second subscriber of ~/surfaces in a process of its own, with the consumer-side Fast DDS profile the package
# ships (config/dds/prompt_rediscovery.xml): it prints each arrival's wall time
WATCHER = """
import sys, time
import rclpy
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
from gra_ros_interfaces.msg import GraspableSurfaceArray
rclpy.init()
node = rclpy.create_node("bench_node_watcher")
latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
node.create_subscription(GraspableSurfaceArray, "/gra/surfaces", lambda raw: print("arrived", time.time(), flush=True),
                         latched, raw=True)
print("ready", flush=True)
try:
    rclpy.spin(node)
except KeyboardInterrupt:
    pass
"""


class Watcher:
    """``WATCHER`` started with FASTRTPS_DEFAULT_PROFILES_FILE set to ``profile``; ``arrivals`` its wall times."""

    def __init__(self, profile: Path) -> None:
        env = dict(os.environ, FASTRTPS_DEFAULT_PROFILES_FILE=str(profile))
        self.proc = subprocess.Popen([sys.executable, "-c", WATCHER], stdout=subprocess.PIPE, text=True, env=env)
        self.arrivals: list[float] = []
        self.ready = threading.Event()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            if line.startswith("ready"):
                self.ready.set()
            elif line.startswith("arrived"):
                self.arrivals.append(float(line.split()[1]))

    def stop(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def call_blocking(client, request, timeout: float = 120.0):
    fut = client.call_async(request)
    end = time.monotonic() + timeout
    while not fut.done() and time.monotonic() < end:
        time.sleep(0.001)
    return fut.result()


def stall_series(node, client, scene, args, publish, n_markers, lock, wait) -> dict:
    """While a select_end_effector with --stall-candidates candidates is answered: get_parameters latencies
    (every 50 ms) and one pose -> markers latency of another object (issue 11's <= 0.1 s)."""
    from rcl_interfaces.srv import GetParameters

    from gra_ros.core.transforms import RigidTransform
    from gra_ros_interfaces.srv import SelectEndEffector

    # the target's own grasps in its object frame, repeated up to the size of the database
    world_from_obj = scene.objects[args.target].pose
    obj_from_world = world_from_obj.inverse()
    seed = call_blocking(client, SelectEndEffector.Request(target_id=args.target, max_grasps=50)).grasps
    for g in seed:
        p, o = g.pose.position, g.pose.orientation
        hand = obj_from_world.compose(RigidTransform.from_pose((p.x, p.y, p.z), (o.x, o.y, o.z, o.w)))
        (p.x, p.y, p.z), q = hand.translation, hand.quaternion
        o.x, o.y, o.z, o.w = (float(v) for v in q)
        for c in g.contacts:
            c.x, c.y, c.z = (float(v) for v in obj_from_world.apply(np.array([c.x, c.y, c.z])))
    big = (seed * (args.stall_candidates // max(len(seed), 1) + 1))[: args.stall_candidates]
    params = node.create_client(GetParameters, "/gra/get_parameters")
    assert params.wait_for_service(timeout_sec=30)
    t_req = time.monotonic()
    fut = client.call_async(SelectEndEffector.Request(target_id=args.target, candidate_grasps=big))
    time.sleep(0.5)  # the node is answering now
    latencies = []
    while not fut.done() and len(latencies) < 40:
        t0 = time.monotonic()
        call_blocking(params, GetParameters.Request(names=["theta_deg"]), 30)
        latencies.append(time.monotonic() - t0)
        time.sleep(0.05)
    during = not fut.done()
    o = scene.objects[args.object]
    with lock:
        n_before = n_markers()
    t_pub = time.monotonic()
    publish(args.object, o.pose.translation + np.array([0.01, 0.0, 0.0]), o.pose.quaternion)
    moved = wait(lambda: n_markers() > n_before, 60)
    pose_latency = time.monotonic() - t_pub
    end = time.monotonic() + 300
    while not fut.done() and time.monotonic() < end:
        time.sleep(0.01)
    res = fut.result()
    publish(args.object, o.pose.translation, o.pose.quaternion)
    return {
        "candidates": len(big), "request_s": time.monotonic() - t_req, "request_success": bool(res and res.success),
        "get_parameters_p50_s": float(np.percentile(latencies, 50)) if latencies else float("nan"),
        "get_parameters_max_s": float(max(latencies)) if latencies else float("nan"),
        "get_parameters_calls": len(latencies), "pose_to_markers_s": pose_latency if moved else float("nan"),
        "pose_sent_during_request": during,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json")
    parser.add_argument("--moves", type=int, default=20)
    parser.add_argument("--calls", type=int, default=20)
    parser.add_argument("--flood-s", type=float, default=60.0)
    parser.add_argument("--flood-hz", type=float, default=100.0)
    parser.add_argument("--stall-candidates", type=int, default=15000,
                        help="size of the grasp database of the stall series")
    parser.add_argument("--object", default="gelatin_box")
    parser.add_argument("--target", default="cracker_box")
    parser.add_argument("--param", action="append", default=[], metavar="NAME:=VALUE",
                        help="a node parameter for this run (repeatable), e.g. answer_processes:=0")
    parser.add_argument("--cut-object", default="spacer_block",
                        help="moved 1 cm along x in the second series (3 mm from the cracker box in the default scene)")
    args = parser.parse_args()

    import rclpy
    from ament_index_python.packages import get_package_prefix, get_package_share_directory
    from geometry_msgs.msg import Point, Pose
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from shape_msgs.msg import Mesh, MeshTriangle
    from visualization_msgs.msg import MarkerArray

    from gra_ros.cdr import surface_array_complete
    from gra_ros.core.scene_files import load_scene
    from gra_ros_interfaces.msg import GraspableSurfaceArray, ObjectMesh, ObjectPoses
    from gra_ros_interfaces.srv import SelectEndEffector

    share = Path(get_package_share_directory("gra_ros"))
    scene_file = share / "config" / "scenes" / "default_tabletop.yaml"
    scene = load_scene(scene_file)
    node_exe = Path(get_package_prefix("gra_ros")) / "lib" / "gra_ros" / "gra_node"
    log = open(ROOT / "out" / "bench_node_gra.log", "w")  # noqa: SIM115
    disk_dir = tempfile.mkdtemp(prefix="gra_bench_node_cache_")  # an empty persistent cache: a cold start
    node_args = [str(node_exe), "--ros-args", "-p", f"scene_file:={scene_file}", "-p", f"disk_cache_dir:={disk_dir}"]
    for assignment in args.param:
        node_args += ["-p", assignment]
    t_launch = time.monotonic()
    proc = subprocess.Popen(node_args, stdout=log, stderr=subprocess.STDOUT)
    rclpy.init()
    node = rclpy.create_node("bench_node_client")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    lock = threading.Lock()
    marker_times: list[float] = []
    marker_bytes: list[bytes] = []
    surfaces: list[tuple[float, LazySurfaces]] = []

    marker_log: deque[tuple[float, bytes]] = deque(maxlen=64)  # the latest MarkerArrays with their arrival times

    def on_markers(raw: bytes) -> None:
        with lock:
            marker_times.append(time.monotonic())
            marker_bytes[:] = [raw]
            marker_log.append((marker_times[-1], raw))

    def on_surfaces(raw: bytes) -> None:
        with lock:
            surfaces.append((time.monotonic(), LazySurfaces(raw)))

    node.create_subscription(MarkerArray, "/gra/graspable_surfaces", on_markers, latched, raw=True)
    node.create_subscription(GraspableSurfaceArray, "/gra/surfaces", on_surfaces, latched, raw=True)
    poses_pub = node.create_publisher(ObjectPoses, "/object_poses", 10)
    objects_pub = node.create_publisher(ObjectMesh, "/objects", 10)

    def object_mesh(oid: str, vertices, faces, xyz) -> ObjectMesh:
        """An ADD of ``vertices``/``faces`` as object ``oid`` at ``xyz`` (upright)."""
        mesh = Mesh(vertices=[Point(x=float(x), y=float(y), z=float(z)) for x, y, z in vertices],
                    triangles=[MeshTriangle(vertex_indices=[int(a), int(b), int(c)]) for a, b, c in faces])
        msg = ObjectMesh(id=oid, operation=ObjectMesh.ADD, mesh=mesh, has_initial_pose=True)
        msg.header.frame_id = "world"
        msg.initial_pose.position.x, msg.initial_pose.position.y, msg.initial_pose.position.z = xyz
        msg.initial_pose.orientation.w = 1.0
        return msg
    client = node.create_client(SelectEndEffector, "/gra/select_end_effector")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    threading.Thread(target=executor.spin, daemon=True).start()

    def wait(pred, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            with lock:
                if pred():
                    return True
            time.sleep(0.002)
        return False

    def publish(oid: str, xyz, q) -> None:
        p = Pose()
        p.position.x, p.position.y, p.position.z = (float(v) for v in xyz)
        p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in q)
        msg = ObjectPoses(ids=[oid], poses=[p])
        msg.header.frame_id = "world"
        poses_pub.publish(msg)

    def centroid(msg: GraspableSurfaceArray, oid: str) -> np.ndarray:
        pts = [[v.x, v.y, v.z] for s in msg.surfaces if s.object_id == oid for v in s.region.vertices]
        return np.mean(pts, axis=0) if pts else np.full(3, np.nan)

    out: dict = {}
    watcher: Watcher | None = None
    try:
        if not wait(lambda: bool(surfaces), 600):
            raise SystemExit("the node did not analyse the default scene")
        # the first output may be partial (its objects come out one after the other: pending_ids); then the whole
        out["start_to_first_output_cold_s"] = surfaces[0][0] - t_launch
        first_output = surfaces[0][1]
        if not set(scene.objects) <= set(first_output.object_ids):
            raise SystemExit(f"the first output lists {sorted(first_output.object_ids)}, not the default scene")
        out["first_output_pending_objects"] = len(first_output.pending_ids)
        out["first_output_objects_with_surfaces"] = len({s.object_id for s in first_output.surfaces})
        node_log = ROOT / "out" / "bench_node_gra.log"
        whole_line = r"every object analysed and published, ([0-9.]+) s"
        # the whole scene: the first output with nothing pending (read from its last bytes: deserialising each
        # output would cost this client ~0.3 CPU-s, taken from the node's workers meanwhile)
        if not wait(lambda: surface_array_complete(surfaces[-1][1].raw), 600):
            raise SystemExit("the node did not finish the default scene")
        with lock:
            complete = next((t, m) for t, m in reversed(surfaces) if surface_array_complete(m.raw))
        out["start_to_complete_output_cold_s"] = complete[0] - t_launch
        reference = complete[1]
        cold = reference.computation_time
        end = time.monotonic() + (5.0 if first_output.pending_ids else 0.0)  # the node logs it just after
        while not (whole := re.search(whole_line, node_log.read_text())) and time.monotonic() < end:
            time.sleep(0.05)
        if whole:  # the runs from the first one that left objects to the background to the last of them
            cold = float(whole.group(1))
        first_s, complete_s = out["start_to_first_output_cold_s"], out["start_to_complete_output_cold_s"]
        print(f"cold analysis of the default scene: {cold:.2f} s (first output {first_s:.1f} s after the node's "
              f"launch, {out['first_output_pending_objects']} objects pending; all {complete_s:.1f} s)")
        rss_start = rss_mib(proc.pid)
        obj = scene.objects[args.object]
        base, q = obj.pose.translation.copy(), obj.pose.quaternion

        def move_series(oid: str, step: float) -> list[float]:
            o = scene.objects[oid]
            start, rot = o.pose.translation.copy(), o.pose.quaternion
            times = []
            for i in range(args.moves):
                with lock:
                    n_before = len(marker_times)
                offset = np.array([step if i % 2 == 0 else 0.0, 0.0, 0.0])
                t_pub = time.monotonic()
                publish(oid, start + offset, rot)
                if not wait(lambda n=n_before: len(marker_times) > n, 60):
                    raise SystemExit("no MarkerArray after a pose update")
                times.append(marker_times[-1] - t_pub)
                time.sleep(0.1)
            return times

        latencies = move_series(args.object, 0.02)
        out["pose_to_markers_p50_s"] = float(np.percentile(latencies, 50))
        out["pose_to_markers_p95_s"] = float(np.percentile(latencies, 95))
        cut = move_series(args.cut_object, 0.01)
        out["pose_to_markers_cut_p50_s"] = float(np.percentile(cut, 50))
        out["pose_to_markers_cut_p95_s"] = float(np.percentile(cut, 95))
        out["recut_p50_s"], out["recut_p95_s"] = out["pose_to_markers_cut_p50_s"], out["pose_to_markers_cut_p95_s"]
        from rclpy.serialization import deserialize_message

        with lock:
            raw = marker_bytes[0]
        t_de = time.perf_counter()
        n_markers = len(deserialize_message(raw, MarkerArray).markers)
        out["markers_python_deserialize_s"] = time.perf_counter() - t_de
        out["markers_bytes"] = len(raw)
        out["markers_count"] = n_markers

        assert client.wait_for_service(timeout_sec=30)
        # the service series starts once the node is idle: the last move's ~/surfaces has arrived and nothing
        # newer is pending (a call racing the publication of a re-solved object measures that contention)
        with lock:
            n_markers = len(marker_times)
        wait(lambda: len(surfaces) >= 1 and surfaces[-1][0] >= marker_times[-1], 30)
        time.sleep(0.5)
        with lock:
            assert len(marker_times) == n_markers, "the node was still publishing when the service series began"
        service = []
        for _ in range(args.calls):
            t_call = time.monotonic()
            fut = client.call_async(SelectEndEffector.Request(target_id=args.target))
            end = time.monotonic() + 120
            while not fut.done() and time.monotonic() < end:
                time.sleep(0.001)
            res = fut.result()
            if res is None or not res.success:
                raise SystemExit(f"service failed: {res}")
            service.append(time.monotonic() - t_call)
        out["service_p50_s"] = float(np.percentile(service, 50))
        out["service_p95_s"] = float(np.percentile(service, 95))
        out["service_s"] = service
        out["stall"] = stall_series(node, client, scene, args, publish, lambda: len(marker_times), lock, wait)

        with lock:
            n_flood_start = len(surfaces)
        period = 1.0 / args.flood_hz
        t_start = time.monotonic()
        k = 0
        final = base
        while time.monotonic() - t_start < args.flood_s:
            angle = math.pi * k / (args.flood_hz * args.flood_s)  # half a circle: it ends 6 cm from its start
            final = base + np.array([0.03 * math.cos(angle) - 0.03, 0.03 * math.sin(angle), 0.0])
            publish(args.object, final, q)
            k += 1
            time.sleep(max(0.0, t_start + k * period - time.monotonic()))
        flood_end = time.monotonic()
        sent_rate = k / (flood_end - t_start)
        with lock:
            flood_outputs = [m for _, m in surfaces[n_flood_start:]]
            arrivals = [t for t, _ in surfaces[n_flood_start:]]
        cycles = np.diff(arrivals) if len(arrivals) > 1 else np.array([latencies[-1]])
        expected_shift = final - base
        ref_centroid = centroid(reference, args.object)  # the object at its base pose

        def reflected() -> bool:
            c = centroid(surfaces[-1][1], args.object)
            return bool(np.all(np.abs((c - ref_centroid) - expected_shift) < 0.003))

        settled = wait(reflected, 60)
        settle = time.monotonic() - flood_end
        # deserialises them all, one at a time and after the timing
        durations = [m.peek().computation_time for m in flood_outputs]
        longest = max(durations) if durations else cold
        # no backlog: after the flood the node needs at most the cycle in progress plus one more
        longest_cycle = float(max(cycles.max(), max(latencies)))
        out["flood"] = {
            "rate_hz": sent_rate, "duration_s": flood_end - t_start, "final_pose_reflected": settled,
            "backlog_grew": (not settled) or settle > 2 * longest_cycle + 0.5, "rss_start_mib": rss_start,
            "longest_cycle_s": longest_cycle,
            "rss_end_mib": rss_mib(proc.pid), "analyses_during_flood": len(durations),
            "settle_after_flood_s": settle, "longest_analysis_s": longest,
        }
        out["baseline_cold_analysis_s"] = cold
        out["pose_to_markers_p50_vs_cold"] = out["pose_to_markers_p50_s"] / cold

        # new objects: a second mug (a known mesh), then a mug 0.1 % larger (a mesh the node has not seen)
        mug = scene.objects["mug"].mesh
        for key, oid, vertices in (("new_object_known_s", "mug_2", mug.vertices),
                                   ("new_object_unseen_s", "mug_3", mug.vertices * 1.001)):
            msg = object_mesh(oid, vertices, mug.faces, (0.5, 0.3, 0.625 - float(vertices[:, 2].min())))
            with lock:
                n_before, s_before = len(marker_times), len(surfaces)
            t_pub = time.monotonic()
            objects_pub.publish(msg)
            # the scene's first output after the ADD (oid may be pending): a MarkerArray, or where the markers did
            # not change (oid pending has none yet) only ~/surfaces, which lists it in pending_ids
            if not wait(lambda n=n_before, m=s_before: len(marker_times) > n or len(surfaces) > m, 120):
                raise SystemExit(f"no output after {oid} was added")
            with lock:
                firsts = marker_times[n_before:n_before + 1] + [t for t, _ in surfaces[s_before:s_before + 1]]
            out[key[:-2] + "_first_output_s"] = min(firsts) - t_pub
            text = f"{oid} ".encode()  # its markers' text starts with its id

            def shown(t0=t_pub, text=text) -> bool:
                return any(t >= t0 and text in raw for t, raw in marker_log)

            if not wait(shown, 120):
                raise SystemExit(f"no MarkerArray showed {oid}")
            with lock:
                out[key] = next(t for t, raw in marker_log if t >= t_pub and text in raw) - t_pub
            objects_pub.publish(ObjectMesh(id=oid, operation=ObjectMesh.REMOVE))
            with lock:
                n_before = len(marker_times)
            wait(lambda n=n_before: len(marker_times) > n, 60)
            time.sleep(0.5)

        # a restart on the same scene with the persistent cache the first run filled; a watcher with the shipped
        # consumer-side Fast DDS profile sees it too (it has the running node's latched output before the restart)
        watcher = Watcher(share / "config" / "dds" / "prompt_rediscovery.xml")
        if not (watcher.ready.wait(30) and wait(lambda: bool(watcher.arrivals), 30)):
            raise SystemExit("the watcher got no ~/surfaces from the running node")
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=20)
        with lock:
            n_before = len(surfaces)
        t_launch, wall_launch = time.monotonic(), time.time()
        proc = subprocess.Popen(node_args, stdout=log, stderr=subprocess.STDOUT)
        if not wait(lambda: len(surfaces) > n_before and set(scene.objects) <= set(surfaces[-1][1].object_ids), 300):
            raise SystemExit("the restarted node did not publish the default scene")
        out["start_to_first_output_warm_s"] = surfaces[-1][0] - t_launch
        # the first output may be the stored one (published at once); its analysis then runs for the service
        out["warm_first_output_computation_s"] = surfaces[-1][1].computation_time
        analysed = r"scene_version \d+: \d+ objects, .* (\d+) ms"
        restart_log, found = "", None
        wait_until = time.monotonic() + 60
        while found is None and time.monotonic() < wait_until:
            restart_log = (ROOT / "out" / "bench_node_gra.log").read_text()
            restart_log = restart_log[restart_log.rindex("loaded scene file"):]  # the restarted node's lines
            found = re.search(analysed, restart_log)
            if found is None:
                time.sleep(0.1)
        out["warm_first_output_replayed"] = "published the outputs stored" in restart_log
        # when the node itself had published them (its log line's stamp): the rest is the middleware's discovery
        # of the new node (the latched outputs reach a subscriber once it has matched)
        stamp = re.search(r"\[(\d+\.\d+)\] \[gra\]: scene_version \d+: published the outputs stored", restart_log)
        out["warm_published_s"] = float(stamp.group(1)) - wall_launch if stamp else float("nan")
        out["warm_analysis_s"] = int(found.group(1)) / 1000 if found else float("nan")
        wait(lambda: any(t > wall_launch for t in watcher.arrivals), 30)
        out["start_to_first_output_warm_prompt_discovery_s"] = next(
            (t - wall_launch for t in watcher.arrivals if t > wall_launch), float("nan"))
    finally:
        if watcher is not None:
            watcher.stop()
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()
        proc.send_signal(signal.SIGINT)
        try:
            out["node_exit_code"] = proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
        log.close()
        shutil.rmtree(disk_dir, ignore_errors=True)

    print(f"{'metric':28} {'value':>10}  target")
    print(f"{'pose -> markers p50 s':28} {out['pose_to_markers_p50_s']:>10.3f}")
    print(f"{'pose -> markers p95 s':28} {out['pose_to_markers_p95_s']:>10.3f}  <= 0.100")
    print(f"{'  neighbour re-cut p50 / p95':28} {out['pose_to_markers_cut_p50_s']:>10.3f}  "
          f"{out['pose_to_markers_cut_p95_s']:.3f} ({args.cut_object} moved 1 cm: its neighbour is solved again)")
    print(f"{'  MarkerArray size':28} {out['markers_bytes'] / 1e6:>10.2f}  MB, {out['markers_count']} markers, "
          f"Python deserialisation {out['markers_python_deserialize_s']:.3f} s (not in the latencies)")
    print(f"{'service p50 s (N=500)':28} {out['service_p50_s']:>10.3f}")
    print(f"{'service p95 s (N=500)':28} {out['service_p95_s']:>10.3f}  <= 0.200")
    st = out["stall"]
    print(f"{'during a long request':28} {st['candidates']:>10}  candidates, answered in {st['request_s']:.1f} s")
    print(f"{'  get_parameters p50 / max':28} {st['get_parameters_p50_s']:>10.3f}  {st['get_parameters_max_s']:.3f}"
          f" ({st['get_parameters_calls']} calls; <= 0.100)")
    print(f"{'  pose -> markers s':28} {st['pose_to_markers_s']:>10.3f}  (sent while answering: "
          f"{st['pose_sent_during_request']})")
    f = out["flood"]
    print(f"{'flood rate Hz / s':28} {f['rate_hz']:>10.1f}  {f['duration_s']:.0f} s, {f['analyses_during_flood']} "
          "analyses")
    print(f"{'final pose reflected':28} {f['final_pose_reflected']!s:>10}  settle {f['settle_after_flood_s']:.2f} s")
    print(f"{'backlog grew':28} {f['backlog_grew']!s:>10}")
    print(f"{'node RSS MiB start / end':28} {f['rss_start_mib']:>5.0f} / {f['rss_end_mib']:.0f}")
    print(f"{'baseline: cold analysis s':28} {out['baseline_cold_analysis_s']:>10.2f}  "
          f"(pose->markers p50 = {out['pose_to_markers_p50_vs_cold']:.3f} of it)")
    print(f"{'start -> first output cold s':28} {out['start_to_first_output_cold_s']:>10.2f}  <= 3 "
          f"(launch to the first ~/surfaces, empty persistent cache: surfaces of "
          f"{out['first_output_objects_with_surfaces']} objects, {out['first_output_pending_objects']} pending)")
    print(f"{'start -> complete output s':28} {out['start_to_complete_output_cold_s']:>10.2f}  "
          "(launch to the first ~/surfaces with nothing pending)")
    first = (f"the stored outputs, published by the node at {out['warm_published_s']:.2f} s"
             if out["warm_first_output_replayed"] else "its analysis' outputs")
    print(f"{'start -> first output warm s':28} {out['start_to_first_output_warm_s']:>10.2f}  <= 1 "
          f"(a restart on the same scene: {first}; its analysis {out['warm_analysis_s']:.2f} s)")
    print(f"{'  with prompt rediscovery s':28} {out['start_to_first_output_warm_prompt_discovery_s']:>10.2f}  "
          "(a subscriber with config/dds/prompt_rediscovery.xml)")
    print(f"{'new object, known mesh s':28} {out['new_object_known_s']:>10.3f}  <= 0.05 (ADD -> markers)")
    print(f"{'new object, unseen mesh s':28} {out['new_object_unseen_s']:>10.3f}  <= 0.2")
    print(f"{'  the rest of the scene out s':28} {out['new_object_unseen_first_output_s']:>10.3f}  "
          "(the first output after the ADD; the new object still analysed in the background)")
    print(f"{'re-cut p50 / p95 s':28} {out['recut_p50_s']:>10.3f}  {out['recut_p95_s']:.3f} (<= 0.2 p95)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sys.exit(main())
