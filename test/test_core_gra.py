"""GRA core on analytic scenes: clustering, pruning and constraint satisfaction (paper Sec. IV)."""

from __future__ import annotations

import numpy as np
import pytest
from scenes import box_on_table, scene

from gra_ros.core.analysis import analyze
from gra_ros.core.clustering import ClusteringCache, ClusteringParameters, cluster_mesh
from gra_ros.core.errors import UnknownObjectError
from gra_ros.core.scene import SceneObject, SceneSnapshot
from gra_ros.core.scene_files import primitive_mesh
from gra_ros.core.transforms import RigidTransform

GRIPPER, HAND = "parallel_gripper", "reflex_hand"


def normals_of(subs) -> set[tuple[int, int, int]]:
    return {tuple(round(c) for c in s.normal) for s in subs}


def test_box_clusters_into_its_six_faces() -> None:
    s = cluster_mesh(primitive_mesh({"box": [0.06, 0.06, 0.1]}), 0.008, ClusteringParameters())
    assert len(s.surfaces) == 6
    assert sorted(round(x.area * 1e4, 3) for x in s.surfaces) == [36.0, 36.0, 60.0, 60.0, 60.0, 60.0]


def test_cylinder_side_is_split_into_curved_surfaces() -> None:
    s = cluster_mesh(primitive_mesh({"cylinder": {"radius": 0.03, "height": 0.1, "sections": 64}}), 0.008,
                     ClusteringParameters())
    sides = [x for x in s.surfaces if abs(x.normal[2]) < 0.1]
    assert len(sides) >= 4
    # a side surface spans several facets: its triangles' normals spread, bounded by 2 * max_epsilon
    for x in sides:
        normals = primitive_mesh({"cylinder": {"radius": 0.03, "height": 0.1, "sections": 64}}).face_normals
        spread = np.degrees(np.arccos(np.clip(normals[x.face_indices] @ x.normal, -1, 1))).max()
        assert 3 < spread <= 30.0 + 1e-6


def test_narrow_strips_are_removed() -> None:
    # a 12 mm thin plate: its 12 mm side faces cannot hold a 16 mm contact disk
    s = cluster_mesh(primitive_mesh({"box": [0.1, 0.1, 0.012]}), 0.008, ClusteringParameters())
    assert len(s.surfaces) == 2 and all(abs(x.normal[2]) > 0.99 for x in s.surfaces)


@pytest.mark.parametrize("spec", [{"cylinder": {"radius": 0.012, "height": 0.1, "sections": 48}},
                                  {"cylinder": {"radius": 0.03, "height": 0.1, "sections": 64}},
                                  {"box": [0.06, 0.05, 0.1]}])
def test_a_convex_solid_prunes_nothing_of_its_own_surfaces(spec) -> None:
    """Self-pruning (Alg. 1 against the object's own mesh) takes nothing from a convex solid: no part of it is in
    front of any of its surfaces. The neighbouring triangles only touch a surface's boundary; they must not bite
    sub-micron slivers off it once the shadow is snapped to the grid (they did on the curved strips: 3-6e-5)."""
    from gra_ros.core.pruning import self_pruned_region

    mesh = primitive_mesh(spec)
    surfaces = cluster_mesh(mesh, 0.008, ClusteringParameters(), line_radius=0.0015).surfaces
    assert len(surfaces) >= 6
    for x in surfaces:
        assert self_pruned_region(x, mesh, 0.02, 5e-4).area >= x.region.area * (1 - 1e-12), (x.index, x.curved)


def test_clustering_cached_by_mesh_not_pose(end_effectors) -> None:
    cache = ClusteringCache()
    a = box_on_table("a", (0.06, 0.06, 0.1))
    moved = SceneObject("a", a.mesh, RigidTransform(np.eye(3), [0.2, 0.1, 0.05]))
    analyze(scene(a), end_effectors[:1], cache=cache)
    misses = cache.misses
    analyze(scene(moved), end_effectors[:1], cache=cache)
    assert cache.misses == misses and cache.hits >= 1


def test_box_graspable_across_6cm_not_10cm_and_bottom_pruned(end_effectors) -> None:
    """6 x 6 x 10 cm box, gripper opening 0..8.5 cm: the 6 cm pairs are graspable, the 10 cm pair is not."""
    r = analyze(scene(box_on_table("box", (0.06, 0.06, 0.10))), end_effectors)
    subs = r.subsurfaces(GRIPPER, "box")
    assert normals_of(subs) == {(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0)}
    # the resting face is pruned by the table; the top survives pruning but has no partner within 8.5 cm
    pruned_normals = {tuple(round(c) for c in p.normal) for p in r.result(GRIPPER, "box").pruned}
    assert (0, 0, -1) not in pruned_normals and (0, 0, 1) in pruned_normals
    for s in subs:
        assert 0.9 * 0.006 < s.area <= 0.006 + 1e-9  # nearly the whole 6 x 10 cm face (corners opened by r)


@pytest.mark.parametrize(("added", "same"), [
    ([], True),
    # slivers thinner than the width (5 um): along an edge, and a long diagonal one whose box would hold a disk
    ([[(0.0, 0.05), (0.05, 0.05), (0.05, 0.05 + 2e-6)], [(0.05, 0.0), (0.1, 0.05), (0.1, 0.05 + 1e-6)]], True),
    ([[(0.05, 0.0), (0.05 + 4e-6, 0.0), (0.05 + 4e-6, 0.05), (0.05, 0.05)]], True),  # a strip 4 um wide
    ([[(0.05, 0.0), (0.05 + 8e-6, 0.0), (0.05 + 8e-6, 0.05), (0.05, 0.05)]], False),  # 8 um
    # a 5 mm strip (a neighbour's cut moved) beside a sliver
    ([[(0.05, 0.0), (0.055, 0.0), (0.055, 0.05), (0.05, 0.05)], [(0.05, 0.0), (0.1, -0.05), (0.1, -0.05 + 1e-6)]],
     False),
])
def test_a_pruned_region_is_the_same_up_to_slivers_thinner_than_the_width(end_effectors, added, same) -> None:
    """An incremental run keeps Alg. 2's result for a surface whose pruned region changed by slivers thinner than
    ``same_region_width`` only (a cut edge snapped to the next grid point). Reference: every part of the regions'
    symmetric difference has an inscribed circle narrower than the width (GEOS's search, not an erosion)."""
    from dataclasses import replace

    import shapely

    from gra_ros.core.analysis import GraParameters, _same_region

    width = GraParameters().same_region_width
    square = shapely.box(0.0, 0.0, 0.05, 0.05)
    grown = shapely.union_all([square, *(shapely.Polygon(ring) for ring in added)])
    parts = shapely.get_parts(shapely.symmetric_difference(square, grown))
    parts = parts[~shapely.is_empty(parts)]
    diameters = shapely.length(shapely.maximum_inscribed_circle(parts, width / 100)) * 2 if len(parts) else np.zeros(0)
    assert bool(np.all(diameters < width)) == same  # the test's own cases are what they say
    r = analyze(scene(box_on_table("box", (0.06, 0.06, 0.1))), end_effectors[:1])
    face = r.result(GRIPPER, "box").pruned[0]
    before, now = replace(face, region=square), replace(face, region=grown)
    assert _same_region(before, now, width) == same
    assert _same_region(now, before, width) == same
    assert not _same_region(before, replace(face, region=shapely.box(0.0, 0.0, 0.05, 0.04)), width)


