"""Publishing the large outputs (GraspableSurfaceArray, MarkerArray) without re-serialising what did not change;
reading the large input (ObjectMesh) without a Python object per vertex.

rclpy converts every geometry_msgs/Point of a message from Python to C on each publish: for the default scene's
~/surfaces (165k vertices) that is ~0.3 s per analysis, even when one object moved. The array's CDR encoding is
a prefix (header, scene_version, computation_time), a count, the elements, and the object ids; an element's
bytes depend only on the element and on whether it starts 8-byte aligned (it holds float64s). The first element
starts at 4 mod 8 and ends 8-aligned (its last field is its vertices), so every later one starts 8-aligned.
Each subsurface's message is therefore serialised once in both alignments and the array is assembled by
concatenation.

A moved object's elements are encoded straight from its numpy vertices (``SurfaceEncoder``), without building
Point objects. This relies on the RMW's CDR layout, so ``SurfaceArrayAssembler`` and ``SurfaceEncoder`` check
themselves on the node's first real output
(the assembled bytes must decode to exactly what the ordinary serialisation decodes to; bytes are not compared:
the serializer leaves padding uninitialised) and falls back to ordinary serialisation if they do not.

A new marker's tail is written from its numpy points (``MarkerTailEncoder``), checked the same way on its first
marker. The other way, ``ObjectMeshDecoder`` reads an incoming ObjectMesh's vertices and faces as arrays from its
bytes (no Point and MeshTriangle objects), checked once, when it is made, against rclpy's deserialisation of
messages that put every later field at every alignment the layout allows.
"""

from __future__ import annotations

import math
import struct
from typing import Callable

import numpy as np
from builtin_interfaces.msg import Time
from geometry_msgs.msg import Point, Pose, Quaternion
from rclpy.serialization import deserialize_message, serialize_message
from shape_msgs.msg import MeshTriangle
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from gra_ros_interfaces.msg import GraspableSurface, GraspableSurfaceArray, ObjectMesh

from .conversions import ObjectMeshInput, object_input

_FIELDS = list(GraspableSurfaceArray.get_fields_and_field_types())
_SEQUENCES_AFTER_SURFACES = len(_FIELDS) - _FIELDS.index("surfaces") - 1  # object_ids, pending_ids (string[])
_TAIL = 4 * _SEQUENCES_AFTER_SURFACES  # bytes of those sequences' counts when they are empty


class ElementBytes:
    """One GraspableSurface serialised for both start alignments. ``release()`` drops the message (hundreds of
    thousands of Point objects for a scene, which the garbage collector would otherwise keep traversing) once
    the assembler is trusted."""

    def __init__(self, msg: GraspableSurface) -> None:
        self.msg: GraspableSurface | None = msg
        self.aligned = serialize_message(msg)[4:]  # a message alone starts 8-aligned after the encapsulation
        one = serialize_message(GraspableSurfaceArray(surfaces=[msg]))
        self.unaligned = one[_EMPTY_ARRAY_LENGTH - _TAIL:-_TAIL]  # an array's first element starts at 4 mod 8

    def release(self) -> None:
        self.msg = None

    @classmethod
    def of_bytes(cls, aligned: bytes, unaligned: bytes) -> ElementBytes:
        """An element encoded without a message (``SurfaceEncoder``)."""
        element = cls.__new__(cls)
        element.msg, element.aligned, element.unaligned = None, aligned, unaligned
        return element


