"""Grasp generation, RAND, database pruning and end-effector selection (paper Sec. V), checked independently."""

from __future__ import annotations

import fcl
import numpy as np
import pytest
from scenes import box_on_table, scene

from gra_ros.core.analysis import analyze
from gra_ros.core.collision import SceneCollisionChecker
from gra_ros.core.grasps import (
    Grasp,
    RejectReason,
    diverse_order,
    generate_grasps,
    prune_database,
    random_grasps,
    walk_database,
)
from gra_ros.core.scene import SceneObject, SceneSnapshot
from gra_ros.core.scene_files import primitive_mesh
from gra_ros.core.selection import select_end_effector
from gra_ros.core.transforms import RigidTransform

GRIPPER, HAND = "parallel_gripper", "reflex_hand"


def _parallel(mode) -> bool:
    """Two fixed pads facing each other (a jaw): its fingers sit on one closing line."""
    return (len(mode.contacts) == 2 and all(c.rotation is None for c in mode.contacts)
            and float(mode.contacts[0].normal @ mode.contacts[1].normal) < -0.9999)


def independent_boxes(effector, grasp: Grasp, retract: float = 0.0) -> list[tuple[object, np.ndarray, np.ndarray]]:
    """Re-derive the hand's boxes from the YAML model: (box, rotation, centre) per box, fingers ``retract`` m further
    back from their contacts than at the grasp (an open hand)."""
    mode = effector.mode(grasp.grasp_mode)
    rot = grasp.pose.rotation
    approach = rot @ effector.approach_axis
    pads = [rot @ c.normal for c in mode.contacts]
    out = []
    for box in effector.collision_for(mode):
        if box.attached_to < 0:
            out.append((box, rot, grasp.pose.apply(box.center)))
            continue
        y = -pads[box.attached_to]
        z = approach - (approach @ y) * y
        z /= np.linalg.norm(z)
        r = np.stack([np.cross(y, z), y, z], axis=1)
        contact = grasp.contacts[box.attached_to]
        if _parallel(mode):  # a jaw finger sits on the hand's closing line, at its contact's depth
            on_line = grasp.pose.apply(mode.contacts[box.attached_to].position)
            contact = on_line + y * ((contact - on_line) @ y)
        out.append((box, r, contact + y * (effector.finger_clearance + retract) + r @ box.center))
    return out


_BVHS: dict[str, fcl.BVHModel] = {}  # the test's own models, once per mesh content (a scene's are ~0.25 s to build)


def bvh_of(mesh) -> fcl.BVHModel:
    """The test's own fcl model of a mesh (not the package's cached one), built once per mesh content."""
    bvh = _BVHS.get(mesh.content_hash)
    if bvh is None:
        if len(_BVHS) >= 64:
            _BVHS.clear()
        bvh = fcl.BVHModel()
        bvh.beginModel(len(mesh.vertices), len(mesh.faces))
        bvh.addSubModel(mesh.vertices, mesh.faces.astype(np.int32))
        bvh.endModel()
        _BVHS[mesh.content_hash] = bvh
    return bvh


def fcl_objects(snapshot: SceneSnapshot, skip: str | None = None) -> list[tuple[str, fcl.CollisionObject]]:
    """Every object of the scene (but ``skip``) as its own fcl mesh object."""
    return [(o.id, fcl.CollisionObject(bvh_of(o.mesh), fcl.Transform(o.pose.rotation, o.pose.translation)))
            for o in snapshot.objects.values() if o.id != skip]


def independent_collision(snapshot: SceneSnapshot, effector, grasp: Grasp) -> bool:
    """Re-derive the hand's boxes from the YAML model and check each against each object with plain fcl."""
    meshes = fcl_objects(snapshot)
    for box, r, centre in independent_boxes(effector, grasp):
        q = fcl.CollisionObject(fcl.Box(*box.size), fcl.Transform(r, centre))
        for _, m in meshes:
            if fcl.collide(q, m, fcl.CollisionRequest(), fcl.CollisionResult()):
                return True
    return False