def test_box_rotated_so_10cm_is_horizontal(end_effectors) -> None:
    """A 10 x 6 x 6 box lying down: the x faces are 10 cm apart and must not be graspable."""
    r = analyze(scene(box_on_table("box", (0.10, 0.06, 0.06))), end_effectors[:1])
    assert normals_of(r.subsurfaces(GRIPPER, "box")) == {(0, 1, 0), (0, -1, 0)}


def test_touching_boxes_lose_touching_faces_gap_wider_than_width_keeps_them(end_effectors) -> None:
    gripper = end_effectors[0]
    touching = analyze(scene(box_on_table("a", (0.06, 0.06, 0.1)), box_on_table("b", (0.06, 0.06, 0.1), x=0.06)),
                       [gripper])
    assert (1, 0, 0) not in normals_of(touching.subsurfaces(GRIPPER, "a"))
    assert (-1, 0, 0) not in normals_of(touching.subsurfaces(GRIPPER, "b"))
    gap = gripper.contact_width + 0.01
    apart = analyze(scene(box_on_table("a", (0.06, 0.06, 0.1)), box_on_table("b", (0.06, 0.06, 0.1), x=0.06 + gap)),
                    [gripper])
    assert (1, 0, 0) in normals_of(apart.subsurfaces(GRIPPER, "a"))
    assert (-1, 0, 0) in normals_of(apart.subsurfaces(GRIPPER, "b"))


def test_partial_overlap_cuts_the_face_not_removes_it(end_effectors) -> None:
    """A small block 3 mm from a big face removes exactly its footprint (plus the contact opening)."""
    gripper = end_effectors[0]
    r = analyze(scene(box_on_table("big", (0.06, 0.16, 0.1)), box_on_table("small", (0.04, 0.04, 0.05), x=0.053)),
                [gripper], targets=["big"])
    face = [p for p in r.result(GRIPPER, "big").pruned if p.normal[0] > 0.9]
    assert len(face) == 1
    full = 0.16 * 0.1
    assert 0.04 * 0.05 * 0.9 < face[0].removed_area < 0.04 * 0.05 * 1.1 + 1e-9
    assert 0.5 * full < face[0].region.area < full - 0.04 * 0.05


def test_cylinder_curved_side_is_graspable(end_effectors) -> None:
    can = SceneObject("can", primitive_mesh({"cylinder": {"radius": 0.033, "height": 0.12, "sections": 64}}),
                      RigidTransform(np.eye(3), [0, 0, 0.06]))
    r = analyze(scene(can), end_effectors)
    for ee in (GRIPPER, HAND):
        side = [s for s in r.subsurfaces(ee, "can") if abs(s.normal[2]) < 0.2]
        assert side, ee
        assert sum(s.area for s in side) > 0.005


def test_tape_roll_outer_side_graspable(end_effectors) -> None:
    tape = SceneObject("tape", primitive_mesh({"annulus": {"r_min": 0.038, "r_max": 0.0485, "height": 0.049}}),
                       RigidTransform(np.eye(3), [0, 0, 0.0245]))
    r = analyze(scene(tape), end_effectors[:1])
    subs = r.subsurfaces(GRIPPER, "tape")
    assert subs
    # the gripper closes across the 9.7 cm outer diameter? no: too wide; it pinches the 1 cm wall instead
    walls = {(round(float(np.linalg.norm(s.frame.origin[:2])), 2)) for s in subs}
    assert min(walls) < 0.045 and max(walls) > 0.04


def test_torus_is_graspable_by_the_hand(end_effectors) -> None:
    torus = SceneObject("torus", primitive_mesh({"torus": {"major": 0.08, "minor": 0.03}}),
                        RigidTransform(np.eye(3), [0, 0, 0.03]))
    r = analyze(scene(torus), end_effectors)
    assert r.subsurfaces(GRIPPER, "torus")
    assert r.result(HAND, "torus").surface_count > 0


def test_three_finger_hand_on_box_and_cylinder(end_effectors) -> None:
    hand = end_effectors[1]
    r = analyze(scene(box_on_table("box", (0.06, 0.06, 0.1))), [hand])
    tripod = [s for s in r.subsurfaces(HAND, "box") if s.grasp_mode == "tripod"]
    assert {s.contact_index for s in tripod} == {0, 1, 2}
    for aid in {s.assignment_id for s in tripod}:
        members = [s for s in tripod if s.assignment_id == aid]
        assert {s.contact_index for s in members} == {0, 1, 2}
        thumb = next(s for s in members if s.contact_index == 0)
        fingers = [s for s in members if s.contact_index > 0]
        assert all(np.dot(thumb.normal, f.normal) < -0.9 for f in fingers)  # thumb opposes the fingers
    can = SceneObject("can", primitive_mesh({"cylinder": {"radius": 0.035, "height": 0.12, "sections": 64}}),
                      RigidTransform(np.eye(3), [0, 0, 0.06]))
    rc = analyze(scene(can), [hand])
    assert any(s.grasp_mode == "tripod" and abs(s.normal[2]) < 0.2 for s in rc.subsurfaces(HAND, "can"))


def test_subsurfaces_lie_on_their_mesh(end_effectors) -> None:
    box = box_on_table("box", (0.06, 0.06, 0.1))
    r = analyze(scene(box), end_effectors)
    for s in r.subsurfaces():
        local = box.pose.inverse().apply(s.triangles.reshape(-1, 3))
        assert np.all(np.abs(local) <= np.array([0.03, 0.03, 0.05]) + 1e-6)
        assert np.allclose(np.abs(local) @ np.abs(s.normal), [0.03, 0.03, 0.05] @ np.abs(s.normal), atol=1e-6)


def test_subsurface_triangles_keep_the_outward_winding(end_effectors) -> None:
    """Every output triangle (also the re-triangulated border pieces) faces the way its surface does."""
    r = analyze(scene(box_on_table("big", (0.06, 0.16, 0.1)), box_on_table("small", (0.04, 0.04, 0.05), x=0.053)),
                end_effectors)
    for s in r.subsurfaces():
        n = np.cross(s.triangles[:, 1] - s.triangles[:, 0], s.triangles[:, 2] - s.triangles[:, 0])
        assert np.all(n @ s.normal > 0), (s.object_id, s.end_effector)


def test_incremental_recomputes_only_the_neighbourhood(end_effectors) -> None:
    a, b = box_on_table("a", (0.06, 0.06, 0.1)), box_on_table("b", (0.06, 0.06, 0.1), x=0.3)
    c = box_on_table("c", (0.06, 0.06, 0.1), x=-0.3)
    first = analyze(scene(a, b, c), end_effectors[:1])
    b_moved = box_on_table("b", (0.06, 0.06, 0.1), x=0.3, y=0.05)
    second = analyze(scene(a, b_moved, c), end_effectors[:1], previous=first)
    assert second.recomputed == {"b"}
    assert second.result(GRIPPER, "a") is first.result(GRIPPER, "a")
    # moving b next to a makes a dirty too, and a loses its +x face
    b_close = box_on_table("b", (0.06, 0.06, 0.1), x=0.06)
    third = analyze(scene(a, b_close, c), end_effectors[:1], previous=second)
    assert third.recomputed == {"a", "b"}
    assert (1, 0, 0) not in normals_of(third.subsurfaces(GRIPPER, "a"))
    full = analyze(scene(a, b_close, c), end_effectors[:1])
    assert normals_of(full.subsurfaces(GRIPPER, "a")) == normals_of(third.subsurfaces(GRIPPER, "a"))


