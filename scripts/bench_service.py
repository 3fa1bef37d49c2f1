#!/usr/bin/env python3
"""select_end_effector's grasp generation, per target and end-effector, in one process and without DDS.

    scripts/bench_service [--json PATH] [--targets cracker_box,mug] [--rounds 20] [--against CHECKOUT]

The default scene is analysed once; then every round answers each (target, end-effector) part of a request with
N = 500 and the node's defaults (seed 0), one after the other, each timed. ``--against`` runs the same parts from
another checkout of gra_ros (a git worktree of the previous release, say) in a second worker process, and the two
take turns round by round, so both meet the same machine: ``ratio`` is this checkout's time over that one's, the
median over the rounds. This machine's speed drifts by up to 2x within an hour, which a node-level series
(``bench_node``'s service rows) cannot tell from a 10 % change; taking turns here can. Workers run the core only
(no ROS).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MESHES = ROOT.parent / "shared" / "meshes"


def worker(root: Path, targets: list[str]) -> None:
    """Answer 'go' lines on stdin with one round's times (s) per job, as a JSON list, after a 'ready' line."""
    sys.path.insert(0, str(root))
    from gra_ros.core import planner, selection, touch
    from gra_ros.core.analysis import GraParameters
    from gra_ros.core.mcg import load_end_effectors
    from gra_ros.core.scene_files import load_scene

    touch.compile_kernels()
    effectors = load_end_effectors(sorted((root / "config" / "end_effectors").glob("*.yaml")))
    scene = load_scene(root / "config" / "scenes" / "default_tabletop.yaml", [MESHES])
    gra = planner.GraspPlanner()
    params = GraParameters()
    analysis = gra.analyse(scene, effectors, params)
    checker = gra.checker(scene)

    # the parts of one request per target, as select_end_effector hands them to its ``reports`` (answered once here)
    jobs = []

    def answer(parts: list) -> list:
        jobs.extend(parts)
        return [selection.effector_report(scene, job, checker) for job in parts]

    for target in targets:
        selection.select_end_effector(scene, analysis, target, effectors, checker=checker, reports=answer,
                                      normal_tolerance=params.constraints.normal_tolerance)
    print(json.dumps({"jobs": [[job.target_id, job.effector.name] for job in jobs]}), flush=True)
    for _ in sys.stdin:
        times = []
        for job in jobs:
            t0 = time.perf_counter()
            selection.effector_report(scene, job, checker)
            times.append(time.perf_counter() - t0)
        print(json.dumps(times), flush=True)
    gra.close()


def start(root: Path, targets: list[str]) -> tuple[subprocess.Popen, list]:
    proc = subprocess.Popen([sys.executable, __file__, "--worker", str(root), "--targets", ",".join(targets)],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    if not line:
        raise SystemExit(f"the worker for {root} ended before it was ready")
    return proc, json.loads(line)["jobs"]


def main() -> int:
    import numpy as np

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json")
    parser.add_argument("--targets", default="cracker_box,mug")
    parser.add_argument("--rounds", type=int, default=20)
    parser.add_argument("--against", type=Path, help="another checkout of gra_ros, run taking turns with this one")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    targets = [t for t in args.targets.split(",") if t]
    if args.worker:
        worker(args.worker, targets)
        return 0
    if not MESHES.is_dir():
        print(f"skipped: {MESHES} is absent (the default scene's meshes)")
        return 0

    roots = [ROOT] + ([args.against.resolve()] if args.against else [])
    workers = [start(r, targets) for r in roots]
    if any(jobs != workers[0][1] for _, jobs in workers):
        raise SystemExit("the checkouts split the requests into different parts; nothing to compare")
    times: list[list[list[float]]] = [[] for _ in workers]
    for k in range(args.rounds):  # taking turns, the first alternating
        for i in (range(len(workers)) if k % 2 == 0 else reversed(range(len(workers)))):
            proc = workers[i][0]
            proc.stdin.write("go\n")
            proc.stdin.flush()
            times[i].append(json.loads(proc.stdout.readline()))
    for proc, _ in workers:
        proc.stdin.close()
        proc.wait(timeout=60)

    # per job: this checkout's fastest and median round, the other's, and the median of the rounds' ratios
    ours = np.array(times[0])
    theirs = np.array(times[1]) if len(workers) > 1 else None
    rows = []
    print(f"{'target':14} {'end-effector':18} {'min s':>7} {'median s':>9}" +
          (f" {'against min':>12} {'median':>7} {'ratio':>6}" if theirs is not None else ""))
    for j, (target, effector) in enumerate(workers[0][1]):
        row = {"target": target, "end_effector": effector, "min_s": float(ours[:, j].min()),
               "median_s": float(np.median(ours[:, j]))}
        line = f"{target:14} {effector:18} {row['min_s']:7.3f} {row['median_s']:9.3f}"
        if theirs is not None:
            row |= {"against_min_s": float(theirs[:, j].min()), "against_median_s": float(np.median(theirs[:, j])),
                    "ratio_median": float(np.median(ours[:, j] / theirs[:, j]))}
            line += f" {row['against_min_s']:12.3f} {row['against_median_s']:7.3f} {row['ratio_median']:6.3f}"
        rows.append(row)
        print(line)
    out = {"rounds": args.rounds, "rows": rows, "against": str(args.against) if args.against else None}
    if theirs is not None:
        out["total_ratio_median"] = float(np.median(ours.sum(axis=1) / theirs.sum(axis=1)))
        print(f"all parts, median of the rounds' ratios: {out['total_ratio_median']:.3f}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=1))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
