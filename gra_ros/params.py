"""gra_node's parameters: one spec (type, default, range, description), their checks, and the settings they make.

Pure Python apart from the rcl_interfaces descriptor types, so everything here is tested without DDS. The node
validates a change in its on-set callback (``Settings.changed``: raises ``ParameterError`` with the reason) and
applies the validated settings in its post-set callback. ``config/gra.yaml`` and the README's table are checked
against ``SPECS`` by the tests; ``yaml_text()`` writes the file.
"""

from __future__ import annotations

import glob
import hashlib
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.parameter import Parameter

from .core.analysis import GraParameters
from .core.clustering import ClusteringParameters
from .core.constraints import ConstraintParameters
from .core.errors import GraError
from .core.mcg import EndEffector, load_end_effectors
from .core.motions import RETREATS
from .core.scene import SceneSnapshot
from .core.scene_files import load_scene
from .core.store import RecordStore, default_directory


class ParameterError(GraError):
    """A parameter value that cannot be used; the message says which and why."""


@dataclass(frozen=True, kw_only=True)
class ParamSpec:
    """One parameter. ``kind``: 'double', 'integer', 'string' or 'string_array'; ``read_only``: fixed at start."""

    name: str
    kind: str
    default: Any
    description: str
    lo: float | None = None
    hi: float | None = None
    read_only: bool = False
    yaml_comment: str = ""

    def descriptor(self) -> ParameterDescriptor:
        d = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.kind == "double":
            d.floating_point_range = [FloatingPointRange(from_value=float(self.lo), to_value=float(self.hi))]
        elif self.kind == "integer":
            d.integer_range = [IntegerRange(from_value=int(self.lo), to_value=int(self.hi), step=1)]
        return d

    def coerce(self, value: Any) -> Any:
        """The value as this parameter's type (an integer for a double is converted), or ParameterError."""
        ok = {
            "double": lambda v: isinstance(v, (int, float)) and not isinstance(v, bool),
            "integer": lambda v: isinstance(v, int) and not isinstance(v, bool),
            "string": lambda v: isinstance(v, str),
            "string_array": lambda v: isinstance(v, (list, tuple)) and all(isinstance(s, str) for s in v),
        }[self.kind]
        if not ok(value):
            raise ParameterError(f"{self.name} must be {self.kind.replace('_', ' ')}, got {value!r}")
        if self.kind == "double":
            value = float(value)
            if not math.isfinite(value):
                raise ParameterError(f"{self.name} must be finite, got {value}")
        if self.kind == "string_array":
            value = list(value)
        if self.lo is not None and not (self.lo <= value <= self.hi):
            raise ParameterError(f"{self.name} = {value} is outside [{self.lo:g}, {self.hi:g}]")
        return value


def _d(name: str, default: float, lo: float, hi: float, description: str, comment: str = "") -> ParamSpec:
    return ParamSpec(name=name, kind="double", default=default, lo=lo, hi=hi, description=description,
                     yaml_comment=comment)


def _i(name: str, default: int, lo: int, hi: int, description: str, comment: str = "") -> ParamSpec:
    return ParamSpec(name=name, kind="integer", default=default, lo=lo, hi=hi, description=description,
                     yaml_comment=comment)


