"""The numba kernels of a hand's placement: where its fingers' boxes sit (``collision.finger_frames``).

Why: the frames of a batch of fingers were a dozen numpy calls on arrays of a few rows, called for every sampled
point's hands (the pads' closing, the boxes, the solids test): ~12 % of a service call's grasp generation, nearly
all of it numpy's per-call cost. The kernel computes the same numbers in the same order, so the same bits: numpy's
``einsum("ri,ri->r")`` of C-contiguous rows of three adds the products as (x*x' + z*z') + y*y' (pinned by
``test_core_grasps``), the norm and the cross products term by term.
"""

from __future__ import annotations

import numpy as np

from .jit import njit


@njit(cache=True, nogil=True, error_model="numpy")
def finger_frames_of(pad_normals: np.ndarray, approach: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """``collision.finger_frames`` for C-contiguous float64 pad normals (R, 3), approaches (R, 3) and hand rotations
    (R, 3, 3): frames (R, 3, 3) with columns x = y cross z, y = -pad normal, z = the approach made orthogonal to y
    (y cross the hand's x where the approach is along y)."""
    r = pad_normals.shape[0]
    out = np.empty((r, 3, 3))
    for i in range(r):
        y0, y1, y2 = -pad_normals[i, 0], -pad_normals[i, 1], -pad_normals[i, 2]
        a0, a1, a2 = approach[i, 0], approach[i, 1], approach[i, 2]

        # the approach less its part along y (the dot product in einsum's order), unit; else y cross the hand's x
        d = (a0 * y0 + a2 * y2) + a1 * y1
        z0, z1, z2 = a0 - d * y0, a1 - d * y1, a2 - d * y2
        nz = np.sqrt(z0 * z0 + z1 * z1 + z2 * z2)
        if nz > 1e-9:
            m = max(nz, 1e-12)
            z0, z1, z2 = z0 / m, z1 / m, z2 / m
        else:
            x0, x1, x2 = rotations[i, 0, 0], rotations[i, 1, 0], rotations[i, 2, 0]
            z0, z1, z2 = y1 * x2 - y2 * x1, y2 * x0 - y0 * x2, y0 * x1 - y1 * x0

        out[i, 0, 0], out[i, 1, 0], out[i, 2, 0] = y1 * z2 - y2 * z1, y2 * z0 - y0 * z2, y0 * z1 - y1 * z0
        out[i, 0, 1], out[i, 1, 1], out[i, 2, 1] = y0, y1, y2
        out[i, 0, 2], out[i, 1, 2], out[i, 2, 2] = z0, z1, z2
    return out


def compile_kernels() -> None:
    """JIT-compile (or load from numba's cache) the kernels now, not in the first service call."""
    finger_frames_of(np.eye(3)[:1], np.eye(3)[2:], np.eye(3)[None])
