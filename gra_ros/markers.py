"""Analysis results -> visualization_msgs/MarkerArray for RViz.

DELETEALL first (so RViz never keeps stale surfaces), then one TRIANGLE_LIST per graspable subsurface (a light
triangulation of its region, outline simplified to 1 mm, lifted onto the mesh and 1 mm above it; the exact
triangles are on ~/surfaces), namespace "<end_effector>/<grasp_mode>", one colour per end-effector (shade per
contact), ids stable for a given result (sorted by object, assignment, contact). Points are in the object's frame
and the marker's pose is the object's pose, as for a mesh marker: a moved object's markers are the same points
under a new pose.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from geometry_msgs.msg import Point, Pose
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from .conversions import pose_to_msg
from .core.analysis import AnalysisResult
from .core.grasps import Grasp, grasp_boxes
from .core.mcg import EndEffector
from .core.planar import DisplayRegion, display_triangles_of
from .core.surfaces import GraspableSubsurface
from .core.transforms import RigidTransform

PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74)]


def end_effector_rgba(index: int, contact: int = 0) -> tuple[float, float, float, float]:
    """The colour of end-effector ``index``'s markers, shaded per contact (r, g, b, a in [0, 1])."""
    r, g, b = PALETTE[index % len(PALETTE)]
    shade = 1.0 - 0.2 * (contact % 3)
    return r * shade, g * shade, b * shade, 0.85


def end_effector_colour(index: int, contact: int = 0) -> ColorRGBA:
    r, g, b, a = end_effector_rgba(index, contact)
    return ColorRGBA(r=r, g=g, b=b, a=a)


def marker_text(s: GraspableSubsurface) -> str:
    """A subsurface marker's text (it starts with the object id)."""
    return f"{s.object_id} assignment {s.assignment_id} contact {s.contact_index}"


@dataclass(eq=False, slots=True)
class MarkerHead:
    """A subsurface's marker where its bytes after the pose are written from arrays (``cdr.subsurface_tail``, once
    checked against rclpy's): the fields ``result_to_markers`` sets and the array's head encoder reads, without
    building a ``Marker`` (0.13 ms each: most of a new object's markers)."""

    header: Header | None = None
    ns: str = ""
    id: int = 0
    type: int = Marker.TRIANGLE_LIST
    action: int = Marker.ADD
    pose: Pose | None = None
    points: tuple = ()  # never any: they are in the tail bytes


SUBSURFACE_SCALE = (1.0, 1.0, 1.0)  # a TRIANGLE_LIST's points are drawn unscaled
DISPLAY_SIMPLIFY = 1e-3  # m: marker outlines are simplified this much (the exact regions are on ~/surfaces)


def marker_triangles(s: GraspableSubsurface, simplify: float = DISPLAY_SIMPLIFY) -> np.ndarray:
    """(T, 3, 3) object-frame triangles that draw s's region just above its mesh (the same for every instance of a
    mesh whose subsurface shares the region)."""
    return marker_triangles_of([s], simplify)[0]


def marker_triangles_of(subsurfaces: Sequence[GraspableSubsurface],
                        simplify: float = DISPLAY_SIMPLIFY) -> list[np.ndarray]:
    """``marker_triangles`` of each subsurface, made together (``planar.display_triangles_of``)."""
    if any(s.surface is None for s in subsurfaces):
        raise ValueError("a marker needs the subsurface's parent surface (object frame)")
    return display_triangles_of([DisplayRegion(s.region, s.surface.frame, s.surface.tri2d, s.surface.triangles,
                                               s.surface.centroid_tree) for s in subsurfaces], simplify=simplify)


