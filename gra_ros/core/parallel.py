"""Cold analyses on every core: the per-mesh work and each new object's Alg. 2 in worker processes.

``analyze`` reads what it does not compute from a store (``store.DiskStore`` semantics: get / put of named arrays
by key). ``prefetch`` fills a ``MemoryStore`` with exactly the records the persistent cache would hold
(``core.records``: surfaces, self-pruned regions, solutions), computed in a pool of worker processes, so the
analysis that follows restores them as it would after a restart: byte-identical to computing them in process.
Two kinds of job: per (mesh, end-effector) clustering and self-pruning, and, as soon as a mesh's surfaces are
back, per (object, end-effector) Alg. 2 on the object's pruned surfaces (pruning against the neighbours stays in
the calling process; it is cheap once the self-pruned regions are known). Only work that a run would do from
scratch is sent: meshes not in memory or on disk, objects without a result to start from (no previous result,
no other instance of their mesh); the first instance of a mesh is solved, the others start from it as usual.
An object whose mesh's own Alg. 2 is in the persistent cache (a catalogue, or an earlier scene) is sent too: its
job reads that record from the cache's directory itself and refines only what the object's cuts touch.

In an incremental run (a scene that was analysed before) the cold work need not hold the run up: ``Background``
sends it to the pool and the run goes on without those objects (``AnalysisResult.pending``), so the moves of
every other object are published at once; a first run does the same with the whole scene, whose objects then
come out one after the other. When a job comes back the caller is woken and its next run restores the records
(the same bytes as computing them in process). An object whose Alg. 2 comes back for pruned surfaces that
changed meanwhile is solved in process by the run after, so a neighbour that keeps moving cannot starve it.

Workers are forked by the helpers' fork server (``children.helper_context``, a fresh interpreter with the core
loaded; the node itself is never forked: its DDS threads must not be copied into a child), started when a run
first has work for them (a restart that finds everything in the persistent cache starts none), and kept; a pool
that breaks is rebuilt on the next run and that run computes in process.
"""

from __future__ import annotations

import concurrent.futures as futures
import heapq
import itertools
import multiprocessing
import os
import signal
import threading
from collections import OrderedDict
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable, Mapping, NamedTuple, Sequence

import numpy as np

from . import records
from .children import helper_context, worker_init
from .clustering import ClusteringCache, ClusteringParameters, cluster_mesh
from .constraints import ConstraintParameters, export_memo, mesh_solve, satisfy_constraints
from .mcg import EndEffector
from .mesh import TriangleMesh
from .pruning import prune_object, self_opened_region
from .scene import SceneObject, SceneSnapshot
from .store import DiskStore
from .surfaces import SurfaceSet
from .transforms import RigidTransform

if TYPE_CHECKING:
    from .analysis import GraParameters

# a run stays in process below this much work: faces, plus OBJECT_COST per object (Alg. 2 costs per object too)
MIN_WORK = 20_000
OBJECT_COST = 1_000


class MemoryStore:
    """A ``store.RecordStore`` in memory (at most ``capacity`` records, the oldest go first; None: unbounded),
    safe to fill from a pool's callback thread; plus the objects it pruned on the way (reused by the run)."""

    persistent = False  # (a run's records only)

    def __init__(self, capacity: int | None = None) -> None:
        self._items: OrderedDict[str, dict[str, np.ndarray]] = OrderedDict()
        self._capacity = capacity
        self._lock = threading.Lock()
        self.pruned: dict[tuple[str, str], tuple] = {}  # (end-effector, object id) -> its pruned surfaces

    def get(self, key: str) -> dict[str, np.ndarray] | None:
        with self._lock:
            found = self._items.get(key)
            if found is not None:
                self._items.move_to_end(key)
            return found

    def put(self, key: str, kind: str, arrays: Mapping[str, np.ndarray]) -> None:
        with self._lock:
            self._items[key] = dict(arrays)
            self._items.move_to_end(key)
            while self._capacity is not None and len(self._items) > self._capacity:
                self._items.popitem(last=False)

    def drop(self, key: str, why: str) -> None:
        with self._lock:
            self._items.pop(key, None)

    def contains(self, key: str) -> bool:
        with self._lock:
            return key in self._items


