"""The node's one scene model: objects by id, versioned, with MoveIt-like ADD/REMOVE semantics.

ADD replaces an object with the same id (an ADD identical to what is there changes nothing); REMOVE of an unknown
id is reported, not fatal; a pose for an id whose mesh has not arrived yet waits (bounded in count and time) and is
applied when the mesh comes, unless it has expired; a mesh that comes without a pose (and has none waiting) is held
out of the analysed scene until its pose comes. Every accepted change bumps ``version`` (``touch`` bumps it for a
change outside the scene, e.g. a parameter); pose updates below the tolerance are ignored. Thread-safe.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass

from .core.mesh import TriangleMesh
from .core.scene import SceneObject, SceneSnapshot
from .core.transforms import RigidTransform


@dataclass
class PendingPose:
    pose: RigidTransform
    received: float


class SceneModel:
    def __init__(self, frame_id: str = "world", translation_tolerance: float = 1e-3,
                 rotation_tolerance: float = 0.0087, pending_timeout: float = 10.0, max_pending: int = 1000) -> None:
        self.frame_id = frame_id
        self.translation_tolerance = translation_tolerance
        self.rotation_tolerance = rotation_tolerance
        self.pending_timeout = pending_timeout
        self.max_pending = max_pending
        self._objects: dict[str, SceneObject] = {}
        self._unplaced: dict[str, tuple[TriangleMesh, bool]] = {}  # meshes waiting for their first pose
        self._pending: dict[str, PendingPose] = {}
        self._version = 0
        self._lock = threading.Lock()

    @property
    def version(self) -> int:
        with self._lock:
            return self._version

    def snapshot(self) -> SceneSnapshot:
        with self._lock:
            return SceneSnapshot(dict(self._objects), self.frame_id, self._version)

    def touch(self) -> int:
        """A new version for the same objects (the output changes for another reason); returns it."""
        with self._lock:
            self._version += 1
            return self._version

    def add(self, oid: str, mesh: TriangleMesh, is_obstacle: bool, pose: RigidTransform | None) -> str:
        """Add or replace; returns 'added', 'replaced', 'unchanged' or 'waiting for pose'.

        Without a pose the object takes a pose that was waiting for it, or keeps its old pose; a new object
        with neither waits (out of the analysed scene) for its first ObjectPoses entry.
        """
        with self._lock:
            pending = self._pending.pop(oid, None)
            if pending is not None and time.monotonic() - pending.received > self.pending_timeout:
                pending = None  # expired: never applied
            old = self._objects.get(oid)
            if pose is None:
                pose = pending.pose if pending else (old.pose if old else None)
            if pose is None:
                self._unplaced[oid] = (mesh, is_obstacle)
                return "waiting for pose"
            self._unplaced.pop(oid, None)
            new = SceneObject(oid, mesh, pose, is_obstacle)
            if old is not None and old.state_key == new.state_key:
                return "unchanged"
            self._objects[oid] = new
            self._version += 1
            return "replaced" if old else "added"

    def load(self, scene: SceneSnapshot) -> int:
        """Add every object of a scene (a scene file); returns how many."""
        for o in scene.objects.values():
            self.add(o.id, o.mesh, o.is_obstacle, o.pose)
        return len(scene.objects)

    def remove(self, oid: str) -> bool:
        with self._lock:
            self._pending.pop(oid, None)
            if self._unplaced.pop(oid, None) is not None and oid not in self._objects:
                return True
            if oid not in self._objects:
                return False
            del self._objects[oid]
            self._version += 1
            return True

    def set_poses(self, poses: dict[str, RigidTransform]) -> tuple[list[str], list[str], list[str]]:
        """Apply poses; returns (moved ids, ids held waiting for their mesh, held poses that expired and were
        dropped). One version bump for the batch."""
        moved, waiting = [], []
        now = time.monotonic()
        with self._lock:
            for oid, pose in poses.items():
                obj = self._objects.get(oid)
                if obj is None and oid in self._unplaced:
                    mesh, is_obstacle = self._unplaced.pop(oid)
                    self._objects[oid] = SceneObject(oid, mesh, pose, is_obstacle)
                    moved.append(oid)
                    continue
                if obj is None:
                    self._pending[oid] = PendingPose(pose, now)
                    waiting.append(oid)
                    continue
                dt, dr = obj.pose.distance_to(pose)
                if dt > self.translation_tolerance or dr > self.rotation_tolerance:
                    self._objects[oid] = SceneObject(oid, obj.mesh, pose, obj.is_obstacle)
                    moved.append(oid)
            if moved:
                self._version += 1
            expired = self._expire_pending(now)
        return moved, waiting, expired

    def expire_pending(self) -> list[str]:
        """Drop the held poses older than ``pending_timeout``; returns their ids (call it periodically)."""
        with self._lock:
            return self._expire_pending(time.monotonic())

    def _expire_pending(self, now: float) -> list[str]:
        expired = [k for k, p in self._pending.items() if now - p.received > self.pending_timeout]
        for k in expired:
            del self._pending[k]
        while len(self._pending) > self.max_pending:
            del self._pending[min(self._pending, key=lambda k: self._pending[k].received)]
        return expired

    def ids(self) -> list[str]:
        """Every known object id, placed or waiting for its pose."""
        with self._lock:
            return sorted(set(self._objects) | set(self._unplaced))
