#!/usr/bin/env python3
"""Write config/scenes/paper_*.yaml: the twelve benchmarks of the paper's Table I, recreated.

Goal objects match the paper's goal-object complexity where a primitive can: DVD, Crayola and Cheez-It are 12-triangle
boxes (paper: 6 surfaces / 12 triangles), the duct tape a 256-triangle annulus (paper: 256), the paper towel roll a
124-triangle cylinder (paper: 124); the bear is the Bullet teddy bear (3192 triangles; the paper's had 604). Sparse
scenes add a table and one or two items; dense ones pack APC item hulls (../shared/meshes) and primitives around
the goal, some within the contact width (pruned), some just beyond it, to about the paper's scene triangle counts.
Table top at z = 0.
"""

from __future__ import annotations

from pathlib import Path

import fcl
import numpy as np
import yaml

from gra_ros.core.collision import mesh_bvh
from gra_ros.core.mesh import load_mesh
from gra_ros.core.scene_files import load_scene, primitive_mesh
from gra_ros.core.transforms import rpy_to_matrix

OUT = Path(__file__).resolve().parents[1] / "config" / "scenes"

GOALS = {
    # name: (gripper, primitive or mesh, pose z, paper (goal surfaces, goal tris, scene surfaces, scene tris, CT s))
    "dvd": ("parallel_gripper", {"primitive": {"box": [0.136, 0.016, 0.192]}}, 0.096),
    "crayola": ("parallel_gripper", {"primitive": {"box": [0.072, 0.028, 0.114]}}, 0.057),
    "tape": ("parallel_gripper", {"primitive": {"annulus": {"r_min": 0.038, "r_max": 0.0485, "height": 0.049,
                                                           "sections": 32}}}, 0.0245),
    "cheezit": ("reflex_hand", {"primitive": {"box": [0.072, 0.164, 0.213]}}, 0.1065),
    "towel": ("reflex_hand", {"primitive": {"cylinder": {"radius": 0.055, "height": 0.28, "sections": 31}}}, 0.14),
    "bear": ("reflex_hand", {"mesh": "bullet_teddy_bear.obj"}, 0.0),
}
PAPER = {  # Table I: goal surfaces/triangles, scene surfaces/triangles, CT (s)
    ("dvd", "sparse"): (6, 12, 58, 172, 1.95798), ("dvd", "dense"): (6, 12, 1049, 2276, 2.78367),
    ("crayola", "sparse"): (6, 12, 24, 48, 0.565691), ("crayola", "dense"): (6, 12, 1021, 2164, 1.7192),
    ("tape", "sparse"): (66, 256, 24, 48, 4.6155), ("tape", "dense"): (66, 256, 1028, 2179, 11.4858),
    ("cheezit", "sparse"): (6, 12, 30, 60, 1.5875), ("cheezit", "dense"): (6, 12, 1027, 2176, 4.63645),
    ("towel", "sparse"): (34, 124, 30, 60, 3.2792), ("towel", "dense"): (34, 124, 1033, 2188, 11.734),
    ("bear", "sparse"): (77, 604, 36, 72, 18.939), ("bear", "dense"): (77, 604, 1065, 2254, 30.4325),
}
IDS = {("dvd", "parallel_gripper"): "S0_P", ("crayola", "parallel_gripper"): "S1_P",
       ("tape", "parallel_gripper"): "S2_P", ("cheezit", "reflex_hand"): "S0_R", ("towel", "reflex_hand"): "S1_R",
       ("bear", "reflex_hand"): "S2_R"}

TABLE = {"id": "table", "primitive": {"box": [1.0, 0.8, 0.05]}, "obstacle": True,
         "pose": {"position": [0.0, 0.0, -0.025]}}


def sparse_clutter() -> list[dict]:
    return [
        {"id": "box_a", "primitive": {"box": [0.06, 0.06, 0.08]}, "pose": {"position": [0.25, 0.15, 0.04]}},
        {"id": "box_b", "primitive": {"box": [0.05, 0.08, 0.1]}, "pose": {"position": [-0.22, -0.18, 0.05],
                                                                       "rpy_deg": [0, 0, 30]}},
    ]


MESHES = Path(__file__).resolve().parents[2] / "shared" / "meshes"


def local_bounds(item: dict) -> np.ndarray:
    """(2, 3) bounds of an item's geometry after its rotation (before translation)."""
    if "mesh" in item:
        mesh = load_mesh(MESHES / item["mesh"])
    else:
        mesh = primitive_mesh(item["primitive"])
    rot = rpy_to_matrix(*np.deg2rad(item.get("rpy_deg", [0, 0, 0])))
    v = mesh.vertices @ rot.T
    return np.stack([v.min(axis=0), v.max(axis=0)])


