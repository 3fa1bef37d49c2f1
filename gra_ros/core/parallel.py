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

Workers are spawned, never forked (a ROS node's DDS threads must not be copied into a child), started when a run
first has work for them (a restart that finds everything in the persistent cache starts none), and kept; a pool
that breaks is rebuilt on the next run and that run computes in process.
"""

from __future__ import annotations

import concurrent.futures as futures
import multiprocessing
import os
import signal
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from . import records
from .clustering import ClusteringCache, ClusteringParameters, cluster_mesh
from .constraints import ConstraintParameters, export_memo, satisfy_constraints
from .mcg import EndEffector
from .mesh import TriangleMesh
from .pruning import prune_object, self_pruned_region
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
    """A ``store.RecordStore`` in memory, for one run; plus the objects it pruned on the way (reused by the run)."""

    def __init__(self) -> None:
        self._items: dict[str, dict[str, np.ndarray]] = {}
        self.pruned: dict[tuple[str, str], tuple] = {}  # (end-effector, object id) -> its pruned surfaces

    def get(self, key: str) -> dict[str, np.ndarray] | None:
        return self._items.get(key)

    def put(self, key: str, kind: str, arrays: Mapping[str, np.ndarray]) -> None:
        self._items[key] = dict(arrays)

    def drop(self, key: str, why: str) -> None:
        self._items.pop(key, None)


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


# -- worker side -----------------------------------------------------------------------------------------------

_WORKER_SETS: OrderedDict[str, SurfaceSet] = OrderedDict()  # surfaces key -> the last few a worker used


def worker_init(parent: int) -> None:
    """A worker leaves Ctrl-C to its parent (which stops it), and ends when its parent (pid ``parent``) is gone: a
    node killed with SIGKILL cannot stop its workers, which would live on, orphaned, holding their memory."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(0)

    threading.Thread(target=watch, name="gra_parent_watch", daemon=True).start()


def _mesh(vertices: np.ndarray, faces: np.ndarray) -> TriangleMesh:
    vertices.setflags(write=False)
    faces.setflags(write=False)
    return TriangleMesh(vertices, faces)


def surfaces_job(vertices: np.ndarray, faces: np.ndarray, contact_radius: float, params: ClusteringParameters,
                  line_radius: float | None, contact_width: float, tolerance: float
                  ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray] | None]:
    """Clustering and the self-pruned regions of one mesh for one end-effector, as records."""
    mesh = _mesh(vertices, faces)
    surface_set = cluster_mesh(mesh, contact_radius, params, line_radius)
    for s in surface_set.surfaces:
        self_pruned_region(s, mesh.triangles, contact_width, tolerance)
    return records.encode_surfaces(surface_set), records.encode_self_pruned(surface_set, contact_width, tolerance)


def solve_job(vertices: np.ndarray, faces: np.ndarray, surfaces_key: str, surfaces: dict[str, np.ndarray],
               oid: str, rotation: np.ndarray, translation: np.ndarray, cuts: dict[str, np.ndarray],
               effector: EndEffector, params: ConstraintParameters) -> dict[str, np.ndarray] | None:
    """Alg. 2 of one object on its pruned surfaces (``cuts``: which surfaces, their regions), as a record."""
    surface_set = _WORKER_SETS.get(surfaces_key)
    if surface_set is None:
        surface_set = _WORKER_SETS[surfaces_key] = records.decode_surfaces(surfaces, _mesh(vertices, faces))
        while len(_WORKER_SETS) > 8:
            _WORKER_SETS.popitem(last=False)
    pose = RigidTransform(rotation, translation)
    pruned = records.decode_cuts(cuts, surface_set, oid, pose)
    _, memo = satisfy_constraints(oid, pose, pruned, effector, params, None)
    portable = export_memo(memo, pruned, effector)
    return None if portable is None else records.encode_solve(portable)


# -- calling side ----------------------------------------------------------------------------------------------

