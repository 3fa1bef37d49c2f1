#!/usr/bin/env python3
"""Grasp experiment (paper Sec. VI-A/B, Table II trends): MCG vs RAND generation, MCG-pruned database vs DATABASE.

    scripts/bench_grasps [--json PATH] [--seeds 30] [--samples 500] [--series occluded|paper|all]

Per scene and seed: MCG generates N grasp configurations from the goal's graspable subsurfaces (rotations by Theta =
15 deg); RAND evaluates the same N configurations sampled around the goal without surfaces; both with the same
python-fcl check of the end-effector alone. Valid = collision-free with contacts on the goal. MCG's time includes
its share of GRA: pruning + constraint satisfaction for the goal in this scene. What is per mesh is computed ahead
on the goal alone and cached, as the node does: clustering, self-pruning, MATCH and the refinement of assignments
whose surfaces no neighbour reaches (``constraints.mesh_solve``); the scene's cuts are solved in the timed part.
``gra_alg2_from_scratch_s``: the same with Alg. 2 from scratch (the share before Alg. 2 was kept per mesh). DATABASE
walks the goal's grasp database (scripts/make_grasp_db.py, shuffled per seed) in order until the first
collision-free grasp; MCG_DB skips the grasps whose contacts are not on graspable subsurfaces (nearest-neighbour
query) and collision-checks the rest in the same order. For the database methods the time to the first valid grasp
is reported without GRA (``time_to_first_valid_s_mean``: the node computes surfaces in the background, a query only
prunes) and with it (``time_to_first_valid_with_gra_s_mean``), and so is the number of collision checks before the
first valid grasp (``checks_to_first_valid_mean``): here one check is ~0.1 ms, in the paper each grasp cost an IK
solve and an approach plan, so checks are what that cost multiplies. Databases are generated on the object alone
(make_grasp_db.py). A scene where no method finds any valid grasp is searched again with 60x the budget by MCG and
RAND (``feasibility_probe``): when that finds none either, the goal is not graspable by that end-effector there and
no ratio is meaningful.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from make_grasp_db import GENERATED, generated_context, load_database, make  # noqa: E402

from gra_ros.core.analysis import GraParameters, analyze  # noqa: E402
from gra_ros.core.clustering import ClusteringCache  # noqa: E402
from gra_ros.core.collision import SceneCollisionChecker  # noqa: E402
from gra_ros.core.constraints import forget_mesh_solves  # noqa: E402
from gra_ros.core.grasps import (  # noqa: E402
    RejectReason,
    SurfaceIndex,
    generate_grasps,
    prune_database,
    random_grasps,
    walk_database,
)
from gra_ros.core.mcg import load_end_effectors  # noqa: E402
from gra_ros.core.proximity import compile_kernels  # noqa: E402
from gra_ros.core.scene import SceneSnapshot  # noqa: E402
from gra_ros.core.scene_files import load_scene  # noqa: E402

SHARED = ROOT.parent / "shared" / "meshes"
PROBE_FACTOR = 60  # a scene where no method finds a valid grasp is searched with this many times the budget
PAPER_TRENDS = "paper Table II: MCG > RAND valid grasps and success in every benchmark; MCG-pruned DB faster than DB"


VALIDATED = {RejectReason.COLLISION, RejectReason.APPROACH_BLOCKED, RejectReason.RETREAT_BLOCKED}


def validations(run) -> int:
    """Database grasps validated until the first valid one (or all, if none is): each one's collision check at the
    grasp, then its approach and retreat checks, the paper's IK + approach plan; cheap rejections (a wrong mode, an
    aperture out of range, no graspable subsurface under a contact) are not validations."""
    return sum(1 for _, why in run.rejected if why in VALIDATED) + (1 if run.kept else 0)


def _timed(work) -> float:
    t0 = time.perf_counter()
    work()
    return time.perf_counter() - t0


def _alg2_forgotten(cache: ClusteringCache, target, effector) -> ClusteringCache:
    """``cache`` with the goal's per-mesh Alg. 2 results (``constraints.mesh_solve``) dropped: clustering and
    self-pruning stay cached, Alg. 2 runs from scratch (the per-scene share before this release)."""
    forget_mesh_solves(cache.get(target.mesh, effector.contact_radius, GraParameters().clustering,
                                 effector.line_contact_radius))
    return cache


def run_scene(path: Path, seeds: int, samples: int, db_dir: Path) -> list[dict]:
    meta = yaml.safe_load(path.read_text())["benchmark"]
    scene = load_scene(path, [SHARED])
    effector = load_end_effectors([ROOT / "config" / "end_effectors" / f"{meta['end_effector']}.yaml"])[0]
    goal = meta["goal"]
    target = scene.objects[goal]
    cache = ClusteringCache()
    # per mesh, offline (as the node keeps it): the goal alone, so nothing of this scene is computed ahead
    analyze(SceneSnapshot.of([target], scene.frame_id), [effector], targets=[goal], cache=cache)
    t0 = time.perf_counter()
    result = analyze(scene, [effector], targets=[goal], cache=cache).result(effector.name, goal)
    SurfaceIndex.of(result)  # the database pruning's index: part of the per-scene precomputation
    gra_time = time.perf_counter() - t0
    gra_alg2_cold = _timed(lambda: analyze(scene, [effector], targets=[goal], cache=_alg2_forgotten(
        cache, target, effector)))
    checker = SceneCollisionChecker(scene)
    db_path = db_dir / f"{goal}__{effector.name}.json"
    if not db_path.is_file() or generated_context(db_path) != GENERATED:
        make(ROOT / "config" / "scenes" / f"paper_sparse_{goal}.yaml", db_dir)
    _, database = load_database(db_path)
    full_prune_s = min(_timed(lambda: prune_database(database, target, result, effector, checker))
                       for _ in range(3))  # what the service does with candidate_grasps: the whole database
    acc: dict[str, list[dict]] = {"MCG": [], "RAND": [], "DATABASE": [], "MCG_DB": []}
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        mcg = generate_grasps(result, target, effector, checker, samples, np.deg2rad(15), rng)
        acc["MCG"].append({"valid": len(mcg.grasps), "time": mcg.time_s + gra_time,
                           "first": None if mcg.time_to_first_s is None else mcg.time_to_first_s + gra_time})
        rand = random_grasps(target, effector, checker, samples, np.random.default_rng(seed))
        acc["RAND"].append({"valid": len(rand.grasps), "time": rand.time_s, "first": rand.time_to_first_s})
        order = np.random.default_rng(1000 + seed).permutation(len(database))
        shuffled = [database[i] for i in order]
        walk = walk_database(shuffled, target, effector, checker)
        acc["DATABASE"].append({"valid": len(walk.kept), "time": walk.time_s, "first": walk.time_to_first_s,
                                "first_with_gra": walk.time_to_first_s, "checks": len(walk.rejected) + 1,
                                "validations": validations(walk)})
        before = checker.checks
        t0 = time.perf_counter()
        pruned = prune_database(shuffled, target, result, effector, checker, stop_at_first=True)
        elapsed = time.perf_counter() - t0
        first = pruned.time_to_first_s
        checks = sum(1 for _, why in pruned.rejected if why.value == "collision") + (1 if pruned.kept else 0)
        acc["MCG_DB"].append({"valid": len(pruned.kept), "time": elapsed, "first": first,
                              "first_with_gra": None if first is None else first + gra_time, "checks": checks,
                              "box_checks": checker.checks - before, "validations": validations(pruned)})
    probe = None
    if not any(r["valid"] for r in acc["MCG"] + acc["RAND"] + acc["DATABASE"]):
        # nothing valid anywhere: is the goal graspable at all with this end-effector? 60x the budget, both ways
        n = PROBE_FACTOR * samples
        probe = {"configurations_per_method": n,
                 "mcg_valid": len(generate_grasps(result, target, effector, checker, n, np.deg2rad(15),
                                                  np.random.default_rng(10_000)).grasps),
                 "rand_valid": len(random_grasps(target, effector, checker, n, np.random.default_rng(10_000)).grasps)}
    rows = []
    for method, runs in acc.items():
        firsts = [r["first"] for r in runs if r["first"] is not None]
        rows.append({
            "name": path.stem, "id": meta["id"], "clutter": meta["clutter"], "end_effector": effector.name,
            "method": method, "valid_grasps_mean": float(np.mean([r["valid"] for r in runs])),
            "time_s_mean": float(np.mean([r["time"] for r in runs])),
            "time_to_first_valid_s_mean": float(np.mean(firsts)) if firsts else None,
            "success_rate": len(firsts) / len(runs), "seeds": len(runs), "samples": samples,
            "time_to_first_valid_with_gra_s_mean": (float(np.mean([r["first_with_gra"] for r in runs
                                                                   if r.get("first_with_gra") is not None]))
                                                    if any(r.get("first_with_gra") is not None for r in runs)
                                                    else None),
            "checks_to_first_valid_mean": (float(np.mean([r["checks"] for r in runs])) if "checks" in runs[0]
                                           else None),
            "validations_to_first_valid_mean": (float(np.mean([r["validations"] for r in runs]))
                                                if "validations" in runs[0] else None),
            "series": "occluded" if meta["clutter"] == "occluded" else "paper",
            "gra_time_s": gra_time if method.startswith("MCG") else 0.0, "database_size": len(database),
            "gra_alg2_from_scratch_s": gra_alg2_cold if method.startswith("MCG") else 0.0,
            "feasibility_probe": probe,
            "database_full_prune_s": full_prune_s if method == "MCG_DB" else None,
        })
    return rows


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json")
    parser.add_argument("--seeds", type=int, default=30)
    parser.add_argument("--samples", type=int, default=500)
    parser.add_argument("--db-dir", default=str(ROOT / "out" / "grasp_db"))
    parser.add_argument("--series", choices=("occluded", "paper", "all"), default="all",
                        help="occluded: the dense scenes with neighbours touching the goal; paper: Table I's twelve")
    args = parser.parse_args()
    rows: list[dict] = []
    compile_kernels()  # no row pays for JIT
    print(f"{'id':5} {'scene':22} {'method':9} {'valid':>7} {'time s':>7} {'valid/s':>8} {'first s':>8} {'success':>7}")
    for path in sorted((ROOT / "config" / "scenes").glob("paper_*.yaml")):
        occluded = path.stem.startswith("paper_occluded_")
        if args.series != "all" and occluded != (args.series == "occluded"):
            continue
        try:
            scene_rows = run_scene(path, args.seeds, args.samples, Path(args.db_dir))
        except Exception as exc:
            print(f"skip {path.name}: {exc}", file=sys.stderr)
            continue
        for r in scene_rows:
            rate = r["valid_grasps_mean"] / r["time_s_mean"] if r["time_s_mean"] > 0 else 0.0
            first = f"{r['time_to_first_valid_s_mean']:.4f}" if r["time_to_first_valid_s_mean"] is not None else "-"
            print(f"{r['id']:5} {r['name']:22} {r['method']:9} {r['valid_grasps_mean']:>7.1f} {r['time_s_mean']:>7.3f} "
                  f"{rate:>8.1f} {first:>8} {r['success_rate']:>7.2f}", flush=True)
        rows += scene_rows
    print("\nMCG vs RAND (valid grasps per second, ratio) and MCG_DB vs DATABASE (time to first valid, ratio)")
    by = {(r["name"], r["method"]): r for r in rows}
    compared: list[dict] = []
    for name in sorted({r["name"] for r in rows}):
        m, rd = by[(name, "MCG")], by[(name, "RAND")]
        if m["feasibility_probe"] is not None:
            pr = m["feasibility_probe"]
            verdict = " -> not graspable here, ratios undefined" if not pr["mcg_valid"] + pr["rand_valid"] else ""
            print(f"  {name:22} no valid grasp by any method; probe of {pr['configurations_per_method']} "
                  f"configurations each: MCG {pr['mcg_valid']}, RAND {pr['rand_valid']} valid (database of "
                  f"{m['database_size']}: none valid){verdict}")
            continue
        mr = m["valid_grasps_mean"] / m["time_s_mean"]
        rr = rd["valid_grasps_mean"] / rd["time_s_mean"]
        d, md = by[(name, "DATABASE")], by[(name, "MCG_DB")]
        tf = (d["time_to_first_valid_s_mean"] or float("nan")) / (md["time_to_first_valid_s_mean"] or float("nan"))
        dv, mv = d["validations_to_first_valid_mean"], md["validations_to_first_valid_mean"]
        ratio = dv / mv if mv else float("nan")
        sampling = m["valid_grasps_mean"] / max(1e-9, m["time_s_mean"] - m["gra_time_s"])
        compared.append({"name": name, "series": m["series"], "mcg_over_rand_valid_per_s": mr / rr if rr > 0 else None,
                         "mcg_over_rand_valid_per_s_without_gra": sampling / rr if rr > 0 else None,
                         "database_over_mcg_db_validations": ratio, "mcg_db_fewer_validations": bool(mv < dv),
                         "database_has_a_valid_grasp": bool(d["success_rate"] > 0 or md["success_rate"] > 0)})
        print(f"  {name:22} MCG/RAND valid per s {mr / rr if rr > 0 else float('inf'):>7.1f}x   valid "
              f"{m['valid_grasps_mean']:.1f} vs {rd['valid_grasps_mean']:.1f}   DATABASE/MCG_DB: validations to "
              f"first {dv:.1f} vs {mv:.1f} ({ratio:.1f}x), time to first {tf:>5.2f}x; whole database of "
              f"{md['database_size']} pruned in {md['database_full_prune_s'] * 1000:.0f} ms")
    summary = {}
    for series in ("occluded", "paper"):
        group = [c for c in compared if c["series"] == series]
        if not group:
            continue
        with_db = [c for c in group if c["database_has_a_valid_grasp"]]  # else validations to first: undefined
        rand = [c["mcg_over_rand_valid_per_s"] for c in group if c["mcg_over_rand_valid_per_s"] is not None]
        rand_sampling = [c["mcg_over_rand_valid_per_s_without_gra"] for c in group
                         if c["mcg_over_rand_valid_per_s_without_gra"] is not None]
        summary[series] = {
            "scenes_compared": len(group),
            "scenes_with_a_valid_database_grasp": len(with_db),
            "mcg_db_fewer_validations_in": sum(c["mcg_db_fewer_validations"] for c in with_db),
            "database_over_mcg_db_validations_mean": (float(np.mean([c["database_over_mcg_db_validations"]
                                                                     for c in with_db])) if with_db else None),
            "mcg_over_rand_valid_per_s_min": float(min(rand)) if rand else None,
            "mcg_over_rand_valid_per_s_without_gra_min": float(min(rand_sampling)) if rand_sampling else None,
        }
        sm = summary[series]
        print(f"\n{series} series ({len(group)} scenes with a valid grasp, {len(with_db)} with a valid database "
              f"grasp): MCG_DB needs fewer validations than DATABASE in {sm['mcg_db_fewer_validations_in']} of "
              f"{len(with_db)} (goal: all), {sm['database_over_mcg_db_validations_mean'] or float('nan'):.1f}x fewer "
              f"on average (goal: >= 2x); MCG/RAND valid grasps per second >= "
              f"{sm['mcg_over_rand_valid_per_s_min']:.1f}x in every scene (goal: >= 5x; without MCG's share of "
              f"GRA >= {sm['mcg_over_rand_valid_per_s_without_gra_min']:.1f}x)")
    print(f"\n({PAPER_TRENDS})")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"scenes": rows, "summary": summary}, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
