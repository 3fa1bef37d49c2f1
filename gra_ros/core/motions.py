"""A pick's straight-line motions, checked with python-fcl: the open hand's approach, its closing, the retreat
with the object held.

A grasp that is collision-free where it touches (Sec. V-A) is executable only if the hand gets there and away:

- approach: the open hand (the mode's ``pre_grasp_aperture``; where that collides, each pad ``MIN_RETRACT`` off its
  contact; then only the finger clearance off it, as at the grasp check) moves ``approach_distance`` along its
  approach axis, from the pre-grasp pose to the grasp pose; checked against everything, the target included (open
  fingers touch nothing);
- closing: each finger from its open place to its contact; against everything but the target (a finger stops at
  its first touch of the target, ``touch``);
- retreat: the closed hand and the target move ``retreat_distance`` along the retreat direction (``lift``: scene
  +z; ``reverse``: back along the approach); against everything but the target, whose own sweep starts
  ``LIFT_START`` off where it rests (its support and the neighbours it leans on are not collisions).

Every motion is a translation, so swept volumes are exact: a box moving along one of its axes sweeps a longer box
(every box of the shipped hands on the approach and on the closing), any other a convex hull of its start and end
(``fcl.Convex``). The target is swept as its convex hull (once per request and direction); where the hull
collides, its mesh is stepped instead, in steps no longer than half the thinnest finger.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import fcl
import numpy as np

from .cache import BoundedCache
from .collision import CORNERS, SceneCollisionChecker, Shape, box_bounds, place_boxes_batch
from .mcg import EndEffector, GraspMode
from .scene import SceneObject
from .transforms import RigidTransform

MIN_RETRACT = 0.005  # m each finger opens beyond its contact where the full pre-grasp opening collides
LIFT_START = 0.002  # m: the target's retreat sweep starts this far along the retreat, off what it rests on
UP = np.array([0.0, 0.0, 1.0])  # scene frame: a lift
RETREATS = ("lift", "reverse")


@dataclass(frozen=True, kw_only=True, eq=False)
class MotionLimits:
    """What a request allows and asks for: approach and retreat distances (m), the retreat kind, and optionally an
    approach cone (the hand's approach direction within ``cone_half_angle`` rad of ``cone_axis``, scene frame)."""

    approach_distance: float = 0.10
    retreat_distance: float = 0.10
    retreat: str = "lift"
    cone_axis: np.ndarray | None = None
    cone_half_angle: float = 0.0

    def __post_init__(self) -> None:
        if self.retreat not in RETREATS:
            raise ValueError(f"retreat must be one of {RETREATS}, got {self.retreat!r}")
        if self.cone_axis is not None:
            axis = np.asarray(self.cone_axis, dtype=np.float64)
            object.__setattr__(self, "cone_axis", axis / np.linalg.norm(axis))

    @property
    def limited(self) -> bool:
        return self.cone_axis is not None and 0.0 < self.cone_half_angle < np.pi

    def allows(self, directions: np.ndarray) -> np.ndarray:
        """Whether each approach direction (R, 3), unit, lies within the cone (all True without one)."""
        directions = np.reshape(directions, (-1, 3))
        if not self.limited:
            return np.ones(len(directions), dtype=bool)
        return directions @ self.cone_axis >= np.cos(self.cone_half_angle) - 1e-12

    def admits(self, effector: EndEffector, mode: GraspMode, contact_index: int, normal: np.ndarray,
               spread: float = 0.0) -> bool:
        """Whether some spin of a hand whose contact ``contact_index`` opposes a surface of ``normal`` (scene frame;
        within ``spread`` rad on a curved strip) approaches inside the cone: those approaches form a cone about the
        normal whose half angle is the one between the approach axis and the pad's normal reversed."""
        if not self.limited:
            return True
        own = float(np.arccos(np.clip(effector.approach_axis @ -mode.contacts[contact_index].normal, -1, 1)))
        to_axis = float(np.arccos(np.clip(normal @ self.cone_axis, -1, 1)))
        return abs(to_axis - own) <= self.cone_half_angle + spread + 1e-9

    def describe(self) -> str:
        axis = ", ".join(f"{v:.2f}" for v in self.cone_axis) if self.limited else ""
        return f"an approach within {np.rad2deg(self.cone_half_angle):.0f} deg of ({axis})" if axis else "any approach"


@dataclass(frozen=True, kw_only=True, eq=False)
class GraspMotion:
    """How a grasp is executed (scene frame): the mount pose the arm commands, the pre-grasp pose of the tool
    frame, the straight approach and retreat that were checked collision-free, and the opening before closing."""

    mount_frame: str
    mount_pose: RigidTransform
    pre_grasp_pose: RigidTransform
    approach_direction: np.ndarray  # unit: the direction the hand moves in
    approach_distance: float  # m from the pre-grasp pose to the grasp pose
    retreat_direction: np.ndarray  # unit
    retreat_distance: float  # m
    pre_grasp_aperture: float  # m, the hand's opening before it closes


class MotionFailure(NamedTuple):
    stage: str  # "approach" (with the closing) or "retreat"
    shapes: tuple[Shape, ...]  # what collided, for a look-up of the objects it hits
    without: str | None  # the object that motion may touch (the target), None: none


class Sweeps:
    """The volumes B boxes of R hands sweep when each is translated by its motion, computed together (the fcl
    shapes are made one at a time, when a query needs them): a longer box where the motion runs along one of the
    box's axes, else the convex hull of its start and end. Sizes (B, 3), rotations (B, R, 3, 3), centres and motions
    (B, R, 3)."""

    def __init__(self, sizes: np.ndarray, rotations: np.ndarray, centres: np.ndarray, motions: np.ndarray) -> None:
        self.sizes, self.rotations, self.centres, self.motions = sizes, rotations, centres, motions

        # the motion in each box's frame, and whether it runs along one axis (the rest below 1e-7 of it)
        self.local = np.einsum("brji,brj->bri", rotations, motions)
        length = np.linalg.norm(self.local, axis=-1)
        self.along = np.argmax(np.abs(self.local), axis=-1)
        main = np.take_along_axis(self.local, self.along[..., None], axis=-1)[..., 0]
        self.aligned = np.sqrt(np.maximum(0.0, length**2 - main**2)) <= 1e-7 * np.maximum(length, 1e-300)

        # an aligned box grows by the motion along its axis, centred half way
        self.grown = np.broadcast_to(sizes[:, None, :], self.local.shape).copy()
        np.put_along_axis(self.grown, self.along[..., None],
                          np.take_along_axis(self.grown, self.along[..., None], axis=-1) + np.abs(main)[..., None],
                          axis=-1)

        # the bounds of a sweep: those of its start and end boxes together
        start = box_bounds(np.broadcast_to(sizes[:, None, :], self.local.shape), rotations, centres)
        self.bounds = np.stack([np.minimum(start[..., 0, :], start[..., 0, :] + motions),
                                np.maximum(start[..., 1, :], start[..., 1, :] + motions)], axis=-2)

    def shape(self, b: int, i: int) -> Shape:
        """Box ``b`` of hand ``i``, swept."""
        if self.aligned[b, i]:
            return Shape(fcl.Box(*self.grown[b, i]), self.rotations[b, i], self.centres[b, i] + self.motions[b, i] / 2,
                         self.bounds[b, i])
        corners = CORNERS * (self.sizes[b] / 2)
        return Shape(convex(np.concatenate([corners, corners + self.local[b, i]])), self.rotations[b, i],
                     self.centres[b, i], self.bounds[b, i])

    def maker(self, i: int, boxes: list[int] | None = None) -> Callable[[int], Shape]:
        """Hand ``i``'s swept box number k (of ``boxes``, default all) on demand: for ``rows_collide``."""
        return lambda k: self.shape(k if boxes is None else boxes[k], i)


def _stacked(placed: list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]) -> tuple[np.ndarray, ...]:
    """A ``place_boxes_batch`` result as arrays: sizes (B, 3), rotations (B, R, 3, 3), centres (B, R, 3)."""
    return (np.array([p[1] for p in placed]), np.array([p[2] for p in placed]), np.array([p[3] for p in placed]))


