"""Validated triangle meshes: the only way geometry enters the core.

python-fcl segfaults on an empty BVH and misreads bad indices, and trimesh silently drops NaN faces, so every
mesh is checked here first and rejected with a typed error that names the problem.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import cached_property, lru_cache
from pathlib import Path
from typing import Callable

import numpy as np

from .errors import (
    EmptyMeshError,
    FaceIndexError,
    MeshShapeError,
    NonFiniteVertexError,
    OutOfBoundsError,
    TooManyFacesError,
    TooManyVerticesError,
)
from .store import RecordStore, digest
from .transforms import RigidTransform, cross3

DEFAULT_MAX_FACES = 2_000_000
DEGENERATE_AREA = 1e-14  # m^2; faces at or below this are masked out
DEFAULT_MAX_VERTICES = 1_000_000
DEFAULT_BOUND = 100.0  # m: no coordinate of a mesh (object frame) or an object position is farther out
MIN_EXTENT = 1e-4  # m: a mesh smaller than this across is taken as given in the wrong units


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """Vertices (V, 3) in metres and faces (F, 3) of vertex indices, read-only; every face has a non-zero area."""

    vertices: np.ndarray
    faces: np.ndarray
    dropped_degenerate: int = 0

    @cached_property
    def triangles(self) -> np.ndarray:
        """(F, 3, 3) corner coordinates."""
        return self.vertices[self.faces]

    @cached_property
    def triangle_bounds(self) -> np.ndarray:
        """(F, 2, 3) per-triangle axis-aligned bounds (object frame), once per mesh: every surface's self-pruning
        picks the triangles near it by them."""
        t = self.triangles
        return np.stack([t.min(axis=1), t.max(axis=1)], axis=1)

    @cached_property
    def _cross(self) -> np.ndarray:
        t = self.triangles
        return cross3(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])

    @cached_property
    def face_areas(self) -> np.ndarray:
        return 0.5 * np.linalg.norm(self._cross, axis=1)

    @cached_property
    def face_normals(self) -> np.ndarray:
        """Unit normals by the right-hand rule of each face's winding (outward for a well-wound mesh)."""
        return self._cross / (2.0 * self.face_areas[:, None])

    @cached_property
    def area(self) -> float:
        return float(self.face_areas.sum())

    @cached_property
    def bounds(self) -> np.ndarray:
        """(2, 3): min and max corner of the axis-aligned bounding box of the used vertices."""
        used = self.vertices[np.unique(self.faces)]
        return np.stack([used.min(axis=0), used.max(axis=0)])

    @cached_property
    def content_hash(self) -> str:
        """Digest of the geometry: equal meshes share clustering results whatever their pose or id."""
        h = hashlib.blake2b(digest_size=16)
        h.update(np.ascontiguousarray(self.vertices).tobytes())
        h.update(np.ascontiguousarray(self.faces).tobytes())
        return h.hexdigest()

    @property
    def face_count(self) -> int:
        return int(self.faces.shape[0])

    @cached_property
    def _directed_edges(self) -> np.ndarray:
        """(3F, 2) vertex pairs of every face's edges in its winding order."""
        f = self.faces
        return np.stack([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]], axis=1).reshape(-1, 2)

    def _edge_keys(self, edges: np.ndarray) -> np.ndarray:
        """(E,) one int64 per vertex pair (E, 2), equal exactly for equal pairs: ``np.unique`` on them is a 1-D
        sort, ~10x faster than on the rows (a 16k-triangle mesh's edges: ~5 instead of ~60 ms at its intake)."""
        return edges[:, 0].astype(np.int64) * np.int64(self.vertices.shape[0]) + edges[:, 1]

    @cached_property
    def is_closed(self) -> bool:
        """Whether every edge is shared by exactly two faces (it encloses a volume: a box, a scanned can; not a
        table top made of one plane, nor a bowl without its thickness)."""
        _, counts = np.unique(self._edge_keys(np.sort(self._directed_edges, axis=1)), return_counts=True)
        return bool(np.all(counts == 2))

    @cached_property
    def encloses(self) -> bool:
        """Closed and wound consistently (each directed edge once, and once reversed): inside and outside are
        defined, a winding number tells them apart."""
        directed = self._directed_edges
        return len(np.unique(self._edge_keys(directed))) == len(directed) and self.is_closed

    def transformed(self, transform: RigidTransform) -> TriangleMesh:
        """The same mesh with its vertices moved by ``transform`` (validation is preserved by rigid motions)."""
        v = transform.apply(self.vertices)
        v.setflags(write=False)
        return TriangleMesh(v, self.faces, self.dropped_degenerate)


