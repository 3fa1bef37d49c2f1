"""Plane frames and the 2-D region algebra shared by clustering, pruning and constraint satisfaction.

A surface is near-planar (its normals lie within epsilon), so it gets a plane frame and a 2-D region in that
plane; shapely does the difference / intersection / erosion there. Results go back to 3-D by clipping the
surface's own mesh triangles to the 2-D region and lifting each piece onto its triangle, so every output point
lies on the mesh, curved or flat.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np
import shapely
from shapely.geometry.base import BaseGeometry

from .jit import njit
from .transforms import RigidTransform, cross3, rows_times

EMPTY = shapely.Polygon()
MIN_PIECE_AREA = 1e-12  # m^2, 2-D pieces smaller than this are numerical dust
SIMPLIFY_TOLERANCE = 2e-4  # m: opened regions are simplified to this; keeps scan boundaries cheap to process
GRID = 1e-6  # m: 2-D results computed from scene-frame data are snapped to this grid (see ``snap``)

# GEOS builds a prepared geometry's indexes on its first predicates, unguarded, and shapely runs predicates without
# the GIL: two threads querying one prepared geometry at once (the node's analysis and its service thread pruning
# the same surface) crashed the node with SIGSEGV. Preparing and querying a geometry that may be shared (a cached
# surface's region, a memo's region) happens under this lock.
PREPARED_LOCK = threading.Lock()


def content_key(geom: BaseGeometry) -> bytes:
    """A digest of a geometry's exact content (its WKB): equal keys are equal coordinates, so every region operation
    (deterministic in GEOS) gives equal results on them. For memos of results within one computation."""
    return hashlib.blake2b(shapely.to_wkb(geom), digest_size=16).digest()


def snap(geom: BaseGeometry) -> BaseGeometry:
    """Snap to a 1 um grid and normalise (canonical ring order and start). Regions computed through the scene frame
    carry 1e-16 noise that a rigid motion of the scene changes, and simplification depends on where a ring starts;
    snapped and normalised, equal regions are equal representations and give equal results downstream.

    The result carries a floating precision model, not the grid: GEOS snap-rounds every later overlay of an input
    with a grid precision, which costs more than its floating overlay; the wrappers below redo a floating overlay
    that fails with snap rounding (see doc/performance_history.md for what the switch changed)."""
    if geom.is_empty:
        return geom
    rounded = _rounded_pointwise(geom)
    return _normalised(shapely.set_precision(geom, GRID) if rounded is None else rounded)


def _normalised(rounded: BaseGeometry) -> BaseGeometry:
    """``snap``'s last step: canonical ring order and start, floating precision."""
    out = shapely.normalize(rounded)
    return out if shapely.get_precision(out) == 0.0 else shapely.set_precision(out, 0.0)


def snap_affine(geom: BaseGeometry, coefficients: Sequence[float]) -> BaseGeometry:
    """``snap(shapely.affinity.affine_transform(geom, coefficients))`` (2-D: [a, b, d, e, xoff, yoff]), the same
    bits: the image's coordinates are computed as shapely computes them, and a polygon without holes is rounded
    from them at once instead of from a transformed copy (a sweep's image, thousands per scan)."""
    if geom.is_empty:
        return geom
    a, b, d, e, xoff, yoff = coefficients

    def image(coords: np.ndarray) -> np.ndarray:  # shapely's ``affine_transform``'s arithmetic, term for term
        x, y = coords.T
        return np.stack([a * x + b * y + xoff, d * x + e * y + yoff]).T

    if shapely.get_type_id(geom) == shapely.GeometryType.POLYGON and not shapely.get_num_interior_rings(geom):
        ring = image(shapely.get_coordinates(geom))
        rounded = _rounded_pointwise_ring(geom, ring)
        if rounded is None:  # what ``snap`` of the image does then (its pointwise try would fail the same way)
            rounded = shapely.set_precision(shapely.set_coordinates(geom, ring), GRID)
        return _normalised(rounded)
    return snap(shapely.transform(geom, image))


GRID_SCALE = 1.0 / GRID  # GEOS's scale for a grid size (1e6 exactly)
SNAP_CLEARANCE = 1.5 * GRID  # m (> a grid diagonal): a vertex this far from other edges stays apart once rounded
POINTWISE_MAX_VERTICES = 256  # longer rings take GEOS's path