class ChainedStore:
    """A ``store.RecordStore``: ``first`` (this run's prefetched records), then ``second`` (the persistent cache,
    or None); new records go to ``second`` only (``prefetch`` has written its own there already)."""

    def __init__(self, first: MemoryStore, second: DiskStore | None) -> None:
        self.first, self.second = first, second

    def get(self, key: str) -> dict[str, np.ndarray] | None:
        found = self.first.get(key)
        if found is not None or self.second is None:
            return found
        return self.second.get(key)

    def put(self, key: str, kind: str, arrays: Mapping[str, np.ndarray]) -> None:
        if self.second is not None:
            self.second.put(key, kind, arrays)

    def drop(self, key: str, why: str) -> None:
        self.first.drop(key, why)
        if self.second is not None:
            self.second.drop(key, why)

    def contains(self, key: str) -> bool:
        return self.first.contains(key) or (self.second is not None and self.second.contains(key))

    @property
    def persistent(self) -> bool:
        return self.second is not None


# -- worker side -----------------------------------------------------------------------------------------------

_WORKER_SETS: OrderedDict[str, SurfaceSet] = OrderedDict()  # surfaces key -> the last few a worker used


ANSWER_PROCESS_NAME = "gra_answers"  # the answer processes' names start so (``answers``): not this pool's workers


def _mesh(vertices: np.ndarray, faces: np.ndarray) -> TriangleMesh:
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return TriangleMesh(vertices, faces)


def surfaces_job(vertices: np.ndarray, faces: np.ndarray, contact_radius: float, params: ClusteringParameters,
                  line_radius: float | None, contact_width: float, tolerance: float
                  ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]:
    """Clustering and the self-pruned regions of one mesh for one end-effector, with their openings (the pruned
    regions wherever no neighbour reaches: most surfaces in any scene), as records."""
    surface_set = _opened_surfaces(_mesh(vertices, faces), contact_radius, params, line_radius, contact_width,
                                   tolerance)
    return records.encode_surfaces(surface_set), records.encode_self_pruned(surface_set, contact_width, tolerance)


def _opened_surfaces(mesh: TriangleMesh, contact_radius: float, params: ClusteringParameters,
                     line_radius: float | None, contact_width: float, tolerance: float) -> SurfaceSet:
    """The mesh's surfaces, each with its self-pruned region opened (in its memo)."""
    surface_set = cluster_mesh(mesh, contact_radius, params, line_radius)
    for s in surface_set.surfaces:
        self_opened_region(s, mesh, contact_width, tolerance)
    return surface_set


def catalogue_job(vertices: np.ndarray, faces: np.ndarray, effector: EndEffector, params: GraParameters
                  ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None, dict[str, np.ndarray]]:
    """``surfaces_job``'s records, then the mesh's own Alg. 2 on those surfaces (``records.mesh_solve``: MATCH,
    and every assignment on its surfaces alone, none cut): a catalogue mesh that any scene reuses. The mesh is
    placed in its own frame (a mesh whose frame is a resting pose: any turn about the vertical)."""
    mesh = _mesh(vertices, faces)
    width, tolerance = effector.contact_width, params.pruning_tolerance
    surface_set = _opened_surfaces(mesh, effector.contact_radius, params.clustering, effector.line_contact_radius,
                                   width, tolerance)
    alone = SceneObject("catalogue", mesh, RigidTransform(np.eye(3), np.zeros(3)))
    pruned = prune_object(alone, surface_set, [alone], width, tolerance)
    satisfy_constraints(alone.id, alone.pose, pruned, effector, params.constraints, None, surfaces=surface_set)
    solve = mesh_solve(surface_set, effector, params.constraints)
    return (records.encode_surfaces(surface_set), records.encode_self_pruned(surface_set, width, tolerance),
            records.mesh_solve_record(solve, surface_set, mesh, effector, tolerance))


class Catalogued(NamedTuple):
    """Where a solve job finds its mesh's own Alg. 2 (``records.mesh_solve``) and self-pruned regions: the
    persistent cache's directory and the records' keys. With it, ``cuts`` is ``records.encode_pruned``'s."""

    directory: str
    surfaces_key: str
    mesh_key: str
    tolerance: float  # the pruning tolerance (with the contact width: which regions are the uncut ones)


_WORKER_DISKS: dict[str, DiskStore | None] = {}  # directory -> the persistent cache a worker reads there


