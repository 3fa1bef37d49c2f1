"""Selection answers in processes of their own: each end-effector's part of a request (``selection.ReportJob``)
is answered in one of ``processes`` answer processes, all at once.

Why: 500 sampled grasps are ~0.1 s of Python per end-effector. In the node's process that time holds the GIL the
analysis thread needs (under a 100 Hz tracker and a request every 0.5 s both wanted it about half the time, and
pose -> markers slowed down by as much), and the end-effectors, answered one after the other, leave the second
core idle. Here the calling thread waits without the GIL while the end-effectors are answered side by side.

Each process holds the meshes of the last scene it was sent (by content hash; a mesh crosses once), their BVHs,
and the scene objects whose pose did not change, so a request carries the poses, the target's results and the
jobs. ``prime`` sends a changed scene ahead of the next request (BVHs are built then, not in the call). The
answers are those of the calling process: the same code on the same values, each end-effector with its own
generator seeded by the request. Processes are forked by the helpers' fork server (``children.helper_context``, a
fresh interpreter with the core loaded; the node itself is never forked: its DDS threads must not be copied)
and run at the caller's priority; one that dies (a native library crashing on some input) fails that request
with the reason, and a new one is started for the next: the caller never goes down with it.
"""

from __future__ import annotations

import contextlib
import itertools
import os
import signal
import threading
import time
import weakref
from collections import OrderedDict
from dataclasses import dataclass, replace
from multiprocessing.context import BaseContext
from typing import NamedTuple, Sequence

import numpy as np

from . import proximity, touch
from .analysis import ObjectResult
from .children import helper_context, name_process, worker_init
from .collision import BVH_CACHE, SceneCollisionChecker
from .errors import GraError
from .grasps import Grasp, PackedGrasps
from .mesh import TriangleMesh
from .parallel import ANSWER_PROCESS_NAME
from .scene import SceneObject, SceneSnapshot
from .selection import EndEffectorReport, ReportJob, effector_report
from .transforms import RigidTransform

SPARE_BYTES = 128 << 20  # an answer process's BVHs of meshes no longer in its scene, at most (estimated)
STOP_WAIT_S = 0.5  # how long the processes asked to stop have, together, before they are killed
CLOSE_WAIT_S = 0.2  # how long ``close`` waits for a prime or a request to finish writing before terminating
RESULTS_HELD = 8  # target results an answer process keeps (a few MB each), least recently used first out


class AnswerError(Exception):
    """A request's computation failed in its answer process (an exception there, or the process ended)."""


class Placement(NamedTuple):
    """One object of a scene as sent to an answer process: its mesh by content hash, its pose."""

    id: str
    mesh_hash: str
    pose: RigidTransform
    is_obstacle: bool


@dataclass(frozen=True, kw_only=True)
class SceneUpdate:
    """A scene for an answer process: every object placed, and the meshes it does not hold yet."""

    version: int
    frame_id: str
    placements: tuple[Placement, ...]
    meshes: dict[str, tuple[np.ndarray, np.ndarray]]  # content hash -> (vertices, faces) of the new meshes


def _unpacked(job: ReportJob, packed: PackedGrasps | tuple[Grasp, ...]) -> ReportJob:
    return replace(job, candidates=packed.grasps() if isinstance(packed, PackedGrasps) else packed)


# -- answer process side ----------------------------------------------------------------------------------------