def assert_edges_hold(effector, grasp: Grasp) -> None:
    """Every distance edge of the grasp's MCG mode, between every pair it names (not only the first contact's)."""
    mode = effector.mode(grasp.grasp_mode)
    for e in mode.edges:
        d = float(np.linalg.norm(grasp.contacts[e.i] - grasp.contacts[e.j]))
        if _parallel(mode):  # a jaw's edge bounds its opening: the pads' separation along the closing axis
            d = float((grasp.contacts[1] - grasp.contacts[0]) @ (grasp.pose.rotation @ mode.contacts[0].normal))
            assert abs(d - grasp.aperture) < 1e-9
        assert e.min_distance - 1e-9 <= d <= e.max_distance + 1e-9, (grasp.grasp_mode, e, d)


def on_mesh_distance(obj: SceneObject, points: np.ndarray) -> np.ndarray:
    import trimesh

    local = obj.pose.inverse().apply(points)
    tm = trimesh.Trimesh(obj.mesh.vertices, obj.mesh.faces, process=False)
    _, dist, _ = trimesh.proximity.closest_point(tm, local)
    return dist


def clutter() -> SceneSnapshot:
    return scene(box_on_table("target", (0.06, 0.06, 0.1)), box_on_table("left", (0.05, 0.05, 0.12), y=0.11),
                 box_on_table("right", (0.05, 0.05, 0.12), x=0.12))


@pytest.mark.parametrize("ee_index", [0, 1])
def test_generated_grasps_are_valid(end_effectors, ee_index) -> None:
    effector = end_effectors[ee_index]
    snap = clutter()
    r = analyze(snap, [effector], targets=["target"])
    run = generate_grasps(r.result(effector.name, "target"), snap.objects["target"], effector,
                          SceneCollisionChecker(snap), 500, np.deg2rad(15), np.random.default_rng(1))
    assert run.evaluated == 500 and len(run.grasps) > 0
    for g in run.grasps:
        assert not independent_collision(snap, effector, g), g
        assert np.all(on_mesh_distance(snap.objects["target"], g.contacts) < 1e-6)
        lo, hi = effector.mode(g.grasp_mode).aperture_range
        assert lo - 1e-9 <= g.aperture <= hi + 1e-9
        assert_edges_hold(effector, g)
        assert 0.0 <= g.score <= 1.0
    # ranked by score, grasps on contacts not yet listed first (a stable order: ranking it again changes nothing)
    assert list(diverse_order(run.grasps)) == list(run.grasps)
    assert run.grasps[0].score == max(g.score for g in run.grasps)


def test_fixed_seed_gives_identical_output(end_effectors) -> None:
    snap = clutter()
    r = analyze(snap, end_effectors[:1], targets=["target"])
    runs = [generate_grasps(r.result(GRIPPER, "target"), snap.objects["target"], end_effectors[0],
                            SceneCollisionChecker(snap), 200, np.deg2rad(15), np.random.default_rng(7))
            for _ in range(2)]
    assert len(runs[0].grasps) == len(runs[1].grasps) > 0
    for a, b in zip(runs[0].grasps, runs[1].grasps, strict=True):
        assert np.array_equal(a.pose.matrix, b.pose.matrix) and np.array_equal(a.contacts, b.contacts)


def test_rand_grasps_are_valid_too(end_effectors) -> None:
    snap = clutter()
    effector = end_effectors[0]
    run = random_grasps(snap.objects["target"], effector, SceneCollisionChecker(snap), 2000,
                        np.random.default_rng(3))
    assert run.evaluated == 2000
    for g in run.grasps:
        assert not independent_collision(snap, effector, g)
        assert np.all(on_mesh_distance(snap.objects["target"], g.contacts) < 1e-6)


