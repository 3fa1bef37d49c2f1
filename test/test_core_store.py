"""The persistent cache: bounded, shared between processes, damage detected, and results restored exactly.

The reference of every restore test is a fresh analysis with no cache at all: a restored result must be the same
bytes (triangles, 2-D regions as WKB, their precision grids), and what follows from it (an incremental run after a
move, the grasps of a selection) must be the same as what follows from the fresh one.
"""

from __future__ import annotations

import multiprocessing
import shutil
import sqlite3
import time
from pathlib import Path

import numpy as np
import pytest
import shapely
from conftest import shared_mesh
from scenes import box_on_table, refinement_counter, scene

from gra_ros.core import records
from gra_ros.core.analysis import GraParameters, analyze
from gra_ros.core.clustering import ClusteringCache
from gra_ros.core.mesh import load_mesh
from gra_ros.core.parallel import AnalysisPool, Background
from gra_ros.core.scene import SceneObject, SceneSnapshot
from gra_ros.core.selection import select_end_effector
from gra_ros.core.store import FILE_NAME, OLDEST_FIRST_SQL, TOTAL_SQL, DiskStore, digest
from gra_ros.core.transforms import RigidTransform, rpy_to_matrix


def _arrays(n: int, size: int = 1000) -> dict[str, np.ndarray]:
    return {"x": np.full(size, n, dtype=np.uint8), "n": np.array(n)}


def test_packed_records_round_trip_exactly_and_refuse_what_is_not_one() -> None:
    """Every dtype and shape the records use comes back equal, writable and aligned; bytes that are not a packed
    record (truncated, another format, a table naming Python objects) raise instead of decoding."""
    import json

    from gra_ros.core.store import PACK_MAGIC, pack, unpack

    arrays = {"f": np.arange(10.0) / 3, "i": np.array(-3), "none": np.zeros((0, 3), np.int64),
              "b": np.array([True, False]), "key": np.array("k" * 40), "u8": np.frombuffer(b"xyz", np.uint8),
              "f32": np.arange(6, dtype=np.float32).reshape(2, 3), "strided": np.arange(12.0).reshape(3, 4).T}
    back = unpack(pack(arrays))
    assert list(back) == list(arrays)
    for name, a in arrays.items():
        got = back[name]
        assert (got.dtype, got.shape, got.tobytes()) == (a.dtype, a.shape, a.tobytes()), name
        assert got.flags.writeable and got.flags.aligned, name
    with pytest.raises(TypeError):
        pack({"o": np.array([object()])})
    blob = pack(arrays)
    head = json.dumps([["o", "|O", [1], 0]]).encode()
    forged = PACK_MAGIC + len(head).to_bytes(8, "little") + head + bytes(64)
    for bad in (b"", blob[:-3], b"PK\x03\x04" + blob[4:], forged):
        with pytest.raises(ValueError):
            unpack(bad)


def test_entries_round_trip_and_the_least_recently_used_go_first(tmp_path: Path) -> None:
    store = DiskStore(tmp_path, max_bytes=10_000)
    store.use_resolution_s = 0.0  # every read is a use (by default only reads 10 min apart are written)
    for n in range(5):
        store.put(f"k{n}", "test", _arrays(n))
    assert int(store.get("k0")["n"]) == 0  # k0 is now the most recently used
    for n in range(5, 12):
        store.put(f"k{n}", "test", _arrays(n))
    assert store.bytes <= 10_000
    order = ["k1", "k2", "k3", "k4", "k0", *(f"k{n}" for n in range(5, 12))]  # least recently used first
    kept = [k for k in order if store.get(k) is not None]
    assert 3 <= len(kept) < 12 and kept == order[-len(kept):]
    store.resize(0)
    assert len(store) == 0


def test_the_size_total_and_eviction_read_an_index_only_also_in_a_file_an_older_release_made(tmp_path: Path) -> None:
    """The bytes total (read at every open) and eviction's oldest-first walk must not read the table: each of
    its rows holds the start of a record, so walking it reads a page per entry (0.6 s at start for a 1.4 GB cache
    the OS had not read yet). A file made with the older index only is given the new one, its entries kept."""
    with sqlite3.connect(tmp_path / FILE_NAME) as db:  # the layout the release before wrote
        db.execute("CREATE TABLE entries (key TEXT PRIMARY KEY, kind TEXT NOT NULL, size INTEGER NOT NULL, "
                   "used REAL NOT NULL, checksum BLOB NOT NULL, value BLOB NOT NULL)")
        db.execute("CREATE INDEX entries_used ON entries (used)")
        db.execute("INSERT INTO entries VALUES ('old', 'test', 3, 1.0, x'00', x'000000')")
    store = DiskStore(tmp_path, max_bytes=1 << 20)
    for n in range(3):
        store.put(f"k{n}", "test", _arrays(n))
    assert int(store.get("k1")["n"]) == 1 and store.contains("old")
    store.close()
    with sqlite3.connect(tmp_path / FILE_NAME) as db:
        for sql in (TOTAL_SQL, OLDEST_FIRST_SQL):
            plan = " ".join(row[-1] for row in db.execute(f"EXPLAIN QUERY PLAN {sql}"))
            assert "COVERING INDEX" in plan, (sql, plan)
        indexes = {row[0] for row in db.execute("SELECT name FROM sqlite_master WHERE type = 'index'")}
        assert "entries_used" not in indexes, indexes
        assert [k for k, _ in db.execute(OLDEST_FIRST_SQL)] == ["old", "k0", "k1", "k2"]


