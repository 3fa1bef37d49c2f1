"""Fill the persistent result cache for a catalogue of object meshes, before any robot sees them.

    ros2 run gra_ros precompute MESH_DIR_OR_FILE... [--end-effector-files YAML...] [--params-file gra.yaml]
                                [--cache-dir DIR] [--cache-mb 2048] [--processes N] [--ray ADDRESS]
    ros2 run gra_ros precompute --kernels

For every mesh (``.obj``, ``.stl``, ``.ply``, ``.off``, ``.glb``; directories are searched recursively) and every
end-effector it stores what a node computes per mesh whatever the scene: the clustering (Sec. IV-A), the
regions the mesh's own geometry prunes (Alg. 1 on the object alone), and the mesh's own Alg. 2 (MATCH and every
assignment on its surfaces alone, in the mesh's frame). A node (or any number of nodes) using that cache
directory then analyses a new object of the catalogue without clustering it, and solves only the assignments
its neighbours cut (a new arrangement of the default scene's meshes: 2.2 s in one process instead of
14.5 s). Keys include every parameter they depend on, so ``--params-file`` should be the nodes' own parameter
file (default: the defaults).

Work runs on local processes (``--processes``, default: every core) or on an existing Ray cluster
(``--ray ADDRESS``, e.g. ``ray://head:10001`` or ``auto``; every Ray worker needs gra_ros importable, e.g. the
workspace sourced). Results are written by this process only, so the cache needs to be reachable here alone: copy
it (one SQLite file) to every robot, or run precompute on each. Meshes already in the cache are skipped. Exit
status 0 when every mesh was stored, 1 when some failed (each named with its reason), 2 for bad arguments.

``--kernels`` first compiles every numba kernel into numba's cache (``NUMBA_CACHE_DIR``, else ``__pycache__``
beside the installed modules, or numba's user-wide cache where those are read-only), ~20-30 s once after each
build, so that a node's first start does not compile them in each of its processes (``scripts/setup`` does this
after its build); alone, it needs no mesh.
"""

from __future__ import annotations

import argparse
import concurrent.futures as futures
import multiprocessing
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from ..core import records
from ..core.mcg import EndEffector
from ..core.mesh import TriangleMesh, load_mesh
from ..core.parallel import catalogue_job
from ..core.store import DiskStore, default_directory
from ..core.warm import compile_all
from ..params import ParameterError, Settings

MESH_SUFFIXES = {".obj", ".stl", ".ply", ".off", ".glb"}


@dataclass(frozen=True, kw_only=True)
class Task:
    """One mesh for one end-effector: what to compute and where it goes."""

    path: Path
    mesh: TriangleMesh
    effector: EndEffector
    surfaces_key: str
    self_pruned_key: str
    mesh_solve_key: str


def mesh_files(sources: list[str]) -> list[Path]:
    out: list[Path] = []
    for source in sources:
        p = Path(source)
        if p.is_dir():
            out += sorted(f for f in p.rglob("*") if f.suffix.lower() in MESH_SUFFIXES and f.is_file())
        elif p.is_file():
            out.append(p)
        else:
            raise FileNotFoundError(f"no such mesh file or directory: {source}")
    return out


def settings_from(params_file: str | None, effector_files: list[str] | None) -> Settings:
    """The node's settings: its parameter file's values (``/**`` or any node's ``ros__parameters``), if given."""
    overrides: dict = {}
    if params_file:
        data = yaml.safe_load(Path(params_file).read_text()) or {}
        for section in data.values():
            overrides.update((section or {}).get("ros__parameters", {}))
    if effector_files:
        overrides["end_effector_files"] = effector_files
    known = {k: v for k, v in overrides.items() if k not in ("use_sim_time",)}
    return Settings.create(known)


def tasks_for(paths: list[Path], settings: Settings, disk: DiskStore,
              failures: dict[str, str]) -> tuple[list[Task], int]:
    """(what is missing from the cache, how many mesh x end-effector pairs are there already)."""
    gra, todo, cached = settings.gra, [], 0
    for path in paths:
        try:
            mesh = load_mesh(path, settings["max_faces"])
        except Exception as exc:  # a broken file is reported and skipped, the catalogue goes on
            failures[str(path)] = f"{type(exc).__name__}: {exc}"
            continue
        for effector in settings.effectors:
            skey = records.surfaces_key(mesh.content_hash, effector.contact_radius, gra.clustering,
                                        effector.line_contact_radius)
            self_key = records.self_pruned_key(skey, effector.contact_width, gra.pruning_tolerance)
            solve_key = records.mesh_solve_key(skey, effector, gra.constraints, gra.pruning_tolerance)
            if disk.contains(skey) and disk.contains(self_key) and disk.contains(solve_key):
                cached += 1
                continue
            todo.append(Task(path=path, mesh=mesh, effector=effector, surfaces_key=skey, self_pruned_key=self_key,
                             mesh_solve_key=solve_key))
    return todo, cached


