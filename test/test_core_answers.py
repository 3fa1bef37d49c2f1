"""Requests answered in processes of their own (core.answers): the selection of the calling thread, bit for bit,
generated and from a database; a scene's meshes and a target's results cross once; a process that dies fails its
request with the reason and a new one answers the next."""

from __future__ import annotations

import multiprocessing
import os
import signal
import time

import numpy as np
import pytest
from scenes import box_on_table, scene

from gra_ros.core.analysis import analyze
from gra_ros.core.answers import AnswerError, AnswerPool
from gra_ros.core.grasps import Grasp, PackedGrasps
from gra_ros.core.parallel import ANSWER_PROCESS_NAME
from gra_ros.core.scene import SceneObject, SceneSnapshot
from gra_ros.core.selection import Selection, select_end_effector
from gra_ros.core.transforms import RigidTransform


def _clutter(left_y: float = 0.11) -> SceneSnapshot:
    return scene(box_on_table("target", (0.06, 0.06, 0.1)), box_on_table("left", (0.05, 0.05, 0.12), y=left_y),
                 box_on_table("right", (0.05, 0.05, 0.12), x=0.12))


def _digest(selection: Selection) -> list:
    """Everything a client reads of a selection, exactly (poses and contacts as bytes)."""
    return [selection.selected] + [
        (r.name, r.feasible, r.reason, r.graspable_area, r.surface_count, r.valid_grasp_count,
         [(g.grasp_mode, g.pose.matrix.tobytes(), g.contacts.tobytes(), g.aperture, g.score) for g in r.grasps])
        for r in selection.reports]


@pytest.fixture
def pool():
    answers = AnswerPool(2)
    yield answers
    answers.close()


def test_answers_in_processes_are_those_of_the_calling_thread(end_effectors, pool: AnswerPool) -> None:
    snap = _clutter()
    r = analyze(snap, end_effectors)

    def both(**kw) -> tuple[Selection, Selection]:
        here = select_end_effector(snap, r, "target", end_effectors, **kw)
        there = select_end_effector(snap, r, "target", end_effectors, reports=lambda jobs: pool.reports(snap, jobs),
                                    **kw)
        return here, there

    here, there = both(n_samples=200, seed=3)
    assert here.selected and _digest(there) == _digest(here)
    meshes = len({o.mesh.content_hash for o in snap.objects.values()})
    assert pool.meshes_sent == 2 * meshes  # two processes, one job each: every mesh, once each

    # a database (object frame): the generated grasps given back, plus one that lies on no surface
    inv = snap.objects["target"].pose.inverse()
    database = [Grasp(g.end_effector, g.grasp_mode, inv.compose(g.pose), g.aperture, inv.apply(g.contacts), g.score)
                for rep in here.reports for g in rep.grasps[:20]]
    database.append(Grasp(database[0].end_effector, database[0].grasp_mode, RigidTransform(np.eye(3), [0.3, 0, 0]),
                          database[0].aperture, database[0].contacts + np.array([0.3, 0.0, 0.0]), 0.0))
    here, there = both(candidates=database)
    assert here.reports[0].valid_grasp_count > 0 and _digest(there) == _digest(here)
    assert pool.results_sent == 2  # the same results as before: sent by reference
    packed_here, packed_there = both(candidates=PackedGrasps.of(database))  # as a request's database comes
    assert _digest(packed_here) == _digest(packed_there) == _digest(here)

    # the scene moves (a new version, the same meshes): only poses travel, and the answer follows the move
    moved = _clutter(left_y=0.2)
    moved = SceneSnapshot(moved.objects, moved.frame_id, version=snap.version + 1)
    r2 = analyze(moved, end_effectors, previous=r)
    here = select_end_effector(moved, r2, "target", end_effectors, n_samples=200, seed=3)
    there = select_end_effector(moved, r2, "target", end_effectors, n_samples=200, seed=3,
                                reports=lambda jobs: pool.reports(moved, jobs))
    assert _digest(there) == _digest(here) and pool.meshes_sent == 2 * meshes