def test_a_read_writes_its_use_only_when_the_last_one_is_old(tmp_path: Path) -> None:
    """SQLite rewrites a whole row (a record of up to megabytes) to change its last use: a restart reading every
    record of its scene must not rewrite them all, and a record last used long ago is marked used again."""
    store = DiskStore(tmp_path, max_bytes=1 << 20)
    store.put("k", "test", _arrays(1))

    def used() -> float:
        with sqlite3.connect(tmp_path / FILE_NAME) as db:
            return db.execute("SELECT used FROM entries WHERE key = 'k'").fetchone()[0]

    written = used()
    assert store.get("k") is not None and used() == written
    with sqlite3.connect(tmp_path / FILE_NAME) as db:
        db.execute("UPDATE entries SET used = ? WHERE key = 'k'", (written - 2 * store.use_resolution_s,))
    assert store.get("k") is not None and used() >= written


def test_a_damaged_entry_is_reported_dropped_and_recomputed(tmp_path: Path) -> None:
    warnings: list[str] = []
    store = DiskStore(tmp_path, max_bytes=1 << 20, warn=warnings.append)
    store.put("good", "test", _arrays(1))
    store.put("bad", "test", _arrays(2))
    with sqlite3.connect(tmp_path / FILE_NAME) as db:  # flip bytes in the middle of the stored value
        value = bytearray(db.execute("SELECT value FROM entries WHERE key = 'bad'").fetchone()[0])
        value[len(value) // 2] ^= 0xFF
        db.execute("UPDATE entries SET value = ? WHERE key = 'bad'", (bytes(value),))
    assert store.get("bad") is None and store.corrupt == 1
    assert any("corrupt" in w for w in warnings)
    assert store.get("bad") is None and store.corrupt == 1  # deleted: a plain miss now
    assert int(store.get("good")["n"]) == 1


def test_an_unusable_directory_disables_the_store_with_a_warning(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    warnings: list[str] = []
    store = DiskStore(blocker / "cache", max_bytes=1 << 20, warn=warnings.append)
    assert not store.enabled and warnings
    store.put("k", "test", _arrays(1))  # no error: the cache is an accelerator
    assert store.get("k") is None


def _writer(directory: str, first: int) -> None:
    store = DiskStore(directory, max_bytes=1 << 30)
    assert store.enabled, "turned away by a busy cache file"
    for n in range(first, first + 40):
        store.put(f"k{n}", "test", _arrays(n, 20_000))
    assert store.enabled, "an SQLite error while writing switched the cache off"


def test_processes_create_and_write_one_cache_at_once(tmp_path: Path) -> None:
    """Four processes open a cache file that does not exist yet at the same moment (each switching it to WAL) and
    write 40 entries each: none is turned away (a busy open is retried), every entry is there."""
    ctx = multiprocessing.get_context("spawn")
    procs = [ctx.Process(target=_writer, args=(str(tmp_path), first)) for first in (0, 40, 80, 120)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(120)
        assert p.exitcode == 0
    store = DiskStore(tmp_path, max_bytes=1 << 30)
    assert len(store) == 160
    assert all(int(store.get(f"k{n}")["n"]) == n for n in range(160))


def test_keys_depend_on_every_part() -> None:
    assert digest("a", 1.0) != digest("a", 1.0 + 1e-12) and digest("a", 1.0) == digest("a", 1.0)


def _same(a, b) -> bool:
    """Same subsurfaces, byte for byte (triangles, regions and contact regions with their precision grids)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if (x.grasp_mode, x.assignment_id, x.contact_index, x.surface_index) != \
                (y.grasp_mode, y.assignment_id, y.contact_index, y.surface_index):
            return False
        if x.triangles.tobytes() != y.triangles.tobytes():
            return False
        for g, h in ((x.region, y.region), (x.contact_region, y.contact_region)):
            if shapely.to_wkb(g) != shapely.to_wkb(h) or shapely.get_precision(g) != shapely.get_precision(h):
                return False
    return True


@pytest.fixture(scope="module")
def mug_scene() -> SceneSnapshot:
    mug = load_mesh(shared_mesh("ycb_025_mug.obj"))
    z = -float(mug.bounds[0, 2])
    return scene(SceneObject("mug", mug, RigidTransform(rpy_to_matrix(0, 0, 0.5), [0.0, 0.0, z])),
                 box_on_table("box", (0.05, 0.07, 0.12), x=0.11))


@pytest.fixture(scope="module")
def mug_reference(end_effectors, mug_scene):
    """The in-process analysis of ``mug_scene`` (no store, no workers) and its clustering cache."""
    cache = ClusteringCache()
    return analyze(mug_scene, end_effectors, cache=cache), cache


def test_worker_processes_and_a_restart_give_the_in_process_result_and_so_does_what_follows(tmp_path, end_effectors,
                                                                                          mug_scene,
                                                                                          mug_reference) -> None:
    """The reference is an in-process run with no store. A run whose cold work goes to worker processes (and
    fills the persistent cache), and a restart that reads everything from that cache, give the same bytes; an
    incremental run after a neighbour is pushed against the mug, and the selected grasps, are the same too."""
    (reference, reference_cache), restored_cache = mug_reference, ClusteringCache()
    disk = DiskStore(tmp_path, max_bytes=1 << 30)
    pool = AnalysisPool(2)
    try:
        pooled = analyze(mug_scene, end_effectors, cache=ClusteringCache(), disk=disk, pool=pool)
    finally:
        pool.shutdown()
    writes = disk.writes
    assert pooled.timings["workers"] > 0 and writes >= 3 * len(end_effectors) * len(mug_scene.targets)
    for ee in end_effectors:  # the workers stored every surface's opening: a restart opens no uncut region again
        for oid in mug_scene.targets:
            skey = records.surfaces_key(mug_scene.objects[oid].mesh.content_hash, ee.contact_radius,
                                        GraParameters().clustering, ee.line_contact_radius)
            stored = disk.get(records.self_pruned_key(skey, ee.contact_width, GraParameters().pruning_tolerance))
            assert stored is not None and stored["opened_present"].all(), (ee.name, oid)
    restored = analyze(mug_scene, end_effectors, cache=restored_cache, disk=disk)  # a restart: nothing in memory
    assert disk.writes == writes and disk.hits >= writes
    for ee in (e.name for e in end_effectors):
        for oid in mug_scene.targets:
            assert _same(reference.subsurfaces(ee, oid), pooled.subsurfaces(ee, oid)), (ee, oid)
            assert _same(reference.subsurfaces(ee, oid), restored.subsurfaces(ee, oid)), (ee, oid)

    # the box pushed against the mug and turned: the incremental runs from both agree
    box = mug_scene.objects["box"]
    pushed = SceneObject("box", box.mesh, RigidTransform(rpy_to_matrix(0, 0, 0.3), [0.075, 0.01, 0.06]))
    moved = SceneSnapshot({**mug_scene.objects, "box": pushed}, version=1)
    after_reference = analyze(moved, end_effectors, previous=reference, cache=reference_cache)
    after_restored = analyze(moved, end_effectors, previous=restored, cache=restored_cache, disk=disk)
    assert "mug" in after_reference.resolved and "mug" in after_restored.resolved
    for ee in (e.name for e in end_effectors):
        for oid in moved.targets:
            assert _same(after_reference.subsurfaces(ee, oid), after_restored.subsurfaces(ee, oid)), (ee, oid)

    # and the grasps selected on them
    picks = [select_end_effector(mug_scene, r, "mug", end_effectors, n_samples=100) for r in (reference, restored)]
    assert picks[0].selected == picks[1].selected
    for a, b in zip(picks[0].reports, picks[1].reports, strict=True):
        assert [g.pose.matrix.tobytes() for g in a.grasps] == [g.pose.matrix.tobytes() for g in b.grasps]


def test_a_new_object_is_analysed_in_the_background_and_comes_out_as_in_process(end_effectors, mug_scene,
                                                                                mug_reference) -> None:
    """An incremental run with a ``Background`` leaves a new object with an unseen mesh to the worker processes:
    it returns without that object (``pending``, no results for it) and with every other object as the
    in-process run has it; each job that comes back wakes the caller, and once the jobs are back (per
    end-effector surfaces, then Alg. 2 on the cut pruned in a run) a run restores the object: the in-process
    result, byte for byte."""
    import threading

    reference = mug_reference[0]
    grown = SceneSnapshot({**mug_scene.objects, "block": box_on_table("block", (0.031, 0.047, 0.052), x=-0.3)},
                          version=1)
    expected = analyze(grown, end_effectors, previous=reference, cache=ClusteringCache())
    woken = threading.Event()
    pool = AnalysisPool(2)
    background = Background(pool, woken.set)
    cache = ClusteringCache()
    try:
        run = analyze(grown, end_effectors, previous=reference, cache=cache, pool=pool, background=background)
        assert run.pending == {"block"} and not run.subsurfaces(object_id="block")
        assert not any(oid == "block" for _, oid in run.objects)
        for ee in (e.name for e in end_effectors):
            for oid in ("mug", "box"):
                assert _same(expected.subsurfaces(ee, oid), run.subsurfaces(ee, oid)), (ee, oid)
        rounds = 0
        while run.pending and rounds < 8:  # bounded: per end-effector a surfaces job, then a solve job
            assert woken.wait(120), "no job came back"
            woken.clear()
            run = analyze(grown, end_effectors, previous=run, cache=cache, pool=pool, background=background)
            rounds += 1
    finally:
        pool.shutdown()
    assert not run.pending and rounds >= 1 and "block" in run.resolved
    for ee in (e.name for e in end_effectors):
        assert run.subsurfaces(ee, "block")
        for oid in grown.targets:
            assert _same(expected.subsurfaces(ee, oid), run.subsurfaces(ee, oid)), (ee, oid)


def test_a_pooled_run_keeps_its_scenes_meshes_in_a_small_cache_and_gives_the_in_process_result(end_effectors):
    """Twelve boxes of different sizes (24 surface sets, enough work for the workers) in a cache of 2 entries: the
    run keeps the scene's meshes (the live scene's), so it reads each set once and uses the pruning done while the
    workers solved; evicting them made it decode and prune every object again (170 boxes: 10.9 s instead of 7.6
    s). The result is the in-process one, byte for byte."""
    boxes = scene(*(box_on_table(f"b{k}", (0.02 + 0.003 * k, 0.03, 0.04 + 0.002 * k), x=0.09 * k - 0.5)
                    for k in range(12)))
    expected = analyze(boxes, end_effectors, cache=ClusteringCache())
    cache, pool = ClusteringCache(capacity=2), AnalysisPool(2)
    try:
        pooled = analyze(boxes, end_effectors, cache=cache, pool=pool)
    finally:
        pool.shutdown()
    sets = len(end_effectors) * len(boxes.targets)
    assert pooled.timings["workers"] > 0, "the run did not send its work to the workers"
    assert cache.misses == sets, f"{cache.misses} surface sets read for {sets}: the run lost some it had made"
    assert {boxes.objects[oid].mesh.content_hash for oid in boxes.targets} <= cache.store.contents()
    for ee in (e.name for e in end_effectors):
        for oid in boxes.targets:
            assert _same(expected.subsurfaces(ee, oid), pooled.subsurfaces(ee, oid)), (ee, oid)


class _RecordingPool(AnalysisPool):
    """A real pool of worker processes that keeps each job it is given: (function name, arguments)."""

    jobs: list[tuple[str, tuple]]

    def executor(self):
        real, jobs = super().executor(), self.jobs

        class Recording:
            def submit(self, fn, *args):
                jobs.append((fn.__name__, args))
                return real.submit(fn, *args)

        return Recording()

    @property
    def sent(self) -> list[tuple[str, object]]:
        """(job name, its mesh's faces for a surfaces job, else its object id) per job."""
        return [(name, len(args[1]) if name == "surfaces_job" else args[4]) for name, args in self.jobs]


def _fine_box(oid: str, extents, size: float, x: float) -> SceneObject:
    """A box on the table whose faces are split into triangles of at most ``size`` (a mesh of many triangles
    whose surfaces are still six planes)."""
    import trimesh

    from gra_ros.core.mesh import mesh_from_arrays

    fine = trimesh.creation.box(extents=extents).subdivide_to_size(size)
    return SceneObject(oid, mesh_from_arrays(fine.vertices, fine.faces),
                       RigidTransform(np.eye(3), [x, 0.0, extents[2] / 2]))


def test_a_first_run_in_the_background_gives_its_objects_one_after_the_other_and_the_in_process_result(
        end_effectors) -> None:
    """A first run (no previous result) with a ``Background`` sends the whole cold work to the worker processes
    and returns with every object pending; the runs after the jobs come back give the objects as they are done
    (the 12-triangle box first), and the last one is the in-process result, byte for byte. The pool is given the
    meshes' clustering small meshes first, then the others largest first (the largest job must not start last on
    two workers): the box, then a box of 16384 triangles, then one of 2560."""
    import threading

    grown = scene(box_on_table("box", (0.05, 0.07, 0.12), x=0.11), _fine_box("large", (0.05, 0.06, 0.08), 0.003, 0.0),
                  _fine_box("block", (0.04, 0.05, 0.06), 0.006, -0.2))
    sizes = [grown.objects[oid].mesh.face_count for oid in ("box", "large", "block")]
    assert sizes[0] < 2_000 < sizes[2] < sizes[1]
    expected = analyze(grown, end_effectors, cache=ClusteringCache())
    woken = threading.Event()
    pool = _RecordingPool(2)
    pool.jobs = []
    background = Background(pool, woken.set)
    cache = ClusteringCache()
    seen: list[tuple[frozenset, frozenset]] = []  # per run: (objects with results, objects pending)
    try:
        run = analyze(grown, end_effectors, cache=cache, pool=pool, background=background)
        assert run.pending == set(grown.targets) and not run.objects
        rounds = 0
        while run.pending and rounds < 32:  # bounded: per object and end-effector a surfaces and a solve job
            assert woken.wait(120), "no job came back"
            woken.clear()
            run = analyze(grown, end_effectors, previous=run, cache=cache, pool=pool, background=background)
            seen.append((frozenset(oid for _, oid in run.objects), run.pending))
            rounds += 1
    finally:
        pool.shutdown()
    assert not run.pending
    assert any(done and pending for done, pending in seen), seen  # one after the other, not all at the end
    assert next(done for done, _ in seen if done) == {"box"}, seen
    for ee in (e.name for e in end_effectors):
        for oid in grown.targets:
            assert _same(expected.subsurfaces(ee, oid), run.subsurfaces(ee, oid)), (ee, oid)
    faces = [n for name, n in pool.sent if name == "surfaces_job"]
    assert faces == [n for n in sizes for _ in end_effectors], pool.sent
    assert {oid for name, oid in pool.sent if name == "solve_job"} == set(grown.targets)


def test_an_in_process_run_stores_the_openings_it_computed_and_a_later_scene_adds_its_own(tmp_path, end_effectors,
                                                                                          mug_scene) -> None:
    """Without worker processes, only the openings pruning needed are computed: with the box pushed against the
    mug, not those of the surfaces it cuts. A later scene (the mug alone on the table, read back from the store by
    a fresh cache) opens those the box cut, and the record is written again with them."""
    effector, params, disk = end_effectors[0], GraParameters(), DiskStore(tmp_path, max_bytes=1 << 30)
    box = mug_scene.objects["box"]
    pushed = SceneObject("box", box.mesh, RigidTransform(rpy_to_matrix(0, 0, 0.3), [0.075, 0.01, 0.06]))
    analyze(SceneSnapshot({**mug_scene.objects, "box": pushed}), [effector], cache=ClusteringCache(), disk=disk)
    skey = records.surfaces_key(mug_scene.objects["mug"].mesh.content_hash, effector.contact_radius,
                                params.clustering, effector.line_contact_radius)
    key = records.self_pruned_key(skey, effector.contact_width, params.pruning_tolerance)
    first = disk.get(key)["opened_present"]
    assert first.any() and not first.all()

    alone = SceneSnapshot({oid: o for oid, o in mug_scene.objects.items() if oid != "box"}, version=1)
    analyze(alone, [effector], cache=ClusteringCache(), disk=disk)
    second = disk.get(key)["opened_present"]
    assert second.sum() > first.sum() and second[first].all()


def test_a_foreign_entry_under_a_key_is_dropped_and_recomputed(tmp_path, end_effectors) -> None:
    """Entries that decode but do not fit (another mesh's surfaces under this key, a damaged solution) are
    reported and recomputed; the analysis is the fresh one."""
    s = scene(box_on_table("a", (0.06, 0.06, 0.1)))
    fresh = analyze(s, end_effectors, cache=ClusteringCache())
    warnings: list[str] = []
    disk = DiskStore(tmp_path, max_bytes=1 << 30, warn=warnings.append)
    analyze(s, end_effectors, cache=ClusteringCache(), disk=disk)
    with sqlite3.connect(tmp_path / FILE_NAME) as db:  # every entry gets another entry's (valid) value
        rows = db.execute("SELECT key, checksum, value FROM entries ORDER BY key").fetchall()
        for (key, _, _), (_, checksum, value) in zip(rows, rows[1:] + rows[:1], strict=True):
            db.execute("UPDATE entries SET checksum = ?, value = ? WHERE key = ?", (checksum, value, key))
    again = analyze(s, end_effectors, cache=ClusteringCache(), disk=disk)
    assert warnings and disk.corrupt >= 1
    for ee in (e.name for e in end_effectors):
        assert _same(fresh.subsurfaces(ee, "a"), again.subsurfaces(ee, "a")), ee


def test_worker_processes_switched_off_or_killed_mid_run_leave_a_correct_analysis(end_effectors, mug_scene,
                                                                                   mug_reference) -> None:
    """The pool breaks while a run waits for it (its workers are terminated, then it is switched off): the run
    computes what did not come back itself, and the result is the in-process one."""
    import threading

    reference = mug_reference[0]
    pool = AnalysisPool(2)
    try:
        pool.executor()  # workers up
        timer = threading.Timer(1.0, lambda: pool.resize(0))  # mid-run: terminate the workers, switch them off
        timer.start()
        broken = analyze(mug_scene, end_effectors, cache=ClusteringCache(), pool=pool)
        timer.join()
    finally:
        pool.shutdown()
    for ee in (e.name for e in end_effectors):
        for oid in mug_scene.targets:
            assert _same(reference.subsurfaces(ee, oid), broken.subsurfaces(ee, oid)), (ee, oid)


def test_a_restart_reads_each_objects_pruning_and_a_moved_neighbour_prunes_again(tmp_path, end_effectors,
                                                                                 monkeypatch) -> None:
    """The one pose-dependent record: a restart of the same scene reads every object's pruned surfaces instead of
    pruning (the same bytes as Alg. 1 gave: regions on their grids, removed areas, bounds, which are uncut), and
    the same subsurfaces follow; a neighbour moved by 1 um is another placement, pruned again."""
    touching = scene(box_on_table("a", (0.06, 0.06, 0.1)), box_on_table("b", (0.05, 0.05, 0.12), x=0.055))
    disk = DiskStore(tmp_path, max_bytes=1 << 30)
    first = analyze(touching, end_effectors, cache=ClusteringCache(), disk=disk)
    assert {p.uncut for r in first.objects.values() for p in r.pruned} == {False, True}  # cut and uncut ones

    def pruned_records() -> int:
        with sqlite3.connect(tmp_path / FILE_NAME) as db:
            return db.execute("SELECT COUNT(*) FROM entries WHERE kind = 'pruned'").fetchone()[0]

    assert pruned_records() == len(first.objects)  # one per object and end-effector

    pruned_by_alg1: list[str] = []
    real = records.prune_object
    monkeypatch.setattr(records, "prune_object", lambda target, *a: pruned_by_alg1.append(target.id) or
                        real(target, *a))
    again = analyze(touching, end_effectors, cache=ClusteringCache(), disk=disk)
    assert not pruned_by_alg1
    for key, r in first.objects.items():
        restored = again.objects[key].pruned
        assert len(restored) == len(r.pruned), key
        for x, y in zip(r.pruned, restored, strict=True):
            assert (x.surface.index, x.uncut, x.removed_area) == (y.surface.index, y.uncut, y.removed_area), key
            assert shapely.to_wkb(x.region) == shapely.to_wkb(y.region), key
            assert shapely.get_precision(x.region) == shapely.get_precision(y.region), key
            assert x.world_bounds.tobytes() == y.world_bounds.tobytes() and x.normal.tobytes() == y.normal.tobytes()
        assert _same(r.subsurfaces, again.objects[key].subsurfaces), key

    b = touching.objects["b"]
    shifted = np.asarray(b.pose.translation) + np.array([1e-6, 0.0, 0.0])
    nudged = SceneObject("b", b.mesh, RigidTransform(b.pose.rotation, shifted))
    analyze(SceneSnapshot({**touching.objects, "b": nudged}, version=1), end_effectors, cache=ClusteringCache(),
            disk=disk)
    assert {"a", "b"} <= set(pruned_by_alg1) and pruned_records() == 2 * len(first.objects)


def test_a_pool_shut_down_under_a_run_starts_no_new_workers() -> None:
    """A node stopping while its analysis still sends work: once shut down, the pool refuses work (the run goes on
    alone) instead of starting a fresh pool whose workers nobody stops; a node once left them holding its terminal
    output for seconds after it had exited."""
    from concurrent.futures.process import BrokenProcessPool

    from gra_ros.core.parallel import ANSWER_PROCESS_NAME

    def workers() -> list:
        return [c for c in multiprocessing.active_children() if not c.name.startswith(ANSWER_PROCESS_NAME)]

    pool = AnalysisPool(2)
    pool.executor()
    assert pool.enabled and workers()
    pool.shutdown()
    assert not pool.enabled
    with pytest.raises(BrokenProcessPool):
        pool.executor()
    deadline = time.monotonic() + 5.0  # the terminated workers take a moment to be reaped
    while workers() and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not workers(), workers()


_STOPPED_FIRST = """
import sys
assert "concurrent.futures.process" not in sys.modules  # a fresh interpreter, as a node before its first pool
from scenes import box_on_table, refinement_counter, scene
from gra_ros.core import parallel
from gra_ros.core.analysis import analyze
from gra_ros.core.clustering import ClusteringCache
from gra_ros.core.mcg import load_end_effectors


class Stopping(parallel.AnalysisPool):
    \"\"\"Shut down between a run's check that it is enabled and its first job (a Ctrl-C at that moment).\"\"\"

    @property
    def enabled(self):
        return True


if __name__ == "__main__":
    pool = Stopping(2)
    pool.shutdown()
    try:
        pool.executor()
    except Exception as exc:
        print(type(exc).__name__, flush=True)
    parallel.MIN_WORK = 0  # these small boxes are sent to the pool too
    many = scene(*(box_on_table(f"box{i}", (0.05, 0.06, 0.1 + 0.01 * i), x=0.2 * i) for i in range(4)))
    result = analyze(many, load_end_effectors(sys.argv[1:]), cache=ClusteringCache(), pool=pool)
    print(len(result.subsurfaces()), flush=True)
"""


def test_a_pool_shut_down_before_its_first_use_refuses_work_and_the_run_computes_it(tmp_path) -> None:
    """A node stopped before its first cold analysis reached the workers (Ctrl-C in the first second): in a fresh
    interpreter, where nothing has imported ``concurrent.futures.process`` yet, the pool must refuse work with
    ``BrokenProcessPool``, which the run catches and then computes in process; it raised AttributeError
    (``futures.process`` is only there once a ProcessPoolExecutor was made), and the node logged "analysis
    failed" (seen once in the Ctrl-C test's 20 runs)."""
    import os
    import subprocess
    import sys

    from conftest import END_EFFECTORS

    script = tmp_path / "stopped_first.py"
    script.write_text(_STOPPED_FIRST)
    here = str(Path(__file__).parent)  # for ``scenes``
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([here, os.environ.get("PYTHONPATH", "")]))
    out = subprocess.run([sys.executable, str(script), *map(str, END_EFFECTORS)], capture_output=True, text=True,
                         timeout=300, env=env)
    assert out.returncode == 0, out.stderr[-3000:]
    refused, subsurfaces = out.stdout.split()
    assert refused == "BrokenProcessPool" and int(subsurfaces) > 0, out.stdout


_POOL_OWNER = """
import os, sys, time
from pathlib import Path
from gra_ros.core.answers import AnswerPool
from gra_ros.core.parallel import AnalysisPool, warm_up_pool

def descendants(pid):
    out = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        for child in (task / "children").read_text().split():
            out += [int(child), *descendants(int(child))]
    return out

if __name__ == "__main__":
    pool = AnalysisPool(2)
    warm_up_pool(pool)
    answers = AnswerPool(1)
    answers.start()
    print(" ".join(str(p) for p in descendants(os.getpid())), flush=True)
    time.sleep(120)
"""


def test_workers_end_when_their_parent_is_killed(tmp_path) -> None:
    """kill -9 of the process that owns the pool cannot stop its workers: they notice and end on their own, and so
    do an answer process, the fork server they came from and multiprocessing's resource tracker."""
    import os
    import signal
    import subprocess
    import sys
    import time

    script = tmp_path / "owner.py"
    script.write_text(_POOL_OWNER)
    owner = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    try:
        pids = [int(p) for p in owner.stdout.readline().split()]
        assert len(pids) == 5  # two workers, an answer process, their fork server, the resource tracker
    finally:
        owner.send_signal(signal.SIGKILL)
        owner.wait(10)

    def alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        with open(f"/proc/{pid}/stat") as f:  # a zombie waiting for init counts as gone
            return f.read().split(") ")[1][0] != "Z"

    end = time.monotonic() + 10
    while time.monotonic() < end and any(alive(p) for p in pids):
        time.sleep(0.1)
    left = [p for p in pids if alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"orphaned after the parent's SIGKILL: {left}"


def test_scene_meshes_read_through_the_store_are_the_same_bits_without_trimesh(tmp_path, monkeypatch) -> None:
    """A scene's mesh files and primitives read through the persistent cache give the very meshes trimesh makes
    of them; read again they come from the store (trimesh is not called), a file whose bytes changed is read
    again, and a format whose geometry may live in other files is never cached."""
    import trimesh
    import trimesh.creation

    from gra_ros.core.scene_files import load_scene

    data = Path(__file__).resolve().parent.parent / "data" / "meshes"
    mesh_file = tmp_path / "part.obj"
    mesh_file.write_bytes((data / "ycb_025_mug.obj").read_bytes())
    scene_file = tmp_path / "scene.yaml"
    scene_file.write_text("frame_id: world\nobjects:\n"
                          "  - {id: mug, mesh: part.obj, scale: 1.5}\n"
                          "  - {id: can, primitive: {cylinder: {radius: 0.03, height: 0.1, sections: 20}}}\n")
    plain = load_scene(scene_file)
    store = DiskStore(tmp_path / "cache", 1 << 28)
    filled = load_scene(scene_file, store=store)
    assert store.writes == 2

    def refused(*args, **kwargs):
        raise AssertionError("trimesh was called")

    monkeypatch.setattr(trimesh, "load", refused)
    monkeypatch.setattr(trimesh.creation, "cylinder", refused)
    again = load_scene(scene_file, store=store)
    assert store.hits == 2
    for snap in (filled, again):
        for oid, obj in plain.objects.items():
            mesh = snap.objects[oid].mesh
            assert np.array_equal(mesh.vertices, obj.mesh.vertices) and np.array_equal(mesh.faces, obj.mesh.faces)
            assert mesh.content_hash == obj.mesh.content_hash

    # changed bytes: read by trimesh again (refused here, so it raises)
    mesh_file.write_bytes(mesh_file.read_bytes() + b"\n# edited\n")
    with pytest.raises(AssertionError, match="trimesh was called"):
        load_scene(scene_file, store=store)
    # a format whose geometry may live elsewhere: trimesh reads it every time, nothing is stored
    calls: list[str] = []
    monkeypatch.setattr(trimesh, "load", lambda path, **kwargs: calls.append(path) or trimesh.creation.box())
    (tmp_path / "part.dae").write_bytes(b"<COLLADA/>")
    writes = store.writes
    for _ in range(2):
        load_mesh(tmp_path / "part.dae", store=store)
    assert len(calls) == 2 and store.writes == writes


def test_a_new_placement_of_known_meshes_solves_only_what_its_neighbours_cut(tmp_path, end_effectors, mug_scene,
                                                                             monkeypatch) -> None:
    """A cold run whose objects worker processes solved leaves each mesh's own Alg. 2 (MATCH, the assignments on
    surfaces no neighbour reaches) in the persistent cache. A later process given another arrangement of those
    meshes (the mug turned, the box pushed against it) solves only the assignments the new cuts touch, in process
    or in its workers (which read the records themselves: the same refinements, counted by running their jobs
    here), and gives the bytes of a fresh analysis of that arrangement with no cache. A record found under
    another one's key is reported, dropped, and solved again."""
    from gra_ros.core import parallel
    mug, box = mug_scene.objects["mug"], mug_scene.objects["box"]
    moved = SceneSnapshot({**mug_scene.objects,
                           "mug": SceneObject("mug", mug.mesh, RigidTransform(rpy_to_matrix(0, 0, 2.0),
                                                                              mug.pose.translation)),
                           "box": SceneObject("box", box.mesh, RigidTransform(rpy_to_matrix(0, 0, 0.3),
                                                                              [0.075, 0.01, 0.06]))})
    count = refinement_counter(monkeypatch)
    fresh = analyze(moved, end_effectors, cache=ClusteringCache())
    cold_refinements, count[0] = count[0], 0

    warnings: list[str] = []
    disk = DiskStore(tmp_path / "cache", max_bytes=1 << 30, warn=warnings.append)
    pool = _RecordingPool(2)
    pool.jobs = []
    try:
        first = analyze(mug_scene, end_effectors, cache=ClusteringCache(), disk=disk, pool=pool)
        assert first.timings["workers"] > 0 and count[0] == 0  # every object was solved by the workers
        keys = [records.mesh_solve_key(records.surfaces_key(o.mesh.content_hash, ee.contact_radius,
                                                            GraParameters().clustering, ee.line_contact_radius),
                                       ee, GraParameters().constraints, GraParameters().pruning_tolerance)
                for ee in end_effectors for o in (mug, box)]
        assert all(disk.contains(k) for k in keys)
        disk.close()  # copies as the cold run left it: without the meshes' records, in process, the last part
        for copy in ("bare", "here", "copy"):
            shutil.copytree(tmp_path / "cache", tmp_path / copy)
        disk = DiskStore(tmp_path / "cache", max_bytes=1 << 30, warn=warnings.append)
        del pool.jobs[:]
        later = analyze(moved, end_effectors, cache=ClusteringCache(), disk=disk, pool=pool)  # a new process
    finally:
        pool.shutdown()
    # what it solved went to the workers, each job told where the mesh's record is
    solves = [args for name, args in pool.jobs if name == "solve_job"]
    assert count[0] == 0 and solves, pool.jobs  # (a placement whose exact solution is stored sends none)
    assert all(isinstance(args[-1], parallel.Catalogued) for args in solves)
    # the same arrangement in process: it refines what the new cuts touch
    here = analyze(moved, end_effectors, cache=ClusteringCache(), disk=DiskStore(tmp_path / "here", 1 << 30))
    with_meshes, count[0] = count[0], 0
    # the workers' jobs, run here from scratch (an empty worker's memory): the same refinements
    monkeypatch.setattr(parallel, "_WORKER_SETS", type(parallel._WORKER_SETS)())
    monkeypatch.setattr(parallel, "_WORKER_DISKS", {})
    for args in solves:
        parallel.solve_job(*args)
    in_jobs, count[0] = count[0], 0
    bare = DiskStore(tmp_path / "bare", max_bytes=1 << 30)
    for key in keys:
        bare.drop(key, "the test")
    without = analyze(moved, end_effectors, cache=ClusteringCache(), disk=bare)  # in process as well
    assert 0 < with_meshes == in_jobs < count[0] < cold_refinements, (with_meshes, in_jobs, count[0],
                                                                      cold_refinements)
    for ee in (e.name for e in end_effectors):
        for oid in moved.targets:
            assert _same(fresh.subsurfaces(ee, oid), later.subsurfaces(ee, oid)), (ee, oid)
            assert _same(fresh.subsurfaces(ee, oid), here.subsurfaces(ee, oid)), (ee, oid)
            assert _same(fresh.subsurfaces(ee, oid), without.subsurfaces(ee, oid)), (ee, oid)

    # each record under another one's key (valid values, checksums and all): refused, and the analysis is the
    # fresh one
    with sqlite3.connect(tmp_path / "copy" / FILE_NAME) as db:
        rows = [db.execute("SELECT checksum, value FROM entries WHERE key = ?", (k,)).fetchone() for k in keys]
        for key, (checksum, value) in zip(keys, rows[1:] + rows[:1], strict=True):
            db.execute("UPDATE entries SET checksum = ?, value = ? WHERE key = ?", (checksum, value, key))
    copy = DiskStore(tmp_path / "copy", max_bytes=1 << 30, warn=warnings.append)
    again = analyze(moved, end_effectors, cache=ClusteringCache(), disk=copy)
    assert copy.corrupt >= 1 and any("stored under another key" in w for w in warnings), warnings
    for ee in (e.name for e in end_effectors):
        for oid in moved.targets:
            assert _same(fresh.subsurfaces(ee, oid), again.subsurfaces(ee, oid)), (ee, oid)
