"""Immutable scene snapshots: what the analysis sees (objects by id, each a validated mesh at a pose)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from types import MappingProxyType
from typing import Iterable, Mapping

import numpy as np

from .mesh import TriangleMesh
from .transforms import RigidTransform


@dataclass(frozen=True, eq=False)
class SceneObject:
    """One object: its mesh in its own frame, its pose in the scene frame, and whether it is a static obstacle."""

    id: str
    mesh: TriangleMesh
    pose: RigidTransform
    is_obstacle: bool = False

    @cached_property
    def world_triangles(self) -> np.ndarray:
        """(F, 3, 3) triangles in the scene frame."""
        return self.pose.apply(self.mesh.triangles)

    @cached_property
    def triangle_bounds(self) -> np.ndarray:
        """(F, 2, 3) per-triangle axis-aligned bounds in the scene frame."""
        t = self.world_triangles
        low = np.minimum(np.minimum(t[:, 0], t[:, 1]), t[:, 2])  # corner by corner: 3x faster than min(axis=1)
        high = np.maximum(np.maximum(t[:, 0], t[:, 1]), t[:, 2])
        return np.stack([low, high], axis=1)

    @cached_property
    def bounds(self) -> np.ndarray:
        tb = self.triangle_bounds
        return np.stack([tb[:, 0].min(axis=0), tb[:, 1].max(axis=0)])

    @property
    def state_key(self) -> tuple[str, bytes, bool]:
        """Changes exactly when the object's geometry in the scene changes."""
        return (self.mesh.content_hash, np.round(self.pose.matrix, 9).tobytes(), self.is_obstacle)


@dataclass(frozen=True, eq=False)
class SceneSnapshot:
    """A consistent view of the scene at one version; never mutated, so it can be handed across threads."""

    objects: Mapping[str, SceneObject]
    frame_id: str = "world"
    version: int = 0

    def __post_init__(self) -> None:
        if not isinstance(self.objects, MappingProxyType):
            object.__setattr__(self, "objects", MappingProxyType(dict(self.objects)))

    @staticmethod
    def of(objects: Iterable[SceneObject], frame_id: str = "world", version: int = 0) -> SceneSnapshot:
        return SceneSnapshot({o.id: o for o in objects}, frame_id, version)

    @property
    def targets(self) -> list[str]:
        """Ids of the objects that may be grasped (everything but obstacles)."""
        return [oid for oid, o in self.objects.items() if not o.is_obstacle]

    def transformed(self, transform: RigidTransform) -> SceneSnapshot:
        """The whole scene moved rigidly (for invariance checks)."""
        return SceneSnapshot(
            {k: SceneObject(o.id, o.mesh, transform.compose(o.pose), o.is_obstacle) for k, o in self.objects.items()},
            self.frame_id,
            self.version,
        )


def boxes_overlap(a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Whether axis-aligned boxes overlap once grown by ``margin``; a is (2, D), b is (..., 2, D) (D = 3 or 2)."""
    return np.all((b[..., 0, :] <= a[1] + margin) & (b[..., 1, :] >= a[0] - margin), axis=-1)
