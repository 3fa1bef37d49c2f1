"""Rigid transforms (rotation + translation) and quaternion handling, ROS convention (x, y, z, w)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .errors import PoseError
from .jit import njit


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a.setflags(write=False)
    return a


def cross3(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Cross product over the last axis (length 3), broadcasting; several times faster than np.cross on the
    small arrays of the grasp and MATCH loops."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a1 * b2 - a2 * b1
    out[..., 1] = a2 * b0 - a0 * b2
    out[..., 2] = a0 * b1 - a1 * b0
    return out


@njit(cache=True, nogil=True)
def cross_norms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(P, S) |a[p] x b[s]| for rows a (P, 3) and b (S, 3): the bits of ``norm(cross3(a[:, None], b[None]))``
    (the same products and sums in the same order) without its (P, S, 3) temporaries, ~5x faster on MATCH's
    pads against a scan's hundreds of surface normals."""
    p, s = a.shape[0], b.shape[0]
    out = np.empty((p, s))
    for i in range(p):
        a0, a1, a2 = a[i, 0], a[i, 1], a[i, 2]
        for j in range(s):
            b0, b1, b2 = b[j, 0], b[j, 1], b[j, 2]
            c0 = a1 * b2 - a2 * b1
            c1 = a2 * b0 - a0 * b2
            c2 = a0 * b1 - a1 * b0
            out[i, j] = np.sqrt(c0 * c0 + c1 * c1 + c2 * c2)
    return out


def rows_times(rows: np.ndarray, matrix: np.ndarray) -> np.ndarray:
    """``rows @ matrix`` for row vectors ``rows`` (..., 3) and a (3, 3) ``matrix``, with a stack of row sets (a
    (T, 3, 3) array of triangles) multiplied as one (N, 3) product: numpy multiplies a stack one element at a
    time, ~6x slower on triangles. The same bits: a stack element of m >= 2 rows and the flat product agree
    (measured with this numpy and OpenBLAS on 2.7M random triangles and stacks of 2-8 rows); a single row is a
    vector product there (gemv), whose bits differ, so stacks of single rows stay as they are."""
    rows = np.asarray(rows)
    if rows.ndim < 3 or rows.shape[-2] < 2:
        return rows @ matrix
    return (rows.reshape(-1, rows.shape[-1]) @ matrix).reshape(*rows.shape[:-1], matrix.shape[-1])


def quaternion_to_matrix(q: Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion (x, y, z, w); normalised here, zero or non-finite rejected."""
    qa = np.asarray(q, dtype=np.float64)
    if qa.shape != (4,) or not np.all(np.isfinite(qa)):
        raise PoseError(f"quaternion must be 4 finite numbers (x, y, z, w), got {list(np.ravel(qa))}")
    scale = float(np.abs(qa).max())
    if scale >= 1e100:  # its norm would overflow: normalise the scaled-down quaternion instead
        qa = qa / scale
    sq = qa * qa  # summed in a fixed order, as quaternions_to_matrices does (a BLAS dot may use FMA or lanes)
    norm = float(np.sqrt(((sq[0] + sq[1]) + sq[2]) + sq[3]))
    if norm < 1e-9:
        raise PoseError("quaternion has zero length; use (0, 0, 0, 1) for no rotation")
    x, y, z, w = qa / norm
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def quaternions_to_matrices(q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``quaternion_to_matrix`` of many quaternions (n, 4) at once, the same numbers bit for bit: (n, 3, 3)
    rotations and the (n,) mask of the quaternions it accepts (finite, not zero; a refused row's matrix is
    meaningless: ask ``quaternion_to_matrix`` for its reason)."""
    qa = np.array(q, dtype=np.float64).reshape(-1, 4)
    with np.errstate(all="ignore"):
        # the checks of quaternion_to_matrix; a huge quaternion is scaled down before its norm
        finite = np.isfinite(qa).all(axis=1)
        scale = np.abs(qa).max(axis=1, initial=0.0)
        big = scale >= 1e100
        qa[big] /= scale[big, None]

        # the norm summed in the order quaternion_to_matrix sums it, then the unit quaternion
        sq = qa * qa
        norm = np.sqrt(((sq[:, 0] + sq[:, 1]) + sq[:, 2]) + sq[:, 3])
        ok = finite & (norm >= 1e-9)
        x, y, z, w = (qa / norm[:, None]).T

        # the matrix entries, each the same expression as there
        m = np.empty((len(qa), 3, 3))
        m[:, 0, 0], m[:, 0, 1], m[:, 0, 2] = 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)
        m[:, 1, 0], m[:, 1, 1], m[:, 1, 2] = 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)
        m[:, 2, 0], m[:, 2, 1], m[:, 2, 2] = 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)
    return m, ok


def matrix_to_quaternion(r: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) of a rotation matrix, with w >= 0."""
    m = np.asarray(r, dtype=np.float64)
    tr = m[0, 0] + m[1, 1] + m[2, 2]
    if tr > 0:
        s = np.sqrt(tr + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = np.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = np.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = np.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    qa = np.array(q)
    qa /= np.linalg.norm(qa)
    return -qa if qa[3] < 0 else qa


def rotation_about_axis(axis: Sequence[float], angle: float) -> np.ndarray:
    """Rodrigues rotation matrix: ``angle`` radians about the unit vector ``axis``."""
    return rotations_about_axis(axis, np.array([angle]))[0]


def rotations_about_axis(axis: Sequence[float], angles: np.ndarray) -> np.ndarray:
    """Rodrigues rotation matrices for many angles (A,) about one unit ``axis``: (A, 3, 3)."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    k = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    angles = np.asarray(angles, dtype=np.float64)
    return np.eye(3) + np.sin(angles)[:, None, None] * k + (1 - np.cos(angles))[:, None, None] * (k @ k)


