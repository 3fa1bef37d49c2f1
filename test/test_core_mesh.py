"""Mesh intake: every rejected input class raises its typed error, degenerate faces are masked, transforms work."""

from __future__ import annotations

import numpy as np
import pytest

from gra_ros.core.errors import (
    EmptyMeshError,
    FaceIndexError,
    MeshShapeError,
    NonFiniteVertexError,
    PoseError,
    TooManyFacesError,
)
from gra_ros.core.mesh import mesh_from_arrays, unique_rows
from gra_ros.core.proximity import winding_numbers
from gra_ros.core.transforms import RigidTransform, matrix_to_quaternion, quaternion_to_matrix, rows_times

V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
F = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]


def test_valid_tetrahedron() -> None:
    m = mesh_from_arrays(V, F)
    assert m.face_count == 4 and m.dropped_degenerate == 0
    assert np.isclose(m.area, 1.5 + np.sqrt(3) / 2)
    assert not m.vertices.flags.writeable and not m.faces.flags.writeable


@pytest.mark.parametrize(
    ("vertices", "faces", "error", "words"),
    [
        ([[0, 0, np.nan], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], NonFiniteVertexError, "NaN"),
        ([[0, 0, np.inf], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], NonFiniteVertexError, "vertex 0"),
        (V, [[0, 1, 7]], FaceIndexError, "outside 0..3"),
        (V, [[0, -1, 2]], FaceIndexError, "face 0"),
        (V, [[0, 1.5, 2]], FaceIndexError, "whole numbers"),
        ([], [], EmptyMeshError, "empty"),
        (V, np.zeros((0, 3), dtype=int), EmptyMeshError, "empty"),
        ([[0, 0], [1, 0], [0, 1]], [[0, 1, 2]], MeshShapeError, "(V, 3)"),
        (V, [[0, 1, 2, 3]], MeshShapeError, "(F, 3)"),
        (V, [["a", "b", "c"]], MeshShapeError, "integers"),
        ([[0, 0, 0], [1, 0, 0], [2, 0, 0]], [[0, 1, 2]], EmptyMeshError, "degenerate"),
    ],
)
def test_rejected_inputs(vertices, faces, error, words) -> None:
    with pytest.raises(error) as info:
        mesh_from_arrays(vertices, faces)
    assert words in str(info.value)


def test_too_many_faces() -> None:
    with pytest.raises(TooManyFacesError, match="max_faces=3"):
        mesh_from_arrays(V, F, max_faces=3)


def test_degenerate_faces_masked_not_fatal() -> None:
    m = mesh_from_arrays(V, [*F, [0, 0, 1], [0, 1, 1]])
    assert m.face_count == 4 and m.dropped_degenerate == 2


def test_content_hash_ignores_pose() -> None:
    m = mesh_from_arrays(V, F)
    t = RigidTransform(quaternion_to_matrix([0.1, 0.2, 0.3, 0.9]), [1, 2, 3])
    assert m.content_hash == mesh_from_arrays(V, F).content_hash
    assert m.transformed(t).content_hash != m.content_hash
    assert np.allclose(t.inverse().apply(m.transformed(t).vertices), m.vertices)


def test_transforms_of_stacked_rows_have_the_stacked_products_bits() -> None:
    """``rows_times`` multiplies a stack of row sets (triangles) as one flat product: it must give exactly the bits
    numpy's stacked product gives (what every transform computed before), for stacks of 2-8 rows, and leave
    single rows and plain (N, 3) arrays to numpy as they are."""
    rng = np.random.default_rng(7)
    for _ in range(120):
        rows = int(rng.integers(1, 9))
        lead = tuple(int(n) for n in rng.integers(1, 40, size=int(rng.integers(1, 3))))
        points = rng.normal(size=(*lead, rows, 3)) * rng.uniform(1e-3, 3.0)
        motion = RigidTransform(quaternion_to_matrix(rng.normal(size=4)), rng.normal(size=3))
        assert np.array_equal(rows_times(points, motion.rotation.T), points @ motion.rotation.T), (lead, rows)
        assert np.array_equal(motion.apply(points), points @ motion.rotation.T + motion.translation)
    flat = rng.normal(size=(50, 3))
    assert np.array_equal(motion.apply(flat), flat @ motion.rotation.T + motion.translation)
    assert np.array_equal(motion.apply(flat[0]), flat[0] @ motion.rotation.T + motion.translation)