def unique_rows(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(points, axis=0, return_inverse=True)`` for (N, 3) floats (rows in lexicographic order, the
    inverse (N,) maps each row to its unique row), by one lexsort: 4-5x faster than numpy's structured sort. -0.0
    counts as 0.0 and is returned as 0.0."""
    points = points + 0.0

    # rows sorted by x, then y, then z; a row starts a group where it differs from the one before
    order = np.lexsort((points[:, 2], points[:, 1], points[:, 0]))
    ranked = points[order]
    starts = np.ones(len(ranked), dtype=bool)
    np.any(ranked[1:] != ranked[:-1], axis=1, out=starts[1:])

    # each row's group, back in the input order
    inverse = np.empty(len(ranked), dtype=np.intp)
    inverse[order] = np.cumsum(starts) - 1
    return ranked[starts], inverse


def mesh_from_arrays(vertices: object, faces: object, max_faces: int = DEFAULT_MAX_FACES, *,
                     max_vertices: int = DEFAULT_MAX_VERTICES, bound: float = DEFAULT_BOUND) -> TriangleMesh:
    """Validate raw arrays into a TriangleMesh; raise a MeshError subclass (or OutOfBoundsError for finite but
    absurd coordinates: beyond ``bound`` metres, or a mesh under 0.1 mm across) that names what is wrong."""
    try:
        v = np.asarray(vertices, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise MeshShapeError(f"vertices are not numeric: {exc}") from None
    try:
        f_raw = np.asarray(faces)
    except (TypeError, ValueError) as exc:
        raise MeshShapeError(f"faces are not an array: {exc}") from None
    if v.size == 0 or f_raw.size == 0:
        raise EmptyMeshError(f"mesh is empty ({v.reshape(-1, 3).shape[0] if v.size % 3 == 0 else v.size} vertices, "
                             f"{f_raw.size // 3 if f_raw.ndim else 0} faces)")
    if v.ndim != 2 or v.shape[1] != 3:
        raise MeshShapeError(f"vertices must have shape (V, 3), got {v.shape}")
    if f_raw.ndim != 2 or f_raw.shape[1] != 3:
        raise MeshShapeError(f"faces must have shape (F, 3) (triangles), got {f_raw.shape}")
    if not np.issubdtype(f_raw.dtype, np.integer):
        if not np.issubdtype(f_raw.dtype, np.number):
            raise MeshShapeError(f"face indices must be integers, got dtype {f_raw.dtype}")
        ff = f_raw.astype(np.float64)
        if not np.all(np.isfinite(ff)) or np.any(ff != np.round(ff)):
            raise FaceIndexError("face indices must be whole numbers")
    f = f_raw.astype(np.int64)
    if f.shape[0] > max_faces:
        raise TooManyFacesError(f"mesh has {f.shape[0]} faces, more than max_faces={max_faces}")
    if v.shape[0] > max_vertices:
        raise TooManyVerticesError(f"mesh has {v.shape[0]} vertices, more than max_vertices={max_vertices}")
    bad_v = ~np.all(np.isfinite(v), axis=1)
    if bad_v.any():
        first = int(np.flatnonzero(bad_v)[0])
        raise NonFiniteVertexError(
            f"{int(bad_v.sum())} vertices have NaN or infinite coordinates "
            f"(first: vertex {first} = {v[first].tolist()})"
        )
    bad_f = np.any((f < 0) | (f >= v.shape[0]), axis=1)
    if bad_f.any():
        first = int(np.flatnonzero(bad_f)[0])
        raise FaceIndexError(
            f"{int(bad_f.sum())} faces index vertices outside 0..{v.shape[0] - 1} "
            f"(first: face {first} = {f[first].tolist()})"
        )
    used = v[np.unique(f)]
    reach = float(np.abs(used).max())
    if reach > bound:
        raise OutOfBoundsError(f"vertex coordinates reach {reach:.3g} m, beyond workspace_bound_m={bound:g} "
                               "(object frame, metres; wrong units?)")
    extent = float((used.max(axis=0) - used.min(axis=0)).max())
    if extent < MIN_EXTENT:
        raise OutOfBoundsError(f"the mesh is {extent:.3g} m across, under {MIN_EXTENT * 1000:g} mm: not in metres?")
    tri = v[f]
    areas = 0.5 * np.linalg.norm(cross3(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    keep = (areas > DEGENERATE_AREA) & ~repeated
    if not keep.any():
        raise EmptyMeshError(f"all {f.shape[0]} faces are degenerate (zero area)")
    v.setflags(write=False)
    fk = np.ascontiguousarray(f[keep])
    fk.setflags(write=False)
    return TriangleMesh(v, fk, int((~keep).sum()))


SELF_CONTAINED = (".obj", ".stl", ".ply", ".off", ".glb")  # mesh files whose geometry is all in the file


@lru_cache(maxsize=1)
def _trimesh_version() -> str:
    """trimesh's version, from its metadata (importing it costs 0.3 s)."""
    import importlib.metadata

    try:
        return importlib.metadata.version("trimesh")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def trimesh_arrays(parts: tuple, make: Callable[[], object], store: RecordStore | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The vertices (V, 3) and faces (F, 3) of the trimesh object ``make()`` reads or builds, once per ``parts``
    (a mesh file's suffix and bytes, a primitive's parameters) and trimesh version in the persistent ``store``
    (None: always made). Why: a restart on the default scene read its nine meshes in 0.5 s, 0.3 s of it
    importing trimesh; the stored arrays are the very ones trimesh gave, so the meshes are the same bits."""
    key = None if store is None else digest("trimesh arrays", _trimesh_version(), *parts)
    hit = None if key is None else store.get(key)
    if hit is not None and hit.keys() >= {"vertices", "faces"}:
        return hit["vertices"], hit["faces"]
    made = make()
    vertices, faces = np.asarray(made.vertices), np.asarray(made.faces)
    if key is not None:
        store.put(key, "trimesh_arrays", {"vertices": vertices, "faces": faces})
    return vertices, faces


def load_mesh(path: str | Path, max_faces: int = DEFAULT_MAX_FACES, scale: float = 1.0,
              store: RecordStore | None = None) -> TriangleMesh:
    """Read a mesh file (OBJ, STL, PLY, ...) without any trimesh repair, then validate it; ``store``: where what
    trimesh read of a self-contained file's content is kept (``trimesh_arrays``)."""
    p = Path(path)
    if not p.is_file():
        raise EmptyMeshError(f"mesh file not found: {p}")

    def read() -> object:
        import trimesh

        return trimesh.load(str(p), force="mesh", process=False)

    suffix = p.suffix.lower()
    cached = store if suffix in SELF_CONTAINED else None
    vertices, faces = trimesh_arrays(("file", suffix, p.read_bytes() if cached is not None else b""), read, cached)
    return mesh_from_arrays(vertices * scale, faces, max_faces)


def outward(mesh: TriangleMesh) -> tuple[TriangleMesh, float]:
    """A closed mesh wound inward everywhere (negative enclosed volume), flipped; and the volume it had (m^3,
    negative when flipped). Open meshes (a table top, a bowl) are returned as they are: their winding cannot be
    judged from a volume."""
    f = mesh.faces
    if not mesh.is_closed:
        return mesh, 0.0
    t = mesh.triangles - mesh.vertices[np.unique(f)].mean(axis=0)
    volume = float(np.einsum("ij,ij->i", t[:, 0], cross3(t[:, 1], t[:, 2])).sum() / 6.0)
    if volume >= 0.0:
        return mesh, volume
    flipped = np.ascontiguousarray(f[:, ::-1])
    flipped.setflags(write=False)
    return TriangleMesh(mesh.vertices, flipped, mesh.dropped_degenerate), volume