def convex(points: np.ndarray) -> fcl.Convex:
    """The convex hull of ``points`` (P, 3) as an fcl shape. fcl's GJK uses only a convex's vertices (its support
    function); the points are given as they are, with one placeholder face, so no hull is computed per query
    (``test_core_motions`` checks this against the true hull's faces, should a future fcl start using them)."""
    points = np.ascontiguousarray(points, dtype=np.float64)
    return fcl.Convex(points, 1, PLACEHOLDER_FACE)


PLACEHOLDER_FACE = np.array([3, 0, 1, 2], dtype=np.int64)


class MotionChecker:
    """The motion checks of one request for one end-effector on one target: ``check`` per grasp; the target's own
    sweep is computed once per retreat direction."""

    def __init__(self, checker: SceneCollisionChecker, target: SceneObject, limits: MotionLimits,
                 effector: EndEffector) -> None:
        self.checker, self.target, self.limits, self.effector = checker, target, limits, effector
        self._lifts: dict[bytes, MotionFailure | None] = {}

        # the stepped target sweep: steps of at most half the thinnest finger (and 5 mm)
        thin = min((float(b.size.min()) for m in effector.modes for b in effector.collision_for(m)
                    if b.attached_to >= 0), default=0.01)
        self.step = min(0.005, thin / 2)

    def check(self, mode: GraspMode, rotation: np.ndarray, translation: np.ndarray, contacts: np.ndarray,
              pads: np.ndarray, aperture: float) -> GraspMotion | MotionFailure:
        """The motion of one grasp that is collision-free at its pose (hand ``rotation`` (3, 3), ``translation``
        (3,), ``contacts`` and ``pads`` (k, 3), scene frame), or what stopped it."""
        return self.check_batch(mode, rotation[None], translation[None], contacts[None], pads[None],
                                np.array([aperture]))[0]

    def check_batch(self, mode: GraspMode, rotations: np.ndarray, translations: np.ndarray, contacts: np.ndarray,
                    pads: np.ndarray, apertures: np.ndarray,
                    closed: list | None = None) -> list[GraspMotion | MotionFailure]:
        """``check`` for R grasps of one mode at once: rotations (R, 3, 3), translations (R, 3), contacts and pads
        (R, k, 3), apertures (R,); ``closed``: their ``place_boxes_batch`` boxes when the caller has them. The boxes
        and sweeps of all R are computed together; the fcl queries go one grasp at a time."""
        limits, checker, target, effector = self.limits, self.checker, self.target, self.effector
        r = len(rotations)
        approach = rotations @ effector.approach_axis  # (R, 3)
        retreat = np.tile(UP, (r, 1)) if limits.retreat == "lift" else -approach
        outcome: list[GraspMotion | MotionFailure | None] = [self._target_sweep(d) for d in retreat]

        # the retreat of the closed hand, the object held
        sizes, rots, closed_centres = _stacked(closed or place_boxes_batch(effector, mode, rotations, translations,
                                                                           contacts, pads))
        away = Sweeps(sizes, rots, closed_centres, np.broadcast_to(retreat * limits.retreat_distance,
                                                                   closed_centres.shape))
        away_near = checker.near(away.bounds)  # (B, R, O)
        for i in range(r):  # (a sweep's shape is made only where its bounds meet something it may not touch)
            if outcome[i] is None and checker.rows_collide(away.maker(i), away_near[:, i], target.id):
                live = checker.live_rows(away_near[:, i], target.id)
                outcome[i] = MotionFailure("retreat", tuple(map(away.maker(i), live)), target.id)

        # the approach of the open hand, then its closing: the widest opening that is free
        fingers = [k for k, b in enumerate(effector.collision_for(mode)) if b.attached_to >= 0]
        tries = np.array([_openings(mode, float(a), effector.finger_clearance) for a in apertures])  # (R, 3)
        mount = effector.mount_for(mode)
        to_mount = mount.tool_in_mount.inverse()
        for attempt, opening in enumerate(tries.T):
            todo = [i for i in range(r) if outcome[i] is None or (
                attempt > 0 and isinstance(outcome[i], MotionFailure) and outcome[i].stage == "approach"
                and tries[i, attempt] < tries[i, attempt - 1])]
            if not todo:
                break
            retract = np.maximum(0.0, (opening - apertures) / 2 - effector.finger_clearance)
            _, _, open_centres = _stacked(place_boxes_batch(effector, mode, rotations, translations,
                                                            contacts - pads * retract[:, None, None], pads))
            sweep = Sweeps(sizes, rots, open_centres,
                           np.broadcast_to(-approach * limits.approach_distance, open_centres.shape))
            closing = Sweeps(sizes, rots, open_centres, closed_centres - open_centres)
            sweep_near, closing_near = checker.near(sweep.bounds), checker.near(closing.bounds)
            for i in todo:
                if checker.rows_collide(sweep.maker(i), sweep_near[:, i]):
                    live = checker.live_rows(sweep_near[:, i])
                    outcome[i] = MotionFailure("approach", tuple(map(sweep.maker(i), live)), None)
                    continue
                rows = closing_near[fingers, i]
                if checker.rows_collide(closing.maker(i, fingers), rows, target.id):
                    live = checker.live_rows(rows, target.id)
                    outcome[i] = MotionFailure("approach", tuple(map(closing.maker(i, fingers), live)), target.id)
                    continue
                pose = RigidTransform(rotations[i], translations[i])
                outcome[i] = GraspMotion(
                    mount_frame=mount.name, mount_pose=pose.compose(to_mount),
                    pre_grasp_pose=RigidTransform(rotations[i],
                                                  translations[i] - approach[i] * limits.approach_distance),
                    approach_direction=approach[i], approach_distance=limits.approach_distance,
                    retreat_direction=retreat[i], retreat_distance=limits.retreat_distance,
                    pre_grasp_aperture=float(opening[i]))
        return outcome

    def _target_sweep(self, direction: np.ndarray) -> MotionFailure | None:
        """Whether the target, moved along ``direction`` from ``LIFT_START`` to the retreat distance, stays clear
        of everything else: its hull's sweep first, its mesh in steps where the hull collides."""
        key = np.round(direction, 9).tobytes()
        if key in self._lifts:
            return self._lifts[key]
        target, checker, distance = self.target, self.checker, self.limits.retreat_distance
        start = direction * LIFT_START
        travel = max(0.0, distance - LIFT_START)
        hull = target_hull(target)
        points = np.concatenate([hull + start, hull + start + direction * travel])
        shape = Shape(convex(points), np.eye(3), np.zeros(3), np.stack([points.min(axis=0), points.max(axis=0)]))
        failure = None
        if checker.shapes_collide([shape], without=target.id):  # the hull is not free: step the mesh itself
            steps = max(1, int(np.ceil(travel / self.step)))
            for s in np.linspace(0.0, travel, steps + 1):
                moved = checker.mesh_shape(target.id, start + direction * s)
                if checker.shapes_collide([moved], without=target.id):
                    failure = MotionFailure("retreat", (moved,), target.id)
                    break
        self._lifts[key] = failure
        return failure