def solve_job(vertices: np.ndarray, faces: np.ndarray, surfaces_key: str, surfaces: dict[str, np.ndarray],
              oid: str, rotation: np.ndarray, translation: np.ndarray, cuts: dict[str, np.ndarray],
              effector: EndEffector, params: ConstraintParameters,
              catalogued: Catalogued | None = None) -> dict[str, np.ndarray] | None:
    """Alg. 2 of one object on its pruned surfaces (``cuts``: which surfaces, their regions), as a record. With
    ``catalogued`` the mesh's own Alg. 2 is read from the persistent cache first, so only the assignments the
    object's cuts touch are refined here, as in the calling process (the same bytes)."""
    mesh = _mesh(vertices, faces)
    surface_set = _WORKER_SETS.get(surfaces_key)
    if surface_set is None:
        surface_set = _WORKER_SETS[surfaces_key] = records.decode_surfaces(surfaces, mesh)
        while len(_WORKER_SETS) > 8:
            _WORKER_SETS.popitem(last=False)
    pose = RigidTransform(rotation, translation)
    if catalogued is None:
        pruned = records.decode_cuts(cuts, surface_set, oid, pose)
        _, memo = satisfy_constraints(oid, pose, pruned, effector, params, None)
    else:
        pruned = _catalogued_cuts(catalogued, surface_set, mesh, oid, pose, cuts, effector, params)
        _, memo = satisfy_constraints(oid, pose, pruned, effector, params, None, surfaces=surface_set)
    portable = export_memo(memo, pruned, effector)
    return None if portable is None else records.encode_solve(portable)


def _catalogued_cuts(catalogued: Catalogued, surface_set: SurfaceSet, mesh: TriangleMesh, oid: str,
                     pose: RigidTransform, cuts: dict[str, np.ndarray], effector: EndEffector,
                     params: ConstraintParameters) -> tuple:
    """(worker) The set's self-pruned regions and its mesh's own Alg. 2 from the persistent cache (once per set
    in memory), then the pruned surfaces of ``cuts`` with the uncut ones holding those very regions. A missing
    or unreadable cache only costs time: what it lacks is computed here (a damaged entry is deleted, as the store
    deletes it for any reader; the calling process then finds it gone and computes it)."""
    if catalogued.directory not in _WORKER_DISKS:
        disk = DiskStore(catalogued.directory, 1 << 62)
        _WORKER_DISKS[catalogued.directory] = disk if disk.enabled else None
    disk = _WORKER_DISKS[catalogued.directory]
    width = effector.contact_width
    if disk is not None:
        records.load_self_pruned(disk, catalogued.surfaces_key, surface_set, width, catalogued.tolerance)
        records.load_mesh_solve(disk, catalogued.mesh_key, mesh_solve(surface_set, effector, params), surface_set,
                                mesh, effector, catalogued.tolerance)
    target = SceneObject(oid, mesh, pose)
    return records.decode_pruned(cuts, surface_set, target, width, catalogued.tolerance)


# -- calling side ----------------------------------------------------------------------------------------------

def _surfaces_key(obj: SceneObject, effector: EndEffector, params: GraParameters) -> str:
    return records.surfaces_key(obj.mesh.content_hash, effector.contact_radius, params.clustering,
                                effector.line_contact_radius)


def _surfaces_args(obj: SceneObject, effector: EndEffector, params: GraParameters) -> tuple:
    """``surfaces_job``'s arguments for ``obj``'s mesh."""
    mesh = obj.mesh
    return (np.asarray(mesh.vertices), np.asarray(mesh.faces), effector.contact_radius, params.clustering,
            effector.line_contact_radius, effector.contact_width, params.pruning_tolerance)


def _prune_here(obj: SceneObject, effector: EndEffector, params: GraParameters, cache: ClusteringCache,
                records_in: ChainedStore, skey: str, objects: list[SceneObject]) -> tuple[SurfaceSet, tuple, str]:
    """``obj``'s surfaces (from memory or ``records_in``) pruned against ``objects`` in this process, and the
    key of the Alg. 2 solution of exactly that cut."""
    surface_set = cache.get(obj.mesh, effector.contact_radius, params.clustering, effector.line_contact_radius,
                            records_in)
    records.load_self_pruned(records_in, skey, surface_set, effector.contact_width, params.pruning_tolerance)
    pruned = records.prune_stored(records_in, skey, obj, surface_set, objects, effector.contact_width,
                                  params.pruning_tolerance)
    return surface_set, pruned, records.solve_key(skey, pruned, effector, params.constraints)


