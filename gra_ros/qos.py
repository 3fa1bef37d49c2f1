"""The QoS profiles of gra_node's topics, shared by the node, its tools and the tests.

Inputs: ``objects`` is read twice, once latched (transient_local, so a node started late still gets every object a
perception node published) and once volatile (so a default publisher, e.g. ``ros2 topic pub``, matches too); the
node drops the second copy of a message that arrives on both. ``object_poses`` is reliable and volatile with a deep
queue; the node keeps the latest pose per id. Outputs are latched (depth 1): a late subscriber gets the last one.
"""

from __future__ import annotations

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy


def _profile(depth: int, durability: DurabilityPolicy) -> QoSProfile:
    return QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE, durability=durability,
                      history=HistoryPolicy.KEEP_LAST)


OBJECTS_LATCHED = _profile(1000, DurabilityPolicy.TRANSIENT_LOCAL)  # the publishers' side: scene_publisher
OBJECTS_VOLATILE = _profile(1000, DurabilityPolicy.VOLATILE)
POSES = _profile(1000, DurabilityPolicy.VOLATILE)
OUTPUT_LATCHED = _profile(1, DurabilityPolicy.TRANSIENT_LOCAL)
INPUT_ERRORS = _profile(100, DurabilityPolicy.VOLATILE)
