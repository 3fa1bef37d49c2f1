"""The core's caches are bounded: churning through distinct meshes (a perception stack adding and removing object
ids) keeps memory flat once the caches are full, while the live scene's entries stay."""

from __future__ import annotations

import numpy as np
import trimesh

from gra_ros.core.collision import BVH_CACHE, mesh_bvh
from gra_ros.core.mesh import mesh_from_arrays
from gra_ros.core.planner import GraspPlanner
from gra_ros.core.pruning import self_pruned_region
from gra_ros.core.scene import SceneObject, SceneSnapshot
from gra_ros.core.transforms import RigidTransform
from gra_ros.diagnostics import rss_mib
from gra_ros.params import Settings


def test_memory_stays_flat_under_distinct_mesh_churn() -> None:
    settings = Settings.create()
    planner = GraspPlanner()
    planner.limit_memory(12)  # MiB: full after a few meshes of this size
    base = trimesh.creation.box(extents=[0.05, 0.05, 0.08]).subdivide().subdivide().subdivide()  # 768 faces
    kept = SceneObject("kept", mesh_from_arrays(base.vertices * 1.5, base.faces),
                       RigidTransform(np.eye(3), [0.3, 0.0, 0.0]))
    planner.analyse(SceneSnapshot.of([kept]), settings.effectors, settings.gra)  # the live scene: kept
    rss = []
    for i in range(400):
        # what a new object costs the caches: its clustering per end-effector, the self-pruning memos on its
        # surfaces, its BVH (the analysis of the same scene exercises exactly these)
        mesh = mesh_from_arrays(base.vertices * (1.0 + 1e-4 * i), base.faces)
        for e in settings.effectors:
            surfaces = planner.cache.get(mesh, e.contact_radius, settings.gra.clustering, e.line_contact_radius)
            for s in surfaces.surfaces:
                self_pruned_region(s, mesh, e.contact_width, settings.gra.pruning_tolerance)
        mesh_bvh(mesh)
        if i in (100, 399):
            rss.append(rss_mib())
    assert planner.cache_bytes() <= 12 * 2**20  # the bound
    assert kept.mesh.content_hash in planner.cache.store.contents()  # the live scene's mesh stays
    assert len(BVH_CACHE) < 100
    assert rss[1] - rss[0] < 0.1 * rss[0], rss  # flat once the caches filled