@pytest.mark.parametrize("q", [[0, 0, 0, 0], [np.nan, 0, 0, 1], [0, 0, 1]])
def test_bad_quaternions(q) -> None:
    with pytest.raises(PoseError):
        RigidTransform.from_pose([0, 0, 0], q)


def test_quaternion_normalised_and_roundtrip() -> None:
    t = RigidTransform.from_pose([0, 0, 0], [0, 0, 2, 2])
    assert np.allclose(t.rotation @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(matrix_to_quaternion(t.rotation), [0, 0, np.sqrt(0.5), np.sqrt(0.5)])


def test_winding_numbers_tell_inside_from_outside_of_a_closed_mesh() -> None:
    """Against trimesh's own containment (ray tests) on a sphere and a torus-like ring: +-1 inside, 0 outside;
    the reference is independent of the kernel (solid angles)."""
    import trimesh.creation as tc

    rng = np.random.default_rng(5)
    for shape in (tc.icosphere(subdivisions=2, radius=0.05), tc.annulus(r_min=0.02, r_max=0.04, height=0.03)):
        mesh = mesh_from_arrays(shape.vertices, shape.faces)
        assert mesh.is_closed and mesh.encloses
        points = rng.uniform(shape.bounds[0] * 1.2, shape.bounds[1] * 1.2, (400, 3))
        inside = shape.contains(points)
        w = winding_numbers(mesh.triangles, points)
        assert 40 < inside.sum() < 360
        np.testing.assert_allclose(np.abs(w), inside.astype(float), atol=1e-6)
        flipped = mesh_from_arrays(shape.vertices, shape.faces[:, ::-1])
        np.testing.assert_allclose(winding_numbers(flipped.triangles, points), -w, atol=1e-9)


def test_open_or_inconsistently_wound_meshes_do_not_enclose() -> None:
    import trimesh.creation as tc

    box = tc.box([0.1, 0.1, 0.1])
    assert mesh_from_arrays(box.vertices, box.faces).encloses
    assert not mesh_from_arrays(box.vertices, box.faces[1:]).is_closed  # one face missing: open
    faces = box.faces.copy()
    faces[0] = faces[0, ::-1]  # one face turned: closed, but no inside
    mixed = mesh_from_arrays(box.vertices, faces)
    assert mixed.is_closed and not mixed.encloses


def test_closed_meshes_tell_which_points_are_inside_any_but_the_skipped_one() -> None:
    import trimesh.creation as tc

    from gra_ros.core.proximity import ClosedMeshes

    shapes = [tc.box([0.2, 0.2, 0.2]), tc.icosphere(subdivisions=2, radius=0.05)]
    shapes[1].apply_translation([0.5, 0.0, 0.0])
    meshes = [mesh_from_arrays(s.vertices, s.faces) for s in shapes]
    solids = ClosedMeshes([m.triangles for m in meshes], np.array([m.bounds for m in meshes]), margin=1e-4)
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [0.5, 0.04, 0.0], [0.5, 0.045, 0.045], [0.3, 0.0, 0.0],
                       [0.0, 0.0, 0.09995]])  # box centre, sphere centre, inside it, in its box only, between, skin
    np.testing.assert_array_equal(solids.inside(points), [True, True, True, False, False, False])
    np.testing.assert_array_equal(solids.inside(points, skip=1), [True, False, False, False, False, False])
    assert not ClosedMeshes([], np.zeros((0, 2, 3)), 0.0).inside(points).any()


def test_unique_rows_equals_numpy_unique_on_rows() -> None:
    """The reference is numpy's own ``unique(axis=0)``: the same rows in the same order and the same inverse, on
    rounded corners with many repeats, a signed zero among them (returned as 0.0), and no rows at all."""
    rng = np.random.default_rng(7)
    corners = np.round(rng.normal(scale=0.05, size=(400, 3)), 3)
    corners[::17, 1] = -0.0
    points = corners[rng.integers(0, len(corners), size=3000)]
    unique, inverse = unique_rows(points)
    expected, expected_inverse = np.unique(points + 0.0, axis=0, return_inverse=True)
    assert np.array_equal(unique, expected) and np.array_equal(inverse, expected_inverse.ravel())
    assert np.array_equal(unique[inverse], points)
    assert not (np.signbit(unique) & (unique == 0.0)).any()
    empty, none = unique_rows(np.empty((0, 3)))
    assert empty.shape == (0, 3) and none.shape == (0,)
