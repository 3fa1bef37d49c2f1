"""ROS messages <-> core types: the only module that knows both."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from geometry_msgs.msg import Point, Pose, Vector3
from shape_msgs.msg import Mesh, MeshTriangle
from std_msgs.msg import Header

from gra_ros_interfaces.msg import EndEffectorReport, GraspableSurface, ObjectMesh
from gra_ros_interfaces.msg import Grasp as GraspMsg

from .core.errors import GraError, TooManyFacesError, TooManyVerticesError
from .core.grasps import Grasp, PackedGrasps
from .core.mesh import (
    DEFAULT_MAX_FACES,
    DEFAULT_MAX_VERTICES,
    TriangleMesh,
    unique_rows,
)
from .core.motions import GraspMotion, MotionLimits
from .core.planner import RequestError, SelectionRequest
from .core.selection import Selection
from .core.surfaces import GraspableSubsurface
from .core.transforms import RigidTransform, quaternions_to_matrices
from .request_values import CandidateArrays, RequestValues, request_values


def mesh_arrays(msg: Mesh, max_faces: float = DEFAULT_MAX_FACES, *,
                max_vertices: float = DEFAULT_MAX_VERTICES) -> tuple[np.ndarray, np.ndarray]:
    """A shape_msgs/Mesh's vertices (V, 3) float64 and faces (F, 3) int64, unchecked but for the counts, which are
    checked before any conversion (a TooManyFacesError or TooManyVerticesError)."""
    if len(msg.triangles) > max_faces:
        raise TooManyFacesError(f"mesh has {len(msg.triangles)} faces, more than max_faces={max_faces}")
    if len(msg.vertices) > max_vertices:
        raise TooManyVerticesError(f"mesh has {len(msg.vertices)} vertices, more than max_vertices={max_vertices}")
    vertices = np.array([[p.x, p.y, p.z] for p in msg.vertices], dtype=np.float64).reshape(-1, 3)
    faces = np.array([list(t.vertex_indices) for t in msg.triangles], dtype=np.int64).reshape(-1, 3)
    return vertices, faces


@dataclass(frozen=True, kw_only=True, eq=False)
class ObjectMeshInput:
    """An ObjectMesh with its mesh as arrays: decoded straight from its CDR bytes (``cdr.ObjectMeshDecoder``: no
    Point objects for a 16k-triangle mesh), or read from a message (``object_input``). Same field names."""

    header: Header
    id: str
    operation: int
    is_obstacle: bool
    vertices: np.ndarray  # (V, 3) float64, object frame, m
    faces: np.ndarray  # (F, 3) integer vertex indices
    has_initial_pose: bool
    initial_pose: Pose


def object_input(msg: ObjectMesh, max_faces: float = DEFAULT_MAX_FACES, *,
                 max_vertices: float = DEFAULT_MAX_VERTICES) -> ObjectMeshInput:
    """An ObjectMesh message as ``ObjectMeshInput`` (its mesh's counts checked first, as ``mesh_arrays`` does)."""
    vertices, faces = mesh_arrays(msg.mesh, max_faces, max_vertices=max_vertices)
    return ObjectMeshInput(header=msg.header, id=msg.id, operation=msg.operation, is_obstacle=msg.is_obstacle,
                           vertices=vertices, faces=faces, has_initial_pose=msg.has_initial_pose,
                           initial_pose=msg.initial_pose)


@dataclass(frozen=True, eq=False)
class ObjectFrameMesh:
    """An indexed mesh kept in its object's frame (numpy, not message objects), so a moved object only re-poses
    the vertices."""

    vertices: np.ndarray  # (V, 3) object frame
    faces: np.ndarray  # (F, 3) vertex indices

    def in_scene(self, pose: RigidTransform) -> Mesh:
        msg = Mesh()
        msg.vertices = [Point(x=x, y=y, z=z) for x, y, z in pose.apply(self.vertices).tolist()]
        msg.triangles = [MeshTriangle(vertex_indices=t) for t in self.faces.tolist()]
        return msg


def object_frame_mesh(triangles: np.ndarray, pose: RigidTransform) -> ObjectFrameMesh:
    """(K, 3, 3) scene-frame triangles of an object at ``pose`` -> an indexed object-frame mesh (coincident
    corners merged)."""
    local = pose.inverse().apply(triangles.reshape(-1, 3))
    unique, inverse = unique_rows(np.round(local, 9))
    return ObjectFrameMesh(unique, inverse.reshape(-1, 3).astype(np.uint32))


def indexed_mesh_msg(triangles: np.ndarray) -> Mesh:
    """(K, 3, 3) triangles -> shape_msgs/Mesh with shared vertices (coincident corners merged)."""
    identity = RigidTransform.identity()
    return object_frame_mesh(triangles, identity).in_scene(identity)


def mesh_to_msg(mesh: TriangleMesh) -> Mesh:
    msg = Mesh()
    msg.vertices = [Point(x=x, y=y, z=z) for x, y, z in mesh.vertices.tolist()]
    msg.triangles = [MeshTriangle(vertex_indices=f) for f in mesh.faces.tolist()]
    return msg


def pose_from_msg(p: Pose) -> RigidTransform:
    """A geometry_msgs/Pose as a transform; the quaternion is normalised, zero / NaN raise PoseError."""
    o = p.orientation
    return RigidTransform.from_pose([p.position.x, p.position.y, p.position.z], [o.x, o.y, o.z, o.w])


def pose_to_msg(t: RigidTransform) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in t.translation)
    q = t.quaternion
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in q)
    return p


