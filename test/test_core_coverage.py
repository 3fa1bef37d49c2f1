"""Coverage of thin, curved and flat parts (line contacts), robust region algebra and the reasons given."""

from __future__ import annotations

from types import SimpleNamespace

import fcl
import numpy as np
import pytest
import shapely
import trimesh
import trimesh.creation as tc
from conftest import shared_mesh
from scenes import box_on_table, scene
from shapely import affinity
from test_core_grasps import assert_edges_hold, fcl_objects, independent_boxes, independent_collision, on_mesh_distance

from gra_ros.core.analysis import analyze
from gra_ros.core.clustering import ClusteringCache, ClusteringParameters, cluster_mesh
from gra_ros.core.collision import SceneCollisionChecker
from gra_ros.core.grasps import anchor_in_solids, diverse_order
from gra_ros.core.mesh import load_mesh, mesh_from_arrays
from gra_ros.core.planar import (
    GRID,
    GRID_SCALE,
    SNAP_CLEARANCE,
    difference,
    dilate,
    erode,
    holds_disk,
    intersection,
    rounded_ring,
    slab_shadow,
    snap,
    union,
)
from gra_ros.core.scene import SceneObject
from gra_ros.core.scene_files import primitive_mesh
from gra_ros.core.selection import select_end_effector
from gra_ros.core.transforms import RigidTransform, rpy_to_matrix

GRIPPER = "parallel_gripper"

# the reproduction from a real scene: two disjoint polygons, one ring repeating a vertex near the other's
UNION_A = ("01030000000100000006000000D4F1562920BBCD3F479C12D3285B813F74BEF340D725B9BF33295F723EDEBE3F337EC30DC63AC2"
           "3F82A354C41F91D43F8FCB49EABCFECD3F807F8222B7E1843F8FCB49EABCFECD3F807F8222B7E1843FD4F1562920BBCD3F479C12"
           "D3285B813F")
UNION_B = ("01030000000100000006000000918109CFC963D5BFC73AC9D652A7C4BFEDCD3BF209AED6BF85ECFEFEC5D6B7BF70BEF340D725B9"
           "BF32295F723EDEBE3FD6F1562920BBCD3F409C12D3285B813F557772F2624CCD3F02B8371ECF29773F918109CFC963D5BFC73AC9D6"
           "52A7C4BF")


def lying_cylinder(radius: float, length: float = 0.12) -> SceneObject:
    """A cylinder of ``radius`` lying along x on the table (a marker's barrel, a screwdriver's handle)."""
    m = tc.cylinder(radius=radius, height=length, sections=64)
    mesh = mesh_from_arrays(m.vertices, m.faces)
    return SceneObject("bar", mesh, RigidTransform(rpy_to_matrix(0.0, np.pi / 2, 0.0), [0.0, 0.0, radius]))


def graspable_by_gripper(target: SceneObject, end_effectors, samples: int = 500):
    snap = scene(target)
    result = analyze(snap, end_effectors, targets=[target.id], cache=ClusteringCache())
    selection = select_end_effector(snap, result, target.id, end_effectors, n_samples=samples)
    return snap, result, next(r for r in selection.reports if r.name == GRIPPER)


def assert_valid_grasps(snap, target: SceneObject, effector, grasps) -> None:
    """Independently of the generator: collision-free with plain fcl, contacts on the mesh, every edge held."""
    assert grasps
    for g in grasps[:20]:
        assert not independent_collision(snap, effector, g)
        assert on_mesh_distance(target, g.contacts).max() < 1e-4
        assert_edges_hold(effector, g)


def test_a_lying_10mm_cylinder_is_graspable_by_the_gripper(end_effectors) -> None:
    """r = 8 mm disks never fit on a 10 mm barrel: the pads touch it along a line (line contacts)."""
    target = lying_cylinder(0.010)
    snap, result, report = graspable_by_gripper(target, end_effectors)
    assert report.feasible, report.reason
    line = [s for s in result.result(GRIPPER, "bar").subsurfaces if s.surface.footprint < 0.008]
    assert line, "the barrel is graspable through line-contact surfaces"
    assert_valid_grasps(snap, target, end_effectors[0], report.grasps)
    # a pinch across the barrel: the aperture is its diameter
    assert min(abs(g.aperture - 0.020) for g in report.grasps) < 2e-3


def test_a_12mm_flat_bar_on_the_table_is_graspable_by_the_gripper(end_effectors) -> None:
    """Its sides are 12 mm tall, lower than an r = 8 mm disk: the fingertips pinch them with the tips near the table."""
    target = box_on_table("bar", (0.15, 0.03, 0.012))
    snap, _, report = graspable_by_gripper(target, end_effectors)
    assert report.feasible, report.reason
    assert_valid_grasps(snap, target, end_effectors[0], report.grasps)
    assert any(abs(g.aperture - 0.03) < 1e-3 for g in report.grasps)


def test_a_box_wider_than_the_opening_is_not_graspable_by_the_gripper(end_effectors) -> None:
    target = box_on_table("wide", (0.10, 0.10, 0.04))
    _, result, report = graspable_by_gripper(target, end_effectors)
    assert not report.feasible and result.result(GRIPPER, "wide").subsurfaces == ()
    assert "distance (0-85 mm)" in report.reason, report.reason