SPECS: tuple[ParamSpec, ...] = (
    ParamSpec(name="frame_id", kind="string", default="world", read_only=True,
              description="the scene frame (read-only); inputs in any other frame are rejected",
              yaml_comment="scene frame; poses in any other frame are rejected"),
    ParamSpec(name="end_effector_files", kind="string_array", default=[""],
              description="end-effector YAML files; [''] = every file in share/gra_ros/config/end_effectors",
              yaml_comment='[""] = every YAML in share/gra_ros/config/end_effectors'),
    ParamSpec(name="scene_file", kind="string", default="", read_only=True,
              description="scene YAML loaded at start (read-only; '' = start empty); a missing file stops the node",
              yaml_comment='loaded at start ("" = none), e.g. config/scenes/default_tabletop.yaml'),
    _i("n_samples", 500, 1, 100000, "N: grasp configurations evaluated per end-effector per request",
       "N: grasp configurations evaluated per end-effector per service call"),
    _d("theta_deg", 15.0, 1.0, 180.0, "Theta: rotation step about the contact normal, degrees"),
    _i("max_grasps", 20, 1, 10000, "grasps returned by the service when the request says 0"),
    _d("approach_distance", 0.10, 0.0, 1.0, "straight approach of the open hand checked collision-free before each "
       "returned grasp (its pre_grasp_pose is this far back), m; a request may set its own",
       "approach of the open hand checked before each grasp, m (pre-grasp pose this far back)"),
    _d("retreat_distance", 0.10, 0.0, 1.0, "retreat with the object held checked collision-free after each returned "
       "grasp, m; a request may set its own", "retreat with the object held checked after each grasp, m"),
    ParamSpec(name="retreat", kind="string", default="lift",
              description="direction of the retreat: 'lift' (scene +z, up from the table) or 'reverse' (back along "
              "the approach)", yaml_comment="'lift' (scene +z) or 'reverse' (back along the approach)"),
    _d("pose_tolerance_m", 0.001, 0.0, 1.0, "a pose change below this (and the angle below) is ignored, m",
       "pose changes below this (and below pose_tolerance_deg) do not re-analyse"),
    _d("pose_tolerance_deg", 0.5, 0.0, 90.0, "a rotation below this is ignored, degrees"),
    _i("max_faces", 2000000, 1, 50000000, "meshes with more faces are rejected"),
    _i("max_vertices", 1000000, 3, 50000000, "meshes with more vertices are rejected (before conversion)"),
    _d("workspace_bound_m", 100.0, 0.01, 1.0e6, "no mesh coordinate (object frame) or object position may be "
       "farther from the origin, m: finite but absurd numbers are rejected, not analysed",
       "mesh coordinates and positions beyond this are rejected (wrong units, garbage)"),
    _i("max_candidate_grasps", 20000, 0, 10000000, "select_end_effector requests with more candidate grasps are "
       "refused (send a database in parts)"),
    _d("cache_mb", 1536.0, 16.0, 1.0e6, "memory for cached per-mesh results (clustering, memos, BVHs), MiB; the live "
       "scene's are always kept, others are released oldest first", "per-mesh result caches, MiB (LRU)"),
    ParamSpec(name="disk_cache_dir", kind="string", default="",
              description="directory of the persistent result cache shared by nodes and runs on this machine ('' = "
              "$ROS_HOME/gra_ros/cache, else ~/.ros/gra_ros/cache); a restart on a known scene reads its analysis "
              "from there", yaml_comment='persistent result cache ("" = $ROS_HOME/gra_ros/cache or ~/.ros/...)'),
    _d("disk_cache_mb", 2048.0, 0.0, 1.0e7, "size bound of the persistent result cache, MiB (least recently used "
       "entries go first); 0 = do not use it", "persistent cache bound, MiB (LRU); 0 = off"),
    _i("analysis_processes", 2, 0, 64, "worker processes for cold work (new meshes, objects with nothing to start "
       "from: a start, a new object); 0 or 1 = all in the node's process",
       "processes for cold analysis work; 0/1 = none"),
    _i("answer_processes", 2, 0, 16, "processes answering select_end_effector, each end-effector of a request in one "
       "of them, side by side (the node's own threads keep the GIL for intake and analysis); 0 = in the node's "
       "request thread", "processes answering requests; 0 = in the node"),
    _d("pending_pose_timeout_s", 10.0, 0.0, 3600.0, "how long a pose for an unknown id waits for its mesh, s"),
    _d("initial_epsilon_deg", 0.0, 0.0, 90.0, "clustering: initial normal threshold, degrees",
       "clustering (paper IV-A)"),
    _d("epsilon_step_deg", 5.0, 0.1, 45.0, "clustering: threshold increment, degrees"),
    _d("max_epsilon_deg", 30.0, 0.0, 90.0, "clustering: largest normal threshold, degrees"),
    _d("target_ratio", 0.8, 0.0, 1.0, "clustering: share of surfaces that must hold a contact"),
    _d("normal_tolerance_deg", 20.0, 0.0, 90.0, "delta: normal mismatch allowed when an end-effector sets none",
       "delta (IV-C), when an end-effector file sets none"),
    _d("spin_step_deg", 30.0, 1.0, 180.0, "constraints: sampling of the spin about the first contact's normal",
       "spin sampling about the first contact's normal (IV-C)"),
    _i("rotations_per_assignment", 6, 1, 64, "constraints: best-aligned hand rotations refined per contact-to-surface "
       "assignment (fewer: a faster cold analysis, less graspable area; see the README's trade-off table)",
       "hand rotations refined per assignment (IV-C); fewer = faster, less area"),
    _i("curved_rotations_per_assignment", 2, 1, 64, "constraints: the same for an assignment with a curved strip "
       "(a line contact; its sweeps are widened, so each costs more)",
       "the same for an assignment with a curved strip (line contact)"),
    _d("pruning_tolerance_m", 0.0005, 0.0, 0.05, "pruning: geometry this far below a surface still prunes it",
       "geometry this far below a surface still prunes it (IV-B)"),
    _i("seed", 0, 0, 2**31 - 1, "random seed of grasp sampling (fixed seed: repeatable answers)"),
    _d("debounce_s", 0.05, 0.0, 5.0, "after a mesh or parameter change wait this long before analysing, so a burst "
       "(a whole scene) lands in one analysis, s; pose updates are analysed at once",
       "after a mesh or parameter change, wait this long so a burst lands in one analysis"),
    _d("marker_simplify_m", 0.001, 0.0, 0.05, "marker outlines are simplified this much (display only; ~/surfaces is "
       "exact), m", "marker outlines simplified this much (display only; ~/surfaces is exact)"),
)
BY_NAME: Mapping[str, ParamSpec] = {s.name: s for s in SPECS}

