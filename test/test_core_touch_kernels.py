"""``touch_kernels.pinch`` (one candidate set, buckets walked by depth) against the full scans it replaces
(``exit_depths`` then ``first_touch`` twice, as ``touch.close_parallel`` called them): the same bits on real meshes'
surface samples, on grids whose points tie in depth, with axes a rounding apart, and with a gap too small for the
bucket walk (the full-scan path); and per hand, for re-aimed hands whose axes are no longer one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gra_ros.core.collision import finger_frames
from gra_ros.core.mesh import load_mesh
from gra_ros.core.touch import surface_samples
from gra_ros.core.touch_kernels import BUCKET, TOUCH_DEPTH, exit_depths, first_touch, one_line, pinch
from gra_ros.core.transforms import rotations_about_axis, rotations_between

MESHES = Path(__file__).resolve().parents[1] / "data" / "meshes"
PAD = np.array([[-0.0135, 0.0135, -0.023, 0.034], [-0.0135, 0.0135, -0.023, 0.034]])  # a gripper's pads (x, z)
TIP = np.array([[-0.0135, 0.0135, -0.053, 0.004], [-0.012, 0.0125, -0.05, 0.006]])  # fingertips, unequal


def scans(points, normals, origin, axis, x0, z, rects, anchor, gap, limit, travel):
    """The three kernels one after the other, as close_parallel ran them before ``pinch``."""
    far = 1 - anchor
    side = 1.0 if far == 1 else -1.0
    x_far, x_anchor = (x0, -x0) if far == 0 else (-x0, x0)
    exits = exit_depths(points, normals, origin, side * axis, x_far, z, rects[far], gap, limit)
    begin = np.where(np.isfinite(exits), side * (exits + 2 * TOUCH_DEPTH), -side * np.inf)
    far_touch = first_touch(points, normals, origin, axis, x_far, z, rects[far], begin, 1.0 if far == 0 else -1.0,
                            False, travel)
    begin = np.where(np.isfinite(far_touch[0]), -side * gap, np.inf if anchor == 0 else -np.inf)
    anchor_touch = first_touch(points, normals, origin, axis, x_anchor, z, rects[anchor], begin,
                               1.0 if anchor == 0 else -1.0, True, travel)
    return exits, far_touch, anchor_touch


def hands(normal: np.ndarray, count: int, rng: np.random.Generator, jitter: float = 0.0):
    """``count`` hands spun about a surface normal (pad 0 closing along -normal), as grasp sampling makes them;
    their closing axes (R, 3), pad 0's x and z (R, 3)."""
    base = rotations_between(np.array([[0.0, -1.0, 0.0]]), -normal[None])[0]  # pad 0's normal is -y
    rots = rotations_about_axis(normal, rng.random() * 2 * np.pi + np.arange(count) * np.deg2rad(15)) @ base
    axis = rots @ np.array([0.0, -1.0, 0.0])
    if jitter:  # axes a rounding apart: still one line for one_line, not bit-equal
        axis = axis + rng.uniform(-jitter, jitter, axis.shape)
    frame = finger_frames(axis, rots @ np.array([0.0, 0.0, 1.0]), rots)
    return np.ascontiguousarray(axis), np.ascontiguousarray(frame[:, :, 0]), np.ascontiguousarray(frame[:, :, 2])


def same(a, b) -> bool:
    return all(np.asarray(x).tobytes() == np.asarray(y).tobytes() for x, y in zip(a, b, strict=True))


def check(points, normals, origin, normal, rects, rng, jitter=0.0, gap=0.014, limit=0.085, count=6) -> None:
    axis, x0, z = hands(normal, count, rng, jitter)
    assert one_line(axis)
    travel = limit + gap
    for anchor in (0, 1):
        got = pinch(points, normals, origin, axis, x0, z, rects, anchor, gap, limit, travel)
        want = scans(points, normals, origin, axis, x0, z, rects, anchor, gap, limit, travel)
        assert same(got[0], want[0]), (anchor, got[0], want[0])
        assert same(got[1], want[1]) and same(got[2], want[2]), anchor


@pytest.mark.parametrize("name", ["ycb_025_mug.obj", "ycb_003_cracker_box.obj", "ycb_005_tomato_soup_can.obj"])
def test_pinch_gives_the_scans_bits_on_real_meshes(name: str) -> None:
    points, normals = surface_samples(load_mesh(MESHES / name))
    points, normals = np.ascontiguousarray(points), np.ascontiguousarray(normals)
    rng = np.random.default_rng(7)
    for k in rng.choice(len(points), 40, replace=False):
        for rects in (PAD, TIP):
            check(points, normals, points[k], normals[k], rects, rng)
            check(points, normals, points[k], normals[k], rects, rng, jitter=1e-10)


