"""The assembled ~/surfaces bytes decode to exactly the message built the ordinary way (any string lengths,
any number of surfaces, any frame id), and the self-check accepts them."""

from __future__ import annotations

import struct
from dataclasses import replace

import numpy as np
import pytest
from geometry_msgs.msg import Point, Vector3
from rclpy.serialization import deserialize_message, serialize_message
from shape_msgs.msg import MeshTriangle
from std_msgs.msg import Header

from gra_ros.cdr import ElementBytes, ObjectMeshDecoder, SurfaceArrayAssembler, assemble_surface_array
from gra_ros.conversions import indexed_mesh_msg
from gra_ros_interfaces.msg import GraspableSurface, GraspableSurfaceArray, ObjectMesh


def _surface(i: int, rng: np.random.Generator) -> GraspableSurface:
    return GraspableSurface(
        object_id="o" * (1 + i % 5), end_effector="ee" * (i % 3), grasp_mode="m" * (i % 4), contact_index=i,
        assignment_id=2 * i, normal=Vector3(x=0.1 * i, y=1.0, z=-0.5), area=0.01 * i,
        region=indexed_mesh_msg(rng.random((1 + i % 3, 3, 3))))


def _cdr_string(text: str, offset: int) -> bytes:
    raw = text.encode() + b"\0"
    return b"\0" * (-offset % 4) + struct.pack("<I", len(raw)) + raw


def _head(shell: GraspableSurfaceArray) -> bytes:
    """Little-endian CDR of a GraspableSurfaceArray up to its surfaces' count, padding zero (this test's own)."""
    out = b"\0\1\0\0" + struct.pack("<iI", shell.header.stamp.sec, shell.header.stamp.nanosec)
    out += _cdr_string(shell.header.frame_id, len(out) - 4)
    out += b"\0" * (-(len(out) - 4) % 8)
    return out + struct.pack("<Qd", shell.scene_version, shell.computation_time)


def _ids(shell: GraspableSurfaceArray, offset: int) -> bytes:
    """Its object_ids and pending_ids, the first count at body offset ``offset`` (mod 4), padding zero."""
    out = b""
    for sequence in (shell.object_ids, shell.pending_ids):
        out += b"\0" * (-(offset + len(out)) % 4) + struct.pack("<I", len(sequence))
        for text in sequence:
            out += _cdr_string(text, offset + len(out))
    return out


@pytest.mark.parametrize("frame", ["", "w", "world", "camera_link"])
@pytest.mark.parametrize("count", [0, 1, 2, 5])
def test_assembled_array_decodes_to_the_ordinary_message(frame: str, count: int) -> None:
    rng = np.random.default_rng(count)
    surfaces = [_surface(i, rng) for i in range(count)]
    shell = GraspableSurfaceArray(header=Header(frame_id=frame), scene_version=7 + count, computation_time=0.25,
                                  object_ids=["a", "bb", "ccc"][: count % 4], pending_ids=["dddd", "e"][: count % 3])
    fast = assemble_surface_array(shell, [ElementBytes(s) for s in surfaces])
    ordinary = GraspableSurfaceArray(header=shell.header, scene_version=shell.scene_version,
                                     computation_time=0.25, object_ids=shell.object_ids,
                                     pending_ids=shell.pending_ids, surfaces=surfaces)
    assert deserialize_message(fast, GraspableSurfaceArray) == ordinary
    assert len(fast) == len(serialize_message(ordinary))
    # every padding byte is zero (rclpy leaves it as the memory held): the head and the ids as encoded here
    assert fast[:len(_head(shell))] == _head(shell)
    tails = [_ids(shell, o) for o in range(4)]
    assert any(fast.endswith(t) and (len(fast) - 4 - len(t)) % 4 == o for o, t in enumerate(tails))
    assembler = SurfaceArrayAssembler()
    data, warning = assembler.serialize_array(shell, [ElementBytes(s) for s in surfaces])
    assert assembler.trusted and warning is None
    assert deserialize_message(data, GraspableSurfaceArray) == ordinary


