"""Surface pruning (paper Sec. IV-B, Alg. 1).

A surface s loses the part that any proximal geometry s' covers within the contact width: s' is swept along
-n_s by upsilon (SWEEP(s', -n_s, upsilon)) and the prism is intersected with s. In s's plane frame that is the 2-D
footprint of the parts of s' whose height above s lies in [-tolerance, upsilon]. What is left is opened by the
contact disk so only places where a whole contact fits remain. A broad phase (object then triangle bounding
boxes, grown by upsilon) keeps the cost to the neighbourhood, not all pairs of the scene.

s' is the raw triangles of every object near s, its own object included (concavities), minus s itself, so a
strip too narrow to be a surface still blocks a finger. For the object's own mesh on a curved surface, heights
are measured from the surface itself rather than from its mean plane, so a thin shell's back wall (a bowl, a
spoon) does not prune its front. Of the object's own mesh only pieces whose interior meets s's region count:
the triangles around s only touch its boundary, cut nothing exactly, and snapped to the grid would bite
sub-micron slivers off it (that matters on narrow strips, which the opening then halves or drops); pieces of the
scene's neighbours keep the test on the grown ``reach``, which a pose's rounding noise cannot flip. The part cut
by the object's own mesh does not depend on its pose: it is computed once per surface in the object frame and
cached, so a pose update only sweeps the neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from shapely.geometry.base import BaseGeometry

from .mesh import TriangleMesh, unique_rows
from .planar import EMPTY, PlaneFrame, difference, open_region, slab_shadow
from .scene import SceneObject, boxes_overlap
from .surfaces import Surface, SurfaceSet
from .transforms import RigidTransform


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
    uncut: bool = False  # no neighbour reaches it: ``region`` is the self-pruned one, the same object in any scene


def _surface_world_bounds(surface: Surface, pose: RigidTransform) -> np.ndarray:
    """(2, 3) scene-frame bounds of the surface's triangles, from their distinct corners (a third of them)."""
    pts = pose.apply(_memo(surface, ("corners",), lambda: unique_rows(surface.triangles.reshape(-1, 3))[0]))
    return np.stack([pts.min(axis=0), pts.max(axis=0)])


def pruned_surface(object_id: str, s: Surface, pose: RigidTransform, region: BaseGeometry, removed_area: float,
                   world_bounds: np.ndarray | None = None, uncut: bool = False) -> PrunedSurface:
    """s with its pruned (opened) ``region``, carried into the scene frame by its object's ``pose``."""
    bounds = _surface_world_bounds(s, pose) if world_bounds is None else world_bounds
    return PrunedSurface(object_id, s, s.frame.transformed(pose), pose.apply_vectors(s.normal), region, removed_area,
                         bounds, uncut)


def _depth(s: Surface) -> float:
    """How far a curved surface dips below its plane (which sits at the surface's mean)."""
    return _memo(s, ("depth",), lambda: max(0.0, -float(s.frame.to_local(s.triangles)[:, :, 2].min())))


def self_pruned_region(s: Surface, mesh: TriangleMesh, contact_width: float, tolerance: float) -> BaseGeometry:
    """s's region minus what the rest of its own mesh covers within the contact width (object frame, cached)."""
    key = _self_keys(s, contact_width, tolerance)[0]
    return _memo(s, key, lambda: _self_pruned(s, mesh, contact_width, tolerance))


def self_opened_region(s: Surface, mesh: TriangleMesh, contact_width: float, tolerance: float) -> BaseGeometry:
    """s's self-pruned region opened by s's footprint: its pruned region in any scene no neighbour reaches
    (object frame, cached)."""
    region = self_pruned_region(s, mesh, contact_width, tolerance)
    return _memo(s, _self_keys(s, contact_width, tolerance)[1], lambda: open_region(region, s.footprint))


def _self_keys(s: Surface, contact_width: float, tolerance: float) -> tuple[tuple, tuple]:
    """The memo keys of s's self-pruned region and of its opening by s's footprint."""
    cw, tol = round(contact_width, 9), round(tolerance, 9)
    return ("self_pruned", cw, tol), ("self_opened", cw, tol, round(s.footprint, 9))


def self_pruned_state(s: Surface, contact_width: float, tolerance: float
                      ) -> tuple[BaseGeometry | None, BaseGeometry | None]:
    """(self-pruned region, its opening) as far as computed so far (None: not yet), for the persistent cache."""
    keys = _self_keys(s, contact_width, tolerance)
    with s.memo_lock:
        return s.memo.get(keys[0]), s.memo.get(keys[1])


def restore_self_pruned(s: Surface, contact_width: float, tolerance: float, region: BaseGeometry | None,
                        opened: BaseGeometry | None) -> None:
    """Put results of ``self_pruned_state`` (from another process or run) back into s's memo."""
    for key, value in zip(_self_keys(s, contact_width, tolerance), (region, opened), strict=True):
        if value is not None:
            with s.memo_lock:
                s.memo.setdefault(key, value)


def _memo(s: Surface, key: tuple, compute):
    """``compute()`` once per surface and key (pose-independent results only)."""
    with s.memo_lock:
        hit = s.memo.get(key)
    if hit is None:
        hit = compute()
        with s.memo_lock:
            hit = s.memo.setdefault(key, hit)
    return hit