def subsurface_to_msg(s: GraspableSubsurface, region: Mesh | None = None) -> GraspableSurface:
    """``region``: the subsurface's triangles as a scene-frame mesh, when the caller already has it."""
    return GraspableSurface(
        object_id=s.object_id, end_effector=s.end_effector, grasp_mode=s.grasp_mode,
        contact_index=int(s.contact_index), assignment_id=int(s.assignment_id),
        normal=Vector3(x=float(s.normal[0]), y=float(s.normal[1]), z=float(s.normal[2])), area=float(s.area),
        region=indexed_mesh_msg(s.triangles) if region is None else region,
    )


def vector_to_msg(v: np.ndarray) -> Vector3:
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


def grasp_to_msg(g: Grasp) -> GraspMsg:
    msg = GraspMsg(end_effector=g.end_effector, grasp_mode=g.grasp_mode, pose=pose_to_msg(g.pose),
                   aperture=float(g.aperture),
                   contacts=[Point(x=float(x), y=float(y), z=float(z)) for x, y, z in g.contacts],
                   score=float(g.score))
    m: GraspMotion | None = g.motion
    if m is not None:
        msg.mount_pose, msg.pre_grasp_pose = pose_to_msg(m.mount_pose), pose_to_msg(m.pre_grasp_pose)
        msg.approach_direction, msg.approach_distance = vector_to_msg(m.approach_direction), m.approach_distance
        msg.retreat_direction, msg.retreat_distance = vector_to_msg(m.retreat_direction), m.retreat_distance
        msg.pre_grasp_aperture, msg.mount_frame = m.pre_grasp_aperture, m.mount_frame
    return msg


def candidates_from_arrays(c: CandidateArrays) -> PackedGrasps:
    """A request's candidate_grasps as packed core grasps (their quaternions normalised, as ``pose_from_msg``
    does, bit for bit); a bad one raises RequestError naming ``candidate_grasps[i]``."""
    rotations, ok = quaternions_to_matrices(c.orientations)
    ok &= np.isfinite(c.positions).all(axis=1)
    if not ok.all():
        i = int(np.flatnonzero(~ok)[0])
        try:
            RigidTransform.from_pose(c.positions[i].tolist(), c.orientations[i].tolist())  # raises its reason
        except GraError as exc:
            raise RequestError(f"request rejected: candidate_grasps[{i}]: {exc}") from exc
    labels: dict[tuple[str, str], int] = {}
    label = np.array([labels.setdefault(pair, len(labels)) for pair in zip(c.end_effectors, c.grasp_modes,
                                                                            strict=True)], dtype=np.int64)
    return PackedGrasps(labels=tuple(labels), label=label, rotations=rotations, translations=c.positions,
                        apertures=c.apertures, scores=c.scores, counts=c.counts, contacts=c.contacts)