# parameters whose change needs a new analysis (the others act on intake, the service or the display)
ANALYSIS = frozenset({"end_effector_files", "initial_epsilon_deg", "epsilon_step_deg", "max_epsilon_deg",
                      "target_ratio", "normal_tolerance_deg", "spin_step_deg", "rotations_per_assignment",
                      "curved_rotations_per_assignment", "pruning_tolerance_m", "marker_simplify_m"})


def share_dir() -> Path:
    """share/gra_ros of the installed package, or the source tree when run from it."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory("gra_ros"))
    except Exception:  # running from a source tree
        return Path(__file__).resolve().parents[1]


def effector_paths(files: list[str]) -> list[str]:
    paths = [f for f in files if f]
    return paths or sorted(glob.glob(str(share_dir() / "config" / "end_effectors" / "*.yaml")))


def effector_digest(files: list[str]) -> str:
    """What the end-effectors of ``files`` depend on: the files' bytes (unreadable files: their names)."""
    h = hashlib.sha256()
    for p in effector_paths(files):
        try:
            h.update(Path(p).read_bytes())
        except OSError:
            h.update(f"unreadable:{p}".encode())
    return h.hexdigest()


def load_effectors(files: list[str]) -> tuple[EndEffector, ...]:
    """The end-effectors of ``files``; any failure (missing, unreadable, not UTF-8, bad YAML) as ParameterError."""
    paths = effector_paths(files)
    if not paths:
        raise ParameterError("no end-effector files: none given and none in share/gra_ros/config/end_effectors")
    try:
        return load_end_effectors(paths)
    except GraError as exc:
        raise ParameterError(str(exc)) from exc
    except (OSError, UnicodeError, ValueError, TypeError, KeyError) as exc:
        raise ParameterError(f"end_effector_files {paths}: {type(exc).__name__}: {exc}") from exc


@dataclass(frozen=True, kw_only=True)
class Settings:
    """Every parameter value, checked, plus the end-effectors they name; immutable, so threads share it freely."""

    values: Mapping[str, Any]
    effectors: tuple[EndEffector, ...]
    effector_digest: str

    def __getitem__(self, name: str) -> Any:
        return self.values[name]

    @staticmethod
    def create(overrides: Mapping[str, Any] | None = None) -> Settings:
        """The defaults with ``overrides`` applied and checked (start-up); ParameterError names a bad one."""
        unknown = sorted(set(overrides or {}) - set(BY_NAME))
        if unknown:
            raise ParameterError(f"unknown parameters {unknown}; known: {sorted(BY_NAME)}")
        values = {s.name: s.default for s in SPECS}
        values.update({k: BY_NAME[k].coerce(v) for k, v in (overrides or {}).items()})
        return Settings._checked(values, None)

    def changed(self, changes: Mapping[str, Any]) -> Settings:
        """These settings with ``changes`` (already coerced) applied: checked, the end-effectors reloaded only if
        their files changed."""
        values = dict(self.values)
        values.update(changes)
        if values["disk_cache_mb"] > 0.0 and values["disk_cache_dir"] != self.values["disk_cache_dir"]:
            check_directory(Path(values["disk_cache_dir"]).expanduser() if values["disk_cache_dir"]
                            else default_directory())
        same = values["end_effector_files"] == self.values["end_effector_files"] or \
            effector_digest(values["end_effector_files"]) == self.effector_digest
        return Settings._checked(values, (self.effectors, self.effector_digest) if same else None)

    @staticmethod
    def _checked(values: dict[str, Any], effectors: tuple[tuple[EndEffector, ...], str] | None) -> Settings:
        if not values["frame_id"]:
            raise ParameterError("frame_id must be a non-empty frame name")
        if values["retreat"] not in RETREATS:
            raise ParameterError(f"retreat must be one of {list(RETREATS)}, got {values['retreat']!r}")
        if values["max_epsilon_deg"] < values["initial_epsilon_deg"]:
            raise ParameterError(f"max_epsilon_deg ({values['max_epsilon_deg']}) must be >= initial_epsilon_deg "
                                 f"({values['initial_epsilon_deg']})")
        if effectors is None:
            effectors = load_effectors(values["end_effector_files"]), effector_digest(values["end_effector_files"])
        return Settings(values=dict(values), effectors=effectors[0], effector_digest=effectors[1])

    @property
    def disk_cache_path(self) -> Path | None:
        """Where the persistent cache lives, or None when it is off."""
        if self["disk_cache_mb"] <= 0.0:
            return None
        return Path(self["disk_cache_dir"]).expanduser() if self["disk_cache_dir"] else default_directory()

    def needs_analysis(self, other: Settings) -> bool:
        """Whether going from ``other`` to these settings changes the analysis output."""
        if self.effector_digest != other.effector_digest:
            return True
        return any(self.values[k] != other.values[k] for k in ANALYSIS - {"end_effector_files"})

    @property
    def gra(self) -> GraParameters:
        clustering = ClusteringParameters(
            initial_epsilon=math.radians(self["initial_epsilon_deg"]),
            epsilon_step=math.radians(self["epsilon_step_deg"]),
            max_epsilon=math.radians(self["max_epsilon_deg"]),
            target_ratio=self["target_ratio"],
        )
        constraints = ConstraintParameters(
            normal_tolerance=math.radians(self["normal_tolerance_deg"]), spin_step=math.radians(self["spin_step_deg"]),
            rotations_per_assignment=self["rotations_per_assignment"],
            curved_rotations_per_assignment=self["curved_rotations_per_assignment"],
        )
        return GraParameters(clustering, constraints, self["pruning_tolerance_m"])