def _heights_above_surface(own: np.ndarray, local: np.ndarray) -> np.ndarray:
    """Plane-frame points (..., 3) with their height measured from the surface itself (its nearest vertex in 2-D,
    of its triangles ``own`` (T, 3, 3) in the same frame) instead of from its plane: a curved surface's own back
    wall (a bowl's or a spoon's thin shell) is behind it."""
    from scipy.spatial import cKDTree

    surface_local = own.reshape(-1, 3)
    _, nearest = cKDTree(surface_local[:, :2]).query(local[..., :2].reshape(-1, 2))
    out = np.array(local, dtype=np.float64)
    out[..., 2] -= surface_local[nearest, 2].reshape(local.shape[:-1])
    return out


def _self_pruned(s: Surface, mesh: TriangleMesh, contact_width: float, tolerance: float) -> BaseGeometry:
    depth = _depth(s)
    bounds = np.stack([s.triangles.reshape(-1, 3).min(axis=0), s.triangles.reshape(-1, 3).max(axis=0)])
    sel = boxes_overlap(bounds, mesh.triangle_bounds, contact_width + tolerance + depth)
    sel[s.face_indices] = False
    local = s.frame.to_local(mesh.triangles[sel])

    # a triangle whose 2-D box misses the region's gives no piece that meets it: left out before any slab work
    # (the slab would drop it; the same pieces stay, in order)
    boxes_2d = np.stack([local[:, :, :2].min(axis=1), local[:, :, :2].max(axis=1)], axis=1)  # (T, 2, 2)
    local = local[boxes_overlap(np.reshape(s.region.bounds, (2, 2)), boxes_2d)]

    if depth > tolerance and local.shape[0]:  # curved: what is within the width in front of the surface itself
        # a triangle whose heights above the plane, less any of the surface's own, miss the slab cannot reach it:
        # left out before the nearest-vertex look-up (the slab would drop it; the same pieces stay, in order)
        own = s.frame.to_local(s.triangles)
        h, own_h = local[:, :, 2], own[:, :, 2]
        local = local[(h.max(axis=1) - own_h.min() >= -tolerance) & (h.min(axis=1) - own_h.max() <= contact_width)]
        shadow = slab_shadow(_heights_above_surface(own, local), -tolerance, contact_width,
                             within=s.prepared_region, interior=True)
    else:
        shadow = slab_shadow(local, -(tolerance + depth), contact_width, within=s.prepared_region, interior=True)
    return s.region if shadow.is_empty else difference(s.region, shadow)


def neighbours(target: SceneObject, scene_objects: Sequence[SceneObject], contact_width: float) -> list[SceneObject]:
    """The objects that can prune ``target`` (their bounds within ``contact_width`` of its own), in scene order:
    with the target's pose and mesh, everything ``prune_object`` depends on."""
    if not scene_objects:
        return []
    # one test of the target's box against every object's (a call per object made pruning a scene of n objects
    # n^2 numpy calls: 170 boxes, 1.1 s of a 7.6 s cold run); the same comparisons of the same numbers
    near = boxes_overlap(target.bounds, np.stack([o.bounds for o in scene_objects]), contact_width)
    return [o for o, hit in zip(scene_objects, near.tolist(), strict=True) if hit and o.id != target.id]


def prune_object(
    target: SceneObject,
    surfaces: SurfaceSet,
    scene_objects: Sequence[SceneObject],
    contact_width: float,
    tolerance: float = 5e-4,
) -> tuple[PrunedSurface, ...]:
    """Alg. 1 for every surface of ``target`` against every object in ``scene_objects`` (target included). Each
    region is opened by its surface's own footprint (the contact radius r or the line contact's)."""
    if not surfaces.surfaces:
        return ()
    obj_bounds = target.bounds
    near = neighbours(target, scene_objects, contact_width)
    # triangles of the neighbourhood of the whole object, once; then per surface a finer filter
    pool_tris, pool_bounds = [], []
    for o in near:
        idx = np.flatnonzero(boxes_overlap(obj_bounds, o.triangle_bounds, contact_width))
        pool_tris.append(o.world_triangles[idx])
        pool_bounds.append(o.triangle_bounds[idx])
    tris = np.concatenate(pool_tris) if pool_tris else np.empty((0, 3, 3))
    tbounds = np.concatenate(pool_bounds) if pool_bounds else np.empty((0, 2, 3))

    out: list[PrunedSurface] = []
    for s in surfaces.surfaces:
        radius = s.footprint
        frame = s.frame.transformed(target.pose)
        sb = _surface_world_bounds(s, target.pose)
        depth = _depth(s)
        region = self_pruned_region(s, target.mesh, contact_width, tolerance)
        sel = boxes_overlap(sb, tbounds, contact_width + tolerance + depth)
        shadow = slab_shadow(frame.to_local(tris[sel]), -(tolerance + depth), contact_width, within=s.reach) \
            if sel.any() else EMPTY
        uncut = shadow.is_empty or shadow.area <= 0.0
        if uncut:  # the neighbours do not reach it: the cached self-pruned result
            opened = self_opened_region(s, target.mesh, contact_width, tolerance)
        else:
            region = difference(region, shadow)
            opened = open_region(region, radius)
        removed = s.region.area - region.area
        if opened.is_empty or opened.area <= 0:
            continue
        out.append(pruned_surface(target.id, s, target.pose, opened, removed, sb, uncut))
    return tuple(out)
