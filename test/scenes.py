"""Small analytic scenes for the core tests."""

from __future__ import annotations

import numpy as np

from gra_ros.core.scene import SceneObject, SceneSnapshot
from gra_ros.core.scene_files import primitive_mesh
from gra_ros.core.transforms import RigidTransform

TABLE_TOP = 0.0


def table() -> SceneObject:
    return SceneObject("table", primitive_mesh({"box": [1.0, 1.0, 0.05]}),
                       RigidTransform(np.eye(3), [0, 0, TABLE_TOP - 0.025]), True)


def box_on_table(oid: str, extents, x: float = 0.0, y: float = 0.0) -> SceneObject:
    return SceneObject(oid, primitive_mesh({"box": list(extents)}),
                       RigidTransform(np.eye(3), [x, y, TABLE_TOP + extents[2] / 2]))


def scene(*objects: SceneObject) -> SceneSnapshot:
    return SceneSnapshot.of([table(), *objects])


def refinement_counter(monkeypatch) -> list[int]:
    """A one-item list counting the Alg. 2 refinements run in this process from now on (``refine_assignment``
    calls; worker processes are not counted)."""
    from gra_ros.core import constraints

    count, original = [0], constraints.refine_assignment

    def counted(*args, **kwargs):
        count[0] += 1
        return original(*args, **kwargs)

    monkeypatch.setattr(constraints, "refine_assignment", counted)
    return count
