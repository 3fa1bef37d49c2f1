"""Fingers that close until they first touch the object (two-pad parallel modes: a parallel-jaw gripper, a pinch).

A pad is a rectangle (its finger box's face, from the end-effector YAML); a finger closing along its pad normal
stops at the first point of the object inside that rectangle. The object is represented by surface samples
(every vertex, and points on larger faces ``SPACING`` apart, each with the mean normal of its side of the surface
within ``PATCH_RADIUS``), so the touch is found for flat faces of a box as well as for a scanned handle. Points
within ``TOUCH_DEPTH`` of the first touch touch too (a rubber pad pressed that far); the contact is the touching
point nearest the pad's centre line, its normal their mean (two edges of a concave wall give the wall's normal).
Where the touch is not exact (between samples) the final pose's fcl check, with the pad clearance, is the arbiter.

Why: a pad placed tangent to one sampled point of a curved or concave part (a spoon's handle, a bowl's rim, a
tape core) digs into the object elsewhere under its 27 x 57 mm face; a real gripper's finger stops where it
first meets the part.
"""

from __future__ import annotations

from functools import lru_cache
from typing import NamedTuple

import numpy as np

from . import hand_kernels, touch_kernels
from .cache import BoundedCache
from .collision import finger_frames
from .mcg import EndEffector, GraspMode
from .mesh import TriangleMesh
from .touch_kernels import TOUCH_DEPTH, first_touch, one_line, pinch

SPACING = 0.004  # m between face samples
MAX_SAMPLES = 80_000  # per mesh: a larger surface gets a coarser spacing
PATCH_RADIUS = 0.004  # m: a sample's normal is the mean normal of the surface on its side this close to it
SAMPLE_BYTES = 48  # a point and its normal
SAMPLES: BoundedCache[tuple[np.ndarray, np.ndarray]] = BoundedCache(256, 128 << 20, "touch_samples")


def compile_kernels() -> None:
    """JIT-compile (or load from numba's cache) the fingers' kernels now, not in the first service call."""
    touch_kernels.compile_kernels()
    hand_kernels.compile_kernels()


def surface_samples(mesh: TriangleMesh) -> tuple[np.ndarray, np.ndarray]:
    """Points (P, 3) on the mesh (object frame) and their unit normals (P, 3), once per mesh content: the
    vertices with area-weighted normals, then points on each face (its normal), ~``SPACING`` apart."""

    def build() -> tuple[np.ndarray, np.ndarray]:
        areas, normals = mesh.face_areas, mesh.face_normals

        # vertex normals: the area-weighted mean of the faces around each vertex
        vn = np.zeros_like(mesh.vertices)
        for k in range(3):
            np.add.at(vn, mesh.faces[:, k], normals * areas[:, None])
        length = np.linalg.norm(vn, axis=1)
        used = length > 1e-15
        vn = vn[used] / length[used, None]

        # face samples: as many per face as its area holds squares of the spacing (small faces: their vertices)
        spacing = max(SPACING, float(np.sqrt(mesh.area / MAX_SAMPLES)))
        counts = np.floor(areas / spacing**2).astype(np.int64)
        face = np.repeat(np.arange(len(areas)), counts)
        first = np.repeat(np.cumsum(counts) - counts, counts)
        rng = np.random.default_rng(0)
        ab = rng.random((len(face), 2))
        ab[first == np.arange(len(face))] = 1.0 / 3.0  # the first point on a face is its centroid
        flip = ab.sum(axis=1) > 1.0
        ab[flip] = 1.0 - ab[flip]
        tris = mesh.triangles[face]
        points = tris[:, 0] + ab[:, :1] * (tris[:, 1] - tris[:, 0]) + ab[:, 1:] * (tris[:, 2] - tris[:, 0])

        out_p = np.concatenate([mesh.vertices[used], points])
        out_n = smoothed_normals(out_p, np.concatenate([vn, normals[face]]), PATCH_RADIUS)
        out_p.setflags(write=False)
        out_n.setflags(write=False)
        return out_p, out_n

    estimate = SAMPLE_BYTES * (len(mesh.vertices) + max(mesh.face_count, int(mesh.area / SPACING**2)))
    return SAMPLES.get(mesh.content_hash, build, min(estimate, SAMPLE_BYTES * (MAX_SAMPLES + 2 * mesh.face_count)))