def _same_subsurfaces(x, y) -> bool:
    """Same subsurfaces (mode, contact, assignment, area) and the same 3-D triangles, to 1e-9 m."""
    def key(subs):
        return sorted((s.grasp_mode, s.contact_index, s.assignment_id, round(s.area, 9)) for s in subs)

    def points(subs):
        pts = np.concatenate([s.triangles.reshape(-1, 3) for s in subs]) if subs else np.empty((0, 3))
        return pts[np.lexsort(np.round(pts, 7).T)]

    return key(x) == key(y) and points(x).shape == points(y).shape and np.allclose(points(x), points(y), atol=1e-9)


def test_slid_object_keeps_its_solution_moved_rigidly_and_equal_to_a_cold_run(end_effectors) -> None:
    from gra_ros.core.transforms import rpy_to_matrix

    a, b = box_on_table("a", (0.06, 0.06, 0.1)), box_on_table("b", (0.06, 0.08, 0.1), x=0.3)
    first = analyze(scene(a, b), end_effectors)
    slide = np.array([0.02, 0.05, 0.0])
    slid = SceneObject("b", b.mesh, RigidTransform(rpy_to_matrix(0, 0, 0.4), b.pose.translation + slide))
    second = analyze(scene(a, slid), end_effectors, previous=first)
    assert second.recomputed == {"b"} and second.resolved == set()  # pruned again, Alg. 2 reused
    cold = analyze(scene(a, slid), end_effectors)
    for ee in (e.name for e in end_effectors):
        assert second.result(ee, "b").subsurfaces is not first.result(ee, "b").subsurfaces
        assert _same_subsurfaces(second.subsurfaces(ee, "b"), cold.subsurfaces(ee, "b")), ee
    # b slid against a: both are cut now, so both are solved again, and agree with a cold run
    against = SceneObject("b", b.mesh, RigidTransform(np.eye(3), [0.06, 0.0, b.pose.translation[2]]))
    third = analyze(scene(a, against), end_effectors, previous=second)
    assert third.resolved == {"a", "b"}
    cold = analyze(scene(a, against), end_effectors)
    for ee in (e.name for e in end_effectors):
        for oid in ("a", "b"):
            assert _same_subsurfaces(third.subsurfaces(ee, oid), cold.subsurfaces(ee, oid)), (ee, oid)


def test_moved_turned_and_cut_object_reuses_its_uncut_assignments_and_equals_a_cold_run(end_effectors) -> None:
    """b turns, moves and gets one face cut by a in one step: Alg. 2 runs again for b, but the assignments that do
    not use the cut face come from the memo (turned with b), and everything equals a cold run."""
    from gra_ros.core.transforms import rpy_to_matrix

    a, b = box_on_table("a", (0.06, 0.06, 0.1)), box_on_table("b", (0.06, 0.08, 0.1), x=0.3)
    first = analyze(scene(a, b), end_effectors)
    turn = rpy_to_matrix(0, 0, 0.4)
    corner = turn @ np.array([-0.03, 0.04, 0.0])  # b's (-x, +y) corner, turned
    cut = SceneObject("b", b.mesh, RigidTransform(turn, [0.03 + 0.004 - corner[0], 0.0, b.pose.translation[2]]))
    second = analyze(scene(a, cut), end_effectors, previous=first)
    assert "b" in second.resolved
    cold = analyze(scene(a, cut), end_effectors)
    for ee in (e.name for e in end_effectors):
        for oid in ("a", "b"):
            assert _same_subsurfaces(second.subsurfaces(ee, oid), cold.subsurfaces(ee, oid)), (ee, oid)
        before, after = first.result(ee, "b").memo, second.result(ee, "b").memo
        solved = [v for v in after.mappings.values() if v is not None]
        reused = {id(v) for v in before.mappings.values() if v is not None} & {id(v) for v in solved}
        assert reused and len(reused) < len(solved), ee  # some assignments reused, some solved again
        removed = [sum(p.removed_area for p in r.result(ee, "b").pruned) for r in (first, second)]
        assert removed[1] > removed[0] + 1e-4, ee  # a really cuts b (not only the table)


def test_a_new_instance_of_a_known_mesh_starts_from_its_sibling_and_equals_a_cold_run(end_effectors) -> None:
    """A second box with the first one's mesh joins (turned, elsewhere, and once against a neighbour that cuts
    it): its Alg. 2 starts from the first box's result, and what comes out is what a cold run gives."""
    from gra_ros.core.transforms import rpy_to_matrix

    a = box_on_table("a", (0.06, 0.08, 0.1))
    first = analyze(scene(a), end_effectors)
    z = a.pose.translation[2]
    for name, pose, cut in (("free", RigidTransform(rpy_to_matrix(0, 0, 0.7), [0.3, 0.1, z]), False),
                            ("cut", RigidTransform(np.eye(3), [0.064, 0.0, z]), True)):
        twin = SceneObject("twin", a.mesh, pose)
        second = analyze(scene(a, twin), end_effectors, previous=first)
        cold = analyze(scene(a, twin), end_effectors)
        assert ("twin" in second.resolved) == cut, name  # uncut: the sibling's result, moved rigidly
        for ee in (e.name for e in end_effectors):
            subs = second.subsurfaces(ee, "twin")
            assert subs and {s.object_id for s in subs} == {"twin"}, (name, ee)
            assert _same_subsurfaces(subs, cold.subsurfaces(ee, "twin")), (name, ee)
            assert _same_subsurfaces(second.subsurfaces(ee, "a"), cold.subsurfaces(ee, "a")), (name, ee)


def test_reuse_is_judged_against_what_was_solved_not_the_last_small_step(end_effectors) -> None:
    a = box_on_table("a", (0.06, 0.06, 0.1))
    runs = []
    previous = None
    for step in range(6):  # b shifts along a's +x face 2 um at a time: each step is grid noise, the sum is not
        b = box_on_table("b", (0.06, 0.06, 0.1), x=0.061, y=0.03 + 2e-6 * step)
        previous = analyze(scene(a, b), end_effectors[:1], previous=previous)
        runs.append(previous)
    assert any("a" in r.resolved for r in runs[1:])
    final = runs[-1].result(GRIPPER, "a")
    for now, solved in zip(final.pruned, final.solved_pruned, strict=True):
        assert now.region.symmetric_difference(solved.region).buffer(-2.5e-6).is_empty


def test_changed_parameters_or_end_effectors_invalidate_previous_results(end_effectors) -> None:
    from gra_ros.core.analysis import GraParameters
    from gra_ros.core.constraints import ConstraintParameters

    objects = scene(box_on_table("a", (0.06, 0.06, 0.1)))
    first = analyze(objects, end_effectors[:1])
    strict = GraParameters(constraints=ConstraintParameters(normal_tolerance=np.deg2rad(2.0)))
    assert analyze(objects, end_effectors[:1], strict, previous=first).resolved == {"a"}
    assert analyze(objects, end_effectors[1:], previous=first).resolved == {"a"}
    assert analyze(objects, end_effectors[:1], previous=first).recomputed == set()


def test_unknown_target_raises(end_effectors) -> None:
    with pytest.raises(UnknownObjectError, match="nope"):
        analyze(scene(box_on_table("a", (0.05, 0.05, 0.05))), end_effectors, targets=["nope"])


