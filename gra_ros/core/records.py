"""What the persistent cache holds, as named arrays: clustering results, self-pruned regions, Alg. 2 solutions.

Each record is keyed by everything it depends on (``store.digest``); all but ``pruned`` are pose-independent:
- ``surfaces``: a mesh's SurfaceSet (clustering, Sec. IV-A) for one contact radius, line radius and parameters.
  Triangles are not stored: they are the mesh's own (``mesh.triangles[face_indices]``), bit for bit.
- ``self_pruned``: per surface, its region minus what its own mesh covers within the contact width (Alg. 1 on
  the object alone), and that region opened by the surface's footprint.
- ``pruned``: an object's pruned surfaces (Alg. 1) in one placement, keyed by its pose and its neighbours' meshes
  and poses: the one pose-dependent record, which a restart of the same scene reads instead of pruning again.
- ``solve``: an object's Alg. 2 solution (``constraints.PortableSolve``) for one end-effector, keyed by the
  pruned regions it was computed from (their WKB), so it applies to any scene where the object's surfaces are
  cut exactly the same way, such as the same scene after a restart.
- ``mesh_solve``: a mesh's MATCH hits and the Alg. 2 solutions of its assignments on uncut surfaces
  (``constraints.PortableMeshSolve``) for one end-effector: any placement of the mesh, in any scene, solves only
  the assignments its neighbours cut.
Geometries are stored as WKB (exact doubles), so a restored region is the region that was computed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Sequence

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from .constraints import (
    ConstraintParameters,
    MatchHits,
    MeshSolve,
    PortableMeshSolve,
    PortableSolve,
    export_mesh_solve,
    import_mesh_solve,
    signatures,
)
from .mcg import EndEffector
from .mesh import TriangleMesh
from .planar import PlaneFrame
from .pruning import (
    PrunedSurface,
    neighbours,
    prune_object,
    pruned_surface,
    restore_self_pruned,
    self_opened_region,
    self_pruned_state,
)
from .scene import SceneObject
from .store import RecordStore, digest
from .surfaces import Surface, SurfaceSet
from .transforms import RigidTransform

if TYPE_CHECKING:  # clustering stores its results through this module
    from .clustering import ClusteringParameters


def _geometries(geoms: Sequence[BaseGeometry | None]) -> dict[str, np.ndarray]:
    """Geometries (None allowed) as arrays: their WKB in one byte buffer with (N + 1,) offsets, whether each is
    present, and each one's precision grid (0 for floating; the fallback overlays of ``planar`` leave a 1 nm grid
    on their results, which GEOS then uses for every operation on them; WKB does not carry it)."""
    blobs = [b"" if g is None else shapely.to_wkb(g) for g in geoms]
    sizes = np.array([len(b) for b in blobs], dtype=np.int64)
    return {"wkb": np.frombuffer(b"".join(blobs), dtype=np.uint8), "offsets": np.concatenate([[0], np.cumsum(sizes)]),
            "present": np.array([g is not None for g in geoms], dtype=bool),
            "grid": np.array([0.0 if g is None else float(shapely.get_precision(g)) for g in geoms])}


def _restore_geometries(arrays: dict[str, np.ndarray], prefix: str) -> list[BaseGeometry | None]:
    """The geometries of ``_geometries``: the same coordinates (exact doubles) on the same precision grid."""
    buf = arrays[f"{prefix}wkb"].tobytes()
    offsets, present, grid = arrays[f"{prefix}offsets"], arrays[f"{prefix}present"], arrays[f"{prefix}grid"]
    out: list[BaseGeometry | None] = []
    for i in range(len(present)):
        g = shapely.from_wkb(buf[offsets[i]:offsets[i + 1]]) if present[i] else None
        if g is not None and grid[i] > 0.0:
            g = _on_grid(g, float(grid[i]))
        out.append(g)
    return out


def _on_grid(g: BaseGeometry, grid: float) -> BaseGeometry:
    """``g`` with the precision grid ``grid``; its coordinates are on it already, so pointwise keeps them. GEOS
    turns an empty polygon into an empty ring there, so an empty polygon is made as GEOS makes one on a grid."""
    if g.is_empty and g.geom_type == "Polygon":
        return shapely.set_precision(shapely.box(0.0, 0.0, 1.0, 1.0), grid).buffer(-1.0)
    return shapely.set_precision(g, grid, mode="pointwise")


def _prefixed(prefix: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    return {prefix + k: v for k, v in arrays.items()}


# -- clustering ------------------------------------------------------------------------------------------------

def surfaces_key(mesh_hash: str, contact_radius: float, params: ClusteringParameters,
                 line_radius: float | None) -> str:
    return digest("surfaces", mesh_hash, round(contact_radius, 9), params,
                  None if line_radius is None else round(line_radius, 9))


def encode_surfaces(surface_set: SurfaceSet) -> dict[str, np.ndarray]:
    s = surface_set.surfaces
    return {
        "mesh_hash": np.array(surface_set.mesh_hash), "contact_radius": np.array(surface_set.contact_radius),
        "labels": surface_set.labels, "candidate_count": np.array(surface_set.candidate_count),
        "final_epsilon": np.array(surface_set.final_epsilon), "rounds": np.array(surface_set.rounds),
        "time_s": np.array(surface_set.time_s),
        "face_offsets": np.concatenate([[0], np.cumsum([len(x.face_indices) for x in s])]).astype(np.int64),
        "faces": np.concatenate([x.face_indices for x in s]) if s else np.empty(0, dtype=np.int64),
        "normal": np.array([x.normal for x in s]).reshape(-1, 3),
        "origin": np.array([x.frame.origin for x in s]).reshape(-1, 3),
        "axes": np.array([x.frame.axes for x in s]).reshape(-1, 3, 3),
        "area": np.array([x.area for x in s]), "epsilon": np.array([x.epsilon for x in s]),
        "footprint": np.array([x.footprint for x in s]), "spread": np.array([x.spread for x in s]),
        **_prefixed("region_", _geometries([x.region for x in s])),
    }


def decode_surfaces(arrays: dict[str, np.ndarray], mesh: TriangleMesh) -> SurfaceSet:
    """The SurfaceSet of ``encode_surfaces``, on ``mesh`` (whose content it was computed for)."""
    if str(arrays["mesh_hash"]) != mesh.content_hash:
        raise ValueError("surfaces of another mesh")
    regions = _restore_geometries(arrays, "region_")
    offsets = arrays["face_offsets"]
    surfaces = []
    for i, region in enumerate(regions):
        face_idx = arrays["faces"][offsets[i]:offsets[i + 1]]
        frame = PlaneFrame(arrays["origin"][i], arrays["axes"][i])
        tris = mesh.triangles[face_idx]
        tris.setflags(write=False)
        surfaces.append(Surface(i, face_idx, arrays["normal"][i], frame, region, float(arrays["area"][i]),
                                float(arrays["epsilon"][i]), tris, frame.to_local(tris)[:, :, :2],
                                float(arrays["footprint"][i]), float(arrays["spread"][i])))
    labels = arrays["labels"]
    labels.setflags(write=False)
    return SurfaceSet(mesh.content_hash, float(arrays["contact_radius"]), tuple(surfaces), labels,
                      int(arrays["candidate_count"]), float(arrays["final_epsilon"]), int(arrays["rounds"]),
                      float(arrays["time_s"]))


# -- self-pruning ----------------------------------------------------------------------------------------------

def self_pruned_key(surfaces_key_: str, contact_width: float, tolerance: float) -> str:
    return digest("self_pruned", surfaces_key_, round(contact_width, 9), round(tolerance, 9))


def encode_self_pruned(surface_set: SurfaceSet, contact_width: float, tolerance: float) -> dict[str, np.ndarray] | None:
    """The surfaces' self-pruned regions (and their openings, where computed); None until all are computed."""
    states = [self_pruned_state(s, contact_width, tolerance) for s in surface_set.surfaces]
    if any(region is None for region, _ in states):
        return None
    return {"count": np.array(len(states)), **_prefixed("region_", _geometries([r for r, _ in states])),
            **_prefixed("opened_", _geometries([o for _, o in states]))}


