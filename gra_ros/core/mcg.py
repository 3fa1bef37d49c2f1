"""Motion constraint graphs (paper Sec. III): an end-effector's contacts, distance edges and grasp modes.

A grasp mode is one MCG = {C, E}: contacts (position and outward normal in the end-effector frame, a radius,
optionally a rotation axis, pivot and range) and edges (min/max distance between two contacts). Each
end-effector also has a contact width (upsilon, Sec. IV-B) and a collision model (boxes for palm and fingers,
Sec. V-A). New end-effectors are one YAML file away; everything is validated on load with errors that name
the file and the field.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from pathlib import Path
from typing import Any, NamedTuple, Sequence

import numpy as np
import yaml

from .errors import EndEffectorConfigError
from .transforms import RigidTransform, rotation_about_axis, rpy_to_matrix


@dataclass(frozen=True, eq=False)
class Rotation:
    """A contact may turn by [min_angle, max_angle] rad about ``axis`` through ``pivot`` (end-effector frame)."""

    axis: np.ndarray
    pivot: np.ndarray
    min_angle: float
    max_angle: float

    def samples(self, step: float) -> np.ndarray:
        n = max(1, int(np.ceil((self.max_angle - self.min_angle) / max(step, 1e-6))) + 1)
        return np.linspace(self.min_angle, self.max_angle, n)


@dataclass(frozen=True, eq=False)
class Contact:
    name: str
    position: np.ndarray  # m, end-effector frame
    normal: np.ndarray  # unit, pointing out of the finger pad (towards the object)
    rotation: Rotation | None = None


@dataclass(frozen=True, eq=False)
class DistanceEdge:
    i: int
    j: int
    min_distance: float  # m
    max_distance: float  # m


@dataclass(frozen=True, eq=False)
class CollisionBox:
    """A box of the collision model. ``attached_to`` -1: fixed in the end-effector frame (palm); k: moves with
    contact k, ``center`` then relative to that contact (x along the end-effector x, z along its approach axis,
    y along the contact's outward normal reversed: positive y is behind the pad)."""

    name: str
    size: np.ndarray  # m, full extents
    center: np.ndarray  # m
    attached_to: int = -1


class ContactPose(NamedTuple):
    position: np.ndarray  # (3,) hand frame
    normal: np.ndarray  # (3,) unit, the pad's outward normal, hand frame


@dataclass(frozen=True, eq=False)
class MountFrame:
    """The link the arm commands (its flange side) and where the tool frame (the end-effector frame of the
    modes) sits in it: a grasp's mount pose is its tool pose composed with ``tool_in_mount`` inverted."""

    name: str
    tool_in_mount: RigidTransform


@dataclass(frozen=True, eq=False)
class GraspMode:
    name: str
    contacts: tuple[Contact, ...]
    edges: tuple[DistanceEdge, ...]
    collision: tuple[CollisionBox, ...] | None = None  # None: the end-effector's collision model
    pre_grasp_opening: float | None = None  # m, ``pre_grasp_aperture``; None: the largest opening
    mount: MountFrame | None = None  # None: the end-effector's mount frame

    def edge(self, i: int, j: int) -> DistanceEdge | None:
        for e in self.edges:
            if {e.i, e.j} == {i, j}:
                return e
        return None

    def contact_pose(self, index: int, angle: float = 0.0) -> ContactPose:
        """Contact ``index``'s position and pad normal (hand frame) with its own rotation turned by ``angle``."""
        c = self.contacts[index]
        if c.rotation is None or angle == 0.0:
            return ContactPose(c.position, c.normal)
        rot = rotation_about_axis(c.rotation.axis, angle)
        return ContactPose(c.rotation.pivot + rot @ (c.position - c.rotation.pivot), rot @ c.normal)

    @cached_property
    def parallel(self) -> bool:
        """Two fixed pads facing each other across the line between them (a parallel-jaw gripper, a pinch): its
        fingers close along that line until they touch (``touch.close_parallel``)."""
        if len(self.contacts) != 2 or any(c.rotation is not None for c in self.contacts):
            return False
        a, b = self.contacts
        offset = b.position - a.position
        length = float(np.linalg.norm(offset))
        return bool(a.normal @ b.normal < -0.9999 and length > 1e-9 and offset @ a.normal > 0.9999 * length)

    @cached_property
    def contact_centre(self) -> np.ndarray:
        """(3,) the mean of the contacts' positions (hand frame): a hand's pose puts it on the actual contacts'
        mean."""
        centre = np.mean([c.position for c in self.contacts], axis=0)
        centre.setflags(write=False)
        return centre

    @property
    def aperture_range(self) -> tuple[float, float]:
        """Smallest edge minimum and largest edge maximum: the opening a grasp of this mode can have."""
        return min(e.min_distance for e in self.edges), max(e.max_distance for e in self.edges)

    @property
    def pre_grasp_aperture(self) -> float:
        """The opening of the hand before it closes (m): the file's ``pre_grasp_aperture``, else fully open."""
        return self.aperture_range[1] if self.pre_grasp_opening is None else self.pre_grasp_opening


@dataclass(frozen=True, eq=False)
class EndEffector:
    name: str
    contact_radius: float  # m, r
    contact_width: float  # m, upsilon
    modes: tuple[GraspMode, ...]
    collision: tuple[CollisionBox, ...]
    approach_axis: np.ndarray  # end-effector frame, the direction the hand moves to reach the object
    normal_tolerance: float | None = None  # rad, delta; None: the analysis default
    finger_clearance: float = 0.002  # m between a pad and the object's surface when placed for a check
    source: str = ""
    line_contact_radius: float | None = None  # m: the pad's footprint on a handle or a thin side (None: r only)
    mount: MountFrame = MountFrame("tool", RigidTransform.identity())  # the frame the arm commands

    def mount_for(self, mode: GraspMode) -> MountFrame:
        """The mount frame of ``mode``: its own (a mode holding the object deeper moves the tool point), else the
        end-effector's."""
        return self.mount if mode.mount is None else mode.mount

    @property
    def footprints(self) -> tuple[float, ...]:
        """The contact footprints a surface may hold, largest first: the area contact r, then the line contact."""
        line = self.line_contact_radius
        return (self.contact_radius,) if line is None or line >= self.contact_radius else (self.contact_radius, line)

    def tolerance(self, default: float) -> float:
        """delta (rad): this end-effector's own normal tolerance, else ``default``."""
        return self.normal_tolerance if self.normal_tolerance is not None else default

    def collision_for(self, mode: GraspMode) -> tuple[CollisionBox, ...]:
        return self.collision if mode.collision is None else mode.collision

    def mode(self, name: str) -> GraspMode:
        for m in self.modes:
            if m.name == name:
                return m
        raise KeyError(name)


def _fail(src: str, where: str, msg: str) -> EndEffectorConfigError:
    return EndEffectorConfigError(f"{src}: {where}: {msg}")


def _vec(src: str, where: str, value: Any, length: int = 3, unit: bool = False, positive: bool = False) -> np.ndarray:
    try:
        v = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise _fail(src, where, f"must be a list of {length} numbers, got {value!r}") from None
    if v.shape != (length,) or not np.all(np.isfinite(v)):
        raise _fail(src, where, f"must be a list of {length} finite numbers, got {value!r}")
    if unit:
        n = float(np.linalg.norm(v))
        if n < 1e-9:
            raise _fail(src, where, "must not be the zero vector")
        v = v / n
    if positive and np.any(v <= 0):
        raise _fail(src, where, f"every entry must be > 0, got {value!r}")
    return v


def _num(src: str, where: str, value: Any, low: float | None = None, high: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not np.isfinite(value):
        raise _fail(src, where, f"must be a finite number, got {value!r}")
    if low is not None and value < low:
        raise _fail(src, where, f"must be >= {low}, got {value}")
    if high is not None and value > high:
        raise _fail(src, where, f"must be <= {high}, got {value}")
    return float(value)


def _known_keys(src: str, where: str, data: dict, allowed: set[str]) -> None:
    extra = set(data) - allowed
    if extra:
        raise _fail(src, where, f"unknown keys {sorted(extra)}; allowed: {sorted(allowed)}")


def end_effector_from_dict(data: Any, source: str = "<dict>") -> EndEffector:
    """Validate a parsed YAML document into an EndEffector."""
    src = source
    if not isinstance(data, dict):
        raise _fail(src, "top level", "must be a mapping")
    _known_keys(src, "top level", data, {"name", "contact_radius", "contact_width", "normal_tolerance_deg",
                                         "finger_clearance", "approach", "approach_axis", "modes", "collision",
                                         "description", "line_contact_radius", "source_data", "mount_frame"})
    for key in ("name", "contact_radius", "contact_width", "modes"):
        if key not in data:
            raise _fail(src, "top level", f"missing required key '{key}'")
    name = data["name"]
    if not isinstance(name, str) or not name.strip() or any(c.isspace() for c in name):
        raise _fail(src, "name", f"must be a non-empty string without spaces, got {name!r}")
    radius = _num(src, "contact_radius", data["contact_radius"], 1e-4, 0.2)
    width = _num(src, "contact_width", data["contact_width"], 0.0, 0.5)
    tol = data.get("normal_tolerance_deg")
    delta = None if tol is None else np.deg2rad(_num(src, "normal_tolerance_deg", tol, 0.0, 90.0))
    clearance = _num(src, "finger_clearance", data.get("finger_clearance", 0.002), 0.0, 0.05)
    line = data.get("line_contact_radius")
    line_radius = None if line is None else _num(src, "line_contact_radius", line, 1e-4, radius)
    approach = _approach(src, data)
    mount = MountFrame("tool", RigidTransform.identity())  # none given: the arm commands the tool frame itself
    if data.get("mount_frame") is not None:
        mount = _mount(src, "mount_frame", data["mount_frame"], mount)
    modes_raw = data["modes"]
    if not isinstance(modes_raw, list) or not modes_raw:
        raise _fail(src, "modes", "must be a non-empty list of grasp modes")
    modes: list[GraspMode] = []
    for mi, m in enumerate(modes_raw):
        where = f"modes[{mi}]"
        if not isinstance(m, dict):
            raise _fail(src, where, "must be a mapping")
        _known_keys(src, where, m, {"name", "contacts", "edges", "collision", "pre_grasp_aperture", "mount_frame"})
        mname = m.get("name")
        if not isinstance(mname, str) or not mname:
            raise _fail(src, f"{where}.name", "must be a non-empty string")
        craw = m.get("contacts")
        if not isinstance(craw, list) or len(craw) < 2:
            raise _fail(src, f"{where}.contacts", "must list at least two contacts")
        contacts: list[Contact] = []
        for ci, c in enumerate(craw):
            cw = f"{where}.contacts[{ci}]"
            if not isinstance(c, dict):
                raise _fail(src, cw, "must be a mapping")
            _known_keys(src, cw, c, {"name", "position", "normal", "rotation"})
            rot = None
            if c.get("rotation") is not None:
                r = c["rotation"]
                if not isinstance(r, dict):
                    raise _fail(src, f"{cw}.rotation", "must be a mapping with axis, min_deg, max_deg")
                _known_keys(src, f"{cw}.rotation", r, {"axis", "pivot", "min_deg", "max_deg"})
                lo = _num(src, f"{cw}.rotation.min_deg", r.get("min_deg"), -180, 180)
                hi = _num(src, f"{cw}.rotation.max_deg", r.get("max_deg"), -180, 180)
                if hi < lo:
                    raise _fail(src, f"{cw}.rotation", f"max_deg ({hi}) < min_deg ({lo})")
                pos = _vec(src, f"{cw}.position", c.get("position"))
                rot = Rotation(
                    _vec(src, f"{cw}.rotation.axis", r.get("axis"), unit=True),
                    _vec(src, f"{cw}.rotation.pivot", r.get("pivot", pos.tolist())),
                    float(np.deg2rad(lo)), float(np.deg2rad(hi)),
                )
            contacts.append(Contact(
                str(c.get("name", f"c{ci}")),
                _vec(src, f"{cw}.position", c.get("position")),
                _vec(src, f"{cw}.normal", c.get("normal"), unit=True),
                rot,
            ))
        eraw = m.get("edges")
        if not isinstance(eraw, list) or not eraw:
            raise _fail(src, f"{where}.edges", "must list at least one distance edge")
        edges: list[DistanceEdge] = []
        for ei, e in enumerate(eraw):
            ew = f"{where}.edges[{ei}]"
            if not isinstance(e, dict):
                raise _fail(src, ew, "must be a mapping with between, min, max")
            _known_keys(src, ew, e, {"between", "min", "max"})
            b = e.get("between")
            if (not isinstance(b, list) or len(b) != 2 or not all(isinstance(k, int) and not isinstance(k, bool)
                                                                   for k in b)):
                raise _fail(src, f"{ew}.between", f"must be two contact indices, got {b!r}")
            if not all(0 <= k < len(contacts) for k in b) or b[0] == b[1]:
                raise _fail(src, f"{ew}.between", f"indices must be distinct and in 0..{len(contacts) - 1}, got {b}")
            lo = _num(src, f"{ew}.min", e.get("min"), 0.0, 2.0)
            hi = _num(src, f"{ew}.max", e.get("max"), 0.0, 2.0)
            if hi < lo:
                raise _fail(src, ew, f"max ({hi}) < min ({lo})")
            edges.append(DistanceEdge(b[0], b[1], lo, hi))
        covered = {k for e in edges for k in (e.i, e.j)}
        if covered != set(range(len(contacts))):
            raise _fail(src, f"{where}.edges", f"contacts {sorted(set(range(len(contacts))) - covered)} have no edge")
        mode_boxes = None if m.get("collision") is None else _boxes(src, f"{where}.collision", m["collision"],
                                                                    len(contacts))
        widest = max(e.max_distance for e in edges)
        pre = m.get("pre_grasp_aperture")
        pre = None if pre is None else _num(src, f"{where}.pre_grasp_aperture", pre, 0.0, widest)
        mode_mount = None if m.get("mount_frame") is None else _mount(src, f"{where}.mount_frame", m["mount_frame"],
                                                                       mount)
        modes.append(GraspMode(mname, tuple(contacts), tuple(edges), mode_boxes, pre, mode_mount))
    if len({m.name for m in modes}) != len(modes):
        raise _fail(src, "modes", "grasp mode names must be unique")
    users = [len(m.contacts) for m in modes if m.collision is None] or [len(m.contacts) for m in modes]
    boxes = _boxes(src, "collision", data.get("collision", []), min(users))
    return EndEffector(name, radius, width, tuple(modes), boxes, approach, delta, clearance, src, line_radius, mount)


def _approach(src: str, data: dict) -> np.ndarray:
    """The approach axis (hand frame): ``approach``, or its older spelling ``approach_axis``; both must agree."""
    given = {k: _vec(src, k, data[k], unit=True) for k in ("approach", "approach_axis") if k in data}
    if len(given) == 2 and not np.allclose(given["approach"], given["approach_axis"]):
        raise _fail(src, "approach", "approach and approach_axis (its older spelling) differ; give one")
    return next(iter(given.values()), np.array([0.0, 0.0, 1.0]))


def _mount(src: str, where: str, raw: Any, base: MountFrame) -> MountFrame:
    """A ``mount_frame`` mapping: ``name`` and the tool frame's pose in it (``tool_position`` m,
    ``tool_rpy_deg``); a mode's entry inherits what it leaves out from ``base``."""
    if not isinstance(raw, dict):
        raise _fail(src, where, "must be a mapping with name, tool_position, tool_rpy_deg")
    _known_keys(src, where, raw, {"name", "tool_position", "tool_rpy_deg"})
    name = raw.get("name", base.name)
    if not isinstance(name, str) or not name.strip() or any(c.isspace() for c in name):
        raise _fail(src, f"{where}.name", f"must be a non-empty frame name without spaces, got {name!r}")
    position = (_vec(src, f"{where}.tool_position", raw["tool_position"]) if "tool_position" in raw
                else base.tool_in_mount.translation)
    if float(np.linalg.norm(position)) > 2.0:
        raise _fail(src, f"{where}.tool_position", f"must lie within 2 m of the mount, got {position.tolist()}")
    rotation = (rpy_to_matrix(*np.deg2rad(_vec(src, f"{where}.tool_rpy_deg", raw["tool_rpy_deg"])))
                if "tool_rpy_deg" in raw else base.tool_in_mount.rotation)
    return MountFrame(name, RigidTransform(rotation, position))


def _boxes(src: str, where: str, coll: Any, n_contacts: int) -> tuple[CollisionBox, ...]:
    if not isinstance(coll, list):
        raise _fail(src, where, "must be a list of boxes")
    boxes: list[CollisionBox] = []
    for bi, b in enumerate(coll):
        bw = f"{where}[{bi}]"
        if not isinstance(b, dict):
            raise _fail(src, bw, "must be a mapping with name, size, center")
        _known_keys(src, bw, b, {"name", "size", "center", "attached_to"})
        att = b.get("attached_to", -1)
        if isinstance(att, bool) or not isinstance(att, int) or not -1 <= att < n_contacts:
            raise _fail(src, f"{bw}.attached_to", f"must be -1 (palm) or a contact index 0..{n_contacts - 1}")
        boxes.append(CollisionBox(
            str(b.get("name", f"box{bi}")),
            _vec(src, f"{bw}.size", b.get("size"), positive=True),
            _vec(src, f"{bw}.center", b.get("center", [0, 0, 0])),
            att,
        ))
    return tuple(boxes)


def load_end_effector(path: str | Path) -> EndEffector:
    """Load and validate one end-effector YAML file."""
    p = Path(path)
    if not p.is_file():
        raise EndEffectorConfigError(f"{p}: end-effector file not found")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise EndEffectorConfigError(f"{p}: not valid YAML: {exc}") from None
    return end_effector_from_dict(data, str(p))


def load_end_effectors(paths: Sequence[str | Path]) -> tuple[EndEffector, ...]:
    effectors = tuple(load_end_effector(p) for p in paths)
    names = [e.name for e in effectors]
    if len(set(names)) != len(names):
        raise EndEffectorConfigError(f"end-effector names must be unique, got {names}")
    return effectors