def _surface_bytes(names: tuple[str, str, str], indices: tuple[int, int], normal: np.ndarray, area: float,
                   faces: np.ndarray, vertices: np.ndarray) -> tuple[bytes, bytes]:
    """A GraspableSurface's little-endian CDR bytes from arrays, for an element starting at 0 and at 4 mod 8.
    Written once: the two differ only in the padding before the normal, the first 8-aligned field (the 4-aligned
    fields before it pad alike, and everything after it starts 8-aligned in both)."""
    head = bytearray()
    for name in names:  # object_id, end_effector, grasp_mode
        head.extend(_pad(len(head), 4))
        head.extend(_cdr_string(name))
    head.extend(_pad(len(head), 4))
    head.extend(struct.pack("<II", *indices))

    # from the normal on, relative to its 8-aligned start; region: triangles (uint32[3] each), then vertices
    rest = bytearray(struct.pack("<4d", *normal, area))
    rest.extend(struct.pack("<I", len(faces)))
    rest.extend(np.ascontiguousarray(faces, dtype="<u4").tobytes())
    rest.extend(_pad(len(rest), 4))
    rest.extend(struct.pack("<I", len(vertices)))
    rest.extend(_pad(len(rest), 8))
    rest.extend(np.ascontiguousarray(vertices, dtype="<f8").tobytes())
    return tuple(b"".join((head, _pad(start + len(head), 8), rest)) for start in (0, 4))


class SurfaceEncoder:
    """GraspableSurface bytes straight from numpy (no Point objects: a moved object's elements in a few ms instead
    of ~0.1 s). Trusted after its first element decodes, alone and as an array's first element, to exactly the
    message the ordinary conversion makes; otherwise ``element`` returns None and the caller converts."""

    def __init__(self) -> None:
        self.trusted: bool | None = None if serialize_message(GraspableSurfaceArray())[1] == 1 else False

    def element(self, fields: tuple, faces: np.ndarray, vertices: np.ndarray,
                reference: Callable[[], GraspableSurface]) -> ElementBytes | None:
        """``fields``: (names, indices, normal, area) as ``_surface_bytes`` takes them; ``reference()``: the
        ordinary message, built only for the check."""
        if self.trusted is False:
            return None
        element = ElementBytes.of_bytes(*_surface_bytes(*fields, faces, vertices))
        if self.trusted is None:
            msg = reference()
            alone = _decoded(serialize_message(msg)[:4] + element.aligned, GraspableSurface)
            shell = GraspableSurfaceArray()
            first = _decoded(assemble_surface_array(shell, [element]), GraspableSurfaceArray)
            self.trusted = alone == msg and first is not None and list(first.surfaces) == [msg]
            if not self.trusted:
                return None
        return element


_EMPTY_ARRAY_LENGTH = len(serialize_message(GraspableSurfaceArray()))  # prefix + count + the empty tail


def assemble_surface_array(shell: GraspableSurfaceArray, elements: list[ElementBytes]) -> bytes:
    """The CDR bytes of ``shell`` with ``elements`` as its surfaces (``shell.surfaces`` must be empty)."""
    without_ids = GraspableSurfaceArray(header=shell.header, scene_version=shell.scene_version,
                                        computation_time=shell.computation_time)
    # where the surfaces count starts: before its own count and those of the (empty) sequences after it
    prefix_end = len(serialize_message(without_ids)) - 4 - _TAIL
    full = serialize_message(shell)
    little = full[1] == 1  # CDR_LE encapsulation
    count = struct.pack("<I" if little else ">I", len(elements))
    body = [elements[0].unaligned] + [e.aligned for e in elements[1:]] if elements else []
    head, tail = bytearray(full[:prefix_end]), full[prefix_end + 4:]
    if little:  # padding zeroed: rclpy leaves it as the memory held, so equal arrays differed in those bytes
        frame_end = 4 + 8 + len(_cdr_string(shell.header.frame_id))  # after the header's stamp and frame_id
        head[frame_end:frame_end + (-(frame_end - 4)) % 8] = _pad(frame_end - 4, 8)
        zeroed = string_sequences((shell.object_ids, shell.pending_ids), prefix_end)
        tail = zeroed if len(zeroed) == len(tail) else tail
    return b"".join([head, count, *body, tail])


