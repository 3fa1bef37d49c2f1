"""Immutable scene snapshots: what the analysis sees (objects by id, each a validated mesh at a pose)."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from types import MappingProxyType
from typing import Iterable, Mapping

import numpy as np

from .jit import njit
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


BOXES_KERNEL_MIN = 256  # boxes from which ``boxes_overlap`` takes the kernel (below, numpy's call is cheaper)


def boxes_overlap(a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> np.ndarray:
    """Whether axis-aligned boxes overlap once grown by ``margin``; a is (2, D), b is (..., 2, D) (D = 3 or 2).

    A flat stack of many boxes (a mesh's triangles against one surface's box, per surface of a scan) takes one
    loop that stops at a box's first separating axis, instead of numpy's four (N, D) temporaries: the same
    comparisons of the same numbers."""
    low, high = a[0] - margin, a[1] + margin
    if b.ndim == 3 and b.shape[0] >= BOXES_KERNEL_MIN and b.dtype == np.float64 and a.dtype == np.float64:
        return _overlapping(np.ascontiguousarray(b), np.ascontiguousarray(low), np.ascontiguousarray(high))
    return np.all((b[..., 0, :] <= high) & (b[..., 1, :] >= low), axis=-1)


@njit(cache=True, nogil=True)
def _overlapping(boxes: np.ndarray, low: np.ndarray, high: np.ndarray) -> np.ndarray:
    """(N,) whether each box (N, 2, D) meets the box [low, high] (D,), bounds included."""
    out = np.empty(boxes.shape[0], dtype=np.bool_)
    for i in range(boxes.shape[0]):
        hit = True
        for d in range(boxes.shape[2]):
            if not (boxes[i, 0, d] <= high[d] and boxes[i, 1, d] >= low[d]):
                hit = False
                break
        out[i] = hit
    return out
