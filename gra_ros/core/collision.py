"""End-effector collision checks against the scene with python-fcl (paper Sec. V-A: the end-effector alone).

Each mesh's BVH is built once (cached by mesh content) and re-posed per scene; all objects go into a dynamic
AABB tree (the broad phase); a grasp is the end-effector's boxes (palm fixed in the hand frame, fingers placed
at their contacts with a small clearance) checked against that tree.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Callable, Iterable, NamedTuple, Sequence

import fcl
import numpy as np

from .cache import BoundedCache
from .hand_kernels import finger_frames_of
from .mcg import EndEffector, GraspMode
from .mesh import TriangleMesh
from .proximity import ClosedMeshes
from .scene import SceneObject, SceneSnapshot
from .transforms import RigidTransform

BVH_BYTES_PER_FACE = 600  # an FCL OBBRSS BVH with its copy of the mesh (~550 measured)
BVH_CACHE: BoundedCache[fcl.BVHModel] = BoundedCache(512, 512 << 20, "bvh")
REQUEST = fcl.CollisionRequest()  # a yes/no query: one contact is enough
SOLID_MAX_FACES = 2000  # closed meshes up to this size are solids a box corner can be found inside (tables, boxes)
SOLID_MARGIN = 1e-4  # m: a point this close to a solid's bounding box is not taken as inside it
CORNERS = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64)


def mesh_bvh(mesh: TriangleMesh) -> fcl.BVHModel:
    """The BVH of a (validated, non-empty) mesh, built once per mesh content (bounded: see core.cache)."""

    def build() -> fcl.BVHModel:
        bvh = fcl.BVHModel()
        bvh.beginModel(mesh.vertices.shape[0], mesh.face_count)
        bvh.addSubModel(np.ascontiguousarray(mesh.vertices, dtype=np.float64),
                        np.ascontiguousarray(mesh.faces, dtype=np.int32))
        bvh.endModel()
        return bvh

    return BVH_CACHE.get(mesh.content_hash, build, BVH_BYTES_PER_FACE * mesh.face_count)


class Shape(NamedTuple):
    """An fcl geometry at a pose (scene frame): a placed box, a swept volume, a moved mesh; ``bounds`` (2, 3), its
    axis-aligned bounds when known (queries then skip the broad phase: only objects whose bounds overlap are
    tested)."""

    geometry: fcl.CollisionGeometry
    rotation: np.ndarray  # (3, 3)
    center: np.ndarray  # (3,)
    bounds: np.ndarray | None = None


def box_corners(sizes: np.ndarray, rotations: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """The 8 corners (..., 8, 3) of boxes of full extents ``sizes`` (3,) at ``rotations`` (..., 3, 3), ``centres``
    (..., 3)."""
    return centres[..., None, :] + np.einsum("...ij,cj->...ci", rotations, CORNERS * (np.asarray(sizes) / 2))


def is_solid(obj: SceneObject) -> bool:
    """Whether ``inside_solids`` tests points against ``obj``: a closed mesh small enough for a winding-number
    test per point (a table with its legs, a box, a shelf; not a 16k-triangle scan)."""
    return obj.mesh.face_count <= SOLID_MAX_FACES and obj.mesh.encloses


def box_bounds(sizes: np.ndarray, rotations: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Axis-aligned bounds (..., 2, 3) of boxes of full extents ``sizes`` (..., 3) at ``rotations`` (..., 3, 3) and
    ``centres`` (..., 3)."""
    half = np.einsum("...ij,...j->...i", np.abs(rotations), np.asarray(sizes) / 2)
    return np.stack([centres - half, centres + half], axis=-2)


@dataclass(frozen=True)
class PlacedBox:
    name: str
    size: np.ndarray
    rotation: np.ndarray
    center: np.ndarray


def hand_pose(effector: EndEffector, mode: GraspMode, rotation: np.ndarray, contacts: np.ndarray) -> RigidTransform:
    """The hand frame that puts the mean of the mode's contacts on the mean of the actual contact points."""
    return RigidTransform(rotation, hand_translations(mode, rotation[None], contacts[None])[0])


