"""Adaptive surface clustering (paper Sec. IV-A).

For a seed triangle, the candidate list is every unassigned triangle whose normal is within epsilon of the
seed's; a BFS grows the surface through candidates that share a vertex with it. Epsilon starts at
``initial_epsilon`` and is raised by ``epsilon_step`` only for the triangles of surfaces still smaller than the
contact area, until the share of surfaces that meet it reaches ``target_ratio`` (or ``max_epsilon``). Finally,
surfaces on which no contact disk fits (narrow strips) are removed -- unless the end-effector has a line contact
(``line_radius``): then a surface left over when epsilon stops rising that holds the line contact's smaller
footprint is kept as a line-contact surface (a handle, the barrel of a marker, the 12 mm side of a flat part): a
pad touches it along a strip, not with its whole disk. Each surface records the footprint it holds.

The result depends on the mesh and the contact radius only, so it is cached by mesh content: a pose change
never re-clusters.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from . import records
from .cache import BoundedCache
from .jit import njit
from .mesh import TriangleMesh
from .planar import PlaneFrame, coverage_union, holds_disk, polygons_from_coords
from .store import RecordStore
from .surfaces import Surface, SurfaceSet

COS_TOLERANCE = 1e-9  # so that epsilon = 0 still groups triangles that are coplanar up to rounding


@dataclass(frozen=True)
class ClusteringParameters:
    """All knobs of Sec. IV-A; angles in radians.

    A surface "meets the requirement" when its area is at least ``area_factor * pi * r^2`` and its width
    estimate at least 2r, and a disk of ``fit_margin * r`` fits in it (so that curved surfaces are not cut
    into strips that only just hold one contact);
    ``target_ratio`` is the share of surfaces that must meet it before epsilon stops rising.
    """

    initial_epsilon: float = 0.0
    epsilon_step: float = np.deg2rad(5.0)
    max_epsilon: float = np.deg2rad(30.0)
    target_ratio: float = 0.8
    area_factor: float = 1.0  # minimum surface area = area_factor * pi * r^2
    fit_margin: float = 1.5  # while epsilon can still rise, a surface must hold a disk of fit_margin * r
    smoothing_iterations: int = 2  # bilateral 1-ring filtering of the normals the epsilon test uses (scan noise)
    smoothing_angle: float = np.deg2rad(20.0)  # only neighbours this close in normal are averaged (edges stay)


@njit(cache=True, nogil=True)
def _grow_surfaces(faces, normals, vf_ptr, vf_idx, seeds, labels, cos_eps, first_label):  # pragma: no cover - jit
    """Seeded BFS over shared vertices; labels[f] == -1 marks triangles still to be clustered."""
    queue = np.empty(faces.shape[0], dtype=np.int64)
    label = first_label
    for seed in seeds:
        if labels[seed] != -1:
            continue
        labels[seed] = label
        nx, ny, nz = normals[seed, 0], normals[seed, 1], normals[seed, 2]
        head = 0
        tail = 1
        queue[0] = seed
        while head < tail:
            f = queue[head]
            head += 1
            for k in range(3):
                v = faces[f, k]
                for p in range(vf_ptr[v], vf_ptr[v + 1]):
                    g = vf_idx[p]
                    if labels[g] == -1 and nx * normals[g, 0] + ny * normals[g, 1] + nz * normals[g, 2] >= cos_eps:
                        labels[g] = label
                        queue[tail] = g
                        tail += 1
        label += 1
    return label


def _welded_faces(mesh: TriangleMesh) -> np.ndarray:
    """Faces re-indexed so that vertices at the same position share one index (unmerged seams still connect)."""
    rounded = np.round(mesh.vertices / 1e-9).astype(np.int64)
    _, inverse = np.unique(rounded, axis=0, return_inverse=True)
    return inverse.reshape(-1)[mesh.faces]


def _vertex_face_csr(faces: np.ndarray, vertex_count: int) -> tuple[np.ndarray, np.ndarray]:
    flat = faces.reshape(-1)
    order = np.argsort(flat, kind="stable")
    ptr = np.zeros(vertex_count + 1, dtype=np.int64)
    np.cumsum(np.bincount(flat, minlength=vertex_count), out=ptr[1:])
    return ptr, (order // 3).astype(np.int64)


def _cluster_widths(
    labels: np.ndarray, count: int, centroids: np.ndarray, areas: np.ndarray, own_cov: np.ndarray, which: np.ndarray
) -> np.ndarray:
    """Width estimates sqrt(12 * second-largest variance of the cluster's area) of the clusters ``which``.

    Exact for a rectangle's short side; a cheap stand-in for "a contact disk fits" inside the epsilon loop.
    """
    ok = labels >= 0
    lab, c, w, oc = labels[ok], centroids[ok], areas[ok], own_cov[ok]
    wsum = np.maximum(np.bincount(lab, weights=w, minlength=count), 1e-300)
    mean = np.stack([np.bincount(lab, weights=w * c[:, k], minlength=count) for k in range(3)], axis=1) / wsum[:, None]
    d = c - mean[lab]
    cov = np.empty((count, 3, 3))
    for i in range(3):
        for j in range(i, 3):
            moment = w * (d[:, i] * d[:, j] + oc[:, i, j])
            cov[:, i, j] = cov[:, j, i] = np.bincount(lab, weights=moment, minlength=count) / wsum
    eig = np.linalg.eigvalsh(cov[which])  # ascending; the two largest span the (near-)plane
    return np.sqrt(12.0 * np.maximum(eig[:, 1], 0.0))


def _filtered_normals(mesh: TriangleMesh, faces: np.ndarray, params: ClusteringParameters) -> np.ndarray:
    """Area-weighted average of each triangle's normal with its vertex-sharing neighbours within
    ``smoothing_angle`` (a bilateral filter: scan noise goes, real edges between faces stay)."""
    normals = np.ascontiguousarray(mesh.face_normals)
    if params.smoothing_iterations <= 0:
        return normals
    from scipy import sparse

    # triangles sharing at least one vertex (and themselves), as CSR rows with their columns ascending
    f = faces.shape[0]
    incidence = sparse.csr_matrix((np.ones(3 * f), (np.repeat(np.arange(f), 3), faces.reshape(-1))))
    adjacency = (incidence @ incidence.T).tocsr()
    adjacency.sort_indices()
    return _smoothed_normals(normals, np.ascontiguousarray(mesh.face_areas), adjacency.indptr.astype(np.int64),
                             adjacency.indices.astype(np.int64), float(np.cos(params.smoothing_angle)),
                             int(params.smoothing_iterations))


@njit(cache=True, nogil=True, error_model="numpy")
def _smoothed_normals(normals: np.ndarray, areas: np.ndarray, indptr: np.ndarray, indices: np.ndarray,
                      cos_limit: float, iterations: int) -> np.ndarray:
    """``_filtered_normals``' passes on the neighbour rows (CSR ``indptr`` (F + 1,), ``indices``, ascending in each
    row): each normal becomes the area-weighted sum of its neighbours' that agree with it within ``cos_limit``,
    normalised. The sums run in the order the sparse product ``W @ normals`` of scipy runs them (a row's columns
    ascending, from zero), so the bits are those of that product; one loop instead of ~13 gathered (F, 3) pairs per
    triangle (a 786k-triangle box: 2.23 -> 0.26 s)."""
    f = normals.shape[0]
    current = normals.copy()
    summed = np.empty_like(current)
    for _ in range(iterations):
        for i in range(f):
            sx = sy = sz = 0.0
            ax, ay, az = current[i, 0], current[i, 1], current[i, 2]
            for k in range(indptr[i], indptr[i + 1]):
                j = indices[k]
                if ax * current[j, 0] + ay * current[j, 1] + az * current[j, 2] >= cos_limit:
                    w = areas[j]
                    sx += w * current[j, 0]
                    sy += w * current[j, 1]
                    sz += w * current[j, 2]
            summed[i, 0], summed[i, 1], summed[i, 2] = sx, sy, sz
        for i in range(f):
            sx, sy, sz = summed[i, 0], summed[i, 1], summed[i, 2]
            length = max(np.sqrt(sx * sx + sy * sy + sz * sz), 1e-300)
            current[i, 0], current[i, 1], current[i, 2] = sx / length, sy / length, sz / length
    return current


def _make_surface(index: int, mesh: TriangleMesh, face_idx: np.ndarray, epsilon: float, footprint: float,
                  line: bool = False) -> Surface:
    areas = mesh.face_areas[face_idx]
    tris = mesh.triangles[face_idx]
    n = (mesh.face_normals[face_idx] * areas[:, None]).sum(axis=0)
    n /= np.linalg.norm(n)
    spread = 0.0
    if line:  # a pad can meet the normal anywhere on a curved strip: how far the normals turn (90% of the area)
        angles = np.arccos(np.clip(mesh.face_normals[face_idx] @ n, -1.0, 1.0))
        order = np.argsort(angles)
        spread = float(angles[order][np.searchsorted(np.cumsum(areas[order]), 0.9 * areas.sum())
                                     .clip(0, len(order) - 1)])
    centroid = (tris.mean(axis=1) * areas[:, None]).sum(axis=0) / areas.sum()
    frame = PlaneFrame.from_normal(centroid, n)
    tri2d = frame.to_local(tris)[:, :, :2]
    region = coverage_union(polygons_from_coords(tri2d))
    tris.setflags(write=False)
    return Surface(index, face_idx, n, frame, region, float(areas.sum()), epsilon, tris, tri2d, footprint, spread)


def cluster_mesh(mesh: TriangleMesh, contact_radius: float, params: ClusteringParameters,
                 line_radius: float | None = None) -> SurfaceSet:
    """Cluster one mesh into surfaces that can each hold a contact disk of ``contact_radius`` (or, once epsilon
    stops rising, at least one of ``line_radius``)."""
    t0 = time.perf_counter()
    faces = _welded_faces(mesh)
    ptr, idx = _vertex_face_csr(faces, int(faces.max()) + 1)
    normals = _filtered_normals(mesh, faces, params)
    areas = mesh.face_areas
    min_area = params.area_factor * np.pi * contact_radius**2
    seeds_all = np.argsort(-areas, kind="stable")  # large, reliable triangles seed first
    centroids = mesh.triangles.mean(axis=1)
    spread = mesh.triangles - centroids[:, None, :]
    own_cov = np.einsum("fki,fkj->fij", spread, spread) / 12.0  # covariance of a uniform triangle

    labels = np.full(mesh.face_count, -1, dtype=np.int64)
    final_labels = np.full(mesh.face_count, -1, dtype=np.int64)
    surfaces: list[Surface] = []
    epsilon = params.initial_epsilon
    next_label = 0
    rounds = 0
    candidate_count = 0
    while True:
        rounds += 1
        last_round = epsilon >= params.max_epsilon - 1e-12
        first_new = next_label
        seeds = seeds_all[(labels == -1)[seeds_all]]
        cos_eps = np.cos(min(epsilon, np.pi)) - COS_TOLERANCE
        next_label = _grow_surfaces(faces, normals, ptr, idx, seeds, labels, cos_eps, next_label)
        new = np.arange(first_new, next_label)
        cluster_area = np.bincount(labels[labels >= 0], weights=areas[labels >= 0], minlength=next_label)
        large = new[cluster_area[new] >= min_area]
        width = _cluster_widths(labels, next_label, centroids, areas, own_cov, large)
        fit = contact_radius if last_round else params.fit_margin * contact_radius
        promising = large[width >= 2.0 * fit]
        accepted = 0
        order = np.argsort(labels, kind="stable")
        sorted_labels = labels[order]

        def accept(labs: np.ndarray, footprint: float, fit_radius: float, line: bool = False,
                   cluster_area: np.ndarray = cluster_area, order: np.ndarray = order,
                   sorted_labels: np.ndarray = sorted_labels, epsilon: float = epsilon) -> int:
            """Make surfaces of the clusters ``labs`` (largest first) on which a disk of ``fit_radius`` fits."""
            count = 0
            for lab in labs[np.argsort(-cluster_area[labs], kind="stable")]:
                lo, hi = np.searchsorted(sorted_labels, lab, "left"), np.searchsorted(sorted_labels, lab, "right")
                face_idx = order[lo:hi]
                candidate = _make_surface(len(surfaces), mesh, face_idx, epsilon, footprint, line)
                # the exact requirement (and the final narrow-strip test): a contact disk fits in the 2-D region
                if not holds_disk(candidate.region, fit_radius):
                    continue
                final_labels[face_idx] = candidate.index
                surfaces.append(candidate)
                count += 1
            return count

        accepted = accept(promising, contact_radius, fit)
        remaining = len(new) - accepted
        ratio = len(surfaces) / max(len(surfaces) + remaining, 1)
        if ratio >= params.target_ratio or last_round or remaining == 0:
            if line_radius is not None and remaining:
                # epsilon stops here: what is left may still hold a line contact's footprint
                first_face = np.zeros(next_label, dtype=np.int64)  # one face of each cluster label
                first_face[labels[labels >= 0]] = np.flatnonzero(labels >= 0)
                left = new[(cluster_area[new] >= np.pi * line_radius**2) & (final_labels[first_face[new]] == -1)]
                line_width = _cluster_widths(labels, next_label, centroids, areas, own_cov, left)
                line_accepted = accept(left[line_width >= 2.0 * line_radius], line_radius, line_radius, True)
                accepted += line_accepted
                remaining -= line_accepted
            candidate_count += accepted + remaining
            break
        candidate_count += accepted
        # re-cluster only the triangles not yet in an accepted surface, with a wider threshold
        labels[final_labels == -1] = -1
        epsilon = min(epsilon + params.epsilon_step, params.max_epsilon)

    final_labels.setflags(write=False)
    return SurfaceSet(
        mesh.content_hash, contact_radius, tuple(surfaces), final_labels, candidate_count, epsilon, rounds,
        time.perf_counter() - t0,
    )


CLUSTERING_BYTES_PER_FACE = 1200  # a SurfaceSet with its surfaces' memos (~820 measured on a sphere) + margin


class ClusteringCache:
    """SurfaceSets keyed by (mesh content, contact radius, parameters), in the core's bounded cache."""

    def __init__(self, capacity: int = 256, max_bytes: int = 1 << 30) -> None:
        self.store: BoundedCache[SurfaceSet] = BoundedCache(capacity, max_bytes, "clustering",
                                                            content_of=lambda key: key[0])

    @staticmethod
    def _key(mesh: TriangleMesh, contact_radius: float, params: ClusteringParameters,
             line_radius: float | None) -> tuple:
        line = None if line_radius is None else round(line_radius, 9)
        return mesh.content_hash, round(contact_radius, 9), params, line

    def contains(self, mesh: TriangleMesh, contact_radius: float, params: ClusteringParameters,
                 line_radius: float | None = None) -> bool:
        return self._key(mesh, contact_radius, params, line_radius) in self.store

    def get(self, mesh: TriangleMesh, contact_radius: float, params: ClusteringParameters,
            line_radius: float | None = None, disk: RecordStore | None = None) -> SurfaceSet:
        """The mesh's surfaces: from memory, else from ``disk`` (the persistent cache, or a run's records in front
        of it), else clustered (and stored there)."""
        key = self._key(mesh, contact_radius, params, line_radius)

        def build() -> SurfaceSet:
            if disk is None:
                return cluster_mesh(mesh, contact_radius, params, line_radius)
            disk_key = records.surfaces_key(mesh.content_hash, contact_radius, params, line_radius)
            stored = disk.get(disk_key)
            if stored is not None:
                try:
                    return records.decode_surfaces(stored, mesh)
                except Exception as exc:  # a damaged or foreign entry: recomputed
                    disk.drop(disk_key, f"{type(exc).__name__}: {exc}")
            surface_set = cluster_mesh(mesh, contact_radius, params, line_radius)
            disk.put(disk_key, "surfaces", records.encode_surfaces(surface_set))
            return surface_set

        return self.store.get(key, build, CLUSTERING_BYTES_PER_FACE * mesh.face_count)

    @property
    def hits(self) -> int:
        return self.store.hits

    @property
    def misses(self) -> int:
        return self.store.misses

    def clear(self) -> None:
        self.store.clear()
