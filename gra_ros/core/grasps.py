"""Grasps from graspable subsurfaces (paper Sec. V-A), the RAND baseline (Sec. VI-A) and grasp-database
pruning with its DATABASE baseline (Sec. V-B).

Budget: ``n_samples`` is the number of grasp configurations evaluated (each rotation about the contact
normal in steps of theta counts as one), the same for MCG and RAND, so their valid-grasp counts compare. A valid
grasp is collision-free at its pose and, with motion limits (the default), on its approach and retreat
(``motions``).

Ranking: by score, grasps on distinct contacts first (``diverse_order``). Score of a grasp, in [0, 1]:
0.6 * alignment + 0.4 * centring, where alignment is the mean over contacts of max(0, -pad_normal .
surface_normal) and centring is 1 - |aperture - mid| / half-range of the mode's aperture range (clipped to
[0, 1]); higher is better.
"""

from __future__ import annotations

import threading
import time
import weakref
from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple, Sequence

import numpy as np
import shapely

from .analysis import ObjectResult
from .collision import (
    PlacedBox,
    SceneCollisionChecker,
    box_corners,
    finger_frames,
    hand_pose,
    hand_translations,
    place_boxes,
    place_boxes_batch,
)
from .constraints import align_contact
from .mcg import EndEffector, GraspMode
from .motions import GraspMotion, MotionChecker, MotionFailure, MotionLimits
from .planar import PlaneFrame
from .proximity import RayTargets, TriangleSet, first_hits
from .scene import SceneObject
from .surfaces import GraspableSubsurface, cumulative_shares, draw_index
from .touch import Touches, close_parallel, line_translations, openings, pad_reach, world_samples
from .transforms import (
    RigidTransform,
    cross3,
    rotation_about_axis,
    rotation_between,
    rotations_about_axis,
    rotations_between,
)


@dataclass(frozen=True, eq=False)
class Grasp:
    end_effector: str
    grasp_mode: str
    pose: RigidTransform  # hand frame in the scene (or, for database entries, the object) frame
    aperture: float  # m
    contacts: np.ndarray  # (k, 3)
    score: float
    motion: GraspMotion | None = None  # how it is executed: mount and pre-grasp poses, approach, retreat


@dataclass(frozen=True, kw_only=True, eq=False)
class PackedGrasps:
    """Grasps without a motion as a few arrays: how a request's candidate database travels and is checked.
    15 000 Grasp objects cost the node's interpreter ~0.5 s to build and ~0.2 s to pickle (one call that holds
    it); these arrays cost milliseconds, and answer processes build the Grasp objects they walk."""

    labels: tuple[tuple[str, str], ...]  # distinct (end_effector, grasp_mode)
    label: np.ndarray  # (n,) index into labels
    rotations: np.ndarray  # (n, 3, 3)
    translations: np.ndarray  # (n, 3)
    apertures: np.ndarray  # (n,)
    scores: np.ndarray  # (n,)
    counts: np.ndarray  # (n,) contacts per grasp
    contacts: np.ndarray  # (sum counts, 3)

    def __len__(self) -> int:
        return len(self.label)

    @staticmethod
    def of(grasps: Sequence[Grasp] | PackedGrasps) -> PackedGrasps | tuple[Grasp, ...]:
        """Packed, bit for bit; grasps that do not fit the arrays (a motion attached, odd contacts) as they are."""
        if isinstance(grasps, PackedGrasps):
            return grasps
        if not grasps or any(g.motion is not None or np.shape(g.contacts)[1:] != (3,)
                             or np.asarray(g.contacts).dtype != np.float64 for g in grasps):
            return tuple(grasps)
        labels: dict[tuple[str, str], int] = {}
        label = np.array([labels.setdefault((g.end_effector, g.grasp_mode), len(labels)) for g in grasps])
        return PackedGrasps(
            labels=tuple(labels), label=label, rotations=np.stack([g.pose.rotation for g in grasps]),
            translations=np.stack([g.pose.translation for g in grasps]),
            apertures=np.array([g.aperture for g in grasps], dtype=np.float64),
            scores=np.array([g.score for g in grasps], dtype=np.float64),
            counts=np.array([len(g.contacts) for g in grasps]), contacts=np.concatenate([g.contacts for g in grasps]))

    @property
    def starts(self) -> np.ndarray:
        """(n + 1,) where each grasp's contacts start in ``contacts``, then the end."""
        return np.concatenate([[0], np.cumsum(self.counts)]).astype(np.int64)

    @property
    def owners(self) -> np.ndarray:
        """(sum counts,) the grasp each contact belongs to."""
        return np.repeat(np.arange(len(self)), self.counts)

    def grasps(self) -> tuple[Grasp, ...]:
        starts = self.starts
        return tuple(
            Grasp(*self.labels[k], RigidTransform(r, t), float(a), self.contacts[lo:hi], float(sc))
            for k, r, t, a, sc, lo, hi in zip(self.label.tolist(), self.rotations, self.translations,
                                              self.apertures.tolist(), self.scores.tolist(), starts[:-1].tolist(),
                                              starts[1:].tolist(), strict=True))

    def grasp(self, i: int) -> Grasp:
        """Grasp ``i`` alone."""
        lo, hi = (int(v) for v in self.starts[i:i + 2])
        return Grasp(*self.labels[int(self.label[i])], RigidTransform(self.rotations[i], self.translations[i]),
                     float(self.apertures[i]), self.contacts[lo:hi].copy(), float(self.scores[i]))

    def for_effector(self, name: str) -> PackedGrasps:
        """The grasps that apply to end-effector ``name`` (theirs and those naming none), in their order."""
        wanted = np.array([ee in ("", name) for ee, _ in self.labels] + [False])
        keep = wanted[self.label] if len(self) else np.zeros(0, dtype=bool)
        if keep.all():
            return self
        return PackedGrasps(
            labels=self.labels, label=self.label[keep], rotations=self.rotations[keep],
            translations=self.translations[keep], apertures=self.apertures[keep], scores=self.scores[keep],
            counts=self.counts[keep], contacts=self.contacts[keep[self.owners]])


@dataclass(frozen=True)
class GraspRun:
    """What one generation run produced and cost."""

    grasps: tuple[Grasp, ...]
    evaluated: int  # configurations tried (the budget)
    time_s: float
    time_to_first_s: float | None
    unclosed: int = 0  # configurations whose other contacts found no place on the mesh (MCG edges, normals)
    unclosed_by: tuple[tuple[str, int], ...] = ()  # (Unclosed value, count) of those, most first
    blocked_by: tuple[tuple[str, int], ...] = ()  # (object id, count) hit by the first colliding configurations
    motion_failures: tuple[tuple[str, int], ...] = ()  # (stage, count): free at the grasp, not on the way
    motion_blocked_by: tuple[tuple[str, str, int], ...] = ()  # (stage, object id, count), first failures
    outside_limit: bool = False  # no subsurface admits an approach within the request's limit