def test_top_grasps_differ_in_their_contacts(end_effectors) -> None:
    target = box_on_table("target", (0.06, 0.06, 0.1))
    _, _, report = graspable_by_gripper(target, end_effectors)
    top = report.grasps[:5]
    for i, a in enumerate(top):
        for b in top[i + 1:]:
            assert np.linalg.norm(a.contacts - b.contacts, axis=1).max() >= 0.01
    assert sorted(g.score for g in diverse_order(report.grasps)) == sorted(g.score for g in report.grasps)


def test_union_keeps_both_disjoint_polygons_of_the_real_case() -> None:
    a, b = shapely.from_wkb(UNION_A), shapely.from_wkb(UNION_B)
    assert a.intersection(b).area == 0.0
    u = union(np.array([a, b], dtype=object))
    assert abs(u.area - (a.area + b.area)) < 1e-9, (u.area, a.area, b.area)
    assert abs(difference(u, a).area - b.area) < 1e-9
    assert abs(intersection(u, b).area - b.area) < 1e-9


def test_snapped_regions_sit_on_the_grid_and_later_overlays_float() -> None:
    """``snap`` puts every vertex on the 1 um grid, so a sub-grid jitter (a scene moved and back) gives the same
    bytes; its result carries no grid precision, so an overlay of two snapped regions is GEOS's floating one (a
    crossing of two slanted edges off the grid), not a snap-rounding one at 1.5-2x the cost."""
    square = shapely.Polygon([(0.0417, 0.0123), (0.0727, 0.0143), (0.0707, 0.0453), (0.0397, 0.0433)])
    a = snap(affinity.rotate(square, 0.3, origin="centroid", use_radians=True))
    jittered = affinity.translate(affinity.rotate(square, 0.3, origin="centroid", use_radians=True), 3e-10, -2e-10)
    assert shapely.to_wkb(snap(jittered)) == shapely.to_wkb(a)

    # on the grid, and no precision model left on it
    xy = shapely.get_coordinates(a)
    assert np.abs(xy / GRID - np.round(xy / GRID)).max() < 1e-6
    assert shapely.get_precision(a) == 0.0

    # an overlay of snapped regions is the floating one: some crossing lies off the grid
    b = snap(affinity.translate(affinity.rotate(square, 1.1, origin="centroid", use_radians=True),
                                0.0123457, 0.0031))
    cut = intersection(a, b)
    assert cut.area > 0.0 and shapely.equals_exact(cut, shapely.intersection(a, b, grid_size=None), 0.0)
    off = shapely.get_coordinates(cut) / GRID
    assert np.abs(off - np.round(off)).max() > 1e-3


def _geos_snap(geom):
    """The snap GEOS's own snap rounding gives (an overlay), normalised: the reference for ``snap``."""
    return shapely.normalize(shapely.set_precision(geom, GRID))


def test_snap_gives_geos_snap_rounding_bit_for_bit() -> None:
    """``snap`` rounds a ring's vertices itself where that is what GEOS's snap rounding gives: the same WKB bytes
    on noisy regions at scene-like offsets and turns, on coordinates half a grid step off, on a ring through zero
    from below (-0.0), and on rings where GEOS nodes or merges (a vertex a micron from another edge, two vertices
    within a grid step, a spike, a bow-tie): those must come out as GEOS makes them too."""
    rng = np.random.default_rng(5)
    cases = []
    for n in (4, 5, 12, 40, 120, 300):  # 300: past the pointwise path's length limit
        for _ in range(40):
            ang = np.sort(rng.uniform(0, 2 * np.pi, n))
            radius = rng.uniform(0.002, 0.1) * (1 + 0.05 * rng.standard_normal(n))
            xy = np.c_[radius * np.cos(ang), radius * np.sin(ang)] + rng.uniform(-0.5, 0.5, 2)
            poly = shapely.Polygon(xy)
            if poly.is_valid:
                cases.append(affinity.rotate(poly, rng.uniform(0, 360), origin=(0, 0)))
    steps = np.array([[0, 0], [3, 0], [3, 2], [0, 2]], dtype=float)
    cases.append(shapely.Polygon((steps + 0.5) * GRID * 1000 + 0.5 * GRID))  # every coordinate on a half step
    cases.append(shapely.Polygon([(-1e-19, -0.01), (0.01, -1e-19), (-1e-19, 0.01), (-0.01, 1e-19)]))
    near = [(0, 0), (0.01, 0), (0.01, 0.01), (0.005, 0.0000012), (0, 0.01)]  # a vertex 1.2 um from an edge
    cases.append(shapely.Polygon(near))
    cases.append(shapely.Polygon([(0, 0), (0.01, 0), (0.0100004, 0.0000003), (0.01, 0.01), (0, 0.01)]))
    cases.append(shapely.Polygon([(0, 0), (0.01, 0), (0.01, 0.005), (0.02, 0.0050004), (0.01, 0.0050009),
                                  (0.01, 0.01), (0, 0.01)]))  # a spike thinner than a grid step
    cases.append(shapely.Polygon([(0, 0), (0.01, 0.01), (0.01, 0), (0, 0.01)]))  # a bow-tie (invalid)
    cases.append(shapely.Polygon([(0, 0), (0.01, 0), (0.01, 0.01), (0, 0.01)], [[(0.002, 0.002), (0.004, 0.002),
                                                                                 (0.004, 0.004)]]))  # a hole
    for _ in range(300):  # a notch whose tip comes within 0.05-2 um of a slanted edge: GEOS nodes it (in ~1 of 5)
        slope, x, y0 = rng.uniform(-0.01, 0.01), rng.uniform(0.002, 0.008), rng.uniform(-0.01, 0.01)
        gap = rng.uniform(5e-8, 2e-6)
        cases.append(shapely.Polygon([(0, y0), (0.01, y0 + 0.01 * slope), (0.01, y0 + 0.01), (x, y0 + slope * x + gap),
                                      (0, y0 + 0.01)]))
    for geom in cases:
        try:
            want = shapely.to_wkb(_geos_snap(geom))
        except shapely.errors.GEOSException:  # GEOS refuses the bow-tie: so must snap
            with pytest.raises(shapely.errors.GEOSException):
                snap(geom)
            continue
        got = snap(geom)
        assert shapely.to_wkb(got) == want, geom.wkt[:300]
        assert shapely.get_precision(got) == 0.0


