"""GRA on real scanned meshes from ../shared/meshes (skipped cleanly when absent), and invariance properties."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from conftest import shared_mesh
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from scenes import box_on_table, scene

from gra_ros.core.analysis import analyze
from gra_ros.core.mesh import load_mesh
from gra_ros.core.scene import SceneObject
from gra_ros.core.transforms import RigidTransform, rpy_to_matrix

pytestmark = pytest.mark.meshes


def on_table(oid: str, name: str) -> SceneObject:
    mesh = load_mesh(shared_mesh(name))
    return SceneObject(oid, mesh, RigidTransform(np.eye(3), [0, 0, -mesh.bounds[0, 2]]))


def assert_on_mesh_and_inside_parent(result, obj: SceneObject) -> None:
    """Every subsurface point lies on the object's mesh, and inside its parent surface: it projects into the
    parent's 2-D region (up to the opening's simplification tolerance) and lies on one of the parent's own
    triangles. trimesh answers each end-effector's distinct points, and each parent's, in one query."""
    import trimesh

    tm = trimesh.Trimesh(obj.mesh.vertices, obj.mesh.faces, process=False)
    to_object = obj.pose.inverse()
    for (ee, oid), r in result.objects.items():
        if oid != obj.id or not r.subsurfaces:
            continue
        points = np.unique(np.concatenate([s.triangles.reshape(-1, 3) for s in r.subsurfaces]), axis=0)
        _, dist, _ = trimesh.proximity.closest_point(tm, to_object.apply(points))
        assert dist.max() <= 1e-6, (ee, dist.max())
        for index in sorted({s.surface_index for s in r.subsurfaces}):
            world = np.unique(np.concatenate([s.triangles.reshape(-1, 3) for s in r.subsurfaces
                                              if s.surface_index == index]), axis=0)
            parent = next(p for p in r.pruned if p.surface.index == index)
            xy = parent.frame.to_local(world)[:, :2]
            assert shapely.contains_xy(parent.surface.region.buffer(5e-4), xy[:, 0], xy[:, 1]).all()
            parent_mesh = trimesh.Trimesh(parent.surface.triangles.reshape(-1, 3),
                                          np.arange(3 * len(parent.surface.triangles)).reshape(-1, 3), process=False)
            _, pd, _ = trimesh.proximity.closest_point(parent_mesh, to_object.apply(world))
            assert pd.max() <= 1e-6, (ee, index, pd.max())


@pytest.mark.parametrize(("name", "min_area_cm2"), [("ycb_003_cracker_box.obj", 300), ("ycb_025_mug.obj", 40),
                                                     ("bullet_teddy_bear.obj", 20)])
def test_real_meshes_have_plausible_surfaces(end_effectors, name, min_area_cm2) -> None:
    obj = on_table("obj", name)
    result = analyze(scene(obj), end_effectors)
    for ee in ("parallel_gripper", "reflex_hand"):
        r = result.result(ee, "obj")
        assert r.surface_count >= 2
        assert r.graspable_area * 1e4 > min_area_cm2 * (0.3 if ee == "reflex_hand" else 1.0), (ee, r.graspable_area)
        # nothing graspable on the face the object stands on (a handle's underside, well above the table, may be)
        assert all(s.normal[2] > -0.9 or s.triangles[:, :, 2].min() > 0.005 for s in r.subsurfaces)
    assert_on_mesh_and_inside_parent(result, obj)


def test_cracker_box_big_faces_are_graspable_across_its_7cm_depth(end_effectors) -> None:
    obj = on_table("box", "ycb_003_cracker_box.obj")
    r = analyze(scene(obj), end_effectors[:1]).result("parallel_gripper", "box")
    # the box is 7 x 16 x 21 cm: only the 7 cm (x) pair fits the 8.5 cm gripper
    assert {int(np.sign(s.normal[0])) for s in r.subsurfaces if abs(s.normal[0]) > 0.9} == {-1, 1}
    assert not [s for s in r.subsurfaces if abs(s.normal[1]) > 0.9]


poses = st.tuples(st.floats(-1, 1), st.floats(-1, 1), st.floats(-0.5, 0.5),
                  st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi))


@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          phases=[Phase.explicit, Phase.reuse, Phase.generate])  # each example is two full analyses: no shrinking
@given(poses)
def test_moving_the_whole_scene_moves_the_results(end_effectors, p) -> None:
    base = scene(box_on_table("a", (0.06, 0.06, 0.1)), box_on_table("b", (0.05, 0.05, 0.08), x=0.058),
                 SceneObject("can", load_mesh(shared_mesh("ycb_005_tomato_soup_can.obj")),
                             RigidTransform(np.eye(3), [-0.1, 0.1, 0.0])))
    motion = RigidTransform(rpy_to_matrix(*p[3:]), p[:3])
    a = analyze(base, end_effectors[:1])
    b = analyze(base.transformed(motion), end_effectors[:1])
    for key in a.objects:
        sa, sb = a.objects[key].subsurfaces, b.objects[key].subsurfaces
        assert len(sa) == len(sb), key
        for x, y in zip(sa, sb, strict=True):
            assert (x.grasp_mode, x.contact_index, x.assignment_id) == (y.grasp_mode, y.contact_index, y.assignment_id)
            assert np.isclose(x.area, y.area, rtol=1e-6, atol=1e-10)
            assert np.allclose(motion.apply_vectors(x.normal), y.normal, atol=1e-6)
            assert np.allclose(motion.apply(x.triangles), y.triangles, atol=1e-6)