def string_sequences(sequences, offset: int) -> bytes:
    """Little-endian CDR of string sequences one after the other, the first at body offset ``offset`` (where the
    padding before each count and string is measured from), padding zero."""
    out = bytearray()
    for sequence in sequences:
        out += _pad(offset + len(out), 4) + struct.pack("<I", len(sequence))
        for text in sequence:
            out += _pad(offset + len(out), 4) + _cdr_string(text)
    return bytes(out)


class CheckedFastPath:
    """A fast serialisation that is trusted only after it decoded to exactly what the ordinary one decodes to, on
    the node's real output; otherwise the ordinary serialisation is used from then on."""

    def __init__(self, msg_type: type, what: str, usable: bool = True) -> None:
        self.msg_type, self.what = msg_type, what
        self.trusted: bool | None = None if usable else False  # None: not checked yet

    def serialize(self, fast: Callable[[], bytes], ordinary: Callable[[], object]) -> tuple[bytes, str | None]:
        """(bytes, a warning or None); ``fast`` builds the bytes, ``ordinary`` the message."""
        if self.trusted is False:
            return serialize_message(ordinary()), None
        data = fast()
        if self.trusted is None:
            plain = serialize_message(ordinary())
            self.trusted = _decoded(data, self.msg_type) == _decoded(plain, self.msg_type)
            if not self.trusted:
                return plain, (f"this RMW does not encode {self.msg_type.__name__} in the CDR layout the fast path "
                               f"assumes; {self.what} is serialised the ordinary way from now on (slower, same "
                               "content)")
        return data, None


class SurfaceArrayAssembler(CheckedFastPath):
    """~/surfaces from cached element bytes (elements are never released while it is not trusted)."""

    def __init__(self) -> None:
        super().__init__(GraspableSurfaceArray, "~/surfaces")

    def serialize_array(self, shell: GraspableSurfaceArray, elements: list[ElementBytes]) -> tuple[bytes, str | None]:
        return self.serialize(lambda: assemble_surface_array(shell, elements), lambda: _full(shell, elements))


def _decoded(data: bytes, msg_type: type) -> object | None:
    """The message the bytes decode to (float32 fields rounded as on the wire), None when they do not decode."""
    try:
        return deserialize_message(data, msg_type)
    except Exception:  # any decoding failure means "not the layout we assumed"
        return None


def _full(shell: GraspableSurfaceArray, elements: list[ElementBytes]) -> GraspableSurfaceArray:
    return GraspableSurfaceArray(header=shell.header, scene_version=shell.scene_version,
                                 computation_time=shell.computation_time, object_ids=shell.object_ids,
                                 pending_ids=shell.pending_ids, surfaces=[e.msg for e in elements])


# ---------------------------------------------------------------------------------------------- MarkerArray
# A Marker is a head that changes every publish (header, ns, id, type, action, pose) and a tail that does not
# (scale, colour, ..., points, ..., text). The pose is float64s, so the tail always starts 8-aligned and its bytes
# do not depend on where the marker sits in the array: the tail is serialised once per marker, the head is
# encoded here for its actual offset.


def _pad(offset: int, alignment: int) -> bytes:
    return b"\0" * ((-offset) % alignment)


def _cdr_string(s: str) -> bytes:
    raw = s.encode("utf-8") + b"\0"
    return struct.pack("<I", len(raw)) + raw