def _openings(mode: GraspMode, aperture: float, clearance: float) -> tuple[float, float, float]:
    """The pads' separations tried before closing, widest first: the mode's pre-grasp aperture, each pad
    ``MIN_RETRACT`` off its contact, each pad ``clearance`` (the end-effector's finger clearance, as at the grasp
    check) off it; never wider than the hand opens unless the grasp itself needs it. Repeats mean fewer tries."""
    widest = mode.aperture_range[1]
    tightest = aperture + 2 * clearance
    narrow = max(tightest, min(widest, aperture + 2 * MIN_RETRACT))
    return max(narrow, min(widest, mode.pre_grasp_aperture)), narrow, tightest


HULLS: BoundedCache[np.ndarray] = BoundedCache(256, 32 << 20, "target_hulls")


def target_hull(target: SceneObject) -> np.ndarray:
    """The vertices (H, 3) of the target's convex hull in the scene frame (kept per mesh content)."""

    def build() -> np.ndarray:
        from scipy.spatial import ConvexHull  # here: scipy.spatial costs a restart 0.2 s before its first output

        vertices = target.mesh.vertices
        return vertices[ConvexHull(vertices, qhull_options="QJ").vertices]

    local = HULLS.get(target.mesh.content_hash, build, 24 * len(target.mesh.vertices))
    return target.pose.apply(local)