def self_openings(surface_set: SurfaceSet, contact_width: float, tolerance: float) -> int:
    """How many of the set's self-pruned regions have their opening computed (in memory)."""
    return sum(self_pruned_state(s, contact_width, tolerance)[1] is not None for s in surface_set.surfaces)


def decode_self_pruned(arrays: dict[str, np.ndarray], surface_set: SurfaceSet, contact_width: float,
                       tolerance: float) -> None:
    """Put the stored self-pruned regions into the surfaces' memos (``pruning`` then finds them computed)."""
    if int(arrays["count"]) != len(surface_set.surfaces):
        raise ValueError("self-pruned regions of another surface set")
    regions, opened = _restore_geometries(arrays, "region_"), _restore_geometries(arrays, "opened_")
    for s, region, open_ in zip(surface_set.surfaces, regions, opened, strict=True):
        restore_self_pruned(s, contact_width, tolerance, region, open_)


def load_self_pruned(store: RecordStore, surfaces_key_: str, surface_set: SurfaceSet, contact_width: float,
                     tolerance: float) -> bool:
    """Restore the set's self-pruned regions from ``store`` unless they are in memory already; False when the store
    has none (a damaged or foreign record is dropped there, reported, and counts as none)."""
    if not surface_set.surfaces or self_pruned_state(surface_set.surfaces[-1], contact_width, tolerance)[0] is not None:
        return True
    key = self_pruned_key(surfaces_key_, contact_width, tolerance)
    arrays = store.get(key)
    if arrays is None:
        return False
    try:
        decode_self_pruned(arrays, surface_set, contact_width, tolerance)
        return True
    except Exception as exc:  # damaged or foreign: recomputed
        store.drop(key, f"{type(exc).__name__}: {exc}")
        return False


