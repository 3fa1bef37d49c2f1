#!/usr/bin/env python3
"""GRA benchmark (a benchmark, not a test): the paper's Table I scenes, a YCB dense scene, a scaling series.

    scripts/bench_gra [--json PATH] [--quick] [--cold-only]

Table I: the timed work is what the paper timed, the goal object's graspable surfaces for its end-effector with
every object of the scene clustered, cold (empty clustering cache). Our CT is printed beside the paper's (their
machine: Xeon E5-1650 3.5 GHz; ours: this one), with the ratio. YCB dense: all objects, both end-effectors, cold
and after one object moves 1 cm (incremental). Scaling: two subdivided boxes on a table at growing resolution, one
fresh process each (peak RSS), time per triangle relative to the smallest. Cold: the paths a robot waits for (start,
new objects, re-cuts, large scenes), each in a fresh process, printed beside their goals, and in the JSON's
``"cold"`` object.
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout; scripts/bench_gra sources the installed package first

from gra_ros.core.analysis import analyze  # noqa: E402
from gra_ros.core.clustering import ClusteringCache  # noqa: E402
from gra_ros.core.mcg import load_end_effectors  # noqa: E402
from gra_ros.core.scene import SceneObject  # noqa: E402
from gra_ros.core.scene_files import load_scene, primitive_mesh  # noqa: E402
from gra_ros.core.transforms import RigidTransform, rpy_to_matrix  # noqa: E402

SHARED = ROOT.parent / "shared" / "meshes"
EE_FILES = {n: ROOT / "config" / "end_effectors" / f"{n}.yaml" for n in ("parallel_gripper", "reflex_hand")}


def warm_up() -> None:
    """Compile the numba kernels once so no benchmark row pays for JIT."""
    ees = load_end_effectors(list(EE_FILES.values()))
    scene = load_scene(ROOT / "config" / "scenes" / "paper_sparse_crayola.yaml")
    analyze(scene, ees, cache=ClusteringCache())


def table_one(repeats: int) -> list[dict]:
    import yaml

    rows = []
    for path in sorted((ROOT / "config" / "scenes").glob("paper_*.yaml")):
        meta = yaml.safe_load(path.read_text())["benchmark"]
        if meta["clutter"] not in ("sparse", "dense"):  # Table I: the paper's twelve (occluded: Table II's series)
            continue
        try:
            scene = load_scene(path, [SHARED])
        except Exception as exc:  # the APC meshes live in ../shared/meshes
            print(f"skip {path.name}: {exc}", file=sys.stderr)
            continue
        ee = load_end_effectors([EE_FILES[meta["end_effector"]]])
        times, warm = [], []
        for _ in range(repeats):
            cache = ClusteringCache()
            t0 = time.perf_counter()
            result = analyze(scene, ee, targets=[meta["goal"]], cache=cache)
            times.append(time.perf_counter() - t0)
            t0 = time.perf_counter()
            analyze(scene, ee, targets=[meta["goal"]], cache=cache)
            warm.append(time.perf_counter() - t0)
        r = ee[0].contact_radius
        from gra_ros.core.clustering import ClusteringParameters

        surfaces = {o.id: len(cache.get(o.mesh, r, ClusteringParameters()).surfaces)
                    for o in scene.objects.values() if not o.is_obstacle}
        goal = scene.objects[meta["goal"]]
        rows.append({
            "name": path.stem, "id": meta["id"], "goal": meta["goal"], "end_effector": meta["end_effector"],
            "clutter": meta["clutter"], "triangles": int(sum(o.mesh.face_count for o in scene.objects.values())),
            "surfaces": int(sum(surfaces.values())), "goal_surfaces": surfaces[meta["goal"]],
            "goal_triangles": goal.mesh.face_count,
            "graspable_subsurfaces": len(result.subsurfaces(meta["end_effector"], meta["goal"])),
            "time_s": float(np.median(times)), "warm_time_s": float(np.median(warm)),
            "paper_time_s": meta["paper"]["computation_time_s"],
            "paper_goal": [meta["paper"]["goal_surfaces"], meta["paper"]["goal_triangles"]],
            "paper_scene": [meta["paper"]["scene_surfaces"], meta["paper"]["scene_triangles"]],
            "stages_s": {k: float(v) for k, v in result.timings.items()},
        })
    return rows


def _scene_or_skip(name: str):
    """config/scenes/<name>.yaml with the shared meshes, or None (and why) when they are not there."""
    try:
        return load_scene(ROOT / "config" / "scenes" / f"{name}.yaml", [SHARED])
    except Exception as exc:
        print(f"skip {name}: {exc}", file=sys.stderr)
        return None


def _shifted(scene, oid: str, delta: list[float]):
    """The scene, one version on, with object ``oid`` translated by ``delta`` (m, scene frame)."""
    o = scene.objects[oid]
    moved = SceneObject(o.id, o.mesh, RigidTransform(o.pose.rotation, o.pose.translation + np.array(delta)),
                        o.is_obstacle)
    return type(scene)({**scene.objects, oid: moved}, scene.frame_id, scene.version + 1)


def ycb_dense() -> list[dict]:
    scene = _scene_or_skip("ycb_dense")
    if scene is None:
        return []
    ees = load_end_effectors(list(EE_FILES.values()))
    cache = ClusteringCache()
    t0 = time.perf_counter()
    cold = analyze(scene, ees, cache=cache)
    t_cold = time.perf_counter() - t0
    moved_id = sorted(scene.targets)[3]
    scene2 = _shifted(scene, moved_id, [0.01, 0.0, 0.0])
    t0 = time.perf_counter()
    inc = analyze(scene2, ees, previous=cold, cache=cache)
    t_inc = time.perf_counter() - t0
    tris = int(sum(x.mesh.face_count for x in scene.objects.values()))
    surfaces = int(sum(r.surface_count for r in cold.objects.values()))
    return [
        {"name": "ycb_dense_cold", "triangles": tris, "surfaces": surfaces, "time_s": t_cold,
         "stages_s": dict(cold.timings), "objects": len(scene.objects)},
        {"name": "ycb_dense_one_moved", "triangles": tris, "surfaces": surfaces, "time_s": t_inc,
         "stages_s": dict(inc.timings), "moved": moved_id, "recomputed": sorted(inc.recomputed)},
    ]


def neighbour_cut() -> list[dict]:
    """Default scene, both end-effectors: the cracker box slides 5 mm along the spacer block that cuts its +x face,
    so its own cut moves with it and it is solved again (incremental), against a cold run of the same scene."""
    scene = _scene_or_skip("default_tabletop")
    if scene is None:
        return []
    ees = load_end_effectors(list(EE_FILES.values()))
    cache = ClusteringCache()
    first = analyze(scene, ees, cache=cache)
    scene2 = _shifted(scene, "cracker_box", [0.0, 0.005, 0.0])
    t0 = time.perf_counter()
    inc = analyze(scene2, ees, previous=first, cache=cache)
    t_inc = time.perf_counter() - t0
    t0 = time.perf_counter()
    analyze(scene2, ees, cache=cache)
    t_cold = time.perf_counter() - t0
    return [{"name": "default_cracker_box_slid_along_its_cut", "time_s": t_inc, "cold_same_scene_s": t_cold,
             "stages_s": dict(inc.timings), "resolved": sorted(inc.resolved)}]


def scaling_point(level: int) -> dict:
    """One scaling measurement (run in its own process): two boxes subdivided ``level`` times on a table."""
    import trimesh

    from gra_ros.core.mesh import mesh_from_arrays
    from gra_ros.core.scene import SceneSnapshot

    def box(ext, level):
        m = trimesh.creation.box(extents=ext)
        for _ in range(level):
            m = m.subdivide()
        return mesh_from_arrays(m.vertices, m.faces)

    warm_up()
    a, b = box([0.06, 0.06, 0.1], level), box([0.05, 0.07, 0.08], level)
    scene = SceneSnapshot.of([
        SceneObject("table", primitive_mesh({"box": [1.0, 1.0, 0.05]}), RigidTransform(np.eye(3), [0, 0, -0.025]),
                    True),
        SceneObject("a", a, RigidTransform(np.eye(3), [0, 0, 0.05])),
        SceneObject("b", b, RigidTransform(np.eye(3), [0.0605, 0, 0.04])),
    ])
    ees = load_end_effectors([EE_FILES["parallel_gripper"]])
    t0 = time.perf_counter()
    result = analyze(scene, ees, cache=ClusteringCache())
    elapsed = time.perf_counter() - t0
    return {"triangles": int(a.face_count + b.face_count + 12), "time_s": elapsed,
            "peak_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "stages_s": dict(result.timings)}


def scaling(levels: list[int]) -> list[dict]:
    rows = []
    for level in levels:
        out = subprocess.run([sys.executable, __file__, "--scaling-point", str(level)], capture_output=True,
                             text=True, timeout=3600)
        if out.returncode != 0:
            print(out.stderr, file=sys.stderr)
            continue
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    base = rows[0]["time_s"] / rows[0]["triangles"] if rows else 1.0
    for r in rows:
        r["time_per_triangle_us"] = r["time_s"] / r["triangles"] * 1e6
        r["per_triangle_vs_smallest"] = (r["time_s"] / r["triangles"]) / base
    return rows


# -- cold and structural-change paths (issue 12): each point in a fresh process (cold caches, its own peak RSS)

COLD_GOALS = {  # key in the JSON "cold" object -> goal (s or MiB) on this 2-core machine
    "default_scene_s": 3.0, "default_scene_warm_s": 1.0, "ycb_dense_s": 1.0, "coverage_400k_s": 4.0,
    "dense_boxes_50_s": None, "dense_boxes_100_s": None, "dense_boxes_170_s": 2.8,
    "new_object_unseen_s": 0.2, "new_object_known_s": 0.05, "recut_s": 0.2, "peak_rss_400k_mib": 800.0,
    "default_scene_new_arrangement_s": 3.0,  # a start on other places of the same meshes, after default_scene
    "new_object_catalogued_s": 0.2,  # a new object whose mesh precompute stored (the unseen mesh's goal)
}


def _default_scene():
    return load_scene(ROOT / "config" / "scenes" / "default_tabletop.yaml")


def new_arrangement(scene):
    """The scene's movable objects each turned 40 deg about the vertical in place and moved (2, -1) cm: other
    neighbours' cuts on every mesh (the cracker box and the spacer block still touch)."""
    turn = rpy_to_matrix(0.0, 0.0, np.deg2rad(40.0))
    objects = {oid: o if o.is_obstacle else SceneObject(oid, o.mesh, RigidTransform(
        turn @ o.pose.rotation, o.pose.translation + np.array([0.02, -0.01, 0.0]))) for oid, o in scene.objects.items()}
    return type(scene)(objects, scene.frame_id, 0)