def hand_translations(mode: GraspMode, rotations: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """``hand_pose``'s translation for R hands at once: rotations (R, 3, 3), contacts (R, k, 3) -> (R, 3)."""
    return contacts.mean(axis=1) - rotations @ mode.contact_centre


def place_boxes(
    effector: EndEffector, mode: GraspMode, pose: RigidTransform, contacts: np.ndarray, pad_normals: np.ndarray
) -> list[PlacedBox]:
    """The collision boxes in the scene frame for a hand at ``pose`` touching ``contacts`` (pads facing
    ``pad_normals``, unit, scene frame)."""
    placed = place_boxes_batch(effector, mode, pose.rotation[None], pose.translation[None], contacts[None],
                               pad_normals[None])
    return [PlacedBox(name, size, rotations[0], centers[0]) for name, size, rotations, centers in placed]


def finger_frames(pad_normals: np.ndarray, approach: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """The frames (R, 3, 3) of R fingers, columns x (across the finger), y (behind the pad: the pad normal
    reversed), z (the hand's approach made orthogonal to y; the hand's x turned when the approach is along y)."""
    return finger_frames_of(np.ascontiguousarray(pad_normals, dtype=np.float64),
                            np.ascontiguousarray(approach, dtype=np.float64),
                            np.ascontiguousarray(rotations, dtype=np.float64))


def place_boxes_batch(
    effector: EndEffector, mode: GraspMode, rotations: np.ndarray, translations: np.ndarray, contacts: np.ndarray,
    pad_normals: np.ndarray,
) -> list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]:
    """``place_boxes`` for R hands at once: hand rotations (R, 3, 3) and translations (R, 3), contacts and pad
    normals (R, k, 3). Per box: (name, size, rotations (R, 3, 3), centres (R, 3))."""
    approach = rotations @ effector.approach_axis  # (R, 3)
    out = []
    for b in effector.collision_for(mode):
        if b.attached_to < 0:
            out.append((b.name, b.size, rotations, translations + rotations @ b.center))
            continue
        y = -pad_normals[:, b.attached_to]
        contact = contacts[:, b.attached_to]
        if mode.parallel:  # the finger sits on the hand's closing line, at its contact's depth
            on_line = translations + rotations @ mode.contacts[b.attached_to].position
            contact = on_line + y * np.einsum("ri,ri->r", contact - on_line, y)[:, None]
        rot = finger_frames(-y, approach, rotations)
        origin = contact + y * effector.finger_clearance
        out.append((b.name, b.size, rot, origin + rot @ b.center))
    return out


def _tests_some(row: np.ndarray, skip: int) -> bool:
    """Whether a ``near`` row (O,) marks an object other than ``skip``."""
    return bool(row.any()) and (skip < 0 or not row[skip] or int(np.count_nonzero(row)) > 1)


class SceneCollisionChecker:
    """Collision queries of end-effector boxes against every object of one scene snapshot."""

    def __init__(self, scene: SceneSnapshot) -> None:
        self._objects = []
        self._ids = list(scene.objects)
        self.object_bounds = np.array([o.bounds for o in scene.objects.values()]).reshape(-1, 2, 3)  # (O, 2, 3)
        for o in scene.objects.values():
            obj = fcl.CollisionObject(mesh_bvh(o.mesh), fcl.Transform(o.pose.rotation, o.pose.translation))
            self._objects.append(obj)
        self._manager = fcl.DynamicAABBTreeCollisionManager()
        self._manager.registerObjects(self._objects)
        self._manager.setup()
        self._without: dict[str, fcl.DynamicAABBTreeCollisionManager] = {}  # every object but one (a target)
        self._scene = scene.objects
        self._index = {oid: j for j, oid in enumerate(self._ids)}
        self._lock = threading.Lock()  # fcl managers are not re-entrant
        self.checks = 0
        solid = [oid for oid, o in scene.objects.items() if is_solid(o)]
        self.solid_ids = tuple(solid)
        self._solids = ClosedMeshes([scene.objects[oid].world_triangles for oid in solid],
                                    np.array([scene.objects[oid].bounds for oid in solid]).reshape(-1, 2, 3),
                                    SOLID_MARGIN)

    def inside_solids(self, points: np.ndarray, without: str | None = None) -> np.ndarray:
        """(...,): whether any of the points (..., P, 3) lies inside a solid object (``is_solid``; but
        ``without``), more than ``SOLID_MARGIN`` inside its bounding box: a box with such a corner certainly
        collides with it."""
        skip = self.solid_ids.index(without) if without in self.solid_ids else -1
        hit = self._solids.inside(points.reshape(-1, 3), skip)
        return hit.reshape(points.shape[:-1]).any(axis=-1)

    def _manager_without(self, oid: str | None) -> fcl.DynamicAABBTreeCollisionManager:
        """(lock held) The broad phase of every object, or of every object but ``oid``."""
        if oid not in self._index:
            return self._manager
        manager = self._without.get(oid)
        if manager is None:
            manager = fcl.DynamicAABBTreeCollisionManager()
            manager.registerObjects([o for i, o in zip(self._ids, self._objects, strict=True) if i != oid])
            manager.setup()
            self._without[oid] = manager
        return manager

    def shapes_collide(self, shapes: Iterable[Shape], without: str | None = None) -> bool:
        """Whether any shape collides with the scene (``without``: ignoring that object); stops at the first. A
        shape with bounds is tested against the objects whose bounds overlap them, one fcl call each; others go
        through the broad phase."""
        skip = self._index.get(without, -1)
        with self._lock:
            for shape in shapes:
                self.checks += 1
                if shape.bounds is not None:
                    if self._hits_near(shape, self.near(shape.bounds), skip):
                        return True
                    continue
                data = fcl.CollisionData(request=fcl.CollisionRequest())
                query = fcl.CollisionObject(shape.geometry, fcl.Transform(shape.rotation, shape.center))
                self._manager_without(without).collide(query, data, fcl.defaultCollisionCallback)
                if data.result.is_collision:
                    return True
            return False

    def _hits_near(self, shape: Shape, near: np.ndarray, skip: int) -> bool:
        """(lock held) Whether ``shape`` collides with one of the objects ``near`` (O,) marks, but object ``skip``."""
        candidates = np.flatnonzero(near)
        if not len(candidates):
            return False
        query = fcl.CollisionObject(shape.geometry, fcl.Transform(shape.rotation, shape.center))
        return any(j != skip and fcl.collide(query, self._objects[j], REQUEST, fcl.CollisionResult())
                   for j in candidates)

    def shape_hits(self, shapes: Iterable[Shape], without: str | None = None) -> list[str]:
        """The ids of the objects the shapes collide with (each object on its own: for reports)."""
        hit: list[str] = []
        with self._lock:
            for geometry, rotation, center, *_ in shapes:
                query = fcl.CollisionObject(geometry, fcl.Transform(rotation, center))
                for oid, obj in zip(self._ids, self._objects, strict=True):
                    if oid != without and oid not in hit and fcl.collide(query, obj, fcl.CollisionRequest(),
                                                                         fcl.CollisionResult()):
                        hit.append(oid)
        return hit

    def mesh_shape(self, oid: str, offset: np.ndarray) -> Shape:
        """Object ``oid``'s mesh moved by ``offset`` (scene frame) from its pose."""
        o = self._scene[oid]
        bounds = self.object_bounds[self._index[oid]] + offset
        return Shape(mesh_bvh(o.mesh), o.pose.rotation, o.pose.translation + offset, bounds)

    def overlaps(self, placed: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]) -> np.ndarray:
        """(R, B, O): whether box b of hand r of a ``place_boxes_batch`` result overlaps object o's bounds."""
        return self.near(np.stack([box_bounds(size, rotations, centres) for _, size, rotations, centres in placed],
                                  axis=1))

    def near(self, bounds: np.ndarray) -> np.ndarray:
        """(..., O): whether bounds (..., 2, 3) overlap each object's bounds."""
        lows, highs = self.object_bounds[:, 0], self.object_bounds[:, 1]
        return np.all((lows <= bounds[..., None, 1, :]) & (highs >= bounds[..., None, 0, :]), axis=-1)

    def near_collide(self, shapes: Sequence[Shape], near: np.ndarray, without: str | None = None) -> bool:
        """``shapes_collide`` for shapes whose ``near`` rows (S, O) say which objects their bounds overlap."""
        skip = self._index.get(without, -1)
        with self._lock:
            for shape, row in zip(shapes, near, strict=True):
                self.checks += 1
                if self._hits_near(shape, row, skip):
                    return True
            return False

    def rows_collide(self, shape_of: Callable[[int], Shape], near: np.ndarray, without: str | None = None) -> bool:
        """``near_collide`` for S shapes made on demand, ``shape_of(s)`` only where row s of ``near`` (S, O) has an
        object to test (but ``without``): a sweep's convex hull costs more to make than a test that cannot hit."""
        skip = self._index.get(without, -1)
        with self._lock:
            for s, row in enumerate(near):
                self.checks += 1
                if _tests_some(row, skip) and self._hits_near(shape_of(s), row, skip):
                    return True
            return False

    def live_rows(self, near: np.ndarray, without: str | None = None) -> list[int]:
        """The rows of ``near`` (S, O) with an object to test but ``without``: the shapes that can hit anything."""
        skip = self._index.get(without, -1)
        return [s for s, row in enumerate(near) if _tests_some(row, skip)]

    def placed_collide(self, placed: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], i: int,
                       near: np.ndarray | None = None) -> bool:
        """Whether hand ``i`` of a ``place_boxes_batch`` result collides with the scene; ``near``: its
        ``overlaps`` when the caller has them (one bounds test for a whole batch)."""
        near = self.overlaps([(name, size, r[i:i + 1], c[i:i + 1]) for name, size, r, c in placed])[0] \
            if near is None else near[i]
        return self.near_collide([Shape(fcl.Box(*size), rotations[i], centres[i])
                                  for _, size, rotations, centres in placed], near)

    def hands_collide(self, placed: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], near: np.ndarray
                      ) -> np.ndarray:
        """(R,): ``placed_collide`` of every hand of a ``place_boxes_batch`` result whose ``overlaps`` are ``near``
        (R, B, O), in one pass: one fcl box per box size for all hands, one query object per box of a hand with
        an object to test, each hand's tests in its boxes' and objects' order until its first hit (counted in
        ``checks`` as ``placed_collide`` counts them)."""
        hands, boxes = near.shape[0], near.shape[1]
        hit = np.zeros(hands, dtype=bool)
        tested = np.full(hands, boxes)  # the boxes each hand's test reaches: all of them, or up to its first hit
        geometries = [fcl.Box(*size) for _, size, _, _ in placed]
        r_idx, b_idx, o_idx = np.nonzero(near)
        with self._lock:
            query, at = None, (-1, -1)
            for r, b, o in zip(r_idx.tolist(), b_idx.tolist(), o_idx.tolist(), strict=True):
                if hit[r]:
                    continue
                if at != (r, b):
                    _, _, rotations, centres = placed[b]
                    query, at = fcl.CollisionObject(geometries[b], fcl.Transform(rotations[r], centres[r])), (r, b)
                if fcl.collide(query, self._objects[o], REQUEST, fcl.CollisionResult()):
                    hit[r], tested[r] = True, b + 1
            self.checks += int(tested.sum())
        return hit

    def blockers(self, placed: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]], i: int) -> list[str]:
        """The ids of the objects that hand ``i`` of a ``place_boxes_batch`` result collides with (each object and
        box tested on its own: for reports, not for the hot path)."""
        return self.shape_hits(Shape(fcl.Box(*size), rotations[i], centers[i])
                               for _, size, rotations, centers in placed)

    def boxes_collide(self, boxes: list[PlacedBox]) -> bool:
        return self._any_collides((b.size, b.rotation, b.center) for b in boxes)

    def _any_collides(self, boxes) -> bool:
        """Whether any of the (size, rotation, centre) boxes collides with the scene; stops at the first."""
        return self.shapes_collide(Shape(fcl.Box(*size), rotation, center) for size, rotation, center in boxes)