def place(item: dict, goal: np.ndarray, side: str, gap: float, along: float = 0.0) -> dict:
    """Put ``item`` on the table beside the goal's bounds: its face ``gap`` m from the goal's ``side`` face."""
    b = local_bounds(item)
    centre = (b[0] + b[1]) / 2
    pos = np.array([along, along, 0.0]) - centre
    pos[2] = -b[0, 2]
    axis, sign = {"+x": (0, 1), "-x": (0, -1), "+y": (1, 1), "-y": (1, -1)}[side]
    other = 1 - axis
    pos[other] = along - centre[other]
    pos[axis] = (goal[1, axis] + gap - b[0, axis]) if sign > 0 else (goal[0, axis] - gap - b[1, axis])
    out = {k: v for k, v in item.items() if k != "rpy_deg"}
    out["pose"] = {"position": [round(float(x), 5) for x in pos]}
    if "rpy_deg" in item:
        out["pose"]["rpy_deg"] = item["rpy_deg"]
    return out


def world_bounds(item: dict) -> np.ndarray:
    return local_bounds({k: v for k, v in item.items() if k != "pose"} | {"rpy_deg": item["pose"].get("rpy_deg",
                                                                                                   [0, 0, 0])}) \
        + np.array(item["pose"]["position"])


def overlaps(a: np.ndarray, b: np.ndarray) -> bool:
    return bool(np.all(np.minimum(a[1], b[1]) > np.maximum(a[0], b[0]) + 1e-6))


def dense_clutter(goal: np.ndarray, taken: list[dict] | None = None) -> list[dict]:
    """Items packed around the goal's bounds: one within the contact width (prunes), others a finger apart; an
    item that would overlap one placed before it (or one of ``taken``, placed already) slides along the goal's side
    until it is clear. Returns ``taken`` followed by the items."""
    cyl = {"cylinder": {"radius": 0.033, "height": 0.12, "sections": 48}}
    plan = [
        ({"id": "tissue_box", "mesh": "arc2017_kleenex_tissue_box_hull.obj"}, "+x", 0.005, 0.0),
        ({"id": "dvd_case", "mesh": "arc2017_robots_dvd_case_hull.obj", "rpy_deg": [90, 0, 0]}, "-y", 0.03, -0.02),
        ({"id": "crayons", "mesh": "arc2017_crayola_crayons_box_hull.obj"}, "-x", 0.045, 0.03),
        ({"id": "tape_roll", "mesh": "arc2017_duct_tape_annulus.obj"}, "+y", 0.015, -0.03),
        ({"id": "can_1", "primitive": cyl}, "+y", 0.02, 0.09),
        ({"id": "can_2", "primitive": cyl}, "-x", 0.05, -0.1),
        ({"id": "block_1", "primitive": {"box": [0.05, 0.05, 0.15]}}, "-x", 0.04, 0.13),
        ({"id": "block_2", "primitive": {"box": [0.04, 0.12, 0.06]}}, "-y", 0.09, 0.17),
    ]
    items: list[dict] = list(taken or [])
    for item, side, gap, along in plan:
        step = -0.01 if along <= 0 else 0.01
        for _ in range(60):
            placed = place(item, goal, side, gap, along)
            if not any(overlaps(world_bounds(placed), world_bounds(o)) for o in items):
                break
            along += step
        else:
            raise SystemExit(f"no room for {item['id']}")
        items.append(placed)
    items += [
        {"id": "lid", "primitive": {"box": [0.12, 0.12, 0.01]}, "pose": {"position": [0.33, 0.27, 0.005]}},
        {"id": "bottle", "primitive": {"cylinder": {"radius": 0.035, "height": 0.22, "sections": 64}},
         "pose": {"position": [-0.33, 0.27, 0.11]}},
    ]
    return items