def _values(msg) -> RequestValues:
    return msg if isinstance(msg, RequestValues) else request_values(msg)


def selection_request(msg, settings) -> SelectionRequest:
    """A SelectEndEffector request (the message or its ``RequestValues``) as the planner's plain values (N, Theta,
    the seed and the number of grasps to return from the parameters where the request leaves them);
    RequestError for more candidates than ``max_candidate_grasps``."""
    values = _values(msg)
    limit, count = settings["max_candidate_grasps"], len(values.candidate_grasps)
    if count > limit:
        raise RequestError(f"request rejected: {count} candidate_grasps, more than "
                           f"max_candidate_grasps={limit}; send them in parts")
    return SelectionRequest(
        target_id=values.target_id, end_effectors=values.end_effectors,
        candidates=candidates_from_arrays(values.candidate_grasps), n_samples=settings["n_samples"],
        theta=math.radians(settings["theta_deg"]), seed=settings["seed"], limits=motion_limits(values, settings),
        max_grasps=values.max_grasps or settings["max_grasps"])


MAX_MOTION_M = 1.0  # a request's approach or retreat distance beyond this is refused (as the parameters' range)


def motion_limits(msg, settings) -> MotionLimits:
    """A request's (message or ``RequestValues``) approach cone and distances (0: the node's parameters);
    RequestError names a bad field."""
    msg = _values(msg)
    distances = {}
    for name in ("approach_distance", "retreat_distance"):
        value = float(getattr(msg, name))
        if not (math.isfinite(value) and 0.0 <= value <= MAX_MOTION_M):
            raise RequestError(f"request rejected: {name} = {value} must be in [0, {MAX_MOTION_M:g}] m (0: the "
                               f"node's {name} parameter, {settings[name]} m)")
        distances[name] = value or settings[name]
    cone = float(msg.approach_cone_deg)
    if not (math.isfinite(cone) and 0.0 <= cone <= 180.0):
        raise RequestError(f"request rejected: approach_cone_deg = {cone} must be in [0, 180] (0: no limit)")
    axis = np.asarray(msg.approach_axis, dtype=np.float64)
    limited = 0.0 < cone < 180.0
    if limited and not (np.all(np.isfinite(axis)) and 1e-9 < float(np.linalg.norm(axis)) < 1e9):
        raise RequestError(f"request rejected: approach_cone_deg = {cone} needs a finite, non-zero approach_axis "
                           f"(the direction the hand moves in, e.g. (0, 0, -1) for top-down), got {axis.tolist()}")
    return MotionLimits(approach_distance=distances["approach_distance"],
                        retreat_distance=distances["retreat_distance"], retreat=settings["retreat"],
                        cone_axis=axis if limited else None, cone_half_angle=math.radians(cone) if limited else 0.0)


def fill_response(response, selection: Selection, limit: int):
    """The planner's Selection into a SelectEndEffector response (``limit`` grasps at most)."""
    response.reports = [EndEffectorReport(
        name=r.name, feasible=r.feasible, reason=r.reason, graspable_area=float(r.graspable_area),
        surface_count=r.surface_count, valid_grasp_count=r.valid_grasp_count,
        computation_time=float(r.computation_time)) for r in selection.reports]
    response.selected_end_effector = selection.selected
    response.grasps = [grasp_to_msg(g) for g in selection.grasps[:limit]]
    response.success = True
    response.message = (f"selected '{selection.selected}' with {len(response.grasps)} grasps" if selection.selected
                        else f"no end-effector can grasp '{selection.target_id}' here: "
                        + "; ".join(f"{r.name}: {r.reason}" for r in selection.reports))
    return response