def _solve_args(obj: SceneObject, skey: str, encoded: dict[str, np.ndarray], pruned: tuple, effector: EndEffector,
                params: GraParameters, catalogued: Catalogued | None = None) -> tuple:
    """``solve_job``'s arguments for ``obj`` on its ``pruned`` surfaces (``encoded``: its surfaces' record)."""
    mesh, pose = obj.mesh, obj.pose
    cuts = records.encode_cuts(pruned) if catalogued is None else records.encode_pruned(pruned)
    return (np.asarray(mesh.vertices), np.asarray(mesh.faces), skey, encoded, obj.id, np.asarray(pose.rotation),
            np.asarray(pose.translation), cuts, effector, params.constraints, catalogued)


def _catalogued(disk: DiskStore | None, skey: str, effector: EndEffector, params: GraParameters) -> Catalogued | None:
    """Where a worker reads the mesh's own Alg. 2 for ``effector``, when the persistent cache holds it."""
    if disk is None:
        return None
    key = records.mesh_solve_key(skey, effector, params.constraints, params.pruning_tolerance)
    if not disk.contains(key):
        return None
    return Catalogued(str(disk.directory), skey, key, params.pruning_tolerance)


def _keep_record(store: MemoryStore, disk: DiskStore | None, key: str, kind: str,
                 arrays: Mapping[str, np.ndarray]) -> None:
    """A record that came back from a worker: for this process (``store``) and the persistent cache."""
    store.put(key, kind, arrays)
    if disk is not None:
        disk.put(key, kind, arrays)


def _remember(table: OrderedDict, key, value=None, limit: int = 4096) -> None:
    """``table[key] = value``, the oldest entries dropped beyond ``limit`` (bookkeeping that churn must not grow)."""
    table[key] = value
    while len(table) > limit:
        table.popitem(last=False)


@dataclass
class AnalysisPool:
    """A pool of ``processes`` worker processes (0 or 1: everything in process), started on first use."""

    processes: int = 2
    _executor: futures.ProcessPoolExecutor | None = field(default=None, init=False, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)
    _closed: bool = field(default=False, init=False, repr=False)

    @property
    def enabled(self) -> bool:
        return self.processes >= 2 and not self._closed

    def executor(self) -> futures.ProcessPoolExecutor:
        # the helpers' fork server first, outside the lock (``discard`` takes it; the server may still be importing)
        context = helper_context(cancelled=lambda: self.processes < 2 or self._closed)
        with self._lock:
            # switched off or shut down while a run was sending work: that run computes the rest itself
            if self.processes < 2 or self._closed or context is None:
                raise BrokenProcessPool("the worker processes were switched off")
            if self._executor is None:
                # every worker is started here, with SIGINT blocked (a child inherits the mask): a terminal's
                # Ctrl-C reaches the whole process group, and a worker interrupted while it starts up prints a
                # fatal error; the parent stops its workers itself
                mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                try:
                    executor = futures.ProcessPoolExecutor(
                        self.processes, mp_context=context, initializer=worker_init,
                        initargs=(os.getpid(),))
                    # (starting multiprocessing's resource tracker above unblocks SIGINT again: block it anew)
                    signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                    for _ in range(self.processes):  # workers are started on demand: demand them all now
                        executor.submit(_ready)
                finally:
                    signal.pthread_sigmask(signal.SIG_SETMASK, mask)
                self._executor = executor
            return self._executor

    def discard(self) -> None:
        """Drop the pool (broken, resized or stopping): queued jobs are cancelled and its workers terminated, so
        nothing waits for a long job (the next run starts a new pool)."""
        with self._lock:
            executor, self._executor = self._executor, None
        if executor is not None:
            executor.shutdown(wait=False, cancel_futures=True)
            for child in multiprocessing.active_children():  # this process's own helpers: the workers
                if not child.name.startswith(ANSWER_PROCESS_NAME):
                    child.terminate()

    def resize(self, processes: int) -> None:
        if processes != self.processes:
            self.discard()
            self.processes = processes

    def shutdown(self) -> None:
        """Stop for good: a run still sending work (the node stopping under it) gets no new pool, whose workers
        nobody would stop (they held the terminal's output open for seconds after the node had gone)."""
        with self._lock:
            self._closed = True
        self.discard()


