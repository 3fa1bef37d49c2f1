"""Input messages -> scene model changes: every check an ObjectMesh or ObjectPoses goes through, and what it did.

Each call returns an ``Outcome``: whether the analysed scene changed (and whether to wait for the rest of a burst),
and the rejections, each one line for ``~/input_errors`` and the log. A rejected input changes nothing; the last
good scene stays. A mesh whose arrays were validated before (a second instance of a model) is the same mesh
object again, from a bounded cache keyed by content. ``objects`` arrives on two subscriptions (latched and
volatile, see ``qos.py``): a message seen on both is applied once (``seen``), keyed by its publisher-side timestamp
and sequence number. No DDS here.
"""

from __future__ import annotations

import hashlib
from collections import OrderedDict
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np
from std_msgs.msg import Header

from gra_ros_interfaces.msg import ObjectMesh, ObjectPoses

from .conversions import ObjectMeshInput, object_input, pose_from_msg
from .core.cache import BoundedCache
from .core.errors import GraError, OutOfBoundsError
from .core.mesh import TriangleMesh, mesh_from_arrays, outward
from .scene_model import SceneModel

MESHES_HELD = 64  # validated meshes kept by content (the live scene's and recently removed ones), at most
MESH_BYTES_HELD = 128 << 20  # and at most this many bytes of their arrays


@dataclass(frozen=True, kw_only=True)
class Outcome:
    changed: bool = False  # the analysed scene changed: analyse it
    settle: bool = True  # wait for the rest of a burst first (meshes); poses are analysed at once
    errors: tuple[str, ...] = ()  # one line per rejected input
    note: str = ""  # what happened, for a DEBUG line


def message_key(info: Mapping[str, Any] | None, msg: ObjectMesh) -> tuple | None:
    """The identity of one publication (the same on both subscriptions); None when the middleware gives none."""
    if not info:
        return None
    stamp = info.get("source_timestamp", 0)
    return (stamp, info.get("publication_sequence_number", 0), msg.id, msg.operation) if stamp else None


@dataclass(frozen=True, kw_only=True)
class IntakeLimits:
    """What an input may be (parameters max_faces, max_vertices, workspace_bound_m)."""

    max_faces: int = 2_000_000
    max_vertices: int = 1_000_000
    bound: float = 100.0  # m


class ErrorThrottle:
    """At most ``rate`` error lines per second on ~/input_errors; the rest are counted and summarised."""

    def __init__(self, rate: int = 20) -> None:
        self.rate = rate
        self._window, self._sent, self.dropped = 0.0, 0, 0

    def admit(self, now: float) -> bool:
        if now - self._window >= 1.0:
            self._window, self._sent = now, 0
        if self._sent < self.rate:
            self._sent += 1
            return True
        self.dropped += 1
        return False

    def summary(self) -> str:
        """A line for the errors not published since the last summary ('' when none)."""
        if not self.dropped:
            return ""
        line = f"{self.dropped} more rejected inputs not listed (more than {self.rate} per second); see the log"
        self.dropped = 0
        return line


