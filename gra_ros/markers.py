"""Analysis results -> visualization_msgs/MarkerArray for RViz.

DELETEALL first (so RViz never keeps stale surfaces), then one TRIANGLE_LIST per graspable subsurface (a light
triangulation of its region, lifted onto the mesh and 1 mm above it; the exact triangles are on ~/surfaces),
namespace "<end_effector>/<grasp_mode>", one colour per end-effector (shade per contact), ids stable for a
given result (sorted by object, assignment, contact).
"""

from __future__ import annotations

from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from .core.analysis import AnalysisResult
from .core.planar import display_triangles
from .core.surfaces import GraspableSubsurface

PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74)]


def end_effector_colour(index: int, contact: int = 0) -> ColorRGBA:
    r, g, b = PALETTE[index % len(PALETTE)]
    shade = 1.0 - 0.2 * (contact % 3)
    return ColorRGBA(r=r * shade, g=g * shade, b=b * shade, a=0.85)


def subsurface_marker(s: GraspableSubsurface, ee_index: int) -> Marker:
    """One TRIANGLE_LIST (header, ns and id are set by the caller, so cached markers can be reused)."""
    m = Marker(type=Marker.TRIANGLE_LIST, action=Marker.ADD)
    m.pose.orientation.w = 1.0
    m.scale.x = m.scale.y = m.scale.z = 1.0
    m.color = end_effector_colour(ee_index, s.contact_index)
    surface = s.surface
    tris = display_triangles(s.region, s.frame, surface.tri2d, s.frame_triangles) if surface is not None \
        else s.triangles
    m.points = [Point(x=x, y=y, z=z) for x, y, z in tris.reshape(-1, 3).tolist()]
    m.text = f"{s.object_id} assignment {s.assignment_id} contact {s.contact_index}"
    return m


def ordered(result: AnalysisResult, ee: str) -> list[GraspableSubsurface]:
    """The stable marker order within one end-effector."""
    return sorted(result.subsurfaces(ee), key=lambda s: (s.grasp_mode, s.object_id, s.assignment_id, s.contact_index))


def result_to_markers(result: AnalysisResult, header: Header, make=subsurface_marker) -> MarkerArray:
    """DELETEALL, then one marker per subsurface; ``make(subsurface, ee_index)`` may return a cached marker."""
    out = MarkerArray()
    out.markers.append(Marker(header=header, action=Marker.DELETEALL))
    for ee_index, ee in enumerate(result.end_effectors):
        ids: dict[str, int] = {}
        for s in ordered(result, ee):
            ns = f"{ee}/{s.grasp_mode}"
            ids[ns] = ids.get(ns, -1) + 1
            m = make(s, ee_index)
            m.header, m.ns, m.id = header, ns, ids[ns]
            out.markers.append(m)
    return out