@dataclass
class AnalysisPool:
    """A pool of ``processes`` spawned workers (0 or 1: everything in process), started on first use."""

    processes: int = 2
    _executor: futures.ProcessPoolExecutor | None = field(default=None, init=False, repr=False)
    _lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    @property
    def enabled(self) -> bool:
        return self.processes >= 2

    def executor(self) -> futures.ProcessPoolExecutor:
        with self._lock:
            if self.processes < 2:  # switched off while a run was sending work: that run computes the rest itself
                raise futures.process.BrokenProcessPool("the worker processes were switched off")
            if self._executor is None:
                # every worker is spawned here, with SIGINT blocked (a child inherits the mask): a terminal's
                # Ctrl-C reaches the whole process group, and a worker interrupted while it starts up prints a
                # fatal error; the parent stops its workers itself
                mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
                try:
                    executor = futures.ProcessPoolExecutor(
                        self.processes, mp_context=multiprocessing.get_context("spawn"), initializer=worker_init,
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
            for child in multiprocessing.active_children():  # this process's own spawned children: the workers
                child.terminate()

    def resize(self, processes: int) -> None:
        if processes != self.processes:
            self.discard()
            self.processes = processes

    def shutdown(self) -> None:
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


def prefetch(pool: AnalysisPool, scene: SceneSnapshot, effectors: Sequence[EndEffector], params: GraParameters,
             fresh: Sequence[str], cache: ClusteringCache, disk: DiskStore | None) -> MemoryStore | None:
    """Compute in ``pool`` the records a run would compute for the objects ``fresh`` (solved from scratch), into a
    MemoryStore (and ``disk``); None when the work is too small to send (the run then computes in process)."""
    work: list[tuple[EndEffector, SceneObject]] = []  # the first object of each mesh, per end-effector
    seen: set[tuple[str, str]] = set()
    for effector in effectors:
        for oid in fresh:
            obj = scene.objects[oid]
            if not obj.is_obstacle and (effector.name, obj.mesh.content_hash) not in seen:
                seen.add((effector.name, obj.mesh.content_hash))
                work.append((effector, obj))
    if not pool.enabled or len(work) < 2 or sum(o.mesh.face_count + OBJECT_COST for _, o in work) < MIN_WORK:
        return None
    store = MemoryStore()
    try:
        _Prefetch(pool, scene, params, cache, disk, store).run(work)
    except futures.process.BrokenProcessPool:  # a worker died (killed, out of memory): what came back is used
        pool.discard()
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
            skey = records.surfaces_key(obj.mesh.content_hash, effector.contact_radius, p.clustering,
                                        effector.line_contact_radius)
            if self.cache.contains(obj.mesh, effector.contact_radius, p.clustering, effector.line_contact_radius) \
                    or (self.disk is not None and self.disk.contains(skey)):
                self._solve(effector, obj, skey)
                continue
            mesh = obj.mesh
            job = self.pool.executor().submit(surfaces_job, np.asarray(mesh.vertices), np.asarray(mesh.faces),
                                              effector.contact_radius, p.clustering, effector.line_contact_radius,
                                              effector.contact_width, p.pruning_tolerance)
            self.pending[job] = ("surfaces", effector, obj, skey)
        while self.pending:
            done, _ = futures.wait(self.pending, return_when=futures.FIRST_COMPLETED)
            for job in done:
                kind, effector, obj, key = self.pending.pop(job)
                try:
                    result = job.result()
                except futures.process.BrokenProcessPool:
                    raise
                except Exception:  # a numeric failure: the run computes it in process and reports it
                    continue
                if kind == "surfaces":
                    self._surfaces_back(effector, obj, key, *result)
                elif result is not None:
                    self._keep(key, "solve", result)

    def _keep(self, key: str, kind: str, arrays: dict[str, np.ndarray]) -> None:
        self.store.put(key, kind, arrays)
        if self.disk is not None:
            self.disk.put(key, kind, arrays)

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
        p = self.params
        surface_set = self.cache.get(obj.mesh, effector.contact_radius, p.clustering, effector.line_contact_radius,
                                     self.chain)
        records.load_self_pruned(self.chain, skey, surface_set, effector.contact_width, p.pruning_tolerance)
        pruned = prune_object(obj, surface_set, self.objects, effector.contact_width, p.pruning_tolerance)
        self.store.pruned[(effector.name, obj.id)] = pruned  # the run uses these instead of pruning again
        solve_key = records.solve_key(skey, pruned, effector, p.constraints)
        if not pruned or (self.disk is not None and self.disk.contains(solve_key)):
            return
        encoded = self.encoded.get(skey)
        if encoded is None:
            encoded = self.encoded[skey] = records.encode_surfaces(surface_set)
        mesh, pose = obj.mesh, obj.pose
        job = self.pool.executor().submit(solve_job, np.asarray(mesh.vertices), np.asarray(mesh.faces), skey,
                                          encoded, obj.id, np.asarray(pose.rotation), np.asarray(pose.translation),
                                          records.encode_cuts(pruned), effector, p.constraints)
        self.pending[job] = ("solve", effector, obj, solve_key)