def smoothed_normals(points: np.ndarray, normals: np.ndarray, radius: float) -> np.ndarray:
    """Each point's normal averaged with its neighbours' within ``radius`` on the same side of the surface (normals
    less than 90 deg apart): a pad presses a patch, not a scan's noisy facet, and a thin part's back stays out."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    same = np.einsum("ij,ij->i", normals[pairs[:, 0]], normals[pairs[:, 1]]) > 0.0
    i, j = pairs[same, 0], pairs[same, 1]
    total = normals.copy()
    np.add.at(total, i, normals[j])
    np.add.at(total, j, normals[i])
    return total / np.maximum(np.linalg.norm(total, axis=1, keepdims=True), 1e-15)


class PadRect(NamedTuple):
    """A pad's face in its contact frame (x along the hand's x, z along the approach): x and z ranges (m)."""

    x: tuple[float, float]
    z: tuple[float, float]


def pad_rects(effector: EndEffector, mode: GraspMode) -> tuple[PadRect, PadRect]:
    """The face of the finger box attached to each of the two contacts (a 2 mm square where none is)."""
    rects = [PadRect((-0.001, 0.001), (-0.001, 0.001))] * 2
    for b in effector.collision_for(mode):
        if 0 <= b.attached_to < 2:
            c, s = b.center, b.size
            rects[b.attached_to] = PadRect((c[0] - s[0] / 2, c[0] + s[0] / 2), (c[2] - s[2] / 2, c[2] + s[2] / 2))
    return rects[0], rects[1]


def pad_reach(effector: EndEffector, mode: GraspMode) -> float:
    """How far the pads' faces reach beyond the closing line along the approach (the shorter of the two)."""
    return min(rect.z[1] for rect in pad_rects(effector, mode))


def finger_gap(effector: EndEffector, mode: GraspMode) -> float:
    """The free space a finger needs along the closing line to go in: its thickness and a clearance each side."""
    thick = max((b.size[1] for b in effector.collision_for(mode) if 0 <= b.attached_to < 2), default=0.0)
    return thick + 2.0 * effector.finger_clearance


class Touches(NamedTuple):
    """Where both pads of R parallel hands first touch (scene frame); ``ok`` False where a pad touches nothing."""

    ok: np.ndarray  # (R,)
    contacts: np.ndarray  # (R, 2, 3) points on the object
    normals: np.ndarray  # (R, 2, 3) the object's unit normals there
    depths: np.ndarray  # (R, 2) where each pad stops along the closing axis, from ``origin``


@lru_cache(maxsize=64)
def _pads_of(effector: EndEffector, mode: GraspMode) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Per end-effector and mode, once: the pads' normals (2, 3), rectangles (2, 4), the finger gap and travel."""
    normals = np.array([c.normal for c in mode.contacts])
    rects = np.array([[*q.x, *q.z] for q in pad_rects(effector, mode)])
    gap = finger_gap(effector, mode)
    return normals, rects, gap, mode.aperture_range[1] + gap  # no pad travels farther than the hand opens