def coverage_scene():
    """Every YCB mesh of ../shared/meshes in its most probable resting pose, and the largest six in their second
    too (25 objects), each alone on one large table: 0.45 m apart, no neighbour within any contact width."""
    sys.path.insert(0, str(ROOT / "scripts"))
    from bench_coverage import resting_poses, ycb_meshes

    from gra_ros.core.scene import SceneSnapshot

    meshes = ycb_meshes([])
    if not meshes:
        return None
    placed = [(name, mesh, resting_poses(mesh, 1)[0][0]) for name, mesh in meshes.items()]
    largest = sorted(meshes, key=lambda n: -meshes[n].face_count)[:6]
    placed += [(f"{name}_2", meshes[name], poses[1][0]) for name in largest
               if len(poses := resting_poses(meshes[name], 2)) > 1]
    side = int(np.ceil(np.sqrt(len(placed))))
    objects = [SceneObject("table", primitive_mesh({"box": [side * 0.45 + 0.4] * 2 + [0.04]}),
                           RigidTransform(np.eye(3), [0.0, 0.0, -0.02]), True)]
    for k, (oid, mesh, pose) in enumerate(placed):
        xy = (np.array([k % side, k // side]) - (side - 1) / 2) * 0.45
        objects.append(SceneObject(oid, mesh, RigidTransform(np.eye(3), [xy[0], xy[1], 0.0]).compose(pose)))
    return SceneSnapshot.of(objects)


def dense_boxes_scene(count: int):
    """A DVD-sized box (0.136 x 0.016 x 0.192 m, standing) with ``count`` small boxes (2-6 cm, seeded) around it in
    rings of 7 cm cells, gaps of 0-4 mm: the first ring touches the DVD or lies within the contact width."""
    from gra_ros.core.scene import SceneSnapshot

    rng = np.random.default_rng(7)
    objects = [SceneObject("table", primitive_mesh({"box": [3.0, 3.0, 0.04]}),
                           RigidTransform(np.eye(3), [0.0, 0.0, -0.02]), True),
               SceneObject("dvd", primitive_mesh({"box": [0.136, 0.016, 0.192]}),
                           RigidTransform(np.eye(3), [0.0, 0.0, 0.096]))]
    cells = [(i, j) for ring in range(1, 40) for i in range(-ring, ring + 1) for j in range(-ring, ring + 1)
             if max(abs(i), abs(j)) == ring]
    for k, (i, j) in enumerate(cells[:count]):
        size = rng.uniform(0.02, 0.06, 3)
        gap = rng.uniform(0.0, 0.004)
        x = np.sign(i) * (0.068 + gap + size[0] / 2 + (abs(i) - 1) * 0.07) if i else 0.0
        y = np.sign(j) * (0.008 + gap + size[1] / 2 + (abs(j) - 1) * 0.07) if j else 0.0
        if i == 0:
            x = rng.uniform(-0.03, 0.03)
        objects.append(SceneObject(f"box{k}", primitive_mesh({"box": size.tolist()}),
                                   RigidTransform(np.eye(3), [x, y, size[2] / 2])))
    return SceneSnapshot.of(objects)


def _added(scene, oid: str, mesh, xy):
    """The scene, one version on, with ``mesh`` standing on the table at ``xy`` as object ``oid``."""
    pose = RigidTransform(np.eye(3), [xy[0], xy[1], float(scene.objects["table"].bounds[1, 2] - mesh.bounds[0, 2])])
    return type(scene)({**scene.objects, oid: SceneObject(oid, mesh, pose)}, scene.frame_id, scene.version + 1)


def cold_point(name: str, disk_dir: str | None, processes: int) -> dict:
    """One cold measurement (run in its own process), both end-effectors, every movable object; ``processes``
    workers (as the node's ``analysis_processes``), started before the clock starts (the node starts them once)."""
    from gra_ros.core.mesh import mesh_from_arrays
    from gra_ros.core.parallel import AnalysisPool, warm_up_pool
    from gra_ros.core.store import DiskStore

    warm_up()
    pool = AnalysisPool(processes)
    warm_up_pool(pool)
    ees = load_end_effectors(list(EE_FILES.values()))
    disk = DiskStore(disk_dir, 4 << 30) if disk_dir else None
    scenes = {"default_scene": _default_scene, "ycb_dense": lambda: _scene_or_skip("ycb_dense"),
              "coverage_400k": coverage_scene}
    scenes |= {f"dense_boxes_{n}": (lambda n=n: dense_boxes_scene(n)) for n in (50, 100, 170)}
    scenes["default_scene_new_arrangement"] = lambda: new_arrangement(_default_scene())
    if name in scenes:
        scene = scenes[name]()
        if scene is None:
            return {"skipped": "meshes not available"}
        t0 = time.perf_counter()
        result = analyze(scene, ees, cache=ClusteringCache(), disk=disk, pool=pool)
        return {"time_s": time.perf_counter() - t0, "triangles": int(sum(o.mesh.face_count
                                                                         for o in scene.objects.values())),
                "objects": len(scene.objects), "subsurfaces": len(result.subsurfaces()),
                "stages_s": dict(result.timings), "disk_hits": disk.hits if disk else 0, "processes": processes,
                "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0}
    # structural changes of the analysed default scene: a new object (unseen / known mesh), a neighbour's re-cut
    scene, cache = _default_scene(), ClusteringCache()
    mug = scene.objects["mug"].mesh
    background = None
    if name == "new_object_catalogued":  # an unseen mesh that precompute stored (the records its job returns)
        import atexit
        import shutil
        import tempfile

        from gra_ros.core import records
        from gra_ros.core.analysis import GraParameters
        from gra_ros.core.parallel import Background, catalogue_job
        new = mesh_from_arrays(mug.vertices * 1.001, mug.faces)
        if disk is None:
            folder = tempfile.mkdtemp(prefix="gra_bench_catalogue_")
            atexit.register(shutil.rmtree, folder, True)
            disk = DiskStore(folder, 4 << 30)
        gra = GraParameters()
        for e in ees:
            skey = records.surfaces_key(new.content_hash, e.contact_radius, gra.clustering, e.line_contact_radius)
            mkey = records.mesh_solve_key(skey, e, gra.constraints, gra.pruning_tolerance)
            surfaces, self_pruned, solved = catalogue_job(new.vertices, new.faces, e, gra)
            disk.put(skey, "surfaces", surfaces)
            disk.put(records.self_pruned_key(skey, e.contact_width, gra.pruning_tolerance), "self_pruned",
                     self_pruned)
            disk.put(mkey, "mesh_solve", solved)
        import threading

        came_back = threading.Event()
        background = Background(pool, came_back.set)  # as the node: its workers read the stored mesh records
    first = analyze(scene, ees, cache=cache, disk=disk, pool=pool)
    if name == "new_object_catalogued":
        changed = _added(scene, "mug_2", new, (0.5, 0.3))
    elif name == "new_object_unseen":  # the mug's mesh 0.1 % larger: new content, same complexity
        changed = _added(scene, "mug_2", mesh_from_arrays(mug.vertices * 1.001, mug.faces), (0.5, 0.3))
    elif name == "new_object_known":  # a second instance of the mug
        changed = _added(scene, "mug_2", mug, (0.5, 0.3))
    elif name == "recut":  # the cracker box slides 5 mm along the spacer block that cuts its +x face
        changed = _shifted(scene, "cracker_box", [0.0, 0.005, 0.0])
    else:
        raise SystemExit(f"unknown cold point {name}")
    t0 = time.perf_counter()
    result = analyze(changed, ees, previous=first, cache=cache, disk=disk, pool=pool, background=background)
    while result.pending and background is not None:  # the node's runs: again when a job came back, until done
        if not came_back.wait(600):
            raise SystemExit(f"{name}: the background never came back: {sorted(result.pending)}")
        came_back.clear()
        result = analyze(changed, ees, previous=result, cache=cache, disk=disk, pool=pool, background=background)
    if result.pending:
        raise SystemExit(f"{name}: left to the background: {sorted(result.pending)}")
    return {"time_s": time.perf_counter() - t0, "stages_s": dict(result.timings),
            "recomputed": sorted(result.recomputed), "resolved": sorted(result.resolved)}


def _run_point(name: str, processes: int, disk_dir: str | None = None) -> dict | None:
    cmd = [sys.executable, __file__, "--cold-point", name, "--processes", str(processes)]
    cmd += ["--disk", disk_dir] if disk_dir else []
    out = subprocess.run(cmd, capture_output=True, text=True, timeout=3600)
    if out.returncode != 0:
        print(f"cold point {name} failed:\n{out.stderr[-2000:]}", file=sys.stderr)
        return None
    row = json.loads(out.stdout.strip().splitlines()[-1])
    return None if "skipped" in row else row


def cold_series(processes: int) -> tuple[dict, dict]:
    """The "cold" object of the JSON (key -> seconds or MiB) and the rows behind it."""
    import tempfile

    rows: dict[str, dict] = {}
    for name in ("default_scene", "ycb_dense", "coverage_400k", "dense_boxes_50", "dense_boxes_100",
                 "dense_boxes_170", "new_object_unseen", "new_object_known", "new_object_catalogued", "recut"):
        row = _run_point(name, processes)
        if row is not None:
            rows[name] = row
    with tempfile.TemporaryDirectory(prefix="gra_bench_disk_") as disk_dir:  # a restart on a known scene
        if _run_point("default_scene", processes, disk_dir) is not None:
            row = _run_point("default_scene", processes, disk_dir)
            if row is not None:
                rows["default_scene_warm"] = row
            row = _run_point("default_scene_new_arrangement", processes, disk_dir)  # the same meshes, other cuts
            if row is not None:
                rows["default_scene_new_arrangement"] = row
    cold = {f"{k}_s": r["time_s"] for k, r in rows.items()}
    if "coverage_400k" in rows:
        cold["peak_rss_400k_mib"] = rows["coverage_400k"]["peak_rss_mib"]
    return cold, rows


def print_cold(cold: dict, rows: dict) -> None:
    print("\nCold and structural-change paths (both end-effectors, own process each; goal on this machine; "
          f"{rows.get('default_scene', {}).get('processes', 0)} worker processes)")
    print(f"  {'key':24} {'ours':>9} {'goal':>7}  what")
    for key, goal in COLD_GOALS.items():
        if key not in cold:
            print(f"  {key:24} {'skipped':>9}")
            continue
        row = rows.get(key.removesuffix("_s").removesuffix("_mib").replace("peak_rss_400k", "coverage_400k"), {})
        what = (f"{row.get('objects', '')} objects, {row.get('triangles', '')} triangles" if "objects" in row
                else f"solved again: {', '.join(row.get('resolved', []))}")
        if key.startswith("peak_rss"):
            what = "peak RSS of the coverage_400k process"
        goal_text = "-" if goal is None else f"{goal:g}"
        unit = "MiB" if key.endswith("_mib") else "s"
        print(f"  {key:24} {cold[key]:>8.2f}{unit[0] if unit == 's' else ''} {goal_text:>7}  {what}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", help="write the results here")
    parser.add_argument("--quick", action="store_true", help="one repeat, scaling up to ~100k triangles")
    parser.add_argument("--cold-only", action="store_true", help="only the cold and structural-change series")
    parser.add_argument("--scaling-point", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--processes", type=int, default=2,
                        help="worker processes of the cold series (the node's analysis_processes; 0 = none)")
    parser.add_argument("--cold-point", help=argparse.SUPPRESS)
    parser.add_argument("--disk", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.scaling_point is not None:
        print(json.dumps(scaling_point(args.scaling_point)))
        return 0
    if args.cold_point is not None:
        print(json.dumps(cold_point(args.cold_point, args.disk, args.processes)))
        return 0
    if args.cold_only:
        cold, rows = cold_series(args.processes)
        print_cold(cold, rows)
        if args.json:
            Path(args.json).parent.mkdir(parents=True, exist_ok=True)
            Path(args.json).write_text(json.dumps({"cold": cold, "cold_rows": rows}, indent=2))
            print(f"\nwrote {args.json}")
        return 0
    warm_up()
    scenes = table_one(1 if args.quick else 3)
    print(f"\nTable I (paper CT on a Xeon E5-1650; ours on this machine, cold, median of {1 if args.quick else 3})")
    print(f"{'id':5} {'scene':24} {'goal s/t':>10} {'paper':>9} {'scene s/t':>11} {'paper':>10} "
          f"{'subsurf':>7} {'ours s':>8} {'warm s':>7} {'paper s':>8} {'paper/ours':>10}")
    for r in scenes:
        print(f"{r['id']:5} {r['name']:24} {r['goal_surfaces']:>4}/{r['goal_triangles']:<5} "
              f"{r['paper_goal'][0]:>3}/{r['paper_goal'][1]:<5} {r['surfaces']:>4}/{r['triangles']:<6} "
              f"{r['paper_scene'][0]:>4}/{r['paper_scene'][1]:<5} {r['graspable_subsurfaces']:>7} "
              f"{r['time_s']:>8.3f} {r['warm_time_s']:>7.3f} {r['paper_time_s']:>8.3f} "
              f"{r['paper_time_s'] / r['time_s']:>9.1f}x")
    dense = ycb_dense()
    scenes += dense
    if dense:
        print("\nYCB dense scene (both end-effectors, all objects)")
        for r in dense:
            print(f"  {r['name']:22} {r['triangles']:>7} triangles {r['surfaces']:>5} surfaces  {r['time_s']:.3f} s  "
                  + " ".join(f"{k}={v:.3f}" for k, v in r["stages_s"].items()))
    cut = neighbour_cut()
    scenes += cut
    for r in cut:
        print(f"\nDefault scene, {r['name']} (solved again: {', '.join(r['resolved'])}): {r['time_s']:.3f} s "
              f"incremental vs {r['cold_same_scene_s']:.3f} s cold ({r['cold_same_scene_s'] / r['time_s']:.1f}x)")
    levels = [3, 5, 6, 7] if args.quick else [3, 4, 5, 6, 7, 8]
    series = scaling(levels)
    print("\nScaling (two subdivided boxes on a table, parallel gripper, cold, own process)")
    print(f"  {'triangles':>10} {'time s':>9} {'us/tri':>8} {'vs smallest':>11} {'peak MiB':>9}")
    for r in series:
        print(f"  {r['triangles']:>10} {r['time_s']:>9.3f} {r['time_per_triangle_us']:>8.2f} "
              f"{r['per_triangle_vs_smallest']:>10.2f}x {r['peak_mib']:>9.0f}")
    cold, cold_rows = cold_series(args.processes)
    print_cold(cold, cold_rows)
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"scenes": scenes, "scaling": series, "cold": cold,
                                               "cold_rows": cold_rows}, indent=2))
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
