"""Scene YAML files -> SceneSnapshot: meshes (looked up in search folders) and primitives at poses.

    frame_id: world
    objects:
      - id: table
        mesh: pybullet_table.obj        # looked up next to the scene file, in each mesh folder given, then in
                                        # the package's data/meshes (../../data/meshes from config/scenes)
        obstacle: true
        pose: {position: [0, 0, 0], rpy_deg: [0, 0, 0]}     # or orientation: [x, y, z, w]
      - id: box_1
        primitive: {box: [0.06, 0.06, 0.10]}   # or cylinder: {radius, height, sections},
                                               # annulus: {r_min, r_max, height, sections}, torus: {major, minor}
        pose: {position: [0.1, 0.0, 0.675]}
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np
import yaml

from .errors import GraError, SceneConfigError
from .mesh import DEFAULT_MAX_FACES, TriangleMesh, load_mesh, mesh_from_arrays, trimesh_arrays
from .scene import SceneObject, SceneSnapshot
from .store import RecordStore
from .transforms import RigidTransform, quaternion_to_matrix, rpy_to_matrix


def primitive_mesh(spec: Any, where: str = "primitive", store: RecordStore | None = None) -> TriangleMesh:
    """A box, cylinder, annulus (tape roll) or torus, centred on the origin, z up; ``store``: where trimesh's
    arrays of it are kept (``mesh.trimesh_arrays``)."""
    if not isinstance(spec, dict) or len(spec) != 1:
        raise SceneConfigError(f"{where}: must be one of box, cylinder, annulus, torus")
    kind, args = next(iter(spec.items()))
    return mesh_from_arrays(*trimesh_arrays(("primitive", repr(spec)), lambda: _primitive(kind, args, where),
                                            store))


def _primitive(kind: str, args: Any, where: str) -> object:
    """trimesh's primitive ``kind`` made of ``args``."""
    import trimesh.creation as tc

    try:
        if kind == "box":
            m = tc.box(extents=[float(x) for x in args])
        elif kind == "cylinder":
            m = tc.cylinder(radius=float(args["radius"]), height=float(args["height"]),
                            sections=int(args.get("sections", 32)))
        elif kind == "annulus":
            m = tc.annulus(r_min=float(args["r_min"]), r_max=float(args["r_max"]), height=float(args["height"]),
                           sections=int(args.get("sections", 32)))
        elif kind == "torus":
            m = tc.torus(major_radius=float(args["major"]), minor_radius=float(args["minor"]),
                         major_sections=int(args.get("major_sections", 32)),
                         minor_sections=int(args.get("minor_sections", 32)))
        else:
            raise SceneConfigError(f"{where}: unknown primitive '{kind}'; use box, cylinder, annulus or torus")
    except (KeyError, TypeError, ValueError) as exc:
        raise SceneConfigError(f"{where}: bad {kind} parameters {args!r}: {exc}") from None
    return m


def pose_from_dict(data: Any, where: str = "pose") -> RigidTransform:
    if data is None:
        return RigidTransform.identity()
    if not isinstance(data, dict):
        raise SceneConfigError(f"{where}: must be a mapping with position and rpy_deg or orientation")
    try:
        pos = np.asarray(data.get("position", [0, 0, 0]), dtype=np.float64)
        if "orientation" in data:
            rot = quaternion_to_matrix(data["orientation"])
        else:
            rot = rpy_to_matrix(*np.deg2rad(np.asarray(data.get("rpy_deg", [0, 0, 0]), dtype=np.float64)))
        return RigidTransform(rot, pos)
    except (GraError, TypeError, ValueError) as exc:
        raise SceneConfigError(f"{where}: {exc}") from None


def find_mesh_file(name: str, search_dirs: Sequence[Path]) -> Path:
    p = Path(name)
    if p.is_absolute():
        if p.is_file():
            return p
    else:
        for d in search_dirs:
            if (d / p).is_file():
                return d / p
    raise SceneConfigError(f"mesh file '{name}' not found in {[str(d) for d in search_dirs]}")


def load_scene(
    path: str | Path, mesh_dirs: Sequence[str | Path] = (), max_faces: int = DEFAULT_MAX_FACES, version: int = 0,
    store: RecordStore | None = None,
) -> SceneSnapshot:
    """Load and validate a scene YAML file; ``store``: the persistent cache, where what trimesh read and built
    of its meshes is kept (``mesh.trimesh_arrays``)."""
    p = Path(path)
    if not p.is_file():
        raise SceneConfigError(f"{p}: scene file not found")
    try:
        data = yaml.safe_load(p.read_text())
    except yaml.YAMLError as exc:
        raise SceneConfigError(f"{p}: not valid YAML: {exc}") from None
    if not isinstance(data, dict) or not isinstance(data.get("objects"), list):
        raise SceneConfigError(f"{p}: must be a mapping with an 'objects' list")
    # config/scenes/x.yaml -> data/meshes/, both in the source tree and under share/gra_ros
    dirs = [p.parent, *(Path(d) for d in mesh_dirs), p.resolve().parent.parent.parent / "data" / "meshes"]
    objects: list[SceneObject] = []
    for i, o in enumerate(data["objects"]):
        where = f"{p}: objects[{i}]"
        if not isinstance(o, dict) or not isinstance(o.get("id"), str) or not o["id"]:
            raise SceneConfigError(f"{where}: needs a non-empty string 'id'")
        if ("mesh" in o) == ("primitive" in o):
            raise SceneConfigError(f"{where} ({o['id']}): give exactly one of 'mesh' or 'primitive'")
        try:
            if "mesh" in o:
                mesh = load_mesh(find_mesh_file(str(o["mesh"]), dirs), max_faces, float(o.get("scale", 1.0)),
                                 store)
            else:
                mesh = primitive_mesh(o["primitive"], f"{where}.primitive", store)
        except SceneConfigError:
            raise
        except GraError as exc:
            raise SceneConfigError(f"{where} ({o['id']}): {exc}") from None
        objects.append(SceneObject(o["id"], mesh, pose_from_dict(o.get("pose"), f"{where}.pose"),
                                   bool(o.get("obstacle", False))))
    ids = [o.id for o in objects]
    if len(set(ids)) != len(ids):
        raise SceneConfigError(f"{p}: object ids must be unique, got {ids}")
    return SceneSnapshot.of(objects, str(data.get("frame_id", "world")), version)
