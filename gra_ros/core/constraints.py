"""Constraint satisfaction (paper Sec. IV-C, Alg. 2): graspable subsurfaces of one object for one end-effector.

For every grasp mode, every contact c as the first one and every pruned surface s: the rotation that turns
c's pad normal onto -n_s fixes the hand up to a spin about n_s (sampled every ``spin_step``) and, since
normals only need to agree within delta, a small tilt (sampled at +-``tilt_fraction`` * delta); each other
contact must find a surface whose normal opposes its own within delta, using its rotation range if it has one
(MATCH SURFACE). Each surviving contact->surface assignment is then refined pairwise: contact j's region is
swept along the direction from j to i by the edge's [min, max] distance (SWEEP) and intersected with contact
i's region (INTERSECT), and opened by the contact disk, until nothing changes. What remains for each contact
is where it can be placed while all others can be placed too. A curved line-contact surface (a handle's strip,
whose normals turn by ``spread``) matches a pad within delta plus the spreads of the two surfaces (at most 2
delta in all), only in two-contact modes; its sweeps are widened by how far the two surfaces leave their planes
(plus a footprint), and grasp generation checks the edge on the mesh.

MATCH needs only the surfaces, and a refinement only its surfaces' regions, so both are kept per mesh
(``MeshSolve``, in the surface set's memo): MATCH runs once per mesh in the object frame and each scene keeps
the hits on its surviving surfaces (with the scene-frame distance test MATCH on the scene would apply: the same
candidates), and an assignment whose surfaces no neighbour reaches is refined once per mesh. A new scene then
refines only the assignments its cuts change. A small surface set's normal matching depends only on its
surfaces' orientations: the boxes of a dense scene, whatever their sizes, share it (``ORIENTED_MATCH``).

Sweeps are exact for planar regions: clip the source region to the strip where the travel distance is within
[min, max] (an affine function of the source's 2-D coordinates), then map it onto the target plane along the
sweep direction (an affine map of the plane).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field, replace
from typing import NamedTuple, Sequence

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from .cache import BoundedCache
from .mcg import DistanceEdge, EndEffector, GraspMode
from .planar import (
    EMPTY,
    PlaneFrame,
    clip_triangles_to_region,
    content_key,
    erode,
    intersection,
    open_region,
    snap_affine,
    triangle_areas,
    union2,
)
from .pruning import PrunedSurface
from .surfaces import GraspableSubsurface, Surface, SurfaceSet, read_only
from .transforms import RigidTransform, cross3, cross_norms, rotations_about_axis


@dataclass(frozen=True)
class ConstraintParameters:
    """Angles in radians."""

    normal_tolerance: float = np.deg2rad(20.0)  # delta, unless the end-effector sets its own
    spin_step: float = np.deg2rad(30.0)  # sampling of the free rotation about the first contact's normal
    tilt_fraction: float = 0.5  # the first pad may tilt by this share of delta (about both in-plane axes)
    rotation_step: float = np.deg2rad(10.0)  # sampling of a contact's own rotation range
    min_sweep_cosine: float = 0.2  # skip a sweep that grazes the target plane (direction nearly in-plane)
    max_assignments: int = 5000  # per object, end-effector and mode
    rotations_per_assignment: int = 6  # best-aligned hand rotations refined per contact->surface assignment
    curved_rotations_per_assignment: int = 2  # the same for an assignment with a curved strip (widened sweeps)
    passes: int = 2


@dataclass(eq=False)
class SolveMemo:
    """What one object's Alg. 2 computed, for the next run on the same object: the MATCH candidates (they depend
    on the parent surfaces, not on the pruned regions; their hand rotations are turned with the object when it
    moved), each assignment's refined regions (2-D in the surfaces' own frames, so they depend only on its own
    pruned regions, not on the pose) and the clipped triangles (object frame). A neighbour that cuts one face
    then re-solves only the assignments that use that face, whether or not the object moved."""

    context: tuple
    pose: RigidTransform | None = None
    pose_key: object = field(default_factory=object)  # ``pose``'s identity for the triangles ``clipped`` holds
    match: dict = field(default_factory=dict)
    mappings: dict = field(default_factory=dict)  # keyed by the ids of the regions, which ``keep`` holds alive
    clipped: dict = field(default_factory=dict)
    keep: list = field(default_factory=list)


@dataclass(frozen=True, eq=False)
class _Clipped:
    """A subsurface's triangles: clipped in the object frame once, posed in the scene frame per pose."""

    local: np.ndarray
    area: float
    contact_region: BaseGeometry
    posed_for: object = None  # the memo pose_key ``triangles`` and ``parent`` were computed for
    triangles: np.ndarray | None = None
    parent: np.ndarray | None = None


def _context(pruned: Sequence[PrunedSurface], delta: float, radius: float, params: ConstraintParameters) -> tuple:
    return tuple(p.surface for p in pruned), delta, radius, params


def _turned(candidates: list[Candidate], rotation: np.ndarray) -> list[Candidate]:
    """MATCH candidates of an object that turned by ``rotation`` (scene frame) since they were found."""
    return [c._replace(rotation=rotation @ c.rotation) for c in candidates]


class SweepMap(NamedTuple):
    """How a point (x, y) of a source plane lands on a destination plane when moved along one direction:
    travelling t = alpha + beta . (x, y), arriving at the affine image ``matrix`` . (x, y) + ``offset``."""

    alpha: float
    beta: np.ndarray  # (2,)
    matrix: np.ndarray  # (2, 2)
    offset: np.ndarray  # (2,)

    @property
    def coefficients(self) -> list[float]:
        """As shapely's ``affine_transform`` takes them: [a, b, d, e, xoff, yoff]."""
        (a, b), (d, e) = self.matrix
        return [a, b, d, e, self.offset[0], self.offset[1]]


def sweep_map(src_frame: PlaneFrame, dst_frame: PlaneFrame, direction: np.ndarray) -> SweepMap | None:
    """The ``SweepMap`` from ``src_frame``'s plane to ``dst_frame``'s along ``direction``; None where the
    direction runs along the destination plane or sees the source plane edge-on.

    A source point o + x u + y v travels t = alpha + beta . (x, y) to meet the destination plane (normal n) and
    lands, in the destination's axes (U, V), at ``matrix`` (x, y) + ``offset``: the columns are u and v each
    carried along by beta's share of the direction. In plain floats: it runs per refined contact pair, where
    numpy's call overheads on 3-vectors cost 10x the arithmetic."""
    (nx, ny, nz), d, o = dst_frame.normal.tolist(), direction.tolist(), src_frame.origin.tolist()
    denom = nx * d[0] + ny * d[1] + nz * d[2]
    if abs(denom) < 1e-9:
        return None
    u, v = src_frame.axes[0].tolist(), src_frame.axes[1].tolist()
    big_u, big_v = dst_frame.axes[0].tolist(), dst_frame.axes[1].tolist()
    gap = [q - p for q, p in zip(dst_frame.origin.tolist(), o, strict=True)]
    alpha = (nx * gap[0] + ny * gap[1] + nz * gap[2]) / denom
    bu = -(nx * u[0] + ny * u[1] + nz * u[2]) / denom
    bv = -(nx * v[0] + ny * v[1] + nz * v[2]) / denom

    # the images of the source's origin and unit axes, relative to the destination's origin
    start = [alpha * d[i] - gap[i] for i in range(3)]
    ex = [u[i] + bu * d[i] for i in range(3)]
    ey = [v[i] + bv * d[i] for i in range(3)]

    def dot(w: list, x: list) -> float:
        return w[0] * x[0] + w[1] * x[1] + w[2] * x[2]

    a, b, dd, e = dot(big_u, ex), dot(big_u, ey), dot(big_v, ex), dot(big_v, ey)
    if abs(a * e - b * dd) < 1e-12:
        return None
    return SweepMap(alpha, np.array([bu, bv]), np.array([[a, b], [dd, e]]), np.array([dot(big_u, start),
                                                                                  dot(big_v, start)]))


def _box_corners(bounds: tuple[float, float, float, float]) -> tuple[tuple[float, float], ...]:
    """The corners of one box (x0, y0, x1, y1) as plain floats, in ``_corners``' order."""
    x0, y0, x1, y1 = bounds
    return (x0, y0), (x1, y0), (x0, y1), (x1, y1)


def _corner_travels(mapping: SweepMap, corners: Sequence[tuple[float, float]]) -> list[float]:
    """How far each corner travels under ``mapping`` (alpha + beta . (x, y)), in plain floats: it runs per refined
    pair, where numpy's call overhead on 4 corners costs 10x the arithmetic."""
    bx, by = mapping.beta.tolist()
    return [mapping.alpha + x * bx + y * by for x, y in corners]


def _corners(bounds) -> np.ndarray:
    """(..., 4, 2) corners of 2-D boxes (..., 4) given as (x0, y0, x1, y1), as shapely's ``bounds`` gives one."""
    b = np.asarray(bounds, dtype=np.float64)
    return np.stack([b[..., [0, 1]], b[..., [2, 1]], b[..., [0, 3]], b[..., [2, 3]]], axis=-2)