def test_rand_opens_the_hand_and_finds_grasps_on_a_free_box(end_effectors) -> None:
    """RAND is a real baseline for the hand too: it starts from the hand opened as far as the MCG edges allow
    (starting from the MCG's nominal 7 cm thumb-finger spacing, every finger began inside a 6 cm box)."""
    hand = end_effectors[1]
    snap = scene(box_on_table("target", (0.06, 0.06, 0.1)))
    run = random_grasps(snap.objects["target"], hand, SceneCollisionChecker(snap), 3000, np.random.default_rng(3))
    assert len(run.grasps) > 0
    for g in run.grasps:
        assert not independent_collision(snap, hand, g)
        assert np.all(on_mesh_distance(snap.objects["target"], g.contacts) < 1e-6)
        assert_edges_hold(hand, g)


def boxed_in() -> SceneSnapshot:
    """A 6 cm cube with walls 5 mm away on all four sides: no finger fits beside it; the top stays open."""
    walls = [SceneObject(f"wall{i}", primitive_mesh({"box": list(ext)}), RigidTransform(np.eye(3), pos), True)
             for i, (ext, pos) in enumerate([
                 ((0.02, 0.2, 0.12), (0.045, 0, 0.06)), ((0.02, 0.2, 0.12), (-0.045, 0, 0.06)),
                 ((0.2, 0.02, 0.12), (0, 0.045, 0.06)), ((0.2, 0.02, 0.12), (0, -0.045, 0.06))])]
    return scene(box_on_table("target", (0.06, 0.06, 0.06)), *walls)


def test_boxed_in_target_makes_the_gripper_infeasible_with_a_reason(end_effectors) -> None:
    snap = boxed_in()
    r = analyze(snap, end_effectors, targets=["target"])
    sel = select_end_effector(snap, r, "target", end_effectors, n_samples=300)
    gripper = next(x for x in sel.reports if x.name == GRIPPER)
    assert not gripper.feasible and gripper.valid_grasp_count == 0
    assert "no graspable subsurface" in gripper.reason
    assert r.result(GRIPPER, "target").subsurfaces == ()


def test_hand_feasible_where_the_gripper_is_not(end_effectors) -> None:
    """A 10 cm cube: wider than the gripper's 8.5 cm opening, within the hand's 13 cm thumb-finger range."""
    snap = scene(box_on_table("target", (0.1, 0.1, 0.1)))
    r = analyze(snap, end_effectors, targets=["target"])
    sel = select_end_effector(snap, r, "target", end_effectors, n_samples=400)
    reports = {x.name: x for x in sel.reports}
    assert not reports[GRIPPER].feasible and "no graspable subsurface" in reports[GRIPPER].reason
    assert reports[HAND].feasible and reports[HAND].valid_grasp_count > 0, reports[HAND].reason
    assert sel.selected == HAND and sel.reports[0].name == HAND
    for g in sel.grasps:
        assert g.end_effector == HAND and not independent_collision(snap, end_effectors[1], g)


def test_database_pruning_never_keeps_a_colliding_grasp(end_effectors) -> None:
    effector = end_effectors[0]
    alone = scene(box_on_table("target", (0.06, 0.06, 0.1)))
    r_alone = analyze(alone, [effector])
    target = alone.objects["target"]
    db_run = generate_grasps(r_alone.result(GRIPPER, "target"), target, effector, SceneCollisionChecker(alone),
                             1500, np.deg2rad(15), np.random.default_rng(5))
    inv = target.pose.inverse()
    database = [Grasp(g.end_effector, g.grasp_mode, inv.compose(g.pose), g.aperture, inv.apply(g.contacts), g.score)
                for g in db_run.grasps]
    database.append(Grasp(GRIPPER, "fingertip", RigidTransform.identity(), 0.2, np.zeros((2, 3)), 0.0))
    database.append(Grasp(GRIPPER, "fingertip", RigidTransform(np.eye(3), [0.3, 0, 0]), 0.05,
                          np.array([[0.3, 0.0, 0.0], [0.35, 0.0, 0.0]]), 0.0))
    snap = clutter()
    r = analyze(snap, [effector], targets=["target"])
    checker = SceneCollisionChecker(snap)
    pruned = prune_database(database, snap.objects["target"], r.result(GRIPPER, "target"), effector, checker)
    reasons = dict(pruned.rejected)
    assert reasons[len(database) - 2] == RejectReason.APERTURE
    assert reasons[len(database) - 1] == RejectReason.NO_SURFACE
    assert RejectReason.COLLISION in reasons.values() or RejectReason.NO_SURFACE in reasons.values()
    assert len(pruned.kept) + len(pruned.rejected) == len(database) and pruned.kept
    for g in pruned.kept:
        assert not independent_collision(snap, effector, g)
    baseline = walk_database(database, snap.objects["target"], effector, checker)
    assert baseline.kept and not independent_collision(snap, effector, baseline.kept[0])


