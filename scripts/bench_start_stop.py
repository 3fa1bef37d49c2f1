#!/usr/bin/env python3
"""gra_node start and Ctrl-C, as a terminal or a launch file sees them (a benchmark, not a test).

    scripts/bench_start_stop [--runs 10] [--scene-runs 3] [--json PATH]

Per run, a real gra_node process on loopback DDS, started without a scene:
- launch -> served: until the node's log line that its request process serves ``/gra/select_end_effector``
  (the line's own stamp: what the node does, whoever watches);
- launch -> service: until a client in this process sees that service (a client that runs on, like a planner:
  the middleware's discovery of the new processes is in it; this process uses the shipped consumer profile,
  config/dds/prompt_rediscovery.xml, unless --default-discovery);
- CPU: CPU seconds of the node's whole process tree (the node, its request process, its helpers' fork server)
  one second after that;
- Ctrl-C -> exit: SIGINT to the node's process group until the node process has ended;
- Ctrl-C -> off the graph: until neither the node nor its request process is in this process's ROS graph.
With the default scene (``--scene-runs``; its analysis from a persistent cache the first run fills): Ctrl-C ->
exit once the scene is analysed (worker and answer processes up).
Baseline of the same run: a bare rclpy node process serving the same service type, started and stopped the same
way (ratios printed beside): what Python, rclpy and DDS cost whatever the node does.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

BASELINE = """
import rclpy
from rclpy.executors import ExternalShutdownException
from gra_ros_interfaces.srv import SelectEndEffector

rclpy.init()
node = rclpy.create_node("baseline")
node.create_service(SelectEndEffector, "/baseline/select_end_effector", lambda request, response: response)
node.get_logger().info("select_end_effector served")
try:
    rclpy.spin(node)
except (KeyboardInterrupt, ExternalShutdownException):
    pass