def test_pinch_gives_the_scans_bits_where_points_tie_in_depth() -> None:
    # a slab's two faces sampled on a grid: whole rows of points at one depth, facing both ways
    g = np.arange(-0.05, 0.0501, 0.002)
    u, v = np.meshgrid(g, g)
    face = np.stack([u.ravel(), v.ravel()], axis=1)
    rng = np.random.default_rng(3)
    for thickness in (0.004, 0.02, 0.06):
        top = np.column_stack([face, np.full(len(face), thickness)])
        bottom = np.column_stack([face, np.zeros(len(face))])
        # each face twice, the copy facing the other way: exact ties in depth whose facing differs
        points = np.ascontiguousarray(np.concatenate([top, bottom, bottom, top]))
        up, down = np.tile([0.0, 0.0, 1.0], (len(face), 1)), np.tile([0.0, 0.0, -1.0], (len(face), 1))
        normals = np.ascontiguousarray(np.concatenate([up, down, up, down]))
        for origin in (top[len(face) // 2], top[7], bottom[len(face) // 3]):
            normal = np.array([0.0, 0.0, 1.0]) if origin[2] > 0 else np.array([0.0, 0.0, -1.0])
            for gap in (0.014, 0.002, 1.5 * BUCKET):  # the last one: every hand takes the full scan
                check(points, normals, origin, normal, PAD, rng, gap=gap)
                check(points, normals, origin, normal, TIP, rng, gap=gap, jitter=1e-10)


def test_pinch_with_nothing_near_answers_as_the_scans_do() -> None:
    points = np.ascontiguousarray(np.array([[1.0, 1.0, 1.0]]))
    normals = np.ascontiguousarray(np.array([[0.0, 0.0, 1.0]]))
    check(points, normals, np.zeros(3), np.array([0.0, 0.0, 1.0]), PAD, np.random.default_rng(0))
    empty = np.zeros((0, 3))
    check(empty, empty, np.zeros(3), np.array([0.0, 1.0, 0.0]), TIP, np.random.default_rng(1))


def test_re_aimed_hands_each_on_their_own_line_give_the_scans_bits() -> None:
    # re-aimed pinches: hands through one sampled point whose closing axes turned apart (onto the bisector of the
    # normals they touched); close_parallel runs pinch per hand, the scans ran all of them at once on one sphere
    points, normals = surface_samples(load_mesh(MESHES / "ycb_025_mug.obj"))
    points, normals = np.ascontiguousarray(points), np.ascontiguousarray(normals)
    rng = np.random.default_rng(11)
    gap, limit = 0.014, 0.085
    for k in rng.choice(len(points), 30, replace=False):
        axis, x0, z = hands(normals[k], 5, rng)
        tilt = rotations_between(axis, axis + rng.uniform(-0.3, 0.3, axis.shape))  # up to ~20 deg apart
        axis = np.ascontiguousarray(np.einsum("rij,rj->ri", tilt, axis))
        x0 = np.ascontiguousarray(np.einsum("rij,rj->ri", tilt, x0))
        z = np.ascontiguousarray(np.einsum("rij,rj->ri", tilt, z))
        assert not one_line(axis)
        for rects in (PAD, TIP):
            for anchor in (0, 1):
                want = scans(points, normals, points[k], axis, x0, z, rects, anchor, gap, limit, limit + gap)
                for r in range(len(axis)):
                    got = pinch(points, normals, points[k], axis[r:r + 1], x0[r:r + 1], z[r:r + 1], rects, anchor,
                                gap, limit, limit + gap)
                    assert same(got[0], want[0][r:r + 1]), (k, r, anchor)
                    assert same(got[1], [w[r:r + 1] for w in want[1]]), (k, r, anchor)
                    assert same(got[2], [w[r:r + 1] for w in want[2]]), (k, r, anchor)


def test_buckets_wider_than_the_touch_depth_give_the_scans_bits() -> None:
    # a hand reaching over a metre has buckets wider than TOUCH_DEPTH: within one bucket (walked in point order) a
    # point kept while the nearest met was deeper can lie more than TOUCH_DEPTH behind the final nearest, and must
    # not be summed (the walk's filter); points scattered in depth through a 4 cm cube, normals any way
    rng = np.random.default_rng(5)
    points = np.ascontiguousarray(rng.uniform(-0.02, 0.02, (3000, 3)))
    normals = rng.normal(size=(3000, 3))
    normals = np.ascontiguousarray(normals / np.linalg.norm(normals, axis=1, keepdims=True))
    assert 2.0 * (1.5 + 0.014 + 2 * TOUCH_DEPTH + 1.514) / 4096 > TOUCH_DEPTH  # the buckets' width (MAX_BUCKETS)
    for k in rng.choice(len(points), 25, replace=False):
        for rects in (PAD, TIP):
            check(points, normals, points[k], normals[k], rects, rng, limit=1.5)