def test_malformed_database_grasps_are_rejected_not_fatal(end_effectors) -> None:
    """A wrong number of contacts, or a NaN, is a rejection with its own reason in both walks, never an exception."""
    effector = end_effectors[0]
    snap = scene(box_on_table("target", (0.06, 0.06, 0.1)))
    r = analyze(snap, [effector])
    target, checker = snap.objects["target"], SceneCollisionChecker(snap)
    one_contact = Grasp(GRIPPER, "fingertip", RigidTransform.identity(), 0.06, np.array([[0.03, 0.0, 0.0]]), 0.5)
    nan_contact = Grasp(GRIPPER, "fingertip", RigidTransform.identity(), 0.06,
                        np.array([[0.03, 0.0, 0.0], [np.nan, 0.0, 0.0]]), 0.5)
    unknown = Grasp(GRIPPER, "suction", RigidTransform.identity(), 0.06, np.zeros((2, 3)), 0.5)
    database = [one_contact, nan_contact, unknown]
    for run in (prune_database(database, target, r.result(GRIPPER, "target"), effector, checker),
                walk_database(database, target, effector, checker)):
        assert not run.kept
        assert dict(run.rejected) == {0: RejectReason.MALFORMED, 1: RejectReason.MALFORMED,
                                      2: RejectReason.UNKNOWN_MODE}


def test_nearest_triangle_distance_matches_a_brute_force_search() -> None:
    """The database-pruning distance kernel against trimesh's exact per-triangle closest points, at every cap."""
    import trimesh

    from gra_ros.core.proximity import TriangleSet

    rng = np.random.default_rng(3)
    tris = trimesh.creation.icosphere(2, radius=0.05).triangles
    tris = np.concatenate([tris, np.repeat(tris[:1, :1], 3, axis=1)])  # plus a triangle collapsed to a point
    points = rng.normal(size=(200, 3)) * 0.04
    brute = np.array([np.linalg.norm(trimesh.triangles.closest_point(tris, np.repeat(p[None], len(tris), 0)) - p,
                                     axis=1).min() for p in points])
    index = TriangleSet(tris)
    np.testing.assert_allclose(index.distances(points, 1.0), brute, atol=1e-12)
    capped = index.distances(points, 0.01)
    assert np.all(np.isinf(capped[brute > 0.01]))
    np.testing.assert_allclose(capped[brute <= 0.01], brute[brute <= 0.01], atol=1e-12)
    assert np.all(np.isinf(TriangleSet(np.empty((0, 3, 3))).distances(points, 1.0)))


def test_first_ray_hits_match_trimesh_ray_casting() -> None:
    """The numba ray caster (finger closing, RAND) against trimesh's own ray-triangle intersector."""
    import trimesh

    from gra_ros.core.proximity import first_hits

    tm = trimesh.creation.icosphere(subdivisions=2, radius=0.05)
    tris = np.asarray(tm.triangles)
    intersector = trimesh.ray.ray_triangle.RayMeshIntersector(tm)
    rng = np.random.default_rng(4)
    for _ in range(20):
        origin = rng.uniform(-0.03, 0.03, 3)  # inside: every ray leaves through exactly one face
        directions = rng.normal(size=(8, 3))
        directions /= np.linalg.norm(directions, axis=1, keepdims=True)
        dist, index = first_hits(origin, directions, tris)
        locations, rays, faces = intersector.intersects_location(np.repeat(origin[None], 8, axis=0), directions)
        for r in range(8):
            mine = rays == r
            expected = np.linalg.norm(locations[mine] - origin, axis=1).min()
            assert abs(dist[r] - expected) < 1e-9
            assert index[r] in faces[mine]
    outside, _ = first_hits(np.array([0.2, 0.0, 0.0]), np.array([[1.0, 0.0, 0.0]]), tris)
    assert np.isinf(outside[0])


