"""Typed errors of the geometry core: every rejected input has its own class and a message that names the problem."""


class GraError(ValueError):
    """Base of every input error raised by gra_ros.core."""


class MeshError(GraError):
    """A mesh that cannot be analysed."""


class MeshShapeError(MeshError):
    """Vertex or face arrays of the wrong shape or type."""


class EmptyMeshError(MeshError):
    """No vertices, no faces, or no face with a non-zero area."""


class NonFiniteVertexError(MeshError):
    """A vertex coordinate is NaN or infinite."""


class FaceIndexError(MeshError):
    """A face refers to a vertex that does not exist (negative or out of range)."""


class TooManyFacesError(MeshError):
    """The mesh has more faces than the configured max_faces."""


class TooManyVerticesError(MeshError):
    """The mesh has more vertices than the configured max_vertices."""


class OutOfBoundsError(GraError):
    """Finite but absurd geometry: a coordinate or position beyond the workspace bound, or a mesh too small to be
    in metres."""


class PoseError(GraError):
    """A pose with a non-finite position or a zero / non-finite quaternion."""


class EndEffectorConfigError(GraError):
    """An end-effector (MCG + collision model) description that does not validate."""


class SceneConfigError(GraError):
    """A scene file that does not validate."""


class UnknownObjectError(GraError):
    """An object id that is not in the scene."""
