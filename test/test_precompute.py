"""``ros2 run gra_ros precompute``: the installed executable fills a cache that analyses then read, unchanged."""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
import sys
import tempfile

import numpy as np
import pytest
import shapely
from conftest import END_EFFECTORS, INSTALL, REPO
from scenes import refinement_counter

from gra_ros.core.analysis import analyze
from gra_ros.core.clustering import ClusteringCache
from gra_ros.core.mesh import load_mesh
from gra_ros.core.scene import SceneObject, SceneSnapshot
from gra_ros.core.scene_files import primitive_mesh
from gra_ros.core.store import DiskStore
from gra_ros.core.transforms import RigidTransform

PRECOMPUTE = INSTALL / "gra_ros" / "lib" / "gra_ros" / "precompute"
MESHES = ["ycb_009_gelatin_box.obj", "ycb_005_tomato_soup_can.obj"]


def _catalogue(tmp_path):
    folder = tmp_path / "catalogue"
    folder.mkdir()
    for name in MESHES:
        shutil.copy(REPO / "data" / "meshes" / name, folder / name)
    (folder / "broken.obj").write_text("v 0 0 0\nv 1 0 0\nf 1 2 3\n")  # a face indexing a missing vertex
    return folder


def _run(*args: str, timeout: float = 300, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run([str(PRECOMPUTE), *args], capture_output=True, text=True, timeout=timeout,
                          env=dict(os.environ) if env is None else env)


def _scene_of(path) -> SceneSnapshot:
    mesh = load_mesh(path)
    table = SceneObject("table", primitive_mesh({"box": [1.0, 1.0, 0.05]}), RigidTransform(np.eye(3), [0, 0, -0.025]),
                        True)
    return SceneSnapshot.of([table, SceneObject("item", mesh,
                                                RigidTransform(np.eye(3), [0, 0, -float(mesh.bounds[0, 2])]))])


def _check_cache_is_used_and_changes_nothing(cache_dir, catalogue, end_effectors, monkeypatch,
                                            names=tuple(MESHES)) -> None:
    """A scene of each mesh on a table, analysed with the cache precompute filled, is the fresh analysis with no
    cache, and refines less: only the assignments on the surfaces the table cuts."""
    from gra_ros.core.mcg import load_end_effectors

    ees = load_end_effectors(END_EFFECTORS)
    count = refinement_counter(monkeypatch)
    for name in names:
        scene = _scene_of(catalogue / name)
        disk = DiskStore(cache_dir, 1 << 30)
        count[0] = 0
        warm = analyze(scene, ees, cache=ClusteringCache(), disk=disk)
        # surfaces, self-pruned regions and the mesh's own Alg. 2 per end-effector: read
        assert disk.hits >= 3 * len(ees), name
        warm_refinements, count[0] = count[0], 0
        cold = analyze(scene, ees, cache=ClusteringCache())
        assert warm_refinements < count[0], (name, warm_refinements, count[0])
        for e in ees:
            a, b = warm.subsurfaces(e.name, "item"), cold.subsurfaces(e.name, "item")
            assert a and len(a) == len(b), (name, e.name)
            assert all(x.triangles.tobytes() == y.triangles.tobytes() and
                       shapely.to_wkb(x.region) == shapely.to_wkb(y.region) for x, y in zip(a, b, strict=True))


def test_precompute_fills_the_cache_reports_a_broken_mesh_and_skips_what_is_there(tmp_path, end_effectors,
                                                                                  monkeypatch) -> None:
    catalogue, cache_dir = _catalogue(tmp_path), tmp_path / "cache"
    first = _run(str(catalogue), "--cache-dir", str(cache_dir), "--processes", "2")
    assert first.returncode == 1, first.stdout + first.stderr  # the broken mesh fails, named with its reason
    assert "broken.obj" in first.stdout and "4 to compute" in first.stdout, first.stdout
    assert first.stdout.count("  stored  ") == 4
    _check_cache_is_used_and_changes_nothing(cache_dir, catalogue, end_effectors, monkeypatch)
    (catalogue / "broken.obj").unlink()
    again = _run(str(catalogue), "--cache-dir", str(cache_dir))
    assert again.returncode == 0 and "4 already cached, 0 to compute" in again.stdout, again.stdout
    bad = _run(str(tmp_path / "missing"), "--cache-dir", str(cache_dir))
    assert bad.returncode == 2 and "no such mesh file or directory" in bad.stderr


def test_precompute_on_a_local_ray_cluster(tmp_path, end_effectors, monkeypatch) -> None:
    """A Ray head started here, precompute sending its work there, the head stopped. Ray 2.61 binds its GCS and
    raylet to every interface even with --node-ip-address=127.0.0.1, so all of it runs in a network namespace of
    its own that has nothing but loopback (``unshare --net``): nothing is reachable from outside this machine."""
    pytest.importorskip("ray")
    ray_exe = shutil.which("ray", path=os.path.dirname(sys.executable)) or shutil.which("ray")
    assert ray_exe, "the ray package is installed but its 'ray' command is not on PATH"
    unshare = shutil.which("unshare")
    if unshare is None or subprocess.run([unshare, "--net", "true"], capture_output=True).returncode != 0:
        pytest.skip("no network namespace here (unshare --net): Ray would listen on every interface")
    catalogue, cache_dir = _catalogue(tmp_path), tmp_path / "cache"
    (catalogue / "broken.obj").unlink()
    # Ray 2.61 authenticates every client with a token: a random one for this test's cluster only
    env = dict(os.environ, RAY_USAGE_STATS_ENABLED="0", RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=secrets.token_hex(24))
    temp = tempfile.mkdtemp(prefix="gra_ray_", dir="/tmp")  # Ray's sockets (short paths) and logs: removed below
    script = (
        'ip link set lo up && '
        f'"{ray_exe}" start --head --node-ip-address=127.0.0.1 --include-dashboard=false --port=6379 '
        f'--num-cpus=2 --temp-dir={temp} --disable-usage-stats > {temp}/start.log 2>&1 || {{ cat {temp}/start.log; '
        'exit 97; }; '
        f'"{PRECOMPUTE}" "{catalogue}" --cache-dir "{cache_dir}" --ray 127.0.0.1:6379; rc=$?; '
        f'"{ray_exe}" stop --force > /dev/null 2>&1; exit $rc')
    try:
        out = subprocess.run([unshare, "--net", "sh", "-c", script], capture_output=True, text=True, timeout=600,
                             env=env)
    finally:
        shutil.rmtree(temp, ignore_errors=True)
    assert out.returncode == 0, out.stdout + out.stderr
    assert "on Ray at" in out.stdout and out.stdout.count("  stored  ") == 4, out.stdout
    _check_cache_is_used_and_changes_nothing(cache_dir, catalogue, end_effectors, monkeypatch, MESHES[:1])


KERNEL_CHECK = """
import sys
from gra_ros.core import jit
from gra_ros.core.planner import GraspPlanner, SelectionRequest
from gra_ros.core.scene_files import load_scene
from gra_ros.params import Settings
from gra_ros.tools import precompute


def signatures():
    return {f"{k.func.__module__}.{k.__name__}": set(k.dispatcher.signatures) for k in jit.kernels()
            if k.dispatcher is not None}


def compiled_here():
    return sorted(f"{k.func.__module__}.{k.__name__}" for k in jit.kernels()
                  if k.dispatcher is not None and k.dispatcher.stats.cache_misses)


if __name__ == "__main__":
    assert precompute.main(["--kernels"]) == 0
    for name in compiled_here():  # the installed precompute before this filled numba's cache for this copy
        print("compiled, not loaded from numba's cache:", name)
    warmed = signatures()
    settings = Settings.create()
    planner = GraspPlanner()
    scene = load_scene(sys.argv[1])
    planner.select(scene, settings.effectors, settings.gra, SelectionRequest(target_id="mug", n_samples=100))
    planner.close()
    for name, sigs in signatures().items():
        for sig in sorted(map(str, sigs - warmed.get(name, set()))):
            print("compiled after the warm-up:", name, sig)
"""


def test_the_kernel_warm_up_compiles_every_signature_a_real_request_calls(tmp_path) -> None:
    # scripts/setup's kernel step (`scripts/setup --kernels`), run from the checkout, into an empty numba cache;
    # then in a fresh interpreter importing the installed package (as a node does): the warm-up loads every
    # kernel from that cache (numba keys it by the source file's path: setup once compiled the source tree's copy,
    # and a node's first start compiled its own in each process, ~20 s), and a request on the default scene's
    # real mug (clustering, pruning, Alg. 2, grasps, fingers, collisions; both end-effectors) calls no kernel with
    # argument types the warm-up did not compile (each would compile at a node's first request)
    env = {**os.environ, "NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    setup_step = subprocess.run(["bash", str(REPO / "scripts" / "setup"), "--kernels"], capture_output=True,
                                text=True, timeout=300, cwd=REPO, env=env)
    assert setup_step.returncode == 0, setup_step.stderr[-3000:]
    script = tmp_path / "kernel_check.py"
    script.write_text(KERNEL_CHECK)
    done = subprocess.run([sys.executable, str(script), str(REPO / "config" / "scenes" / "default_tabletop.yaml")],
                          capture_output=True, text=True, timeout=300, cwd=tmp_path, env=env)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "numba kernels compiled or loaded" in done.stdout, done.stdout
    assert "compiled, not loaded" not in done.stdout, done.stdout
    assert "compiled after the warm-up" not in done.stdout, done.stdout