def close_parallel(
    effector: EndEffector, mode: GraspMode, rotations: np.ndarray, origin: np.ndarray, points: np.ndarray,
    normals: np.ndarray, start: tuple[np.ndarray, np.ndarray] | None = None, anchor: int | None = None,
    standoff: float = 0.0,
) -> Touches:
    """Close both pads of R hands (rotations (R, 3, 3)) whose closing line runs through ``origin`` (3,) along
    pad 0's normal; depths are measured along it from ``origin``. Each pad moves towards the other and stops at the
    first object point (``points`` (P, 3), ``normals`` (P, 3), scene frame, C-contiguous float64) inside its
    rectangle.

    ``anchor`` k (a tight pinch at a point sampled on a surface, ``origin``): the other pad starts in the first
    free space behind the object with room for a finger (``exit_depths``) and closes first; then pad k closes from
    just outside ``origin`` (which itself competes as a touch). ``anchor`` None: the pads start at the depths
    ``start`` (R,) each (an open hand around a centre, as RAND places it). ``standoff``: the hands sit this far
    back along their approach from that line (their pads' faces shifted with them), below ``pad_reach``."""
    r = len(rotations)
    pad_normals, rects, gap, travel = _pads_of(effector, mode)
    if standoff:
        rects = rects - np.array([0.0, 0.0, standoff, standoff])
    axis = rotations @ pad_normals[0]  # pad 0 closes along +axis, pad 1 along -axis
    frame = finger_frames(axis, rotations @ effector.approach_axis, rotations)
    x0, z = np.ascontiguousarray(frame[:, :, 0]), np.ascontiguousarray(frame[:, :, 2])
    frames = ((x0, z), (-x0, z))  # pad 1 faces the other way: its x is mirrored, its z the same
    origin = np.asarray(origin, dtype=np.float64)

    def finish(j: int, first: np.ndarray, pick: np.ndarray, summed: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pad j's stopping depth (nan: nothing met), contact and normal from its kernel's answer."""
        sign = 1.0 if j == 0 else -1.0
        outward = -sign * axis  # the surface normal that opposes this pad
        point = points[np.maximum(pick, 0)] if len(points) else np.tile(origin, (r, 1))
        length = np.linalg.norm(summed, axis=1, keepdims=True)
        normal = np.where(length > 1e-12, summed / np.maximum(length, 1e-12), outward)
        if j == anchor:  # the sampled point itself where the pad reaches it first
            at_anchor = first >= -TOUCH_DEPTH
            point = np.where(at_anchor[:, None], origin, point)
            normal = np.where((at_anchor & (pick < 0))[:, None], outward, normal)
        return np.where(np.isfinite(first), sign * first, np.nan), point, normal

    def close(j: int, begin: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Pad j from depth ``begin`` (R,)."""
        return finish(j, *first_touch(points, normals, origin, axis, *frames[j], rects[j], begin,
                                      1.0 if j == 0 else -1.0, j == anchor, travel))

    depths = np.full((r, 2), np.nan)
    contacts = np.zeros((r, 2, 3))
    out_normals = np.zeros((r, 2, 3))
    if anchor is None:
        for j in (0, 1):
            depths[:, j], contacts[:, j], out_normals[:, j] = close(j, start[j])
    else:
        # the far pad's start, its first touch and the anchor pad's (``pinch``), per closing line on its candidate
        # cylinder: a point's Θ turns share one line, re-aimed hands have one each (the same bits as the scans)
        far = 1 - anchor
        lines = [slice(0, r)] if one_line(axis) else [slice(i, i + 1) for i in range(r)]
        parts = [pinch(points, normals, origin, axis[s], x0[s], z[s], rects, anchor, gap, mode.aperture_range[1],
                       travel)[1:] for s in lines]

        # (first, pick, summed) of each pad over all hands, in the hands' order
        far_touch, anchor_touch = ([np.concatenate([p[k][i] for p in parts]) for i in range(3)] for k in (0, 1))
        depths[:, far], contacts[:, far], out_normals[:, far] = finish(far, *far_touch)
        depths[:, anchor], contacts[:, anchor], out_normals[:, anchor] = finish(anchor, *anchor_touch)
    gap_between = depths[:, 1] - depths[:, 0]
    ok = np.isfinite(gap_between) & (gap_between > 1e-4)
    return Touches(ok, contacts, out_normals, depths)


def line_translations(mode: GraspMode, rotations: np.ndarray, origin: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """Hand translations (R, 3) of R parallel hands whose closing line runs through ``origin`` (3,): the pads sit
    on that line at their contacts' (R, 2, 3) depths, whatever the contacts' offsets on the pads' faces."""
    axis = rotations @ mode.contacts[0].normal  # (R, 3)
    depth = np.einsum("rki,ri->rk", contacts - origin, axis)
    on_line = origin + depth[:, :, None] * axis[:, None, :]
    return on_line.mean(axis=1) - rotations @ mode.contact_centre


def openings(mode: GraspMode, rotations: np.ndarray, contacts: np.ndarray) -> np.ndarray:
    """Pad separations (R,) of R parallel hands along their closing axes: the opening the MCG edge bounds."""
    axis = rotations @ mode.contacts[0].normal
    return np.einsum("ri,ri->r", contacts[:, 1] - contacts[:, 0], axis)


def world_samples(mesh: TriangleMesh, pose) -> tuple[np.ndarray, np.ndarray]:
    """``surface_samples`` of an object placed at ``pose`` (a RigidTransform): points and normals, scene frame."""
    points, normals = surface_samples(mesh)
    return pose.apply(points), pose.apply_vectors(normals)