node.destroy_node()
rclpy.try_shutdown()
"""


def tree_cpu_s(root: int) -> float:
    """CPU seconds (user + system) of process ``root`` and all its descendants now, from /proc."""
    tick = os.sysconf("SC_CLK_TCK")
    parents: dict[int, int] = {}
    times: dict[int, float] = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        parents[int(entry.name)] = int(fields[1])
        times[int(entry.name)] = (int(fields[11]) + int(fields[12])) / tick
    tree, grown = {root}, True
    while grown:
        grown = False
        for pid, ppid in parents.items():
            if ppid in tree and pid not in tree:
                tree.add(pid)
                grown = True
    return sum(times.get(pid, 0.0) for pid in tree)


def summary(values: list[float]) -> dict:
    return {"p50_s": statistics.median(values), "max_s": max(values), "runs": len(values)}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=10)
    parser.add_argument("--scene-runs", type=int, default=3)
    parser.add_argument("--json")
    parser.add_argument("--default-discovery", action="store_true",
                        help="this process without config/dds/prompt_rediscovery.xml (as a consumer left as is)")
    args = parser.parse_args()
    children = dict(os.environ)  # the nodes started get this environment, whatever this process uses
    if not args.default_discovery:
        os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = str(ROOT / "config" / "dds" / "prompt_rediscovery.xml")

    import rclpy
    from ament_index_python.packages import get_package_prefix, get_package_share_directory

    from gra_ros_interfaces.srv import SelectEndEffector

    node_exe = Path(get_package_prefix("gra_ros")) / "lib" / "gra_ros" / "gra_node"
    scene_file = Path(get_package_share_directory("gra_ros")) / "config" / "scenes" / "default_tabletop.yaml"
    work = Path(tempfile.mkdtemp(prefix="gra_bench_start_stop_"))
    rclpy.init()
    watcher = rclpy.create_node("bench_start_stop")

    def names() -> set[str]:
        return {name for name, _ in watcher.get_node_names_and_namespaces()}

    def wait(predicate, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.005)
        return False

    def one_run(argv: list[str], service: str, graph: set[str], log: Path, ready=None) -> dict:
        """Start ``argv`` (a session of its own, as a terminal starts it), wait for ``service`` (then ``ready()``),
        Ctrl-C it: the times and the tree's CPU."""
        client = watcher.create_client(SelectEndEffector, service)
        since = log.stat().st_size if log.exists() else 0
        with open(log, "a") as out:
            t0, wall = time.monotonic(), time.time()
            proc = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, start_new_session=True,
                                    env=children)
        try:
            if not wait(client.service_is_ready, 60.0):  # (rclpy's wait_for_service looks every 0.25 s)
                raise SystemExit(f"{argv[0]}: {service} never came up; see {log}")
            up = time.monotonic() - t0
            if ready is not None and not wait(ready, 300.0):
                raise SystemExit(f"{argv[0]}: not ready in 300 s; see {log}")
            wait(lambda: graph <= names(), 10.0)
            time.sleep(1.0)
            cpu = tree_cpu_s(proc.pid)
            t1 = time.monotonic()
            os.killpg(proc.pid, signal.SIGINT)
            code = proc.wait(timeout=30)
            stopped = time.monotonic() - t1
            wait(lambda: not graph & names(), 30.0)
            left = time.monotonic() - t1
        finally:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
            watcher.destroy_client(client)
        if code != 0:
            raise SystemExit(f"{argv[0]} exited with status {code}; see {log}")
        stamp = re.search(r"\[(\d+\.\d+)\] \[\w+\]: select_end_effector served", log.read_text()[since:])
        if stamp is None:
            raise SystemExit(f"{argv[0]}: no 'select_end_effector served' line; see {log}")
        return {"served_s": float(stamp.group(1)) - wall, "service_s": up, "cpu_s": cpu, "stop_s": stopped,
                "left_graph_s": left}

    def series(label: str, runs: int, make) -> dict:
        rows = [make(i) for i in range(runs)]
        out = {key: summary([r[key] for r in rows]) for key in rows[0]}
        print(f"  {label}: " + ", ".join(f"{k} {v['p50_s']:.3f}" for k, v in out.items()), flush=True)
        return out

    results: dict = {"runs": args.runs, "prompt_discovery": not args.default_discovery}
    try:
        log = work / "gra_node.log"
        gra = [str(node_exe), "--ros-args", "-p", f"disk_cache_dir:={work / 'cache'}"]
        results["baseline_rclpy_node"] = series("baseline (bare rclpy node)", args.runs, lambda _i: one_run(
            [sys.executable, "-c", BASELINE], "/baseline/select_end_effector", {"baseline"}, work / "base.log"))
        results["gra_node"] = series("gra_node, no scene", args.runs, lambda _i: one_run(
            gra, "/gra/select_end_effector", {"gra", "_gra_requests"}, log))
        if args.scene_runs:
            scene = [*gra, "-p", f"scene_file:={scene_file}"]

            def analysed(since: int) -> bool:
                return re.search(r"scene_version \d+: \d+ objects, .* \d+ ms", log.read_text()[since:]) is not None

            def with_scene(_i: int) -> dict:
                since = log.stat().st_size
                return one_run(scene, "/gra/select_end_effector", {"gra", "_gra_requests"}, log,
                               ready=lambda: analysed(since))

            with_scene(0)  # fills the persistent cache: the runs measured analyse from it
            results["gra_node_with_scene"] = series("gra_node, default scene analysed", args.scene_runs,
                                                    with_scene)
    finally:
        watcher.destroy_node()
        rclpy.try_shutdown()
        shutil.rmtree(work, ignore_errors=True)

    base, node = results["baseline_rclpy_node"], results["gra_node"]
    print(f"\n{'metric (median of runs)':34} {'gra_node':>9} {'baseline':>9} {'ratio':>6}")
    rows = [("launch -> served (node's log) s", "served_s"), ("launch -> service seen s", "service_s"),
            ("CPU-s of the process tree", "cpu_s"), ("Ctrl-C -> exit s", "stop_s"),
            ("Ctrl-C -> off the ROS graph s", "left_graph_s")]
    for label, key in rows:
        ours, theirs = node[key]["p50_s"], base[key]["p50_s"]
        print(f"{label:34} {ours:>9.3f} {theirs:>9.3f} {ours / theirs:>5.1f}x  (max {node[key]['max_s']:.3f})")
    if "gra_node_with_scene" in results:
        scene = results["gra_node_with_scene"]
        print(f"{'  with the default scene: exit s':34} {scene['stop_s']['p50_s']:>9.3f} "
              f"{base['stop_s']['p50_s']:>9.3f} {scene['stop_s']['p50_s'] / base['stop_s']['p50_s']:>5.1f}x  "
              f"(max {scene['stop_s']['max_s']:.3f}; off the graph {scene['left_graph_s']['p50_s']:.3f} s)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(results, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    sys.exit(main())