def _ready() -> bool:
    return True


def warm_up_pool(pool: AnalysisPool) -> None:
    """Start the workers now (each imports the core once, ~1-2 s) rather than in the first analysis. A pool that
    is stopped meanwhile (the node shutting down) is no error."""
    if not pool.enabled:
        return
    try:
        executor = pool.executor()
        for job in [executor.submit(_ready) for _ in range(pool.processes)]:
            job.result()
    except Exception:  # broken or shut down while starting: the next run starts a new pool (or none is needed)
        pool.discard()


def _work(scene: SceneSnapshot, effectors: Sequence[EndEffector],
          fresh: Sequence[str]) -> list[tuple[EndEffector, SceneObject]]:
    """The first object of each mesh among ``fresh``, per end-effector: what a pool would compute."""
    work: list[tuple[EndEffector, SceneObject]] = []
    seen: set[tuple[str, str]] = set()
    for effector in effectors:
        for oid in fresh:
            obj = scene.objects[oid]
            if not obj.is_obstacle and (effector.name, obj.mesh.content_hash) not in seen:
                seen.add((effector.name, obj.mesh.content_hash))
                work.append((effector, obj))
    return work


def _worth_sending(work: list[tuple[EndEffector, SceneObject]]) -> bool:
    """Whether ``work`` is enough to be worth the pool's round trips (``MIN_WORK``)."""
    return len(work) >= 2 and sum(o.mesh.face_count + OBJECT_COST for _, o in work) >= MIN_WORK


def worth_sending(scene: SceneSnapshot, effectors: Sequence[EndEffector], fresh: Sequence[str]) -> bool:
    """Whether computing the objects ``fresh`` from scratch is enough work to send to a pool at all (a small scene
    is computed in process at once, without waiting for workers to start)."""
    return _worth_sending(_work(scene, effectors, fresh))


def prefetch(pool: AnalysisPool, scene: SceneSnapshot, effectors: Sequence[EndEffector], params: GraParameters,
             fresh: Sequence[str], cache: ClusteringCache, disk: DiskStore | None) -> MemoryStore | None:
    """Compute in ``pool`` the records a run would compute for the objects ``fresh`` (solved from scratch), into a
    MemoryStore (and ``disk``); None when the work is too small to send (the run then computes in process)."""
    work = _work(scene, effectors, fresh)
    if not pool.enabled or not _worth_sending(work):
        return None
    store = MemoryStore()
    try:
        _Prefetch(pool, scene, params, cache, disk, store).run(work)
    except (BrokenProcessPool, RuntimeError):  # a worker died (killed, out of memory) or the pool
        pool.discard()  # was shut down under the run: what came back is used
    return store


