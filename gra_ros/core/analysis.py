"""One entry point: scene snapshot + end-effectors + parameters -> immutable GRA results (paper Sec. IV).

``analyze`` clusters every non-obstacle object (cached by mesh content), prunes the surfaces of the target
objects against their neighbourhood (Alg. 1) and runs constraint satisfaction (Alg. 2) per end-effector.
Given the previous result it recomputes only the objects whose neighbourhood changed: a moved object and
the objects whose (contact-width-grown) bounds touch its old or new place. Of those, an object whose pruned
surfaces come out the same as before (in its own frame: an object slid across a table, a neighbour the move
did not reach) keeps its previous constraint-satisfaction result, moved rigidly with the object: Alg. 2 depends
on the pruned surfaces alone and is covariant with the object's pose; for the same reason a new instance of a
known mesh starts from the result of an analysed one. What a run would compute from scratch can be read from the
persistent cache (``store``, ``records``) and computed ahead on every core (``parallel``), byte-identically.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Iterable, Mapping, NamedTuple, Sequence

import numpy as np
import shapely

from . import records
from .clustering import ClusteringCache, ClusteringParameters
from .constraints import (
    ConstraintParameters,
    SolveMemo,
    absorb_memo,
    export_memo,
    import_memo,
    mesh_solve,
    satisfy_constraints,
)
from .errors import UnknownObjectError
from .mcg import EndEffector
from .mesh import TriangleMesh
from .parallel import AnalysisPool, Background, ChainedStore, prefetch, worth_sending
from .planar import erodes_away
from .pruning import PrunedSurface, prune_object
from .scene import SceneObject, SceneSnapshot, boxes_overlap
from .store import DiskStore, RecordStore
from .surfaces import GraspableSubsurface, SurfaceSet
from .transforms import RigidTransform

DEFAULT_CACHE = ClusteringCache()


@dataclass(frozen=True)
class GraParameters:
    clustering: ClusteringParameters = field(default_factory=ClusteringParameters)
    constraints: ConstraintParameters = field(default_factory=ConstraintParameters)
    pruning_tolerance: float = 5e-4  # m: geometry this far below a surface still prunes it (touching objects)
    same_region_width: float = 5e-6  # m: pruned regions whose differences are all thinner are the same (grid noise)


@dataclass(frozen=True, eq=False, kw_only=True)
class ObjectResult:
    """GRA of one object for one end-effector."""

    object_id: str
    end_effector: str
    surface_count: int  # surfaces after clustering
    pruned: tuple[PrunedSurface, ...]
    subsurfaces: tuple[GraspableSubsurface, ...]
    memo: SolveMemo | None = None  # what Alg. 2 computed for this object, for an incremental run
    solved_with: tuple[PrunedSurface, ...] | None = None  # the pruned surfaces Alg. 2 last ran on (None: pruned)

    @property
    def solved_pruned(self) -> tuple[PrunedSurface, ...]:
        """What ``subsurfaces`` were computed from: reuse is judged against this, never against a chain of small
        differences (an object creeping towards a neighbour must be solved again once the cut is real)."""
        return self.pruned if self.solved_with is None else self.solved_with

    @property
    def graspable_area(self) -> float:
        return float(sum(s.area for s in self.subsurfaces))


@dataclass(frozen=True, eq=False, kw_only=True)
class AnalysisResult:
    """Everything one analysis found; immutable, safe to hand to publishers and services on other threads."""

    scene_version: int
    frame_id: str
    end_effectors: tuple[str, ...]
    objects: Mapping[tuple[str, str], ObjectResult]  # (end_effector, object_id) -> result
    object_states: Mapping[str, tuple]  # object id -> SceneObject.state_key the results were computed for
    object_bounds: Mapping[str, np.ndarray]
    timings: Mapping[str, float]  # s: clustering, pruning, constraints, total
    recomputed: frozenset[str]  # object ids pruned again in this run (their results may still be reused, moved)
    object_poses: Mapping[str, RigidTransform] = MappingProxyType({})
    effectors: tuple[EndEffector, ...] = ()  # the definitions used (a reloaded file invalidates everything)
    params: GraParameters | None = None
    resolved: frozenset[str] = frozenset()  # object ids whose constraints were solved again (not reused)
    failures: Mapping[str, str] = MappingProxyType({})  # object id -> why its analysis failed (no surfaces)
    pending: frozenset[str] = frozenset()  # object ids still analysed in the background (no results here yet)

    def subsurfaces(self, end_effector: str | None = None, object_id: str | None = None) -> list[GraspableSubsurface]:
        out: list[GraspableSubsurface] = []
        for (ee, oid), r in self.objects.items():
            if (end_effector is None or ee == end_effector) and (object_id is None or oid == object_id):
                out.extend(r.subsurfaces)
        return out

    def result(self, end_effector: str, object_id: str) -> ObjectResult:
        try:
            return self.objects[(end_effector, object_id)]
        except KeyError:
            raise UnknownObjectError(f"no result for end-effector '{end_effector}' on object '{object_id}'") from None


def _dirty_objects(scene: SceneSnapshot, previous: AnalysisResult | None, margin: float) -> set[str]:
    """Objects whose results cannot be reused: changed, new, or near anything that changed or left."""
    if previous is None:
        return set(scene.objects)
    changed: list[np.ndarray] = []
    dirty: set[str] = set()
    for oid, o in scene.objects.items():
        if previous.object_states.get(oid) != o.state_key:
            dirty.add(oid)
            changed.append(o.bounds)
            if oid in previous.object_bounds:
                changed.append(previous.object_bounds[oid])
    for oid in set(previous.object_states) - set(scene.objects):
        changed.append(previous.object_bounds[oid])
    if not changed:
        return dirty
    changed_boxes = np.array(changed)
    for oid, o in scene.objects.items():
        if oid not in dirty and bool(boxes_overlap(o.bounds, changed_boxes, margin).any()):
            dirty.add(oid)
    return dirty


def _same_region(x: PrunedSurface, y: PrunedSurface, width: float) -> bool:
    """Same parent surface and a region that differs at most by slivers thinner than ``width`` (a cut edge that
    snapped to the neighbouring grid point after a move)."""
    if x.surface is not y.surface:
        return False
    if x.region is y.region or x.region.equals_exact(y.region, 1e-9):
        return True
    try:
        return erodes_away(x.region.symmetric_difference(y.region), width / 2, quad_segs=1)
    except shapely.errors.GEOSException:  # GEOS could not compare them: treat them as different (solve again)
        return False


def _all_kept(before: Sequence[PrunedSurface], now: Sequence[PrunedSurface]) -> bool:
    """Whether ``_keep_unchanged`` kept every one of ``before``'s regions in ``now`` (its result): the same surfaces
    in the same order, each with its previous region object (what ``_same_region`` of each pair would say again;
    pruning lists an object's surfaces in their order)."""
    return len(before) == len(now) and all(x.surface is y.surface and x.region is y.region
                                           for x, y in zip(before, now, strict=True))


def _keep_unchanged(before: Sequence[PrunedSurface], now: Sequence[PrunedSurface], width: float,
                    same_place: bool) -> tuple[PrunedSurface, ...]:
    """``now`` with every surface whose 2-D pruned region did not change given its previous region object (and,
    at the same pose, its previous PrunedSurface): Alg. 2's memo recognises unchanged regions by identity."""
    old = {id(p.surface): p for p in before}
    out = []
    for p in now:
        prev = old.get(id(p.surface))
        if prev is None or not _same_region(prev, p, width):
            out.append(p)
        else:
            # (the previous region object may be a cut one: then it is no longer the self-pruned one)
            out.append(prev if same_place else replace(p, region=prev.region, uncut=prev.uncut and p.uncut))
    return tuple(out)


def _reusable(previous: AnalysisResult | None, end_effectors: Sequence[EndEffector], params: GraParameters) -> bool:
    return (previous is not None and previous.params == params and len(previous.effectors) == len(end_effectors)
            and all(a is b for a, b in zip(previous.effectors, end_effectors, strict=True)))


def analyze(
    scene: SceneSnapshot,
    end_effectors: Sequence[EndEffector],
    params: GraParameters = GraParameters(),
    targets: Iterable[str] | None = None,
    previous: AnalysisResult | None = None,
    cache: ClusteringCache = DEFAULT_CACHE,
    disk: DiskStore | None = None,
    pool: AnalysisPool | None = None,
    background: Background | None = None,
) -> AnalysisResult:
    """GRA of ``targets`` (default: every non-obstacle object) for every end-effector. ``disk``: the persistent
    cache; what it holds (clustering, self-pruned regions, Alg. 2 solutions of exactly these pruned surfaces) is
    read instead of computed, what it lacks is computed and stored. ``pool``: worker processes that compute what
    this run would compute from scratch (new meshes, objects with nothing to start from) on every core first.
    ``background`` (with ``pool``): that work goes to the pool without waiting for it; the objects it is for are
    left out of this result (``pending``) and analysed by a run after it came back. So in an incremental run and in
    a first one (no ``previous``: a scene's objects come out one after the other); not where ``previous`` was
    computed with other parameters or end-effectors (its outputs stand until the whole scene is analysed again)."""
    t_start = time.perf_counter()
    if targets is None:
        target_ids = scene.targets
    else:
        target_ids = list(targets)
        for oid in target_ids:
            if oid not in scene.objects:
                raise UnknownObjectError(f"unknown object id '{oid}'; known: {sorted(scene.objects)}")
    margin = max((e.contact_width for e in end_effectors), default=0.0)
    first_run = previous is None
    # the scene's meshes stay in the cache, during this run and after it (the live scene's): a scene with more of
    # them than the cache's entries evicted the records its workers had made, and the run made them again
    cache.store.keep(frozenset(o.mesh.content_hash for o in scene.objects.values()))
    if not _reusable(previous, end_effectors, params):
        previous = None
    dirty = _dirty_objects(scene, previous, margin)
    if previous is not None:  # what was left to the background last time is analysed now (or deferred again)
        dirty |= previous.pending & set(scene.objects)
    t_prefetch = 0.0
    pruned_ahead: Mapping[tuple[str, str], tuple[PrunedSurface, ...]] = {}  # pruned while sending work to workers
    deferred: frozenset[str] = frozenset()
    if pool is not None and pool.enabled:
        t0 = time.perf_counter()
        fresh = _fresh(scene, target_ids, dirty, previous)
        # in the background: an incremental run's cold work, and a first run's unless it is small (in process)
        behind = background is not None and (previous is not None
                                             or (first_run and worth_sending(scene, end_effectors, fresh)))
        if behind:
            later = background.defer(scene, end_effectors, params, fresh, cache, disk)  # (also: drops stale jobs)
            deferred, disk, pruned_ahead = later.waiting, ChainedStore(later.store, disk), later.pruned
        else:
            prefetched = prefetch(pool, scene, end_effectors, params, fresh, cache, disk) if fresh else None
            if prefetched is not None:
                disk, pruned_ahead = ChainedStore(prefetched, disk), prefetched.pruned
        t_prefetch = time.perf_counter() - t0
    t_cluster = 0.0
    timing = {"pruning": 0.0, "constraints": 0.0}
    failures: dict[str, str] = {}  # object id -> why its analysis failed (it is skipped; the others go on)
    results: dict[tuple[str, str], ObjectResult] = {}
    recomputed: set[str] = set()
    resolved: set[str] = set()
    all_objects: list[SceneObject] = list(scene.objects.values())
    movable = [o for o in all_objects if not o.is_obstacle]
    siblings = _siblings(previous)
    for effector in end_effectors:
        # every movable object is clustered (the paper's timing includes this), results are cached by mesh
        t0 = time.perf_counter()
        surface_sets = {}
        for o in movable:
            if o.id in failures or o.id in deferred or not (o.id in target_ids or previous is None):
                continue
            try:
                surface_sets[o.id] = cache.get(o.mesh, effector.contact_radius, params.clustering,
                                               effector.line_contact_radius, disk)
            except Exception as exc:  # a numeric failure stays with its object; the others are analysed
                failures[o.id] = f"clustering failed: {type(exc).__name__}: {exc}"
        t_cluster += time.perf_counter() - t0
        for oid in target_ids:
            obj = scene.objects[oid]
            if obj.is_obstacle or oid in deferred:
                continue
            key = (effector.name, oid)
            if oid in failures:
                results[key] = _skipped(oid, effector)
                continue
            if previous is not None and oid not in dirty and key in previous.objects:
                results[key] = previous.objects[key]
                if oid in previous.failures:
                    failures[oid] = previous.failures[oid]
                continue
            recomputed.add(oid)
            try:
                stored = None if disk is None else _Stored(disk, records.surfaces_key(
                    obj.mesh.content_hash, effector.contact_radius, params.clustering, effector.line_contact_radius))
                sibling = (effector.name, obj.mesh.content_hash)
                results[key] = _analyse_object(obj, surface_sets[oid], all_objects, effector, params, previous,
                                               key, resolved, timing, stored, siblings.get(sibling),
                                               pruned_ahead.get(key))
                if results[key].memo is not None:
                    siblings[sibling] = Sibling(results[key], obj.pose)
            except Exception as exc:  # as above: this object is reported and skipped, the scene goes on
                failures[oid] = f"analysis failed: {type(exc).__name__}: {exc}"
                results[key] = _skipped(oid, effector)
    timings = {
        "clustering": t_cluster, "pruning": timing["pruning"], "constraints": timing["constraints"],
        "workers": t_prefetch, "total": time.perf_counter() - t_start,
    }
    return AnalysisResult(
        scene_version=scene.version, frame_id=scene.frame_id, end_effectors=tuple(e.name for e in end_effectors),
        objects=MappingProxyType(results),
        object_states=MappingProxyType({oid: o.state_key for oid, o in scene.objects.items()}),
        object_bounds=MappingProxyType({oid: o.bounds for oid, o in scene.objects.items()}),
        timings=MappingProxyType(timings), recomputed=frozenset(recomputed),
        object_poses=MappingProxyType({oid: o.pose for oid, o in scene.objects.items()}),
        effectors=tuple(end_effectors), params=params, resolved=frozenset(resolved),
        failures=MappingProxyType(failures), pending=deferred,
    )


class Sibling(NamedTuple):
    """An analysed object with the same mesh as a new one: the new one starts from its result as if it had moved
    there (every reuse of a moved object's result is covariant with the pose, and checked against its regions)."""

    result: ObjectResult
    pose: RigidTransform


def _siblings(previous: AnalysisResult | None) -> dict[tuple[str, str], Sibling]:
    """(end-effector, mesh content) -> an analysed object with that mesh."""
    out: dict[tuple[str, str], Sibling] = {}
    if previous is not None:
        for (ee, oid), r in previous.objects.items():
            state, pose = previous.object_states.get(oid), previous.object_poses.get(oid)
            if r.memo is not None and state is not None and pose is not None:
                out[(ee, state[0])] = Sibling(r, pose)
    return out


def _fresh(scene: SceneSnapshot, target_ids: Sequence[str], dirty: set[str],
           previous: AnalysisResult | None) -> list[str]:
    """The targets this run solves from scratch: changed, with no earlier result and no analysed object with their
    mesh (an instance of a known mesh starts from its sibling)."""
    if previous is None:
        return [oid for oid in target_ids if not scene.objects[oid].is_obstacle]
    analysed = {oid for _, oid in previous.objects}
    known = {previous.object_states[oid][0] for oid in analysed if oid in previous.object_states}
    return [oid for oid in target_ids if oid in dirty and oid not in analysed and not scene.objects[oid].is_obstacle
            and scene.objects[oid].mesh.content_hash not in known]


def _skipped(oid: str, effector: EndEffector) -> ObjectResult:
    """The result of an object whose analysis failed: no surfaces (it is reported in ``failures``)."""
    return ObjectResult(object_id=oid, end_effector=effector.name, surface_count=0, pruned=(), subsurfaces=())


@dataclass(frozen=True)
class _Stored:
    """The persistent cache (or a run's records in front of it) and the key of one object's surface set in it."""

    disk: RecordStore
    surfaces_key: str

    def load_self_pruned(self, surface_set: SurfaceSet, contact_width: float, tolerance: float) -> bool:
        """Restore the set's self-pruned regions unless they are in memory already; False when missing."""
        return records.load_self_pruned(self.disk, self.surfaces_key, surface_set, contact_width, tolerance)

    def save_self_pruned(self, surface_set: SurfaceSet, contact_width: float, tolerance: float) -> None:
        arrays = records.encode_self_pruned(surface_set, contact_width, tolerance)
        if arrays is not None:
            self.disk.put(records.self_pruned_key(self.surfaces_key, contact_width, tolerance), "self_pruned", arrays)

    def load_solve(self, key: str, obj: SceneObject, pruned: Sequence[PrunedSurface], effector: EndEffector,
                   params: ConstraintParameters) -> SolveMemo | None:
        arrays = self.disk.get(key)
        if arrays is None:
            return None
        try:
            return import_memo(records.decode_solve(arrays), pruned, obj.pose, effector, params)
        except Exception as exc:  # damaged or foreign: solved again
            self.disk.drop(key, f"{type(exc).__name__}: {exc}")
            return None

    def load_mesh_solve(self, surface_set: SurfaceSet, mesh: TriangleMesh, effector: EndEffector,
                        params: GraParameters) -> None:
        """Put the stored ``mesh_solve`` record into the set's MeshSolve, once per set in memory."""
        records.load_mesh_solve(self.disk, self._mesh_solve_key(effector, params),
                                mesh_solve(surface_set, effector, params.constraints), surface_set, mesh, effector,
                                params.pruning_tolerance)

    def save_mesh_solve(self, surface_set: SurfaceSet, mesh: TriangleMesh, effector: EndEffector,
                        params: GraParameters) -> None:
        """Store the set's MeshSolve for ``effector`` again when a run added assignments to it."""
        solve = mesh_solve(surface_set, effector, params.constraints)
        key = self._mesh_solve_key(effector, params)
        if self.disk.persistent and solve.grew_since(solve.persisted.get(key)):
            records.save_mesh_solve(self.disk, key, solve, surface_set, mesh, effector, params.pruning_tolerance)
            solve.persisted[key] = solve.size

    def absorb_solve(self, surface_set: SurfaceSet, mesh: TriangleMesh, effector: EndEffector,
                     params: GraParameters, memo: SolveMemo, pruned: Sequence[PrunedSurface]) -> None:
        """Store the mesh's own Alg. 2 from a restored solution the first time (none stored yet): a cold start
        whose objects were solved by worker processes leaves what any later placement of the mesh reuses."""
        key = self._mesh_solve_key(effector, params)
        solve = mesh_solve(surface_set, effector, params.constraints)
        if key in solve.persisted or not self.disk.persistent or self.disk.contains(key):
            return
        solve.persisted[key] = solve.size  # (once per set in memory, whatever follows)
        if absorb_memo(solve, memo, pruned):
            records.save_mesh_solve(self.disk, key, solve, surface_set, mesh, effector, params.pruning_tolerance)
            solve.persisted[key] = solve.size

    def _mesh_solve_key(self, effector: EndEffector, params: GraParameters) -> str:
        return records.mesh_solve_key(self.surfaces_key, effector, params.constraints, params.pruning_tolerance)

    def save_solve(self, key: str, memo: SolveMemo, pruned: Sequence[PrunedSurface], effector: EndEffector) -> None:
        portable = export_memo(memo, pruned, effector)
        if portable is not None:
            self.disk.put(key, "solve", records.encode_solve(portable))


def _analyse_object(obj: SceneObject, surface_set: SurfaceSet, all_objects: list[SceneObject],
                    effector: EndEffector, params: GraParameters, previous: AnalysisResult | None,
                    key: tuple[str, str], resolved: set[str], timing: dict[str, float],
                    stored: _Stored | None = None, sibling: Sibling | None = None,
                    pruned: tuple[PrunedSurface, ...] | None = None) -> ObjectResult:
    """Pruning (Alg. 1) and constraint satisfaction (Alg. 2) of one object for one end-effector, reusing what
    ``previous`` solved where the pruned surfaces did not change, else what ``stored`` holds for them, else what
    ``sibling`` (another object with the same mesh) solved on its equal regions."""
    oid = obj.id
    t0 = time.perf_counter()
    had_self = stored is None or stored.load_self_pruned(surface_set, effector.contact_width,
                                                         params.pruning_tolerance)
    opened = 0 if stored is None else records.self_openings(surface_set, effector.contact_width,
                                                            params.pruning_tolerance)
    if pruned is not None and any(p.surface is not surface_set.surfaces[p.surface.index] for p in pruned):
        pruned = None  # pruned ahead on another copy of the surfaces (the cache let it go meanwhile): again
    if pruned is None and stored is not None and (previous is None or key not in previous.objects):
        # nothing to start from (a start, a new object): the persistent cache may hold this very placement
        pruned = records.prune_stored(stored.disk, stored.surfaces_key, obj, surface_set, all_objects,
                                      effector.contact_width, params.pruning_tolerance)
    if pruned is None:  # (else pruned already, on this scene, while the cold work went to worker processes)
        pruned = prune_object(obj, surface_set, all_objects, effector.contact_width, params.pruning_tolerance)
    if stored is not None and (not had_self or opened < records.self_openings(
            surface_set, effector.contact_width, params.pruning_tolerance)):  # new openings are stored too
        stored.save_self_pruned(surface_set, effector.contact_width, params.pruning_tolerance)
    t1 = time.perf_counter()
    before = previous.objects.get(key) if previous is not None else None
    before_pose = previous.object_poses.get(oid) if before is not None else None
    same_place = previous is not None and previous.object_states.get(oid) == obj.state_key
    if before is None and sibling is not None:  # a new instance of a known mesh: as if the sibling moved here
        before, before_pose, same_place = sibling.result, sibling.pose, False
    memo = None
    solved_with = None
    if before is not None:
        pruned = _keep_unchanged(before.solved_pruned, pruned, params.same_region_width, same_place)
        memo = before.memo
    if before is not None and before_pose is not None and _all_kept(before.solved_pruned, pruned):
        if same_place:
            subs, solved_with = before.subsurfaces, before.solved_pruned
        else:  # moved: the solved regions, in this pose's frames (the memo turns with them when used)
            motion = obj.pose.compose(before_pose.inverse())
            moved: dict[int, object] = {}  # shared frames and arrays are moved once
            subs = tuple(s.moved(motion, moved, object_id=oid) for s in before.subsurfaces)
            solved_with = tuple(replace(now, region=then.region)
                                for now, then in zip(pruned, before.solved_pruned, strict=True))
    else:
        solve_key = restored = None
        if stored is not None and memo is None:  # nothing in memory: the persistent cache may hold this solution
            solve_key = records.solve_key(stored.surfaces_key, pruned, effector, params.constraints)
            memo = restored = stored.load_solve(solve_key, obj, pruned, effector, params.constraints)
            if restored is not None:  # (a worker's solution: the mesh's own Alg. 2 keeps its uncut assignments)
                stored.absorb_solve(surface_set, obj.mesh, effector, params, restored, pruned)
        if stored is not None and restored is None:  # the mesh's own Alg. 2 (MATCH, uncut assignments)
            stored.load_mesh_solve(surface_set, obj.mesh, effector, params)
        subs, memo = satisfy_constraints(oid, obj.pose, pruned, effector, params.constraints, memo,
                                         surfaces=surface_set)
        if solve_key is not None and restored is None:
            stored.save_solve(solve_key, memo, pruned, effector)
        if stored is not None and restored is None:
            stored.save_mesh_solve(surface_set, obj.mesh, effector, params)
        resolved.add(oid)
    timing["pruning"] += t1 - t0
    timing["constraints"] += time.perf_counter() - t1
    return ObjectResult(object_id=oid, end_effector=effector.name, surface_count=len(surface_set.surfaces),
                        pruned=pruned, subsurfaces=subs, memo=memo, solved_with=solved_with)