def test_assembled_marker_array_decodes_to_the_ordinary_message() -> None:
    from geometry_msgs.msg import Point
    from visualization_msgs.msg import Marker, MarkerArray

    from gra_ros.cdr import MarkerArrayAssembler, marker_tail

    header = Header(frame_id="world")
    header.stamp.sec, header.stamp.nanosec = 1797215723, 665081218
    markers = [Marker(header=header, action=Marker.DELETEALL)]
    rng = np.random.default_rng(3)
    for i in range(7):
        m = Marker(type=Marker.TRIANGLE_LIST, header=header, ns="e" * (1 + i % 4) + "/mode", id=i)
        m.pose.position.x, m.pose.orientation.w = 0.1 * i, 1.0
        m.color.r, m.color.a = 0.5, 0.85
        m.points = [Point(x=float(x), y=float(y), z=float(z)) for x, y, z in rng.random((3 * i, 3))]
        m.text = "t" * i
        markers.append(m)
    tails = [marker_tail(m) for m in markers]
    for m in markers[1:]:  # what the node changes between publishes: the head only; the tails stay valid
        m.id += 3
        m.pose.position.y = 0.2
    assembler = MarkerArrayAssembler()
    data, warning = assembler.serialize_array(markers, tails)
    assert assembler.trusted and warning is None
    ordinary = deserialize_message(serialize_message(MarkerArray(markers=markers)), MarkerArray)
    assert deserialize_message(data, MarkerArray) == ordinary


def test_a_fast_path_that_decodes_differently_is_dropped_with_a_warning() -> None:
    from gra_ros.cdr import CheckedFastPath

    shell = GraspableSurfaceArray(scene_version=3, object_ids=["a"])
    wrong = serialize_message(GraspableSurfaceArray(scene_version=4, object_ids=["a"]))
    path = CheckedFastPath(GraspableSurfaceArray, "~/surfaces")
    data, warning = path.serialize(lambda: wrong, lambda: shell)
    assert path.trusted is False and "ordinary way" in warning
    assert deserialize_message(data, GraspableSurfaceArray).scene_version == 3
    data, warning = path.serialize(lambda: wrong, lambda: shell)  # from then on: the ordinary path, no warning
    assert warning is None and deserialize_message(data, GraspableSurfaceArray).scene_version == 3


def _fields(msg: GraspableSurface) -> tuple:
    n = msg.normal
    return ((msg.object_id, msg.end_effector, msg.grasp_mode), (msg.contact_index, msg.assignment_id),
            np.array([n.x, n.y, n.z]), msg.area)


def _arrays(msg: GraspableSurface) -> tuple[np.ndarray, np.ndarray]:
    faces = np.array([t.vertex_indices for t in msg.region.triangles], dtype=np.uint32).reshape(-1, 3)
    vertices = np.array([[p.x, p.y, p.z] for p in msg.region.vertices]).reshape(-1, 3)
    return faces, vertices


@pytest.mark.parametrize("count", [1, 2, 5])
def test_elements_encoded_from_arrays_decode_to_the_ordinary_message(count: int) -> None:
    """The numpy encoder's elements, in an array with ordinary ones, decode to the ordinary array (odd string
    lengths and empty names move every later field's alignment)."""
    from gra_ros.cdr import SurfaceEncoder

    rng = np.random.default_rng(10 + count)
    surfaces = [_surface(i, rng) for i in range(count)]
    encoder = SurfaceEncoder()
    elements = [encoder.element(_fields(s), *_arrays(s), lambda s=s: s) for s in surfaces]
    assert encoder.trusted and all(e is not None for e in elements)
    shell = GraspableSurfaceArray(header=Header(frame_id="world"), scene_version=3, object_ids=["o"])
    mixed = [ElementBytes(surfaces[0]), *elements[1:]] if count > 1 else elements
    ordinary = GraspableSurfaceArray(header=shell.header, scene_version=3, object_ids=["o"], surfaces=surfaces)
    assert deserialize_message(assemble_surface_array(shell, elements), GraspableSurfaceArray) == ordinary
    assert deserialize_message(assemble_surface_array(shell, mixed), GraspableSurfaceArray) == ordinary