class Intake:
    def __init__(self, scene: SceneModel, limits: Callable[[], IntakeLimits], max_seen: int = 4096) -> None:
        self.scene = scene
        self._limits = limits
        self._seen: OrderedDict[tuple, None] = OrderedDict()
        self._max_seen = max_seen
        self._meshes: BoundedCache[tuple[TriangleMesh, float]] = BoundedCache(MESHES_HELD, MESH_BYTES_HELD,
                                                                             "intake meshes")

    def _frame_error(self, header: Header, what: str) -> str:
        frame = header.frame_id or self.scene.frame_id
        if frame == self.scene.frame_id:
            return ""
        return (f"{what} is in frame '{frame}' but this node works in frame '{self.scene.frame_id}' "
                "(parameter frame_id); transform it first")

    def seen(self, key: tuple | None) -> bool:
        """Whether this publication was applied already (and remember it)."""
        if key is None:
            return False
        if key in self._seen:
            return True
        self._seen[key] = None
        while len(self._seen) > self._max_seen:
            self._seen.popitem(last=False)
        return False

    def object(self, msg: ObjectMesh | ObjectMeshInput) -> Outcome:
        if not msg.id:
            return Outcome(errors=("ObjectMesh with an empty id",))
        if msg.operation == ObjectMesh.REMOVE:
            if self.scene.remove(msg.id):
                return Outcome(changed=True, note=f"object '{msg.id}' removed")
            return Outcome(errors=(f"REMOVE of unknown object '{msg.id}'; known: {self.scene.ids()}",))
        if msg.operation != ObjectMesh.ADD:
            return Outcome(errors=(f"ObjectMesh '{msg.id}': unknown operation {msg.operation} (use ADD=0 or "
                                   "REMOVE=1)",))
        if msg.has_initial_pose:
            wrong = self._frame_error(msg.header, f"ObjectMesh '{msg.id}'")
            if wrong:
                return Outcome(errors=(wrong,))
        limits = self._limits()
        try:
            if isinstance(msg, ObjectMesh):
                msg = object_input(msg, limits.max_faces, max_vertices=limits.max_vertices)
            mesh, volume = self._mesh(msg.vertices, msg.faces, limits)
            pose = self._pose(msg.initial_pose, limits) if msg.has_initial_pose else None
        except GraError as exc:
            return Outcome(errors=(f"ObjectMesh '{msg.id}': {exc}; the previous scene is kept",))
        notes = (f"ObjectMesh '{msg.id}': every face was wound inward (closed mesh, volume {volume:.3g} m^3); "
                 "faces flipped to face outward",) if volume < 0 else ()
        what = self.scene.add(msg.id, mesh, msg.is_obstacle, pose)
        return Outcome(changed=what in ("added", "replaced"), errors=notes,
                       note=f"object '{msg.id}' {what} ({mesh.face_count} faces)")

    def _mesh(self, vertices: np.ndarray, faces: np.ndarray, limits: IntakeLimits) -> tuple[TriangleMesh, float]:
        """The validated mesh of these arrays wound outward, and its volume (``outward``). Arrays sent before (a
        second instance of a model, a scene sent again) give the same mesh object, neither checked nor oriented
        again: what the analysis caches on it (its hash, its edges) stays too."""
        faces = np.ascontiguousarray(faces, dtype=np.int64)
        digest = hashlib.blake2b(digest_size=16)
        digest.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
        digest.update(faces.tobytes())
        key = (digest.hexdigest(), vertices.shape, faces.shape, limits)
        return self._meshes.get(key, lambda: outward(mesh_from_arrays(
            vertices, faces, limits.max_faces, max_vertices=limits.max_vertices, bound=limits.bound)),
            size=int(vertices.nbytes + 2 * faces.nbytes))

    @staticmethod
    def _pose(p, limits: IntakeLimits):
        pose = pose_from_msg(p)
        reach = float(np.abs(pose.translation).max())
        if reach > limits.bound:
            raise OutOfBoundsError(f"position {reach:.3g} m from the origin, beyond workspace_bound_m="
                                   f"{limits.bound:g}")
        return pose

    def poses(self, msg: ObjectPoses) -> Outcome:
        wrong = self._frame_error(msg.header, "ObjectPoses")
        if wrong:
            return Outcome(errors=(wrong,))
        if len(msg.ids) != len(msg.poses):
            return Outcome(errors=(f"ObjectPoses has {len(msg.ids)} ids but {len(msg.poses)} poses",))
        poses, errors = {}, []
        limits = self._limits()
        for oid, p in zip(msg.ids, msg.poses, strict=True):
            try:
                poses[oid] = self._pose(p, limits)
            except GraError as exc:
                errors.append(f"pose of '{oid}': {exc}; its last good pose is kept")
        moved, waiting, expired = self.scene.set_poses(poses)
        errors += self._expired(expired)
        note = f"{len(waiting)} poses held for their meshes: {waiting[:5]}" if waiting else ""
        return Outcome(changed=bool(moved), settle=False, errors=tuple(errors), note=note)

    def expire(self) -> Outcome:
        """Drop held poses whose mesh did not come in time (the node calls this from a timer)."""
        return Outcome(errors=tuple(self._expired(self.scene.expire_pending())))

    def _expired(self, ids: list[str]) -> list[str]:
        return [f"pose for '{oid}' dropped: no ObjectMesh with that id arrived within "
                f"{self.scene.pending_timeout:g} s" for oid in ids]
