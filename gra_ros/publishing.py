"""The node's two outputs of an analysis, serialised: ``~/graspable_surfaces`` (MarkerArray) and ``~/surfaces``
(GraspableSurfaceArray), with the per-region message cache that makes a pose update cheap.

A region's marker (object frame) and mesh (object frame) are converted once; when only its object moves, only the
marker's pose and the re-posed mesh change; another instance of the mesh whose subsurface shares the region reuses
its triangles and mesh. Entries of regions no longer in the result are dropped at every
publish (the cache is bounded by the live result). The CDR fast paths (``cdr.py``) check themselves once against
rclpy's serialiser. Runs on the analysis thread only; no DDS here, so it is tested without a node.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Callable

import numpy as np
from std_msgs.msg import Header
from visualization_msgs.msg import Marker, MarkerArray

from gra_ros_interfaces.msg import GraspableSurfaceArray

from .cdr import (
    ElementBytes,
    MarkerArrayAssembler,
    MarkerTailEncoder,
    SurfaceArrayAssembler,
    SurfaceEncoder,
    marker_tail,
    restamped,
    subsurface_tail,
    surface_array_offsets,
)
from .conversions import ObjectFrameMesh, object_frame_mesh, subsurface_to_msg
from .core.analysis import AnalysisResult
from .core.surfaces import GraspableSubsurface
from .core.transforms import RigidTransform
from .markers import (
    SUBSURFACE_SCALE,
    MarkerHead,
    end_effector_rgba,
    marker_text,
    marker_triangles,
    marker_triangles_of,
    result_to_markers,
    subsurface_marker,
)
from .qos import OUTPUT_LATCHED
from .runtime import freeze_long_lived


@dataclass(eq=False)
class _Converted:
    """The messages of one region: its marker and mesh (object frame), and the serialised GraspableSurface of the
    subsurface last published with it."""

    region: object
    marker: Marker | MarkerHead
    mesh: ObjectFrameMesh | None = None
    subsurface: GraspableSubsurface | None = None  # the subsurface ``element`` was built for
    element: ElementBytes | None = None  # its GraspableSurface message, serialised
    tail: bytes | None = None  # the marker's bytes after its pose, for assembling the MarkerArray


@dataclass(frozen=True, kw_only=True)
class Serialised:
    """One output ready to publish: CDR bytes, and a warning when the fast path had to be given up."""

    data: bytes
    warning: str | None = None
    stamps: tuple[int, ...] = ()  # byte offsets of every header stamp in ``data`` (known for the fast paths)


CHECK_SAMPLE = 16  # the CDR fast paths are checked on this many elements of the first output (all when fewer)


@dataclass(eq=False)
class _Shared:
    """What the subsurfaces of one region have in common whichever object they belong to (instances of a mesh share
    regions): the marker's triangles and the object-frame mesh."""

    region: object
    triangles: np.ndarray
    mesh: ObjectFrameMesh | None = None


