"""Publishing the large GraspableSurfaceArray without re-serialising what did not change.

rclpy converts every geometry_msgs/Point of a message from Python to C on each publish: for the default scene's
~/surfaces (165k vertices) that is ~0.3 s per analysis, even when one object moved. The array's CDR encoding is
a prefix (header, scene_version, computation_time), a count, the elements, and the object ids; an element's
bytes depend only on the element and on whether it starts 8-byte aligned (it holds float64s). The first element
starts at 4 mod 8 and ends 8-aligned (its last field is its vertices), so every later one starts 8-aligned.
Each subsurface's message is therefore serialised once in both alignments and the array is assembled by
concatenation.

This relies on the RMW's CDR layout, so ``SurfaceArrayAssembler`` checks itself on the node's first real output
(the assembled bytes must deserialise to exactly the message built the ordinary way; padding bytes are not
compared, the serializer leaves them uninitialised) and falls back to ordinary serialisation if they do not.
"""

from __future__ import annotations

import struct

from rclpy.serialization import deserialize_message, serialize_message

from gra_ros_interfaces.msg import GraspableSurface, GraspableSurfaceArray


class ElementBytes:
    """One GraspableSurface serialised for both start alignments (the 4 mod 8 one only when first needed)."""

    def __init__(self, msg: GraspableSurface) -> None:
        self.msg = msg
        self.aligned = serialize_message(msg)[4:]  # a message alone starts 8-aligned after the encapsulation
        self._unaligned: bytes | None = None

    @property
    def unaligned(self) -> bytes:
        if self._unaligned is None:
            one = serialize_message(GraspableSurfaceArray(surfaces=[self.msg]))
            empty = len(serialize_message(GraspableSurfaceArray()))  # prefix + count + empty object_ids
            self._unaligned = one[empty - 4:-4]
        return self._unaligned


def assemble_surface_array(shell: GraspableSurfaceArray, elements: list[ElementBytes]) -> bytes:
    """The CDR bytes of ``shell`` with ``elements`` as its surfaces (``shell.surfaces`` must be empty)."""
    without_ids = GraspableSurfaceArray(header=shell.header, scene_version=shell.scene_version,
                                        computation_time=shell.computation_time)
    prefix_end = len(serialize_message(without_ids)) - 8  # where the surfaces count starts
    full = serialize_message(shell)
    if not elements:
        return full
    little = full[1] == 1  # CDR_LE encapsulation
    count = struct.pack("<I" if little else ">I", len(elements))
    body = [elements[0].unaligned] + [e.aligned for e in elements[1:]]
    return b"".join([full[:prefix_end], count, *body, full[prefix_end + 4:]])


class SurfaceArrayAssembler:
    """Assembles ~/surfaces from cached element bytes once it has checked itself on the node's real output."""

    def __init__(self) -> None:
        self.trusted: bool | None = None  # None: not checked yet

    def serialize(self, shell: GraspableSurfaceArray, elements: list[ElementBytes]) -> tuple[bytes, str | None]:
        """(bytes, a warning or None). The first call also builds the message the ordinary way and compares."""
        if self.trusted is False:
            return serialize_message(_full(shell, elements)), None
        fast = assemble_surface_array(shell, elements)
        if self.trusted is None:
            reference = _full(shell, elements)
            self.trusted = deserialize_message(fast, GraspableSurfaceArray) == reference
            if not self.trusted:
                return serialize_message(reference), (
                    "this RMW does not encode GraspableSurfaceArray in the CDR layout the fast path assumes; "
                    "~/surfaces is serialised the ordinary way from now on (slower, same content)")
        return fast, None


def _full(shell: GraspableSurfaceArray, elements: list[ElementBytes]) -> GraspableSurfaceArray:
    return GraspableSurfaceArray(header=shell.header, scene_version=shell.scene_version,
                                 computation_time=shell.computation_time, object_ids=shell.object_ids,
                                 surfaces=[e.msg for e in elements])