class _Prefetch:
    """One prefetch: surfaces jobs first; as each comes back, its object is pruned here and its solve job sent."""

    def __init__(self, pool: AnalysisPool, scene: SceneSnapshot, params: GraParameters,
                 cache: ClusteringCache, disk: DiskStore | None, store: MemoryStore) -> None:
        self.pool, self.params, self.cache, self.disk, self.store = pool, params, cache, disk, store
        self.objects = list(scene.objects.values())
        self.chain = ChainedStore(store, disk)
        self.pending: dict[futures.Future, tuple] = {}
        self.encoded: dict[str, dict[str, np.ndarray]] = {}  # surfaces key -> its record (sent with each solve)

    def run(self, work: list[tuple[EndEffector, SceneObject]]) -> None:
        p = self.params
        for effector, obj in work:
            skey = _surfaces_key(obj, effector, p)
            if self.cache.contains(obj.mesh, effector.contact_radius, p.clustering, effector.line_contact_radius) \
                    or (self.disk is not None and self.disk.contains(skey)):
                self._solve(effector, obj, skey)
                continue
            job = self.pool.executor().submit(surfaces_job, *_surfaces_args(obj, effector, p))
            self.pending[job] = ("surfaces", effector, obj, skey)
        while self.pending:
            done, _ = futures.wait(self.pending, return_when=futures.FIRST_COMPLETED)
            for job in done:
                kind, effector, obj, key = self.pending.pop(job)
                try:
                    result = job.result()
                except BrokenProcessPool:
                    raise
                except Exception:  # a numeric failure: the run computes it in process and reports it
                    continue
                if kind == "surfaces":
                    self._surfaces_back(effector, obj, key, *result)
                elif result is not None:
                    self._keep(key, "solve", result)

    def _keep(self, key: str, kind: str, arrays: dict[str, np.ndarray]) -> None:
        _keep_record(self.store, self.disk, key, kind, arrays)

    def _surfaces_back(self, effector: EndEffector, obj: SceneObject, skey: str, surfaces: dict[str, np.ndarray],
                       self_pruned: dict[str, np.ndarray] | None) -> None:
        self.encoded[skey] = surfaces
        self._keep(skey, "surfaces", surfaces)
        if self_pruned is not None:
            key = records.self_pruned_key(skey, effector.contact_width, self.params.pruning_tolerance)
            self._keep(key, "self_pruned", self_pruned)
        self._solve(effector, obj, skey)

    def _solve(self, effector: EndEffector, obj: SceneObject, skey: str) -> None:
        """Prune ``obj`` here and send its Alg. 2 to a worker, unless the persistent cache has it."""
        surface_set, pruned, solve_key = _prune_here(obj, effector, self.params, self.cache, self.chain, skey,
                                                     self.objects)
        self.store.pruned[(effector.name, obj.id)] = pruned  # the run uses these instead of pruning again
        if not pruned or (self.disk is not None and self.disk.contains(solve_key)):
            return
        encoded = self.encoded.get(skey)
        if encoded is None:
            encoded = self.encoded[skey] = records.encode_surfaces(surface_set)
        # with the mesh's own Alg. 2 stored, the worker reads it and refines only what the neighbours cut
        catalogued = _catalogued(self.disk, skey, effector, self.params)
        job = self.pool.executor().submit(solve_job, *_solve_args(obj, skey, encoded, pruned, effector, self.params,
                                                                  catalogued))
        self.pending[job] = ("solve", effector, obj, solve_key)


class Deferred(NamedTuple):
    """What ``Background.defer`` leaves to the pool and hands to the run."""

    waiting: frozenset[str]  # object ids whose records are still being computed: the run skips them
    store: MemoryStore  # the records that came back (the run reads them before the persistent cache)
    pruned: dict[tuple[str, str], tuple]  # (end-effector, object id) -> pruned here on the way (reused by the run)


class _Queued(NamedTuple):
    """A job ``Background`` holds until a worker is free: ``rank`` orders the queue (smallest first)."""

    rank: tuple
    key: str
    self_key: str | None
    disk: DiskStore | None
    fn: Callable
    args: tuple


SOLVE_FIRST, SURFACES_NEXT = 0, 1  # the queue's first rank: an object's Alg. 2 before another mesh's clustering
SMALL_MESH_FACES = 2_000  # meshes below this are done in a fraction of a second: they go first, smallest first


def _size_rank(kind: int, faces: int) -> tuple[int, int, int]:
    """A job's rank in ``Background``'s queue: its kind, then small meshes smallest first (the first objects out
    early), then the others largest first (on two workers the largest job must not start last)."""
    return (kind, 0, faces) if faces < SMALL_MESH_FACES else (kind, 1, -faces)


