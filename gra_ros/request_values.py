"""A select_end_effector request as plain values (numpy arrays, strings): what the request process sends the node.

Turning a request's 15 000 candidate Grasp messages into Python objects and then into numbers is seconds of
interpreter time; done in the node's process it held up pose intake and the parameter services (issue 11). The
request process (``service_host``) does it and sends these few arrays. Nothing is checked here: the node checks
the values as it did the message's (``conversions.selection_request``), so both paths give the same answers and
the same errors. Light imports only (numpy, the message types): the request process starts in about a second.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True, kw_only=True, eq=False)
class CandidateArrays:
    """A request's ``candidate_grasps``, field by field; grasp i's contacts follow those of the grasps before it
    (``counts`` of them each)."""

    end_effectors: tuple[str, ...]  # (n,)
    grasp_modes: tuple[str, ...]  # (n,)
    positions: np.ndarray  # (n, 3) hand frame in the target's frame, m
    orientations: np.ndarray  # (n, 4) quaternions x, y, z, w (as sent: not normalised)
    apertures: np.ndarray  # (n,) m
    scores: np.ndarray  # (n,)
    counts: np.ndarray  # (n,) contacts per grasp
    contacts: np.ndarray  # (sum of counts, 3) m

    def __len__(self) -> int:
        return len(self.end_effectors)


@dataclass(frozen=True, kw_only=True)
class RequestValues:
    """SelectEndEffector.Request's fields as plain values (same names)."""

    target_id: str
    end_effectors: tuple[str, ...]
    candidate_grasps: CandidateArrays
    max_grasps: int
    approach_axis: np.ndarray  # (3,)
    approach_cone_deg: float
    approach_distance: float
    retreat_distance: float


def candidate_arrays(msgs) -> CandidateArrays:
    """gra_ros_interfaces/Grasp[] -> arrays (one pass over the messages)."""
    positions, orientations, contacts, counts = [], [], [], []
    for m in msgs:
        p, o = m.pose.position, m.pose.orientation
        positions.append((p.x, p.y, p.z))
        orientations.append((o.x, o.y, o.z, o.w))
        counts.append(len(m.contacts))
        contacts.extend((c.x, c.y, c.z) for c in m.contacts)
    return CandidateArrays(
        end_effectors=tuple(m.end_effector for m in msgs), grasp_modes=tuple(m.grasp_mode for m in msgs),
        positions=np.array(positions, dtype=np.float64).reshape(-1, 3),
        orientations=np.array(orientations, dtype=np.float64).reshape(-1, 4),
        apertures=np.array([m.aperture for m in msgs], dtype=np.float64),
        scores=np.array([m.score for m in msgs], dtype=np.float64),
        counts=np.array(counts, dtype=np.int64), contacts=np.array(contacts, dtype=np.float64).reshape(-1, 3))


def request_values(msg) -> RequestValues:
    """A SelectEndEffector.Request as plain values."""
    a = msg.approach_axis
    return RequestValues(
        target_id=msg.target_id, end_effectors=tuple(msg.end_effectors),
        candidate_grasps=candidate_arrays(msg.candidate_grasps), max_grasps=int(msg.max_grasps),
        approach_axis=np.array([a.x, a.y, a.z], dtype=np.float64), approach_cone_deg=float(msg.approach_cone_deg),
        approach_distance=float(msg.approach_distance), retreat_distance=float(msg.retreat_distance))