def test_a_dead_answer_process_fails_its_request_with_the_reason_and_is_replaced(end_effectors) -> None:
    snap = scene(box_on_table("target", (0.06, 0.06, 0.1)))
    r = analyze(snap, end_effectors)
    pool = AnswerPool(1)
    try:
        def ask() -> Selection:
            return select_end_effector(snap, r, "target", end_effectors, n_samples=100,
                                       reports=lambda jobs: pool.reports(snap, jobs))

        first = ask()
        children = _answer_processes()
        assert len(children) == 1
        os.kill(children[0].pid, signal.SIGKILL)  # as a crash in a native library would end it
        with pytest.raises(AnswerError, match="gra_answers_0 ended by SIGKILL"):
            ask()
        assert _digest(ask()) == _digest(first)  # a new process, the same answer
    finally:
        pool.close()
    assert not _answer_processes()


def test_an_obstacle_flag_or_a_new_mesh_reaches_the_answer_processes(end_effectors, pool: AnswerPool) -> None:
    """The held scene is the one sent: an object that turns into an obstacle, or gets a new mesh under the same
    id, is seen so (the answer equals the calling thread's on the new scene)."""
    snap = _clutter()
    r = analyze(snap, end_effectors)
    select_end_effector(snap, r, "target", end_effectors, n_samples=50, reports=lambda jobs: pool.reports(snap, jobs))
    left = snap.objects["left"]
    bigger = box_on_table("left", (0.05, 0.07, 0.12), y=0.1)
    changed = SceneSnapshot({**snap.objects, "left": bigger,
                             "right": SceneObject("right", snap.objects["right"].mesh, snap.objects["right"].pose,
                                                  True)}, snap.frame_id, snap.version + 1)
    assert bigger.mesh.content_hash != left.mesh.content_hash
    r2 = analyze(changed, end_effectors, previous=r)
    here = select_end_effector(changed, r2, "target", end_effectors, n_samples=200, seed=1)
    there = select_end_effector(changed, r2, "target", end_effectors, n_samples=200, seed=1,
                                reports=lambda jobs: pool.reports(changed, jobs))
    assert _digest(there) == _digest(here)


def _answer_processes() -> list:
    return [c for c in multiprocessing.active_children() if c.name.startswith(ANSWER_PROCESS_NAME)]


def test_fewer_processes_wanted_stop_at_the_next_prime(pool: AnswerPool) -> None:
    snap = _clutter()
    pool.prime(snap)
    assert len(_answer_processes()) == 2 and pool.meshes_sent == 2 * 3
    pool.prime(snap)  # nothing new: nothing sent
    assert pool.meshes_sent == 2 * 3
    pool.resize(1)
    pool.prime(snap)
    assert len(_answer_processes()) == 1
    pool.resize(0)
    pool.prime(snap)
    assert not _answer_processes() and not pool.enabled


def test_started_processes_answer_and_stop_with_exit_status_0(end_effectors) -> None:
    """``start`` brings the processes up before any scene or request, and they answer as the calling thread does;
    asked to stop, each leaves by itself with exit status 0 (one that did not within the wait is killed: -9)."""
    snap = scene(box_on_table("target", (0.06, 0.06, 0.1)))
    r = analyze(snap, end_effectors)
    pool = AnswerPool(2)
    try:
        pool.start()
        children = _answer_processes()
        assert len(children) == 2 and all(c.is_alive() for c in children)
        there = select_end_effector(snap, r, "target", end_effectors, n_samples=100, seed=3,
                                    reports=lambda jobs: pool.reports(snap, jobs))
        assert _answer_processes() == children
    finally:
        pool.close()
    assert [c.exitcode for c in children] == [0, 0]
    assert _digest(there) == _digest(select_end_effector(snap, r, "target", end_effectors, n_samples=100, seed=3))


def test_closing_while_a_scene_is_being_sent_garbles_nothing(capfd) -> None:
    """A node stopped (Ctrl-C) while the analysis thread still sends a new scene to the answer processes: the stop
    must not be written into the pipe beside the scene (the process read garbage and died with a traceback)."""
    import threading

    import trimesh

    from gra_ros.core.mesh import mesh_from_arrays

    sphere = trimesh.creation.icosphere(subdivisions=7, radius=0.05)  # 328k faces: ~12 MB through each pipe
    big = SceneObject("big", mesh_from_arrays(sphere.vertices, sphere.faces), RigidTransform.identity())
    answers = AnswerPool(2)
    failed: list[BaseException] = []

    def send() -> None:
        try:
            answers.prime(SceneSnapshot.of([big]))
        except BaseException as exc:  # the sender must see a closed pool, not a pipe closed under its write
            failed.append(exc)

    sending = threading.Thread(target=send)
    sending.start()
    time.sleep(0.3)  # the processes are still starting: the scene waits in the pipes
    answers.close()
    sending.join(10.0)
    assert not sending.is_alive() and not _answer_processes() and not failed, failed
    err = capfd.readouterr().err
    assert "Traceback" not in err and "UnpicklingError" not in err, err