class _MarkerHeads:
    """Encodes Markers' fields up to and including ``pose`` (little-endian CDR) at a given offset (relative to the
    end of the encapsulation header), from pieces kept for one array: the header (stamp and frame_id, shared by
    every marker of one publish), each namespace and each pose (shared by an object's markers). From the head's
    4-aligned start the pieces' padding is fixed, except before the 8-aligned pose."""

    def __init__(self) -> None:
        self._headers: dict[int, bytes] = {}
        self._names: dict[tuple[int, str], bytes] = {}
        self._poses: dict[int, bytes] = {}

    def encode(self, m: Marker, offset: int) -> bytes:
        lead = _pad(offset, 4)
        header = self._headers.get(id(m.header))
        if header is None:
            stamp = m.header.stamp
            header = struct.pack("<iI", stamp.sec, stamp.nanosec) + _cdr_string(m.header.frame_id)
            self._headers[id(m.header)] = header
        name = self._names.get((len(header) % 4, m.ns))
        if name is None:  # the namespace, padded so that id, type and action start 4-aligned
            text = _pad(len(header), 4) + _cdr_string(m.ns)
            name = self._names[(len(header) % 4, m.ns)] = text + _pad(len(header) + len(text), 4)
        pose = self._poses.get(id(m.pose))
        if pose is None:
            p, q = m.pose.position, m.pose.orientation
            pose = self._poses[id(m.pose)] = struct.pack("<7d", p.x, p.y, p.z, q.x, q.y, q.z, q.w)
        before_pose = offset + len(lead) + len(header) + len(name) + 12
        return b"".join((lead, header, name, struct.pack("<iii", m.id, m.type, m.action), _pad(before_pose, 8),
                         pose))


def marker_tail(m: Marker) -> bytes:
    """A Marker's bytes after its pose (they stay valid while only header, ns, id, type, action, pose change)."""
    return serialize_message(m)[4 + len(_MarkerHeads().encode(m, 0)):]


def _marker_tail_bytes(m: Marker, points: np.ndarray) -> bytes:
    """``marker_tail`` of ``m`` with ``points`` (N, 3) as its points, from its scale, colour and text (every other
    field after the pose at its default)."""
    c = m.color
    return subsurface_tail((m.scale.x, m.scale.y, m.scale.z), (c.r, c.g, c.b, c.a), m.text, points)


def subsurface_tail(scale: tuple[float, float, float], rgba: tuple[float, float, float, float], text: str,
                    points: np.ndarray) -> bytes:
    """A Marker's bytes after its pose with this scale, colour (float32 each in the message), text and ``points``
    (N, 3), every other field at its default. The tail starts 8-aligned, so its own offsets give the padding.
    Valid as ``marker_tail`` once a ``MarkerTailEncoder`` is trusted (it checks this very layout)."""
    out = bytearray()

    def u32(*values: int) -> None:
        out.extend(_pad(len(out), 4) + struct.pack(f"<{len(values)}I", *values))

    def string(text: str) -> None:
        out.extend(_pad(len(out), 4) + _cdr_string(text))

    out.extend(struct.pack("<3d4fiIB", *scale, *rgba, 0, 0, 0))
    u32(len(points))  # (scale, colour, lifetime, frame_locked before them)
    if len(points):
        out.extend(_pad(len(out), 8) + np.ascontiguousarray(points, dtype="<f8").tobytes())
    u32(0)  # colors
    string("")  # texture_resource
    u32(0, 0)  # texture: its header's stamp, frame_id, its format, data
    string("")
    string("")
    u32(0)
    u32(0)  # uv_coordinates
    string(text)
    string("")  # mesh_resource
    string("")  # mesh_file: filename, data
    u32(0)
    out.append(0)  # mesh_use_embedded_materials
    return bytes(out)


def _plain_tail_fields(m: Marker) -> bool:
    """Whether every field after the pose other than scale, colour, points and text is at its default."""
    t = m.texture
    return not (m.lifetime.sec or m.lifetime.nanosec or m.frame_locked or m.colors or m.texture_resource
                or t.header.frame_id or t.header.stamp.sec or t.header.stamp.nanosec or t.format or len(t.data)
                or m.uv_coordinates or m.mesh_resource or m.mesh_file.filename or len(m.mesh_file.data)
                or m.mesh_use_embedded_materials)