def occluders(goal_item: dict, goal: np.ndarray) -> list[dict]:
    """Neighbours touching the goal (paper Fig. 1: "severely occluded"): a 2 cm board 1 mm from its -y side over
    the lower 60 % of its height and 80 % of its width, one 3 mm from its -x side over 80 % of its height, and two
    4 cm blocks 2 mm from its +y side (the dense clutter adds one 5 mm from its +x face); all within every contact
    width. Boxes resting on the table, each slid towards the goal until its distance to the goal's mesh
    (python-fcl) is the gap: a scanned or curved goal is touched on its surface, not on its bounding box."""
    size = goal[1] - goal[0]
    height = size[2]
    boards = [
        (place({"id": "board_y", "primitive": {"box": [round(float(max(0.04, 0.8 * size[0])), 4), 0.02,
                                                       round(float(0.6 * height), 4)]}}, goal, "-y", 0.001), 1, 0.001),
        (place({"id": "board_x", "primitive": {"box": [0.02, round(float(max(0.03, 0.8 * size[1])), 4),
                                                       round(float(0.8 * height), 4)]}}, goal, "-x", 0.003), 0, 0.003),
    ]
    out = [slide_to_gap(goal_item, board, axis, gap) for board, axis, gap in boards]

    # two blocks on the +y side, 30 deg either side of +y, slid in until 2 mm from the goal's mesh (one that would
    # then intersect a board placed before is left out)
    for name, angle in (("block_a", 60.0), ("block_b", 120.0)):
        direction = np.array([np.cos(np.deg2rad(angle)), np.sin(np.deg2rad(angle))])
        block = {"id": name, "primitive": {"box": [0.04, 0.04, round(float(min(0.08, 0.5 * height)), 4)]}}
        far = float(np.linalg.norm(size[:2])) / 2 + 0.05
        block["pose"] = {"position": [round(float(far * direction[0]), 5), round(float(far * direction[1]), 5),
                                      round(float(min(0.08, 0.5 * height)) / 2, 5)]}
        block = slide_to_gap(goal_item, block, direction, 0.002)
        if not interpenetrating([goal_item, *out, block]):
            out.append(block)
    return out


def slide_to_gap(goal_item: dict, item: dict, axis: int | np.ndarray, gap: float) -> dict:
    """``item`` moved towards the goal (at the origin) along a scene axis (0 = x, 1 = y) or a horizontal
    direction (2,) pointing from the goal to the item, until its mesh distance to the goal is ``gap``
    (bisection on python-fcl distances, 0.1 mm)."""
    start = np.array(item["pose"]["position"], dtype=float)
    if isinstance(axis, int):
        towards = np.zeros(3)
        towards[axis] = -np.sign(start[axis])
    else:
        towards = -np.array([axis[0], axis[1], 0.0])

    def moved(offset: float) -> dict:
        position = [round(float(v), 5) for v in start + towards * offset]
        return {**item, "pose": {**item["pose"], "position": position}}

    # both meshes once; the item's pose is all that changes between queries
    scene = load_scene_from_dicts([goal_item, item])
    goal, placed = (fcl_object(scene.objects[k]) for k in (goal_item["id"], item["id"]))
    pose = scene.objects[item["id"]].pose

    def distance(offset: float) -> float:
        placed.setTransform(fcl.Transform(pose.rotation, np.array(moved(offset)["pose"]["position"], dtype=float)))
        return fcl.distance(goal, placed, fcl.DistanceRequest(), fcl.DistanceResult())

    hi = 0.0
    while distance(hi + 0.005) > gap and hi < 0.3:
        hi += 0.005
    lo, hi = hi, hi + 0.005
    while hi - lo > 1e-4:
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if distance(mid) > gap else (lo, mid)
    return moved(lo)


def fcl_object(o) -> fcl.CollisionObject:
    """A scene object as an fcl mesh object at its pose (the package's BVH of its mesh)."""
    return fcl.CollisionObject(mesh_bvh(o.mesh), fcl.Transform(o.pose.rotation, o.pose.translation))


def check_no_interpenetration(objects: list[dict]) -> None:
    """Physical placement, checked on the meshes with python-fcl: no two objects intersect and none sinks into the
    table (every vertex at or above its top, z = 0, within the files' 10 um rounding of positions)."""
    problem = interpenetrating(objects)
    if problem:
        raise SystemExit(problem)


def interpenetrating(objects: list[dict]) -> str:
    """The first problem ``check_no_interpenetration`` would report ("" if none)."""
    scene = load_scene_from_dicts(objects)
    items = [o for o in scene.objects.values() if not o.is_obstacle]
    fcl_objects = []
    for o in items:
        fcl_objects.append(fcl_object(o))
        if o.pose.apply(o.mesh.vertices)[:, 2].min() < -1e-5:
            return f"{o.id} sinks into the table"
    for i, a in enumerate(items):
        for j in range(i + 1, len(items)):
            if fcl.collide(fcl_objects[i], fcl_objects[j], fcl.CollisionRequest(), fcl.CollisionResult()):
                return f"{a.id} and {items[j].id} interpenetrate"
    return ""