def test_the_pointwise_snap_refuses_a_ring_exactly_where_a_vertex_comes_near_another_edge() -> None:
    """``rounded_ring``'s refusals against a brute-force look at every vertex and every edge it is not an end of
    (shapely's distances): rings with one vertex moved to within 0-3 um of a random point of another edge, its
    ends included."""
    rng = np.random.default_rng(8)
    checked = refused = 0
    for _ in range(800):
        n = int(rng.integers(5, 40))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        xy = np.c_[np.cos(ang), np.sin(ang)] * rng.uniform(0.005, 0.05) + rng.uniform(-0.3, 0.3, 2)
        v, e = rng.choice(n, 2, replace=False)
        a, b = xy[e], xy[(e + 1) % n]
        if v in (e, (e + 1) % n):
            continue
        towards = rng.normal(size=2)
        xy[v] = a + rng.uniform(0, 1) * (b - a) + towards / np.linalg.norm(towards) * rng.uniform(0, 3e-6)
        ring = np.vstack([xy, xy[:1]])
        if not shapely.Polygon(ring).is_valid:
            continue
        lines = [shapely.LineString(ring[i:i + 2]) for i in range(n)]
        closest = min(shapely.distance(shapely.Point(ring[p]), lines[i]) for i in range(n) for p in range(n)
                      if p not in (i, (i + 1) % n))
        got = rounded_ring(ring, GRID_SCALE, SNAP_CLEARANCE).shape[0] == 0
        assert got == (closest <= SNAP_CLEARANCE * (1 + 1e-9)), (closest, got)
        checked += 1
        refused += got
    assert checked > 250 and 50 < refused < checked - 50


# a region of a real scene (paper_dense_dvd, the crayons) with 7 vertices and an 8.24 mm inscribed circle that
# GEOS 3.14's negative buffer erases already at 7.5 mm
SMALL_RING = ("POLYGON ((0.002035867 -0.017564547, 0.001836974 -0.017500273, -0.013204782 0.008413183, "
              "-0.007390694 0.009476349, 0.004300331 0.009615643, 0.010271347 0.006469441, "
              "0.011267173 0.006040766, 0.002035867 -0.017564547))")


def _clearances(ring: np.ndarray, p: np.ndarray) -> np.ndarray:
    """(P,) each point's distance to a simple polygon's boundary (vertices (M, 2), closed), 0 outside: numpy's own
    ray casting and point-segment distances, no GEOS."""
    a, b = ring[:-1], ring[1:]

    # inside: an odd number of edges crosses the ray to +x
    crosses = (a[:, 1] > p[:, None, 1]) != (b[:, 1] > p[:, None, 1])
    rise = np.where(b[:, 1] == a[:, 1], 1.0, b[:, 1] - a[:, 1])
    x_at = a[:, 0] + (p[:, None, 1] - a[:, 1]) * (b[:, 0] - a[:, 0]) / rise
    inside = (crosses & (x_at > p[:, None, 0])).sum(axis=1) % 2 == 1

    # distance to the nearest edge
    ab = b - a
    t = np.clip(np.einsum("pkx,kx->pk", p[:, None] - a, ab) / np.einsum("kx,kx->k", ab, ab), 0.0, 1.0)
    return np.where(inside, np.linalg.norm(p[:, None] - (a + t[..., None] * ab), axis=2).min(axis=1), 0.0)


def _brute_circle(ring: np.ndarray, n: int = 120) -> tuple[float, np.ndarray]:
    """The inscribed circle of a simple polygon, brute force: radius and centre (2,), the best of an n x n grid
    over its box, then of finer grids around that point (to well under 1 % of the radius)."""
    lo, hi = ring.min(axis=0), ring.max(axis=0)
    best, centre = 0.0, lo
    for _ in range(3):
        gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
        p = np.c_[gx.ravel(), gy.ravel()]
        d = _clearances(ring, p)
        centre, best = p[np.argmax(d)], float(d.max())
        step = (hi - lo) / (n - 1)
        lo, hi = centre - 2 * step, centre + 2 * step
    return best, centre