class MarkerTailEncoder:
    """``marker_tail`` of a subsurface's marker (thousands of points) without a Point object per point, nor
    rclpy's serialisation: the tail written from the marker's scale, colour and text and the points' array.
    Trusted after its first tail decodes to exactly the ordinary marker's; otherwise ``tail`` returns None and
    the caller converts."""

    def __init__(self) -> None:
        self.trusted: bool | None = None if serialize_message(Marker())[1] == 1 else False

    def tail(self, marker: Marker, points: np.ndarray, reference: Callable[[], Marker]) -> bytes | None:
        """``marker`` (no points) with ``points`` (N, 3); ``reference()``: the ordinary marker, built only for the
        check."""
        if self.trusted is False or marker.points or not _plain_tail_fields(marker):
            return None
        data = _marker_tail_bytes(marker, points)
        if self.trusted is None:
            ordinary = reference()
            head = serialize_message(ordinary)[:4] + _MarkerHeads().encode(ordinary, 0)
            self.trusted = _decoded(head + data, Marker) == _decoded(head + marker_tail(ordinary), Marker)
            if not self.trusted:
                return None
        return data


def assemble_marker_array(markers: list[Marker], tails: list[bytes], stamps: list[int] | None = None) -> bytes:
    """The CDR bytes of MarkerArray(markers), given each marker's ``marker_tail``; ``stamps``, if given, gets
    the byte offset of every marker's header stamp (int32 sec, uint32 nanosec) in them."""
    parts = [serialize_message(MarkerArray())[:4], struct.pack("<I", len(markers))]
    heads = _MarkerHeads()  # ids of headers and poses are only stable within one array
    offset = 4
    for m, tail in zip(markers, tails, strict=True):
        head = heads.encode(m, offset)
        if stamps is not None:  # after the encapsulation and the head's alignment
            stamps.append(4 + offset + (-offset) % 4)
        parts.append(head)
        parts.append(tail)
        offset += len(head) + len(tail)
    return b"".join(parts)


class MarkerArrayAssembler(CheckedFastPath):
    """The MarkerArray from cached tails (the head encoder writes little-endian CDR only)."""

    def __init__(self) -> None:
        super().__init__(MarkerArray, "the MarkerArray", usable=serialize_message(MarkerArray())[1] == 1)

    def serialize_array(self, markers: list[Marker], tails: list[bytes], stamps: list[int] | None = None
                        ) -> tuple[bytes, str | None]:
        """(bytes, a warning or None); ``stamps`` gets the stamps' offsets when the fast path made the bytes (it
        stays empty when they are the ordinary serialisation's)."""
        found: list[int] = []
        data, warning = self.serialize(lambda: assemble_marker_array(markers, tails, found),
                                       lambda: MarkerArray(markers=markers))
        if stamps is not None and self.trusted:
            stamps.extend(found)
        return data, warning


def surface_array_offsets(frame_id: str) -> tuple[int, int]:
    """Byte offsets of the header stamp and of ``computation_time`` in a little-endian GraspableSurfaceArray
    whose header's frame is ``frame_id``: header (stamp, frame_id), scene_version (uint64, 8-aligned),
    computation_time (float64)."""
    after_frame = 8 + 4 + len(frame_id.encode("utf-8")) + 1
    return 4, 4 + after_frame + (-after_frame) % 8 + 8


def surface_array_complete(data: bytes) -> bool:
    """Whether a serialized GraspableSurfaceArray (CDR, as a raw subscription gets it) has no ``pending_ids``,
    read from its last bytes instead of deserialising ~7 MB (~0.3 s in Python). ``pending_ids`` is its last field:
    empty, the array ends with that sequence's uint32 count, zero; otherwise with its last id, a non-empty string
    (the node accepts no empty id) and its terminating NUL, so a byte other than zero is among the last four.
    Trailing padding, which the encapsulation's options count in their last two bits, is left out first."""
    end = len(data) - (data[3] & 0x3 if len(data) >= 4 else 0)  # (no slice of the whole: a 7 MB copy per call)
    return end >= 8 and data[end - 4:end] == b"\0\0\0\0"


