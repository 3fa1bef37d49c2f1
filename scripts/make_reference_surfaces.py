#!/usr/bin/env python3
"""Write test/data/reference_surfaces.json: per scene, end-effector, object and grasp mode, the number of graspable
subsurfaces and their area, computed in one process (no workers, no persistent cache).

    scripts/make_reference_surfaces.py   # after a deliberate change of the analysis; say why in the commit

test_core_reference.py compares the analysis as the node runs it (worker processes, the persistent cache) with
these numbers: counts equal, areas within 0.5 %.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from gra_ros.core.analysis import analyze  # noqa: E402
from gra_ros.core.clustering import ClusteringCache  # noqa: E402
from gra_ros.core.mcg import load_end_effectors  # noqa: E402
from gra_ros.core.scene_files import load_scene  # noqa: E402

SCENES = ["default_tabletop", "paper_dense_dvd", "ycb_dense"]  # ycb_dense needs ../shared/meshes
SHARED = ROOT.parent / "shared" / "meshes"


def summary(result) -> dict:
    """{end-effector: {object: {mode: [count, area m^2]}}}."""
    out: dict = defaultdict(lambda: defaultdict(lambda: defaultdict(lambda: [0, 0.0])))
    for s in result.subsurfaces():
        entry = out[s.end_effector][s.object_id][s.grasp_mode]
        entry[0] += 1
        entry[1] += s.area
    return json.loads(json.dumps(out))


def main() -> int:
    ees = load_end_effectors(sorted((ROOT / "config" / "end_effectors").glob("*.yaml")))
    data = {}
    for name in SCENES:
        scene = load_scene(ROOT / "config" / "scenes" / f"{name}.yaml", [SHARED])
        data[name] = summary(analyze(scene, ees, cache=ClusteringCache()))
        print(name, sum(c for ee in data[name].values() for o in ee.values() for c, _ in o.values()), "subsurfaces")
    path = ROOT / "test" / "data" / "reference_surfaces.json"
    path.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n")
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