class RejectReason(StrEnum):
    APERTURE = "aperture_out_of_range"
    NO_SURFACE = "no_surface"
    COLLISION = "collision"
    APPROACH_LIMIT = "approach_outside_limit"  # the request's approach cone excludes it
    APPROACH_BLOCKED = "approach_blocked"  # the open hand's approach or its closing collides
    RETREAT_BLOCKED = "retreat_blocked"  # the retreat with the object held collides
    UNKNOWN_MODE = "unknown_mode"
    MALFORMED = "malformed"  # contacts do not match the mode's, or a number is not finite


@dataclass(frozen=True)
class PruneResult:
    kept: tuple[Grasp, ...]  # scene frame, collision-free, in the database's order
    rejected: tuple[tuple[int, RejectReason], ...]  # (index in the database, reason)
    time_s: float
    time_to_first_s: float | None


def _tri_normals(tris: np.ndarray) -> np.ndarray:
    n = cross3(tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def _score(mode: GraspMode, pads: np.ndarray, surface_normals: np.ndarray, aperture: float) -> float:
    align = float(np.mean(np.maximum(0.0, -np.einsum("ij,ij->i", pads, surface_normals))))
    lo, hi = mode.aperture_range
    half = max((hi - lo) / 2, 1e-9)
    centring = float(np.clip(1.0 - abs(aperture - (lo + hi) / 2) / half, 0.0, 1.0))
    return 0.6 * align + 0.4 * centring


def _aperture(mode: GraspMode, rotation: np.ndarray, contacts: np.ndarray) -> float:
    """The hand's opening: a parallel hand's pad separation along its closing axis (its contacts may sit anywhere
    on the pads' faces), else the largest distance between contacts."""
    if mode.parallel:
        return float(openings(mode, rotation[None], contacts[None])[0])
    if len(contacts) < 2:
        return 0.0
    d = np.linalg.norm(contacts[:, None] - contacts[None], axis=-1)
    return float(d.max())


def _sample_on(sub: GraspableSubsurface, rng: np.random.Generator, tries: int = 8) -> np.ndarray | None:
    """A point on the subsurface where the whole contact disk fits (uniform by area, rejection on the eroded
    region)."""
    areas = sub.face_areas
    if sub.contact_region.is_empty or areas.sum() <= 0:
        return None
    for _ in range(tries):
        t = sub.triangles[draw_index(rng, sub.area_cdf)]
        a, b = rng.random(2)
        if a + b > 1:
            a, b = 1 - a, 1 - b
        point = t[0] + a * (t[1] - t[0]) + b * (t[2] - t[0])
        xy = sub.frame.to_local(point)[:2]
        if shapely.contains_xy(sub.contact_region, xy[0], xy[1]):
            return point
    return None


def _local_normal(sub: GraspableSubsurface, point: np.ndarray, radius: float) -> np.ndarray:
    """The area-weighted normal of the subsurface's triangles within ``radius`` of ``point`` (unit, scene frame):
    on a curved line-contact surface the pad meets the surface where its own normal is, not the strip's mean."""
    tris = sub.triangles
    near = np.linalg.norm(tris.mean(axis=1) - point, axis=1) <= radius
    if not near.any():
        return sub.normal
    n = cross3(tris[near, 1] - tris[near, 0], tris[near, 2] - tris[near, 0]).sum(axis=0)  # |cross| = 2 * area
    norm = float(np.linalg.norm(n))
    return sub.normal if norm < 1e-12 or n @ sub.normal <= 0 else n / norm


def _tangent_frame(sub: GraspableSubsurface, point: np.ndarray, normal: np.ndarray) -> PlaneFrame:
    """A plane frame at ``point`` with ``normal``, its first axis the subsurface frame's (so spins stay covariant
    with the object's pose)."""
    u = sub.frame.axes[0] - (sub.frame.axes[0] @ normal) * normal
    if np.linalg.norm(u) < 1e-9:
        u = sub.frame.axes[1] - (sub.frame.axes[1] @ normal) * normal
    u /= np.linalg.norm(u)
    return PlaneFrame(point, np.stack([u, cross3(normal, u), normal]))


class FingerPlacement(NamedTuple):
    """Where every contact of one closed grasp lies (scene frame)."""

    contacts: np.ndarray  # (k, 3) points on the object
    pads: np.ndarray  # (k, 3) the pads' outward normals
    normals: np.ndarray  # (k, 3) the object's surface normals under the pads


def _close_fingers(
    mode: GraspMode, rots: np.ndarray, anchor_index: int, anchor: np.ndarray, delta: float,
    targets: Sequence[np.ndarray], why: dict[str, int] | None = None,
) -> list[FingerPlacement | None]:
    """Other contacts fixed by the MCG, for each of R hand rotations at once: from the anchored contact, along
    each MCG direction, the first point on that contact's target triangles within the edge's distance range and
    with an opposing normal. Per rotation (contacts, pads, normals), or None when some contact finds no place
    (counted in ``why`` by ``Unclosed`` reason: its first finger that failed says why)."""
    k, r = len(mode.contacts), len(rots)
    local = [mode.contact_pose(j) for j in range(k)]
    pads = _pads(mode, rots)
    contacts = np.zeros((r, k, 3))
    normals = np.zeros((r, k, 3))
    contacts[:, anchor_index] = anchor
    ok = np.ones(r, dtype=bool)
    for j in range(k):
        if j == anchor_index:
            continue
        offset = local[j].position - local[anchor_index].position
        norm = float(np.linalg.norm(offset))
        tris = targets[j]
        if norm < 1e-9 or tris.shape[0] == 0:
            if why is not None:
                _tally(why, ok, Unclosed.NOTHING_MET)
            return [None] * r
        directions = rots @ (offset / norm)  # (R, 3)
        t, best = first_hits(anchor, directions, tris)
        hit = np.isfinite(t)
        n = _tri_normals(tris[best])
        facing = np.arccos(np.clip(-np.einsum("ri,ri->r", pads[:, j], n), -1, 1)) <= delta
        if why is not None:  # each configuration under its first failing finger's first failing test
            _tally(why, ok & ~hit, Unclosed.NOTHING_MET)
            _tally(why, ok & hit & ~facing, Unclosed.NOT_OPPOSING)
        ok &= hit & facing
        contacts[:, j] = anchor + np.where(hit, t, 0.0)[:, None] * directions
        normals[:, j] = n
    edges = _edges_hold(mode, contacts)
    if why is not None:
        _tally(why, ok & ~edges, Unclosed.EDGES)
    ok &= edges
    return [FingerPlacement(contacts[i], pads[i], normals[i]) if ok[i] else None for i in range(r)]


def _standoffs(effector: EndEffector, mode: GraspMode) -> tuple[float, ...]:
    """How far back along its approach a parallel hand that collides pinching a line contact is tried again (m): a
    third and two thirds of its pads' reach beyond the closing line, so they still touch where the line met the
    surface (a lying handle: the fingertips off the table). None for other modes: their contacts fix the hand."""
    if not mode.parallel:
        return ()
    reach = pad_reach(effector, mode)
    return (reach / 3, 2 * reach / 3) if reach > 0 else ()


def anchor_in_solids(effector: EndEffector, mode: GraspMode, rotations: np.ndarray, anchor: int, point: np.ndarray,
                      standoff: float, checker: SceneCollisionChecker, target: str) -> np.ndarray:
    """(R,): whether R hands at ``rotations`` with contact ``anchor`` at ``point``, backed off ``standoff`` along
    their approach, certainly put a box into a solid box other than the target (``inside_solids``: the table
    under a lying wrench), whatever the opening: the anchor's finger, and for a parallel hand its palm at both
    ends of the opening (a box is convex: a corner inside at both is inside in between). Such a configuration is
    not worth one of the N."""
    boxes = effector.collision_for(mode)
    if not len(checker.solid_ids) or mode.contacts[anchor].rotation is not None:
        return np.zeros(len(rotations), dtype=bool)  # a swivelling finger's pad turns with its joint
    pad = rotations @ mode.contacts[anchor].normal  # (R, 3) the anchor pad's normal, facing the object
    approach = rotations @ effector.approach_axis
    frames = finger_frames(pad, approach, rotations)
    back = standoff * approach  # (R, 3)

    # the anchor finger's boxes where place_boxes_batch puts them: behind the pad, the clearance off the point
    origin = point - pad * effector.finger_clearance - back
    corners = [box_corners(b.size, frames, origin + frames @ b.center) for b in boxes if b.attached_to == anchor]
    hit = checker.inside_solids(np.concatenate(corners, axis=1), without=target) if corners \
        else np.zeros(len(rotations), dtype=bool)
    if not mode.parallel:
        return hit

    # a parallel hand's fixed boxes, its pads' midpoint on the closing line from the point (opening 0) to max;
    # only for the hands still free, and at the widest opening only the corners inside at the narrowest
    for b in boxes:
        todo = np.flatnonzero(~hit)
        if b.attached_to >= 0 or not len(todo):
            continue
        r, along = rotations[todo], pad[todo]
        centre = point + r @ (b.center - mode.contact_centre) - back[todo]
        narrow = box_corners(b.size, r, centre + mode.aperture_range[0] / 2 * along)  # (n, 8, 3)
        inside = checker.inside_solids(narrow[:, :, None, :], without=target)  # (n, 8)
        some = np.flatnonzero(inside.any(axis=1))
        if not len(some):
            continue
        wide = box_corners(b.size, r[some], centre[some] + mode.aperture_range[1] / 2 * along[some])
        both = inside[some] & checker.inside_solids(wide[:, :, None, :], without=target)
        hit[todo[some]] = both.any(axis=1)
    return hit


class Unclosed(StrEnum):
    """Why a sampled configuration's other contacts found no place on the mesh (``GraspRun.unclosed_by``)."""

    NOTHING_MET = "met no surface across the hand's opening"  # a pad's travel, a finger's edge: nothing there
    TOO_WIDE = "wider apart than the hand opens"  # the pads touch farther apart than the largest opening
    TOO_NARROW = "closer together than the hand closes"  # below the smallest opening (a finger's thickness)
    NOT_OPPOSING = "on surfaces that do not oppose the pads"  # touched normals off by more than delta
    EDGES = "outside the MCG's distance limits"  # every finger landed, some distance edge does not hold
    OUTSIDE_LIMIT = "re-aimed outside the approach limit"  # a pinch turned onto its surfaces' bisector


def _tally(why: dict[str, int], failed: np.ndarray, reason: Unclosed) -> None:
    """Count the configurations ``failed`` (R,) bool under ``reason`` in ``why``."""
    n = int(np.count_nonzero(failed))
    if n:
        why[reason.value] = why.get(reason.value, 0) + n


REAIM_STEPS = 2  # times a pinch whose pads land on surfaces that do not oppose them is re-aimed


def _close_parallel(
    effector: EndEffector, mode: GraspMode, rots: np.ndarray, anchor_index: int | None, origin: np.ndarray,
    delta: float, samples: tuple[np.ndarray, np.ndarray], start: tuple[np.ndarray, np.ndarray] | None = None,
    standoff: float = 0.0, why: dict[str, int] | None = None,
) -> tuple[list[FingerPlacement | None], np.ndarray]:
    """``_close_fingers`` for a parallel mode: both pads close along the line through ``origin`` until they touch
    the target (``touch.close_parallel``); valid where both touch an opposing surface and every edge holds.

    A pinch anchored at a sampled point whose pads touch surfaces that miss opposing them by at most 2 delta (a
    rounded handle, a rim: the sampled normal is not the normal where a flat pad lands) is re-aimed up to
    ``REAIM_STEPS`` times: the closing axis turns onto the bisector of the two touched normals (the direction both
    would oppose) and the pads close again through the same point. Returns the placements and the rotations
    (R, 3, 3) they belong to (re-aimed ones changed). ``standoff``: the hands sit this far back along their
    approach (``close_parallel``). ``why``: the invalid ones are counted there by ``Unclosed`` reason."""
    rots = np.array(rots, dtype=np.float64)
    lo, hi = mode.aperture_range
    pad0 = np.array(mode.contacts[0].normal, dtype=np.float64)

    def close(r: np.ndarray) -> tuple[Touches, np.ndarray, np.ndarray]:
        """Touches of hands ``r``, whether each is valid and whether its normals are what failed."""
        touched = close_parallel(effector, mode, r, origin, *samples, start=start, anchor=anchor_index,
                                 standoff=standoff)
        opposing = -np.einsum("rki,rki->rk", _pads(mode, r), touched.normals)
        width = openings(mode, r, touched.contacts)
        in_range = (width >= lo - 1e-9) & (width <= hi + 1e-9)
        facing = np.all(opposing >= np.cos(delta), axis=1)
        near = np.all(opposing >= np.cos(2 * delta), axis=1)  # turning onto the bisector can bring both within
        return touched, touched.ok & facing & in_range, touched.ok & in_range & near & ~facing

    touched, ok, turnable = close(rots)
    for _ in range(REAIM_STEPS if anchor_index is not None else 0):
        redo = np.flatnonzero(turnable)
        if not len(redo):
            break

        # the axis both touched normals oppose best: pad 0 closes along +axis onto a normal near -axis
        axis = rots[redo] @ pad0
        wanted = touched.normals[redo, 1] - touched.normals[redo, 0]
        length = np.linalg.norm(wanted, axis=1)
        keep = length > 1e-9
        redo, axis, wanted = redo[keep], axis[keep], wanted[keep] / length[keep, None]
        aimed = rotations_between(axis, wanted) @ rots[redo]

        # close the re-aimed hands; those now valid replace their first try
        again, good, still = close(aimed)
        better = good | still
        rots[redo[better]] = aimed[better]
        for field, new in zip(touched, again, strict=True):
            field[redo[better]] = new[better]
        ok[redo[better]] = good[better]
        turnable[:] = False
        turnable[redo[better]] = still[better]
    pads = _pads(mode, rots)
    if why is not None and not ok.all():  # what stopped the invalid ones, as they finally closed
        _tally(why, ~touched.ok, Unclosed.NOTHING_MET)
        met = np.flatnonzero(touched.ok & ~ok)  # both pads touched: the opening or the normals failed
        width = openings(mode, rots[met], touched.contacts[met])
        _tally(why, width > hi + 1e-9, Unclosed.TOO_WIDE)
        _tally(why, width < lo - 1e-9, Unclosed.TOO_NARROW)
        _tally(why, (width >= lo - 1e-9) & (width <= hi + 1e-9), Unclosed.NOT_OPPOSING)
    placements = [FingerPlacement(touched.contacts[i], pads[i], touched.normals[i]) if ok[i] else None
                  for i in range(len(rots))]
    return placements, rots


def _translations(mode: GraspMode, rots: np.ndarray, contacts: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """Hand translations (R, 3): a parallel hand's closing line through ``origin``, other hands by their contacts."""
    return line_translations(mode, rots, origin, contacts) if mode.parallel else hand_translations(mode, rots,
                                                                                                    contacts)


def _edges_hold(mode: GraspMode, contacts: np.ndarray) -> np.ndarray:
    """Whether every MCG distance edge holds between the placed contacts, for each of R grasps (R, k, 3)."""
    ok = np.ones(len(contacts), dtype=bool)
    for e in mode.edges:
        d = np.linalg.norm(contacts[:, e.i] - contacts[:, e.j], axis=1)
        ok &= (d >= e.min_distance - 1e-9) & (d <= e.max_distance + 1e-9)
    return ok


def _open_hand(mode: GraspMode) -> np.ndarray:
    """The mode's contact positions (k, 3) about their mean, spread as far as every distance edge allows: the
    open hand a grasp without surfaces starts from."""
    positions = np.array([c.position for c in mode.contacts])
    centred = positions - positions.mean(axis=0)
    scale = min((e.max_distance / d for e in mode.edges
                 if (d := float(np.linalg.norm(positions[e.i] - positions[e.j]))) > 1e-9), default=1.0)
    return centred * scale


def generate_grasps(
    result: ObjectResult, target: SceneObject, effector: EndEffector, checker: SceneCollisionChecker,
    n_samples: int = 500, theta: float = np.deg2rad(15.0), rng: np.random.Generator | None = None,
    delta: float = np.deg2rad(20.0), limits: MotionLimits | None = MotionLimits(),
) -> GraspRun:
    """Sec. V-A: sample a subsurface by area, a contact on it, the others by the MCG, rotations by theta.

    The N configurations go where grasps are likely: subsurfaces are drawn by area (line contacts at
    ``LINE_WEIGHT``) times (valid points + 1) / (points tried + 1); at each point the theta rotations are ordered
    by ``approach_order`` and the clearest quarter is tried first (on a strip: the clearest alone, the quarter
    only if its pads closed), the rest only if those gave a grasp free at its pose; rotations ``anchor_in_solids``
    (certain collisions with a solid: the table) are not evaluated. ``limits``: the approach cone (rotations
    outside it are never evaluated, subsurfaces no spin of which fits it never drawn) and the approach and retreat
    every valid grasp passes (``motions``; checked in batches, so the weights above count grasps free at their
    pose); None: the grasp pose only."""
    rng = rng or np.random.default_rng(0)
    t0 = time.perf_counter()
    everything = list(result.subsurfaces)
    evaluated = 0
    if not everything:
        return GraspRun((), 0, time.perf_counter() - t0, None)
    cone = limits or MotionLimits()  # the subsurfaces a sampled contact may sit on: some spin fits the cone
    subs = [s for s in everything if cone.admits(effector, effector.mode(s.grasp_mode), s.contact_index, s.normal,
                                                 s.surface.spread if s.surface is not None else 0.0)]
    if not subs:
        return GraspRun((), 0, time.perf_counter() - t0, None, outside_limit=True)
    motions = None if limits is None else MotionChecker(checker, target, limits, effector)
    pending = _Executable(effector, motions, checker, t0)
    delta = effector.tolerance(delta)
    by_assignment: dict[tuple[str, int], dict[int, GraspableSubsurface]] = {}
    for s in everything:
        by_assignment.setdefault((s.grasp_mode, s.assignment_id), {})[s.contact_index] = s
    # per mode and contact, every graspable triangle of it: where a finger closing from a curved strip may land
    # (modes closing along their MCG edges; parallel modes close to first touch on ``samples``)
    pieces: dict[tuple[str, int], list[np.ndarray]] = {}
    closing_by_edges = {m.name for m in effector.modes if not m.parallel}
    if any(s.surface is not None and s.surface.curved and s.grasp_mode in closing_by_edges for s in everything):
        for s in everything:  # only fingers closing along the edges from a curved strip land on them
            if s.grasp_mode in closing_by_edges:
                pieces.setdefault((s.grasp_mode, s.contact_index), []).append(s.triangles)
    anywhere = {key: np.concatenate(tris) for key, tris in pieces.items()}
    samples = world_samples(target.mesh, target.pose) if any(m.parallel for m in effector.modes) else None
    # area contacts first: a line-contact subsurface (a handle's strip) is sampled at a fraction of its area
    weights = np.array([s.area * (LINE_WEIGHT if _is_line(s, effector) else 1.0) for s in subs])
    tried = np.zeros(len(subs))
    good = np.zeros(len(subs))
    steps = max(1, round(2 * np.pi / theta))
    probe = max(1, steps // 4)  # rotations tried first at a new point: the clearest approaches
    backs = {m.name: _standoffs(effector, m) for m in effector.modes}  # where a colliding pinch is tried again
    aligned: dict[int, np.ndarray] = {}  # per flat subsurface drawn, its pad's ``align_contact`` rotation
    misses = unclosed = 0
    unclosed_by: dict[str, int] = {}  # Unclosed value -> count, over the configurations counted in ``unclosed``
    blocked: dict[str, int] = {}
    examined = 0  # colliding configurations whose blockers were looked up (a sample, for the report)
    while evaluated < n_samples and misses < 50 * n_samples:
        # spend the budget where earlier points of the same subsurface gave valid grasps
        w = weights * (good + 1.0) / (tried + 1.0)
        pick = draw_index(rng, cumulative_shares(w))
        sub = subs[pick]
        mode = effector.mode(sub.grasp_mode)
        point = _sample_on(sub, rng)
        if point is None:
            misses += 1
            continue
        targets = None if mode.parallel else _edge_targets(sub, mode, by_assignment, anywhere)
        if sub.surface is not None and sub.surface.curved:  # the pad meets the strip where its normal opposes it
            normal = _local_normal(sub, point, sub.surface.footprint)
            base = align_contact(mode.contacts[sub.contact_index].normal, _tangent_frame(sub, point, normal))
        else:  # a flat subsurface's frame: the same hand rotation at every point of it, computed once
            normal = sub.normal
            base = aligned.get(pick)
            if base is None:
                base = aligned[pick] = align_contact(mode.contacts[sub.contact_index].normal, sub.frame)
        phase = rng.random() * 2 * np.pi
        turns = rotations_about_axis(normal, phase + np.arange(steps) * theta) @ base
        turns = turns[cone.allows(turns @ effector.approach_axis)]  # no budget on forbidden approaches
        if not len(turns):
            misses += 1
            continue
        line = _is_line(sub, effector)
        standoffs = backs[mode.name] if line else ()  # handles, rims: a colliding pinch is tried farther back
        turns = turns[~anchor_in_solids(effector, mode, turns, sub.contact_index, point, max(standoffs, default=0.0),
                                         checker, target.id)]  # nor on a finger inside the table
        if not len(turns):
            misses += 1
            tried[pick] += 1
            continue
        order = approach_order(effector, mode, sub.contact_index, point, turns, checker.object_bounds)
        found = closes = 0
        first = 1 if line else probe  # on a strip, whether the pads close at all hardly depends on the spin
        for stage, batch in enumerate((order[:first], order[first:probe], order[probe:])):
            if evaluated >= n_samples or (stage == 1 and not closes) or (stage == 2 and not found):
                break  # the next clearest only where the clearest closed, the rest only where they gave a grasp
            rots = turns[batch[: n_samples - evaluated]]
            if not len(rots):
                continue
            evaluated += len(rots)
            for standoff in (0.0, *standoffs):
                why = None if standoff else unclosed_by  # what ``unclosed`` counts: the first try of each
                if mode.parallel:  # re-aimed pinches may have turned: they keep to the approach cone too
                    closed, rots = _close_parallel(effector, mode, rots, sub.contact_index, point, delta, samples,
                                                   standoff=standoff, why=why)
                    inside = cone.allows(rots @ effector.approach_axis)
                    if why is not None and not inside.all():
                        _tally(why, np.array([c is not None for c in closed]) & ~inside, Unclosed.OUTSIDE_LIMIT)
                    closed = [c if inside[i] else None for i, c in enumerate(closed)]
                else:
                    closed = _close_fingers(mode, rots, sub.contact_index, point, delta, targets, why=why)
                valid = [i for i, c in enumerate(closed) if c is not None]
                if not standoff:
                    unclosed += len(rots) - len(valid)
                    closes += len(valid)
                if not valid:
                    break
                contacts_v = np.array([closed[i].contacts for i in valid])
                pads_v = np.array([closed[i].pads for i in valid])
                rots_v = rots[valid]
                translations = _translations(mode, rots_v, contacts_v, point)
                translations -= standoff * (rots_v @ effector.approach_axis)
                placed = place_boxes_batch(effector, mode, rots_v, translations, contacts_v, pads_v)
                collides = checker.hands_collide(placed, checker.overlaps(placed))
                free, hit = [], []  # (k, i) collision-free at the grasp; k of those tried again farther back
                for k, i in enumerate(valid):
                    if not collides[k]:
                        free.append((k, i))
                        continue
                    hit.append(k)
                    if not standoff and examined < BLOCKER_SAMPLE and not pending.grasps and not pending.count:
                        examined += 1
                        for oid in checker.blockers(placed, k):
                            blocked[oid] = blocked.get(oid, 0) + 1
                for k, i in free:
                    contacts, pads, normals = closed[i]
                    if not mode.parallel:
                        normals[sub.contact_index] = normal
                    pending.add(mode, rots_v[k], translations[k], contacts, pads, normals,
                                [(name, size, r[k], c[k]) for name, size, r, c in placed])
                    found += 1
                if not hit:
                    break
                rots = rots_v[hit]
        tried[pick] += 1
        good[pick] += found > 0
    pending.flush()
    return GraspRun(diverse_order(pending.grasps), evaluated, time.perf_counter() - t0, pending.first, unclosed,
                    tuple(sorted(unclosed_by.items(), key=lambda kv: (-kv[1], kv[0]))),
                    tuple(sorted(blocked.items(), key=lambda kv: (-kv[1], kv[0]))),
                    tuple(sorted(pending.failures.items())),
                    tuple((stage, oid, n) for (stage, oid), n in sorted(pending.blocked.items(),
                                                                       key=lambda kv: (-kv[1], kv[0]))))


class _Waiting(NamedTuple):
    """A grasp free at its pose, waiting for its motion checks (scene frame)."""

    rotation: np.ndarray  # (3, 3) hand
    translation: np.ndarray  # (3,)
    contacts: np.ndarray  # (k, 3)
    pads: np.ndarray  # (k, 3)
    normals: np.ndarray  # (k, 3)
    aperture: float
    boxes: list  # its closed hand's (name, size, rotation, centre) per box


class _Executable:
    """Grasps free at their pose on their way to becoming Grasps: without motion checks at once; with them
    (``motions``), checked together per mode once ``FLUSH`` are waiting and at the end (one batch of boxes and
    sweeps, not one per sampled point). ``first``: seconds from ``t0`` to the first executable grasp."""

    def __init__(self, effector: EndEffector, motions: MotionChecker | None, checker: SceneCollisionChecker,
                 t0: float) -> None:
        self.effector, self.motions, self.checker, self.t0 = effector, motions, checker, t0
        self.waiting: dict[str, tuple[GraspMode, list]] = {}
        self.count = 0
        self.grasps: list[Grasp] = []
        self.first: float | None = None
        self.failures: dict[str, int] = {}
        self.blocked: dict[tuple[str, str], int] = {}

    def add(self, mode: GraspMode, rotation: np.ndarray, translation: np.ndarray, contacts: np.ndarray,
            pads: np.ndarray, normals: np.ndarray, boxes: list) -> None:
        """One grasp free at its pose; ``boxes``: its closed hand's (name, size, rotation, centre) per box."""
        aperture = _aperture(mode, rotation, contacts)
        if self.motions is None:
            self._keep(mode, rotation, translation, contacts, pads, normals, aperture, None)
            return
        self.waiting.setdefault(mode.name, (mode, []))[1].append(
            _Waiting(rotation, translation, contacts, pads, normals, aperture, boxes))
        self.count += 1
        if self.count >= FLUSH:
            self.flush()

    def flush(self) -> None:
        for mode, items in self.waiting.values():
            rotations, translations, contacts, pads, apertures = (
                np.array([getattr(it, f) for it in items])
                for f in ("rotation", "translation", "contacts", "pads", "aperture"))
            boxes = [(name, size, np.array([it.boxes[b][2] for it in items]),
                      np.array([it.boxes[b][3] for it in items]))
                     for b, (name, size, _, _) in enumerate(items[0].boxes)]
            moves = self.motions.check_batch(mode, rotations, translations, contacts, pads, apertures, boxes)
            for it, motion in zip(items, moves, strict=True):
                if isinstance(motion, MotionFailure):
                    _count_failure(motion, self.checker, self.failures, self.blocked, sample=not self.grasps)
                else:
                    self._keep(mode, it.rotation, it.translation, it.contacts, it.pads, it.normals, it.aperture,
                               motion)
        self.waiting.clear()
        self.count = 0

    def _keep(self, mode: GraspMode, rotation: np.ndarray, translation: np.ndarray, contacts: np.ndarray,
              pads: np.ndarray, normals: np.ndarray, aperture: float, motion: GraspMotion | None) -> None:
        self.grasps.append(Grasp(self.effector.name, mode.name, RigidTransform(rotation, translation), aperture,
                                 contacts, _score(mode, pads, normals, aperture), motion))
        if self.first is None:
            self.first = time.perf_counter() - self.t0


FLUSH = 64  # grasps free at their pose waiting for their motion checks at most


def _count_failure(failure: MotionFailure, checker: SceneCollisionChecker, failures: dict[str, int],
                   blocked: dict[tuple[str, str], int], sample: bool) -> None:
    """Count a grasp free at its pose whose approach or retreat collides; while ``sample`` (nothing valid yet) and
    for the first ``BLOCKER_SAMPLE`` of a stage, also what it hits (for the report)."""
    failures[failure.stage] = failures.get(failure.stage, 0) + 1
    if sample and failures[failure.stage] <= BLOCKER_SAMPLE:
        for oid in checker.shape_hits(failure.shapes, failure.without):
            blocked[(failure.stage, oid)] = blocked.get((failure.stage, oid), 0) + 1


def _edge_targets(sub: GraspableSubsurface, mode: GraspMode, by_assignment: dict,
                  anywhere: dict[tuple[str, int], np.ndarray]) -> list[np.ndarray]:
    """Per contact of a mode closing along its MCG edges, the triangles its finger may land on: its subsurface of
    the same assignment; from a curved strip, any graspable triangle of that contact (the antipode may lie in a
    neighbouring strip's region)."""
    group = by_assignment[(sub.grasp_mode, sub.assignment_id)]
    targets = [group[j].triangles if j in group else np.empty((0, 3, 3)) for j in range(len(mode.contacts))]
    if sub.surface is not None and sub.surface.curved:
        targets = [anywhere[(sub.grasp_mode, j)] if j != sub.contact_index else targets[j]
                   for j in range(len(mode.contacts))]
    return targets


BLOCKER_SAMPLE = 100  # colliding configurations examined for what they hit, while no valid grasp is found
LINE_WEIGHT = 0.3  # sampling weight of a line-contact subsurface's area, relative to an area contact's
APPROACH_PROBES = np.array([0.02, 0.04, 0.06, 0.08, 0.10])  # m behind the contacts, along the approach


DIVERSITY_DISTANCE = 0.01  # m: grasps whose contacts all lie this close to a better one's are "the same contacts"


def diverse_order(grasps: Sequence[Grasp]) -> tuple[Grasp, ...]:
    """Best score first, but a grasp whose contacts all lie within ``DIVERSITY_DISTANCE`` of a grasp already
    ranked (the same contacts, another spin about the normal) waits until every distinct grasp is listed: the top
    grasps a planner gets differ in where they touch. Nothing is dropped."""
    ranked = sorted(grasps, key=lambda g: -g.score)
    first: list[Grasp] = []
    later: list[Grasp] = []
    kept: dict[tuple, list[np.ndarray]] = {}  # (mode, contact count) -> contacts of the grasps in ``first``
    for g in ranked:
        seen = kept.setdefault((g.grasp_mode, g.contacts.shape), [])
        same = bool(seen) and bool((np.linalg.norm(np.array(seen) - g.contacts, axis=2).max(axis=1)
                                    < DIVERSITY_DISTANCE).any())
        if same:
            later.append(g)
        else:
            first.append(g)
            seen.append(g.contacts)
    return tuple(first + later)


def _is_line(sub: GraspableSubsurface, effector: EndEffector) -> bool:
    return sub.surface is not None and 0.0 < sub.surface.footprint < effector.contact_radius


def approach_order(effector: EndEffector, mode: GraspMode, anchor_index: int, anchor: np.ndarray,
                   rotations: np.ndarray, object_bounds: np.ndarray) -> np.ndarray:
    """Indices of the R hand ``rotations`` (R, 3, 3), clearest approach first: for each, points behind the contacts'
    centre along the approach (where the palm and the fingers' roots go) are counted inside the objects' bounding
    boxes (O, 2, 3); fewer first, ties in the given order. A cheap prior, no rotation is dropped: a hand coming up
    through the table or through the object's own body is tried last."""
    local = np.array([c.position for c in mode.contacts])
    centre = anchor + rotations @ (local.mean(axis=0) - local[anchor_index])  # (R, 3)
    approach = rotations @ effector.approach_axis  # (R, 3)

    # probe points behind the contacts (R, P, 3), and how many fall inside some object's box
    probes = centre[:, None, :] - approach[:, None, :] * APPROACH_PROBES[None, :, None]
    inside = np.all((probes[:, :, None, :] >= object_bounds[None, None, :, 0])
                    & (probes[:, :, None, :] <= object_bounds[None, None, :, 1]), axis=-1)
    return np.argsort(inside.any(axis=2).sum(axis=1), kind="stable")


def random_grasps(
    target: SceneObject, effector: EndEffector, checker: SceneCollisionChecker, n_samples: int = 500,
    rng: np.random.Generator | None = None, delta: float = np.deg2rad(20.0), stop_at_first: bool = False,
    limits: MotionLimits | None = MotionLimits(),
) -> GraspRun:
    """RAND (Sec. VI-A): hand poses around the target approaching its centre, no surfaces; same budget and checks.
    ``stop_at_first``: end at the first valid grasp (a feasibility probe); ``evaluated`` says how many were tried.
    ``limits``: as in ``generate_grasps`` (orientations are drawn inside the approach cone).

    The hand is placed with its contact centre at a random point of the target's bounding box, a random
    orientation, fingers open as far as the MCG's distance edges allow; each finger closes along its pad normal to
    the first surface of the target (a parallel mode's pads: to their first touch inside their faces, as in
    generation); valid when every pad meets an opposing surface, every edge holds and the
    hand is collision-free.
    """
    rng = rng or np.random.default_rng(0)
    delta = effector.tolerance(delta)
    t0 = time.perf_counter()
    first: float | None = None
    tris = target.world_triangles
    normals_all = _tri_normals(tris)
    caster = RayTargets(tris)  # prepared once: RAND casts every finger at the whole target
    lo, hi = target.bounds
    samples = world_samples(target.mesh, target.pose) if any(m.parallel for m in effector.modes) else None
    grasps: list[Grasp] = []
    evaluated = 0
    motions = None if limits is None else MotionChecker(checker, target, limits, effector)

    def motion_of(mode: GraspMode, pose: RigidTransform, cp: np.ndarray, pads: np.ndarray,
                  aperture: float) -> GraspMotion | MotionFailure | None:
        return None if motions is None else motions.check(mode, pose.rotation, pose.translation, cp, pads, aperture)

    for _ in range(n_samples):
        if stop_at_first and grasps:
            break
        evaluated += 1
        mode = effector.modes[rng.integers(len(effector.modes))]
        rot = _random_rotation(rng, effector, limits)
        centre = lo + rng.random(3) * (hi - lo)
        open_width = mode.aperture_range[1]
        if mode.parallel:  # the open pads close from both sides of the centre until they touch
            half = np.full(1, open_width / 2)
            placed = _close_parallel(effector, mode, rot[None], None, centre, delta, samples, (-half, half))[0][0]
            if placed is None:
                continue
            cp = placed.contacts
            pose = RigidTransform(rot, line_translations(mode, rot[None], centre, cp[None])[0])
            if checker.boxes_collide(place_boxes(effector, mode, pose, cp, placed.pads)):
                continue
            aperture = _aperture(mode, rot, cp)
            motion = motion_of(mode, pose, cp, placed.pads, aperture)
            if isinstance(motion, MotionFailure):
                continue
            grasps.append(Grasp(effector.name, mode.name, pose, aperture, cp,
                                _score(mode, placed.pads, placed.normals, aperture), motion))
            if first is None:
                first = time.perf_counter() - t0
            continue
        contacts, pads, surf_n = [], [], []
        ok = True
        for c, offset in zip(mode.contacts, _open_hand(mode), strict=True):
            pad = rot @ c.normal
            start = centre + rot @ offset
            hit, nearest = caster.first_hits(start, pad[None])
            t, best = float(hit[0]), int(nearest[0])
            if not np.isfinite(t) or t > open_width or np.arccos(np.clip(-pad @ normals_all[best], -1, 1)) > delta:
                ok = False
                break
            contacts.append(start + t * pad)
            pads.append(pad)
            surf_n.append(normals_all[best])
        if not ok:
            continue
        cp = np.array(contacts)
        if not _edges_hold(mode, cp[None])[0]:
            continue
        aperture = _aperture(mode, rot, cp)
        pose = hand_pose(effector, mode, rot, cp)
        if checker.boxes_collide(place_boxes(effector, mode, pose, cp, np.array(pads))):
            continue
        motion = motion_of(mode, pose, cp, np.array(pads), aperture)
        if isinstance(motion, MotionFailure):
            continue
        grasps.append(Grasp(effector.name, mode.name, pose, aperture, cp, _score(mode, np.array(pads),
                                                                                    np.array(surf_n), aperture),
                            motion))
        if first is None:
            first = time.perf_counter() - t0
    grasps.sort(key=lambda g: -g.score)
    return GraspRun(tuple(grasps), evaluated, time.perf_counter() - t0, first)


def _random_rotation(rng: np.random.Generator, effector: EndEffector, limits: MotionLimits | None) -> np.ndarray:
    """A uniformly random hand rotation; with an approach cone, one whose approach is uniform inside it (a
    direction on the cone's cap, then a random spin about it)."""
    if limits is None or not limits.limited:
        return RigidTransform.from_pose([0, 0, 0], rng.normal(size=4)).rotation
    axis = limits.cone_axis
    cos_angle = 1.0 - rng.random() * (1.0 - np.cos(limits.cone_half_angle))
    side = rotation_between([0.0, 0.0, 1.0], axis)
    phi = rng.random() * 2 * np.pi
    sin_angle = np.sqrt(max(0.0, 1.0 - cos_angle**2))
    direction = side @ np.array([sin_angle * np.cos(phi), sin_angle * np.sin(phi), cos_angle])
    spin = rotation_about_axis(direction, rng.random() * 2 * np.pi)
    return spin @ rotation_between(effector.approach_axis, direction)


_INDEXES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()
_INDEX_LOCK = threading.Lock()


class SurfaceIndex:
    """Nearest-point queries against an end-effector's graspable subsurfaces on one object (scene frame)."""

    def __init__(self, subsurfaces: Sequence[GraspableSubsurface]) -> None:
        by_mode: dict[str, list[np.ndarray]] = {}
        for s in subsurfaces:
            by_mode.setdefault(s.grasp_mode, []).append(s.triangles)
        self._by_mode = {mode: TriangleSet(np.concatenate(tris)) for mode, tris in by_mode.items()}

    @staticmethod
    def of(result: ObjectResult) -> SurfaceIndex:
        """The index of one analysis result, built once and kept while the result lives (results are immutable)."""
        with _INDEX_LOCK:
            index = _INDEXES.get(result)
            if index is None:
                index = _INDEXES[result] = SurfaceIndex(result.subsurfaces)
            return index

    def distance(self, mode: str, points: np.ndarray) -> np.ndarray:
        """Distance from each point (P, 3) to the nearest subsurface triangle of ``mode``, inf beyond 1 cm."""
        triangles = self._by_mode.get(mode)
        if triangles is None:
            return np.full(len(np.reshape(points, (-1, 3))), np.inf)
        return triangles.distances(points, 0.01)


def prune_database(
    candidates: Sequence[Grasp], target: SceneObject, result: ObjectResult, effector: EndEffector,
    checker: SceneCollisionChecker, tolerance: float = 0.005, stop_at_first: bool = False,
    limits: MotionLimits | None = MotionLimits(),
) -> PruneResult:
    """Sec. V-B: keep the database grasps (object frame) whose contacts lie within ``tolerance`` of a graspable
    subsurface of their mode and that are collision-free in the scene, inside the approach limit and on the way
    in and out (``limits``, as in ``generate_grasps``); a reason for every rejection."""
    return _walk(candidates, target, effector, checker, SurfaceIndex.of(result), tolerance, stop_at_first, limits)


def walk_database(
    candidates: Sequence[Grasp], target: SceneObject, effector: EndEffector, checker: SceneCollisionChecker,
    limits: MotionLimits | None = MotionLimits(),
) -> PruneResult:
    """DATABASE baseline: check the grasps in order, without the surfaces, until one is valid."""
    return _walk(candidates, target, effector, checker, None, 0.0, True, limits)


CHUNK = 32  # database grasps evaluated together at most (one surface query and one box placement per mode)


def _walk(
    candidates: Sequence[Grasp], target: SceneObject, effector: EndEffector, checker: SceneCollisionChecker,
    index: SurfaceIndex | None, tolerance: float, stop_at_first: bool, limits: MotionLimits | None,
) -> PruneResult:
    """Evaluate database grasps in order: mode, form, aperture, approach limit, (with ``index``) contacts on
    surfaces, collisions at the grasp, then on the approach and the retreat.
    They go in chunks of 1, 2, 4, ... ``CHUNK`` grasps (an early valid grasp pays for little look-ahead): one
    nearest-neighbour query and one batched box placement per chunk and mode, then the collision checks in order."""
    t0 = time.perf_counter()
    kept: list[Grasp] = []
    rejected: list[tuple[int, RejectReason]] = []
    first: float | None = None
    motions = None if limits is None else MotionChecker(checker, target, limits, effector)
    start, size = 0, 1
    while start < len(candidates) and not (stop_at_first and kept):
        ids = range(start, min(len(candidates), start + size))
        start, size = ids.stop, min(CHUNK, 2 * size)
        ready: dict[GraspMode, list[int]] = {}  # mode -> candidates that passed the cheap checks
        for i in ids:
            g = candidates[i]
            mode = _mode_named(effector, g.grasp_mode)
            reason = (RejectReason.UNKNOWN_MODE if mode is None else RejectReason.MALFORMED
                      if malformation(g, mode) is not None else None if _aperture_ok(mode, g)
                      else RejectReason.APERTURE)
            if reason is None:
                ready.setdefault(mode, []).append(i)
            else:
                rejected.append((i, reason))
        placed: dict[int, tuple] = {}
        for mode, group in ready.items():
            scene_grasps = _in_scene([candidates[i] for i in group], target)
            if limits is not None and limits.limited:
                inside = limits.allows(scene_grasps[0] @ effector.approach_axis)
                rejected += [(i, RejectReason.APPROACH_LIMIT) for i, ok in zip(group, inside, strict=True) if not ok]
                group = [i for i, ok in zip(group, inside, strict=True) if ok]
                scene_grasps = tuple(a[inside] for a in scene_grasps)
            if index is not None:
                on = _on_surfaces(index, mode.name, scene_grasps[2], tolerance)
                rejected += [(i, RejectReason.NO_SURFACE) for i, ok in zip(group, on, strict=True) if not ok]
                group = [i for i, ok in zip(group, on, strict=True) if ok]
                scene_grasps = tuple(a[on] for a in scene_grasps)
            if group:
                boxes = place_boxes_batch(effector, mode, *scene_grasps, _pads(mode, scene_grasps[0]))
                placed.update({i: (scene_grasps, boxes, k) for k, i in enumerate(group)})
        for i in sorted(placed):
            (rotations, translations, contacts), boxes, k = placed[i]
            if checker.placed_collide(boxes, k):
                rejected.append((i, RejectReason.COLLISION))
                continue
            g = candidates[i]
            motion = None
            if motions is not None:
                mode = effector.mode(g.grasp_mode)
                motion = motions.check(mode, rotations[k], translations[k], contacts[k],
                                       _pads(mode, rotations[k][None])[0], g.aperture)
                if isinstance(motion, MotionFailure):
                    rejected.append((i, RejectReason.APPROACH_BLOCKED if motion.stage == "approach"
                                     else RejectReason.RETREAT_BLOCKED))
                    continue
            kept.append(Grasp(g.end_effector, g.grasp_mode, RigidTransform(rotations[k], translations[k]), g.aperture,
                              contacts[k], g.score, motion))
            if first is None:
                first = time.perf_counter() - t0
                if stop_at_first:
                    break
    return PruneResult(tuple(kept), tuple(sorted(rejected)), time.perf_counter() - t0, first)


def malformation(g: Grasp, mode: GraspMode) -> str | None:
    """Why a database grasp cannot be evaluated as a grasp of ``mode`` (None: it can)."""
    k = len(mode.contacts)
    if g.contacts.shape != (k, 3):
        return f"mode '{mode.name}' has {k} contacts, the grasp has {len(g.contacts)}"
    if not (np.all(np.isfinite(g.contacts)) and np.isfinite(g.aperture) and np.isfinite(g.score)):
        return "contacts, aperture and score must be finite numbers"

    # the hand must be where its contacts are: no contact farther from the hand frame than the mode can reach
    reach = _reach(mode)
    with np.errstate(over="ignore", invalid="ignore"):  # 1e308-sized numbers: inf, refused below
        far = float(np.linalg.norm(g.contacts - g.pose.translation, axis=1).max())
    if far > reach + 0.05:
        return f"a contact lies {far:.3g} m from the hand frame; mode '{mode.name}' reaches {reach:.3f} m"
    return None


def _reach(mode: GraspMode) -> float:
    """How far from the hand frame a contact of ``mode`` can lie, m (the mode's farthest contact, fully open)."""
    return max(float(np.linalg.norm(c.position)) for c in mode.contacts) + mode.aperture_range[1]


def candidate_problem(candidates: Sequence[Grasp] | PackedGrasps, effectors: Sequence[EndEffector]) -> str:
    """The first candidate grasp that an end-effector it applies to cannot evaluate as the grasp it names ("" if
    none): a wrong number of contacts or a non-finite number is a client error, not a grasp that happens to fail.
    Packed candidates are screened all at once (``_suspects``), then ``malformation`` decides on each suspect in
    order: the same answer and message as grasp by grasp."""
    if isinstance(candidates, PackedGrasps):
        for i in _suspects(candidates, effectors).tolist():
            why = _problem_of(candidates.grasp(i), i, effectors)
            if why:
                return why
        return ""
    for i, g in enumerate(candidates):
        why = _problem_of(g, i, effectors)
        if why:
            return why
    return ""


def _problem_of(g: Grasp, i: int, effectors: Sequence[EndEffector]) -> str:
    for e in effectors:
        mode = _mode_named(e, g.grasp_mode) if g.end_effector in ("", e.name) else None
        why = None if mode is None else malformation(g, mode)
        if why:
            return f"candidate_grasps[{i}] ({e.name}, {g.grasp_mode}): {why}"
    return ""


def _suspects(packed: PackedGrasps, effectors: Sequence[EndEffector]) -> np.ndarray:
    """The indices (ascending) of every packed grasp ``malformation`` may refuse for some end-effector it
    applies to (a superset: the reach test keeps a margin)."""
    n = len(packed)
    owners = packed.owners

    # finiteness per grasp: its contacts, aperture and score
    bad_contacts = np.bincount(owners, weights=~np.isfinite(packed.contacts).all(axis=1), minlength=n) > 0
    unfinished = bad_contacts | ~np.isfinite(packed.apertures) | ~np.isfinite(packed.scores)

    # each grasp's farthest contact from its hand frame
    with np.errstate(over="ignore", invalid="ignore"):
        distance = np.linalg.norm(packed.contacts - packed.translations[owners], axis=1)
    far = np.full(n, -np.inf)
    np.maximum.at(far, owners, np.where(np.isnan(distance), np.inf, distance))

    # per label and end-effector it applies to: the mode's contact count and reach
    suspect = np.zeros(n, dtype=bool)
    for k, (name, mode_name) in enumerate(packed.labels):
        rows = packed.label == k
        for e in effectors:
            mode = _mode_named(e, mode_name) if name in ("", e.name) else None
            if mode is None:
                continue
            reach = _reach(mode)
            suspect |= rows & ((packed.counts != len(mode.contacts)) | unfinished | (far > reach + 0.05 - 1e-9))
    return np.flatnonzero(suspect)


def _mode_named(effector: EndEffector, name: str) -> GraspMode | None:
    try:
        return effector.mode(name)
    except KeyError:
        return None


def _aperture_ok(mode: GraspMode, g: Grasp) -> bool:
    amin, amax = mode.aperture_range
    return amin - 1e-6 <= g.aperture <= amax + 1e-6


def _in_scene(grasps: Sequence[Grasp], target: SceneObject) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Object-frame grasps of one mode in the scene frame: hand rotations (R, 3, 3), translations (R, 3) and
    contacts (R, k, 3)."""
    pose = target.pose
    rotations = np.einsum("ij,rjk->rik", pose.rotation, np.array([g.pose.rotation for g in grasps]))
    translations = pose.apply(np.array([g.pose.translation for g in grasps]))
    return rotations, translations, pose.apply(np.array([g.contacts for g in grasps]))


def grasp_boxes(effector: EndEffector, grasp: Grasp) -> list[PlacedBox]:
    """The end-effector's collision boxes (scene frame) of a grasp at its pose, fingers on their contacts: what
    the collision check placed (for display: ``~/grasp_markers``)."""
    mode = effector.mode(grasp.grasp_mode)
    return place_boxes(effector, mode, grasp.pose, grasp.contacts, _pads(mode, grasp.pose.rotation[None])[0])


def _pads(mode: GraspMode, rotations: np.ndarray) -> np.ndarray:
    """Pad normals (R, k, 3) of R hands of ``mode`` (rotations (R, 3, 3), scene frame)."""
    return np.einsum("rij,kj->rki", rotations, np.array([c.normal for c in mode.contacts]))


def _on_surfaces(index: SurfaceIndex, mode: str, contacts: np.ndarray, tolerance: float) -> np.ndarray:
    """Whether every contact of each grasp (R, k, 3) lies within ``tolerance`` of a graspable subsurface."""
    d = index.distance(mode, contacts.reshape(-1, 3)).reshape(contacts.shape[:2])
    return np.all(d <= tolerance, axis=1)
