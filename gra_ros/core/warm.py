"""Compile every numba kernel ahead of the first start, into numba's on-disk cache.

A kernel compiles (~25 s for all of them on this machine) at its first call in a process whose numba cache
holds no copy yet; a node's first start after an install would pay that in the node, in each worker process and
in its answer processes at once (the default scene's first output 45 s after launch instead of 21 s).
``compile_all`` runs each step once, on a small scene of primitives on a table (a box, a cylinder, a thin bar,
a tape roll), with the argument types the node's own calls use: clustering, pruning, Alg. 2, grasp generation
and every collision and finger check of a ``select_end_effector`` answer. Later processes load the kernels
from the cache (~0.6 s for all of them, when first called). ``scripts/setup`` calls it after each build;
``ros2 run gra_ros precompute --kernels`` does it for a workspace built otherwise.
"""

from __future__ import annotations

import multiprocessing
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from . import jit, proximity, touch
from .analysis import GraParameters
from .mcg import EndEffector
from .planner import GraspPlanner, SelectionRequest
from .scene import SceneObject, SceneSnapshot
from .scene_files import primitive_mesh
from .transforms import RigidTransform

# (id, primitive, height of its centre above the table top): every kind of surface the steps treat apart
# (flat faces, a curved strip, a thin part lying flat, a hole)
WARM_OBJECTS = (
    ("box", {"box": [0.05, 0.07, 0.12]}, 0.06),
    ("can", {"cylinder": {"radius": 0.03, "height": 0.1}}, 0.05),
    ("bar", {"box": [0.2, 0.025, 0.012]}, 0.006),
    ("tape", {"annulus": {"r_min": 0.04, "r_max": 0.06, "height": 0.03}}, 0.015),
)


@dataclass(frozen=True, kw_only=True)
class WarmReport:
    """What ``compile_all`` did: how many kernels the modules define, and its seconds."""

    kernels: int
    seconds: float


def warm_scene() -> SceneSnapshot:
    """A table with the ``WARM_OBJECTS`` on it, 0.15 m apart."""
    table = SceneObject("table", primitive_mesh({"box": [1.0, 1.0, 0.05]}),
                        RigidTransform(np.eye(3), [0.0, 0.0, -0.025]), True)
    objects = [SceneObject(oid, primitive_mesh(spec), RigidTransform(np.eye(3), [0.15 * i - 0.2, 0.0, z]))
               for i, (oid, spec, z) in enumerate(WARM_OBJECTS)]
    return SceneSnapshot.of([table, *objects])


def compile_all(effectors: Sequence[EndEffector], params: GraParameters, side_process: bool = True) -> WarmReport:
    """Compile (or load from numba's cache) every kernel the node calls by analysing ``warm_scene`` with
    ``effectors`` and answering a request for each of its objects. ``side_process``: the fingers' kernels (the
    most, ~60 % of the compile time) compile in a second process meanwhile, and the answers start once they are
    in the cache (a process compiling a kernel another is still compiling would compile it again)."""
    t0 = time.monotonic()
    fingers = None
    if side_process:
        fingers = multiprocessing.get_context("spawn").Process(target=touch.compile_kernels, name="gra_warm")
        fingers.start()
    planner = GraspPlanner()
    try:
        proximity.compile_kernels()
        snapshot = warm_scene()
        result = planner.analyse(snapshot, effectors, params)
        if fingers is not None:
            fingers.join()
        touch.compile_kernels()
        for oid, _, _ in WARM_OBJECTS:
            planner.select(snapshot, effectors, params, SelectionRequest(target_id=oid, n_samples=50),
                           latest=result)
    finally:
        planner.close()
        if fingers is not None and fingers.is_alive():
            fingers.terminate()
    jit.materialize_all()
    return WarmReport(kernels=len(jit.kernels()), seconds=time.monotonic() - t0)
