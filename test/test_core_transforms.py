"""Vector kernels of ``core/transforms.py`` against the numpy expressions they replace."""

from __future__ import annotations

import numpy as np

from gra_ros.core.transforms import cross3, cross_norms


def test_cross_norms_has_the_bits_of_the_numpy_norm_of_cross3() -> None:
    """MATCH's angles are rounded to 9 decimals and compared: the kernel must give every bit the expression did,
    on random unit vectors and on nearly parallel and antiparallel ones (the accurate end of atan2)."""
    rng = np.random.default_rng(11)
    for _ in range(20):
        a = rng.normal(size=(int(rng.integers(1, 300)), 3))
        b = rng.normal(size=(int(rng.integers(1, 600)), 3))
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        b /= np.linalg.norm(b, axis=1, keepdims=True)
        near = a[: len(b)] + 1e-7 * rng.normal(size=(min(len(a), len(b)), 3))
        b = np.vstack([b, near, -near])
        expected = np.linalg.norm(cross3(a[:, None, :], b[None, :, :]), axis=-1)
        assert np.array_equal(cross_norms(a, b).view(np.int64), expected.view(np.int64))
