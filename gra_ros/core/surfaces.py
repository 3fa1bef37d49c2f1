"""Surfaces (clusters of one mesh, object frame) and graspable subsurfaces (results, scene frame)."""

from __future__ import annotations

import threading
from dataclasses import dataclass, field, fields
from functools import cached_property

import numpy as np
from shapely.geometry.base import BaseGeometry

from .planar import PlaneFrame, triangle_areas
from .transforms import RigidTransform


@dataclass(frozen=True, eq=False)
class Surface:
    """A cluster of triangles of one mesh with similar normals (paper Sec. IV-A), in the object frame.

    ``region`` is the union of its triangles projected into ``frame`` (2-D); ``footprint`` is the radius of the
    contact disk that fits on it: the end-effector's r, or its smaller line-contact footprint on a surface too
    narrow or too curved for r (a pad touching a handle along a strip).
    """

    index: int
    face_indices: np.ndarray
    normal: np.ndarray
    frame: PlaneFrame
    region: BaseGeometry
    area: float
    epsilon: float
    triangles: np.ndarray  # (T, 3, 3) object frame
    tri2d: np.ndarray  # (T, 3, 2) in frame
    footprint: float  # m: radius of the contact disk this surface holds (the area contact r, or a line's)
    spread: float = 0.0  # rad: on a line-contact surface, how far its normals turn from ``normal`` (else 0)
    # pose-independent results derived from the surface and its own mesh (see pruning.self_pruned_region)
    memo: dict = field(default_factory=dict, init=False, repr=False)
    memo_lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __reduce__(self):
        """Pickled (to an answer process) as its fields only: memos and caches are rebuilt where they are needed."""
        return (Surface, (self.index, self.face_indices, self.normal, self.frame, self.region, self.area, self.epsilon,
                          self.triangles, self.tri2d, self.footprint, self.spread))

    @property
    def curved(self) -> bool:
        """A curved line-contact strip: no plane to sweep onto; a pad meets it where the local normal opposes it."""
        return self.spread > 0.0

    @cached_property
    def deviation(self) -> float:
        """m: how far the surface's triangles leave its plane (0 for a flat face; a curved strip's sagitta)."""
        return float(np.abs(self.frame.to_local(self.triangles)[:, :, 2]).max(initial=0.0))

    @cached_property
    def reach(self) -> BaseGeometry:
        """The region grown by 10 um: pieces that touch the region's boundary (neighbours share its edges) test
        as touching it whatever rounding noise the scene's pose adds."""
        import shapely

        grown = self.region.buffer(1e-5, quad_segs=2)
        shapely.prepare(grown)
        return grown

    @cached_property
    def prepared_region(self) -> BaseGeometry:
        """A prepared copy of the region for predicates (the region itself is shared and left as it is)."""
        import shapely

        copy = shapely.from_wkb(shapely.to_wkb(self.region))
        shapely.prepare(copy)
        return copy

    @cached_property
    def centroid_tree(self):
        """A KD-tree (scipy cKDTree) over the 2-D triangles' centroids, built once: every display triangulation of
        a region on this surface looks up the triangles under its vertices (``planar.display_triangles``)."""
        from scipy.spatial import cKDTree

        return cKDTree(self.tri2d.mean(axis=1))

    @cached_property
    def polygons(self) -> np.ndarray:
        """The 2-D triangles as shapely polygons, built once (every assignment that uses the surface clips them)."""
        import shapely

        return shapely.polygons(np.ascontiguousarray(self.tri2d))


@dataclass(frozen=True, eq=False)
class SurfaceSet:
    """All surfaces of one mesh for one contact radius, plus what clustering did (for reports and tests)."""

    mesh_hash: str
    contact_radius: float
    surfaces: tuple[Surface, ...]
    labels: np.ndarray  # (F,) surface index of each face, -1 for faces in no surface
    candidate_count: int  # clusters before narrow-strip / small-area removal
    final_epsilon: float  # rad
    rounds: int
    time_s: float
    # pose-independent results derived from the whole set (see constraints.mesh_solve)
    memo: dict = field(default_factory=dict, init=False, repr=False)
    memo_lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __reduce__(self):
        """Pickled as its fields only, as ``Surface`` is: memos are rebuilt where they are needed."""
        return (SurfaceSet, (self.mesh_hash, self.contact_radius, self.surfaces, self.labels, self.candidate_count,
                             self.final_epsilon, self.rounds, self.time_s))