def _small_polygons(rng: np.random.Generator, count: int) -> list:
    """The real region and ``count`` random small polygons (4-7 vertices) with a short edge next to a vertex."""
    shapes = [shapely.from_wkt(SMALL_RING)]
    for _ in range(count):
        k = int(rng.integers(4, 8))
        angles = np.sort(rng.uniform(0, 2 * np.pi, k))
        pts = np.c_[np.cos(angles), np.sin(angles)] * rng.uniform(0.01, 0.03, (k, 1))
        cut = pts[0] + rng.uniform(0.005, 0.05) * (pts[1] - pts[0])
        shapes.append(shapely.Polygon(np.vstack([pts[:1], cut, pts[1:]])).buffer(0))
    return [g for g in shapes if g.geom_type == "Polygon"]


def test_erosion_keeps_small_regions_that_hold_the_disk() -> None:
    """GEOS's inverted-ring heuristic must not erase a small region's erosion: the real case and random small
    polygons with a short edge at a sharp corner, against a brute-force inscribed circle."""
    for g in _small_polygons(np.random.default_rng(5), 30):
        c, _ = _brute_circle(np.asarray(g.exterior.coords))
        for share in (0.5, 0.8, 0.95):
            assert not erode(g, share * c).is_empty, (g.wkt, share, c)
            assert holds_disk(g, share * c)
        assert erode(g, 1.01 * c).is_empty and not holds_disk(g, 1.01 * c)
    real = shapely.from_wkt(SMALL_RING)
    assert erode(real, 0.008).area > 1e-7  # the case: a disk of 8 mm fits, with room
    far = shapely.union(real, shapely.box(1.0, 1.0, 1.1, 1.1))  # a part of a multipolygon is kept too
    assert abs(erode(far, 0.008).area - erode(real, 0.008).area - 0.084 ** 2) < 1e-9


def test_dilation_keeps_small_holes_that_hold_the_disk() -> None:
    """The same heuristic on holes: a hole that a disk fits in stays a hole when the region around it grows by
    the disk's radius (an obstacle's cut must not become graspable), against the brute-force inscribed circle."""
    for g in _small_polygons(np.random.default_rng(6), 20):
        holed = shapely.box(-0.2, -0.2, 0.2, 0.2).difference(g)
        c, centre = _brute_circle(np.asarray(g.exterior.coords))
        for share in (0.5, 0.8, 0.95):
            grown = dilate(holed, share * c)
            assert len(grown.interiors) >= 1 and not grown.covers(shapely.Point(centre)), (g.wkt, share, c)
        assert len(dilate(holed, 1.03 * c).interiors) == 0  # beyond the 1.9 % a chord of an arc leaves


def _disk_test_regions(radius: float, rng: np.random.Generator) -> list:
    """Regions around the size where a disk of ``radius`` stops fitting: strips, annuli, L shapes, ragged disks
    with holes (scan-like boundaries of many vertices), pairs of them."""
    out = []
    for _ in range(25):
        w = radius * rng.uniform(1.8, 2.2)  # a strip's width about the disk's diameter
        strip = shapely.box(0.0, 0.0, rng.uniform(3, 20) * radius, w)
        out.append(affinity.rotate(strip, rng.uniform(0, 180)))
        outer = radius * rng.uniform(1.5, 4.0)  # an annulus whose ring is about a diameter wide
        out.append(shapely.Point(0, 0).buffer(outer, 32).difference(
            shapely.Point(0, 0).buffer(outer - radius * rng.uniform(1.8, 2.2), 32)))
        arm = radius * rng.uniform(1.6, 2.0)
        out.append(shapely.union(shapely.box(0, 0, 8 * radius, arm), shapely.box(0, 0, arm, 8 * radius)))
        n = int(rng.integers(40, 150))  # a ragged blob: a wavy, jittered circle about the disk's size, maybe holed
        angles = np.sort(rng.uniform(0, 2 * np.pi, n))
        wave = 0.05 * np.sin(int(rng.integers(2, 7)) * angles + rng.uniform(0, 6))
        r = radius * rng.uniform(0.9, 1.2) * (1 + wave + 0.003 * rng.standard_normal(n))
        blob = shapely.Polygon(np.c_[r * np.cos(angles), r * np.sin(angles)]).buffer(0)
        if rng.uniform() < 0.3:
            blob = blob.difference(shapely.Point(rng.normal(0, 0.3 * radius, 2)).buffer(0.2 * radius))
        out.append(blob)
        out.append(shapely.union(out[-1], affinity.translate(out[-4], 5 * radius)))
    return out


