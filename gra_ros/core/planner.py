"""The grasp planner behind the node: one object that analyses scene snapshots and answers selection requests.

It holds what both share and what is worth keeping between calls (the clustering cache, one collision checker per
scene version) and takes plain values: a snapshot, the settings' end-effectors and parameters, a
``SelectionRequest``. Anything wrong with a request raises ``RequestError`` with the message a client sees; the
node only converts messages and never decides anything here. Thread-safe: the analysis thread and the service
use it at the same time.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

from .analysis import AnalysisResult, GraParameters, analyze
from .answers import AnswerError, AnswerPool
from .children import start_helper_server
from .clustering import ClusteringCache
from .collision import BVH_CACHE, SceneCollisionChecker
from .constraints import ORIENTED_MATCH
from .errors import GraError
from .grasps import Grasp, PackedGrasps, candidate_problem
from .mcg import EndEffector
from .motions import MotionLimits
from .parallel import AnalysisPool, Background
from .scene import SceneSnapshot
from .selection import Selection, select_end_effector
from .store import DiskStore


class RequestError(GraError):
    """A selection request that cannot be answered as asked; the message says why and what would work."""


@dataclass(frozen=True, kw_only=True)
class SelectionRequest:
    """What a client asks: a target, optionally a subset of end-effectors and a database of candidate grasps
    (object frame; none: grasps are generated with N = ``n_samples`` and Theta = ``theta``, radians), the
    approach limit and motions every returned grasp must pass (``limits``), and how many grasps to keep."""

    target_id: str
    end_effectors: tuple[str, ...] = ()
    candidates: tuple[Grasp, ...] | PackedGrasps = ()  # a request's database, object frame
    n_samples: int = 500
    theta: float = 0.2617993877991494
    seed: int = 0
    limits: MotionLimits = field(default_factory=MotionLimits)
    max_grasps: int = 0  # grasps kept per end-effector (best first; the valid count is of all); 0: all


class GraspPlanner:
    def __init__(self, cache: ClusteringCache | None = None) -> None:
        self.cache = cache or ClusteringCache()
        self.disk: DiskStore | None = None  # the persistent cache (``use_disk``)
        self.pool = AnalysisPool(0)  # worker processes for cold work (``use_processes``)
        self.background: Background | None = None  # incremental runs leave cold work to the pool (``work_behind``)
        self.answers = AnswerPool(0)  # processes answering the end-effectors of a request (``answer_in``)
        self._checker: tuple[int, SceneCollisionChecker] | None = None
        self._lock = threading.Lock()

    def use_processes(self, processes: int) -> None:
        """Compute cold work (new meshes, objects with nothing to start from) in this many worker processes."""
        self.pool.resize(processes)

    def answer_in(self, processes: int) -> None:
        """Answer each end-effector of a request in one of this many processes, side by side (0: in the calling
        thread, one after the other)."""
        self.answers.resize(processes)

    def start_answers(self) -> None:
        """Start the answer processes now, ahead of the first scene, on a thread of their own (the helpers' fork
        server may still be importing the core, ~1 s, which the caller need not wait for)."""
        threading.Thread(target=self.answers.start, name="gra_answers_start", daemon=True).start()

    def start_helpers(self) -> None:
        """Start the helpers' fork server now when the worker processes are on (it imports the core, ~1 s, beside
        the caller's own start): a first scene with cold work then finds its workers' server ready instead of
        waiting for it, and the answer processes after it too."""
        if self.pool.enabled:
            start_helper_server()

    def prepare_answers(self, snapshot: SceneSnapshot) -> None:
        """Hand ``snapshot`` to the answer processes ahead of the next request (they build its BVHs now)."""
        self.answers.prime(snapshot)

    def work_behind(self, on_done: Callable[[], None]) -> None:
        """From now on an incremental ``analyse`` leaves its cold work to the pool (when there is one) and returns
        without those objects (``AnalysisResult.pending``); ``on_done`` is called when a job came back (then
        analyse again)."""
        self.background = Background(self.pool, on_done)

    def close(self) -> None:
        """Stop the worker and answer processes (a job in progress is abandoned)."""
        self.pool.shutdown()
        self.answers.close()

    def use_disk(self, directory: Path | None, max_bytes: int, warn: Callable[[str], None]) -> None:
        """Read and fill the persistent cache in ``directory`` (None: none); reopened only when it moves."""
        old = self.disk
        if old is not None and directory is not None and old.directory == directory:
            old.resize(max_bytes)
            return
        self.disk = None if directory is None else DiskStore(directory, max_bytes, warn)
        if old is not None:
            old.close()

    def analyse(self, snapshot: SceneSnapshot, effectors: Sequence[EndEffector], params: GraParameters,
                previous: AnalysisResult | None = None) -> AnalysisResult:
        """GRA of every target of the snapshot, incremental on ``previous``; the caches keep this scene's meshes
        and may release every other."""
        BVH_CACHE.keep(frozenset(o.mesh.content_hash for o in snapshot.objects.values()))  # (analyze keeps its own)
        return analyze(snapshot, effectors, params, previous=previous, cache=self.cache, disk=self.disk,
                       pool=self.pool, background=self.background)

    def disk_counts(self) -> tuple[int, int]:
        """(entries read, entries written) by the persistent cache so far; (0, 0) without one."""
        disk = self.disk
        return (0, 0) if disk is None else (disk.hits, disk.writes)

    def cache_bytes(self) -> int:
        """What the caches hold now (estimated), bytes."""
        return self.cache.store.bytes + BVH_CACHE.bytes + ORIENTED_MATCH.bytes

    def limit_memory(self, megabytes: float) -> None:
        """Bound the caches to about ``megabytes`` in all: a 16th (at most 64 MiB) for MATCH shared by orientation,
        of the rest 2/3 clustering and memos, 1/3 BVHs."""
        total = int(megabytes * (1 << 20))
        shared = min(total // 16, 64 << 20)
        ORIENTED_MATCH.resize(max_bytes=shared)
        self.cache.store.resize(max_bytes=2 * (total - shared) // 3)
        BVH_CACHE.resize(max_bytes=(total - shared) // 3)

    def checker(self, snapshot: SceneSnapshot) -> SceneCollisionChecker:
        """One collision checker per scene version (BVHs are cached per mesh; this reuses the broad phase too)."""
        with self._lock:
            if self._checker is None or self._checker[0] != snapshot.version:
                self._checker = (snapshot.version, SceneCollisionChecker(snapshot))
            return self._checker[1]

    def select(self, snapshot: SceneSnapshot, effectors: Sequence[EndEffector], params: GraParameters,
               request: SelectionRequest, latest: AnalysisResult | None = None) -> Selection:
        """Sec. V-C for the request's target; ``latest``: the analysis thread's newest result (reused where the
        scene has not changed since)."""
        chosen = self._chosen(snapshot, effectors, request)
        problem = candidate_problem(request.candidates, chosen)
        if problem:
            raise RequestError(f"request rejected: {problem}")
        names = tuple(e.name for e in chosen)
        previous = latest if latest is not None and latest.end_effectors == names else None
        try:
            result = analyze(snapshot, chosen, params, targets=[request.target_id], previous=previous,
                             cache=self.cache, disk=self.disk)
            failed = result.failures.get(request.target_id)
            if failed:
                raise RequestError(f"'{request.target_id}' could not be analysed ({failed}); it is skipped until "
                                   "its mesh or pose changes")
            answers = self.answers
            return select_end_effector(
                snapshot, result, request.target_id, chosen, n_samples=request.n_samples, theta=request.theta,
                candidates=request.candidates, seed=request.seed,
                checker=None if answers.enabled else self.checker(snapshot),
                normal_tolerance=params.constraints.normal_tolerance, limits=request.limits, keep=request.max_grasps,
                reports=(lambda jobs: answers.reports(snapshot, jobs)) if answers.enabled else None)
        except RequestError:
            raise
        except AnswerError as exc:
            raise RequestError(f"request failed on '{request.target_id}': {exc}") from exc
        except GraError as exc:
            raise RequestError(f"request rejected: {exc}") from exc
        except Exception as exc:  # a numeric failure on this target: an answer, never a dead node
            raise RequestError(f"request failed on '{request.target_id}': {type(exc).__name__}: {exc}") from exc

    @staticmethod
    def _chosen(snapshot: SceneSnapshot, effectors: Sequence[EndEffector],
                request: SelectionRequest) -> list[EndEffector]:
        if not snapshot.objects:
            raise RequestError("the scene is empty: publish ObjectMesh messages on 'objects' (or set scene_file)")
        target = snapshot.objects.get(request.target_id)
        if target is None:
            raise RequestError(f"unknown target_id '{request.target_id}'; objects in the scene: "
                               f"{sorted(snapshot.targets)}")
        if target.is_obstacle:
            raise RequestError(f"'{request.target_id}' is an obstacle and cannot be a target; choose one of "
                               f"{sorted(snapshot.targets)}")
        known = {e.name: e for e in effectors}
        unknown = [n for n in request.end_effectors if n not in known]
        if unknown:
            raise RequestError(f"unknown end-effectors {unknown}; configured: {sorted(known)}")
        return [known[n] for n in request.end_effectors] if request.end_effectors else list(effectors)
