"""Exact point-to-triangle distances for small point batches (database pruning's nearest-neighbour test), the
first hits of rays on triangles (grasp generation closes fingers, RAND casts them), and winding numbers (whether a
point is inside a closed mesh: the sampler's solid prior).

Numba kernels: per point, every triangle whose bounding sphere can still beat the best distance so far gets the
exact closest-point test (Ericson, Real-Time Collision Detection, 5.1.5). A few points against thousands of
triangles take microseconds, where building numpy temporaries per query cost a few hundred.
"""

from __future__ import annotations

import numpy as np

from .jit import njit


@njit(cache=True, nogil=True, error_model="numpy")
def _closest_sq(px: float, py: float, pz: float, tri: np.ndarray) -> float:
    """Squared distance from a point to one triangle (3, 3)."""
    ax, ay, az = tri[0, 0], tri[0, 1], tri[0, 2]
    abx, aby, abz = tri[1, 0] - ax, tri[1, 1] - ay, tri[1, 2] - az
    acx, acy, acz = tri[2, 0] - ax, tri[2, 1] - ay, tri[2, 2] - az
    apx, apy, apz = px - ax, py - ay, pz - az
    d1 = abx * apx + aby * apy + abz * apz
    d2 = acx * apx + acy * apy + acz * apz
    if d1 <= 0.0 and d2 <= 0.0:
        qx, qy, qz = ax, ay, az
    else:
        bpx, bpy, bpz = px - tri[1, 0], py - tri[1, 1], pz - tri[1, 2]
        d3 = abx * bpx + aby * bpy + abz * bpz
        d4 = acx * bpx + acy * bpy + acz * bpz
        cpx, cpy, cpz = px - tri[2, 0], py - tri[2, 1], pz - tri[2, 2]
        d5 = abx * cpx + aby * cpy + abz * cpz
        d6 = acx * cpx + acy * cpy + acz * cpz
        vc = d1 * d4 - d3 * d2
        vb = d5 * d2 - d1 * d6
        va = d3 * d6 - d5 * d4
        if d3 >= 0.0 and d4 <= d3:
            qx, qy, qz = tri[1, 0], tri[1, 1], tri[1, 2]
        elif d6 >= 0.0 and d5 <= d6:
            qx, qy, qz = tri[2, 0], tri[2, 1], tri[2, 2]
        elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0:
            v = d1 / (d1 - d3)
            qx, qy, qz = ax + v * abx, ay + v * aby, az + v * abz
        elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0:
            w = d2 / (d2 - d6)
            qx, qy, qz = ax + w * acx, ay + w * acy, az + w * acz
        elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0:
            w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
            qx = tri[1, 0] + w * (tri[2, 0] - tri[1, 0])
            qy = tri[1, 1] + w * (tri[2, 1] - tri[1, 1])
            qz = tri[1, 2] + w * (tri[2, 2] - tri[1, 2])
        else:
            denom = 1.0 / (va + vb + vc)
            v, w = vb * denom, vc * denom
            qx, qy, qz = ax + abx * v + acx * w, ay + aby * v + acy * w, az + abz * v + acz * w
    return (px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2


@njit(cache=True, nogil=True, error_model="numpy")
def _nearest(points: np.ndarray, tris: np.ndarray, centroids: np.ndarray, radii: np.ndarray,
             cap: float) -> np.ndarray:
    out = np.full(points.shape[0], np.inf)
    for p in range(points.shape[0]):
        px, py, pz = points[p, 0], points[p, 1], points[p, 2]
        best = cap * cap
        found = False
        for t in range(tris.shape[0]):
            reach = radii[t] + np.sqrt(best)
            dx, dy, dz = px - centroids[t, 0], py - centroids[t, 1], pz - centroids[t, 2]
            if dx * dx + dy * dy + dz * dz > reach * reach:
                continue
            d2 = _closest_sq(px, py, pz, tris[t])
            if d2 <= best:
                best = d2
                found = True
        if found:
            out[p] = np.sqrt(best)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _ray_hits(origin: np.ndarray, directions: np.ndarray, v0: np.ndarray, e1: np.ndarray, e2: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray]:
    """Moller-Trumbore: per direction the nearest hit distance (inf: none) and the first triangle at it."""
    dist = np.full(directions.shape[0], np.inf)
    best = np.zeros(directions.shape[0], dtype=np.int64)
    sx, sy, sz = origin[0] - v0[:, 0], origin[1] - v0[:, 1], origin[2] - v0[:, 2]
    for r in range(directions.shape[0]):
        dx, dy, dz = directions[r, 0], directions[r, 1], directions[r, 2]
        for t in range(v0.shape[0]):
            # p = d x e2, det = p . e1
            px = dy * e2[t, 2] - dz * e2[t, 1]
            py = dz * e2[t, 0] - dx * e2[t, 2]
            pz = dx * e2[t, 1] - dy * e2[t, 0]
            det = px * e1[t, 0] + py * e1[t, 1] + pz * e1[t, 2]
            if abs(det) <= 1e-14:
                continue
            inv = 1.0 / det
            u = (px * sx[t] + py * sy[t] + pz * sz[t]) * inv
            if u < 0.0:
                continue
            # q = s x e1
            qx = sy[t] * e1[t, 2] - sz[t] * e1[t, 1]
            qy = sz[t] * e1[t, 0] - sx[t] * e1[t, 2]
            qz = sx[t] * e1[t, 1] - sy[t] * e1[t, 0]
            v = (dx * qx + dy * qy + dz * qz) * inv
            if v < 0.0 or u + v > 1.0:
                continue
            d = (qx * e2[t, 0] + qy * e2[t, 1] + qz * e2[t, 2]) * inv
            if d > 1e-9 and d < dist[r]:
                dist[r] = d
                best[r] = t
    return dist, best


class RayTargets:
    """Triangles (T, 3, 3) prepared for ray casts (first vertex and edges kept): cast many rays at one set."""

    def __init__(self, triangles: np.ndarray) -> None:
        tris = np.ascontiguousarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
        self.v0 = np.ascontiguousarray(tris[:, 0])
        self.e1 = np.ascontiguousarray(tris[:, 1] - tris[:, 0])
        self.e2 = np.ascontiguousarray(tris[:, 2] - tris[:, 0])

    def first_hits(self, origin: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """From one origin (3,) along each of R directions (R, 3): the nearest hit's distance (inf when none) and
        triangle index (0 when none), per direction."""
        return _ray_hits(np.ascontiguousarray(origin, dtype=np.float64),
                         np.ascontiguousarray(directions, dtype=np.float64).reshape(-1, 3), self.v0, self.e1, self.e2)


def first_hits(origin: np.ndarray, directions: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``RayTargets(triangles).first_hits(origin, directions)``, for a set cast at once."""
    return RayTargets(triangles).first_hits(origin, directions)


class TriangleSet:
    """Triangles (T, 3, 3) prepared for nearest-distance queries (centroids and bounding radii kept)."""

    def __init__(self, triangles: np.ndarray) -> None:
        self.triangles = np.ascontiguousarray(triangles, dtype=np.float64).reshape(-1, 3, 3)
        self.centroids = np.ascontiguousarray(self.triangles.mean(axis=1))
        self.radii = np.ascontiguousarray(np.linalg.norm(self.triangles - self.centroids[:, None], axis=-1)
                                          .max(axis=1, initial=0.0))

    def distances(self, points: np.ndarray, cap: float) -> np.ndarray:
        """Distance from each point (P, 3) to the nearest triangle; inf where none is within ``cap`` m."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if len(self.triangles) == 0:
            return np.full(len(pts), np.inf)
        return _nearest(pts, self.triangles, self.centroids, self.radii, float(cap))


@njit(cache=True, nogil=True, error_model="numpy")
def _winding_at(px: float, py: float, pz: float, triangles: np.ndarray, start: int, stop: int) -> float:
    """The winding number of triangles[start:stop] around one point: their solid angles summed / 4 pi."""
    total = 0.0
    for t in range(start, stop):
        ax, ay, az = triangles[t, 0, 0] - px, triangles[t, 0, 1] - py, triangles[t, 0, 2] - pz
        bx, by, bz = triangles[t, 1, 0] - px, triangles[t, 1, 1] - py, triangles[t, 1, 2] - pz
        cx, cy, cz = triangles[t, 2, 0] - px, triangles[t, 2, 1] - py, triangles[t, 2, 2] - pz
        la = np.sqrt(ax * ax + ay * ay + az * az)
        lb = np.sqrt(bx * bx + by * by + bz * bz)
        lc = np.sqrt(cx * cx + cy * cy + cz * cz)
        numerator = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
        denominator = (la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (ax * cx + ay * cy + az * cz) * lb
                       + (bx * cx + by * cy + bz * cz) * la)
        total += np.arctan2(numerator, denominator)
    return total / (2.0 * np.pi)


@njit(cache=True, nogil=True, error_model="numpy")
def _winding(points: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    out = np.zeros(len(points))
    for p in range(len(points)):
        out[p] = _winding_at(points[p, 0], points[p, 1], points[p, 2], triangles, 0, len(triangles))
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _inside_any(points: np.ndarray, lows: np.ndarray, highs: np.ndarray, starts: np.ndarray,
                triangles: np.ndarray, skip: int) -> np.ndarray:
    out = np.zeros(len(points), dtype=np.bool_)
    for p in range(len(points)):
        x, y, z = points[p, 0], points[p, 1], points[p, 2]
        for s in range(len(lows)):
            if s == skip or not (lows[s, 0] < x < highs[s, 0] and lows[s, 1] < y < highs[s, 1]
                                 and lows[s, 2] < z < highs[s, 2]):
                continue
            if abs(_winding_at(x, y, z, triangles, starts[s], starts[s + 1])) > 0.5:
                out[p] = True
                break
    return out


class ClosedMeshes:
    """Closed triangle surfaces (scene frame) to tell points inside them from points outside: a bounding-box test,
    then the winding number, in one kernel call for many points and meshes."""

    def __init__(self, meshes: list[np.ndarray], bounds: np.ndarray, margin: float) -> None:
        """``meshes``: (T_s, 3, 3) triangles each; ``bounds`` (S, 2, 3) theirs; a point counts as inside only more
        than ``margin`` inside its mesh's bounding box."""
        self.starts = np.cumsum([0] + [len(m) for m in meshes]).astype(np.int64)
        self.triangles = np.ascontiguousarray(np.concatenate(meshes) if meshes else np.zeros((0, 3, 3)),
                                              dtype=np.float64)
        self.lows = np.ascontiguousarray(bounds[:, 0] + margin, dtype=np.float64).reshape(-1, 3)
        self.highs = np.ascontiguousarray(bounds[:, 1] - margin, dtype=np.float64).reshape(-1, 3)

    def inside(self, points: np.ndarray, skip: int = -1) -> np.ndarray:
        """(N,): whether each point (N, 3) lies inside one of the meshes (but number ``skip``)."""
        pts = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
        if not len(self.lows):
            return np.zeros(len(pts), dtype=bool)
        return _inside_any(pts, self.lows, self.highs, self.starts, self.triangles, skip)


def winding_numbers(triangles: np.ndarray, points: np.ndarray) -> np.ndarray:
    """The winding number (P,) of a closed triangle surface (T, 3, 3) around each of ``points`` (P, 3): +-1 inside
    (by its orientation), 0 outside: the triangles' solid angles seen from each point summed (van Oosterom and
    Strackee, 1983). P x T work: for small meshes (a table, a box)."""
    return _winding(np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3),
                    np.ascontiguousarray(triangles, dtype=np.float64))


def compile_kernels() -> None:
    """JIT-compile (or load from numba's cache) the kernel now, so the first pruning query does not pay ~1 s."""
    TriangleSet(np.eye(3)[None]).distances(np.zeros((1, 3)), 0.01)
    first_hits(np.zeros(3), np.ones((1, 3)), np.eye(3)[None])
    ClosedMeshes([np.eye(3)[None]], np.array([[[-1.0] * 3, [1.0] * 3]]), 0.0).inside(np.zeros((1, 3)))