def check_directory(path: Path) -> None:
    """ParameterError unless ``path`` is (or can be made) a directory this process can write in."""
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".gra_ros_write_check_{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ParameterError(f"disk_cache_dir '{path}' cannot be used: {exc.strerror or exc}") from exc


def coerce_changes(changes: Mapping[str, Any]) -> dict[str, Any]:
    """Run-time changes as their parameters' types; ParameterError for an unknown name or a bad value."""
    out = {}
    for name, value in changes.items():
        spec = BY_NAME.get(name)
        if spec is None:
            raise ParameterError(f"unknown parameter '{name}'")
        out[name] = spec.coerce(value)
    return out


def start_overrides(node) -> dict[str, Any]:
    """The -p / --params-file values given to ``node`` for our parameters, read before they are declared (so an
    integer given for a double is converted, not a crash). rclpy has no public accessor for them; unknown names
    are logged and ignored, as ROS does."""
    given = {name: p.value for name, p in getattr(node, "_parameter_overrides", {}).items()}
    unknown = sorted(n for n in given if n not in BY_NAME and n != "use_sim_time")
    if unknown:
        node.get_logger().warning(f"ignoring unknown parameters {unknown}")
    return {n: v for n, v in given.items() if n in BY_NAME}


def integers_as_doubles(params: list[Parameter]) -> list[Parameter]:
    """Pre-set callback: an integer for a double parameter (``ros2 param set /gra theta_deg 20``) is a double."""
    out = []
    for p in params:
        spec = BY_NAME.get(p.name)
        if spec is not None and spec.kind == "double" and p.type_ == Parameter.Type.INTEGER:
            p = Parameter(p.name, Parameter.Type.DOUBLE, float(p.value))
        out.append(p)
    return out


def load_scene_file(path: str, frame_id: str, max_faces: int, store: RecordStore | None = None) -> SceneSnapshot:
    """The scene_file parameter's scene (a relative path is also looked up in share/gra_ros); ParameterError if it
    is missing, invalid or in another frame (the node then does not start). ``store``: the persistent cache, for
    what trimesh reads of its meshes."""
    p = Path(path)
    if not p.is_absolute() and not p.is_file():
        p = share_dir() / path
    try:
        snap = load_scene(p, max_faces=max_faces, store=store)
    except GraError as exc:
        raise ParameterError(f"scene_file '{path}': {exc}") from exc
    if snap.frame_id != frame_id:
        raise ParameterError(f"scene_file '{path}' is in frame '{snap.frame_id}', not the node's frame_id "
                             f"'{frame_id}'")
    return snap


def _yaml_value(v: Any) -> str:
    if isinstance(v, list):
        return "[" + ", ".join(f'"{s}"' for s in v) + "]"
    if isinstance(v, str):
        return v if v else '""'
    return repr(v)


def yaml_text() -> str:
    """config/gra.yaml as generated from SPECS (``/**:`` so it applies to a node in any namespace)."""
    lines = ["# Every gra_node parameter with its default (generated from gra_ros/params.py; a test keeps it so).",
             "# Use: ros2 run gra_ros gra_node --ros-args --params-file config/gra.yaml",
             "# '/**' applies it to every node that loads it, in any namespace (e.g. -r __ns:=/left).",
             "/**:", "  ros__parameters:"]
    for s in SPECS:
        entry = f"    {s.name}: {_yaml_value(s.default)}"
        comment = s.yaml_comment or s.description
        if s.read_only:
            comment = "read-only; " + comment
        lines.append(f"{entry.ljust(max(36, len(entry) + 1))}# {comment}")  # a long name: one space
    return "\n".join(lines) + "\n"