# -- pruned surfaces (sent to a worker process) ------------------------------------------------------------------

def encode_cuts(pruned: Sequence[PrunedSurface]) -> dict[str, np.ndarray]:
    """Which surfaces of a set survived pruning, with their regions and removed areas (the rest follows from the
    surfaces and the object's pose)."""
    return {"index": np.array([p.surface.index for p in pruned], dtype=np.int64),
            "removed": np.array([p.removed_area for p in pruned], dtype=np.float64),
            **_prefixed("region_", _geometries([p.region for p in pruned]))}


def decode_cuts(arrays: dict[str, np.ndarray], surface_set: SurfaceSet, object_id: str,
                pose: RigidTransform) -> tuple[PrunedSurface, ...]:
    """The pruned surfaces of ``encode_cuts``, as ``pruning.prune_object`` made them (the same bytes)."""
    regions = _restore_geometries(arrays, "region_")
    return tuple(pruned_surface(object_id, surface_set.surfaces[int(i)], pose, region, float(removed))
                 for i, removed, region in zip(arrays["index"], arrays["removed"], regions, strict=True))


# -- pruned surfaces of one placement (the same scene after a restart) --------------------------------------------

def pruned_key(surfaces_key_: str, target: SceneObject, near: Sequence[SceneObject], contact_width: float,
               tolerance: float) -> str:
    """Key of ``target``'s pruning (Alg. 1) in one placement: its surfaces and pose, and the mesh and pose of every
    neighbour that can cut them (``pruning.neighbours``, in scene order), bit for bit."""
    placements = b"".join(o.mesh.content_hash.encode() + _pose_bytes(o.pose) for o in near)
    return digest("pruned", surfaces_key_, round(contact_width, 9), round(tolerance, 9), _pose_bytes(target.pose),
                  placements)


def _pose_bytes(pose: RigidTransform) -> bytes:
    return np.ascontiguousarray(pose.matrix, dtype=np.float64).tobytes()


def encode_pruned(pruned: Sequence[PrunedSurface]) -> dict[str, np.ndarray]:
    """``encode_cuts``, which surfaces no neighbour reached and the surfaces' scene bounds (exact: this pose's).
    Uncut regions (the self-pruned openings) are not stored: restored, they are the very region objects the
    surfaces hold, as ``prune_object`` gives them."""
    return {"index": np.array([p.surface.index for p in pruned], dtype=np.int64),
            "removed": np.array([p.removed_area for p in pruned], dtype=np.float64),
            "uncut": np.array([p.uncut for p in pruned], dtype=bool),
            "bounds": np.array([p.world_bounds for p in pruned], dtype=np.float64).reshape(-1, 2, 3),
            **_prefixed("region_", _geometries([None if p.uncut else p.region for p in pruned]))}