class _Held:
    """What an answer process keeps between requests: the last scene's meshes, objects and collision checker."""

    def __init__(self) -> None:
        self.meshes: dict[str, TriangleMesh] = {}
        self.objects: dict[str, SceneObject] = {}
        self.scene: SceneSnapshot | None = None
        self.checker: SceneCollisionChecker | None = None
        self.key: tuple = ()
        self.results: OrderedDict[int, ObjectResult] = OrderedDict()  # by token (``_Answerer.result_ref``)

    def result(self, ref: tuple) -> ObjectResult:
        if ref[0] == "held":
            self.results.move_to_end(ref[1])
            return self.results[ref[1]]
        self.results[ref[1]] = ref[2]
        if len(self.results) > RESULTS_HELD:
            self.results.popitem(last=False)
        return ref[2]

    def update(self, update: SceneUpdate) -> tuple[SceneSnapshot, SceneCollisionChecker]:
        key = tuple((p.id, p.mesh_hash, p.is_obstacle, p.pose.matrix.tobytes()) for p in update.placements)
        if self.scene is not None and self.checker is not None and key == self.key and not update.meshes:
            return self.scene, self.checker  # the scene held (however it is numbered)

        # the meshes of this scene: the ones held, and the new ones
        live = {p.mesh_hash for p in update.placements}
        meshes = {h: m for h, m in self.meshes.items() if h in live}
        for h, (vertices, faces) in update.meshes.items():
            vertices.setflags(write=False)
            faces.setflags(write=False)
            meshes[h] = TriangleMesh(vertices, faces)
        BVH_CACHE.keep(frozenset(live))  # the live scene's entries stay; the others go first (``SPARE_BYTES``)
        touch.SAMPLES.keep(frozenset(live))

        # objects that did not change keep their scene-frame caches (triangles, bounds)
        objects = {}
        for p in update.placements:
            old = self.objects.get(p.id)
            mesh = meshes[p.mesh_hash]
            same = old is not None and old.mesh is mesh and old.is_obstacle == p.is_obstacle \
                and np.array_equal(old.pose.matrix, p.pose.matrix)
            objects[p.id] = old if same else SceneObject(p.id, mesh, p.pose, p.is_obstacle)
        self.meshes, self.objects, self.key = meshes, objects, key
        self.scene = SceneSnapshot(objects, update.frame_id, update.version)
        self.checker = SceneCollisionChecker(self.scene)
        return self.scene, self.checker