class OutputBuilder:
    def __init__(self) -> None:
        self._cache: dict[tuple[str, int, str, int, float], _Converted] = {}
        self._shared: dict[tuple[int, float], _Shared] = {}  # (id(region), simplification) -> its shared part
        self._surfaces = SurfaceArrayAssembler()
        self._encoder = SurfaceEncoder()
        self._markers = MarkerArrayAssembler()
        self._tails = MarkerTailEncoder()

    def __len__(self) -> int:
        return len(self._cache)

    @staticmethod
    def _key(s: GraspableSubsurface, simplify: float) -> tuple[str, int, str, int, float]:
        """What a cached marker depends on: the object (instances of one mesh share regions), the region, the mode
        and assignment (its text), the simplification."""
        return s.object_id, id(s.region), s.grasp_mode, s.assignment_id, simplify

    def _shared_hit(self, s: GraspableSubsurface, simplify: float) -> _Shared | None:
        """s's region's shared part if it is made (for this very region object), else None."""
        hit = self._shared.get((id(s.region), simplify))
        return hit if hit is not None and hit.region is s.region else None

    def _shared_ahead(self, subsurfaces: list[GraspableSubsurface], simplify: float) -> None:
        """The marker triangles of every region that has none yet, made together (2-3x faster than one by one on a
        first output): each region's from its first subsurface, as ``_shared_part`` would make it."""
        wanted: dict[tuple[int, float], GraspableSubsurface] = {}
        for s in subsurfaces:
            if self._shared_hit(s, simplify) is None:
                wanted.setdefault((id(s.region), simplify), s)
        for (key, s), triangles in zip(wanted.items(), marker_triangles_of(list(wanted.values()), simplify),
                                       strict=True):
            self._shared[key] = _Shared(s.region, triangles)

    def _shared_part(self, s: GraspableSubsurface, simplify: float) -> _Shared:
        hit = self._shared_hit(s, simplify)
        if hit is None:
            hit = self._shared[(id(s.region), simplify)] = _Shared(s.region, marker_triangles(s, simplify))
        return hit

    def _entry(self, s: GraspableSubsurface, ee_index: int, simplify: float) -> _Converted:
        key = self._key(s, simplify)
        hit = self._cache.get(key)
        if hit is None or hit.region is not s.region:
            shared = self._shared_part(s, simplify)
            marker, tail = None, None
            if self._markers.trusted and self._tails.trusted:  # both checked: no Marker at all
                marker = MarkerHead()
                tail = subsurface_tail(SUBSURFACE_SCALE, end_effector_rgba(ee_index, s.contact_index),
                                       marker_text(s), shared.triangles.reshape(-1, 3))
            elif self._markers.trusted:  # the array assembler checked: the points go from numpy to the tail bytes
                marker = subsurface_marker(s, ee_index, simplify, with_points=False)
                tail = self._tails.tail(marker, shared.triangles.reshape(-1, 3),
                                        lambda: subsurface_marker(s, ee_index, simplify, shared.triangles))
            if tail is None:
                marker = subsurface_marker(s, ee_index, simplify, shared.triangles)
            hit = _Converted(s.region, marker, tail=tail)
            self._cache[key] = hit
        return hit

    def markers(self, result: AnalysisResult, header: Header, simplify: float) -> Serialised:
        """The MarkerArray of ``result`` (a DELETEALL, then one TRIANGLE_LIST per subsurface); prunes the cache."""
        entries: dict[int, _Converted] = {}
        made: list[Marker] = []
        warning: str | None = None  # the sample check's

        def tail(m: Marker) -> bytes:
            """A marker's bytes after its pose: cached per region."""
            entry = entries[id(m)]
            if entry.tail is None:
                entry.tail = marker_tail(m)
            return entry.tail

        def make(s: GraspableSubsurface, ee_index: int) -> Marker:
            nonlocal warning
            if self._markers.trusted is None and len(made) == CHECK_SAMPLE:
                # the array is checked on the first markers (made the ordinary way; their heads are set by now):
                # once trusted, the rest take their points from numpy, a first output's thousands of them too
                first = Marker(header=header, action=Marker.DELETEALL)
                _, warning = self._markers.serialize_array([first, *made], [marker_tail(first)]
                                                           + [tail(m) for m in made])
            entry = self._entry(s, ee_index, simplify)
            entries[id(entry.marker)] = entry
            made.append(entry.marker)
            return entry.marker

        subsurfaces = result.subsurfaces()
        self._shared_ahead(subsurfaces, simplify)
        markers = result_to_markers(result, header, make).markers
        tails = [marker_tail(markers[0])] + [tail(m) for m in markers[1:]]

        # entries of regions gone from the result are released here
        keep = {self._key(s, simplify) for s in subsurfaces}
        for key in [k for k in self._cache if k not in keep]:
            del self._cache[key]
        live = {(id(s.region), simplify) for s in subsurfaces}
        for key in [k for k in self._shared if k not in live]:
            del self._shared[key]
        stamps: list[int] = []
        data, late = self._markers.serialize_array(markers, tails, stamps)
        warning = warning or late
        if self._markers.trusted:  # checked: a marker's points live on in its tail bytes only (no objects for gc)
            for entry in entries.values():
                if entry.marker.points:
                    entry.marker.points = []
        return Serialised(data=data, warning=warning, stamps=tuple(stamps))

    def _element(self, s: GraspableSubsurface, ee_index: int, pose: RigidTransform, simplify: float) -> ElementBytes:
        """A subsurface's GraspableSurface, serialised; re-made only when the subsurface changed (moved)."""
        hit = self._entry(s, ee_index, simplify)
        if hit.mesh is None:
            shared = self._shared_part(s, simplify)
            if shared.mesh is None:
                shared.mesh = object_frame_mesh(s.triangles, pose)
            hit.mesh = shared.mesh
        if hit.subsurface is not s or hit.element is None:
            mesh = hit.mesh
            element = None
            if self._surfaces.trusted:  # the array assembler checked: elements straight from numpy
                fields = ((s.object_id, s.end_effector, s.grasp_mode), (int(s.contact_index), int(s.assignment_id)),
                          np.asarray(s.normal, dtype=np.float64), float(s.area))
                element = self._encoder.element(fields, mesh.faces, pose.apply(mesh.vertices),
                                                lambda: subsurface_to_msg(s, mesh.in_scene(pose)))
            if element is None:
                element = ElementBytes(subsurface_to_msg(s, mesh.in_scene(pose)))
                if self._surfaces.trusted:
                    element.release()
            hit.subsurface, hit.element = s, element
        return hit.element

    def surfaces(self, result: AnalysisResult, header: Header, simplify: float) -> Serialised:
        index = {ee: i for i, ee in enumerate(result.end_effectors)}
        shell = GraspableSurfaceArray(header=header, scene_version=result.scene_version,
                                      computation_time=float(result.timings["total"]),
                                      object_ids=sorted(result.object_states), pending_ids=sorted(result.pending))
        subsurfaces = result.subsurfaces()
        warning = None
        if self._surfaces.trusted is None and len(subsurfaces) > CHECK_SAMPLE:
            # the fast path is checked on a few elements (made the ordinary way); once trusted, the rest come
            # straight from numpy: a first output of thousands of regions is not built twice. The smallest ones:
            # the check decodes them into message objects (the default scene's first 16 took 0.4 s), and the
            # layout it checks does not depend on their size
            by_size = sorted(range(len(subsurfaces)), key=lambda i: subsurfaces[i].triangles.shape[0])
            sample = [self._element(s, index[s.end_effector], result.object_poses[s.object_id], simplify)
                      for s in (subsurfaces[i] for i in sorted(by_size[:CHECK_SAMPLE]))]
            _, warning = self._surfaces.serialize_array(shell, sample)
        elements = [self._element(s, index[s.end_effector], result.object_poses[s.object_id], simplify)
                    for s in subsurfaces]
        data, late = self._surfaces.serialize_array(shell, elements)
        warning = warning or late
        if self._surfaces.trusted:  # checked: the message objects are not needed any more, only their bytes
            for e in elements:
                e.release()
        stamps = (surface_array_offsets(header.frame_id)[0],) if self._surfaces.trusted else ()
        return Serialised(data=data, warning=warning, stamps=stamps)