def test_holds_disk_answers_as_the_erosion_does() -> None:
    """The clustering's disk test (an inscribed-circle search, the buffer only near the limit) against the
    erosion itself: on shapes at the limit and on every cluster region of a scanned mesh, both radii."""
    rng = np.random.default_rng(3)
    regions = _disk_test_regions(0.008, rng) + _disk_test_regions(0.003, rng)
    radii = [0.008] * (len(regions) // 2) + [0.003] * (len(regions) // 2)
    mug = load_mesh(shared_mesh("ycb_025_mug.obj"))
    surfaces = cluster_mesh(mug, 0.002, ClusteringParameters()).surfaces
    assert len(surfaces) > 20
    for s in surfaces:
        regions += [s.region, s.region]
        radii += [0.008, 0.003]
    answers = [holds_disk(g, r) for g, r in zip(regions, radii, strict=True)]
    erosion = [not erode(g, r).is_empty for g, r in zip(regions, radii, strict=True)]
    assert answers == erosion
    assert 0.2 < np.mean(erosion) < 0.8  # the shapes straddle the limit
    assert not holds_disk(shapely.Polygon(), 0.008)


def test_holds_disk_answers_as_the_erosion_does_far_from_the_limit() -> None:
    """The coarse searches decide regions far wider or narrower than the disk (a few cells each): the same shapes
    at a third of their size up to ten times it, against the erosion."""
    rng = np.random.default_rng(4)
    for g in _disk_test_regions(0.008, rng)[:40]:
        for scale in (0.3, 0.6, 3.0, 10.0):
            grown = affinity.scale(g, scale, scale, origin=(0.0, 0.0))
            assert holds_disk(grown, 0.008) == (not erode(grown, 0.008).is_empty), (grown.wkt, scale)


def test_slab_shadows_are_the_triangles_parts_between_the_heights() -> None:
    """Pruning's slab shadow of a triangle (its part with height in [low, high], seen from above) against shapely
    cutting the triangle's footprint with the strip where its plane's height lies in the slab."""
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(300):
        tri = rng.normal(size=(3, 3)) * 0.05
        a, b, c = np.linalg.solve(np.c_[tri[:, :2], np.ones(3)], tri[:, 2])  # the plane: h = a x + b y + c
        footprint = shapely.Polygon(tri[:, :2])
        if footprint.area < 1e-6 or np.hypot(a, b) < 1e-3:
            continue  # a triangle seen edge-on, or level: no strip to cut by
        low, high = np.sort(rng.uniform(tri[:, 2].min() - 0.01, tri[:, 2].max() + 0.01, 2))

        # the strip low <= a x + b y + c <= high, long enough to cross the footprint
        along, across = np.array([-b, a]) / np.hypot(a, b), np.array([a, b]) / np.hypot(a, b) ** 2
        base = -c * np.array([a, b]) / np.hypot(a, b) ** 2
        ends = [base + h * across + s * along for h, s in ((low, -9), (low, 9), (high, 9), (high, -9))]
        expected = footprint.intersection(shapely.Polygon(ends)).area
        got = slab_shadow(tri[None], low, high).area
        assert abs(got - expected) <= 1e-6 * footprint.length, (got, expected)  # the 1 um grid it snaps to
        checked += 1
    assert checked > 200


def test_reasons_name_what_stopped_the_end_effector(end_effectors) -> None:
    # nothing near: no neighbour is blamed; an object that pinches nothing names its own size limit
    _, _, report = graspable_by_gripper(box_on_table("wide", (0.10, 0.10, 0.04)), end_effectors)
    assert "pruned by neighbouring" not in report.reason
    # boxed in by walls 5 mm away: the walls are named
    from test_core_grasps import boxed_in

    snap = boxed_in()
    r = analyze(snap, end_effectors, targets=["target"], cache=ClusteringCache())
    sel = select_end_effector(snap, r, "target", end_effectors, n_samples=300)
    gripper = next(x for x in sel.reports if x.name == GRIPPER)
    assert not gripper.feasible
    # the cube's open top has no partner; its other five faces are covered by the four walls and the table
    assert "none of the 1 unpruned surfaces has partners" in gripper.reason, gripper.reason
    assert "the other 5 are covered" in gripper.reason, gripper.reason
    for blocker in ("table", "wall0", "wall1", "wall2", "wall3"):
        assert blocker in gripper.reason, (blocker, gripper.reason)


def _pinch_rotation(closing: np.ndarray, approach: np.ndarray) -> np.ndarray:
    """A gripper rotation whose pad 0 closes along ``closing`` and which approaches along ``approach``."""
    y = -np.asarray(closing, float)  # pad 0 (left_pad, at +y) faces -y in the hand frame
    z = np.asarray(approach, float)
    return np.stack([np.cross(y, z), y, z], axis=1)


def test_pads_stop_at_the_first_point_inside_their_faces(end_effectors) -> None:
    """Independent geometry: a 30 mm wide box with a 6 mm bump on one side, away from the line the hand closes
    along. Closing from an open hand, that pad stops on the bump, the other on the plain face."""
    from gra_ros.core.touch import close_parallel, world_samples

    gripper = end_effectors[0]
    mode = gripper.mode("fingertip")
    body = tc.box(extents=(0.03, 0.06, 0.04))
    bump = tc.box(extents=(0.006, 0.006, 0.006))
    bump.apply_translation((-0.018, 0.0, -0.012))  # its outer face at x = -21 mm, 6 mm out of the -15 mm face
    both = trimesh.util.concatenate([body, bump])  # overlapping shells: the bump's outer faces stick out
    mesh = mesh_from_arrays(both.vertices, both.faces)
    obj = SceneObject("part", mesh, RigidTransform.identity())
    rot = _pinch_rotation(closing=[1.0, 0.0, 0.0], approach=[0.0, 0.0, -1.0])  # from above, pad 0 at -x
    half = np.full(1, 0.0425)
    touched = close_parallel(gripper, mode, rot[None], np.zeros(3), *world_samples(obj.mesh, obj.pose),
                             start=(-half, half))
    assert touched.ok[0]
    # pad 0's face spans z from 53 mm above to 4 mm below its contact height (0 here): the bump at z = -12 mm is
    # outside it, so pad 0 meets the plain face; lower the line and it meets the bump
    assert abs(touched.depths[0, 0] + 0.015) < 1e-3 and abs(touched.depths[0, 1] - 0.015) < 1e-3
    lowered = close_parallel(gripper, mode, rot[None], np.array([0.0, 0.0, -0.03]),
                             *world_samples(obj.mesh, obj.pose), start=(-half, half))
    assert lowered.ok[0] and abs(lowered.depths[0, 0] + 0.021) < 1e-3, lowered.depths
    assert abs(lowered.contacts[0, 0, 0] + 0.021) < 1e-3 and abs(lowered.normals[0, 0] @ [-1.0, 0.0, 0.0] - 1) < 1e-6


def test_a_thin_walled_cup_is_pinched_at_its_rim(end_effectors) -> None:
    """A 4 mm wall, 70 mm across, standing on the table: the first free space behind the wall lets a finger go
    inside. The flat 27 mm pad inside touches the concave wall at its two edges, so the rim pinch opens to the wall
    plus that sagitta."""
    ring = tc.annulus(r_min=0.031, r_max=0.035, height=0.08, sections=64)
    mesh = mesh_from_arrays(ring.vertices, ring.faces)
    target = SceneObject("cup", mesh, RigidTransform(np.eye(3), [0.0, 0.0, 0.04]))
    snap, _, report = graspable_by_gripper(target, end_effectors)
    assert report.feasible, report.reason
    assert_valid_grasps(snap, target, end_effectors[0], report.grasps)
    half_pad = 0.027 / 2
    rim = 0.004 + (0.031 - np.sqrt(0.031**2 - half_pad**2))
    assert min(abs(g.aperture - rim) for g in report.grasps) < 1.5e-3, [g.aperture for g in report.grasps[:5]]


def assert_pads_touch_their_contacts(effector, grasps) -> None:
    """Independent geometry: each contact lies on the inner face of its finger box (re-derived from the YAML),
    inside that face and ``finger_clearance`` in front of it: the pad really touches where the grasp says."""
    for g in grasps:
        mode = effector.mode(g.grasp_mode)
        fingers = [(b, r, c) for b, r, c in independent_boxes(effector, g) if 0 <= b.attached_to < len(mode.contacts)]
        for box, r, centre in fingers:
            local = r.T @ (g.contacts[box.attached_to] - centre)  # y: out of the pad's face, towards the object
            assert abs(local[0]) <= box.size[0] / 2 + 1e-6 and abs(local[2]) <= box.size[2] / 2 + 1e-6, local
            assert abs(local[1] + box.size[1] / 2 + effector.finger_clearance) < 1e-6, local


def test_the_hand_pinches_a_lying_marker_with_its_fingertips_off_the_table(end_effectors) -> None:
    """The hand's fingers reach 10 mm beyond the line they close along; a 19 mm barrel's widest line is 9.5 mm up,
    so a pinch closing through it puts the fingertips into the table. The hand backs off along its approach (the
    pads still touch the barrel, lower on their faces)."""
    hand = end_effectors[1]
    target = lying_cylinder(0.0095)
    snap = scene(target)
    result = analyze(snap, [hand], targets=["bar"], cache=ClusteringCache())
    report = select_end_effector(snap, result, "bar", [hand], n_samples=500).reports[0]
    assert report.feasible, report.reason
    assert_valid_grasps(snap, target, hand, report.grasps)
    assert_pads_touch_their_contacts(hand, report.grasps[:20])
    pinch = hand.mode("pinch")
    for g in report.grasps[:20]:
        line = g.pose.apply(pinch.contacts[0].position)  # a point of the closing line
        approach = g.pose.rotation @ hand.approach_axis
        assert (g.contacts[0] - line) @ approach > 0.5e-3  # the contacts lie ahead of the line: backed off
    assert min(abs(g.aperture - 0.019) for g in report.grasps) < 1.5e-3


def hemispherical_bowl(radius: float = 0.06, wall: float = 0.003) -> SceneObject:
    """A hemispherical shell, rim up, its pole on the table (a bowl with a 3 mm wall)."""
    th = np.linspace(0.0, np.pi / 2, 40)
    outer = np.c_[radius * np.sin(th), -radius * np.cos(th)]
    inner = np.c_[(radius - wall) * np.sin(th), -(radius - wall) * np.cos(th)][::-1]
    profile = np.vstack([[0.0, -radius], outer[1:], inner, [0.0, -(radius - wall)]])
    m = trimesh.creation.revolve(profile, sections=96)
    assert m.is_volume
    return SceneObject("bowl", mesh_from_arrays(m.vertices, m.faces), RigidTransform(np.eye(3), [0.0, 0.0, radius]))


def test_a_pinch_on_a_bowl_rim_is_aimed_where_both_pads_oppose_the_wall(end_effectors) -> None:
    """A flat pad on a curved rim lands where the wall faces it, not where the sampled point's normal points:
    closing along that normal, the far pad meets the other side of the wall at an angle (2 valid grasps of 500
    before pinches were re-aimed, 32 after). The outer pads oppose the sphere's normal (computed here) within the
    gripper's 15 deg."""
    radius, wall = 0.06, 0.003
    target = hemispherical_bowl(radius, wall)
    snap = scene(target)
    gripper = end_effectors[0]
    result = analyze(snap, [gripper], targets=["bowl"], cache=ClusteringCache())
    report = select_end_effector(snap, result, "bowl", [gripper], n_samples=500).reports[0]
    assert report.feasible, report.reason
    assert report.valid_grasp_count >= 20, report.valid_grasp_count
    assert_valid_grasps(snap, target, gripper, report.grasps)
    assert_pads_touch_their_contacts(gripper, report.grasps[:20])
    # on the convex outer wall (away from the rim) a flat pad touches where the sphere's normal opposes it
    centre = target.pose.translation
    outer = 0
    for g in report.grasps:
        for contact, pad in zip(g.contacts, gripper.mode(g.grasp_mode).contacts, strict=True):
            offset = contact - centre
            r = np.linalg.norm(offset)
            if r < radius - wall / 2 or offset[2] > -0.005:
                continue
            outer += 1
            facing = float(offset / r @ -(g.pose.rotation @ pad.normal))
            assert facing >= np.cos(np.deg2rad(15.0 + 2.0)), (np.rad2deg(np.arccos(facing)), offset)
    assert outer >= report.valid_grasp_count / 2, outer


def test_rotations_between_turn_each_vector_onto_its_pair() -> None:
    """Re-aiming turns many closing axes at once: each rotation is proper and takes a onto b, antiparallel and
    identical pairs included."""
    from gra_ros.core.transforms import rotations_between

    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(40, 3)), rng.normal(size=(40, 3))
    b[0], b[1], b[2] = -a[0], a[1], -2.0 * a[2]
    rots = rotations_between(a, b)
    unit_a = a / np.linalg.norm(a, axis=1, keepdims=True)
    unit_b = b / np.linalg.norm(b, axis=1, keepdims=True)
    assert np.allclose(np.einsum("rij,rj->ri", rots, unit_a), unit_b, atol=1e-9)
    assert np.allclose(rots @ rots.transpose(0, 2, 1), np.eye(3), atol=1e-9)
    assert np.allclose(np.linalg.det(rots), 1.0)
    # the smallest turn: its angle is the angle between the vectors
    angles = np.arccos(np.clip((np.trace(rots, axis1=1, axis2=2) - 1) / 2, -1, 1))
    assert np.allclose(angles, np.arccos(np.clip(np.einsum("ri,ri->r", unit_a, unit_b), -1, 1)), atol=1e-6)


