"""Executable grasps: the approach of the open hand, its closing and the retreat with the object held are
collision-free for every returned grasp (checked here independently: own boxes from the YAML, own stepping, plain
fcl per object); mount and pre-grasp poses as the YAML says; approach cones honoured and explained."""

from __future__ import annotations

from pathlib import Path

import fcl
import numpy as np
import pytest
import yaml
from scenes import box_on_table, scene
from scipy.spatial import ConvexHull
from scipy.spatial.transform import Rotation
from test_core_grasps import bvh_of, clutter, fcl_objects, independent_boxes

from gra_ros.core.analysis import analyze
from gra_ros.core.clustering import ClusteringCache
from gra_ros.core.collision import SceneCollisionChecker
from gra_ros.core.errors import EndEffectorConfigError
from gra_ros.core.grasps import Grasp, RejectReason, generate_grasps, prune_database, random_grasps
from gra_ros.core.mcg import end_effector_from_dict
from gra_ros.core.mesh import load_mesh
from gra_ros.core.motions import MotionLimits, Sweeps, convex
from gra_ros.core.scene import SceneObject, SceneSnapshot
from gra_ros.core.scene_files import primitive_mesh
from gra_ros.core.selection import select_end_effector
from gra_ros.core.transforms import RigidTransform

ROOT = Path(__file__).resolve().parents[1]
GRIPPER, HAND = "parallel_gripper", "reflex_hand"
RESTING = 0.002  # m: the target may touch what it rests on only at rest; its lift is checked from here on
TOP_DOWN = MotionLimits(cone_axis=np.array([0.0, 0.0, -1.0]), cone_half_angle=np.deg2rad(30.0))


def tool_in_mount(effector, mode_name: str) -> tuple[np.ndarray, np.ndarray]:
    """The tool frame in the mount frame, read from the end-effector's YAML file itself (URDF rpy = extrinsic xyz)."""
    doc = yaml.safe_load(Path(effector.source).read_text())
    mount = dict(doc.get("mount_frame") or {})
    mode = next(m for m in doc["modes"] if m["name"] == mode_name)
    mount.update(mode.get("mount_frame") or {})
    rpy = mount.get("tool_rpy_deg", [0, 0, 0])
    return (Rotation.from_euler("xyz", rpy, degrees=True).as_matrix(),
            np.array(mount.get("tool_position", [0, 0, 0]), dtype=float))


def approach_axis(effector) -> np.ndarray:
    doc = yaml.safe_load(Path(effector.source).read_text())
    axis = np.array(doc.get("approach", doc.get("approach_axis")), dtype=float)
    return axis / np.linalg.norm(axis)


def _hits(geometry, rotation, centre, objects) -> list[str]:
    q = fcl.CollisionObject(geometry, fcl.Transform(rotation, centre))
    return [oid for oid, o in objects if fcl.collide(q, o, fcl.CollisionRequest(), fcl.CollisionResult())]