class Background:
    """The cold work of incremental and first runs, computed in ``pool`` while runs go on (module docstring).

    ``defer`` is called by a run for its fresh objects (no earlier result, no analysed instance of their mesh):
    per (end-effector, mesh) the first such object carries the jobs (clustering and self-pruning, then Alg. 2 on
    the surfaces it prunes here), later instances wait for it and then start from it as usual. ``on_done`` is
    called (from the pool's thread) whenever a job came back, so the caller runs again. A job that fails, or a
    pool that breaks, leaves that work to the run (in process, where a failure is reported as usual).

    Jobs wait here, not in the pool's first-come queue, until a worker is free: an object's Alg. 2 goes before the
    clustering of meshes not started yet, and within a kind small meshes go first, then the others largest first
    (``_size_rank``): objects come out one after the other, the first ones early, and the largest job does not
    start last."""

    def __init__(self, pool: AnalysisPool, on_done: Callable[[], None], capacity: int = 256) -> None:
        self.pool, self.on_done = pool, on_done
        self.store = MemoryStore(capacity)
        self._lock = threading.Lock()
        self._flight: dict[str, futures.Future | _Queued] = {}  # record key -> its job (or its place in the queue)
        self._queue: list[_Queued] = []  # a heap by rank; entries no longer in ``_flight`` are skipped
        self._running = 0  # jobs submitted to the pool and not back
        self._order = itertools.count()  # the queue's last rank: first come first within a kind and size
        self._failed: OrderedDict[str, None] = OrderedDict()  # record keys whose job failed: computed in process
        self._solved: OrderedDict[tuple[str, str, str], None] = OrderedDict()  # (ee, object, mesh) sent to Alg. 2
        self._waiting: OrderedDict[tuple, str] = OrderedDict()  # (ee, object, its state) -> the solve job it awaits

    def defer(self, scene: SceneSnapshot, effectors: Sequence[EndEffector], params: GraParameters,
              fresh: Sequence[str], cache: ClusteringCache, disk: DiskStore | None) -> Deferred:
        """Send what the ``fresh`` objects still lack to the pool; which of them the run must skip for now."""
        chain = ChainedStore(self.store, disk)
        waiting: set[str] = set()
        pruned: dict[tuple[str, str], tuple] = {}
        objects = list(scene.objects.values())
        carriers: dict[tuple[str, str], str] = {}  # (end-effector, mesh) -> the fresh object carrying its jobs
        wanted: set[str] = set()  # the records this run waits for
        for effector in effectors:
            for oid in fresh:
                obj = scene.objects[oid]
                if obj.is_obstacle:
                    continue
                carrier = carriers.setdefault((effector.name, obj.mesh.content_hash), oid)
                if carrier != oid:
                    if carrier in waiting:
                        waiting.add(oid)
                elif self._lacks(effector, obj, params, cache, chain, disk, objects, pruned, wanted):
                    waiting.add(oid)
        self._cancel_unwanted(wanted)
        self._pump()  # (also after a pool was dropped: what waits here goes to the new one)
        return Deferred(frozenset(waiting), self.store, pruned)

    def _cancel_unwanted(self, wanted: set[str]) -> None:
        """Jobs not started yet whose objects left (or changed) are not computed at all: under churn (a tracker
        adding and removing objects) the workers would otherwise compute what nobody waits for."""
        with self._lock:
            stale = [(key, job) for key, job in self._flight.items() if key not in wanted]
            for key, job in stale:
                if isinstance(job, _Queued):  # still here: forgotten (the heap skips it)
                    del self._flight[key]
        for _, job in stale:
            if not isinstance(job, _Queued):
                job.cancel()  # only if it has not started; its callback then forgets it

    def _lacks(self, effector: EndEffector, obj: SceneObject, params: GraParameters, cache: ClusteringCache,
               chain: ChainedStore, disk: DiskStore | None, objects: list[SceneObject],
               pruned_out: dict[tuple[str, str], tuple], wanted: set[str]) -> bool:
        """Whether ``obj``'s records for ``effector`` are still being computed (sent now or before); the key of
        the record it waits for goes into ``wanted``."""
        p, mesh = params, obj.mesh
        skey = _surfaces_key(obj, effector, p)
        with self._lock:  # a job out for it already: wait (its cut is checked again when the job is back)
            out = skey if skey in self._flight else self._waiting.get((effector.name, obj.id, obj.state_key))
            if out is not None and out in self._flight:
                wanted.add(out)
                return True
        if not cache.contains(mesh, effector.contact_radius, p.clustering, effector.line_contact_radius) \
                and not self._holds(skey, disk):
            self_key = records.self_pruned_key(skey, effector.contact_width, p.pruning_tolerance)
            wanted.add(skey)
            return self._send(_size_rank(SURFACES_NEXT, mesh.face_count), skey, self_key, disk, surfaces_job,
                              *_surfaces_args(obj, effector, p))

        # the surfaces are here: prune against the neighbours (cheap) and look for this cut's Alg. 2
        surface_set, pruned, solve_key = _prune_here(obj, effector, p, cache, chain, skey, objects)
        pruned_out[(effector.name, obj.id)] = pruned
        if not pruned or self._holds(solve_key, disk):
            return False
        sent = (effector.name, obj.id, mesh.content_hash)
        with self._lock:
            again = sent in self._solved and solve_key not in self._flight
            _remember(self._solved, sent)
        if again:  # its Alg. 2 came back for another cut (a neighbour moved meanwhile): the run solves it now
            return False
        wanted.add(solve_key)
        with self._lock:
            _remember(self._waiting, (effector.name, obj.id, obj.state_key), solve_key)
        # (with the mesh's own Alg. 2 stored, the worker reads it and refines only what the neighbours cut)
        return self._send(_size_rank(SOLVE_FIRST, mesh.face_count), solve_key, None, disk, solve_job,
                          *_solve_args(obj, skey, records.encode_surfaces(surface_set), pruned, effector, p,
                                       _catalogued(disk, skey, effector, p)))

    def _holds(self, key: str, disk: DiskStore | None) -> bool:
        """Whether a record is here already (came back) or in the persistent cache."""
        return self.store.get(key) is not None or (disk is not None and disk.contains(key))

    def _send(self, rank: tuple, key: str, self_key: str | None, disk: DiskStore | None, fn: Callable,
              *args) -> bool:
        """Queue ``fn(*args)`` for record ``key`` (a surfaces job: and the self-pruned regions' ``self_key``;
        None: a solve job) unless it is out already; False when the run must compute it itself (its job failed
        before, or the pool is off)."""
        with self._lock:
            if key in self._flight:
                return True
            if key in self._failed or not self.pool.enabled:
                return False
            entry = _Queued((*rank, next(self._order)), key, self_key, disk, fn, args)
            self._flight[key] = entry
            heapq.heappush(self._queue, entry)
        return True

    def _pump(self) -> None:
        """Submit queued jobs while a worker is free (``_running`` below the pool's size)."""
        while True:
            with self._lock:
                while self._queue and self._flight.get(self._queue[0].key) is not self._queue[0]:
                    heapq.heappop(self._queue)  # forgotten meanwhile
                if not self._queue or self._running >= max(1, self.pool.processes):
                    return
                entry = heapq.heappop(self._queue)
                self._running += 1
            try:
                job = self.pool.executor().submit(entry.fn, *entry.args)
            except (BrokenProcessPool, RuntimeError):  # broken, shut down or switched off: the runs compute it
                self._drop_queue()
                self.pool.discard()
                self.on_done()
                return
            with self._lock:
                if self._flight.get(entry.key) is entry:
                    self._flight[entry.key] = job
            job.add_done_callback(lambda done, e=entry: self._back(e.key, e.self_key, e.disk, done))

    def _drop_queue(self) -> None:
        """Forget every queued job (the pool is gone): the next run sends what it still lacks again, or computes
        it in process."""
        with self._lock:
            self._running = 0
            for entry in self._queue:
                if self._flight.get(entry.key) is entry:
                    del self._flight[entry.key]
            self._queue.clear()

    def _back(self, key: str, self_key: str | None, disk: DiskStore | None, job: futures.Future) -> None:
        """(the pool's thread) A job came back: keep its records (here and in ``disk``) and wake the caller."""
        with self._lock:
            self._running = max(0, self._running - 1)
        if job.cancelled():  # not wanted any more, or the pool was dropped: a run that needs it sends it again
            with self._lock:
                if self._flight.get(key) is job:
                    del self._flight[key]
            return
        broken = isinstance(job.exception(), BrokenProcessPool)  # the queue waits for the next run's pool
        try:
            result = job.result() if job.exception() is None else None
            if result is None:  # failed: the next run computes it in process (and reports what went wrong)
                with self._lock:
                    _remember(self._failed, key)
            elif self_key is not None:
                surfaces, self_pruned = result
                _keep_record(self.store, disk, key, "surfaces", surfaces)
                if self_pruned is not None:
                    _keep_record(self.store, disk, self_key, "self_pruned", self_pruned)
            else:
                _keep_record(self.store, disk, key, "solve", result)
        finally:
            with self._lock:
                if self._flight.get(key) is job:
                    del self._flight[key]
            if not broken:
                self._pump()
            self.on_done()