def _hand_turned(normal: np.ndarray, approach: np.ndarray, pad_to: np.ndarray, approach_to: np.ndarray) -> np.ndarray:
    """The rotation taking the orthonormal hand-frame pair (normal, approach) onto (pad_to, approach_to)."""
    hand = np.stack([normal, approach, np.cross(normal, approach)], axis=1)
    scene_ = np.stack([pad_to, approach_to, np.cross(pad_to, approach_to)], axis=1)
    return scene_ @ hand.T


def test_configurations_the_sampler_skips_collide_with_the_table_at_every_opening(end_effectors) -> None:
    """The sampler spends none of N on a hand whose anchor finger, or a parallel hand's palm at both ends of its
    opening, lies inside a solid box (the table under a 12 mm bar). Re-derived from the YAML and checked with plain
    fcl, every hand it skips collides with the table at every opening and back-off; and it skips some, not all."""
    target = box_on_table("bar", (0.15, 0.03, 0.012))
    snap = scene(target)
    checker = SceneCollisionChecker(snap)
    assert set(checker.solid_ids) == {"table", "bar"}  # both axis-aligned boxes; the target is never counted
    table_fcl = [m for oid, m in fcl_objects(snap) if oid == "table"]
    point = np.array([0.0, -0.015, 0.006])  # on the bar's side facing -y, 6 mm above the table
    angles = np.deg2rad(np.arange(0.0, 360.0, 7.5))
    approaches = np.stack([np.cos(angles), np.zeros_like(angles), np.sin(angles)], axis=1)  # every spin about y
    skipped = kept = 0
    for effector in end_effectors:
        for mode in effector.modes:
            for anchor, contact in enumerate(mode.contacts):
                if contact.rotation is not None:
                    continue
                rotations = np.array([_hand_turned(contact.normal, effector.approach_axis, np.array([0.0, 1.0, 0.0]),
                                                   a) for a in approaches])
                for standoff in (0.0, 0.003):
                    flags = anchor_in_solids(effector, mode, rotations, anchor, point, standoff, checker, "bar")
                    skipped += int(flags.sum())
                    kept += int((~flags).sum())
                    if effector.name == GRIPPER and mode.name == "fingertip":  # the pinch that fits is not skipped
                        assert not flags[np.argmin(approaches[:, 2])], standoff
                    for r in rotations[flags]:
                        pad = r @ contact.normal
                        for opening in np.linspace(*mode.aperture_range, 3):
                            contacts = np.repeat(point[None], len(mode.contacts), axis=0)
                            contacts[1 - anchor if len(mode.contacts) == 2 else anchor] = point + opening * pad
                            contacts[anchor] = point
                            local = np.mean([c.position for c in mode.contacts], axis=0)
                            centre = contacts.mean(axis=0) if len(mode.contacts) == 2 else point
                            translation = centre - r @ local - standoff * (r @ effector.approach_axis)
                            grasp = SimpleNamespace(grasp_mode=mode.name, pose=RigidTransform(r, translation),
                                                    contacts=contacts)
                            boxes = independent_boxes(effector, grasp)
                            if len(mode.contacts) != 2:  # only the anchor's finger is placed without the others
                                boxes = [b for b in boxes if b[0].attached_to == anchor]
                            assert any(fcl.collide(fcl.CollisionObject(fcl.Box(*box.size), fcl.Transform(rot, c)),
                                                   m, fcl.CollisionRequest(), fcl.CollisionResult())
                                       for box, rot, c in boxes for m in table_fcl), (mode.name, anchor, opening)
    assert skipped > 100 and kept > 10, (skipped, kept)


