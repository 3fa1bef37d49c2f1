#!/usr/bin/env python3
"""Grasp coverage on everyday objects (a benchmark, not a test): can each end-effector grasp each YCB object?

    scripts/bench_coverage [--json PATH] [--objects marker,spoon] [--no-rand] [--no-clutter]

The suite is generated from ../shared/meshes (a mesh that is absent is skipped): every YCB object there in its two
most probable resting poses (trimesh ``compute_stable_poses``), each alone on a large table, plus one cluttered
arrangement of the same objects, each in its most probable pose, in rows with neighbours 1 mm apart. Per object
pose and end-effector: graspable subsurfaces, feasible (some collision-free grasp among N = 500 configurations,
what ``select_end_effector`` does), the valid grasps found, the time (GRA of the object cold + generation), and a
reference where MCG finds nothing: RAND with 60x the budget (30 000 configurations, stopped at its first valid
grasp) -- where RAND finds one and MCG none, MCG is incomplete there (``rand60_feasible`` is null where MCG is
feasible: it cannot be incomplete there). ``narrowest_width_m`` (the object's narrowest width across the table,
its hull's smallest caliper) against ``opening_m`` (the end-effector's widest MCG edge) says where a grasp is
expected: the summary lists the end-effectors that open wider than the object and still find nothing, and of
those the ones RAND x60 finds nothing on either (blocked there: in clutter, neighbours 1 mm away).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gra_ros.core.analysis import analyze  # noqa: E402
from gra_ros.core.clustering import ClusteringCache  # noqa: E402
from gra_ros.core.collision import SceneCollisionChecker  # noqa: E402
from gra_ros.core.grasps import random_grasps  # noqa: E402
from gra_ros.core.mcg import EndEffector, load_end_effectors  # noqa: E402
from gra_ros.core.mesh import TriangleMesh, load_mesh  # noqa: E402
from gra_ros.core.scene import SceneObject, SceneSnapshot  # noqa: E402
from gra_ros.core.scene_files import primitive_mesh  # noqa: E402
from gra_ros.core.selection import select_end_effector  # noqa: E402
from gra_ros.core.transforms import RigidTransform  # noqa: E402

SHARED = ROOT.parent / "shared" / "meshes"
EE_FILES = [ROOT / "config" / "end_effectors" / f"{n}.yaml" for n in ("parallel_gripper", "reflex_hand")]
SAMPLES = 500
RAND_FACTOR = 60
CLUTTER_GAP = 0.001  # m between neighbouring objects' bounding boxes in the cluttered arrangement


def _table() -> SceneObject:
    """A 1.6 x 1.6 x 0.04 m table top with its upper face at z = 0 (a static obstacle)."""
    mesh = primitive_mesh({"box": [1.6, 1.6, 0.04]})
    return SceneObject("table", mesh, RigidTransform(np.eye(3), [0.0, 0.0, -0.02]), is_obstacle=True)


def resting_poses(mesh: TriangleMesh, count: int = 2) -> list[tuple[RigidTransform, float]]:
    """The ``count`` most probable resting poses on z = 0 (trimesh, quasi-static), centred on the origin in x, y,
    with their probabilities."""
    import trimesh

    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    transforms, probs = trimesh.poses.compute_stable_poses(tm)
    out = []
    for t, p in list(zip(transforms, probs, strict=True))[:count]:
        pose = RigidTransform(t[:3, :3], t[:3, 3])
        lo, hi = mesh.transformed(pose).bounds
        shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
        out.append((RigidTransform(pose.rotation, pose.translation + shift), float(p)))
    return out


def ycb_meshes(only: list[str]) -> dict[str, TriangleMesh]:
    found = {}
    for path in sorted(SHARED.glob("ycb_*.obj")):
        name = path.stem.split("_", 2)[2]  # ycb_040_large_marker -> large_marker
        if not only or any(o in name for o in only):
            found[name] = load_mesh(path)
    return found


def clutter(meshes: dict[str, TriangleMesh], poses: dict[str, RigidTransform]) -> SceneSnapshot:
    """All objects in their most probable pose, packed in rows of ~0.5 m with 1 mm between bounding boxes."""
    objects, x, y, row_depth = [_table()], 0.0, 0.0, 0.0
    for name, mesh in meshes.items():
        lo, hi = mesh.transformed(poses[name]).bounds
        size = hi - lo
        if x > 0 and x + size[0] > 0.5:
            x, y, row_depth = 0.0, y + row_depth + CLUTTER_GAP, 0.0
        offset = np.array([x - lo[0] - 0.25, y - lo[1] - 0.25, -lo[2]])
        objects.append(SceneObject(name, mesh, RigidTransform(np.eye(3), offset).compose(poses[name])))
        x += size[0] + CLUTTER_GAP
        row_depth = max(row_depth, size[1])
    return SceneSnapshot.of(objects)


def narrowest_width(obj: SceneObject) -> float:
    """The object's narrowest width across the table (m): the smallest caliper width of its convex hull seen from
    above. No horizontal pinch can be narrower, so a hand opening wider than this may find one (a bound, not a
    promise: a mug's rim is narrower than its hull)."""
    import shapely

    xy = obj.mesh.transformed(obj.pose).vertices[:, :2]
    ring = np.asarray(shapely.MultiPoint(xy).convex_hull.exterior.coords)[:-1]

    # for each hull edge, how far the hull reaches from its line; the smallest is the caliper width
    edges = np.roll(ring, -1, axis=0) - ring
    normals = np.stack([-edges[:, 1], edges[:, 0]], axis=1) / np.linalg.norm(edges, axis=1, keepdims=True)
    reach = np.abs((ring[None, :, :] - ring[:, None, :]) @ normals[..., None])[..., 0]
    return float(reach.max(axis=1).min())


def widest_opening(effector: EndEffector) -> float:
    """The widest any two contacts of the end-effector get apart (m): its modes' largest distance edge."""
    return max(m.aperture_range[1] for m in effector.modes)


def evaluate(scene: SceneSnapshot, target: str, effectors: tuple[EndEffector, ...], rand: bool,
             pose_label: str) -> list[dict]:
    """One row per end-effector for ``target`` in ``scene``: GRA cold, selection with N grasps, RAND x60."""
    checker = SceneCollisionChecker(scene)
    width = narrowest_width(scene.objects[target])
    rows = []
    for effector in effectors:
        t0 = time.perf_counter()
        analysis = analyze(scene, [effector], targets=[target], cache=ClusteringCache())
        selection = select_end_effector(scene, analysis, target, [effector], n_samples=SAMPLES, checker=checker)
        elapsed = time.perf_counter() - t0
        report = selection.reports[0]
        rand60 = None  # not run where MCG is feasible: only an infeasible MCG can be incomplete
        if rand and not report.feasible:
            run = random_grasps(scene.objects[target], effector, checker, RAND_FACTOR * SAMPLES,
                                np.random.default_rng(1), stop_at_first=True)
            rand60 = bool(run.grasps)
        rows.append({
            "object": target, "pose": pose_label, "end_effector": effector.name,
            "subsurfaces": report.surface_count, "feasible": report.feasible,
            "valid_grasps": report.valid_grasp_count, "time_s": round(elapsed, 3), "rand60_feasible": rand60,
            "reason": report.reason, "narrowest_width_m": round(width, 4), "opening_m": widest_opening(effector),
        })
    return rows


def _label(row: dict) -> str:
    """A row's object/pose/end-effector, as the summary lists rows."""
    return f"{row['object']}/{row['pose']}/{row['end_effector']}"


def summary(rows: list[dict]) -> dict:
    """Counts over object poses (alone) and over the cluttered arrangement."""
    out = {}
    for series in ("alone", "clutter"):
        mine = [r for r in rows if r["pose"].startswith("clutter") == (series == "clutter")]
        poses = sorted({(r["object"], r["pose"]) for r in mine})
        if not poses:
            continue
        feasible = {(r["object"], r["pose"]) for r in mine if r["feasible"]}
        by_ee = {ee: sum(1 for r in mine if r["end_effector"] == ee and r["feasible"])
                 for ee in sorted({r["end_effector"] for r in mine})}
        incomplete = [_label(r) for r in mine if r["rand60_feasible"] and not r["feasible"]]
        # the end-effector opens wider than the object's narrowest width (and, in ``fits``, still finds nothing)
        opening_wider = [r for r in mine if r["narrowest_width_m"] <= r["opening_m"]]
        unfit = [r for r in opening_wider if not r["feasible"]]
        # of those, the ones RAND x60 finds nothing on either: blocked (neighbours 1 mm away, the table, the
        # object's own shape), not missed by MCG (empty without the RAND column: not checked)
        fits = [_label(r) for r in unfit]
        blocked = [_label(r) for r in unfit if r["rand60_feasible"] is False]
        fitting = {(r["object"], r["pose"]) for r in opening_wider}
        out[series] = {"object_poses": len(poses), "some_end_effector_feasible": len(feasible),
                       "object_poses_fitting_some_opening": len(fitting),
                       "some_end_effector_feasible_where_it_fits": len(fitting & feasible),
                       "feasible_by_end_effector": by_ee, "mcg_infeasible_where_rand60_feasible": incomplete,
                       "infeasible_where_the_object_fits_the_opening": fits,
                       "infeasible_where_it_fits_and_rand60_finds_none": blocked,
                       "time_s_total": round(sum(r["time_s"] for r in mine), 2)}
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json")
    parser.add_argument("--objects", default="", help="comma-separated name fragments (default: every YCB mesh)")
    parser.add_argument("--no-rand", action="store_true", help="skip the RAND x60 reference column")
    parser.add_argument("--no-clutter", action="store_true", help="skip the cluttered arrangement")
    args = parser.parse_args()
    meshes = ycb_meshes([o for o in args.objects.split(",") if o])
    if not meshes:
        print(f"no YCB meshes in {SHARED}: nothing to measure", file=sys.stderr)
        return 0
    effectors = load_end_effectors(EE_FILES)
    analyze(SceneSnapshot.of([_table()]), effectors)  # JIT warm-up
    rows: list[dict] = []
    print(f"{'object':22} {'pose':8} {'end-effector':17} {'subsurf':>7} {'feasible':>8} {'valid':>5} "
          f"{'time s':>6} {'rand60':>6}")
    first_pose: dict[str, RigidTransform] = {}

    def show(new: list[dict]) -> None:
        for r in new:
            rand = "-" if r["rand60_feasible"] is None else str(r["rand60_feasible"])
            print(f"{r['object']:22} {r['pose']:8} {r['end_effector']:17} {r['subsurfaces']:>7} "
                  f"{r['feasible']!s:>8} {r['valid_grasps']:>5} {r['time_s']:>6.2f} {rand:>6}", flush=True)
        rows.extend(new)

    for name, mesh in meshes.items():
        for k, (pose, _) in enumerate(resting_poses(mesh)):
            first_pose.setdefault(name, pose)
            scene = SceneSnapshot.of([_table(), SceneObject(name, mesh, pose)])
            show(evaluate(scene, name, effectors, not args.no_rand, f"stable{k}"))
    if not args.no_clutter and len(meshes) > 1:
        scene = clutter(meshes, first_pose)
        for name in meshes:
            show(evaluate(scene, name, effectors, not args.no_rand, "clutter"))
    infeasible = [r for r in rows if not r["feasible"]]
    if infeasible:
        print("\nwhy the infeasible rows are infeasible:")
        for r in infeasible:
            print(f"  {_label(r)}: {r['reason']}")
    result = {"rows": rows, "summary": summary(rows), "samples": SAMPLES, "rand_factor": RAND_FACTOR}
    print("\nsummary:", json.dumps(result["summary"], indent=2))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
