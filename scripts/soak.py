#!/usr/bin/env python3
"""gra_node soak (a benchmark, not a test): a real node process under a perception stack's load, loopback only.

    scripts/soak [--minutes 10] [--json PATH]

Load, for ``--minutes`` (bounded loops): poses at 100 Hz (a tracker: the bottle walks a 1 cm circle, one object per
message), ADD/REMOVE at 20 Hz of objects with distinct meshes (boxes of ever new sizes, at the free end of the
table, x = 0.55 m), ``select_end_effector`` on the cracker box every 0.5 s. The moving objects keep clear
of their neighbours: a move that changes a neighbour's cut is the cold path's business (``bench_node``
measures it). A sentinel object (the soup can) gets one pose
update in a message of its own, each to a new place; the next follows 1 s after it was seen (or given up).

Measured: ``lost_updates`` (sentinel updates no MarkerArray showed within 30 s), ``markers_p50_s`` /
``markers_p95_s`` (sentinel pose -> first MarkerArray showing it), ``service_p95_s``, node RSS (``rss_start_mib``
after the cold analysis, ``rss_after_1min_mib``, ``rss_end_mib``, ``rss_max_mib``), ``pose_intake_delay_max_s``
(the node's own /diagnostics: header.stamp of a pose to its callback; the largest of its 1 s windows, with
``pose_intake_delay_p99_s`` over the windows and ``pose_intake_windows_over_target``), ``versions_monotonic`` (the
scene_version the node reports never goes back), ``children_rss_end_mib`` (the node's helper processes
together: the worker and answer processes, their fork server, the request process; each one's RSS, pages they
share counted in each), ``node_and_children_pss_end_mib`` (the node and those, each shared page counted once in
all), ``pose_wait_max_s`` / ``pose_wait_p99_s`` (the node's own share of the intake delay: a pose's
arrival at the node's middleware to its callback), ``gc_pause_max_s`` (the node's longest garbage collection, with
``slow_intake_windows``: each window over the intake target as (pose_wait_max_s, gc_pause_max_s)) and
``client_publish_delay_max_s`` (the tracker's share: a pose's stamp to its publish returning; the tracker runs in a
process of its own, as a perception stack does).
The in-run baseline is the node's cold analysis time.
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import contextlib
import itertools
import json
import math
import multiprocessing
import os
import queue
import subprocess
import sys
import threading
import time
from collections import deque
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {"markers_p95_s": 0.5, "pose_intake_delay_max_s": 0.1}
SEEN_WITHIN_S = 30.0  # a sentinel pose not in any MarkerArray by then is lost


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    return float("nan")


def pss_mib(pid: int) -> float:
    """Proportional set size: each page shared with other processes counted by its share (forked helpers share
    their fork server's pages, which their RSS each counts whole)."""
    with contextlib.suppress(OSError):
        for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines():
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024.0
    return float("nan")


def children_of(pid: int) -> list[int]:
    """The node's helper processes, its children and theirs (the worker and answer processes are forked by the
    helpers' fork server, a child of the node; the request process)."""
    kids, todo = [], [pid]
    while todo:
        parent = todo.pop()
        with contextlib.suppress(OSError):
            for task in Path(f"/proc/{parent}/task").iterdir():
                with contextlib.suppress(OSError):
                    found = [int(c) for c in (task / "children").read_text().split()]
                    kids += found
                    todo += found
    return kids


def percentile(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else float("nan")


def shows_at(raw: bytes, oid: str, x: float, y: float) -> bool:
    """(in the checker process) Whether a serialised MarkerArray has ``oid``'s markers at (x, y)."""
    from rclpy.serialization import deserialize_message
    from visualization_msgs.msg import MarkerArray

    msg = deserialize_message(raw, MarkerArray)
    ps = [m.pose.position for m in msg.markers[1:] if m.text.startswith(f"{oid} ")]
    return bool(ps) and abs(ps[0].y - y) < 1e-4 and abs(ps[0].x - x) < 1e-4


def pose_message(node, oid: str, xyz, yaw: float = 0.0):
    """An ObjectPoses of one object in the world frame, stamped now by ``node``'s clock."""
    from geometry_msgs.msg import Pose

    from gra_ros_interfaces.msg import ObjectPoses

    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in xyz)
    p.orientation.z, p.orientation.w = math.sin(yaw / 2), math.cos(yaw / 2)
    msg = ObjectPoses(ids=[oid], poses=[p])
    msg.header.frame_id = "world"
    msg.header.stamp = node.get_clock().now().to_msg()
    return msg


def track(stop, result, bottle: tuple[float, float, float]) -> None:
    """The tracker, in a process of its own (as a perception stack is): the bottle's pose at 100 Hz, one object per
    message, until ``stop`` is set; sends back the largest delay from a pose's stamp to its publish returning."""
    import rclpy

    from gra_ros import qos
    from gra_ros_interfaces.msg import ObjectPoses

    rclpy.init()
    node = rclpy.create_node("gra_soak_tracker")
    poses = node.create_publisher(ObjectPoses, "/object_poses", qos.POSES)
    worst, i = 0.0, 0
    while not stop.is_set():
        a = 2 * math.pi * i / 500
        msg = pose_message(node, "bottle", (bottle[0] + 0.01 * math.cos(a), bottle[1] + 0.01 * math.sin(a), bottle[2]))
        poses.publish(msg)
        stamped = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
        worst = max(worst, node.get_clock().now().nanoseconds * 1e-9 - stamped)
        i += 1
        time.sleep(0.01)
    result.put(worst)
    node.destroy_node()
    rclpy.try_shutdown()


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.serialization import serialize_message
    from visualization_msgs.msg import MarkerArray

    from gra_ros import qos
    from gra_ros.cdr import surface_array_complete
    from gra_ros.conversions import mesh_to_msg
    from gra_ros.core.scene_files import load_scene, primitive_mesh
    from gra_ros_interfaces.msg import GraspableSurfaceArray, ObjectMesh, ObjectPoses
    from gra_ros_interfaces.srv import SelectEndEffector

    scene_path = ROOT / "config" / "scenes" / "default_tabletop.yaml"
    scene = load_scene(scene_path)
    exe = ROOT / "install" / "gra_ros" / "lib" / "gra_ros" / "gra_node"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    log = open(ROOT / "out" / "soak_node.log", "w")  # noqa: SIM115 - closed at the end
    node_proc = subprocess.Popen([str(exe), "--ros-args", "-p", f"scene_file:={scene_path}"], stdout=log,
                                 stderr=subprocess.STDOUT, env=env)
    rclpy.init()
    node = rclpy.create_node("gra_soak")
    lock = threading.Lock()
    arrivals: deque[tuple[float, bytes]] = deque(maxlen=400)  # raw MarkerArrays with their arrival time
    surfaces_seen = threading.Event()
    diag: list[dict] = []

    node.create_subscription(MarkerArray, "/gra/graspable_surfaces",
                             lambda raw: arrivals.append((time.monotonic(), raw)), qos.OUTPUT_LATCHED, raw=True)

    def on_surfaces(raw: bytes) -> None:
        """The whole scene is out once an output has nothing pending (a cold start's objects come out one after
        the other), read from its last bytes."""
        if not surfaces_seen.is_set() and surface_array_complete(raw):
            surfaces_seen.set()

    node.create_subscription(GraspableSurfaceArray, "/gra/surfaces", on_surfaces, qos.OUTPUT_LATCHED, raw=True)

    def on_diag(msg: DiagnosticArray) -> None:
        for s in msg.status:
            if s.name.startswith("gra_ros"):
                with lock:
                    diag.append({kv.key: kv.value for kv in s.values})

    node.create_subscription(DiagnosticArray, "/diagnostics", on_diag, 50)
    objects = node.create_publisher(ObjectMesh, "/objects", qos.OBJECTS_LATCHED)
    poses = node.create_publisher(ObjectPoses, "/object_poses", qos.POSES)
    client = node.create_client(SelectEndEffector, "/gra/select_end_effector")
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinning = threading.Event()
    spinning.set()
    threading.Thread(target=lambda: [executor.spin_once(timeout_sec=0.05) for _ in iter(spinning.is_set, False)],
                     daemon=True).start()

    # the MarkerArrays are decoded in a process of their own: decoding 1.7 MB in Python holds this process's GIL
    # for ~0.5 s, which would delay the callback that stamps the next arrivals (and so inflate the latency)
    checker = futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"))
    checker.submit(shows_at, serialize_message(MarkerArray()), "", 0.0, 0.0).result()
    t0 = time.monotonic()
    print("[soak] waiting for the cold analysis of the default scene ...", flush=True)
    if not surfaces_seen.wait(300):
        print("[soak] no /gra/surfaces within 300 s", file=sys.stderr)
        return 1
    cold_s = time.monotonic() - t0
    assert client.wait_for_service(timeout_sec=30)
    time.sleep(2.0)
    rss = {"start": rss_mib(node_proc.pid)}
    rss_max = rss["start"]
    bottle = scene.objects["bottle"].pose.translation
    can = scene.objects["soup_can"].pose.translation
    stop = threading.Event()
    end = time.monotonic() + 60.0 * args.minutes

    def churn() -> None:  # 20 Hz ADD / REMOVE, every mesh new
        i = 0
        while not stop.is_set():
            oid = f"churn_{i % 4}"
            if (i // 4) % 2 == 0:
                size = [0.02 + 1e-5 * (i % 1000), 0.03, 0.04 + 1e-6 * i]
                msg = ObjectMesh(id=oid, operation=ObjectMesh.ADD, mesh=mesh_to_msg(primitive_mesh({"box": size})),
                                 has_initial_pose=True)
                msg.initial_pose.position.x, msg.initial_pose.position.y = 0.55, -0.3 + 0.15 * (i % 4)
                msg.initial_pose.position.z = 0.625 + size[2] / 2
                msg.initial_pose.orientation.w = 1.0
                msg.header.frame_id = "world"
            else:
                msg = ObjectMesh(id=oid, operation=ObjectMesh.REMOVE)
            objects.publish(msg)
            i += 1
            time.sleep(0.05)

    service_s: list[float] = []

    def caller() -> None:
        while not stop.is_set():
            t = time.monotonic()
            future = client.call_async(SelectEndEffector.Request(target_id="cracker_box", max_grasps=5))
            while not future.done() and not stop.is_set() and time.monotonic() - t < 60:
                time.sleep(0.005)
            if future.done():
                service_s.append(time.monotonic() - t)
            time.sleep(max(0.0, 0.5 - (time.monotonic() - t)))

    threads = [threading.Thread(target=f, daemon=True) for f in (churn, caller)]
    for t in threads:
        t.start()
    spawn = multiprocessing.get_context("spawn")
    tracker_stop, tracker_result = spawn.Event(), spawn.Queue()
    tracker = spawn.Process(target=track, args=(tracker_stop, tracker_result, tuple(float(v) for v in bottle)),
                            name="gra_soak_tracker", daemon=True)
    tracker.start()

    # sentinel updates: one pose of the soup can every 2 s, seen (or not) in the MarkerArrays
    latencies: list[float] = []
    lost = 0
    k = 0
    one_minute = time.monotonic() + 60.0
    while time.monotonic() < end:
        target = can + np.array([0.0, 0.01 * (k % 5), 0.0])  # a place different from the last one
        sent = time.monotonic()
        poses.publish(pose_message(node, "soup_can", target))
        k += 1
        found = None
        checked = 0.0
        while time.monotonic() < sent + SEEN_WITHIN_S and found is None:
            batch = [(t, raw) for t, raw in list(arrivals) if t >= sent and t > checked]
            for t, raw in batch:
                checked = t
                if checker.submit(shows_at, raw, "soup_can", float(target[0]), float(target[1])).result():
                    found = t
                    break
            time.sleep(0.02)
        if found is None:
            lost += 1
        else:
            latencies.append(found - sent)
        time.sleep(1.0)
        now_rss = rss_mib(node_proc.pid)
        rss_max = max(rss_max, now_rss)
        if "after_1min" not in rss and time.monotonic() >= one_minute:
            rss["after_1min"] = now_rss
        if node_proc.poll() is not None:
            print(f"[soak] gra_node exited ({node_proc.returncode})", file=sys.stderr)
            break
    stop.set()
    tracker_stop.set()
    for t in threads:
        t.join(10)
    try:
        tracker_publish_max = tracker_result.get(timeout=10)
    except queue.Empty:  # a tracker that died reports nothing
        tracker_publish_max = float("nan")
    tracker.join(5)
    rss["end"] = rss_mib(node_proc.pid) if node_proc.poll() is None else float("nan")
    helpers = children_of(node_proc.pid) if node_proc.poll() is None else []
    children_end = sum(rss_mib(c) for c in helpers) if helpers else float("nan")
    pss_end = sum(pss_mib(c) for c in [node_proc.pid, *helpers]) if helpers else float("nan")
    with lock:
        versions = [int(d.get("scene_version", 0)) for d in diag]
        intake = [float(d.get("pose_intake_delay_max_s", "nan")) for d in diag]
        waits = [float(d.get("pose_wait_max_s", "nan")) for d in diag]
        pauses = [float(d.get("gc_pause_max_s", "nan")) for d in diag]
    spinning.clear()
    checker.shutdown(wait=False, cancel_futures=True)
    node_proc.send_signal(2)
    try:
        rc = node_proc.wait(10)
    except subprocess.TimeoutExpired:
        node_proc.kill()
        rc = -9
    log.close()
    rclpy.try_shutdown()

    results = {
        "minutes": args.minutes, "cold_analysis_s": cold_s, "sentinel_updates": k, "lost_updates": lost,
        "markers_p50_s": percentile(latencies, 50), "markers_p95_s": percentile(latencies, 95),
        "service_calls": len(service_s), "service_p50_s": percentile(service_s, 50),
        "service_p95_s": percentile(service_s, 95),
        "rss_start_mib": rss["start"], "rss_after_1min_mib": rss.get("after_1min", float("nan")),
        "rss_end_mib": rss["end"], "rss_max_mib": rss_max,
        "pose_intake_delay_max_s": max(intake) if intake else float("nan"),
        "pose_intake_delay_p99_s": percentile(intake, 99) if intake else float("nan"),
        "pose_intake_windows_over_target": sum(d > TARGETS["pose_intake_delay_max_s"] for d in intake),
        "children_rss_end_mib": children_end,
        "node_and_children_pss_end_mib": pss_end,
        "pose_wait_max_s": max(waits) if waits else float("nan"),
        "pose_wait_p99_s": percentile(waits, 99) if waits else float("nan"),
        "client_publish_delay_max_s": tracker_publish_max,
        "gc_pause_max_s": max(pauses) if pauses else float("nan"),
        # the windows over the intake target: (pose_wait_max_s, gc_pause_max_s) of each, to tell the cause
        "slow_intake_windows": [(w, g) for w, g in zip(waits, pauses, strict=True)
                                if w > TARGETS["pose_intake_delay_max_s"]],
        "versions_monotonic": all(b >= a for a, b in itertools.pairwise(versions)),
        "diagnostics_reports": len(versions), "node_exit_status": rc,
    }
    growth = (results["rss_end_mib"] - results["rss_after_1min_mib"]) / results["rss_after_1min_mib"]
    checks = {
        "0 lost pose updates": results["lost_updates"] == 0,
        "markers p95 <= 0.5 s": results["markers_p95_s"] <= TARGETS["markers_p95_s"],
        "RSS end within 10 % of after 1 min": abs(growth) <= 0.10,
        "pose intake delay <= 0.1 s": results["pose_intake_delay_max_s"] <= TARGETS["pose_intake_delay_max_s"],
        "versions monotonic": results["versions_monotonic"],
    }
    results["targets_met"] = checks
    print(f"\n[soak] {args.minutes:g} min; cold analysis {cold_s:.1f} s (baseline of this run)")
    print(f"  {'measure':<28}{'value':>12}   ratio to the cold analysis")
    for key in ("markers_p50_s", "markers_p95_s", "service_p50_s", "service_p95_s", "pose_intake_delay_max_s"):
        print(f"  {key:<28}{results[key]:>12.3f}   {results[key] / cold_s:.4f}")
    print(f"  {'pose_intake_delay_p99_s':<28}{results['pose_intake_delay_p99_s']:>12.3f}   (of the 1 s windows; "
          f"{results['pose_intake_windows_over_target']} of {len(intake)} over "
          f"{TARGETS['pose_intake_delay_max_s']} s)")
    print(f"  {'pose_wait_max_s':<28}{results['pose_wait_max_s']:>12.3f}   (the node's share: middleware arrival "
          f"-> callback; p99 of the windows {results['pose_wait_p99_s']:.3f})")
    print(f"  {'gc_pause_max_s':<28}{results['gc_pause_max_s']:>12.3f}   (the node's longest garbage collection; in "
          f"the slow windows (wait, gc): {results['slow_intake_windows']})")
    print(f"  {'client_publish_delay_max_s':<28}{results['client_publish_delay_max_s']:>12.3f}   (the tracker's own "
          "stamp -> publish: part of the intake delay)")
    for key in ("lost_updates", "sentinel_updates", "service_calls"):
        print(f"  {key:<28}{results[key]:>12}")
    for key in ("rss_start_mib", "rss_after_1min_mib", "rss_end_mib", "rss_max_mib", "children_rss_end_mib",
                "node_and_children_pss_end_mib"):
        print(f"  {key:<28}{results[key]:>12.1f}")
    print(f"  {'RSS growth after 1 min':<28}{growth * 100:>11.1f}%")
    print(f"  {'versions_monotonic':<28}{results['versions_monotonic']!s:>12}")
    for name, ok in checks.items():
        print(f"  [{'met' if ok else 'MISSED'}] {name}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
