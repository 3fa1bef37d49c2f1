"""A restart's first output from the persistent cache: both outputs of a scene analysed before, published again.

After the node's first complete analysis of its first scene (a scene file, or the first burst of latched
objects), the bytes of both outputs are stored in the persistent cache under the digest of everything they depend
on: every object (id, mesh content, exact pose, obstacle flag), the frame and ``scene_version``, every parameter
value, the end-effector files' content, and the source of the code that computes and serialises them (the core's
fingerprint and this package's output modules). A later start whose first scene has the same digest publishes
those bytes at once, restamped to now (``OutputPublisher.replay``), then analyses the scene as usual (the
service answers from that analysis, and later changes start from it). The analysed pair is the same content and
is not sent again, unless its bytes are not as long as the stored ones: then it is, with a warning (a digest
that missed an input is corrected by the analysis that follows it).

Why: a restart on the same scene spent ~1.5 s on its first outputs after the imports (the analysis read from the
cache, 0.6 s, and building the 1.7 MB MarkerArray and ~/surfaces from thousands of regions, 0.9 s); the
stored pair is one read of a few MB.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from rclpy.utilities import get_rmw_implementation_identifier

from .core.scene import SceneSnapshot
from .core.store import RecordStore, digest, source_fingerprint
from .params import Settings
from .publishing import OutputPair

OUTPUT_MODULES = ("cdr.py", "conversions.py", "markers.py", "publishing.py", "replay.py")  # what makes the bytes


# the modules that turn an analysis into the outputs' bytes (the core's fingerprint is in every key)
OUTPUT_FINGERPRINT = source_fingerprint("gra_ros outputs v1",
                                        [Path(__file__).resolve().parent / name for name in OUTPUT_MODULES])


def output_key(snapshot: SceneSnapshot, settings: Settings) -> str:
    """The persistent cache key of a scene's outputs: its objects exactly (mesh content, the pose's bits, obstacle
    flag), frame and version, every parameter, the end-effectors' content, the RMW (whose CDR the bytes are)."""
    objects = tuple((oid, o.mesh.content_hash, o.pose.rotation.tobytes() + o.pose.translation.tobytes(),
                     o.is_obstacle) for oid, o in sorted(snapshot.objects.items()))
    values = tuple(sorted((name, repr(value)) for name, value in settings.values.items()))
    return digest("outputs", OUTPUT_FINGERPRINT, get_rmw_implementation_identifier(), snapshot.frame_id,
                  snapshot.version, repr(objects).encode(), values, settings.effector_digest)


def _bytes_array(data: bytes) -> np.ndarray:
    return np.frombuffer(data, dtype=np.uint8)


def encode(pair: OutputPair) -> dict[str, np.ndarray]:
    return {"markers": _bytes_array(pair.markers), "marker_stamps": np.array(pair.marker_stamps, dtype=np.int64),
            "surfaces": _bytes_array(pair.surfaces), "surface_stamps": np.array(pair.surface_stamps, dtype=np.int64),
            "computation_time_at": np.array([pair.computation_time_at], dtype=np.int64)}


def decode(arrays: dict[str, np.ndarray]) -> OutputPair:
    """The stored pair; KeyError, ValueError or IndexError when the arrays are not one (the caller drops it)."""
    pair = OutputPair(markers=arrays["markers"].tobytes(), marker_stamps=tuple(arrays["marker_stamps"].tolist()),
                      surfaces=arrays["surfaces"].tobytes(), surface_stamps=tuple(arrays["surface_stamps"].tolist()),
                      computation_time_at=int(arrays["computation_time_at"][0]))
    for size, offsets in ((len(pair.markers), pair.marker_stamps), (len(pair.surfaces), pair.surface_stamps)):
        if not offsets or min(offsets) < 4 or max(offsets) + 8 > size:
            raise ValueError("stamp offsets outside the stored output")
    if not 4 <= pair.computation_time_at <= len(pair.surfaces) - 8:
        raise ValueError("computation_time offset outside the stored output")
    return pair


def load(store: RecordStore | None, key: str) -> OutputPair | None:
    """The pair stored under ``key``, or None (none, no store, or one that does not decode: dropped)."""
    arrays = None if store is None else store.get(key)
    if arrays is None:
        return None
    try:
        return decode(arrays)
    except (KeyError, ValueError, IndexError) as exc:
        store.drop(key, f"stored outputs unreadable ({type(exc).__name__}: {exc})")
        return None


def save(store: RecordStore | None, key: str, pair: OutputPair) -> bool:
    """Store ``pair`` under ``key`` if it can be replayed (its stamps' places are known); whether it was."""
    if store is None or not pair.replayable:
        return False
    store.put(key, "outputs", encode(pair))
    return True