def test_closing_while_a_prime_starts_the_processes_leaves_none_behind(monkeypatch) -> None:
    """A Ctrl-C while the analysis thread is still starting the answer processes: close must stop those too (it
    once took the list before they were in it, and they lived on after the node, holding its terminal output)."""
    import threading

    from gra_ros.core import answers as answers_module

    started = threading.Event()
    real_init = answers_module._Answerer.__init__

    def slow_init(self, index: int, context) -> None:  # starting a process takes a while on a busy machine
        started.set()
        time.sleep(0.3)
        real_init(self, index, context)

    monkeypatch.setattr(answers_module._Answerer, "__init__", slow_init)
    answers = AnswerPool(2)
    sending = threading.Thread(target=answers.prime, args=(_clutter(),))
    sending.start()
    assert started.wait(10.0)
    answers.close()
    sending.join(10.0)
    assert not sending.is_alive()
    deadline = time.monotonic() + 5.0
    while _answer_processes() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not _answer_processes(), _answer_processes()
    answers.prime(_clutter())  # closed: a later prime starts nothing either
    assert not _answer_processes()


def _parent_of(pid: int) -> int:
    with open(f"/proc/{pid}/stat") as f:
        return int(f.read().rsplit(")", 1)[1].split()[1])


def test_helpers_are_forked_by_one_server_that_is_this_processs_child(end_effectors) -> None:
    """Answer processes and analysis workers come from one fork server (children.helper_context): their parent is
    the server, whose parent is this process, and it is the multiprocessing fork server (a fresh interpreter,
    never a fork of this process with its threads). Their answers are those of the calling thread."""
    from gra_ros.core.parallel import AnalysisPool, warm_up_pool

    snap = scene(box_on_table("target", (0.06, 0.06, 0.1)))
    r = analyze(snap, end_effectors)
    answers, workers = AnswerPool(2), AnalysisPool(2)
    try:
        answers.start()
        warm_up_pool(workers)
        helpers = [c.pid for c in multiprocessing.active_children()]
        assert len(helpers) == 4, helpers
        (server,) = {_parent_of(pid) for pid in helpers}
        assert server != os.getpid() and _parent_of(server) == os.getpid()
        with open(f"/proc/{server}/cmdline", "rb") as f:
            assert b"multiprocessing.forkserver" in f.read()
        there = select_end_effector(snap, r, "target", end_effectors, n_samples=100, seed=2,
                                    reports=lambda jobs: answers.reports(snap, jobs))
    finally:
        answers.close()
        workers.shutdown()
    assert _digest(there) == _digest(select_end_effector(snap, r, "target", end_effectors, n_samples=100, seed=2))


_BROKEN_SERVER = """
import multiprocessing, os, sys
sys.path.insert(0, sys.argv[1])
from gra_ros.core import children
from gra_ros.core.answers import AnswerPool
if __name__ == "__main__":
    children.HELPER_PRELOAD = "broken_preload"  # raises at import: the fork server dies before it serves
    pool = AnswerPool(1)
    pool.start()
    (child,) = multiprocessing.active_children()
    with open(f"/proc/{child.pid}/stat") as f:
        parent = int(f.read().rsplit(")", 1)[1].split()[1])
    print(parent == os.getpid(), children.helper_context().get_start_method(), flush=True)
    pool.close()
"""


def test_helpers_are_spawned_as_before_where_the_fork_server_cannot_start(tmp_path) -> None:
    """A fork server that cannot start (here its preload raises) leaves the helpers spawned by this process."""
    import subprocess
    import sys

    (tmp_path / "broken_preload.py").write_text("raise RuntimeError('no core here')\n")
    script = tmp_path / "owner.py"
    script.write_text(_BROKEN_SERVER)
    out = subprocess.run([sys.executable, str(script), str(tmp_path)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.split() == ["True", "spawn"], out.stdout + out.stderr[-2000:]