def _rounded_pointwise(geom: BaseGeometry) -> BaseGeometry | None:
    """GEOS's snap rounding of a polygon without holes, made by rounding each vertex where that is what it gives:
    every vertex rounded as GEOS rounds it (halves up), no vertex within ``SNAP_CLEARANCE`` of an edge other than
    its own two (GEOS would node the edge there), and the result valid; None otherwise (GEOS's path then). GEOS's
    snap rounding is an overlay (~80 us for a 42-vertex ring here); this ~35 us, most of it shapely's per-call
    overheads and the validity check. The copy keeps the input's precision model (``snap`` drops it)."""
    if shapely.get_type_id(geom) != shapely.GeometryType.POLYGON or shapely.get_num_interior_rings(geom):
        return None
    return _rounded_pointwise_ring(geom, shapely.get_coordinates(geom))


def _rounded_pointwise_ring(geom: BaseGeometry, ring: np.ndarray) -> BaseGeometry | None:
    """``_rounded_pointwise`` of a polygon without holes whose ring is ``ring`` (N, 2) (``geom``'s own, or the
    image of ``geom``'s under a map): a copy of ``geom`` with those coordinates rounded, or None."""
    if not 4 <= len(ring) <= POINTWISE_MAX_VERTICES:
        return None
    rounded = rounded_ring(ring, GRID_SCALE, SNAP_CLEARANCE)
    if rounded.shape[0] == 0:
        return None
    out = shapely.set_coordinates(geom, rounded)  # a copy (half the cost of building a polygon)
    return out if shapely.is_valid(out) else None


@njit(cache=True, nogil=True, error_model="numpy")
def round_half_up(v: float) -> float:
    """``v`` rounded to an integer as GEOS's fixed precision model rounds (``util::round``, Java's Math.round:
    halves up; a value in (-0.5, 0] gives -0.0, which WKB keeps)."""
    whole = np.trunc(v)
    part = abs(v - whole)
    if v >= 0.0:
        return np.floor(v) if part < 0.5 else (np.ceil(v) if part > 0.5 else whole + 1.0)
    return np.ceil(v) if part < 0.5 else (np.floor(v) if part > 0.5 else whole)


@njit(cache=True, nogil=True, error_model="numpy")
def rounded_ring(ring: np.ndarray, scale: float, clearance: float) -> np.ndarray:
    """A closed ring (N, 2) (first vertex repeated last) with each coordinate rounded as GEOS rounds it to the
    grid of ``scale`` (round(x * scale) / scale); (0, 2) where that is not what snap rounding gives: a vertex lies
    within ``clearance`` of an edge it is not an end of (edges are matched to vertices by a sweep over the
    vertices sorted by x). A clearance over a grid diagonal also rules out two consecutive vertices that round to
    one point (GEOS would merge them): each is that close to the other's far edge."""
    n = ring.shape[0] - 1
    out = np.empty_like(ring)
    for i in range(n + 1):
        out[i, 0] = round_half_up(ring[i, 0] * scale) / scale
        out[i, 1] = round_half_up(ring[i, 1] * scale) / scale

    # every edge against the vertices inside its box widened by the clearance, found by x in sorted order
    order = np.argsort(ring[:n, 0])
    xs = ring[order, 0]
    near = clearance * clearance
    for e in range(n):  # edge e runs from vertex e to e + 1
        ax, ay, bx, by = ring[e, 0], ring[e, 1], ring[e + 1, 0], ring[e + 1, 1]
        lo_y, hi_y = min(ay, by) - clearance, max(ay, by) + clearance
        dx, dy = bx - ax, by - ay
        length2 = dx * dx + dy * dy
        first = np.searchsorted(xs, min(ax, bx) - clearance, side="left")
        last = np.searchsorted(xs, max(ax, bx) + clearance, side="right")
        for k in range(first, last):
            v = order[k]
            if v == e or v == (e + 1) % n:
                continue
            px, py = ring[v, 0], ring[v, 1]
            if py < lo_y or py > hi_y:
                continue
            t = 0.0 if length2 == 0.0 else max(0.0, min(1.0, ((px - ax) * dx + (py - ay) * dy) / length2))
            qx, qy = ax + t * dx - px, ay + t * dy - py
            if qx * qx + qy * qy <= near:
                return out[:0]
    return out