def test_an_encoder_whose_bytes_decode_differently_is_not_used() -> None:
    from gra_ros.cdr import SurfaceEncoder

    surface = _surface(3, np.random.default_rng(0))
    wrong = _fields(surface)
    wrong = (wrong[0], (wrong[1][0] + 1, wrong[1][1]), wrong[2], wrong[3])  # not what the reference says
    encoder = SurfaceEncoder()
    assert encoder.element(wrong, *_arrays(surface), lambda: surface) is None and encoder.trusted is False
    assert encoder.element(_fields(surface), *_arrays(surface), lambda: surface) is None


def _object_mesh(rng: np.random.Generator, oid: str, frame: str, n_vertices: int, n_faces: int) -> ObjectMesh:
    msg = ObjectMesh(id=oid, operation=int(rng.integers(0, 2)), is_obstacle=bool(rng.integers(0, 2)),
                     has_initial_pose=bool(rng.integers(0, 2)))
    msg.header.frame_id, msg.header.stamp.sec, msg.header.stamp.nanosec = frame, int(rng.integers(-9, 9)), 17
    msg.mesh.vertices = [Point(x=x, y=y, z=z) for x, y, z in rng.normal(size=(n_vertices, 3)).tolist()]
    msg.mesh.triangles = [MeshTriangle(vertex_indices=t) for t in rng.integers(0, 2**32, (n_faces, 3)).tolist()]
    p, q = msg.initial_pose.position, msg.initial_pose.orientation
    p.x, p.y, p.z, q.x, q.y, q.z, q.w = rng.normal(size=7).tolist()
    return msg


@pytest.mark.parametrize("oid,frame", [("", ""), ("a", "w"), ("mug_2", "world"), ("bécher", "camera_link")])
@pytest.mark.parametrize("n_vertices,n_faces", [(1, 0), (1, 1), (3, 2), (8, 12)])
def test_object_meshes_decode_as_rclpy_decodes_them(oid: str, frame: str, n_vertices: int, n_faces: int) -> None:
    """Every field of an ObjectMesh read from its bytes equals rclpy's deserialisation of them (string lengths
    move every later field's alignment; counts move the pose's)."""
    decoder = ObjectMeshDecoder()
    rng = np.random.default_rng(len(oid) + 10 * n_vertices + n_faces)
    for _ in range(3):
        msg = _object_mesh(rng, oid, frame, n_vertices, n_faces)
        data = serialize_message(msg)
        expected = deserialize_message(data, ObjectMesh)
        got = decoder.decode(data)
        assert decoder.trusted and decoder.warning is None
        assert not isinstance(got, ObjectMesh)  # checked when the decoder was made: the first is arrays too
        assert (got.header, got.id, got.operation, got.is_obstacle) == (expected.header, expected.id,
                                                                       expected.operation, expected.is_obstacle)
        assert (got.has_initial_pose, got.initial_pose) == (expected.has_initial_pose, expected.initial_pose)
        assert got.vertices.dtype == np.float64 and got.vertices.flags.aligned and got.vertices.shape == (n_vertices, 3)
        assert got.vertices.tolist() == [[v.x, v.y, v.z] for v in expected.mesh.vertices]
        assert got.faces.reshape(-1, 3).tolist() == [t.vertex_indices.tolist() for t in expected.mesh.triangles]