def decode_pruned(arrays: dict[str, np.ndarray], surface_set: SurfaceSet, target: SceneObject,
                  contact_width: float, tolerance: float) -> tuple[PrunedSurface, ...]:
    """The pruned surfaces of ``encode_pruned``, as ``pruning.prune_object`` made them (the same bytes)."""
    regions = _restore_geometries(arrays, "region_")
    out = []
    for i, removed, uncut, bounds, region in zip(arrays["index"], arrays["removed"], arrays["uncut"], arrays["bounds"],
                                                 regions, strict=True):
        s = surface_set.surfaces[int(i)]
        if uncut:
            region = self_opened_region(s, target.mesh, contact_width, tolerance)
        elif region is None:
            raise ValueError(f"surface {int(i)} was cut but its region is missing")
        out.append(pruned_surface(target.id, s, target.pose, region, float(removed), bounds, uncut=bool(uncut)))
    return tuple(out)


def prune_stored(store: RecordStore | None, surfaces_key_: str, target: SceneObject, surface_set: SurfaceSet,
                 scene_objects: Sequence[SceneObject], contact_width: float,
                 tolerance: float) -> tuple[PrunedSurface, ...]:
    """``pruning.prune_object``, read from ``store`` when it holds this exact placement (a restart of the same
    scene), else computed and stored there. A damaged or foreign record is dropped, reported and recomputed."""
    if store is None or not surface_set.surfaces:
        return prune_object(target, surface_set, scene_objects, contact_width, tolerance)
    key = pruned_key(surfaces_key_, target, neighbours(target, scene_objects, contact_width), contact_width,
                     tolerance)
    arrays = store.get(key)
    if arrays is not None:
        try:
            return decode_pruned(arrays, surface_set, target, contact_width, tolerance)
        except Exception as exc:  # damaged or foreign: pruned again
            store.drop(key, f"{type(exc).__name__}: {exc}")
    pruned = prune_object(target, surface_set, scene_objects, contact_width, tolerance)
    store.put(key, "pruned", encode_pruned(pruned))
    return pruned


# -- constraint satisfaction -----------------------------------------------------------------------------------

def effector_signature(effector: EndEffector) -> tuple:
    """What Alg. 2 and pruning use of an end-effector (not its name, collision model or source file)."""
    return (effector.contact_radius, effector.contact_width, effector.normal_tolerance, effector.line_contact_radius,
            tuple(signatures(effector)))


def solve_key(surfaces_key_: str, pruned: Sequence[PrunedSurface], effector: EndEffector,
              params: ConstraintParameters) -> str:
    """Key of an object's Alg. 2 solution: its surfaces, exactly how pruning cut them, the MCGs, the parameters."""
    cuts = tuple((p.surface.index, shapely.to_wkb(p.region)) for p in pruned)
    return digest("solve", surfaces_key_, effector_signature(effector), params, repr(cuts).encode())


def encode_solve(portable: PortableSolve) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {"signatures": np.array([c[0] for c in portable.candidates], dtype=np.int64)}
    for n, (_, mapping, rotation, angles, error, order) in enumerate(portable.candidates):
        out |= {f"c{n}_mapping": mapping, f"c{n}_rotation": rotation, f"c{n}_angles": angles,
                f"c{n}_error": error, f"c{n}_order": order}
    maps = portable.mappings
    out |= _mapping_columns([m[0] for m in maps], [m[1] for m in maps], [m[2] for m in maps])
    clipped = portable.clipped
    out |= _clip_columns(clipped)
    out["clip_triangles"] = np.concatenate([c[2] for c in clipped]) if clipped else np.empty((0, 3, 3))
    return out


def _mapping_columns(signature: Sequence[int], surfaces: Sequence[tuple[int, ...]],
                     regions: Sequence[tuple[BaseGeometry, ...] | None]) -> dict[str, np.ndarray]:
    """A solution's assignments as columns: each one's signature index, its surfaces (flat, with offsets),
    whether it was solved and its regions (flat, in order)."""
    return {"map_signature": np.array(signature, dtype=np.int64),
            "map_offsets": np.concatenate([[0], np.cumsum([len(m) for m in surfaces])]).astype(np.int64),
            "map_surfaces": np.array([s for m in surfaces for s in m], dtype=np.int64),
            "map_solved": np.array([r is not None for r in regions], dtype=bool),
            **_prefixed("regions_", _geometries([g for r in regions for g in (r or ())]))}