@dataclass(frozen=True, eq=False)
class PlaneFrame:
    """Origin and orthonormal axes (rows u, v, n): local (x, y, h) = axes @ (p - origin)."""

    origin: np.ndarray
    axes: np.ndarray

    @staticmethod
    def from_normal(origin: np.ndarray, normal: np.ndarray) -> PlaneFrame:
        n = np.asarray(normal, dtype=np.float64)
        n = n / np.linalg.norm(n)
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        u = cross3(helper, n)
        u /= np.linalg.norm(u)
        v = cross3(n, u)
        return PlaneFrame(np.asarray(origin, dtype=np.float64), np.stack([u, v, n]))

    @property
    def normal(self) -> np.ndarray:
        return self.axes[2]

    def to_local(self, points: np.ndarray) -> np.ndarray:
        return rows_times(np.asarray(points) - self.origin, self.axes.T)

    def to_world(self, local: np.ndarray) -> np.ndarray:
        loc = np.asarray(local, dtype=np.float64)
        if loc.shape[-1] == 2:
            loc = np.concatenate([loc, np.zeros((*loc.shape[:-1], 1))], axis=-1)
        return rows_times(loc, self.axes) + self.origin

    def transformed(self, transform: RigidTransform) -> PlaneFrame:
        """The frame carried by a rigid motion: 2-D regions expressed in it stay valid unchanged."""
        return PlaneFrame(transform.apply(self.origin), self.axes @ transform.rotation.T)


def polygon_areas(coords: np.ndarray) -> np.ndarray:
    """Signed shoelace areas of polygons given as (N, M, 2) vertex arrays (padding by repeating a vertex is fine)."""
    x, y = coords[..., 0], coords[..., 1]
    x_next = np.concatenate([x[..., 1:], x[..., :1]], axis=-1)  # np.roll(x, -1, axis=-1), without its overhead
    y_next = np.concatenate([y[..., 1:], y[..., :1]], axis=-1)
    return 0.5 * np.sum(x * y_next - x_next * y, axis=-1)


def polygons_from_coords(coords: np.ndarray) -> np.ndarray:
    """shapely Polygons from (N, M, 2) rings, dropping ones of (numerically) zero area."""
    if coords.shape[0] == 0:
        return np.empty(0, dtype=object)
    keep = np.abs(polygon_areas(coords)) > MIN_PIECE_AREA
    if not keep.any():
        return np.empty(0, dtype=object)
    return shapely.polygons(np.ascontiguousarray(coords[keep]))


ROBUST_GRID = 1e-9  # m: snap-rounding grid of the fallback set operations (far below any length that matters)


def _covers_pieces(out: BaseGeometry, polygons: np.ndarray) -> bool:
    """Whether a union holds an interior point of every (non-empty) piece: GEOS 3.14 can silently drop one of two
    disjoint polygons when a ring repeats a vertex next to the other's (found on a real scene)."""
    pieces = polygons[~shapely.is_empty(polygons)]
    if len(pieces) == 0:
        return True
    shapely.prepare(out)
    return bool(shapely.intersects(out, shapely.point_on_surface(pieces)).all())


def union(polygons: np.ndarray) -> BaseGeometry:
    """Union of an array of polygons; empty input gives an empty polygon. Checked: a union that raises or misses a
    piece is redone with snap rounding on a 1 nm grid (robust in GEOS)."""
    if len(polygons) == 0:
        return EMPTY
    polygons = np.asarray(polygons, dtype=object)
    try:
        out = shapely.union_all(polygons)
    except shapely.errors.GEOSException:
        out = None
    if out is None or not _covers_pieces(out, polygons):
        out = shapely.union_all(polygons, grid_size=ROBUST_GRID)
    return out if out.is_valid else shapely.make_valid(out)


def polygonal(geom: BaseGeometry) -> BaseGeometry:
    """Only the areal part of a geometry (a collection from an overlay may carry lines and points, which GEOS
    refuses as overlay input)."""
    if geom.is_empty or geom.geom_type in ("Polygon", "MultiPolygon"):
        return geom
    parts = [g for g in shapely.get_parts(geom) if g.geom_type in ("Polygon", "MultiPolygon")]
    return shapely.union_all(parts, grid_size=ROBUST_GRID) if parts else EMPTY


