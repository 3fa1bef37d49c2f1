"""The node's scene model: ADD/REMOVE semantics, poses and meshes waiting for each other, tolerances, versions."""

from __future__ import annotations

import time

import numpy as np

from gra_ros.core.scene_files import primitive_mesh
from gra_ros.core.transforms import RigidTransform
from gra_ros.scene_model import SceneModel

BOX = primitive_mesh({"box": [0.05, 0.05, 0.05]})


def at(x: float) -> RigidTransform:
    return RigidTransform(np.eye(3), [x, 0.0, 0.0])


def test_add_replace_remove_and_versions() -> None:
    m = SceneModel()
    assert m.add("a", BOX, False, at(0.0)) == "added" and m.version == 1
    assert m.add("a", primitive_mesh({"box": [0.02, 0.02, 0.02]}), False, None) == "replaced" and m.version == 2
    assert np.allclose(m.snapshot().objects["a"].pose.translation, 0.0)  # kept its pose
    assert not m.remove("nope") and m.version == 2
    assert m.remove("a") and m.version == 3 and not m.snapshot().objects


def test_pose_below_tolerance_is_ignored() -> None:
    m = SceneModel(translation_tolerance=1e-3)
    m.add("a", BOX, False, at(0.0))
    assert m.set_poses({"a": at(0.0005)})[0] == [] and m.version == 1
    assert m.set_poses({"a": at(0.01)})[0] == ["a"] and m.version == 2


def test_pose_waits_for_mesh_and_mesh_waits_for_pose() -> None:
    m = SceneModel()
    moved, waiting, expired = m.set_poses({"late": at(0.3)})
    assert (moved, waiting, expired) == ([], ["late"], [])
    assert m.add("late", BOX, False, None) == "added"
    assert np.allclose(m.snapshot().objects["late"].pose.translation, [0.3, 0, 0])
    assert m.add("unplaced", BOX, False, None) == "waiting for pose"
    assert "unplaced" not in m.snapshot().objects and "unplaced" in m.ids()
    assert m.set_poses({"unplaced": at(-0.2)})[0] == ["unplaced"]
    assert "unplaced" in m.snapshot().objects


def test_held_poses_expire_and_are_bounded() -> None:
    m = SceneModel(pending_timeout=0.05, max_pending=3)
    m.set_poses({"ghost": at(0.1)})
    time.sleep(0.1)
    assert m.set_poses({"other": at(0.2)})[2] == ["ghost"]
    m.set_poses({f"g{i}": at(0.0) for i in range(10)})
    assert len(m._pending) <= 3
    assert m.add("ghost", BOX, False, None) == "waiting for pose"  # its pose is gone


def test_snapshots_are_immutable_and_independent() -> None:
    m = SceneModel()
    m.add("a", BOX, False, at(0.0))
    snap = m.snapshot()
    m.set_poses({"a": at(0.5)})
    assert np.allclose(snap.objects["a"].pose.translation, 0.0) and snap.version == 1


def test_boxes_overlap_takes_the_same_decisions_through_its_kernel() -> None:
    """``boxes_overlap`` loops over large stacks of boxes in a kernel: the same answers as numpy's comparisons on
    random 2-D and 3-D boxes, boxes that touch exactly (bounds included) and NaN bounds (never overlapping)."""
    import numpy as np

    from gra_ros.core.scene import BOXES_KERNEL_MIN, boxes_overlap

    rng = np.random.default_rng(18)
    for dim in (2, 3):
        low = rng.uniform(-1, 1, (5000, dim))
        boxes = np.stack([low, low + rng.uniform(0, 0.3, (5000, dim))], axis=1)
        boxes[:50, 0, 0] = np.nan
        box = np.array([np.full(dim, -0.2), np.full(dim, 0.3)])
        boxes[50:100, 0] = box[1] + 0.05  # touching once grown by the margin below
        boxes[50:100, 1] = boxes[50:100, 0] + 0.1
        for margin in (0.0, 0.05):
            got = boxes_overlap(box, boxes, margin)
            expected = np.all((boxes[:, 0] <= box[1] + margin) & (boxes[:, 1] >= box[0] - margin), axis=-1)
            assert got.shape == (5000,) and np.array_equal(got, expected)
            assert np.array_equal(boxes_overlap(box, boxes[: BOXES_KERNEL_MIN - 1], margin),
                                  expected[: BOXES_KERNEL_MIN - 1])
        assert boxes_overlap(box, boxes, 0.05)[50:100].all() and not boxes_overlap(box, boxes)[:50].any()