def test_obstacles_are_never_targets(end_effectors) -> None:
    r = analyze(scene(box_on_table("a", (0.05, 0.05, 0.05))), end_effectors)
    assert all(oid != "table" for _, oid in r.objects)


def test_results_are_immutable(end_effectors) -> None:
    r = analyze(SceneSnapshot.of([box_on_table("a", (0.05, 0.05, 0.05))]), end_effectors[:1])
    with pytest.raises(TypeError):
        r.objects[("x", "y")] = None  # type: ignore[index]
    s = r.subsurfaces()[0]
    with pytest.raises(ValueError):
        s.triangles[0, 0, 0] = 1.0


def test_a_moved_subsurface_is_what_replace_makes_and_recomputes_derived_values(end_effectors) -> None:
    """``GraspableSubsurface.moved`` copies the fields without ``__init__``: every field is what
    ``dataclasses.replace`` with the moved arrays gives, and a value cached on the original (``face_areas``) is
    computed again for the copy, from its own triangles."""
    import dataclasses

    r = analyze(SceneSnapshot.of([box_on_table("a", (0.05, 0.05, 0.05))]), end_effectors[:1])
    s = r.subsurfaces()[0]
    cached = s.face_areas  # cached on the original
    motion = RigidTransform.from_pose([0.1, -0.2, 0.03], [0.0, 0.0, 0.3826834, 0.9238795])
    moved = s.moved(motion, object_id="b")
    expected = dataclasses.replace(s, normal=motion.apply_vectors(s.normal), triangles=motion.apply(s.triangles),
                                   frame=s.frame.transformed(motion), object_id="b",
                                   frame_triangles=motion.apply(s.frame_triangles))
    for f in dataclasses.fields(s):
        a, b = getattr(moved, f.name), getattr(expected, f.name)
        if isinstance(a, np.ndarray):
            assert np.array_equal(a, b), f.name
        elif f.name == "frame":
            assert np.array_equal(a.origin, b.origin) and np.array_equal(a.axes, b.axes)
        else:
            assert a is b or a == b, f.name
    assert "face_areas" not in vars(moved) and np.array_equal(moved.face_areas, expected.face_areas)
    assert moved.face_areas is not cached


def test_display_triangles_cover_the_region_just_above_the_mesh(end_effectors) -> None:
    from gra_ros.core.planar import display_triangles, triangle_areas

    can = SceneObject("can", primitive_mesh({"cylinder": {"radius": 0.033, "height": 0.12, "sections": 64}}),
                      RigidTransform(np.eye(3), [0.1, 0, 0.06]))
    r = analyze(scene(can, box_on_table("box", (0.06, 0.06, 0.1), x=-0.1)), end_effectors[:1])
    for s in r.subsurfaces():
        tris = display_triangles(s.region, s.frame, s.surface.tri2d, s.frame_triangles)
        assert tris.shape[0] < max(s.triangles.shape[0], 8) * 4
        assert abs(triangle_areas(tris).sum() - s.area) < 0.1 * s.area  # same region, lighter triangulation
        obj = r.objects[(s.end_effector, s.object_id)]
        local = (can if s.object_id == "can" else box_on_table("box", (0.06, 0.06, 0.1), x=-0.1)).pose.inverse()
        pts = local.apply(tris.reshape(-1, 3))
        if s.object_id == "can":  # 1 mm outside the side (or above the top), never inside
            radial = np.linalg.norm(pts[:, :2], axis=1)
            assert np.all((radial > 0.0325) & (radial < 0.0345)) or np.all(pts[:, 2] > 0.06), obj.object_id


def test_display_triangles_of_many_regions_are_each_ones_own(end_effectors) -> None:
    """Regions drawn together (several per surface, surfaces of several objects, an empty one, a tiny one that a
    coarse simplification reduces to a triangle) get exactly the triangles each gets alone: nothing of one region
    lands in another."""
    from gra_ros.core.planar import EMPTY, DisplayRegion, display_triangles_of

    can = SceneObject("can", primitive_mesh({"cylinder": {"radius": 0.033, "height": 0.12, "sections": 64}}),
                      RigidTransform(np.eye(3), [0.1, 0, 0.06]))
    r = analyze(scene(can, box_on_table("box", (0.06, 0.06, 0.1), x=-0.1)), end_effectors)
    subs = r.subsurfaces()
    items = [DisplayRegion(s.region, s.surface.frame, s.surface.tri2d, s.surface.triangles) for s in subs]
    tiny = subs[0].region.centroid.buffer(1e-4)
    items[3:3] = [items[0]._replace(region=EMPTY), items[0]._replace(region=tiny)]
    assert len({id(i.tri2d) for i in items}) > 5 and len(items) > len({id(i.tri2d) for i in items})
    for simplify in (0.0, 0.01):
        together = display_triangles_of(items, simplify=simplify)
        assert together[3].shape == (0, 3, 3) and together[4].shape[0] >= 1
        for item, tris in zip(items, together, strict=True):
            alone = display_triangles_of([item], simplify=simplify)[0]
            assert tris.shape == alone.shape and tris.tobytes() == alone.tobytes()
        assert sum(t.shape[0] for t in together) > len(items)


def _random_sweep(rng: np.random.Generator):
    """A sweep's setting at random: source and destination plane frames near the origin and a unit direction."""
    from gra_ros.core.planar import PlaneFrame

    src = PlaneFrame.from_normal(rng.normal(0, 0.05, 3), rng.normal(size=3))
    dst = PlaneFrame.from_normal(rng.normal(0, 0.05, 3), rng.normal(size=3))
    direction = rng.normal(size=3)
    return src, dst, direction / np.linalg.norm(direction)


def test_the_sweep_pre_test_bounds_every_sweep_it_lets_through_and_only_drops_empty_ones() -> None:
    """Alg. 2's pre-test drops a candidate without the polygon sweep when the sweep's box misses the other region
    or no source point travels a distance in range. Checked against the exact ``sweep_onto`` on random planes,
    regions (triangles and boxes), directions and ranges: the exact sweep lies inside ``swept_bounds``, and it is
    empty whenever the corners' travel misses the range."""
    import shapely

    from gra_ros.core.constraints import sweep_map, sweep_onto, swept_bounds

    rng = np.random.default_rng(11)
    checked = empty = 0
    for _ in range(300):
        src, dst, direction = _random_sweep(rng)
        corners = rng.uniform(-0.04, 0.04, (3, 2))
        region = shapely.Polygon(corners) if rng.random() < 0.5 else shapely.box(*corners[0], *(corners[0] + 0.01))
        lo = rng.uniform(-0.1, 0.1)
        hi = lo + rng.uniform(0.0, 0.08)
        mapping = sweep_map(src, dst, direction)
        swept = sweep_onto(src, region, dst, direction, lo, hi)
        if mapping is None:
            assert swept.is_empty
            continue
        box = swept_bounds(mapping, region.bounds)
        if not swept.is_empty:
            lows, highs = np.array(swept.bounds[:2]), np.array(swept.bounds[2:])
            assert np.all(box[0] - 1e-6 <= lows) and np.all(highs <= box[1] + 1e-6)
            checked += 1
        b = region.bounds
        travel = mapping.alpha + np.array([[b[0], b[1]], [b[2], b[1]], [b[0], b[3]], [b[2], b[3]]]) @ mapping.beta
        if travel.max() < lo - 1e-6 or travel.min() > hi + 1e-6:
            assert swept.is_empty
            empty += 1
    assert checked > 30 and empty > 30, (checked, empty)