def test_hands_collide_matches_plain_fcl_per_hand(end_effectors) -> None:
    """The batched collision test of sampled hands (one pass over every hand, box and nearby object) answers what
    plain fcl says per hand, box and object with the test's own BVHs, and counts the boxes as the per-hand test."""
    from gra_ros.core.collision import place_boxes_batch
    from gra_ros.core.transforms import rotations_about_axis

    snap = clutter()
    checker = SceneCollisionChecker(snap)
    meshes = fcl_objects(snap)
    rng = np.random.default_rng(5)
    for effector in end_effectors:
        mode = effector.modes[0]
        k = len(mode.contacts)
        r = 60
        axes = rng.normal(size=(r, 3))
        rotations = np.stack([rotations_about_axis(a / np.linalg.norm(a), np.array([rng.uniform(0, 6.3)]))[0]
                              for a in axes])
        translations = rng.uniform([-0.1, -0.1, 0.0], [0.2, 0.2, 0.2], size=(r, 3))  # some in the boxes, some free
        contacts = translations[:, None, :] + rng.normal(scale=0.02, size=(r, k, 3))
        pads = rotations @ np.array([c.normal for c in mode.contacts]).T  # (R, 3, k)
        pads = np.transpose(pads, (0, 2, 1))
        placed = place_boxes_batch(effector, mode, rotations, translations, contacts, pads)
        before = checker.checks
        got = checker.hands_collide(placed, checker.overlaps(placed))
        counted = checker.checks - before
        want, boxes = [], 0
        for i in range(r):
            hit = False
            for b, (_, size, rots, centres) in enumerate(placed):
                q = fcl.CollisionObject(fcl.Box(*size), fcl.Transform(rots[i], centres[i]))
                if any(fcl.collide(q, m, fcl.CollisionRequest(), fcl.CollisionResult()) for _, m in meshes):
                    hit, boxes = True, boxes + b + 1
                    break
            boxes += 0 if hit else len(placed)
            want.append(hit)
        assert 0 < sum(want) < r, "the hands must include colliding and free ones"
        assert got.tolist() == want
        assert counted == boxes


def test_finger_frames_kernel_has_the_numpy_formulas_bits() -> None:
    """The fingers' frames from their kernel equal, bit for bit, the numpy formulas they replaced (einsum's dot,
    linalg.norm, term-by-term cross products), including hands whose approach runs along the pad normal: numpy's
    order of the dot product is the kernel's assumption, and a numpy that changes it fails here, not silently."""
    from gra_ros.core.collision import finger_frames

    def cross(a, b):
        return np.stack([a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1], a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2],
                         a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]], axis=-1)

    rng = np.random.default_rng(11)
    for r in (1, 2, 6, 18, 150):
        for k in range(40):
            pads = rng.normal(size=(r, 3))
            pads /= np.linalg.norm(pads, axis=1, keepdims=True)
            approach = rng.normal(size=(r, 3))
            approach /= np.linalg.norm(approach, axis=1, keepdims=True)
            if k % 4 == 0:
                approach[0] = -pads[0]  # along the pad normal: the hand's x gives the frame
            rotations = np.linalg.qr(rng.normal(size=(r, 3, 3)))[0]
            y = -pads
            z = approach - np.einsum("ri,ri->r", approach, y)[:, None] * y
            nz = np.linalg.norm(z, axis=1)
            z = np.where((nz > 1e-9)[:, None], z / np.maximum(nz, 1e-12)[:, None], cross(y, rotations[:, :, 0]))
            assert np.array_equal(finger_frames(pads, approach, rotations), np.stack([cross(y, z), y, z], axis=-1))