def swept_bounds(mapping: SweepMap, bounds: tuple[float, float, float, float]) -> np.ndarray:
    """(2, 2) min / max corner enclosing the image of a source box (x0, y0, x1, y1) under ``mapping``: it encloses
    every ``sweep_onto`` of a region inside that box (whatever its distance limits)."""
    return _swept_boxes(mapping.matrix[None], mapping.offset[None], _corners(bounds)[None])[0]


def _swept_boxes(matrix: np.ndarray, offset: np.ndarray, src: np.ndarray) -> np.ndarray:
    """(C, 2, 2) ``swept_bounds`` of C boxes (corners ``src`` (C, 4, 2)) under C affine maps (C, 2, 2), (C, 2)."""
    landed = src @ matrix.transpose(0, 2, 1) + offset[:, None, :]
    return np.stack([landed.min(axis=1), landed.max(axis=1)], axis=1)


def sweep_onto(
    src_frame: PlaneFrame, src_region: BaseGeometry, dst_frame: PlaneFrame, direction: np.ndarray,
    t_min: float, t_max: float,
) -> BaseGeometry:
    """{p in dst plane : p = q + t * direction, q in src region, t in [t_min, t_max]}, as 2-D in ``dst_frame``."""
    mapping = None if src_region.is_empty else sweep_map(src_frame, dst_frame, direction)
    return sweep_along(mapping, src_region, t_min, t_max)


def sweep_along(mapping: SweepMap | None, src_region: BaseGeometry, t_min: float, t_max: float) -> BaseGeometry:
    """``sweep_onto`` with its plane-to-plane ``mapping`` computed already (None: the direction is degenerate)."""
    if mapping is None or src_region.is_empty:
        return EMPTY
    alpha, beta = mapping.alpha, mapping.beta
    bounds = src_region.bounds
    x0, y0, x1, y1 = bounds
    travel = _corner_travels(mapping, _box_corners(bounds))
    if t_min <= min(travel) and max(travel) <= t_max:  # the whole region travels a distance in range
        return snap_affine(src_region, mapping.coefficients)
    # the strip alpha + beta.(x, y) in [t_min, t_max], as a polygon covering the source region
    reach = 2.0 * (abs(x0) + abs(x1) + abs(y0) + abs(y1)) + 1.0
    bb = float(beta @ beta)
    if bb < 1e-18:  # parallel planes: every point travels alpha
        if not t_min <= alpha <= t_max:
            return EMPTY
        strip = None
    else:
        along = np.array([-beta[1], beta[0]]) / np.sqrt(bb) * reach
        p_lo = beta * (t_min - alpha) / bb
        p_hi = beta * (t_max - alpha) / bb
        strip = shapely.Polygon([p_lo - along, p_lo + along, p_hi + along, p_hi - along])
    part = src_region if strip is None else intersection(src_region, strip)
    if part.is_empty:
        return EMPTY
    return snap_affine(part, mapping.coefficients)


