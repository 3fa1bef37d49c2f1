"""Analysis results -> visualization_msgs/MarkerArray for RViz.

DELETEALL first (so RViz never keeps stale surfaces), then one TRIANGLE_LIST per graspable subsurface,
namespace "<end_effector>/<grasp_mode>", one colour per end-effector (shade per contact), ids stable for a
given result (sorted by object, assignment, contact).
"""

from __future__ import annotations

from geometry_msgs.msg import Point
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from .core.analysis import AnalysisResult

PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16), (0.58, 0.4, 0.74)]


def end_effector_colour(index: int, contact: int = 0) -> ColorRGBA:
    r, g, b = PALETTE[index % len(PALETTE)]
    shade = 1.0 - 0.2 * (contact % 3)
    return ColorRGBA(r=r * shade, g=g * shade, b=b * shade, a=0.85)


def result_to_markers(result: AnalysisResult, header: Header) -> MarkerArray:
    out = MarkerArray()
    clear = Marker(header=header, action=Marker.DELETEALL)
    out.markers.append(clear)
    for ee_index, ee in enumerate(result.end_effectors):
        subs = sorted(result.subsurfaces(ee), key=lambda s: (s.grasp_mode, s.object_id, s.assignment_id,
                                                             s.contact_index))
        ids: dict[str, int] = {}
        for s in subs:
            ns = f"{ee}/{s.grasp_mode}"
            ids[ns] = ids.get(ns, -1) + 1
            m = Marker(header=header, ns=ns, id=ids[ns], type=Marker.TRIANGLE_LIST, action=Marker.ADD)
            m.pose.orientation.w = 1.0
            m.scale.x = m.scale.y = m.scale.z = 1.0
            m.color = end_effector_colour(ee_index, s.contact_index)
            m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in s.triangles.reshape(-1, 3)]
            m.text = f"{s.object_id} assignment {s.assignment_id} contact {s.contact_index}"
            out.markers.append(m)
    return out