@dataclass(frozen=True, kw_only=True)
class OutputPair:
    """Both outputs of one analysis as published, with the offsets of their header stamps and of the surfaces'
    ``computation_time`` (what a replay rewrites; ``replay``)."""

    markers: bytes
    marker_stamps: tuple[int, ...]
    surfaces: bytes
    surface_stamps: tuple[int, ...]
    computation_time_at: int

    @property
    def replayable(self) -> bool:
        """Whether every stamp's place is known (the fast paths made both): only then can it be restamped."""
        return bool(self.marker_stamps) and bool(self.surface_stamps)


def same_but_stamps(out: Serialised, sent: tuple[bytes, tuple[int, ...]] | None, also: int | None = None,
                    first: bool = True) -> bool:
    """Whether ``out`` holds the bytes ``sent`` (bytes sent before, with the offsets of their header stamps) but
    for its header stamps and the 8 bytes at ``also`` (the surfaces' ``computation_time``); ``first`` False: but
    for everything up to the second stamp too (a MarkerArray's DELETEALL, the same in every array, serialised by
    rclpy, which leaves its padding as the memory held). False where nothing was sent or a stamp's place is
    unknown (a slow path made it): that output is sent."""
    if sent is None or not out.stamps or tuple(out.stamps) != tuple(sent[1]) or len(out.data) != len(sent[0]):
        return False

    # the byte ranges left out, in order: each stamp (8 bytes), ``also``, the DELETEALL
    skipped = [(at, at + 8) for at in out.stamps] + ([(also, also + 8)] if also is not None else [])
    if not first and len(out.stamps) > 1:
        skipped.append((0, out.stamps[1]))

    # the rest compared gap by gap (slices compare by memcmp; a run that moved something differs early)
    now, then, start = out.data, sent[0], 0
    for lo, hi in sorted(skipped):
        if lo > start and now[start:lo] != then[start:lo]:
            return False
        start = max(start, hi)
    return now[start:] == then[start:]


