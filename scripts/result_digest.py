#!/usr/bin/env python3
"""Digest every graspable subsurface of some scenes, to show that a change left the results alone (or where not).

    scripts/result_digest [--against CHECKOUT] [--json PATH] [SCENE ...]

A SCENE is a file in config/scenes (``paper_dense_bear.yaml``), ``default`` (the embedded default scene),
``coverage`` (25 YCB objects alone, bench_gra's 400k-triangle scene) or ``boxesN`` (N boxes around a DVD); the
default list is the default scene, YCB dense and every Table I / II scene. Each scene is analysed cold for both
end-effectors and digested: the sorted rows (end-effector, object, mode, assignment, contact, repr(area), region
WKB) of its subsurfaces, so equal digests are equal results bit for bit. ``--against`` runs the same scenes with
another checkout's code (a ``git worktree``; its ``scripts/bench_gra.py`` supplies the scenes) in a process of its
own and prints both side by side; the exit status is 1 when a digest differs.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import runpy
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def default_scenes(root: Path) -> list[str]:
    papers = sorted(p.name for p in (root / "config" / "scenes").glob("paper_*.yaml"))
    return ["default", "ycb_dense.yaml", *papers]


def digest_scenes(root: Path, names: list[str]) -> dict[str, dict]:
    """Per scene: its subsurface count, digest and cold analysis time, computed with ``root``'s code."""
    bench = runpy.run_path(str(root / "scripts" / "bench_gra.py"), run_name="bench")  # puts root on sys.path
    bench["warm_up"]()
    print(f"  gra_ros from {sys.modules['gra_ros'].__file__}", file=sys.stderr, flush=True)
    effectors = bench["load_end_effectors"](list(bench["EE_FILES"].values()))
    out = {}
    for name in names:
        if name == "default":
            scene = bench["_default_scene"]()
        elif name == "coverage":
            scene = bench["coverage_scene"]()
        elif name.startswith("boxes"):
            scene = bench["dense_boxes_scene"](int(name[5:]))
        else:
            scene = bench["load_scene"](root / "config" / "scenes" / name, [bench["SHARED"]])
        start = time.perf_counter()
        result = bench["analyze"](scene, effectors, cache=bench["ClusteringCache"]())
        took = time.perf_counter() - start
        rows = sorted((s.end_effector, s.object_id, s.grasp_mode, str(s.assignment_id), s.contact_index,
                       repr(s.area), s.region.wkb_hex) for s in result.subsurfaces())
        out[name] = {"subsurfaces": len(rows), "digest": hashlib.sha256(repr(rows).encode()).hexdigest()[:16],
                     "time_s": round(took, 3)}
        print(f"  {name:30} {len(rows):6} {out[name]['digest']}  {took:6.2f} s", file=sys.stderr, flush=True)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("scenes", nargs="*")
    parser.add_argument("--against", help="another checkout to compare with (its code, these scenes)")
    parser.add_argument("--json", help="write the digests here")
    parser.add_argument("--root", default=str(ROOT), help=argparse.SUPPRESS)  # the checkout whose code runs
    args = parser.parse_args()
    root = Path(args.root).resolve()
    names = args.scenes or default_scenes(ROOT)

    theirs = None
    if args.against:
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / "against.json"
            subprocess.run([sys.executable, __file__, "--root", args.against, "--json", str(path), *names],
                           check=True, env=dict(os.environ), stdout=subprocess.DEVNULL)
            theirs = json.loads(path.read_text())
    ours = digest_scenes(root, names)
    if args.json:
        Path(args.json).write_text(json.dumps(ours, indent=1))
    if theirs is None:
        for name, row in ours.items():
            print(f"{name:30} {row['subsurfaces']:6} {row['digest']}")
        return 0

    print(f"{'scene':30} {'subsurfaces':>11} {'this checkout':>17} {'against':>17}")
    differ = 0
    for name, row in ours.items():
        other = theirs.get(name, {})
        same = other.get("digest") == row["digest"]
        differ += not same
        print(f"{name:30} {row['subsurfaces']:5} / {other.get('subsurfaces', '-'):<5} {row['digest']:>17} "
              f"{other.get('digest', '-'):>17}  {'same' if same else 'DIFFERENT'}")
    print(f"{len(ours) - differ} of {len(ours)} scenes bit-identical")
    return 1 if differ else 0


if __name__ == "__main__":
    sys.exit(main())