def _arguments(task: Task, settings: Settings) -> tuple:
    return task.mesh.vertices, task.mesh.faces, task.effector, settings.gra


def run_local(todo: list[Task], settings: Settings, processes: int):
    """Yield (task, result or exception) as local worker processes finish them."""
    with futures.ProcessPoolExecutor(processes, mp_context=multiprocessing.get_context("spawn")) as pool:
        jobs = {pool.submit(catalogue_job, *_arguments(t, settings)): t for t in todo}
        for job in futures.as_completed(jobs):
            try:
                yield jobs[job], job.result()
            except Exception as exc:
                yield jobs[job], exc


def run_ray(todo: list[Task], settings: Settings, address: str):
    """Yield (task, result or exception) as tasks on the Ray cluster at ``address`` finish."""
    try:
        import ray
    except ImportError:
        raise SystemExit("precompute: --ray needs the ray package (pip install ray)") from None
    ray.init(address=address, log_to_driver=False)
    try:
        remote = ray.remote(catalogue_job)
        refs = {remote.remote(*_arguments(t, settings)): t for t in todo}
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            try:
                yield refs[done[0]], ray.get(done[0])
            except Exception as exc:
                yield refs[done[0]], exc
    finally:
        ray.shutdown()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="precompute", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("sources", nargs="*", metavar="MESH_DIR_OR_FILE")
    parser.add_argument("--kernels", action="store_true", help="compile every numba kernel into numba's cache")
    parser.add_argument("--end-effector-files", nargs="+", help="default: the installed config/end_effectors/*")
    parser.add_argument("--params-file", help="the nodes' parameter YAML (keys depend on their values)")
    parser.add_argument("--cache-dir", help=f"default: the nodes' default, {default_directory()}")
    parser.add_argument("--cache-mb", type=float, default=None, help="size bound (default: disk_cache_mb)")
    parser.add_argument("--processes", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--ray", metavar="ADDRESS", help="run on this Ray cluster instead of local processes")
    args = parser.parse_args(argv)
    if not args.sources and not args.kernels:
        parser.error("give mesh files or directories, or --kernels")
    try:
        settings = settings_from(args.params_file, args.end_effector_files)
        paths = mesh_files(args.sources)
    except (ParameterError, FileNotFoundError, OSError, yaml.YAMLError) as exc:
        print(f"precompute: {exc}", file=sys.stderr)
        return 2
    if args.kernels:
        report = compile_all(settings.effectors, settings.gra)
        print(f"precompute: numba kernels compiled or loaded from numba's cache ({report.kernels} defined), "
              f"{report.seconds:.1f} s")
        if not paths:
            return 0
    directory = Path(args.cache_dir).expanduser() if args.cache_dir else (settings.disk_cache_path or
                                                                            default_directory())
    megabytes = settings["disk_cache_mb"] if args.cache_mb is None else args.cache_mb
    warnings: list[str] = []
    disk = DiskStore(directory, int(max(megabytes, 1.0) * (1 << 20)), warn=warnings.append)
    if not disk.enabled:
        print(f"precompute: {warnings[-1]}", file=sys.stderr)
        return 2
    failures: dict[str, str] = {}
    todo, cached = tasks_for(paths, settings, disk, failures)
    print(f"precompute: {len(paths)} meshes x {len(settings.effectors)} end-effectors into {directory}: "
          f"{cached} already cached, {len(todo)} to compute" + (f" on Ray at {args.ray}" if args.ray else
                                                                 f" on {args.processes} processes"))
    for path, why in failures.items():  # meshes that did not load
        print(f"  failed  {path}: {why}")
    t0 = time.monotonic()
    results = run_ray(todo, settings, args.ray) if args.ray else run_local(todo, settings, max(1, args.processes))
    stored = 0
    for task, result in results:
        name = f"{task.path.name} / {task.effector.name}"
        if isinstance(result, BaseException):
            failures[name] = f"{type(result).__name__}: {result}"
            print(f"  failed  {name}: {failures[name]}")
            continue
        surfaces, self_pruned, solved = result
        disk.put(task.surfaces_key, "surfaces", surfaces)
        if self_pruned is not None:
            disk.put(task.self_pruned_key, "self_pruned", self_pruned)
        disk.put(task.mesh_solve_key, "mesh_solve", solved)
        stored += 1
        print(f"  stored  {name} ({task.mesh.face_count} faces, {len(surfaces['area'])} surfaces)")
    print(f"precompute: {stored} stored, {cached} already there, {len(failures)} failed, "
          f"{time.monotonic() - t0:.1f} s; cache {disk.bytes / 2**20:.1f} MiB")
    for w in warnings:
        print(f"precompute: warning: {w}", file=sys.stderr)
    disk.close()
    return 1 if failures else 0


def entry() -> int:
    """The console script: Ctrl-C stops the run (what was stored stays stored)."""
    try:
        return main()
    except KeyboardInterrupt:
        print("precompute: interrupted; what was stored so far stays in the cache", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(entry())