def test_object_meshes_the_fast_path_cannot_read_are_rclpys() -> None:
    """A REMOVE (no vertices) is rclpy's message; bytes cut short raise rclpy's error, and the decoder goes on;
    bytes of another encapsulation are not read as little-endian CDR."""
    decoder = ObjectMeshDecoder()
    assert decoder.trusted and decoder.warning is None  # checked when made
    remove = ObjectMesh(id="a", operation=ObjectMesh.REMOVE)
    assert decoder.decode(serialize_message(remove)) == remove
    msg = _object_mesh(np.random.default_rng(1), "a", "world", 5, 4)
    data = serialize_message(msg)
    with pytest.raises(Exception):  # noqa: B017 - whatever rclpy raises for bytes that end early
        decoder.decode(data[: len(data) // 2])
    assert not isinstance(decoder.decode(data), ObjectMesh)  # the arrays
    big_endian = b"\x00\x00" + data[2:]  # another encapsulation: rclpy's business, never read as little-endian
    import gra_ros.cdr as cdr

    with pytest.raises(ValueError, match="encapsulation"):
        cdr._object_input(big_endian)


def test_an_object_mesh_decoder_that_reads_differently_is_not_used(monkeypatch) -> None:
    """A reader that gets one field wrong on one alignment only (an odd face count) is caught when the decoder is
    made: every message is rclpy's from then on."""
    import gra_ros.cdr as cdr

    msg = _object_mesh(np.random.default_rng(2), "a", "world", 5, 4)
    data = serialize_message(msg)
    right = cdr._object_input

    def off_on_odd_faces(raw: bytes):
        got = right(raw)
        return replace(got, vertices=got.vertices + 1e-9) if got is not None and len(got.faces) % 2 else got

    monkeypatch.setattr(cdr, "_object_input", off_on_odd_faces)
    decoder = ObjectMeshDecoder()
    assert decoder.trusted is False and "ordinary way" in decoder.warning
    monkeypatch.undo()
    assert decoder.decode(data) == deserialize_message(data, ObjectMesh)  # rclpy's, the reader is not used
    assert ObjectMeshDecoder().trusted


@pytest.mark.parametrize("count", [0, 1, 2, 9])
def test_marker_tails_from_arrays_decode_to_the_ordinary_marker(count: int) -> None:
    """A tail with its points spliced in from numpy, behind any head, decodes to the marker rclpy serialises
    (text lengths move the fields after the points by any multiple of 1 byte)."""
    from visualization_msgs.msg import Marker

    from gra_ros.cdr import MarkerTailEncoder, marker_tail

    rng = np.random.default_rng(count)
    encoder = MarkerTailEncoder()
    for i in range(4):
        points = rng.normal(size=(3 * count, 3))
        bare = Marker(type=Marker.TRIANGLE_LIST, ns="n" * i, id=i, text="t" * (i + count))
        bare.color.r, bare.color.a, bare.scale.x = 0.3 * i, 0.85, 1.0
        bare.pose.position.x, bare.pose.orientation.w = 0.1 * i, 1.0
        full = deserialize_message(serialize_message(bare), Marker)
        full.points = [Point(x=x, y=y, z=z) for x, y, z in points.tolist()]
        tail = encoder.tail(bare, points, lambda full=full: full)
        assert encoder.trusted and tail is not None
        head = serialize_message(full)[: len(serialize_message(full)) - len(marker_tail(full))]
        assert deserialize_message(head + tail, Marker) == deserialize_message(serialize_message(full), Marker)


def test_a_marker_tail_encoder_that_encodes_differently_is_not_used() -> None:
    from visualization_msgs.msg import Marker

    from gra_ros.cdr import MarkerTailEncoder

    encoder = MarkerTailEncoder()
    bare = Marker(type=Marker.TRIANGLE_LIST, text="x")
    other = Marker(type=Marker.TRIANGLE_LIST, text="x", points=[Point(x=1.0)])  # not what the points say
    assert encoder.tail(bare, np.zeros((1, 3)), lambda: other) is None and encoder.trusted is False
    assert encoder.tail(bare, np.zeros((1, 3)), lambda: other) is None


@pytest.mark.parametrize("pending", [[], ["a"], ["ab"], ["abc"], ["abcd"], ["mug", "tape_roll"], ["x" * 63]])
@pytest.mark.parametrize("last_object", ["", "b", "bottle", "abcd"])
def test_an_array_is_complete_exactly_when_it_has_no_pending_ids(pending: list[str], last_object: str) -> None:
    """``surface_array_complete`` on rclpy's serialisation (every length of the last id modulo 4, object ids
    ending in anything), with a surface in the array, and with the trailing padding an encapsulation may declare
    (its options' last two bits) appended: it says what deserialising says."""
    from gra_ros.cdr import surface_array_complete

    ids = ["table", last_object] if last_object else []
    msg = GraspableSurfaceArray(object_ids=ids, pending_ids=pending, surfaces=[GraspableSurface(object_id="b")])
    data = serialize_message(msg)
    assert list(deserialize_message(data, GraspableSurfaceArray).pending_ids) == pending
    pad = (-len(data)) % 4
    padded = data[:3] + bytes([data[3] | pad]) + data[4:] + bytes(pad)
    for raw in (data, padded):
        assert surface_array_complete(raw) == (not pending), (raw[-8:], pad)