def _wedge(tilt_deg: float):
    """A 10 cm tall prism standing on z = 0: its -x face at x = -3 cm facing -x, its +x face through (3 cm, 0)
    turned ``tilt_deg`` about z (facing (cos, sin, 0) of it), 10 cm deep in y."""
    reach = 0.05 * np.tan(np.deg2rad(tilt_deg))
    ring = np.array([(-0.03, -0.05), (0.03 + reach, -0.05), (0.03 - reach, 0.05), (-0.03, 0.05)])  # ccw, convex
    n = len(ring)
    vertices = np.vstack([np.c_[ring, np.zeros(n)], np.c_[ring, np.full(n, 0.1)]])
    faces = [(0, k + 1, k) for k in range(1, n - 1)] + [(n, n + k, n + k + 1) for k in range(1, n - 1)]
    for k in range(n):  # the sides, outward
        a, b = k, (k + 1) % n
        faces += [(a, b, n + b), (a, n + b, n + a)]
    return mesh_from_arrays(vertices, np.array(faces))


@pytest.mark.parametrize(("shape", "expected"), [
    ((0.06, 0.0), None),  # a 6 cm box across its faces: the pinch closes
    ((0.10, 0.0), {"too_wide", "nothing_met"}),  # 10 cm across, the gripper opens 8.5 cm
    # its +x face turned 40 deg: re-aimed onto the bisector, each pad is still 20 deg off (delta 15 deg)
    ((0.06, 40.0), {"not_opposing"}),
])
def test_a_pinch_that_does_not_close_says_what_stopped_it(end_effectors, shape, expected) -> None:
    """Independent geometry: a box ``width`` across in x (or a prism whose +x face is turned), a pinch anchored at
    the middle of its -x face closing along x, from above. What the test's own shape says is what is counted."""
    from gra_ros.core.grasps import Unclosed, _close_parallel
    from gra_ros.core.touch import world_samples

    names = {"too_wide": Unclosed.TOO_WIDE, "nothing_met": Unclosed.NOTHING_MET,
             "not_opposing": Unclosed.NOT_OPPOSING}
    width, tilt = shape
    gripper = end_effectors[0]
    mode = gripper.mode("fingertip")
    if tilt:
        part = SceneObject("part", _wedge(tilt), RigidTransform.identity())
    else:
        part = SceneObject("part", primitive_mesh({"box": [width, 0.1, 0.1]}), RigidTransform(np.eye(3), [0, 0, 0.05]))
    rot = _pinch_rotation(closing=[1.0, 0.0, 0.0], approach=[0.0, 0.0, -1.0])
    why: dict[str, int] = {}
    placed, _ = _close_parallel(gripper, mode, rot[None], 0, np.array([-width / 2, 0.0, 0.05]),
                                gripper.tolerance(np.deg2rad(20.0)), world_samples(part.mesh, part.pose), why=why)
    if expected is None:
        assert placed[0] is not None and why == {}
    else:
        assert placed[0] is None and sum(why.values()) == 1, why
        assert set(why) <= {names[e].value for e in expected}, why