def test_the_per_pair_sweep_test_agrees_with_the_batched_one_and_never_drops_a_sweep_that_meets() -> None:
    """``refine_assignment``'s per-pair test (plain floats) and the batched one (numpy) decide alike on random
    planes, regions, slacks and ranges, and a pair they drop has an exact sweep (widened by the slack) that misses
    the destination region."""
    import shapely

    from gra_ros.core.constraints import _boxes_miss, _corners, _misses, sweep_map, sweep_onto, swept_bounds

    rng = np.random.default_rng(12)
    dropped = kept = 0
    for _ in range(1000):
        src, dst, direction = _random_sweep(rng)
        region = shapely.Polygon(rng.uniform(-0.04, 0.04, (3, 2)))
        target = shapely.box(*(c := rng.uniform(-0.08, 0.04, 2)), *(c + rng.uniform(0.005, 0.08, 2)))
        lo = rng.uniform(-0.1, 0.05)
        hi = lo + rng.uniform(0.0, 0.2)
        slack = float(rng.choice([0.0, rng.uniform(0.0, 0.01)]))
        mapping = sweep_map(src, dst, direction)
        if mapping is None:
            continue
        if rng.random() < 0.5:  # a target just beside the image's box, on a random side, within about the slack
            box = swept_bounds(mapping, region.bounds)
            gap, axis = rng.uniform(0.0, 2.0 * slack + 4e-6), int(rng.integers(2))
            low = box[0].copy()
            low[axis] = box[1][axis] + gap
            if rng.random() < 0.5:
                low[axis] = box[0][axis] - gap - 0.01
            target = shapely.box(*low, *(low + 0.01))
        one = _misses(mapping, region, target, slack, (lo, hi))
        batched = _boxes_miss(np.array([mapping.alpha]), mapping.beta[None], mapping.matrix[None],
                              mapping.offset[None], _corners(region.bounds)[None], np.array([target.bounds]),
                              np.array([slack]), (lo, hi))[0]
        assert one == bool(batched)
        if one:
            swept = sweep_onto(src, region, dst, direction, lo, hi)
            assert swept.is_empty or not swept.buffer(slack).intersects(target)
            dropped += 1
        else:
            kept += 1
    assert dropped > 100 and kept > 50, (dropped, kept)


def test_candidates_dropped_by_the_batched_sweep_test_are_rejected_by_the_exact_refinement(end_effectors) -> None:
    """Alg. 2 drops, in one array pass, the MATCH candidates whose sweeps certainly miss (``sweeps_miss``), and
    refines only the rest with polygons. Every candidate it drops must also fail the exact refinement, for both
    hands on a torus (curved strips all round); and it must drop most of those that fail (it is what keeps curved
    objects cheap)."""
    from gra_ros.core.constraints import ConstraintParameters, match_surfaces, refine_assignment, sweeps_miss

    torus = SceneObject("torus", primitive_mesh({"torus": {"major": 0.05, "minor": 0.015}}),
                        RigidTransform(np.eye(3), [0, 0, 0.015]))
    params = ConstraintParameters()
    r = analyze(scene(torus), end_effectors)
    dropped = failed = 0
    for ee in end_effectors:
        delta = ee.tolerance(params.normal_tolerance)
        pruned = r.result(ee.name, "torus").pruned
        for mode in ee.modes:
            cands = match_surfaces(mode, pruned, delta, params)
            dead = sweeps_miss(mode, cands, pruned, params)
            exact = np.array([refine_assignment(mode, c, pruned, params) is None for c in cands], dtype=bool)
            assert not (dead & ~exact).any(), (ee.name, mode.name)
            dropped += int(dead.sum())
            failed += int(exact.sum())
    assert dropped > 0.5 * failed > 200, (dropped, failed)


def test_alg2_per_mesh_is_shared_by_every_scene_and_equals_alg2_on_that_scene_alone(end_effectors,
                                                                                    monkeypatch) -> None:
    """MATCH on a mesh's surfaces, and the refinement of every assignment whose surfaces no neighbour reaches,
    are computed once per mesh (``constraints.mesh_solve``) and shared by every scene: a mug seen alone, then in
    a scene turned, elsewhere and cut by a box against its side, refines only what the cut changed, and each of
    its subsurfaces equals what Alg. 2 on that scene's pruned surfaces alone (MATCH on them, every assignment
    refined) gives."""
    from pathlib import Path

    import gra_ros.core.constraints as constraints
    from gra_ros.core.constraints import (
        ConstraintParameters,
        match_surfaces,
        mesh_match,
        satisfy_constraints,
        scene_candidates,
    )
    from gra_ros.core.mesh import load_mesh
    from gra_ros.core.transforms import rpy_to_matrix

    mug_mesh = load_mesh(Path(__file__).resolve().parents[1] / "data" / "meshes" / "ycb_025_mug.obj")
    lift = -float(mug_mesh.vertices[:, 2].min())
    cache = ClusteringCache()
    alone = SceneObject("mug", mug_mesh, RigidTransform(np.eye(3), [0.0, 0.0, lift]))
    analyze(scene(alone), end_effectors, cache=cache)

    refined = []
    original = constraints.refine_assignment
    monkeypatch.setattr(constraints, "refine_assignment", lambda *a, **k: refined.append(1) or original(*a, **k))
    turn = rpy_to_matrix(0, 0, 2.1)
    mug = SceneObject("mug", mug_mesh, RigidTransform(turn, [0.2, -0.1, lift]))
    side = float(mug.bounds[1][0])
    block = box_on_table("block", (0.05, 0.12, 0.12), x=side + 0.025 - 0.002, y=-0.1)  # pushed 2 mm into it
    result = analyze(scene(mug, block), end_effectors, targets=["mug"], cache=cache)
    shared_refines = len(refined)

    params = ConstraintParameters()
    refined.clear()
    for ee in end_effectors:
        r = result.result(ee.name, "mug")
        assert any(not p.uncut for p in r.pruned) and any(p.uncut for p in r.pruned), ee.name  # cut, partly
        alone_subs, _ = satisfy_constraints("mug", mug.pose, r.pruned, ee, params)
        surfaces = cache.get(mug_mesh, ee.contact_radius, ClusteringParameters(), ee.line_contact_radius).surfaces
        delta = ee.tolerance(params.normal_tolerance)
        for mode in ee.modes:  # the mesh's MATCH, turned and filtered for this scene, is MATCH on this scene
            here = match_surfaces(mode, r.pruned, delta, params)
            shared = scene_candidates(mode, mesh_match(mode, surfaces, delta, params), r.pruned, len(surfaces),
                                      turn, params)
            assert [(c.mapping, c.order, c.angles) for c in here] == [(c.mapping, c.order, c.angles) for c in shared]
            assert np.allclose([c.error for c in here], [c.error for c in shared], atol=1e-9)
            assert np.allclose([c.rotation for c in here], [c.rotation for c in shared], atol=1e-9)
        assert r.subsurfaces and _same_subsurfaces(r.subsurfaces, alone_subs), ee.name
    assert 0 < shared_refines < 0.5 * len(refined), (shared_refines, len(refined))


