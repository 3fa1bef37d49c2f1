"""Surface pruning (paper Sec. IV-B, Alg. 1).

A surface s loses the part that any proximal geometry s' covers within the contact width: s' is swept along
-n_s by upsilon (SWEEP(s', -n_s, upsilon)) and the prism is intersected with s. In s's plane frame that is the 2-D
footprint of the parts of s' whose height above s lies in [-tolerance, upsilon]. What is left is opened by the
contact disk so only places where a whole contact fits remain. A broad phase (object then triangle bounding
boxes, grown by upsilon) keeps the cost to the neighbourhood, not all pairs of the scene.

s' is the raw triangles of every object near s, its own object included (concavities), minus s itself, so a
strip too narrow to be a surface still blocks a finger.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from shapely.geometry.base import BaseGeometry

from .planar import PlaneFrame, open_region, slab_shadow
from .scene import SceneObject, boxes_overlap
from .surfaces import Surface, SurfaceSet


@dataclass(frozen=True, eq=False)
class PrunedSurface:
    """A surface after pruning, in the scene frame: its 2-D region is a subset of the parent's."""

    object_id: str
    surface: Surface
    frame: PlaneFrame  # scene frame
    normal: np.ndarray  # scene frame
    region: BaseGeometry  # 2-D in ``frame``, opened by the contact radius
    removed_area: float  # m^2 of the parent region that pruning took away (before opening)
    world_bounds: np.ndarray  # (2, 3) scene-frame bounds of the parent surface's triangles


def _surface_world_bounds(surface: Surface, obj: SceneObject) -> np.ndarray:
    pts = obj.pose.apply(surface.triangles.reshape(-1, 3))
    return np.stack([pts.min(axis=0), pts.max(axis=0)])


def prune_object(
    target: SceneObject,
    surfaces: SurfaceSet,
    scene_objects: Sequence[SceneObject],
    contact_width: float,
    contact_radius: float,
    tolerance: float = 5e-4,
) -> tuple[PrunedSurface, ...]:
    """Alg. 1 for every surface of ``target`` against every object in ``scene_objects`` (target included)."""
    if not surfaces.surfaces:
        return ()
    obj_bounds = target.bounds
    near = [o for o in scene_objects if bool(boxes_overlap(obj_bounds, o.bounds[None], contact_width)[0])]
    # triangles of the neighbourhood of the whole object, once; then per surface a finer filter
    pool_tris, pool_bounds, pool_owner = [], [], []
    for o in near:
        sel = boxes_overlap(obj_bounds, o.triangle_bounds, contact_width)
        idx = np.flatnonzero(sel)
        pool_tris.append(o.world_triangles[idx])
        pool_bounds.append(o.triangle_bounds[idx])
        pool_owner.append(np.where(o.id == target.id, idx, -1))
    tris = np.concatenate(pool_tris) if pool_tris else np.empty((0, 3, 3))
    tbounds = np.concatenate(pool_bounds) if pool_bounds else np.empty((0, 2, 3))
    own_face = np.concatenate(pool_owner) if pool_owner else np.empty(0, dtype=np.int64)

    out: list[PrunedSurface] = []
    for s in surfaces.surfaces:
        frame = s.frame.transformed(target.pose)
        sb = _surface_world_bounds(s, target)
        sel = boxes_overlap(sb, tbounds, contact_width)
        if own_face.size:
            own = np.zeros(target.mesh.face_count, dtype=bool)
            own[s.face_indices] = True
            sel &= ~((own_face >= 0) & own[np.maximum(own_face, 0)])
        local = frame.to_local(tris[sel])
        # the plane sits at the surface's mean; a curved surface dips below it by ``depth``
        depth = max(0.0, -float(s.frame.to_local(s.triangles)[:, :, 2].min()))
        shadow = slab_shadow(local, -(tolerance + depth), contact_width, within=s.reach)
        region = s.region if shadow.is_empty else s.region.difference(shadow)
        removed = s.region.area - region.area
        opened = open_region(region, contact_radius)
        if opened.is_empty or opened.area <= 0:
            continue
        out.append(PrunedSurface(target.id, s, frame, target.pose.apply_vectors(s.normal), opened, removed, sb))
    return tuple(out)