def test_every_unclosed_configuration_of_a_real_mug_is_given_a_reason(end_effectors) -> None:
    """A mug alone on a table, both end-effectors: each configuration whose contacts found no place is counted
    under exactly one ``Unclosed`` reason, and the report's text carries the counts."""
    from gra_ros.core.grasps import Unclosed, generate_grasps
    from gra_ros.core.selection import no_grasp_reason

    mesh = load_mesh(shared_mesh("ycb_025_mug.obj"))
    mug = SceneObject("mug", mesh, RigidTransform(np.eye(3), [0.0, 0.0, -float(mesh.bounds[0, 2])]))
    snap = scene(mug)
    result = analyze(snap, end_effectors, targets=["mug"], cache=ClusteringCache())
    checker = SceneCollisionChecker(snap)
    for effector in end_effectors:
        run = generate_grasps(result.result(effector.name, "mug"), mug, effector, checker, n_samples=300)
        assert run.unclosed > 0, effector.name
        assert sum(n for _, n in run.unclosed_by) == run.unclosed, (effector.name, run.unclosed_by)
        assert {reason for reason, _ in run.unclosed_by} <= {u.value for u in Unclosed}
        text = no_grasp_reason(run, 1, "mug", effector=effector)
        assert all(f"{n} {reason}" in text for reason, n in run.unclosed_by), text