def _filtered_normals_reference(normals, areas, faces, cos_limit, iterations):
    """The bilateral normal filter written with scipy's sparse product, as clustering had it before its kernel."""
    from scipy import sparse

    f = len(faces)
    incidence = sparse.csr_matrix((np.ones(3 * f), (np.repeat(np.arange(f), 3), faces.reshape(-1))))
    adjacency = (incidence @ incidence.T).tocoo()
    rows, cols = adjacency.row, adjacency.col
    current = normals
    for _ in range(iterations):
        agree = np.einsum("ij,ij->i", current[rows], current[cols]) >= cos_limit
        w = sparse.csr_matrix((areas[cols[agree]], (rows[agree], cols[agree])), shape=(f, f))
        summed = w @ current
        current = summed / np.maximum(np.linalg.norm(summed, axis=1, keepdims=True), 1e-300)
    return current


@pytest.mark.parametrize("shape", ["noisy_sphere", "box", "noisy_cylinder"])
def test_the_normal_filter_kernel_gives_the_sparse_products_bits(shape) -> None:
    """Clustering's normal filter (one numba loop over the neighbour rows) against the sparse-matrix formulation it
    replaced: the same sums in the same order, so the same bits, on smooth, sharp-edged and scan-like surfaces."""
    import trimesh

    from gra_ros.core.clustering import _filtered_normals, _welded_faces
    from gra_ros.core.mesh import mesh_from_arrays

    rng = np.random.default_rng(5)
    made = {"noisy_sphere": lambda: trimesh.creation.icosphere(4, 0.05),
            "box": lambda: trimesh.creation.box(extents=[0.06, 0.04, 0.1]).subdivide().subdivide(),
            "noisy_cylinder": lambda: trimesh.creation.cylinder(0.012, 0.1, sections=48)}[shape]()
    vertices = made.vertices + (0.0 if shape == "box" else rng.normal(0.0, 2e-4, made.vertices.shape))
    mesh = mesh_from_arrays(vertices, made.faces)
    params = ClusteringParameters()
    faces = _welded_faces(mesh)
    got = _filtered_normals(mesh, faces, params)
    want = _filtered_normals_reference(mesh.face_normals, mesh.face_areas, faces, np.cos(params.smoothing_angle),
                                       params.smoothing_iterations)
    assert got.tobytes() == np.ascontiguousarray(want).tobytes()


def test_the_sweep_map_lands_each_point_where_it_meets_the_destination_plane() -> None:
    """``sweep_map`` against the geometry it stands for, on random planes and directions: a source point q moved
    along the direction by its travel t lies on the destination plane, at the map's image in that plane's axes
    (the reference intersects the line with the plane on its own)."""
    from gra_ros.core.constraints import sweep_map

    rng = np.random.default_rng(13)
    mapped = 0
    for _ in range(500):
        src, dst, direction = _random_sweep(rng)
        mapping = sweep_map(src, dst, direction)
        if mapping is None:
            assert abs(dst.normal @ direction) < 1e-6 or abs(src.normal @ direction) < 1e-6
            continue
        for xy in rng.uniform(-0.05, 0.05, (4, 2)):
            q = src.origin + xy[0] * src.axes[0] + xy[1] * src.axes[1]
            t = (dst.normal @ (dst.origin - q)) / (dst.normal @ direction)  # line meets plane
            landed = q + t * direction
            image = mapping.matrix @ xy + mapping.offset
            assert abs(mapping.alpha + mapping.beta @ xy - t) <= 1e-9 * max(1.0, abs(t))
            assert np.allclose(dst.axes[:2] @ (landed - dst.origin), image, atol=1e-9 * max(1.0, abs(t)))
        mapped += 1
    assert mapped > 400


def test_snap_affine_gives_the_bits_of_snapping_shapelys_affine_image() -> None:
    """``snap_affine`` rounds a sweep's image straight from the transformed coordinates: the same bits (WKB) as
    ``snap(affinity.affine_transform(...))`` on random polygons, with holes, multipolygons and long rings (the
    paths it hands to ``snap``), and maps that put vertices on grid halves."""
    import shapely
    from shapely import affinity

    from gra_ros.core.planar import snap, snap_affine

    rng = np.random.default_rng(14)
    shapes = []
    for _ in range(150):
        centre = rng.uniform(-0.05, 0.05, 2)
        ring = shapely.Polygon(centre + rng.uniform(0.004, 0.02) * np.c_[np.cos(t := np.sort(rng.uniform(0, 6.28, 9))),
                                                                            np.sin(t)])
        shapes.append(ring)
        shapes.append(ring.buffer(0.003, quad_segs=int(rng.integers(1, 90))))  # up to ~400 vertices
        shapes.append(shapely.box(*centre, *(centre + 0.02)).difference(shapely.box(*(centre + 0.005),
                                                                                     *(centre + 0.01))))
        shapes.append(shapely.MultiPolygon([shapely.box(*centre, *(centre + 0.01)),
                                            shapely.box(*(centre + 0.02), *(centre + 0.03))]))
    for geom in shapes:
        m = rng.normal(size=(2, 2))
        coefficients = [*m.ravel().tolist(), *rng.uniform(-0.1, 0.1, 2).tolist()]
        if rng.random() < 0.2:
            coefficients = [1.0, 0.0, 0.0, 1.0, 0.5e-6, -1.5e-6]  # every vertex moves by grid halves
        expected = snap(affinity.affine_transform(geom, coefficients))
        assert shapely.to_wkb(snap_affine(geom, coefficients)) == shapely.to_wkb(expected)
    assert snap_affine(shapely.Polygon(), [1.0, 0.0, 0.0, 1.0, 0.0, 0.0]).is_empty


def test_match_keys_group_rows_by_their_bits_even_when_hashes_collide() -> None:
    """MATCH's dedupe key (``row_classes``) numbers rows by a hash of their bits: it must group exactly as a
    byte-wise ``np.unique`` of the rows does, on rows with many repeats, and also on two different rows built to
    have the same hash (then it falls back to the byte-wise grouping)."""
    from gra_ros.core.constraints import ROW_HASH, row_classes

    def same_grouping(a: np.ndarray, b: np.ndarray) -> bool:  # equal partitions, whatever the numbering
        return len(set(zip(a.tolist(), b.tolist(), strict=True))) == len(set(a.tolist())) == len(set(b.tolist()))

    def bytewise(rows: np.ndarray) -> np.ndarray:
        return np.unique(rows.view(np.dtype((np.void, 8 * rows.shape[1]))).ravel(), return_inverse=True)[1].ravel()

    rng = np.random.default_rng(15)
    table = np.round(rng.uniform(-1, 1, (40, 7)), 3)
    table[:, :2] = rng.integers(0, 9, (40, 2))  # surfaces, as MATCH's rows start
    rows = table[rng.integers(0, 40, 5000)]
    classes = row_classes(rows)
    assert len(set(classes.tolist())) <= 40 and same_grouping(classes, bytewise(rows))

    # two rows whose bits differ but hash alike: d0 * m0 + d1 * m1 = 0 modulo 2**64
    bits = rng.integers(0, 2**62, (3, 2), dtype=np.uint64)
    step = np.uint64(4096)
    inverse = pow(int(ROW_HASH[1]), -1, 2**64)
    bits[1] = bits[0] + np.array([step, np.uint64((-int(step) * int(ROW_HASH[0]) * inverse) % 2**64)], dtype=np.uint64)
    colliding = bits.view(np.float64)
    hashed = (bits * ROW_HASH[:2]).sum(axis=1, dtype=np.uint64)
    assert hashed[0] == hashed[1] and not np.array_equal(bits[0], bits[1])
    classes = row_classes(colliding)
    assert classes[0] != classes[1] and same_grouping(classes, bytewise(colliding))