def check_no_overlap(objects: list[dict]) -> None:
    scene = load_scene_from_dicts(objects)
    boxes = {o.id: o.bounds for o in scene.objects.values() if not o.is_obstacle}
    ids = sorted(boxes)
    for i, a in enumerate(ids):
        for b in ids[i + 1:]:
            lo = np.maximum(boxes[a][0], boxes[b][0])
            hi = np.minimum(boxes[a][1], boxes[b][1])
            if np.all(hi > lo + 1e-6):
                raise SystemExit(f"{a} and {b} overlap: {boxes[a].round(3).tolist()} {boxes[b].round(3).tolist()}")


def load_scene_from_dicts(objects: list[dict]):
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".yaml") as f:  # removed once loaded
        yaml.safe_dump({"frame_id": "world", "objects": objects}, f)
        f.flush()
        return load_scene(f.name, [MESHES])


YCB_DENSE = ["ycb_002_master_chef_can.obj", "ycb_003_cracker_box.obj", "ycb_004_sugar_box.obj",
             "ycb_005_tomato_soup_can.obj", "ycb_009_gelatin_box.obj", "ycb_010_potted_meat_can.obj",
             "ycb_024_bowl.obj", "ycb_025_mug.obj", "ycb_061_foam_brick.obj", "ycb_003_cracker_box.obj"]


def ycb_dense() -> None:
    """Ten YCB google_16k scans (~16k triangles each) in a 4 x 3 grid on a table, 1.5-4 cm apart."""
    objects = [{"id": "table", "primitive": {"box": [1.2, 1.0, 0.05]}, "obstacle": True,
                "pose": {"position": [0.0, 0.0, -0.025]}}]
    pitch = 0.19
    for i, name in enumerate(YCB_DENSE):
        row, col = divmod(i, 4)
        item = {"id": f"{name[4:-4]}_{i}", "mesh": name, "rpy_deg": [0, 0, 15 * i]}
        b = local_bounds(item)
        centre = (b[0] + b[1]) / 2
        pos = [(col - 1.5) * pitch - centre[0], (row - 1.0) * pitch - centre[1], -b[0, 2]]
        objects.append({"id": item["id"], "mesh": name, "pose": {"position": [round(float(x), 5) for x in pos],
                                                                 "rpy_deg": item["rpy_deg"]}})
    check_no_overlap(objects)
    path = OUT / "ycb_dense.yaml"
    path.write_text("# YCB dense benchmark scene (10 scans of ~16k triangles); generated by "
                    "scripts/make_paper_scenes.py.\n" + yaml.safe_dump({"frame_id": "world", "objects": objects},
                                                                         sort_keys=False, default_flow_style=None))
    print(path)


def main() -> None:
    for name, (ee, shape, z) in GOALS.items():
        for clutter in ("sparse", "dense", "occluded"):
            goal = {"id": name, **shape, "pose": {"position": [0.0, 0.0, z]}}
            gb = local_bounds(goal) + np.array([0.0, 0.0, z])
            if clutter == "sparse":
                around = sparse_clutter()
            else:
                around = dense_clutter(gb, occluders(goal, gb) if clutter == "occluded" else None)
            objects = [TABLE, goal, *around]
            if clutter == "occluded":  # the touching neighbours overlap the goal's box, not the goal
                check_no_interpenetration(objects)
            else:
                check_no_overlap(objects)
            paper = PAPER[(name, "dense" if clutter == "occluded" else clutter)]
            doc = {
                "frame_id": "world",
                "benchmark": {"id": f"{clutter[0].upper()}{IDS[(name, ee)][1:]}", "goal": name,
                              "end_effector": ee, "clutter": clutter,
                              "paper": {"goal_surfaces": paper[0], "goal_triangles": paper[1],
                                        "scene_surfaces": paper[2], "scene_triangles": paper[3],
                                        "computation_time_s": paper[4]}},
                "objects": objects,
            }
            path = OUT / f"paper_{clutter}_{name}.yaml"
            header = f"# Paper Table I benchmark {doc['benchmark']['id']} {name} ({clutter}); generated by " \
                     "scripts/make_paper_scenes.py, do not edit by hand.\n"
            if clutter == "occluded":
                header += ("# Occluded series: the dense scene plus two boards touching the goal (1 mm from -y, 3 mm "
                           "from -x); placement checked with python-fcl (no interpenetration).\n")
            path.write_text(header + yaml.safe_dump(doc, sort_keys=False, default_flow_style=None))
            print(path)
    ycb_dense()


if __name__ == "__main__":
    main()