def restamped(data: bytes, stamps: list[int] | tuple[int, ...], sec: int, nanosec: int) -> bytearray:
    """A copy of CDR bytes (little-endian) with the stamp at each of ``stamps`` (byte offsets) set to (sec,
    nanosec): a stored output published again as of now."""
    out = bytearray(data)
    stamp = struct.pack("<iI", sec, nanosec)
    for at in stamps:
        out[at:at + 8] = stamp
    return out


# ---------------------------------------------------------------------------------------------- ObjectMesh (input)
# rclpy turns an ObjectMesh into one Point object per vertex and one MeshTriangle per face as it takes it (a 16k-
# triangle mug: ~0.05 s), and the intake turned those back into numpy (~0.06 s more). Its CDR encoding is the
# header, id, operation, is_obstacle, the triangles (uint32[3] each), the vertices (float64[3] each, 8-aligned),
# has_initial_pose and the pose (float64[7], 8-aligned); the decoder copies the two arrays out with numpy.


CDR_LE = b"\x00\x01"  # the encapsulation id of plain little-endian CDR, the layout read here


class _Reader:
    """Little-endian CDR fields of one message, offsets relative to the end of the encapsulation header; raises
    ValueError when the bytes end early."""

    def __init__(self, data: bytes) -> None:
        if bytes(data[:2]) != CDR_LE:  # another encapsulation (big-endian, XCDR2) is another layout
            raise ValueError(f"encapsulation {bytes(data[:2]).hex()}, not CDR little-endian")
        self.data, self.at = memoryview(data)[4:], 0

    def take(self, size: int, alignment: int) -> int:
        self.at += (-self.at) % alignment
        start, self.at = self.at, self.at + size
        if self.at > len(self.data):
            raise ValueError(f"the message ends at byte {len(self.data)}, before byte {self.at}")
        return start

    def unpack(self, fmt: str, alignment: int) -> tuple:
        return struct.unpack_from(fmt, self.data, self.take(struct.calcsize(fmt), alignment))

    def string(self) -> str:
        (size,) = self.unpack("<I", 4)
        start = self.take(size, 1)
        if size == 0 or self.data[start + size - 1] != 0:
            raise ValueError("a string without its terminating NUL")
        return bytes(self.data[start:start + size - 1]).decode("utf-8")

    def array(self, dtype: str, count: int, width: int, alignment: int) -> np.ndarray:
        """``count`` rows of ``width`` values, copied out of the message's bytes (which sit 4 bytes off an 8-byte
        boundary: a view would be a misaligned float64 array)."""
        start = self.take(count * width * np.dtype(dtype).itemsize, alignment) if count else self.at
        return np.frombuffer(self.data, dtype=dtype, count=count * width, offset=start).reshape(count, width).copy()


def _object_input(data: bytes) -> ObjectMeshInput | None:
    """The ObjectMesh in ``data`` read as arrays; None for one without vertices (a REMOVE), which rclpy decodes
    cheaply and whose empty sequences' alignment is not worth assuming. Raises ValueError on bytes that do not fit
    the layout."""
    read = _Reader(data)
    sec, nanosec = read.unpack("<iI", 4)
    frame_id = read.string()
    oid = read.string()
    operation, is_obstacle = read.unpack("<BB", 1)
    (n_faces,) = read.unpack("<I", 4)
    faces = read.array("<u4", n_faces, 3, 4)
    (n_vertices,) = read.unpack("<I", 4)
    if not n_vertices:
        return None
    vertices = read.array("<f8", n_vertices, 3, 8)
    (has_pose,) = read.unpack("<B", 1)
    x, y, z, qx, qy, qz, qw = read.unpack("<7d", 8)
    pose = Pose(position=Point(x=x, y=y, z=z), orientation=Quaternion(x=qx, y=qy, z=qz, w=qw))
    header = Header(stamp=Time(sec=sec, nanosec=nanosec), frame_id=frame_id)
    return ObjectMeshInput(header=header, id=oid, operation=operation, is_obstacle=bool(is_obstacle),
                           vertices=vertices, faces=faces, has_initial_pose=bool(has_pose), initial_pose=pose)