def test_assignments_are_grouped_and_ordered_as_numpy_orders_the_rows() -> None:
    """MATCH groups its hits by assignment (the surfaces' tuple) in lexicographic order; ``_sorted_rows`` reads
    the rows as numbers to sort them once: the same groups, order and inverse as ``np.unique(axis=0)``, for one
    to four contacts, and past 64 bits (its fallback)."""
    from gra_ros.core.constraints import _sorted_rows

    rng = np.random.default_rng(16)
    for k, high in ((1, 50), (2, 600), (3, 6000), (4, 40), (4, 2**20)):
        rows = rng.integers(0, high, (3000, k))[rng.integers(0, 3000, 9000)]
        groups, inverse = _sorted_rows(rows)
        expected, expected_inverse = np.unique(rows, axis=0, return_inverse=True)
        assert np.array_equal(groups, expected) and np.array_equal(inverse, expected_inverse.ravel())
        assert np.array_equal(groups[inverse], rows)
    assert _sorted_rows(np.empty((0, 2), dtype=np.intp))[0].shape == (0, 2)


def test_the_sweep_pairs_plain_float_arithmetic_agrees_with_numpy() -> None:
    """``_sweep_pairs`` computes each pair's direction, its cosine to the plane and the sweep cache's rounded key
    in plain floats, summed in order: within an ulp or two of numpy's ``linalg.norm`` and ``@`` on 3-vectors
    (whose BLAS kernel may round the last bit either way from one process to the next: seen in CI, so plain
    floats are also the deterministic choice), and the key exactly ``np.round(.., 9)``'s, on random vectors over
    six decades."""
    import math

    rng = np.random.default_rng(17)
    for _ in range(20_000):
        d = rng.normal(size=3) * 10 ** rng.uniform(-5, 1)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        x, y, z = d.tolist()
        norm = math.sqrt(x * x + y * y + z * z)
        assert abs(norm - float(np.linalg.norm(d))) <= 2 * math.ulp(norm)
        sd = d / norm
        a, b, c = sd.tolist()
        nx, ny, nz = n.tolist()
        assert abs(nx * a + ny * b + nz * c - float(n @ sd)) <= 4 * math.ulp(1.0)
        assert tuple(round(v * 1e9) / 1e9 for v in (a, b, c)) == tuple(np.round(sd, 9).tolist())


def test_fewer_rotations_per_assignment_refine_a_subset_and_cached_solves_keep_them_apart(end_effectors) -> None:
    """``rotations_per_assignment`` (and the curved one) bound how many hand rotations Alg. 2 refines per
    assignment; each assignment's regions are the union over those refined, so fewer rotations can only give less
    area per end-effector, object and mode (the speed / area knob of the README's table), and a run with other
    values on the same caches computes its own: the same bytes as on fresh ones."""
    from gra_ros.core.analysis import GraParameters
    from gra_ros.core.constraints import ConstraintParameters

    bar = SceneObject("bar", primitive_mesh({"cylinder": {"radius": 0.01, "height": 0.2}}),
                      RigidTransform(np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]), [-0.15, 0.0, 0.01]))
    sc = scene(box_on_table("box", (0.05, 0.07, 0.12)), bar)
    ees = end_effectors
    few = GraParameters(constraints=ConstraintParameters(rotations_per_assignment=1,
                                                         curved_rotations_per_assignment=1))
    shared = ClusteringCache()
    default = analyze(sc, ees, cache=shared)
    after = analyze(sc, ees, few, cache=shared)  # the same caches, other Alg. 2 parameters
    alone = analyze(sc, ees, few, cache=ClusteringCache())

    def areas(result) -> dict:
        out: dict = {}
        for s in result.subsurfaces():
            key = (s.end_effector, s.object_id, s.grasp_mode)
            out[key] = out.get(key, 0.0) + s.area
        return out

    many, one = areas(default), areas(after)
    assert set(one) <= set(many)
    for key, area in one.items():
        assert area <= many[key] * (1 + 1e-9), key
    assert sum(one.values()) < 0.9 * sum(many.values())  # the hand's tripods on the box: 182 against 606 cm^2
    assert [(s.end_effector, s.object_id, s.grasp_mode, s.area, s.region.wkb) for s in after.subsurfaces()] == \
        [(s.end_effector, s.object_id, s.grasp_mode, s.area, s.region.wkb) for s in alone.subsurfaces()]


def test_a_refinement_on_parallel_planes_stops_at_its_fixed_point(end_effectors, monkeypatch) -> None:
    """Two contacts on parallel faces (a box across its width, cut by a turned neighbour leaning on it): each such
    refinement stops after one pass, where each region is the other's image under its sweep (the fixed point: a
    pad on any point of one has its partner's disk on the other), up to the openings' simplification; a pair with
    slack (a curved strip) or another footprint is not settled so."""
    from dataclasses import replace

    from gra_ros.core import constraints as c
    from gra_ros.core.planar import GRID, SIMPLIFY_TOLERANCE
    from gra_ros.core.transforms import rpy_to_matrix

    settled: list = []
    refine = c.refine_assignment

    def recording(mode, cand, pruned, params, sweeps=None, opened=None):
        regions = refine(mode, cand, pruned, params, sweeps, opened)
        surf = [pruned[s] for s in cand.mapping]
        pos = [cand.rotation @ mode.contact_pose(j, cand.angles[j]).position for j in range(len(mode.contacts))]
        pairs = c._sweep_pairs(mode, cand, surf, pos, params)
        if regions is not None and c._settled_in_one_pass(surf, pairs, {}):
            one = refine(mode, cand, pruned, replace(params, passes=1))
            settled.append((surf, pairs, regions, one))
        return regions

    monkeypatch.setattr(c, "refine_assignment", recording)
    turned = SceneObject("leaning", primitive_mesh({"box": [0.04, 0.04, 0.1]}),
                         RigidTransform(rpy_to_matrix(0.0, 0.0, np.deg2rad(30.0)), [0.051, 0.0, 0.05]))
    analyze(scene(box_on_table("box", (0.06, 0.06, 0.10)), turned), end_effectors[:1], cache=ClusteringCache())
    assert len(settled) >= 4
    for surf, pairs, regions, one in settled:
        assert [r.wkb for r in regions] == [r.wkb for r in one]  # it stopped after its first pass
        back = pairs[1]  # contact 0's region carried onto contact 1's plane
        image = c.sweep_along(c.sweep_map(surf[back.j].frame, surf[back.i].frame, back.direction), regions[0],
                              back.edge.min_distance, back.edge.max_distance)
        assert regions[1].hausdorff_distance(image) <= 2 * SIMPLIFY_TOLERANCE + 2 * GRID
    surf, pairs, _, _ = settled[0]
    assert not c._settled_in_one_pass(surf, [pairs[0]._replace(slack=1e-3), pairs[1]], {})
    assert not c._settled_in_one_pass([surf[0], _with_footprint(surf[1], 0.5 * surf[1].surface.footprint)], pairs, {})


def _with_footprint(pruned, footprint: float):
    """``pruned`` whose surface holds another footprint (the rest as it is)."""
    from dataclasses import replace

    return replace(pruned, surface=replace(pruned.surface, footprint=footprint))