def assert_executable(snapshot: SceneSnapshot, effector, grasp: Grasp, target_id: str) -> None:
    """The grasp's motion, checked in steps no longer than half the thinnest finger: the open hand from the
    pre-grasp pose to the grasp against everything, the fingers closing against everything but the target, the
    closed hand and the target on the retreat against everything else; poses as the YAML defines them."""
    m = grasp.motion
    assert m is not None
    approach = grasp.pose.rotation @ approach_axis(effector)
    assert np.allclose(m.approach_direction, approach, atol=1e-9)
    assert abs(np.linalg.norm(m.retreat_direction) - 1.0) < 1e-9
    assert np.allclose(m.pre_grasp_pose.rotation, grasp.pose.rotation, atol=1e-12)
    assert np.allclose(m.pre_grasp_pose.translation, grasp.pose.translation - approach * m.approach_distance,
                       atol=1e-9)
    rotation, position = tool_in_mount(effector, grasp.grasp_mode)
    assert np.allclose(m.mount_pose.rotation @ rotation, grasp.pose.rotation, atol=1e-9)
    assert np.allclose(m.mount_pose.apply(position), grasp.pose.translation, atol=1e-9)

    step = min(float(b.size.min()) for b in effector.collision_for(effector.mode(grasp.grasp_mode))
               if b.attached_to >= 0) / 2
    everything, others = fcl_objects(snapshot), fcl_objects(snapshot, skip=target_id)
    retract = (m.pre_grasp_aperture - grasp.aperture) / 2 - effector.finger_clearance
    assert retract >= -1e-9 and m.pre_grasp_aperture >= grasp.aperture

    # the approach of the open hand
    for s in np.linspace(0.0, m.approach_distance, int(np.ceil(m.approach_distance / step)) + 1):
        for box, r, c in independent_boxes(effector, grasp, max(0.0, retract)):
            hit = _hits(fcl.Box(*box.size), r, c - approach * s, everything)
            assert not hit, f"{box.name} hits {hit} {s:.3f} m before the grasp"

    # the fingers closing
    for f in np.linspace(0.0, 1.0, int(np.ceil(max(retract, 0.0) / step)) + 1):
        for box, r, c in independent_boxes(effector, grasp, max(0.0, retract) * f):
            if box.attached_to >= 0:
                assert not _hits(fcl.Box(*box.size), r, c, others), f"{box.name} hits while closing"

    # the retreat, the object held
    target = snapshot.objects[target_id]
    bvh = bvh_of(target.mesh)
    d = m.retreat_direction
    for s in np.linspace(0.0, m.retreat_distance, int(np.ceil(m.retreat_distance / step)) + 1):
        for box, r, c in independent_boxes(effector, grasp):
            hit = _hits(fcl.Box(*box.size), r, c + d * s, others)
            assert not hit, f"{box.name} hits {hit} {s:.3f} m into the retreat"
        if s >= RESTING:
            hit = _hits(bvh, target.pose.rotation, target.pose.translation + d * s, others)
            assert not hit, f"the held target hits {hit} {s:.3f} m into the retreat"


def mug_beside_a_box() -> SceneSnapshot:
    """The package's YCB mug with a tall box 2 cm from it: some approaches are blocked, some are not."""
    mug = SceneObject("mug", load_mesh(ROOT / "data" / "meshes" / "ycb_025_mug.obj"),
                      RigidTransform(np.eye(3), [0.0, 0.0, 0.0]))
    return scene(mug, box_on_table("wall", (0.04, 0.2, 0.2), x=0.085))


@pytest.mark.parametrize("which", ["clutter", "mug"])
def test_every_returned_grasp_passes_an_independent_approach_and_retreat_check(end_effectors, which) -> None:
    snap, target = (clutter(), "target") if which == "clutter" else (mug_beside_a_box(), "mug")
    result = analyze(snap, end_effectors, targets=[target], cache=ClusteringCache())
    selection = select_end_effector(snap, result, target, end_effectors, n_samples=300)
    checked = 0
    for report in selection.reports:
        effector = next(e for e in end_effectors if e.name == report.name)
        assert report.feasible, report.reason
        for g in report.grasps[:8]:
            assert_executable(snap, effector, g, target)
            checked += 1
    assert checked >= 10


def test_a_top_down_cone_returns_only_top_down_grasps_and_spends_the_whole_budget_inside_it(end_effectors) -> None:
    snap = clutter()
    result = analyze(snap, end_effectors, targets=["target"], cache=ClusteringCache())
    checker = SceneCollisionChecker(snap)
    for effector in end_effectors:
        run = generate_grasps(result.result(effector.name, "target"), snap.objects["target"], effector, checker, 200,
                              np.deg2rad(15), np.random.default_rng(0), limits=TOP_DOWN)
        assert run.evaluated == 200 and run.grasps, effector.name
        down = np.array([g.motion.approach_direction @ [0.0, 0.0, -1.0] for g in run.grasps])
        assert down.min() >= np.cos(np.deg2rad(30.0)) - 1e-9
        rand = random_grasps(snap.objects["target"], effector, checker, 300, np.random.default_rng(0),
                             limits=TOP_DOWN)
        assert all(g.motion.approach_direction @ [0.0, 0.0, -1.0] >= np.cos(np.deg2rad(30.0)) - 1e-9
                   for g in rand.grasps)
        for g in run.grasps[:5]:
            assert_executable(snap, effector, g, "target")


