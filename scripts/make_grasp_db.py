#!/usr/bin/env python3
"""Write grasp databases for the benchmark goal objects (paper Sec. V-B): one JSON file per object x end-effector.

    python scripts/make_grasp_db.py [--out out/grasp_db] [--min-grasps 300]

Grasps are generated on the object alone, floating (no table, no clutter), from its graspable subsurfaces, in
batches until the database holds ``--min-grasps`` grasps, then shuffled: like an offline GraspIt-style database,
which is built per object and end-effector and knows nothing of the table or the clutter it will meet (grasps
from below included). Format (v1):

    {"format": "gra_ros grasp database v1", "object": "<goal id>", "end_effector": "<name>", "frame": "object",
     "generated": {"context": "object alone", "samples": n, "seed": s},
     "grasps": [{"mode": "<grasp mode>", "position": [x, y, z], "orientation": [x, y, z, w],
                 "aperture": m, "contacts": [[x, y, z], ...], "score": s}, ...]}

Poses and contacts are in the object's frame (metres); the service takes the same grasps as candidate_grasps.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gra_ros.core.analysis import analyze  # noqa: E402
from gra_ros.core.collision import SceneCollisionChecker  # noqa: E402
from gra_ros.core.grasps import Grasp, generate_grasps  # noqa: E402
from gra_ros.core.mcg import load_end_effectors  # noqa: E402
from gra_ros.core.scene import SceneSnapshot  # noqa: E402
from gra_ros.core.scene_files import load_scene  # noqa: E402
from gra_ros.core.transforms import RigidTransform  # noqa: E402

SHARED = ROOT.parent / "shared" / "meshes"


def grasp_to_json(g: Grasp) -> dict:
    return {"mode": g.grasp_mode, "position": g.pose.translation.tolist(), "orientation": g.pose.quaternion.tolist(),
            "aperture": g.aperture, "contacts": g.contacts.tolist(), "score": g.score}


def grasp_from_json(d: dict, end_effector: str) -> Grasp:
    return Grasp(end_effector, d["mode"], RigidTransform.from_pose(d["position"], d["orientation"]),
                 float(d["aperture"]), np.array(d["contacts"], dtype=np.float64).reshape(-1, 3), float(d["score"]))


def generated_context(path: Path) -> str | None:
    """What a database file says it was generated against (None for files from before that was recorded)."""
    return json.loads(path.read_text()).get("generated", {}).get("context")


def load_database(path: Path) -> tuple[str, list[Grasp]]:
    doc = json.loads(path.read_text())
    if doc.get("format") != "gra_ros grasp database v1" or doc.get("frame") != "object":
        raise ValueError(f"{path}: not a gra_ros grasp database v1 in the object frame")
    return doc["end_effector"], [grasp_from_json(g, doc["end_effector"]) for g in doc["grasps"]]


GENERATED = "object alone"  # what the databases are generated against; the benchmark regenerates others


def make(goal_scene: Path, out_dir: Path, min_grasps: int = 300, batch: int = 3000, max_batches: int = 30,
         seed: int = 0) -> Path:
    """Write ``<goal>__<end effector>.json``: batches of ``batch`` samples until ``min_grasps`` grasps."""
    meta = yaml.safe_load(goal_scene.read_text())["benchmark"]
    scene = load_scene(goal_scene, [SHARED])
    alone = SceneSnapshot.of([scene.objects[meta["goal"]]])
    effector = load_end_effectors([ROOT / "config" / "end_effectors" / f"{meta['end_effector']}.yaml"])[0]
    result = analyze(alone, [effector]).result(effector.name, meta["goal"])
    target = alone.objects[meta["goal"]]
    checker = SceneCollisionChecker(alone)
    inv = target.pose.inverse()
    grasps: list[Grasp] = []
    batches = 0
    while len(grasps) < min_grasps and batches < max_batches:
        run = generate_grasps(result, target, effector, checker, batch, np.deg2rad(15),
                              np.random.default_rng(seed + batches))
        grasps += [Grasp(g.end_effector, g.grasp_mode, inv.compose(g.pose), g.aperture, inv.apply(g.contacts),
                         g.score) for g in run.grasps]
        batches += 1
    order = np.random.default_rng(seed + 10_000).permutation(len(grasps))
    doc = {"format": "gra_ros grasp database v1", "object": meta["goal"], "end_effector": effector.name,
           "frame": "object", "generated": {"context": GENERATED, "samples": batches * batch, "seed": seed},
           "grasps": [grasp_to_json(grasps[i]) for i in order]}
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"{meta['goal']}__{effector.name}.json"
    path.write_text(json.dumps(doc))
    return path


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", default=str(ROOT / "out" / "grasp_db"))
    parser.add_argument("--min-grasps", type=int, default=300)
    args = parser.parse_args()
    for scene in sorted((ROOT / "config" / "scenes").glob("paper_sparse_*.yaml")):
        path = make(scene, Path(args.out), args.min_grasps)
        print(f"{path}: {len(json.loads(path.read_text())['grasps'])} grasps")
    return 0


if __name__ == "__main__":
    sys.exit(main())