def _perpendicular(v: np.ndarray) -> np.ndarray:
    helper = np.array([1.0, 0.0, 0.0]) if abs(v[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    p = cross3(helper, v)
    return p / np.linalg.norm(p)


def align_contact(contact_normal: np.ndarray, surface_frame: PlaneFrame) -> np.ndarray:
    """The hand rotation that turns a pad normal onto -n of a surface, with spin zero defined by the surface's
    own plane frame (which moves with its object), so results are covariant with the scene's pose."""
    z_h = contact_normal / np.linalg.norm(contact_normal)
    x_h = _perpendicular(z_h)
    hand = np.stack([x_h, cross3(z_h, x_h), z_h], axis=1)
    z_t = -surface_frame.normal
    x_t = surface_frame.axes[0] - (surface_frame.axes[0] @ z_t) * z_t
    x_t /= np.linalg.norm(x_t)
    target = np.stack([x_t, cross3(z_t, x_t), z_t], axis=1)
    return target @ hand.T


def _angles(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angles between each row of ``a`` and each row of ``b`` (unit vectors), as atan2(|a x b|, a . b): unlike
    arccos it stays accurate near 0, so a rigid motion of the scene cannot reorder near-equal candidates."""
    cross = cross_norms(np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(b, dtype=np.float64))
    return np.round(np.arctan2(cross, a @ b.T), 9)


def _box_distance_range(b1: np.ndarray, b2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(min, max) distances between points of boxes b1 and b2 ((..., 2, 3) each, broadcast: one box against S,
    or S pairs)."""
    lo1, hi1, lo2, hi2 = b1[..., 0, :], b1[..., 1, :], b2[..., 0, :], b2[..., 1, :]
    gap = np.maximum(0.0, np.maximum(lo1 - hi2, lo2 - hi1))
    far = np.maximum(np.abs(hi1 - lo2), np.abs(hi2 - lo1))
    return np.linalg.norm(gap, axis=-1), np.linalg.norm(far, axis=-1)


class Candidate(NamedTuple):
    """A MATCH SURFACE hit: one surface per contact and a hand rotation under which every pad meets its normal.
    (A named tuple: a scan's MATCH makes 10^4 of them, a frozen dataclass costs 5x as much to make; compared by
    identity only.)"""

    mapping: tuple[int, ...]  # surface index (into the pruned list) per contact
    rotation: np.ndarray  # hand rotation (scene frame)
    angles: tuple[float, ...]  # each contact's own rotation
    error: float  # sum of the contacts' normal mismatches, rad
    order: tuple[int, int, int, int]  # (first contact, surface, spin, tilt) sample indices: pose-free tie-break


def _contact_normal_options(mode: GraspMode, params: ConstraintParameters) -> list[tuple[np.ndarray, np.ndarray]]:
    """Per contact: its own rotation samples and the pad normal (end-effector frame) at each."""
    out = []
    for j, c in enumerate(mode.contacts):
        thetas = c.rotation.samples(params.rotation_step) if c.rotation else np.zeros(1)
        out.append((thetas, np.array([mode.contact_pose(j, float(t)).normal for t in thetas])))
    return out


class BestFits(NamedTuple):
    """One contact's best own rotation against every surface, under each of T hand rotations."""

    thetas: np.ndarray  # (Q,) the contact's own rotation samples
    best: np.ndarray  # (T, S) index into ``thetas`` of the best-aligned sample per surface
    error: np.ndarray  # (T, S) its normal mismatch, rad
    ok: np.ndarray  # (T, S) within delta (and, once edges are applied, within reach)


def _best_fits(option: tuple[np.ndarray, np.ndarray], rots: np.ndarray, normals: np.ndarray,
               delta: float | np.ndarray) -> BestFits:
    """For one contact with own rotation samples ``option`` (thetas, pad normals in the hand frame), under each of
    T hand rotations: per surface the best rotation sample (T, S), its normal mismatch (T, S) and whether that is
    within delta (T, S; ``delta`` may be per surface, (S,)); [thetas, best, best_err, ok]."""
    thetas, local_normals = option
    pads = (local_normals @ rots.transpose(0, 2, 1)).reshape(-1, 3)  # (T * Q, 3)
    err = _angles(pads, -normals).reshape(len(rots), len(thetas), len(normals))
    best = err.argmin(axis=1)
    best_err = np.take_along_axis(err, best[:, None, :], axis=1)[:, 0, :]
    return BestFits(thetas, best, best_err, best_err <= delta)


class MatchHits(NamedTuple):
    """MATCH SURFACE hits in listing order (the first contact's surface, the first contact, the hand's turn,
    then the other contacts' surfaces, as a nested loop lists them), all in one frame. Compact, since a mesh
    keeps its hits: rotations are indices into a table, dedupe keys are ids."""

    rotations: np.ndarray  # (R, 3, 3) the hand rotations the hits use
    rotation: np.ndarray  # (H,) int: each hit's, into ``rotations``
    mapping: np.ndarray  # (H, k) int: each contact's surface
    angles: np.ndarray  # (H, k) each contact's own rotation
    error: np.ndarray  # (H,) normal mismatch summed over the contacts, rad
    order: np.ndarray  # (H, 4) int: (first contact, its surface, spin, tilt) sample indices
    key: np.ndarray  # (H,) int: equal for hits with the same surfaces, own rotations and hand rotation (rounded)

    def take(self, index: np.ndarray) -> MatchHits:
        return MatchHits(self.rotations, *(f[index] for f in self[1:]))


class _Block(NamedTuple):
    """The hits of one first contact on one surface: ``MatchHits`` fields, with the block's own rotation table
    and the dedupe keys as rows."""

    rotations: np.ndarray  # (T, 3, 3) one per turn of the hand
    rotation: np.ndarray
    mapping: np.ndarray
    angles: np.ndarray
    error: np.ndarray
    order: np.ndarray
    rows: np.ndarray  # (H, 2k + 3 or 2k + 6) surfaces, own rotations, the hand's rotation rounded


ROW_HASH = np.random.default_rng(20261225).integers(1, 2**63, size=64, dtype=np.uint64) | np.uint64(1)


def row_classes(rows: np.ndarray) -> np.ndarray:
    """(H,) int: equal exactly where rows of ``rows`` (H, W) float64 are equal bit for bit, numbered in no
    particular order. A 64-bit hash of each row's bits grouped by one integer sort (a byte-wise ``np.unique`` of
    the rows sorts 10x slower on a scan's 10^5 hits), then checked: rows with one hash must have the same bits,
    else numpy's byte-wise grouping decides."""
    bits = np.ascontiguousarray(rows, dtype=np.float64).view(np.uint64)
    if bits.shape[1] > len(ROW_HASH):
        return _bytewise_classes(bits)

    # the hash: the columns' bits times odd constants, summed modulo 2**64
    hashed = (bits * ROW_HASH[: bits.shape[1]]).sum(axis=1, dtype=np.uint64)

    # its classes, exact when every row equals its class's first row
    _, first, classes = np.unique(hashed, return_index=True, return_inverse=True)
    classes = classes.ravel()
    if (bits == bits[first[classes]]).all():
        return classes
    return _bytewise_classes(bits)


def _bytewise_classes(bits: np.ndarray) -> np.ndarray:
    """(H,) ``row_classes`` by numpy's byte-wise grouping of the rows (H, W) of 64-bit words."""
    return np.unique(bits.view(np.dtype((np.void, 8 * bits.shape[1]))).ravel(), return_inverse=True)[1].ravel()


def _joined(blocks: Sequence[_Block], k: int) -> MatchHits:
    """The blocks' hits as one ``MatchHits`` (one rotation table; key rows numbered by their content)."""
    if not blocks:
        return MatchHits(np.empty((0, 3, 3)), np.empty(0, dtype=np.int32), np.empty((0, k), dtype=np.int32),
                         np.empty((0, k)), np.empty(0), np.empty((0, 4), dtype=np.int32), np.empty(0, dtype=np.int64))
    offsets = np.cumsum([0] + [len(b.rotations) for b in blocks[:-1]])
    key = row_classes(np.concatenate([b.rows for b in blocks]))  # compared as bits: no -0.0 in them
    return MatchHits(np.concatenate([b.rotations for b in blocks]),
                     np.concatenate([b.rotation + o for b, o in zip(blocks, offsets, strict=True)]).astype(np.int32),
                     np.concatenate([b.mapping for b in blocks]).astype(np.int32),
                     np.concatenate([b.angles for b in blocks]), np.concatenate([b.error for b in blocks]),
                     np.concatenate([b.order for b in blocks]).astype(np.int32), key.ravel().astype(np.int64))


def _match_block(mode: GraspMode, a: int, first: int, turns: list, rots: np.ndarray, fits: dict[int, BestFits],
                 any_rotation: bool) -> _Block | None:
    """Every combination of surfaces that meets all the other contacts under each turn of the hand, with ``a``
    as the first contact's surface, listed as a nested loop would (turn, then each other contact's surface)."""
    k = len(mode.contacts)
    others = [j for j in range(k) if j != first]

    # the hits: a boolean grid over (turn, surface of each other contact), restricted to surfaces met at all
    columns = [np.flatnonzero(fits[j].ok.any(axis=0)) for j in others]
    grid = np.ones((len(turns),) + (1,) * len(others), dtype=bool)
    for axis, (j, cols) in enumerate(zip(others, columns, strict=True)):
        shape = [len(turns)] + [1] * len(others)
        shape[1 + axis] = len(cols)
        grid = grid & fits[j].ok[:, cols].reshape(shape)
    hits = np.nonzero(grid)
    turn = hits[0]
    if turn.size == 0:
        return None

    # per hit, each contact's surface, own rotation and mismatch (the first contact: surface a, exactly)
    mapping = np.full((turn.size, k), a, dtype=np.intp)
    angles = np.zeros((turn.size, k))
    error = np.zeros(turn.size)
    for axis, (j, cols) in enumerate(zip(others, columns, strict=True)):
        s = cols[hits[1 + axis]]
        thetas, best = fits[j].thetas, fits[j].best
        mapping[:, j] = s
        angles[:, j] = thetas[best[turn, s]]
    for j in range(k):  # summed in contact order, as the scalar sum did
        if j != first:
            error = error + fits[j].error[turn, mapping[:, j]]

    # the dedupe key: the surfaces, the contacts' rotations and the hand rotation (pad normal, x axis) rounded
    rot_key = np.round(rots @ mode.contacts[0].normal, 6)
    if any_rotation:
        rot_key = np.concatenate([rot_key, np.round(rots[:, :, 0], 6)], axis=1)
    key = np.concatenate([mapping, angles, rot_key[turn]], axis=1) + 0.0  # + 0.0: -0.0 and 0.0 are one key
    samples = np.array([(first, a, si, ti) for si, ti in turns], dtype=np.int64)
    return _Block(rots, turn, mapping, angles, error, samples[turn], key)


def _sorted_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(rows, axis=0, return_inverse=True)`` for rows (H, k) of non-negative ints: the distinct rows in
    lexicographic order and each row's index among them, by one sort of the rows read as numbers in base
    max + 1 (``axis=0`` sorts the rows as records, 5x slower on a scan's 10^4 hits)."""
    base = int(rows.max()) + 1 if rows.size else 1
    if rows.shape[1] * np.log2(base) >= 62:  # the numbers would not fit in 64 bits
        groups, inverse = np.unique(rows, axis=0, return_inverse=True)
        return groups, inverse.ravel()
    code = np.zeros(len(rows), dtype=np.int64)
    for column in rows.T.astype(np.int64):
        code = code * base + column
    _, first, inverse = np.unique(code, return_index=True, return_inverse=True)
    return rows[first], inverse.ravel()


def _best_candidates(hits: MatchHits, spreads: np.ndarray, params: ConstraintParameters) -> list[Candidate]:
    """The hits, each dedupe key at its first occurrence (at most ``max_assignments`` x
    ``rotations_per_assignment`` of them), then per assignment (the surfaces' tuple) the best-aligned few
    (``rotations_per_assignment``, or ``curved_rotations_per_assignment`` with a curved strip): sorted by the
    mismatch rounded to 1e-6 rad (ties must not depend on the pose), then the pose-free sample order. Listed by
    assignment, at most ``max_assignments`` of them."""
    if not len(hits.error):
        return []

    # first occurrences of the keys, in listing order
    _, first_at = np.unique(hits.key, return_index=True)
    kept = hits.take(np.sort(first_at)[: params.max_assignments * params.rotations_per_assignment])
    mapping, order = kept.mapping, kept.order

    # best-aligned first (rounded as Python's round does), then the sample order; stable, so ties keep listing order
    rounded = np.array([round(e, 6) for e in kept.error.tolist()])
    ranked = np.lexsort((order[:, 3], order[:, 2], order[:, 1], order[:, 0], rounded))

    # per assignment its first few in that ranking; assignments in the order of their surfaces' tuples
    groups, group_of = _sorted_rows(mapping)
    by_group = ranked[np.argsort(group_of[ranked], kind="stable")]
    starts = np.searchsorted(group_of[by_group], np.arange(len(groups)))
    rank = np.arange(len(by_group)) - starts[group_of[by_group]]
    limit = np.where(spreads[groups].any(axis=1), params.curved_rotations_per_assignment,
                     params.rotations_per_assignment)
    chosen = by_group[(rank < limit[group_of[by_group]]) & (group_of[by_group] < params.max_assignments)]
    rotations = kept.rotations[kept.rotation[chosen]]  # a copy: the candidates must not hold the table alive
    rows = zip(mapping[chosen].tolist(), kept.angles[chosen].tolist(), kept.error[chosen].tolist(),
               order[chosen].tolist(), strict=True)  # Python numbers, converted once per field
    return [Candidate(tuple(m), rotations[n], tuple(a), e, tuple(o)) for n, (m, a, e, o) in enumerate(rows)]


class _Faces(NamedTuple):
    """What MATCH reads of S surfaces, all in one frame (the scene's, or their object's)."""

    frames: Sequence[PlaneFrame]
    normals: np.ndarray  # (S, 3)
    spreads: np.ndarray  # (S,) a curved strip's normal spread, 0 for a flat surface


class _Placed(NamedTuple):
    """A MATCH block with where it was listed from: the first contact and its surface."""

    surface: int  # a, the first contact's surface
    first: int  # the first contact
    block: _Block


SHARED_MATCH_SURFACES = 16  # surface sets this small (primitives) share MATCH's normal matching by orientation
ORIENTED_MATCH: BoundedCache[tuple[_Placed, ...]] = BoundedCache(512, 64 << 20, "oriented_match")


def _match_hits(mode: GraspMode, faces: _Faces, reach, delta: float, params: ConstraintParameters) -> MatchHits:
    """MATCH SURFACE for every first contact and surface, in listing order. ``reach(a)``: (min, max) distances
    (S,) between points of surface a and of each surface, or bounds of them (a pair out of an edge's range is no
    hit).

    A small surface set's normal matching (everything but the reach test) depends only on its surfaces'
    orientations, which the boxes of a dense scene share whatever their sizes: it is kept by orientation content
    (``ORIENTED_MATCH``) and the reach test applied to its hits (``_reached``: the same hits in the same order as
    the test applied before listing them, which a larger set does to list fewer)."""
    k = len(mode.contacts)
    if len(faces.frames) > SHARED_MATCH_SURFACES:
        return _joined([p.block for p in _match_blocks(mode, faces, delta, params, reach)], k)
    key = (_mcg_signature(mode), float(delta), params, faces.normals.tobytes(), faces.spreads.tobytes(),
           b"".join(f.axes.tobytes() for f in faces.frames))
    placed = ORIENTED_MATCH.get(key, lambda: _shared(_match_blocks(mode, faces, delta, params)), _nbytes)
    reaches: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    blocks: list[_Block] = []
    for p in placed:
        if p.surface not in reaches:
            reaches[p.surface] = reach(p.surface)
        block = _reached(mode, p, *reaches[p.surface])
        if block is not None:
            blocks.append(block)
    return _joined(blocks, k)


def _match_blocks(mode: GraspMode, faces: _Faces, delta: float, params: ConstraintParameters,
                  reach=None) -> list[_Placed]:
    """MATCH's blocks for every first contact and surface, in listing order: with ``reach`` only the pairs in an
    edge's range, without it every pair whose normals match."""
    normals, spreads = faces.normals, faces.spreads
    k = len(mode.contacts)
    spins = np.arange(0.0, 2 * np.pi - 1e-9, params.spin_step)
    normal_options = _contact_normal_options(mode, params)
    any_rotation = k > 2 or any(c.rotation for c in mode.contacts)
    tilt = params.tilt_fraction * delta
    out: list[_Placed] = []
    for a, frame_a in enumerate(faces.frames):
        # within delta the pad need not be exactly anti-parallel to the surface: tilt the hand a little too
        tilts = [np.eye(3)[None]]
        if tilt > 0:
            tilts += [rotations_about_axis(ax, np.array([tilt, -tilt])) for ax in frame_a.axes[:2]]
        tilt_rots = np.concatenate(tilts)  # (U, 3, 3)
        spin_rots = rotations_about_axis(normals[a], spins)  # (P, 3, 3)

        # every turn of the hand, spin-major: turn (si, ti) = tilt ti after spin si, (P * U, 3, 3)
        turn_rots = (tilt_rots[None] @ spin_rots[:, None]).reshape(-1, 3, 3)
        turns = list(itertools.product(range(len(spin_rots)), range(len(tilt_rots))))
        reach_a = None if reach is None else reach(a)
        for first in range(k):
            base = align_contact(mode.contacts[first].normal, frame_a)
            rots = turn_rots @ base
            # per other contact, for all turns at once: its best own rotation and mismatch against every surface
            # the extra allowance of curved strips is capped at delta (looser pairs explode into assignments)
            tolerances = delta + np.minimum(spreads + spreads[a], delta)
            if k > 2:  # a multi-finger mode needs planar surfaces for its sweeps: no curved strip takes part
                if spreads[a] > 0:
                    break
                tolerances = np.where(spreads > 0, -1.0, tolerances)
            fits = {j: _best_fits(normal_options[j], rots, normals, tolerances) for j in range(k) if j != first}
            for j in fits if reach_a is not None else ():
                edge = mode.edge(first, j)
                if edge is not None:
                    fits[j].ok[...] &= ((reach_a[0] <= edge.max_distance) & (reach_a[1] >= edge.min_distance))[None]
            block = _match_block(mode, a, first, turns, rots, fits, any_rotation)
            if block is not None:
                out.append(_Placed(a, first, block))
    return out


def _shared(placed: list[_Placed]) -> tuple[_Placed, ...]:
    """Blocks made read-only, to be kept in ``ORIENTED_MATCH`` and read by every mesh of that orientation."""
    for p in placed:
        for a in p.block:
            read_only(a)
    return tuple(placed)


def _nbytes(placed: tuple[_Placed, ...]) -> int:
    """What shared blocks hold, bytes (their arrays, and a few hundred per block)."""
    return sum(256 + sum(a.nbytes for a in p.block) for p in placed)


def _reached(mode: GraspMode, placed: _Placed, dmin: np.ndarray, dmax: np.ndarray) -> _Block | None:
    """The hits of an unreached block (``_match_blocks`` without ``reach``) whose pairs with the first contact are
    in their edges' ranges (``dmin``, ``dmax``: the first contact's surface's (S,) reach); None when none is."""
    block, first = placed.block, placed.first
    keep = np.ones(len(block.rotation), dtype=bool)
    for j in range(len(mode.contacts)):
        edge = mode.edge(first, j) if j != first else None
        if edge is not None:
            s = block.mapping[:, j]
            keep &= (dmin[s] <= edge.max_distance) & (dmax[s] >= edge.min_distance)
    if keep.all():
        return block
    if not keep.any():
        return None
    return block._replace(rotation=block.rotation[keep], mapping=block.mapping[keep], angles=block.angles[keep],
                          error=block.error[keep], order=block.order[keep], rows=block.rows[keep])


def match_surfaces(mode: GraspMode, pruned: Sequence[PrunedSurface], delta: float,
                   params: ConstraintParameters) -> list[Candidate]:
    """MATCH SURFACE for every first contact and surface: the assignments whose normals can all be met (scene
    frame; pairs are kept in an edge's range by their parent surfaces' scene-frame boxes)."""
    faces = _Faces([p.frame for p in pruned], np.array([p.normal for p in pruned]),
                   np.array([p.surface.spread for p in pruned]))
    bounds = np.array([p.world_bounds for p in pruned])
    hits = _match_hits(mode, faces, lambda a: _box_distance_range(bounds[a], bounds), delta, params)
    return _best_candidates(hits, faces.spreads, params)


SPHERE_MARGIN = 1e-9  # m: rounding allowance of the pose-free reach test


def mesh_match(mode: GraspMode, surfaces: Sequence[Surface], delta: float, params: ConstraintParameters
               ) -> MatchHits:
    """MATCH SURFACE on all of one mesh's surfaces in the object frame, once per mesh: hits with surface-set
    indices. Pairs are kept by a reach test that holds in every pose: a surface lies in a ball (centre c, radius
    R) and its scene-frame box, whatever the rotation, in the ball of radius sqrt(3) R, so every pair that the
    scene-frame boxes of ``match_surfaces`` keep is kept here; ``scene_candidates`` then applies those boxes."""
    faces = _Faces([s.frame for s in surfaces], np.array([s.normal for s in surfaces]),
                   np.array([s.spread for s in surfaces]))
    points = [s.triangles.reshape(-1, 3) for s in surfaces]
    centres = np.array([(p.min(axis=0) + p.max(axis=0)) / 2 for p in points]).reshape(-1, 3)
    radii = np.sqrt(3.0) * np.array([np.linalg.norm(p - c, axis=1).max() for p, c in zip(points, centres,
                                                                                          strict=True)])

    def reach(a: int) -> tuple[np.ndarray, np.ndarray]:
        gap = np.linalg.norm(centres - centres[a], axis=1)
        return gap - radii - radii[a] - SPHERE_MARGIN, gap + radii + radii[a] + SPHERE_MARGIN

    return _match_hits(mode, faces, reach, delta, params)


def scene_candidates(mode: GraspMode, hits: MatchHits, pruned: Sequence[PrunedSurface], set_size: int,
                     rotation: np.ndarray, params: ConstraintParameters) -> list[Candidate]:
    """``match_surfaces(mode, pruned, ...)`` from the mesh's ``mesh_match`` hits (object frame, surface-set
    indices of a set of ``set_size``), the object turned by ``rotation``: the hits on surfaces that survived
    pruning, kept in each edge's range by the scene-frame boxes as ``match_surfaces`` keeps them, in the same
    listing order, then the same choice of the best."""
    index = np.full(set_size, -1, dtype=np.intp)
    index[[p.surface.index for p in pruned]] = np.arange(len(pruned))
    mapping = index[hits.mapping]
    keep = (mapping >= 0).all(axis=1)

    # the edges from the first contact, on the pruned surfaces' scene-frame boxes
    bounds = np.array([p.world_bounds for p in pruned]).reshape(-1, 2, 3)
    first = hits.order[:, 0]
    for f, j in itertools.permutations(range(len(mode.contacts)), 2):
        edge = mode.edge(f, j)
        rows = np.flatnonzero(keep & (first == f))
        if edge is None or rows.size == 0:
            continue
        dmin, dmax = _box_distance_range(bounds[mapping[rows, f]], bounds[mapping[rows, j]])
        keep[rows] &= (dmin <= edge.max_distance) & (dmax >= edge.min_distance)

    # the kept hits in scene terms: pruned indices, scene-frame rotations
    kept = hits.take(np.flatnonzero(keep))
    order = kept.order.copy()
    order[:, 1] = index[order[:, 1]]
    scene = MatchHits(rotation @ kept.rotations, kept.rotation, mapping[keep], kept.angles, kept.error, order,
                      kept.key)
    return _best_candidates(scene, np.array([p.surface.spread for p in pruned]), params)


def refine_assignment(mode: GraspMode, cand: Candidate, pruned: Sequence[PrunedSurface],
                      params: ConstraintParameters, sweeps: dict | None = None,
                      opened: dict | None = None) -> list[BaseGeometry] | None:
    """Pairwise SWEEP + INTERSECT until stable (at most ``params.passes``; one where the first is the fixed point
    already: ``_settled_in_one_pass``); None when some contact has nowhere left to go.

    ``sweeps`` caches first-pass sweeps of whole pruned surfaces, which many assignments share; ``opened`` the
    openings by region content (the rotations of one assignment often reach equal regions).
    """
    k = len(mode.contacts)
    surf = [pruned[s] for s in cand.mapping]
    regions: list[BaseGeometry] = [s.region for s in surf]
    pos = [cand.rotation @ mode.contact_pose(j, cand.angles[j]).position for j in range(k)]
    pairs = _sweep_pairs(mode, cand, surf, pos, params)
    maps: dict[int, SweepMap | None] = {}  # per pair, its plane-to-plane map once made (every pass uses it)
    for pass_index in range(params.passes):
        before = [r.area for r in regions]
        for n, pair in enumerate(pairs):
            i, j, edge, slack, key, _ = pair
            untouched = pass_index == 0 and regions[j] is surf[j].region
            swept = sweeps.get(key) if (sweeps is not None and untouched) else None
            if swept is None:
                mapping = _pair_map(maps, n, pair, surf)
                if _misses(mapping, regions[j], regions[i], slack, (edge.min_distance, edge.max_distance)):
                    return None  # the sweep's bounding box misses contact i's region: nothing is left of it
                swept = sweep_along(mapping, regions[j], edge.min_distance, edge.max_distance)
                if slack > 0.0 and not swept.is_empty:
                    swept = swept.buffer(slack, quad_segs=2)
                if sweeps is not None and untouched:
                    sweeps[key] = swept
            regions[i] = EMPTY if swept.is_empty else intersection(regions[i], swept)
            if regions[i].is_empty:
                return None
        # only places where a whole contact disk fits count (opening shrinks, so checking per pass is exact);
        # one contact left with no room is the end, whatever the others' openings
        for index, s in enumerate(surf):
            regions[index] = _opened(regions[index], s.surface.footprint, opened)
            if regions[index].is_empty:
                return None
        if all(abs(r.area - b) <= 1e-12 for r, b in zip(regions, before, strict=False)):
            break
        if pass_index == 0 and _settled_in_one_pass(surf, pairs, maps):
            break
    return regions


class _SweepPair(NamedTuple):
    """One ordered contact pair (i, j) of a refinement whose distance is a sweep constraint: region j is swept
    onto contact i's plane along ``direction`` (from contact j to i), widened by ``slack``; ``key``: the first
    pass' sweep in ``refine_assignment``'s ``sweeps``. The same in every pass."""

    i: int
    j: int
    edge: DistanceEdge
    slack: float
    key: tuple
    direction: np.ndarray


def _sweep_pairs(mode: GraspMode, cand: Candidate, surf: list[PrunedSurface], pos: list[np.ndarray],
                 params: ConstraintParameters) -> list[_SweepPair]:
    """The ordered contact pairs whose MCG distance edge constrains a sweep, in ``permutations`` order.

    In plain floats, summed in order (it runs per refinement, where numpy's calls on 3-vectors cost 10x the
    arithmetic): numpy's norm and dot to an ulp (its BLAS kernel may round the last bit either way from one
    process to the next; these do not), its ``round(.., 9)`` exactly (``test_core_gra``)."""
    out = []
    points = [q.tolist() for q in pos]
    for i, j in itertools.permutations(range(len(mode.contacts)), 2):
        edge = mode.edge(i, j)
        if edge is None:
            continue
        d = [a - b for a, b in zip(points[i], points[j], strict=True)]
        norm = math.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])
        if norm < 1e-9:
            continue
        sd = [x / norm for x in d]
        nx, ny, nz = surf[i].normal.tolist()
        if abs(nx * sd[0] + ny * sd[1] + nz * sd[2]) < params.min_sweep_cosine:
            continue  # both contacts on (nearly) one plane: the distance is not a sweep constraint
        # a curved strip is no plane: its sweep is off by up to the strips' deviation from their planes, so the
        # swept region is widened by that (and a footprint, so a band along the antipodal line survives)
        slack = 0.0
        if surf[i].surface.curved or surf[j].surface.curved:
            slack = surf[i].surface.deviation + surf[j].surface.deviation + surf[i].surface.footprint
        key = (cand.mapping[j], cand.mapping[i], tuple(round(x * 1e9) / 1e9 for x in sd), edge.min_distance,
               edge.max_distance)
        out.append(_SweepPair(i, j, edge, slack, key, np.array(sd)))
    return out


def _pair_map(maps: dict[int, SweepMap | None], n: int, pair: _SweepPair,
              surf: list[PrunedSurface]) -> SweepMap | None:
    """Pair ``n``'s plane-to-plane map (contact j's plane onto contact i's), made once per refinement in ``maps``."""
    if n not in maps:
        maps[n] = sweep_map(surf[pair.j].frame, surf[pair.i].frame, pair.direction)
    return maps[n]


PARALLEL_BETA = 1e-9  # a sweep whose travel changes less than this per metre across its plane: parallel planes


def _settled_in_one_pass(surf: list[PrunedSurface], pairs: list[_SweepPair],
                         maps: dict[int, SweepMap | None]) -> bool:
    """Whether a refinement's first pass is its fixed point already: two contacts on parallel planes, each swept
    onto the other without slack (a translation between the planes: an isometry of their frames, one travel for
    every point) and opened by one footprint. Region 1 is then the image of region 0 (before and after the
    openings, which commute with an isometry), so a second pass would intersect each with itself and open it again
    (idempotent): nothing changes in exact arithmetic, and numerically the openings' simplification would only
    shave its tolerance off again (up to 8.6 % of a region on the boxes of the dense DVD scenes, 1-2 % typically).
    ``maps`` gets the pairs' maps it lacks (``_pair_map``)."""
    if len(surf) != 2 or len(pairs) != 2 or surf[0].surface.footprint != surf[1].surface.footprint:
        return False
    for n, pair in enumerate(pairs):
        if pair.slack != 0.0:
            return False
        mapping = _pair_map(maps, n, pair, surf)
        if mapping is None or max(abs(b) for b in mapping.beta.tolist()) > PARALLEL_BETA:
            return False
    return True


def _opened(region: BaseGeometry, radius: float, memo: dict | None) -> BaseGeometry:
    """``open_region(region, radius)``, once per region content and radius in ``memo`` (None: no memo)."""
    if memo is None:
        return open_region(region, radius)
    key = (content_key(region), radius)
    hit = memo.get(key)
    if hit is None:
        hit = memo[key] = open_region(region, radius)
    return hit


BOUNDS_MARGIN = 1e-6  # m added around a sweep's bounding box (snapping to the precision grid moves vertices)


def _boxes_miss(alpha: np.ndarray, beta: np.ndarray, matrix: np.ndarray, offset: np.ndarray, src: np.ndarray,
                dst: np.ndarray, slack: np.ndarray, distances: tuple[float, float]) -> np.ndarray:
    """(C,) whether each of C sweeps (``SweepMap`` fields stacked: (C,), (C, 2), (C, 2, 2), (C, 2)) of a source
    box (corners ``src`` (C, 4, 2)) over ``distances`` certainly misses its destination box ``dst`` (C, 4): no
    corner travels a distance in range (t is affine: its range over the box is that over its corners), or the
    image of the box, widened by ``slack`` (C,), is apart from the destination's."""
    travel = alpha[:, None] + (src @ beta[:, :, None])[:, :, 0]
    empty = (travel.max(axis=1) < distances[0] - BOUNDS_MARGIN) | (travel.min(axis=1) > distances[1] + BOUNDS_MARGIN)
    box = _swept_boxes(matrix, offset, src)
    grow = (slack + BOUNDS_MARGIN)[:, None]
    apart = ((box[:, 0] - grow > dst[:, 2:]) | (box[:, 1] + grow < dst[:, :2])).any(axis=1)
    return empty | apart


def _misses(mapping: SweepMap | None, src_region: BaseGeometry, dst_region: BaseGeometry, slack: float,
            distances: tuple[float, float]) -> bool:
    """Whether the sweep of ``src_region`` by ``mapping`` over ``distances`` (widened by ``slack``) certainly
    misses ``dst_region`` (``_boxes_miss`` on their bounding boxes). A cheap test before the polygon sweep, which
    most MATCH candidates fail."""
    if mapping is None or src_region.is_empty or dst_region.is_empty:
        return False  # left to the exact path
    # ``_boxes_miss`` for one sweep in plain floats: it runs per refined pair, where numpy's call overhead on
    # 4 corners costs 10x the arithmetic
    corners = _box_corners(src_region.bounds)
    ((a, b), (d, e)), (ox, oy) = mapping.matrix.tolist(), mapping.offset.tolist()
    travel = _corner_travels(mapping, corners)
    if max(travel) < distances[0] - BOUNDS_MARGIN or min(travel) > distances[1] + BOUNDS_MARGIN:
        return True
    xs = [a * x + b * y + ox for x, y in corners]
    ys = [d * x + e * y + oy for x, y in corners]
    grow = slack + BOUNDS_MARGIN
    dx0, dy0, dx1, dy1 = dst_region.bounds
    return min(xs) - grow > dx1 or min(ys) - grow > dy1 or max(xs) + grow < dx0 or max(ys) + grow < dy0


def sweeps_miss(mode: GraspMode, candidates: Sequence[Candidate], pruned: Sequence[PrunedSurface],
                params: ConstraintParameters) -> np.ndarray:
    """(C,) bool: the candidates that ``refine_assignment`` certainly rejects, found for all at once with
    ``_misses``'s test on the whole pruned regions. Regions only shrink while refining, so a sweep that misses
    with the whole regions misses at whatever point the refinement reaches it; the polygon path then runs only for
    the rest."""
    dead = np.zeros(len(candidates), dtype=bool)
    if not candidates:
        return dead
    k = len(mode.contacts)

    # every candidate's contact positions (scene frame), (C, k, 3)
    local = {}
    for c in candidates:
        for j, angle in enumerate(c.angles):
            if (j, angle) not in local:
                local[j, angle] = mode.contact_pose(j, angle).position
    hand = np.array([[local[j, angle] for j, angle in enumerate(c.angles)] for c in candidates])
    pos = np.einsum("cab,ckb->cka", np.array([c.rotation for c in candidates]), hand)
    mapping = np.array([c.mapping for c in candidates], dtype=np.intp).reshape(-1, k)

    # per pruned surface: frame, normal, region box (NaN when empty: left to the exact path), widening terms
    origins = np.array([p.frame.origin for p in pruned])
    axes = np.array([p.frame.axes for p in pruned])
    normals = np.array([p.normal for p in pruned])
    boxes = np.array([p.region.bounds if not p.region.is_empty else (np.nan,) * 4 for p in pruned])
    curved = np.array([p.surface.curved for p in pruned])
    deviation = np.array([p.surface.deviation for p in pruned])
    footprint = np.array([p.surface.footprint for p in pruned])
    corners = _corners(boxes)  # (S, 4, 2)

    for i, j in itertools.permutations(range(k), 2):
        edge = mode.edge(i, j)
        if edge is None:
            continue
        si, sj = mapping[:, i], mapping[:, j]

        # the sweep direction from contact j to contact i; skipped where refine_assignment skips it
        d = pos[:, i] - pos[:, j]
        norm = np.linalg.norm(d, axis=1)
        sd = d / np.maximum(norm, 1e-300)[:, None]
        live = (norm >= 1e-9) & (np.abs(np.einsum("cx,cx->c", normals[si], sd)) >= params.min_sweep_cosine)

        # sweep_map from j's plane onto i's, for all candidates (None where the direction is degenerate)
        n = axes[si, 2]
        denom = np.einsum("cx,cx->c", n, sd)
        live &= np.abs(denom) >= 1e-9
        denom = np.where(live, denom, 1.0)
        alpha = np.einsum("cx,cx->c", n, origins[si] - origins[sj]) / denom
        beta = -np.einsum("cx,cax->ca", n, axes[sj, :2]) / denom[:, None]  # (C, 2)
        to_i = axes[si, :2]  # (C, 2, 3) rows of i's in-plane axes
        offset = np.einsum("cax,cx->ca", to_i, origins[sj] + alpha[:, None] * sd - origins[si])
        columns = axes[sj, :2] + beta[:, :, None] * sd[:, None, :]  # (C, 2, 3): the images of j's unit axes
        matrix = np.einsum("cax,cbx->cab", to_i, columns)  # (C, 2, 2), column b = image of j's axis b
        live &= np.abs(np.linalg.det(matrix)) >= 1e-12

        # the box test of every candidate's sweep (an empty region's NaN box is left to the exact path)
        src, dst = corners[sj], boxes[si]
        slack = np.where(curved[si] | curved[sj], deviation[si] + deviation[sj] + footprint[si], 0.0)
        with np.errstate(invalid="ignore"):
            miss = _boxes_miss(alpha, beta, matrix, offset, src, dst, slack, (edge.min_distance, edge.max_distance))
        dead |= live & miss & ~np.isnan(src).any(axis=(1, 2)) & ~np.isnan(dst).any(axis=1)
    return dead


def _mcg_signature(mode: GraspMode) -> tuple:
    """Everything about a mode that constraint satisfaction depends on (not its name or collision model)."""
    contacts = tuple(
        (tuple(c.position), tuple(c.normal),
         None if c.rotation is None else (tuple(c.rotation.axis), tuple(c.rotation.pivot), c.rotation.min_angle,
                                          c.rotation.max_angle))
        for c in mode.contacts)
    return contacts, tuple((e.i, e.j, e.min_distance, e.max_distance) for e in mode.edges)


_MESH_SOLVE = "mesh_solve"  # the first item of a MeshSolve's key in a surface set's memo
MESH_SOLVE_LIMIT = 20_000  # refined assignments one mesh keeps for one end-effector (beyond: solved per scene)


@dataclass(eq=False)
class MeshSolve:
    """What Alg. 2 computes that depends only on one mesh's surfaces and the end-effector, kept with the surfaces
    for every object, pose and scene that uses them: the MATCH hits (object frame), and for each assignment whose
    surfaces no neighbour reaches (their regions are the self-pruned ones, the same objects in every scene) its
    refined regions and clipped triangles. A new scene then solves only the assignments its cuts change."""

    hits: dict = field(default_factory=dict)  # MCG signature -> MatchHits
    mappings: dict = field(default_factory=dict)  # (signature, set indices, region ids, samples) -> regions | None
    clipped: dict = field(default_factory=dict)  # (id(surface), id(region)) -> _Clipped, object frame only
    keep: list = field(default_factory=list)  # every region whose id is in a key
    held: set = field(default_factory=set)  # ids of the refined regions in ``mappings``
    persisted: dict = field(default_factory=dict)  # persistent-cache key -> ``size`` when last read or written

    @property
    def size(self) -> tuple[int, int]:
        """(MATCH signatures, assignments) held: what a stored copy is compared by."""
        return len(self.hits), len(self.mappings)

    def grew_since(self, size: tuple[int, int] | None) -> bool:
        """Whether this holds more than when it had ``size`` (None: never read or written)."""
        return size is None or any(now > then for now, then in zip(self.size, size, strict=True))

    def remember(self, key: tuple, regions: list[BaseGeometry] | None, uncut: Sequence[BaseGeometry]) -> None:
        if len(self.mappings) >= MESH_SOLVE_LIMIT:
            return
        self.keep.extend(uncut)
        if regions is not None:
            self.keep.extend(regions)
            self.held.update(id(r) for r in regions)
        self.mappings[key] = regions


def mesh_solve(surface_set: SurfaceSet, effector: EndEffector, params: ConstraintParameters) -> MeshSolve:
    """The ``MeshSolve`` of ``surface_set`` for ``effector``'s Alg. 2 (kept in the set's memo, which lives as long
    as the clustering cache keeps the set)."""
    key = (_MESH_SOLVE, effector.tolerance(params.normal_tolerance), effector.contact_radius, params)
    with surface_set.memo_lock:
        return surface_set.memo.setdefault(key, MeshSolve())


def forget_mesh_solves(surface_set: SurfaceSet) -> None:
    """Drop every ``MeshSolve`` of ``surface_set`` (the next Alg. 2 on it starts from scratch; benchmarks)."""
    with surface_set.memo_lock:
        for key in [k for k in surface_set.memo if k[0] == _MESH_SOLVE]:
            del surface_set.memo[key]


class _Shared(NamedTuple):
    """A run's view of its mesh's ``MeshSolve``: the set's surfaces and the object's rotation."""

    solve: MeshSolve
    surfaces: Sequence[Surface]
    rotation: np.ndarray  # the object's (scene frame)


def _candidates(mode: GraspMode, signature: tuple, pruned: Sequence[PrunedSurface], delta: float,
                params: ConstraintParameters, shared: _Shared | None) -> list[Candidate]:
    """MATCH for a run with nothing to turn: from the mesh's hits when there are any, else on ``pruned``."""
    if shared is None:
        return match_surfaces(mode, pruned, delta, params)
    hits = shared.solve.hits.get(signature)
    if hits is None:
        hits = shared.solve.hits.setdefault(signature, mesh_match(mode, shared.surfaces, delta, params))
    return scene_candidates(mode, hits, pruned, len(shared.surfaces), shared.rotation, params)


def _solve_mode(mode: GraspMode, pruned: Sequence[PrunedSurface], delta: float,
                params: ConstraintParameters, old: SolveMemo | None = None, new: SolveMemo | None = None,
                turn: np.ndarray | None = None, shared: _Shared | None = None
                ) -> dict[tuple[int, ...], list[BaseGeometry]]:
    """Each feasible assignment's per-contact regions, the union over its refined rotations. ``turn``: how the
    object turned since ``old`` was computed (None: it did not)."""
    signature = _mcg_signature(mode)
    candidates = old.match.get(signature) if old is not None else None
    if candidates is None:
        candidates = _candidates(mode, signature, pruned, delta, params, shared)
    elif turn is not None:
        candidates = _turned(candidates, turn)
    if new is not None:
        new.match[signature] = candidates
    by_mapping: dict[tuple[int, ...], list[Candidate]] = {}
    for cand in candidates:
        by_mapping.setdefault(cand.mapping, []).append(cand)

    # per assignment, its regions where this object's last run or its mesh solved them; the rest is refined
    known: dict[tuple[int, ...], list[BaseGeometry] | None] = {}
    keys: dict[tuple[int, ...], tuple] = {}  # the memos' key: (signature, mapping, its regions' ids)
    mesh_keys: dict[tuple[int, ...], tuple] = {}  # on uncut surfaces only: the mesh's key (set indices, samples)
    for mapping, cands in by_mapping.items():
        ids = tuple(id(pruned[i].region) for i in mapping)
        keys[mapping] = (signature, mapping, ids)
        if shared is not None and all(pruned[i].uncut for i in mapping):
            mesh_keys[mapping] = (signature, tuple(pruned[i].surface.index for i in mapping), ids,
                                  tuple((c.order[0], pruned[c.order[1]].surface.index, *c.order[2:]) for c in cands))
        if old is not None and keys[mapping] in old.mappings:
            known[mapping] = old.mappings[keys[mapping]]
        elif mapping in mesh_keys and mesh_keys[mapping] in shared.solve.mappings:
            known[mapping] = shared.solve.mappings[mesh_keys[mapping]]

    # the sweep pre-test, only for the candidates of assignments still to refine (it is per candidate)
    todo = [c for mapping, cands in by_mapping.items() if mapping not in known for c in cands]
    dead = {id(c) for c, miss in zip(todo, sweeps_miss(mode, todo, pruned, params), strict=True) if miss}

    # refine the rest, in MATCH's order
    merged: dict[tuple[int, ...], list[BaseGeometry]] = {}
    sweeps: dict = {}
    opened: dict = {}
    for mapping, cands in by_mapping.items():
        if mapping in known:
            regions_or_none = known[mapping]
        else:
            regions_or_none = None
            for cand in cands:
                if id(cand) in dead:
                    continue
                regions = refine_assignment(mode, cand, pruned, params, sweeps, opened)
                if regions is None:
                    continue
                if regions_or_none is not None:
                    regions = [union2(a, b) for a, b in zip(regions_or_none, regions, strict=True)]
                regions_or_none = regions
            if mapping in mesh_keys:
                shared.solve.remember(mesh_keys[mapping], regions_or_none, [pruned[i].region for i in mapping])
        if new is not None:
            new.mappings[keys[mapping]] = regions_or_none
        if regions_or_none is not None:
            merged[mapping] = regions_or_none
    return merged


def satisfy_constraints(
    object_id: str,
    pose: RigidTransform,
    pruned: Sequence[PrunedSurface],
    effector: EndEffector,
    params: ConstraintParameters,
    memo: SolveMemo | None = None,
    *,
    surfaces: SurfaceSet | None = None,
) -> tuple[tuple[GraspableSubsurface, ...], SolveMemo]:
    """Alg. 2 for one object and one end-effector: every mode's graspable subsurfaces, grouped by assignment.

    ``memo``: the previous run's on this object, at any pose; reused where it still applies (same parent surfaces;
    per assignment, the same region objects). ``surfaces``: the set ``pruned`` was cut from, whose ``MeshSolve``
    is used and filled (what every scene shares; its MATCH on all surfaces costs a first scene ~1.5x MATCH on
    the pruned ones, a few % of Alg. 2, so worker processes, which see a mesh once, pass None). Returns the
    subsurfaces and this run's memo.
    """
    delta = effector.tolerance(params.normal_tolerance)
    context = _context(pruned, delta, effector.contact_radius, params)
    old = memo if memo is not None and memo.context == context else None
    turn = None
    if old is not None and not np.array_equal(old.pose.rotation, pose.rotation):
        turn = pose.rotation @ old.pose.rotation.T
    same_pose = old is not None and np.array_equal(old.pose.matrix, pose.matrix)
    pose_key = old.pose_key if same_pose else object()
    new = SolveMemo(context, pose, pose_key, keep=[p.region for p in pruned])
    if not pruned:
        return (), new
    shared = None
    n_set = 0 if surfaces is None else len(surfaces.surfaces)
    if n_set and all(p.surface.index < n_set and p.surface is surfaces.surfaces[p.surface.index] for p in pruned):
        shared = _Shared(mesh_solve(surfaces, effector, params), surfaces.surfaces, pose.rotation)
    parents: dict[int, np.ndarray] = {}
    by_content: dict[tuple[int, bytes], _Clipped] = {}  # clipped this run, by surface and region content
    out: list[GraspableSubsurface] = []
    solved: dict[tuple, dict[tuple[int, ...], list[BaseGeometry]]] = {}
    for mode in effector.modes:
        signature = _mcg_signature(mode)
        if signature not in solved:  # modes that differ only in their collision model share one solve
            solved[signature] = _solve_mode(mode, pruned, delta, params, old, new, turn, shared)
        merged = solved[signature]
        for assignment_id, mapping in enumerate(sorted(merged)):
            for ci, (s_idx, region) in enumerate(zip(mapping, merged[mapping], strict=False)):
                p = pruned[s_idx]
                clip_key = (id(p.surface), id(region))
                mesh_held = shared is not None and id(region) in shared.solve.held
                found = new.clipped.get(clip_key)
                if found is None and old is not None:
                    found = old.clipped.get(clip_key)
                if found is None and mesh_held:
                    found = shared.solve.clipped.get(clip_key)
                content = None  # an equal region of another assignment may have been clipped this run
                if found is None:
                    content = (id(p.surface), content_key(region))
                    found = by_content.get(content)
                if found is None:  # clipped in the object frame: a move only re-poses it
                    local = clip_triangles_to_region(p.surface.tri2d, p.surface.triangles, region,
                                                     p.surface.polygons)
                    found = _Clipped(local, float(triangle_areas(local).sum()),
                                     erode(region, p.surface.footprint))
                if mesh_held and clip_key not in shared.solve.clipped:
                    shared.solve.clipped[clip_key] = replace(found, posed_for=None, triangles=None, parent=None)
                new.keep.append(region)  # its id is in the key
                if content is not None:
                    by_content[content] = found
                if found.local.shape[0] == 0:
                    new.clipped[clip_key] = found
                    continue
                if found.posed_for is not pose_key:
                    parent = parents.get(id(p.surface))
                    if parent is None:
                        parent = parents[id(p.surface)] = read_only(pose.apply(p.surface.triangles))
                    found = replace(found, posed_for=pose_key, triangles=read_only(pose.apply(found.local)),
                                    parent=parent)
                new.clipped[clip_key] = found
                if content is not None:
                    by_content[content] = found
                tris, parent, area, contact_region = found.triangles, found.parent, found.area, found.contact_region
                out.append(GraspableSubsurface(
                    object_id=object_id, end_effector=effector.name, grasp_mode=mode.name, contact_index=ci,
                    assignment_id=assignment_id, surface_index=p.surface.index, normal=p.normal, area=area,
                    triangles=tris, region=region, frame=p.frame, contact_region=contact_region,
                    surface=p.surface, frame_triangles=parent,
                ))
    return tuple(out), new


@dataclass(frozen=True, kw_only=True)
class PortableSolve:
    """A ``SolveMemo`` without object identities or a pose: what another process or a later run needs to skip
    Alg. 2 on the same pruned surfaces (``core.records`` stores it on disk). Signatures are indexed in the order
    of ``signatures(effector)``; hand rotations are in the object frame; regions are 2-D in the surfaces' frames."""

    candidates: tuple[tuple[int, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray], ...]
    # per signature: (index, mapping (C, k) int, rotation (C, 3, 3), angles (C, k), error (C,), order (C, 4) int)
    mappings: tuple[tuple[int, tuple[int, ...], tuple[BaseGeometry, ...] | None], ...]  # (signature, mapping, regions)
    clipped: tuple[tuple[int, int, np.ndarray, float, BaseGeometry], ...]
    # (index into ``mappings``, contact, triangles (K, 3, 3) object frame, area, contact region)


@dataclass(frozen=True, kw_only=True)
class PortableMeshSolve:
    """A ``MeshSolve``'s entries on one end-effector's uncut regions, without object identities: what a later run
    or another process needs to skip MATCH and every assignment no neighbour reaches on any placement of the mesh
    (``core.records`` stores it on disk; ``precompute`` fills it for a catalogue). Signatures are indexed in the
    order of ``signatures(effector)``; surfaces by their index in the set; regions are 2-D in the surfaces'
    frames, triangles in the object frame."""

    hits: tuple[tuple[int, MatchHits], ...]  # (signature index, its MATCH hits)
    mappings: tuple[tuple[int, tuple[int, ...], np.ndarray, tuple[BaseGeometry, ...] | None], ...]
    # (signature index, surface indices, samples (C, 4) int: the candidates' order with set indices, regions)
    clipped: tuple[tuple[int, int, np.ndarray, float, BaseGeometry], ...]
    # (index into ``mappings``, contact, triangles (K, 3, 3) object frame, area, contact region)


def export_mesh_solve(solve: MeshSolve, surfaces: Sequence[Surface], uncut: Sequence[BaseGeometry | None],
                      effector: EndEffector) -> PortableMeshSolve:
    """The entries of ``solve`` (the set ``surfaces``' for ``effector``) on exactly the regions ``uncut`` (per
    surface index: its uncut region for this end-effector's contact width, None where it has none), as a
    PortableMeshSolve."""
    sigs = signatures(effector)
    hits = tuple((sigs.index(sig), h) for sig, h in solve.hits.items() if sig in sigs)
    ids = [None if r is None else id(r) for r in uncut]
    mappings, clipped = [], []
    for (sig, indices, region_ids, samples), regions in list(solve.mappings.items()):
        if sig not in sigs or region_ids != tuple(ids[i] for i in indices):
            continue  # another end-effector's (its own contact width's regions), or of regions no longer kept
        mappings.append((sigs.index(sig), indices, np.array(samples, dtype=np.int64).reshape(-1, 4),
                         None if regions is None else tuple(regions)))
        for ci, region in enumerate(regions or ()):
            found = solve.clipped.get((id(surfaces[indices[ci]]), id(region)))
            if found is not None:
                clipped.append((len(mappings) - 1, ci, found.local, found.area, found.contact_region))
    return PortableMeshSolve(hits=hits, mappings=tuple(mappings), clipped=tuple(clipped))


def import_mesh_solve(portable: PortableMeshSolve, solve: MeshSolve, surfaces: Sequence[Surface],
                      uncut: Sequence[BaseGeometry | None], effector: EndEffector) -> int:
    """Put ``portable``'s entries into ``solve`` (the set ``surfaces``' for ``effector``; ``uncut`` as for
    ``export_mesh_solve``), keyed as a run on those very region objects would have keyed them; entries already
    there stay. Returns how many assignments it added."""
    sigs = signatures(effector)
    for index, hits in portable.hits:
        solve.hits.setdefault(sigs[index], hits)
    added, keys = 0, []
    for index, indices, samples, regions in portable.mappings:
        if any(uncut[i] is None for i in indices):
            keys.append(None)
            continue
        key = (sigs[index], indices, tuple(id(uncut[i]) for i in indices), tuple(map(tuple, samples.tolist())))
        keys.append(key)
        if key not in solve.mappings:
            solve.remember(key, None if regions is None else list(regions), [uncut[i] for i in indices])
            added += key in solve.mappings
    for at, ci, local, area, contact_region in portable.clipped:
        key = keys[at]
        if key is not None and solve.mappings.get(key) is not None:
            region = solve.mappings[key][ci]
            solve.clipped.setdefault((id(surfaces[portable.mappings[at][1][ci]]), id(region)),
                                     _Clipped(read_only(local), area, contact_region))
    return added


def absorb_memo(solve: MeshSolve, memo: SolveMemo, pruned: Sequence[PrunedSurface]) -> int:
    """Give ``solve`` (the MeshSolve of ``pruned``'s surface set) the assignments of ``memo`` (a run on exactly
    ``pruned``, e.g. restored from a worker's record) whose surfaces are all uncut, keyed as a run on them with
    the mesh's solve would have kept them (MATCH on the pruned surfaces lists the same candidates as the mesh's
    hits do), with their clipped triangles; how many it added."""
    by_sig: dict[tuple, dict[tuple[int, ...], list[Candidate]]] = {}
    for sig, cands in memo.match.items():
        groups = by_sig.setdefault(sig, {})
        for cand in cands:
            groups.setdefault(cand.mapping, []).append(cand)
    added = 0
    for (sig, mapping, ids), regions in list(memo.mappings.items()):
        cands = by_sig.get(sig, {}).get(mapping)
        if not cands or not all(pruned[i].uncut for i in mapping) or ids != tuple(id(pruned[i].region)
                                                                                  for i in mapping):
            continue
        key = (sig, tuple(pruned[i].surface.index for i in mapping), ids,
               tuple((c.order[0], pruned[c.order[1]].surface.index, *c.order[2:]) for c in cands))
        if key in solve.mappings:
            continue
        solve.remember(key, regions, [pruned[i].region for i in mapping])
        if key not in solve.mappings:
            break  # full (MESH_SOLVE_LIMIT)
        added += 1
        for ci, region in enumerate(regions or ()):
            clip_key = (id(pruned[mapping[ci]].surface), id(region))
            found = memo.clipped.get(clip_key)
            if found is not None:
                solve.clipped.setdefault(clip_key, replace(found, posed_for=None, triangles=None, parent=None))
    return added


def signatures(effector: EndEffector) -> list[tuple]:
    """The distinct MCG signatures of the end-effector's modes, in mode order (modes that share one are solved
    once)."""
    out: list[tuple] = []
    for mode in effector.modes:
        sig = _mcg_signature(mode)
        if sig not in out:
            out.append(sig)
    return out


def export_memo(memo: SolveMemo, pruned: Sequence[PrunedSurface], effector: EndEffector) -> PortableSolve | None:
    """``memo`` (of a run on exactly ``pruned``) as a PortableSolve; None when it does not describe them."""
    if memo.pose is None or memo.context[0] != tuple(p.surface for p in pruned):
        return None
    sigs = signatures(effector)
    back = memo.pose.rotation.T
    candidates = []
    for index, sig in enumerate(sigs):
        cands = memo.match.get(sig)
        if cands is None:
            return None
        k = len(sig[0])
        candidates.append((
            index, np.array([c.mapping for c in cands], dtype=np.int64).reshape(-1, k),
            np.array([back @ c.rotation for c in cands]).reshape(-1, 3, 3),
            np.array([c.angles for c in cands], dtype=np.float64).reshape(-1, k),
            np.array([c.error for c in cands], dtype=np.float64),
            np.array([c.order for c in cands], dtype=np.int64).reshape(-1, 4)))
    mappings, clipped = [], []
    for (sig, mapping, ids), regions in memo.mappings.items():
        if ids != tuple(id(pruned[i].region) for i in mapping):
            return None
        mappings.append((sigs.index(sig), mapping, None if regions is None else tuple(regions)))
        for ci, region in enumerate(regions or ()):
            found = memo.clipped.get((id(pruned[mapping[ci]].surface), id(region)))
            if found is not None:
                clipped.append((len(mappings) - 1, ci, found.local, found.area, found.contact_region))
    return PortableSolve(candidates=tuple(candidates), mappings=tuple(mappings), clipped=tuple(clipped))


def import_memo(portable: PortableSolve, pruned: Sequence[PrunedSurface], pose: RigidTransform,
                effector: EndEffector, params: ConstraintParameters) -> SolveMemo:
    """The SolveMemo a run on ``pruned`` at ``pose`` would have left: ``satisfy_constraints`` with it solves
    nothing again and returns what that run returned."""
    delta = effector.tolerance(params.normal_tolerance)
    sigs = signatures(effector)
    memo = SolveMemo(_context(pruned, delta, effector.contact_radius, params), pose,
                     keep=[p.region for p in pruned])
    for index, mapping, rotation, angles, error, order in portable.candidates:
        turned = pose.rotation @ rotation
        rows = zip(mapping.tolist(), angles.tolist(), error.tolist(), order.tolist(), strict=True)  # Python numbers
        memo.match[sigs[index]] = [Candidate(tuple(m), turned[c], tuple(a), e, tuple(o))
                                   for c, (m, a, e, o) in enumerate(rows)]
    for index, mapping, regions in portable.mappings:
        ids = tuple(id(pruned[i].region) for i in mapping)
        memo.mappings[(sigs[index], mapping, ids)] = None if regions is None else list(regions)
        memo.keep.extend(regions or ())
    for at, ci, local, area, contact_region in portable.clipped:
        _, mapping, regions = portable.mappings[at]
        memo.clipped[(id(pruned[mapping[ci]].surface), id(regions[ci]))] = _Clipped(
            read_only(local), area, contact_region)
    return memo