def _clip_columns(clipped: Sequence[tuple[int, int, np.ndarray, float, BaseGeometry]]) -> dict[str, np.ndarray]:
    """Clipped subsurfaces as columns, all but their triangles: the assignment and contact each belongs to, its
    area, its triangle count (as offsets) and its contact region."""
    return {"clip_at": np.array([c[0] for c in clipped], dtype=np.int64).reshape(-1),
            "clip_contact": np.array([c[1] for c in clipped], dtype=np.int64).reshape(-1),
            "clip_area": np.array([c[3] for c in clipped], dtype=np.float64).reshape(-1),
            "clip_offsets": np.concatenate([[0], np.cumsum([len(c[2]) for c in clipped])]).astype(np.int64),
            **_prefixed("contact_", _geometries([c[4] for c in clipped]))}


def decode_solve(arrays: dict[str, np.ndarray]) -> PortableSolve:
    candidates = tuple(
        (int(index), arrays[f"c{n}_mapping"], arrays[f"c{n}_rotation"], arrays[f"c{n}_angles"],
         arrays[f"c{n}_error"], arrays[f"c{n}_order"]) for n, index in enumerate(arrays["signatures"]))
    regions = iter(_restore_geometries(arrays, "regions_"))
    offsets = arrays["map_offsets"]
    mappings = []
    for i, sig in enumerate(arrays["map_signature"]):
        mapping = tuple(int(s) for s in arrays["map_surfaces"][offsets[i]:offsets[i + 1]])
        solved = tuple(next(regions) for _ in mapping) if arrays["map_solved"][i] else None
        mappings.append((int(sig), mapping, solved))
    contact_regions = _restore_geometries(arrays, "contact_")
    tri_offsets = arrays["clip_offsets"]
    clipped = tuple(
        (int(arrays["clip_at"][i]), int(arrays["clip_contact"][i]),
         arrays["clip_triangles"][tri_offsets[i]:tri_offsets[i + 1]], float(arrays["clip_area"][i]), contact)
        for i, contact in enumerate(contact_regions))
    return PortableSolve(candidates=candidates, mappings=tuple(mappings), clipped=clipped)


# -- a mesh's own Alg. 2 (MATCH, assignments on uncut surfaces) ---------------------------------------------------

def mesh_solve_key(surfaces_key_: str, effector: EndEffector, params: ConstraintParameters,
                   tolerance: float) -> str:
    """Key of a mesh's ``mesh_solve`` record: its surfaces, the MCGs and contact widths, the parameters, and the
    pruning tolerance (with the contact width, it makes the uncut regions the entries are keyed by)."""
    return digest("mesh_solve", surfaces_key_, effector_signature(effector), params, round(tolerance, 9))


def uncut_regions(surface_set: SurfaceSet, mesh: TriangleMesh, contact_width: float,
                  tolerance: float) -> list[BaseGeometry | None]:
    """Per surface of the set, the region pruning gives it where no neighbour reaches (its self-pruned region
    opened), the very object it holds; None where nothing of it is left (no assignment uses it)."""
    out = []
    for s in surface_set.surfaces:
        region = self_opened_region(s, mesh, contact_width, tolerance)
        out.append(None if region.is_empty or region.area <= 0 else region)
    return out


def _as_rows_of(local: np.ndarray, triangles: np.ndarray, index: dict[bytes, int]) -> np.ndarray:
    """(K,) per clipped triangle the row of ``triangles`` (its surface's, object frame) with exactly its bytes,
    -1 for a piece of one (``index``: those rows by their bytes, filled on first use): a region's clipped
    triangles are mostly its surface's whole ones, which the record then holds as indices, not 72 bytes each."""
    if not index:
        index.update((row.tobytes(), n) for n, row in enumerate(np.ascontiguousarray(triangles, dtype=np.float64)))
    rows = np.ascontiguousarray(local, dtype=np.float64)
    return np.array([index.get(row.tobytes(), -1) for row in rows], dtype=np.int64)


def encode_mesh_solve(portable: PortableMeshSolve, surfaces: Sequence[Surface]) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {"signatures": np.array([h[0] for h in portable.hits], dtype=np.int64)}
    for n, (_, hits) in enumerate(portable.hits):
        out |= {f"h{n}_{name}": np.asarray(value) for name, value in hits._asdict().items()}
    maps = portable.mappings
    out |= _mapping_columns([m[0] for m in maps], [m[1] for m in maps], [m[3] for m in maps])
    out["map_sample_offsets"] = np.concatenate([[0], np.cumsum([len(m[2]) for m in maps])]).astype(np.int64)
    out["map_samples"] = np.concatenate([m[2] for m in maps]) if maps else np.empty((0, 4), dtype=np.int64)
    clipped = portable.clipped
    out |= _clip_columns(clipped)
    indices: dict[int, dict[bytes, int]] = {}  # per surface, its triangles by their bytes
    rows = [_as_rows_of(local, surfaces[maps[at][1][ci]].triangles, indices.setdefault(maps[at][1][ci], {}))
            for at, ci, local, _, _ in clipped]
    out["clip_rows"] = np.concatenate(rows) if rows else np.empty(0, dtype=np.int64)
    pieces = [local[r < 0] for (_, _, local, _, _), r in zip(clipped, rows, strict=True)]
    out["clip_pieces"] = np.concatenate(pieces) if pieces else np.empty((0, 3, 3))
    return out