def difference(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    """a - b, redone with snap rounding when GEOS raises or the area comes out impossible."""
    try:
        out = a.difference(b)
        if out.area <= a.area * (1 + 1e-9) + 1e-15 and out.area >= a.area - b.area - 1e-12:
            return out
    except shapely.errors.GEOSException:
        pass
    return polygonal(shapely.difference(polygonal(a), polygonal(b), grid_size=ROBUST_GRID))


def intersection(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    """a & b, redone with snap rounding when GEOS raises or the area exceeds either operand's."""
    try:
        out = a.intersection(b)
        if out.area <= min(a.area, b.area) * (1 + 1e-9) + 1e-15:
            return out
    except shapely.errors.GEOSException:
        pass
    return polygonal(shapely.intersection(polygonal(a), polygonal(b), grid_size=ROBUST_GRID))


def union2(a: BaseGeometry, b: BaseGeometry) -> BaseGeometry:
    """a | b, checked like ``union``."""
    return union(np.array([a, b], dtype=object))


def coverage_union(polygons: np.ndarray) -> BaseGeometry:
    """Union of edge-to-edge polygons (projected mesh triangles): the fast coverage path, checked."""
    if len(polygons) == 0:
        return EMPTY
    try:
        out = shapely.coverage_union_all(polygons)
    except shapely.errors.GEOSException:  # scans are not always noded edge-to-edge
        return union(polygons)
    if not out.is_valid or abs(out.area - float(shapely.area(polygons).sum())) > 1e-6 * max(out.area, 1e-12):
        out = union(polygons)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def clip_convex_by_halfspace(
    poly: np.ndarray, count: np.ndarray, value: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland-Hodgman for many convex polygons at once: keep the part where the affine ``value`` >= 0.

    poly (N, M, D) vertices, count (N,) vertices used, value (N, M) the half-space function at each vertex.
    Returns (N, M + 1, D) vertices and counts; polygons wholly outside get count 0, unused slots repeat the last
    vertex kept (zeros when none), so every ring is a valid (degenerate-padded) ring. A loop per polygon: a few
    hundred triangles per call, where numpy's per-slot passes cost 0.2 ms of temporaries a call."""
    n, m, d = poly.shape
    out = np.zeros((n, m + 1, d))
    kept = np.zeros(n, dtype=np.int64)
    for r in range(n):
        used, k = count[r], 0
        for i in range(used):
            j = (i + 1) % used
            si, sj = value[r, i], value[r, j]
            if si >= 0:
                out[r, k] = poly[r, i]
                k += 1
            if (si >= 0) != (sj >= 0):  # the edge crosses the boundary: its crossing point
                t = si / (si - sj)
                for q in range(d):
                    out[r, k, q] = poly[r, i, q] + t * (poly[r, j, q] - poly[r, i, q])
                k += 1
        kept[r] = k
        for slot in range(k, m + 1):
            out[r, slot] = out[r, max(k - 1, 0)]
    return out, kept


def slab_shadow(local_triangles: np.ndarray, low: float, high: float,
                within: BaseGeometry | None = None, interior: bool = False) -> BaseGeometry:
    """2-D footprint (x, y) of the parts of triangles, given in a plane frame, whose height h is in [low, high];
    with ``within``, only the pieces that touch that region (the rest cannot change a difference with it).

    ``interior``: only the pieces whose interior meets ``within``'s. A piece that merely touches its boundary
    (a neighbouring triangle of the same mesh) cannot change the difference either, yet it costs the union most
    of its work, and snapped to the grid it bites sub-micron slivers off the region's edge."""
    t = np.asarray(local_triangles, dtype=np.float64)
    if t.shape[0] == 0:
        return EMPTY
    h = t[:, :, 2]
    touching = (h.max(axis=1) >= low) & (h.min(axis=1) <= high)
    t = t[touching]
    if t.shape[0] == 0:
        return EMPTY
    count = np.full(t.shape[0], 3, dtype=np.int64)
    poly, count = clip_convex_by_halfspace(t, count, t[:, :, 2] - low)
    poly, count = clip_convex_by_halfspace(poly, count, high - poly[:, :, 2])
    ok = count >= 3
    pieces = polygons_from_coords(poly[ok][:, :, :2])
    if within is not None and len(pieces):
        with PREPARED_LOCK:
            if not shapely.is_prepared(within):
                shapely.prepare(within)
            pieces = pieces[shapely.intersects(within, pieces)]
            if interior and len(pieces):
                pieces = pieces[~shapely.touches(within, pieces)]
    return snap(union(pieces))


def open_region(region: BaseGeometry, radius: float) -> BaseGeometry:
    """Morphological opening by a disk: the part of ``region`` that a contact disk of ``radius`` can cover.

    The eroded region is simplified by SIMPLIFY_TOLERANCE first, so the result may exceed ``region`` by at most
    that much; it has few vertices however ragged the (scanned) input boundary was. The eroded region and the
    result are snapped to the grid: that absorbs sub-micron slivers whose presence depends on the scene's pose.
    """
    if region.is_empty:
        return EMPTY
    eroded = erode(region, radius)
    if eroded.is_empty:
        return EMPTY
    opened = dilate(snap(eroded).simplify(SIMPLIFY_TOLERANCE), radius)
    return EMPTY if opened.is_empty else snap(opened)


ERASED_TEST_TOLERANCE = 0.25  # share of the radius: the first, coarse inscribed-circle search of ``erode``'s check
DISK_TEST_TOLERANCE = 0.01  # share of the radius: how close the inscribed-circle search gets to the largest circle


def _fits(clearance, radius: float):
    """Whether an inscribed circle of radius ``clearance`` (a float or an array) holds a disk of ``radius``."""
    return clearance >= radius * (1.0 + 1e-6)


def _could_hold(polygons: np.ndarray, radius: float) -> np.ndarray:
    """(N,) whether each polygon is large and wide enough (area, box) that a disk of ``radius`` might fit in it."""
    box = shapely.bounds(polygons)
    wide = np.minimum(box[:, 2] - box[:, 0], box[:, 3] - box[:, 1]) >= 2.0 * radius
    return (shapely.area(polygons) >= np.pi * radius**2) & wide


def _buffered_again(region: BaseGeometry, failed: np.ndarray, distance: float, quad_segs: int) -> BaseGeometry:
    """``region.buffer(distance)`` from a copy rebuilt from its WKB with rings densified so that each of the
    polygons ``failed`` has 16 segments or more: the two GEOS failures ``erode`` and ``dilate`` guard against
    leave such a copy alone."""
    step = float(shapely.length(shapely.get_exterior_ring(failed)).min()) / 16.0
    rebuilt = shapely.from_wkb(shapely.to_wkb(shapely.segmentize(region, step)))
    return rebuilt.buffer(distance, quad_segs=quad_segs)


def erode(region: BaseGeometry, radius: float, quad_segs: int = 4) -> BaseGeometry:
    """``region.buffer(-radius, quad_segs=quad_segs)``, checked: GEOS 3.14 sometimes erases the erosion of a part
    that holds the disk. Found on real scenes: a 7-vertex region with an 8.24 mm inscribed circle eroded to nothing
    at 7.5 mm (a heuristic for inverted offset curves of small shells), and a 22-vertex strip whose erosion was
    empty while a copy rebuilt from its WKB eroded fine. A part that could hold the disk (area and box) and keeps
    nothing is checked with the inscribed-circle search; when a disk fits it, the region is eroded again from a
    rebuilt copy with densified rings, which both failures leave alone. Every other erosion is GEOS's as it is."""
    return _checked_erosion(region, radius, quad_segs, region.buffer(-radius, quad_segs=quad_segs))


def erodes_away(region: BaseGeometry, radius: float, quad_segs: int = 4) -> bool:
    """Whether ``erode(region, radius, quad_segs)`` is empty: at once where GEOS's buffer keeps something (its
    failures only ever erase a part, never invent one), else through ``erode``'s check of the erased parts
    (an inscribed-circle search on each that could hold the disk), on the same buffer."""
    eroded = region.buffer(-radius, quad_segs=quad_segs)
    if not eroded.is_empty:
        return False
    return bool(_checked_erosion(region, radius, quad_segs, eroded).is_empty)


def _checked_erosion(region: BaseGeometry, radius: float, quad_segs: int, eroded: BaseGeometry) -> BaseGeometry:
    """``erode``'s result given GEOS's own erosion of ``region``, ``eroded``."""
    if radius <= 0.0 or region.is_empty:
        return eroded
    if region.geom_type == "Polygon":  # the common case: ``_could_hold`` in plain floats, or something was kept
        x0, y0, x1, y1 = region.bounds
        if not eroded.is_empty or region.area < np.pi * radius**2 or min(x1 - x0, y1 - y0) < 2.0 * radius:
            return eroded

    # the polygons that could hold the disk, and of those the ones the erosion left nothing of
    parts = shapely.get_parts(region)
    parts = parts[shapely.get_type_id(parts) == shapely.GeometryType.POLYGON]
    able = parts[_could_hold(parts, radius)]
    if len(able) and not eroded.is_empty:
        able = able[~shapely.intersects(eroded, able)]
    if not len(able):
        return eroded

    # erased although a disk fits: a coarse search first, a fine one where the coarse cannot tell
    try:
        coarse = shapely.length(shapely.maximum_inscribed_circle(able, ERASED_TEST_TOLERANCE * radius))
        unsure = ~_fits(coarse, radius) & (coarse + ERASED_TEST_TOLERANCE * radius >= radius)
        fine = shapely.length(shapely.maximum_inscribed_circle(able[unsure], DISK_TEST_TOLERANCE * radius))
    except shapely.errors.GEOSException:
        return eroded
    if not (_fits(coarse, radius).any() or _fits(fine, radius).any()):
        return eroded
    return _buffered_again(region, able, -radius, quad_segs)


def dilate(region: BaseGeometry, radius: float, quad_segs: int = 4) -> BaseGeometry:
    """``region.buffer(radius, quad_segs=quad_segs)``, checked as ``erode`` is: GEOS's heuristic erases a small hole
    ring the way it erases a small shell (the crayons' region as a hole in a box disappears at 7.5 mm). A hole that
    a disk of ``radius`` fits in must keep the centre of that disk out of the result; where it does not, the region
    is dilated again from a rebuilt copy with densified rings."""
    dilated = region.buffer(radius, quad_segs=quad_segs)
    if radius <= 0.0 or region.is_empty:
        return dilated
    if region.geom_type == "Polygon" and not shapely.get_num_interior_rings(region):  # the common case
        return dilated

    # the holes that could hold the disk (area and box)
    parts = shapely.get_parts(region)
    counts = shapely.get_num_interior_rings(parts)
    if not counts.any():
        return dilated
    rings = [shapely.get_interior_ring(p, i) for p, n in zip(parts, counts.tolist(), strict=True) for i in range(n)]
    holes = shapely.polygons(np.array(rings, dtype=object))
    able = holes[_could_hold(holes, radius)]
    if not len(able):
        return dilated

    # a hole whose inscribed disk's centre the dilation covered (an island in it may do so too: then the same again)
    try:
        circles = shapely.maximum_inscribed_circle(able, DISK_TEST_TOLERANCE * radius)
    except shapely.errors.GEOSException:
        return dilated
    clear = _fits(shapely.length(circles), radius)
    if not clear.any() or not shapely.intersects(dilated, shapely.get_point(circles[clear], 0)).any():
        return dilated
    return _buffered_again(region, able[clear], radius, quad_segs)


DISK_TEST_CHORD = 1.0 - float(np.cos(np.pi / 16))  # share of a radius by which 4 chords a quadrant cut an arc
DISK_TEST_STAGES = (3.0, 0.3, 0.1, DISK_TEST_TOLERANCE)  # shares of the radius: the searches' tolerances in turn


def holds_disk(region: BaseGeometry, radius: float) -> bool:
    """Whether ``erode(region, radius)`` is non-empty (a contact disk fits), mostly without the buffer.

    The maximum inscribed circle search (GEOS) returns an interior centre with its exact clearance ``c``, within
    its tolerance of the largest: with ``c >= radius`` the erosion keeps that centre (its chords cut arcs short, so
    it only keeps more); with ``c`` plus twice the tolerance below the radius less a chord's depth, even GEOS's
    wider erosion is empty. The search runs with a coarse tolerance first (a wide region's answer comes after a few
    cells, a narrow one's soon after), finer only while neither holds; the cases in between run the buffer,
    several times dearer than the search on a scanned surface's region. Every answer is the finest search's."""
    if region.is_empty:
        return False
    for share in DISK_TEST_STAGES:
        tolerance = share * radius
        try:
            clearance = float(shapely.maximum_inscribed_circle(region, tolerance).length)
        except shapely.errors.GEOSException:
            return not erode(region, radius).is_empty
        if _fits(clearance, radius):
            return True
        if clearance + 2.0 * tolerance < radius * (1.0 - DISK_TEST_CHORD):
            return False
    return not erode(region, radius).is_empty


def clip_triangles_to_region(
    tri2d: np.ndarray, tri3d: np.ndarray, region: BaseGeometry, polys: np.ndarray | None = None
) -> np.ndarray:
    """The parts of mesh triangles whose 2-D projection lies in ``region``, as 3-D triangles on those triangles.

    Triangles wholly inside are kept as they are; boundary triangles are intersected with the region,
    re-triangulated, and each new vertex is lifted onto its source triangle by barycentric coordinates.
    """
    if region.is_empty or tri2d.shape[0] == 0:
        return np.empty((0, 3, 3))
    if polys is None:
        polys = shapely.polygons(np.ascontiguousarray(tri2d))
    with PREPARED_LOCK:
        shapely.prepare(region)
        hit = shapely.intersects(region, polys)
        inside = np.zeros_like(hit)
        inside[hit] = shapely.contains_properly(region, polys[hit])
    out = [tri3d[inside]]
    border = np.flatnonzero(hit & ~inside)
    if border.size:
        pieces = shapely.intersection(polys[border], region)
        tris = shapely.constrained_delaunay_triangles(pieces)
        parts, src = shapely.get_parts(tris, return_index=True)
        if len(parts):
            ring = shapely.get_coordinates(shapely.get_exterior_ring(parts)).reshape(len(parts), 4, 2)[:, :3]
            ok = np.abs(polygon_areas(ring)) > MIN_PIECE_AREA
            ring, owner = ring[ok], border[src[ok]]
            a2, b2, c2 = tri2d[owner, 0], tri2d[owner, 1], tri2d[owner, 2]
            m = np.stack([b2 - a2, c2 - a2], axis=-1)  # (K, 2, 2): columns are edge vectors
            inv = np.linalg.inv(m)
            lam = np.einsum("kij,kpj->kpi", inv, ring - a2[:, None, :])  # (K, 3, 2) barycentric (l1, l2)
            a3, b3, c3 = tri3d[owner, 0], tri3d[owner, 1], tri3d[owner, 2]
            lifted = (
                a3[:, None, :]
                + lam[..., 0:1] * (b3 - a3)[:, None, :]
                + lam[..., 1:2] * (c3 - a3)[:, None, :]
            )
            # the triangulation's winding is arbitrary: give each piece its source triangle's orientation
            src_n = cross3(b3 - a3, c3 - a3)
            new_n = cross3(lifted[:, 1] - lifted[:, 0], lifted[:, 2] - lifted[:, 0])
            flip = np.einsum("ij,ij->i", src_n, new_n) < 0
            lifted[flip] = lifted[flip][:, ::-1]
            out.append(lifted)
    return np.concatenate(out, axis=0) if out else np.empty((0, 3, 3))


def triangle_areas(tri3d: np.ndarray) -> np.ndarray:
    if tri3d.shape[0] == 0:
        return np.zeros(0)
    return 0.5 * np.linalg.norm(cross3(tri3d[:, 1] - tri3d[:, 0], tri3d[:, 2] - tri3d[:, 0]), axis=1)


class DisplayRegion(NamedTuple):
    """A 2-D region to draw and the surface it lies on: its frame, its triangles in 2-D (T, 3, 2) and 3-D
    (T, 3, 3), and a cKDTree over the 2-D centroids (None: built here)."""

    region: BaseGeometry
    frame: PlaneFrame
    tri2d: np.ndarray
    tri3d: np.ndarray
    centroid_tree: object = None


def display_triangles(region: BaseGeometry, frame: PlaneFrame, tri2d: np.ndarray, tri3d: np.ndarray,
                      lift: float = 1e-3, simplify: float = 0.0, centroid_tree=None) -> np.ndarray:
    """A light triangulation of a 2-D region for display: constrained Delaunay of the region polygon (its outline
    simplified by ``simplify`` m first), each vertex lifted onto the surface's mesh (barycentric on the triangle
    under it, else the nearest triangle's plane) and raised by ``lift`` along the normal so viewers draw it above
    the mesh. Not for geometry: use the exact clipped triangles for that. ``centroid_tree``: a cKDTree over
    ``tri2d``'s centroids when the caller keeps one (``Surface.centroid_tree``); else built here."""
    return display_triangles_of([DisplayRegion(region, frame, tri2d, tri3d, centroid_tree)], lift, simplify)[0]


def display_triangles_of(items: Sequence[DisplayRegion], lift: float = 1e-3,
                         simplify: float = 0.0) -> list[np.ndarray]:
    """``display_triangles`` of many regions, each the same array: the shapely steps on all regions at once, the
    look-ups under the vertices once per surface (a first output draws a thousand regions)."""
    out = [np.empty((0, 3, 3)) for _ in items]
    live = [i for i, item in enumerate(items) if not item.region.is_empty and item.tri2d.shape[0]]
    if not live:
        return out

    # every region's outline simplified, then triangulated; each triangle's three corners (P, 2) per region
    regions = np.array([items[i].region for i in live], dtype=object)
    if simplify > 0:
        regions = shapely.simplify(regions, simplify)
    kept = ~shapely.is_empty(regions)
    parts, owner = shapely.get_parts(shapely.constrained_delaunay_triangles(regions[kept]), return_index=True)
    if len(parts) == 0:
        return out
    ring = shapely.get_coordinates(shapely.get_exterior_ring(parts)).reshape(len(parts), 4, 2)[:, :3]
    region_of = np.flatnonzero(kept)[owner]  # index into ``live`` of each triangle (ascending: parts keep order)
    drawn = np.unique(region_of)
    first, last = np.searchsorted(region_of, drawn), np.searchsorted(region_of, drawn, side="right")

    # per surface, its regions' corners lifted onto its mesh in one look-up
    by_surface: dict[int, list[int]] = {}
    for k, j in enumerate(drawn.tolist()):
        by_surface.setdefault(id(items[live[j]].tri2d), []).append(k)
    for ks in by_surface.values():
        item = items[live[int(drawn[ks[0]])]]
        lifted = _lifted(np.concatenate([ring[first[k]:last[k]] for k in ks]).reshape(-1, 2), item)
        at = np.cumsum([0] + [3 * int(last[k] - first[k]) for k in ks])
        for n, k in enumerate(ks):
            i = live[int(drawn[k])]
            out[i] = (lifted[at[n]:at[n + 1]] + lift * items[i].frame.normal).reshape(-1, 3, 3)
    return out


def _lifted(pts: np.ndarray, item: DisplayRegion) -> np.ndarray:
    """(P, 2) points in ``item``'s frame -> (P, 3) on its mesh: barycentric on the 2-D triangle under each (of
    the 8 with the nearest centroids), else that nearest triangle's plane extended."""
    tri2d, tri3d, centroid_tree = item.tri2d, item.tri3d, item.centroid_tree
    if centroid_tree is None:
        from scipy.spatial import cKDTree

        centroid_tree = cKDTree(tri2d.mean(axis=1))
    k = min(8, tri2d.shape[0])
    _, near = centroid_tree.query(pts, k=k)  # candidate triangles under each point
    near = near.reshape(len(pts), k)
    a, b, c = tri2d[near, 0], tri2d[near, 1], tri2d[near, 2]  # (P, k, 2)
    m = np.stack([b - a, c - a], axis=-1)
    det = m[..., 0, 0] * m[..., 1, 1] - m[..., 0, 1] * m[..., 1, 0]
    ok = np.abs(det) > 1e-18
    safe = np.where(ok, det, 1.0)
    d = pts[:, None, :] - a
    l1 = (m[..., 1, 1] * d[..., 0] - m[..., 0, 1] * d[..., 1]) / safe
    l2 = (-m[..., 1, 0] * d[..., 0] + m[..., 0, 0] * d[..., 1]) / safe
    outside = np.maximum.reduce([-l1, -l2, l1 + l2 - 1.0])  # <= 0 inside
    outside[~ok] = np.inf
    pick = outside.argmin(axis=1)
    rows = np.arange(len(pts))
    best = near[rows, pick]
    l1, l2 = l1[rows, pick], l2[rows, pick]
    a3, b3, c3 = tri3d[best, 0], tri3d[best, 1], tri3d[best, 2]
    return a3 + l1[:, None] * (b3 - a3) + l2[:, None] * (c3 - a3)  # extrapolates the plane when outside