RACE = """
import sys, threading
import numpy as np, shapely
from gra_ros.core import planar

# a grid of small triangles just above a plane, and per round a fresh prepared star-shaped region among them
x, y = np.meshgrid(np.linspace(-0.05, 0.05, 16), np.linspace(-0.05, 0.05, 16))
corners = np.stack([x.ravel(), y.ravel(), np.full(x.size, 0.001)], axis=1)
tris = np.stack([corners, corners + [0.004, 0.0, 0.0], corners + [0.0, 0.004, 0.0]], axis=1)
angles = np.linspace(0.0, 2.0 * np.pi, 400, endpoint=False)
for k in range(int(sys.argv[1])):
    radius = 0.04 + 0.005 * np.sin(7 * angles + k)
    within = shapely.Polygon(np.c_[radius * np.cos(angles), radius * np.sin(angles)])
    shapely.prepare(within)
    start = threading.Barrier(2)

    def prune():
        start.wait()
        planar.slab_shadow(tris, 0.0, 0.02, within=within, interior=True)

    threads = [threading.Thread(target=prune) for _ in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
print("ok")
"""


def test_two_threads_pruning_against_one_prepared_region_at_once_do_not_crash() -> None:
    """The node's analysis thread and its service thread prune the same cached surfaces: two threads at once query
    one prepared region. GEOS builds a prepared geometry's indexes on first use without a lock and shapely drops
    the GIL meanwhile, which crashed the node (SIGSEGV, found by the suite). Two threads race on 300 fresh
    prepared regions here, in a process of their own; without ``planar.PREPARED_LOCK`` it crashed in each of three
    runs within its first second."""
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-c", RACE, "300"], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0 and done.stdout.strip() == "ok", (done.returncode, done.stderr[-2000:])


@pytest.mark.parametrize("count", [12, 300])  # 300: past the size from which the box test takes its kernel
def test_neighbours_are_the_objects_whose_vertices_come_within_the_contact_width(count) -> None:
    """Pruning's neighbours of each object in a crowd of random boxes (some touching, some apart, one exactly the
    width away) against the test's own check on the world vertices: boxes within ``width`` on every axis."""
    from gra_ros.core.pruning import neighbours

    rng = np.random.default_rng(3)
    objects = [SceneObject(f"o{k}", primitive_mesh({"box": rng.uniform(0.01, 0.05, 3).tolist()}),
                           RigidTransform(np.eye(3), rng.uniform(-0.15, 0.15, 3) * (count / 12) ** (1 / 3)))
               for k in range(count)]
    width = 0.02
    first = objects[0].mesh.vertices[:, 0].max() + objects[0].pose.translation[0]  # one box at exactly the width
    half = objects[1].mesh.vertices[:, 0].max()
    objects[1] = SceneObject("o1", objects[1].mesh, RigidTransform(
        np.eye(3), [first + width + half, *objects[0].pose.translation[1:]]))
    low = np.array([o.mesh.vertices.min(axis=0) + o.pose.translation for o in objects])
    high = np.array([o.mesh.vertices.max(axis=0) + o.pose.translation for o in objects])
    for k, target in enumerate(objects):
        near = np.all((low <= high[k] + width) & (high >= low[k] - width), axis=1)
        expected = [o.id for o, hit in zip(objects, near, strict=True) if hit and o.id != target.id]
        assert [o.id for o in neighbours(target, objects, width)] == expected, target.id
    assert "o1" in [o.id for o in neighbours(objects[0], objects, width)]
    assert neighbours(objects[0], [objects[0]], width) == [] and neighbours(objects[0], [], width) == []


def test_boxes_of_any_size_share_matchs_normal_work_and_keep_their_own_reach(end_effectors, monkeypatch) -> None:
    """Small surface sets (primitives) share MATCH's normal matching by orientation (``ORIENTED_MATCH``) and apply
    their own reach test to the shared hits. Boxes of three sizes, one of them wider than the gripper opens: each
    gets the candidates of MATCH run without sharing (bits, order), the boxes after the first read the shared
    entry, and the gripper's pinches are exactly the opposite faces whose separation is within its opening
    (the box's own dimensions)."""
    from gra_ros.core import constraints
    from gra_ros.core.analysis import GraParameters
    from gra_ros.core.pruning import prune_object

    params = GraParameters()
    sizes = ([0.03, 0.05, 0.2], [0.04, 0.07, 0.12], [0.02, 0.11, 0.09])  # 0.11 and 0.12: wider than 85 mm

    def candidates(shared: bool) -> dict:
        out = {}
        monkeypatch.setattr(constraints, "SHARED_MATCH_SURFACES", 16 if shared else -1)
        for e in end_effectors:
            delta = e.tolerance(params.constraints.normal_tolerance)
            for n, size in enumerate(sizes):
                obj = SceneObject(f"box{n}", primitive_mesh({"box": size}), RigidTransform(np.eye(3), [0, 0, 0]))
                surfaces = cluster_mesh(obj.mesh, e.contact_radius, params.clustering, e.line_contact_radius)
                pruned = prune_object(obj, surfaces, [obj], e.contact_width, params.pruning_tolerance)
                for mode in e.modes:
                    found = constraints.match_surfaces(mode, pruned, delta, params.constraints)
                    out[e.name, n, mode.name] = (pruned, [(c.mapping, c.rotation.tobytes(), c.angles, c.error,
                                                           c.order) for c in found])
        return out

    constraints.ORIENTED_MATCH.clear()
    shared = candidates(True)
    hits = constraints.ORIENTED_MATCH.hits
    assert hits >= (len(sizes) - 1) * sum(len({constraints._mcg_signature(m) for m in e.modes})
                                          for e in end_effectors)
    alone = candidates(False)
    assert constraints.ORIENTED_MATCH.hits == hits  # (not read without sharing)
    assert {k: v[1] for k, v in shared.items()} == {k: v[1] for k, v in alone.items()}

    # the gripper's pinches: opposite faces no further apart than its opening, from the boxes' dimensions
    gripper = next(e for e in end_effectors if e.name == GRIPPER)
    for n, size in enumerate(sizes):
        for mode in gripper.modes:
            pruned, found = shared[GRIPPER, n, mode.name]
            edge = mode.edge(0, 1)
            axis_of = [int(np.argmax(np.abs(p.normal))) for p in pruned]
            expected = {frozenset((a, b)) for a in range(len(pruned)) for b in range(len(pruned))
                        if a != b and axis_of[a] == axis_of[b] and pruned[a].normal @ pruned[b].normal < 0
                        and edge.min_distance <= size[axis_of[a]] <= edge.max_distance}
            assert {frozenset(f[0]) for f in found} == expected
            assert len(expected) == sum(d <= edge.max_distance for d in size) > 0

    # equal normals, other in-plane axes (the spin's zero): another entry, not the first box's hand rotations
    from dataclasses import replace

    from gra_ros.core.planar import PlaneFrame
    from gra_ros.core.transforms import rotations_about_axis

    pruned = shared[GRIPPER, 0, gripper.modes[0].name][0]
    turned = [replace(p, frame=PlaneFrame(p.frame.origin, p.frame.axes @ rotations_about_axis(
        p.normal, np.array([0.5]))[0].T)) for p in pruned]
    delta = gripper.tolerance(params.constraints.normal_tolerance)
    for sharing in (16, -1):
        monkeypatch.setattr(constraints, "SHARED_MATCH_SURFACES", sharing)
        found = constraints.match_surfaces(gripper.modes[0], turned, delta, params.constraints)
        rotations = [c.rotation.tobytes() for c in found]
        if sharing > 0:
            first = rotations
    assert first == rotations and rotations != [f[1] for f in shared[GRIPPER, 0, gripper.modes[0].name][1]]