class OutputPublisher:
    """The node's two latched outputs: ``~/graspable_surfaces`` first (what people watch), then ``~/surfaces``
    unless a newer analysis is already waiting (``superseded()``: it publishes both again). ``last``: the last
    pair published in full."""

    def __init__(self, node, superseded: Callable[[], bool]) -> None:
        self._node, self._superseded = node, superseded
        self._builder = OutputBuilder()
        self._markers = node.create_publisher(MarkerArray, "~/graspable_surfaces", OUTPUT_LATCHED)
        self._surfaces = node.create_publisher(GraspableSurfaceArray, "~/surfaces", OUTPUT_LATCHED)
        self._frozen = False  # whether the first full publish froze what exists (gc.get_freeze_count() walks the
        # whole frozen generation, holding the GIL for 10-40 ms: asked on every publish, it delayed pose intake)
        self.last: OutputPair | None = None
        self._sent_markers: tuple[bytes, tuple[int, ...]] | None = None  # the last sent, with its stamps' offsets
        self._sent_surfaces: tuple[bytes, tuple[int, ...]] | None = None

    def publish(self, result: AnalysisResult, simplify: float, replayed: OutputPair | None = None) -> None:
        """Both outputs of ``result``. ``replayed``: the stored pair already published for this very scene
        (``replay``); the analysed pair is then only made (the builder's caches), not sent, unless its bytes are
        not as long as the stored ones': a different content (sent, with a warning). A run that changed nothing
        (a background job came back, its object still pending) sends nothing: the outputs sent last stand; sent
        again, every viewer would rebuild its thousands of markers for nothing. Nor does a first analysis whose
        every object is still in the background: nothing to show yet (its objects come out one after the other)."""
        if self._sent_markers is None and replayed is None and result.pending and not result.objects:
            return
        header = Header(frame_id=result.frame_id)
        header.stamp = self._node.get_clock().now().to_msg()
        markers = self._builder.markers(result, header, simplify)
        same_markers = same_but_stamps(markers, self._sent_markers, first=False)
        if replayed is None and not same_markers:
            self._sent_markers = self._send(self._markers, markers)
        if self._superseded():
            return
        surfaces = self._builder.surfaces(result, header, simplify)
        at = surface_array_offsets(result.frame_id)[1]
        if replayed is None and same_markers and same_but_stamps(surfaces, self._sent_surfaces, at):
            return
        if replayed is not None:
            if len(markers.data) == len(replayed.markers) and len(surfaces.data) == len(replayed.surfaces):
                return
            self._node.get_logger().warning("the outputs stored for this scene differ from its analysis; the "
                                            "analysed ones are published")
            self._sent_markers = self._send(self._markers, markers)
        self._sent_surfaces = self._send(self._surfaces, surfaces)
        self.last = OutputPair(markers=markers.data, marker_stamps=markers.stamps, surfaces=surfaces.data,
                               surface_stamps=surfaces.stamps, computation_time_at=at)
        if not self._frozen:  # the first full publish: what exists now lives as long as the node
            self._frozen = True
            freeze_long_lived()

    def replay(self, pair: OutputPair, computation_time: float) -> None:
        """Publish a stored pair again as of now: every header stamp rewritten, ``computation_time`` set to
        ``computation_time`` (the look-up's); the bytes are otherwise the ones published when it was analysed."""
        stamp = self._node.get_clock().now().to_msg()
        self._markers.publish(bytes(restamped(pair.markers, pair.marker_stamps, stamp.sec, stamp.nanosec)))
        surfaces = restamped(pair.surfaces, pair.surface_stamps, stamp.sec, stamp.nanosec)
        struct.pack_into("<d", surfaces, pair.computation_time_at, computation_time)
        self._surfaces.publish(bytes(surfaces))
        self._sent_markers, self._sent_surfaces = (pair.markers, pair.marker_stamps), (pair.surfaces,
                                                                                       pair.surface_stamps)

    def _send(self, publisher, out: Serialised) -> tuple[bytes, tuple[int, ...]]:
        """Publish ``out``; what was sent, as ``same_but_stamps`` compares with it (bytes, stamps' offsets)."""
        if out.warning:
            self._node.get_logger().warning(out.warning)
        publisher.publish(out.data)
        return out.data, out.stamps