def test_a_cone_that_leaves_no_subsurface_says_so(end_effectors) -> None:
    """A 4 cm wide, 20 cm deep board: the gripper (85 mm) pinches only its two large faces (normals +-x), so its
    approach is always across x; an approach limit along x admits nothing."""
    snap = scene(box_on_table("board", (0.04, 0.2, 0.15)))
    result = analyze(snap, end_effectors, targets=["board"], cache=ClusteringCache())
    along_x = MotionLimits(cone_axis=np.array([1.0, 0.0, 0.0]), cone_half_angle=np.deg2rad(10.0))
    gripper = [e for e in end_effectors if e.name == GRIPPER]
    report = select_end_effector(snap, result, "board", gripper, limits=along_x).reports[0]
    assert not report.feasible and "none admits an approach within 10 deg of (1.00, 0.00, 0.00)" in report.reason
    assert select_end_effector(snap, result, "board", gripper, limits=TOP_DOWN).reports[0].feasible


def test_a_target_under_a_shelf_cannot_be_lifted_and_the_reason_names_the_shelf(end_effectors) -> None:
    """A box 2 cm under a shelf board: every grasp fails its lift (the report says what the held box hits); with a
    retreat back along the approach the same grasps are executable."""
    shelf = SceneObject("shelf", primitive_mesh({"box": [0.4, 0.4, 0.02]}),
                        RigidTransform(np.eye(3), [0.0, 0.0, 0.13]), True)
    snap = scene(box_on_table("box", (0.06, 0.06, 0.1)), shelf)
    result = analyze(snap, end_effectors, targets=["box"], cache=ClusteringCache())
    gripper = [e for e in end_effectors if e.name == GRIPPER]
    lifted = select_end_effector(snap, result, "box", gripper, n_samples=200).reports[0]
    assert not lifted.feasible and "retreat with the object held" in lifted.reason and "shelf" in lifted.reason, \
        lifted.reason
    reverse = select_end_effector(snap, result, "box", gripper, n_samples=200,
                                  limits=MotionLimits(retreat="reverse")).reports[0]
    assert reverse.feasible, reverse.reason
    for g in reverse.grasps[:5]:
        assert np.allclose(g.motion.retreat_direction, -g.motion.approach_direction)
        assert_executable(snap, gripper[0], g, "box")


def test_database_pruning_applies_the_cone_and_the_motions(end_effectors) -> None:
    snap = clutter()
    result = analyze(snap, end_effectors, targets=["target"], cache=ClusteringCache())
    checker = SceneCollisionChecker(snap)
    gripper = next(e for e in end_effectors if e.name == GRIPPER)
    target = snap.objects["target"]
    generated = generate_grasps(result.result(GRIPPER, "target"), target, gripper, checker, 300, np.deg2rad(15),
                                np.random.default_rng(1), limits=None)
    to_object = target.pose.inverse()
    database = [Grasp(g.end_effector, g.grasp_mode, to_object.compose(g.pose), g.aperture, to_object.apply(g.contacts),
                      g.score) for g in generated.grasps]
    pruned = prune_database(database, target, result.result(GRIPPER, "target"), gripper, checker, limits=TOP_DOWN)
    reasons = {why for _, why in pruned.rejected}
    assert RejectReason.APPROACH_LIMIT in reasons
    assert pruned.kept and all(g.motion.approach_direction[2] <= -np.cos(np.deg2rad(30.0)) + 1e-9
                               for g in pruned.kept)
    for g in pruned.kept[:5]:
        assert_executable(snap, gripper, g, "target")