@dataclass(frozen=True, eq=False, kw_only=True)
class GraspableSubsurface:
    """Where one contact of one grasp mode can be placed, for one contact->surface assignment (scene frame)."""

    object_id: str
    end_effector: str
    grasp_mode: str
    contact_index: int
    assignment_id: int
    surface_index: int
    normal: np.ndarray  # unit, scene frame
    area: float  # m^2 of ``triangles``
    triangles: np.ndarray  # (K, 3, 3) scene frame, on the object's mesh
    region: BaseGeometry  # 2-D, in ``frame``
    frame: PlaneFrame  # the parent surface's plane frame, scene frame
    contact_region: BaseGeometry  # 2-D: where the contact centre may go (region eroded by the contact radius)
    surface: Surface | None = None  # the parent surface (object frame)
    frame_triangles: np.ndarray | None = None  # the parent surface's triangles in the scene frame

    @cached_property
    def face_areas(self) -> np.ndarray:
        """(K,) m^2 of each of ``triangles``, once per subsurface (grasp sampling draws points by it)."""
        return read_only(triangle_areas(self.triangles))

    @cached_property
    def area_cdf(self) -> np.ndarray:
        """(K,) the cumulative share of ``face_areas``, normalised as ``Generator.choice`` normalises its ``p``:
        grasp sampling draws a triangle with ``draw_index`` (the same index and random stream), once per point."""
        return read_only(cumulative_shares(self.face_areas))

    def moved(self, motion: RigidTransform, cache: dict[int, object] | None = None,
              object_id: str | None = None) -> GraspableSubsurface:
        """The same subsurface after its object moved rigidly by ``motion`` (scene frame): 2-D regions are in the
        surface's own plane frame, which moves with the object, so only the 3-D parts change. ``cache``: what was
        already moved, by id (subsurfaces of one surface share their parent's frame and triangles), for one
        motion. ``object_id``: the object it now belongs to (another instance of the mesh), if not its own."""
        cache = {} if cache is None else cache

        def move(a: np.ndarray) -> np.ndarray:
            out = cache.get(id(a))
            if out is None:
                out = cache[id(a)] = read_only(motion.apply(a))
            return out

        frame = cache.get(id(self.frame))
        if frame is None:
            frame = cache[id(self.frame)] = self.frame.transformed(motion)
        return self._with(
            normal=motion.apply_vectors(self.normal), triangles=move(self.triangles), frame=frame,
            frame_triangles=None if self.frame_triangles is None else move(self.frame_triangles),
            object_id=self.object_id if object_id is None else object_id,
        )

    def _with(self, **changes) -> GraspableSubsurface:
        """``dataclasses.replace(self, **changes)`` without running ``__init__`` (its frozen field-by-field set
        was half of a moved subsurface's cost: an object of a known mesh joining moves ~800 of them). Only the
        fields are copied, so no cached derived value (``face_areas``) carries over."""
        state = {name: self.__dict__[name] for name in _SUBSURFACE_FIELDS}
        state.update(changes)
        out = object.__new__(GraspableSubsurface)
        out.__dict__.update(state)
        return out


_SUBSURFACE_FIELDS = tuple(f.name for f in fields(GraspableSubsurface))


def cumulative_shares(weights: np.ndarray) -> np.ndarray:
    """The cdf ``Generator.choice(len(weights), p=weights / weights.sum())`` searches, built as it builds it."""
    cdf = (weights / weights.sum()).cumsum()
    cdf /= cdf[-1]
    return cdf


def draw_index(rng: np.random.Generator, cdf: np.ndarray) -> int:
    """``rng.choice(len(cdf), p=...)`` for the ``cumulative_shares`` ``cdf``: the same index from the same draw,
    without its checks of ``p`` (tens of microseconds, paid once per sampled point)."""
    return int(cdf.searchsorted(rng.random(), side="right"))


def read_only(a: np.ndarray) -> np.ndarray:
    """``a``, made read-only (shared between threads and cached results)."""
    a.setflags(write=False)
    return a