def subsurface_marker(s: GraspableSubsurface, ee_index: int, simplify: float = DISPLAY_SIMPLIFY,
                      triangles: np.ndarray | None = None, *, with_points: bool = True) -> Marker:
    """One TRIANGLE_LIST with points in the object frame (header, ns, id and pose are set by the caller, so a
    cached marker can be reused while the object moves); ``triangles``: ``marker_triangles(s)`` if known.
    ``with_points`` False: the points are left out (the caller encodes them from the triangles)."""
    m = Marker(type=Marker.TRIANGLE_LIST, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale.x, m.scale.y, m.scale.z = SUBSURFACE_SCALE
    m.color = end_effector_colour(ee_index, s.contact_index)
    if with_points:
        tris = marker_triangles(s, simplify) if triangles is None else triangles
        m.points = [Point(x=x, y=y, z=z) for x, y, z in tris.reshape(-1, 3).tolist()]
    m.text = marker_text(s)
    return m


def ordered(result: AnalysisResult, ee: str) -> list[GraspableSubsurface]:
    """The stable marker order within one end-effector."""
    return sorted(result.subsurfaces(ee), key=lambda s: (s.grasp_mode, s.object_id, s.assignment_id, s.contact_index))


def result_to_markers(result: AnalysisResult, header: Header, make=subsurface_marker) -> MarkerArray:
    """DELETEALL, then one marker per subsurface; ``make(subsurface, ee_index)`` may return a cached marker (or a
    ``MarkerHead`` whose bytes are encoded from arrays: then the array is only assembled, never serialised as is)."""
    out = MarkerArray()
    out.markers.append(Marker(header=header, action=Marker.DELETEALL))
    poses = {oid: pose_to_msg(p) for oid, p in result.object_poses.items()}
    for ee_index, ee in enumerate(result.end_effectors):
        ids: dict[str, int] = {}
        for s in ordered(result, ee):
            ns = f"{ee}/{s.grasp_mode}"
            ids[ns] = ids.get(ns, -1) + 1
            m = make(s, ee_index)
            m.header, m.ns, m.id = header, ns, ids[ns]
            m.pose = poses[s.object_id]
            out.markers.append(m)
    return out


def score_colour(score: float, alpha: float = 0.6) -> ColorRGBA:
    """Red (score 0) through yellow to green (score 1)."""
    s = float(np.clip(score, 0.0, 1.0))
    return ColorRGBA(r=min(1.0, 2.0 * (1.0 - s)), g=min(1.0, 2.0 * s), b=0.1, a=alpha)


def grasp_markers(grasps: list[Grasp], effectors: dict[str, EndEffector], header: Header) -> MarkerArray:
    """``~/grasp_markers``: DELETEALL, then per grasp (rank k, best first) its end-effector's collision boxes at
    the grasp (CUBEs, namespace "grasp_<k>/boxes") and its approach from the pre-grasp position (an ARROW,
    "grasp_<k>/approach"), coloured by score; scene frame."""
    out = MarkerArray()
    out.markers.append(Marker(header=header, action=Marker.DELETEALL))
    for rank, g in enumerate(grasps):
        colour = score_colour(g.score)
        effector = effectors.get(g.end_effector)
        boxes = grasp_boxes(effector, g) if effector is not None else []
        for k, b in enumerate(boxes):
            m = Marker(header=header, ns=f"grasp_{rank}/boxes", id=k, type=Marker.CUBE, action=Marker.ADD)
            m.pose = pose_to_msg(RigidTransform(b.rotation, b.center))
            m.scale.x, m.scale.y, m.scale.z = (float(v) for v in b.size)
            m.color = colour
            m.text = f"{g.end_effector}/{g.grasp_mode} #{rank} {b.name} score {g.score:.2f}"
            out.markers.append(m)
        if g.motion is not None:
            m = Marker(header=header, ns=f"grasp_{rank}/approach", id=0, type=Marker.ARROW, action=Marker.ADD)
            m.pose.orientation.w = 1.0
            start, end = g.motion.pre_grasp_pose.translation, g.pose.translation
            m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in (start, end)]
            m.scale.x, m.scale.y, m.scale.z = 0.004, 0.010, 0.015  # shaft and head diameters, head length (m)
            m.color = ColorRGBA(r=colour.r, g=colour.g, b=colour.b, a=1.0)
            m.text = f"{g.end_effector}/{g.grasp_mode} #{rank} approach {g.motion.approach_distance:.3f} m"
            out.markers.append(m)
    return out