def rotations_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations (R, 3, 3) taking each unit vector of ``a`` (R, 3) onto the same row of ``b``:
    ``rotation_between`` for many pairs at once (an antiparallel pair: a half turn, as there)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a / np.linalg.norm(a, axis=1, keepdims=True)
    b = b / np.linalg.norm(b, axis=1, keepdims=True)

    # the axis (a x b) and angle of each turn; a (near) antiparallel pair turns about any axis normal to a
    axis = cross3(a, b)
    s = np.linalg.norm(axis, axis=1)
    c = np.einsum("ri,ri->r", a, b)
    flat = s < 1e-12
    helper = np.where((np.abs(a[:, 0]) < 0.9)[:, None], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    axis = np.where(flat[:, None], cross3(a, helper), axis)
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    angle = np.where(flat, np.where(c > 0, 0.0, np.pi), np.arctan2(s, c))

    # Rodrigues: I + sin(t) K + (1 - cos(t)) K^2
    k = np.zeros((len(a), 3, 3))
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k[:, 1, 0], k[:, 2, 0], k[:, 2, 1] = axis[:, 2], -axis[:, 1], axis[:, 0]
    return np.eye(3) + np.sin(angle)[:, None, None] * k + (1 - np.cos(angle))[:, None, None] * (k @ k)


def rotation_between(a: Sequence[float], b: Sequence[float]) -> np.ndarray:
    """The smallest rotation taking unit vector ``a`` onto unit vector ``b`` (antiparallel: a half turn)."""
    av = np.asarray(a, dtype=np.float64) / np.linalg.norm(a)
    bv = np.asarray(b, dtype=np.float64) / np.linalg.norm(b)
    c = float(np.dot(av, bv))
    axis = np.cross(av, bv)
    s = float(np.linalg.norm(axis))
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        helper = np.array([1.0, 0, 0]) if abs(av[0]) < 0.9 else np.array([0, 1.0, 0])
        return rotation_about_axis(np.cross(av, helper), np.pi)
    return rotation_about_axis(axis / s, float(np.arctan2(s, c)))


def rpy_to_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Rotation of fixed-axis roll (x), pitch (y), yaw (z), as in URDF: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    rz = rotation_about_axis((0, 0, 1), yaw)
    return rz @ rotation_about_axis((0, 1, 0), pitch) @ rotation_about_axis((1, 0, 0), roll)


@dataclass(frozen=True, eq=False)
class RigidTransform:
    """x_world = rotation @ x_local + translation."""

    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self) -> None:
        r = np.asarray(self.rotation, dtype=np.float64)
        t = np.asarray(self.translation, dtype=np.float64)
        if r.shape != (3, 3) or t.shape != (3,) or not (np.all(np.isfinite(r)) and np.all(np.isfinite(t))):
            raise PoseError("a rigid transform needs a finite 3x3 rotation and a finite 3-vector translation")
        object.__setattr__(self, "rotation", _readonly(r))
        object.__setattr__(self, "translation", _readonly(t))

    @staticmethod
    def identity() -> RigidTransform:
        return RigidTransform(np.eye(3), np.zeros(3))

    @staticmethod
    def from_pose(position: Sequence[float], quaternion_xyzw: Sequence[float]) -> RigidTransform:
        """From a ROS-style pose; the quaternion is normalised, a non-finite position rejected."""
        p = np.asarray(position, dtype=np.float64)
        if p.shape != (3,) or not np.all(np.isfinite(p)):
            raise PoseError(f"position must be 3 finite numbers, got {list(np.ravel(p))}")
        return RigidTransform(quaternion_to_matrix(quaternion_xyzw), p)

    @staticmethod
    def from_matrix(m: np.ndarray) -> RigidTransform:
        return RigidTransform(np.asarray(m)[:3, :3], np.asarray(m)[:3, 3])

    @property
    def matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation
        m[:3, 3] = self.translation
        return m

    @property
    def quaternion(self) -> np.ndarray:
        return matrix_to_quaternion(self.rotation)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points of shape (..., 3)."""
        return rows_times(points, self.rotation.T) + self.translation

    def apply_vectors(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate direction vectors of shape (..., 3)."""
        return rows_times(vectors, self.rotation.T)

    def inverse(self) -> RigidTransform:
        return RigidTransform(self.rotation.T, -self.rotation.T @ self.translation)

    def compose(self, other: RigidTransform) -> RigidTransform:
        """self ∘ other: apply ``other`` first."""
        return RigidTransform(self.rotation @ other.rotation, self.rotation @ other.translation + self.translation)

    def distance_to(self, other: RigidTransform) -> tuple[float, float]:
        """(translation distance in m, rotation angle in rad) between two transforms."""
        dt = float(np.linalg.norm(self.translation - other.translation))
        c = (np.trace(self.rotation.T @ other.rotation) - 1.0) / 2.0
        return dt, float(np.arccos(np.clip(c, -1.0, 1.0)))