def test_swept_boxes_contain_every_step_of_their_motion_and_no_more_than_its_hull() -> None:
    """Against random small obstacle boxes: one that a stepped copy of the moving box hits is hit by the swept
    shape (a longer box or a vertices-only fcl.Convex), and the swept shape agrees with the true hull (qhull faces)
    on every query: fcl's GJK must use only the vertices of a convex."""
    rng = np.random.default_rng(3)
    size = np.array([0.027, 0.01, 0.057])
    for trial in range(60):
        rotation = Rotation.random(random_state=trial).as_matrix()
        motion = rng.normal(size=3) * 0.05 if trial % 3 else rotation[:, trial % 3 // 1] * 0.08
        shape = Sweeps(size[None], rotation[None, None], np.zeros((1, 1, 3)), motion[None, None]).shape(0, 0)
        corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)]) * size / 2
        points = np.concatenate([corners, corners + rotation.T @ motion]) @ rotation.T
        hull = ConvexHull(points)
        faces = np.hstack([np.full((len(hull.simplices), 1), 3), hull.simplices]).ravel()
        exact = fcl.CollisionObject(fcl.Convex(points, len(hull.simplices), faces), fcl.Transform())
        swept = fcl.CollisionObject(shape.geometry, fcl.Transform(shape.rotation, shape.center))
        for _ in range(40):
            where = fcl.Transform(np.eye(3), rng.normal(size=3) * 0.05)
            obstacle = fcl.CollisionObject(fcl.Box(0.01, 0.01, 0.01), where)
            hit = fcl.collide(swept, obstacle, fcl.CollisionRequest(), fcl.CollisionResult())
            assert hit == fcl.collide(exact, obstacle, fcl.CollisionRequest(), fcl.CollisionResult())
            stepped = any(fcl.collide(fcl.CollisionObject(fcl.Box(*size), fcl.Transform(rotation, motion * t)),
                                      obstacle, fcl.CollisionRequest(), fcl.CollisionResult())
                          for t in np.linspace(0.0, 1.0, 41))
            assert hit or not stepped
    # and against a mesh (the table's BVH): the same answers with placeholder faces as with the hull's
    table = fcl.CollisionObject(bvh_of(primitive_mesh({"box": [0.6, 0.6, 0.6]})), fcl.Transform())
    for _ in range(200):
        points = rng.normal(size=(16, 3)) * 0.05 + rng.normal(size=3) * 0.2
        hull = ConvexHull(points)
        faces = np.hstack([np.full((len(hull.simplices), 1), 3), hull.simplices]).ravel()
        a = fcl.collide(fcl.CollisionObject(convex(points), fcl.Transform()), table, fcl.CollisionRequest(),
                        fcl.CollisionResult())
        b = fcl.collide(fcl.CollisionObject(fcl.Convex(points, len(hull.simplices), faces), fcl.Transform()), table,
                        fcl.CollisionRequest(), fcl.CollisionResult())
        assert a == b


def _gripper_doc() -> dict:
    return yaml.safe_load((ROOT / "config" / "end_effectors" / "parallel_gripper.yaml").read_text())


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda d: d.update(approach_axis=[1, 0, 0]), "approach and approach_axis (its older spelling) differ"),
        (lambda d: d.update(mount_frame={"name": "flange", "tool_position": [0, 0, 5]}), "within 2 m"),
        (lambda d: d.update(mount_frame={"name": "a flange"}), "mount_frame.name"),
        (lambda d: d.update(mount_frame={"tool_rpy": [0, 0, 0]}), "unknown keys ['tool_rpy']"),
        (lambda d: d["modes"][0].update(pre_grasp_aperture=0.2), "modes[0].pre_grasp_aperture: must be <= 0.085"),
    ],
)
def test_bad_motion_fields_in_an_end_effector_file_are_named(change, words) -> None:
    doc = _gripper_doc()
    change(doc)
    with pytest.raises(EndEffectorConfigError) as err:
        end_effector_from_dict(doc, "gripper.yaml")
    assert words in str(err.value)


def test_an_older_file_with_approach_axis_and_no_mount_still_loads() -> None:
    doc = _gripper_doc()
    doc["approach_axis"] = doc.pop("approach")
    doc.pop("mount_frame")
    for m in doc["modes"]:
        m.pop("mount_frame", None)
        m.pop("pre_grasp_aperture", None)
    effector = end_effector_from_dict(doc, "old.yaml")
    assert np.allclose(effector.approach_axis, [0, 0, 1])
    assert effector.mount_for(effector.modes[0]).name == "tool"
    assert effector.modes[0].pre_grasp_aperture == effector.modes[0].aperture_range[1]