def serve(conn, parent: int) -> None:
    """An answer process: ("scene", SceneUpdate) is taken in without a reply; ("answer", SceneUpdate, jobs) is
    answered with ("reports", [EndEffectorReport]), ("rejected", message) or ("failed", message); a job comes
    with a reference to its result and its candidates packed beside it."""
    worker_init(parent, niceness=0)
    name_process(ANSWER_PROCESS_NAME)
    BVH_CACHE.resize(max_bytes=SPARE_BYTES)  # beyond the live scene's (always kept): little, meshes come and go
    touch.SAMPLES.resize(max_bytes=SPARE_BYTES // 4)
    proximity.compile_kernels()
    touch.compile_kernels()
    held = _Held()
    while True:
        try:
            message = conn.recv()
        except (EOFError, OSError):
            return
        kind = message[0]
        if kind == "stop":  # nothing to flush or hand back: skip the interpreter's teardown (~0.35 s here)
            conn.close()
            os._exit(0)
        try:
            # the results first, in order, whatever fails after: the LRU stays the caller's
            jobs = [(job, held.result(ref), packed) for job, ref, packed in message[2]] if kind == "answer" else []
            scene, checker = held.update(message[1])
            if kind == "scene":  # ahead of the requests: the fingers' surface samples of every target
                for o in scene.objects.values():
                    if not o.is_obstacle:
                        touch.surface_samples(o.mesh)
            if kind == "answer":
                jobs = [_unpacked(replace(job, result=result), packed) for job, result, packed in jobs]
                conn.send(("reports", [effector_report(scene, job, checker) for job in jobs]))
        except GraError as exc:
            if kind == "answer":
                conn.send(("rejected", str(exc)))
        except Exception as exc:  # the request fails with its reason; the process serves the next one
            if kind == "answer":
                conn.send(("failed", f"{type(exc).__name__}: {exc}"))


# -- calling side -------------------------------------------------------------------------------------------------

class _Answerer:
    """One answer process and what it holds (the mesh hashes of the last scene sent to it)."""

    def __init__(self, index: int, context: BaseContext) -> None:
        self.conn, child = context.Pipe()
        self.process = context.Process(target=serve, args=(child, os.getpid()), name=f"{ANSWER_PROCESS_NAME}_{index}",
                                       daemon=True)
        # SIGINT blocked while it starts (a child inherits the mask): a terminal's Ctrl-C reaches the whole process
        # group, and a child interrupted while it starts prints a fatal error; the parent stops its children
        mask = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
        try:
            self.process.start()
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        child.close()
        self.held: frozenset[str] = frozenset()  # the mesh hashes of the last scene sent
        self.results: OrderedDict[int, None] = OrderedDict()  # the results it holds (the same LRU as there)

    def update(self, scene: SceneSnapshot) -> SceneUpdate:
        """The scene as this process needs it (only the meshes it lacks); it holds exactly these meshes after."""
        placements = tuple(Placement(o.id, o.mesh.content_hash, o.pose, o.is_obstacle) for o in scene.objects.values())
        meshes = {o.mesh.content_hash: (o.mesh.vertices, o.mesh.faces) for o in scene.objects.values()
                  if o.mesh.content_hash not in self.held}
        self.held = frozenset(p.mesh_hash for p in placements)
        return SceneUpdate(version=scene.version, frame_id=scene.frame_id, placements=placements, meshes=meshes)

    def result_ref(self, token: int, result: ObjectResult) -> tuple:
        """``result`` as this process gets it: by its token when it holds it (both sides keep the same LRU of
        ``RESULTS_HELD``), else whole, without what only the caller's analysis needs (pruned surfaces, Alg. 2's
        memo). A target asked about again costs no transfer, and its subsurfaces' caches live on there."""
        if token in self.results:
            self.results.move_to_end(token)
            return ("held", token)
        self.results[token] = None
        if len(self.results) > RESULTS_HELD:
            self.results.popitem(last=False)
        return ("new", token, replace(result, pruned=(), memo=None, solved_with=None))

    def ended(self) -> str:
        """How the process ended (it is reaped here)."""
        self.process.join(1.0)
        code = self.process.exitcode
        if code is None:
            self.process.kill()
            self.process.join(1.0)
            return "stopped answering"
        if code < 0:
            with contextlib.suppress(ValueError):
                return f"ended by {signal.Signals(-code).name}"
        return f"ended with exit status {code}"


def _close_all(answerers: Sequence[_Answerer], own_pipes: bool = True) -> None:
    """Ask every process to stop, then wait for them together (briefly; one that does not stop is killed).
    ``own_pipes`` False: another thread may still be writing to their pipes; the processes are terminated instead
    of asked, and the pipes are left open to that thread (closed under its write, it fails with a TypeError)."""
    for a in answerers:
        if not own_pipes:
            a.process.terminate()
            continue
        with contextlib.suppress(OSError, ValueError):
            a.conn.send(("stop",))
    deadline = time.monotonic() + STOP_WAIT_S  # one wait for all (one still starting reads "stop" only after)
    for a in answerers:
        a.process.join(max(0.0, deadline - time.monotonic()))
    for a in answerers:
        if a.process.is_alive():
            a.process.kill()
            a.process.join(1.0)
        if own_pipes:
            a.conn.close()


class AnswerPool:
    """``processes`` answer processes (0: every report in the calling thread), started on first use and kept.
    ``reports`` may be called from one thread at a time per pool (the node answers requests in order); ``prime``
    from any other (it skips while a request is answered); ``resize`` and ``close`` from any."""

    def __init__(self, processes: int = 0) -> None:
        self.processes = processes
        self._answerers: list[_Answerer] = []
        self._busy = threading.Lock()  # held while a request or a prime talks to the processes
        self._members = threading.Lock()  # held while the list of processes changes (briefly: close takes it too)
        self._closed = False
        self._started = 0  # processes started so far (their names count up)
        self._tokens: weakref.WeakKeyDictionary[ObjectResult, int] = weakref.WeakKeyDictionary()
        self._counter = itertools.count()
        self.meshes_sent = 0  # meshes sent to the processes so far (each crosses once per process)
        self.results_sent = 0  # target results sent whole (one asked about again goes by reference)

    @property
    def enabled(self) -> bool:
        return self.processes >= 1 and not self._closed

    def resize(self, processes: int) -> None:
        """Use this many processes from the next request (or ``prime``) on; one being answered finishes first."""
        self.processes = processes

    def close(self) -> None:
        """Stop the processes (a request being answered fails: its process is gone). A "stop" is only written
        while no prime or request writes to the pipes: written beside a scene, it garbled both (the process read
        garbage and died with a traceback, on a Ctrl-C right after a start). Otherwise the processes are
        terminated first, so that the writer's send fails at once and it lets go of the pipes."""
        with self._members:  # from now on no process is started (one started after this would live on)
            self._closed = True
            answerers, self._answerers = self._answerers, []
        free = self._busy.acquire(timeout=CLOSE_WAIT_S)
        if not free:
            for a in answerers:
                a.process.terminate()
            free = self._busy.acquire(timeout=CLOSE_WAIT_S)
        try:
            _close_all(answerers, own_pipes=free)
        finally:
            if free:
                self._busy.release()

    def _ready(self) -> list[_Answerer]:
        """(busy held) The processes, started or stopped to match ``processes``; none once closed. The helpers'
        fork server is waited for before the members' lock is taken (``close`` takes it)."""
        context = None
        if len(self._answerers) < self.processes:
            context = helper_context(cancelled=lambda: self._closed)
        with self._members:
            if self._closed:
                return []
            if len(self._answerers) > self.processes:
                _close_all(self._answerers[self.processes:])
                del self._answerers[self.processes:]
            while context is not None and len(self._answerers) < self.processes:
                self._answerers.append(_Answerer(self._started, context))
                self._started += 1
            return list(self._answerers)

    def _result_ref(self, a: _Answerer, result: ObjectResult) -> tuple:
        """``result`` for ``a``, by a number per result object (results are immutable: the same object is the
        same result)."""
        token = self._tokens.get(result)
        if token is None:
            token = self._tokens[result] = next(self._counter)
        ref = a.result_ref(token, result)
        self.results_sent += ref[0] == "new"
        return ref

    def _update(self, a: _Answerer, scene: SceneSnapshot) -> SceneUpdate:
        update = a.update(scene)
        self.meshes_sent += len(update.meshes)
        return update

    def start(self) -> None:
        """Start the processes now (they start while the caller waits for a scene: forked by the helpers' fork
        server, which may still be importing the core, ~1 s), unless a request or a prime is under way; else the
        first ``prime`` or request starts them."""
        if self._closed or not self._busy.acquire(blocking=False):
            return
        try:
            self._ready()
        finally:
            self._busy.release()

    def prime(self, scene: SceneSnapshot) -> None:
        """Send ``scene`` to every process that lacks one of its meshes (its BVHs and collision checker get ready
        there, not in the next request), unless a request is being answered (it brings the scene itself). Moves
        alone are not sent: the next request brings the poses. Processes no longer wanted (``resize``) stop here."""
        if self._closed or not self._busy.acquire(blocking=False):
            return
        try:
            hashes = {o.mesh.content_hash for o in scene.objects.values()}
            for a in self._ready():
                if not hashes <= a.held:
                    with contextlib.suppress(OSError, ValueError):
                        a.conn.send(("scene", self._update(a, scene)))
        finally:
            self._busy.release()

    def reports(self, scene: SceneSnapshot, jobs: Sequence[ReportJob]) -> list[EndEffectorReport]:
        """The reports of ``jobs`` (in their order), job i answered by process i mod ``processes``. Raises
        ``GraError`` for a request the computation rejects, ``AnswerError`` when it failed."""
        with self._busy:
            answerers = self._ready()
            if not answerers:
                raise AnswerError("the node is shutting down" if self._closed else "no answer processes")
            shares = [list(range(k, len(jobs), len(answerers))) for k in range(len(answerers))]

            # send every share, then collect every reply (the replies of the others are read even after a
            # failure: a reply left in a pipe would answer the next request)
            sent: list[tuple[_Answerer, list[int]]] = []
            for a, share in zip(answerers, shares, strict=True):
                if not share:
                    continue
                # a job travels without its result (a reference to it instead) and with its candidates packed
                mine = [(replace(jobs[i], result=None, candidates=()), self._result_ref(a, jobs[i].result),
                         PackedGrasps.of(jobs[i].candidates)) for i in share]
                with contextlib.suppress(OSError, ValueError):  # it ended: the receive below says how
                    a.conn.send(("answer", self._update(a, scene), mine))
                sent.append((a, share))
            out: list[EndEffectorReport | None] = [None] * len(jobs)
            problems: list[Exception] = []
            for a, share in sent:
                try:
                    kind, payload = a.conn.recv()
                except (EOFError, OSError):
                    if self._closed:
                        problems.append(AnswerError("the node is shutting down"))
                        continue
                    problems.append(AnswerError(f"the answer process {a.process.name} {a.ended()} while "
                                                 "answering; a new one answers the next request"))
                    self._answerers.remove(a)  # the next request starts a new one
                    continue
                if kind == "reports":
                    for i, report in zip(share, payload, strict=True):
                        out[i] = report
                else:
                    problems.append(GraError(payload) if kind == "rejected" else AnswerError(payload))
            if problems:
                raise problems[0]
            return out  # type: ignore[return-value]