def _same_input(a: ObjectMeshInput, b: ObjectMeshInput) -> bool:
    return (a.header == b.header and a.id == b.id and a.operation == b.operation and a.is_obstacle == b.is_obstacle
            and a.has_initial_pose == b.has_initial_pose and a.initial_pose == b.initial_pose
            and np.array_equal(a.vertices, b.vertices) and np.array_equal(a.faces, b.faces))


def _layout_samples() -> list[ObjectMesh]:
    """ObjectMeshes that put the faces, the vertices and the pose at every alignment the layout allows: string
    lengths move every later field by any byte count, an odd face count moves the vertices by 4 bytes."""
    out = []
    for n in range(8):
        for n_faces in (1, 2):
            for oid, frame in (("i" * n, "world"), ("mug", "f" * n)):
                msg = ObjectMesh(id=oid, operation=ObjectMesh.ADD, is_obstacle=bool(n % 2), has_initial_pose=True)
                msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec = frame, -n, 17 + n
                msg.mesh.vertices = [Point(x=0.1 * k + n, y=-0.2 * k, z=1e-3 * k + 0.5) for k in range(3)]
                msg.mesh.triangles = [MeshTriangle(vertex_indices=[k, 2**32 - 1 - k, n]) for k in range(n_faces)]
                p, q = msg.initial_pose.position, msg.initial_pose.orientation
                p.x, p.y, p.z, q.x, q.y, q.z, q.w = 0.5 + n, -0.25, 0.125 * n, 0.0, 0.6, 0.0, 0.8
                out.append(msg)
    return out


def _fast_input(data: bytes) -> ObjectMeshInput | None:
    """``_object_input``, or None where it does not apply (bytes that do not fit the layout, a mesh-less message):
    then rclpy reads them."""
    try:
        return _object_input(data)
    except (ValueError, struct.error, UnicodeDecodeError):
        return None


def _reads_as_rclpy(messages: list[ObjectMesh]) -> bool:
    """Whether each message, serialised by rclpy, reads here as rclpy gives it (its bytes deserialised again)."""
    for msg in messages:
        data = serialize_message(msg)
        fast = _fast_input(data)
        plain = deserialize_message(data, ObjectMesh)
        if fast is None or not _same_input(fast, object_input(plain, max_faces=math.inf, max_vertices=math.inf)):
            return False
    return True


class ObjectMeshDecoder:
    """ObjectMesh bytes (a ``raw=True`` subscription's) -> ``ObjectMeshInput``, its arrays read with numpy.
    Trusted when it is made if messages covering every alignment of the layout (``_layout_samples``), serialised
    by this rclpy, decode to exactly what rclpy's deserialisation gives; otherwise rclpy decodes every message
    (``warning`` says so, once). A message the layout does not fit (another encapsulation, or one without
    vertices) is deserialised by rclpy; bytes rclpy cannot decode either raise its error. The check costs a few
    ms at start instead of a 16k-triangle mesh's ordinary decoding (~0.1-0.3 s) on the first ADD."""

    def __init__(self) -> None:
        self.trusted = _reads_as_rclpy(_layout_samples())
        self.warning: str | None = None if self.trusted else (
            "this RMW does not encode ObjectMesh in the CDR layout the fast path assumes; meshes are decoded the "
            "ordinary way (slower, same content)")

    def decode(self, data: bytes) -> ObjectMeshInput | ObjectMesh:
        """The message as arrays, or as rclpy's message where the fast path does not apply (the intake takes
        both)."""
        fast = _fast_input(data) if self.trusted else None
        return fast if fast is not None else deserialize_message(data, ObjectMesh)