def decode_mesh_solve(arrays: dict[str, np.ndarray], surfaces: Sequence[Surface]) -> PortableMeshSolve:
    hits = tuple((int(index), MatchHits(**{name: arrays[f"h{n}_{name}"] for name in MatchHits._fields}))
                 for n, index in enumerate(arrays["signatures"]))
    regions = iter(_restore_geometries(arrays, "regions_"))
    offsets, sample_offsets = arrays["map_offsets"], arrays["map_sample_offsets"]
    mappings = []
    for i, sig in enumerate(arrays["map_signature"]):
        indices = tuple(int(s) for s in arrays["map_surfaces"][offsets[i]:offsets[i + 1]])
        samples = arrays["map_samples"][sample_offsets[i]:sample_offsets[i + 1]]
        solved = tuple(next(regions) for _ in indices) if arrays["map_solved"][i] else None
        mappings.append((int(sig), indices, samples, solved))
    contact_regions = _restore_geometries(arrays, "contact_")
    tri_offsets, all_rows, pieces = arrays["clip_offsets"], arrays["clip_rows"], arrays["clip_pieces"]
    clipped, next_piece = [], 0
    for i, contact in enumerate(contact_regions):
        at, ci = int(arrays["clip_at"][i]), int(arrays["clip_contact"][i])
        rows = all_rows[tri_offsets[i]:tri_offsets[i + 1]]
        whole = rows >= 0
        local = np.empty((len(rows), 3, 3))
        local[whole] = surfaces[mappings[at][1][ci]].triangles[rows[whole]]
        local[~whole] = pieces[next_piece:next_piece + int((~whole).sum())]
        next_piece += int((~whole).sum())
        clipped.append((at, ci, local, float(arrays["clip_area"][i]), contact))
    return PortableMeshSolve(hits=hits, mappings=tuple(mappings), clipped=tuple(clipped))


def load_mesh_solve(store: RecordStore, key: str, solve: MeshSolve, surface_set: SurfaceSet, mesh: TriangleMesh,
                    effector: EndEffector, tolerance: float) -> int:
    """Put the stored ``mesh_solve`` record into ``solve`` (the set's, for ``effector``), once per set in memory
    (``solve.persisted`` then holds the size it had after the read); how many assignments it added (0: none
    stored, or read before). A damaged or foreign record is dropped, reported, and counts as none."""
    if key in solve.persisted:
        return 0
    arrays = store.get(key)
    added = 0
    if arrays is not None:
        try:
            uncut = uncut_regions(surface_set, mesh, effector.contact_width, tolerance)
            added = import_mesh_solve(decode_mesh_solve(arrays, surface_set.surfaces), solve, surface_set.surfaces,
                                      uncut, effector)
        except Exception as exc:  # damaged or foreign: solved again
            store.drop(key, f"{type(exc).__name__}: {exc}")
    solve.persisted[key] = solve.size
    return added


def mesh_solve_record(solve: MeshSolve, surface_set: SurfaceSet, mesh: TriangleMesh, effector: EndEffector,
                      tolerance: float) -> dict[str, np.ndarray]:
    """``solve``'s entries for ``effector`` as a ``mesh_solve`` record."""
    uncut = uncut_regions(surface_set, mesh, effector.contact_width, tolerance)
    return encode_mesh_solve(export_mesh_solve(solve, surface_set.surfaces, uncut, effector), surface_set.surfaces)


def save_mesh_solve(store: RecordStore, key: str, solve: MeshSolve, surface_set: SurfaceSet, mesh: TriangleMesh,
                    effector: EndEffector, tolerance: float) -> None:
    """Store ``solve``'s entries for ``effector`` under ``key``."""
    store.put(key, "mesh_solve", mesh_solve_record(solve, surface_set, mesh, effector, tolerance))
