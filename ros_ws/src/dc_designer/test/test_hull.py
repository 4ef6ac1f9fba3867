"""Convex hull vertices against an independent LP membership test."""

from dc_designer.core import hull
from dc_designer.core.hull import hull_vertex_indices, in_hull_lp
import numpy as np
import pytest
from scipy.spatial import ConvexHull, QhullError


def assert_is_vertex_set(points, indices):
    """Every point lies in the hull of the vertices; no vertex lies in that of the others."""
    vertices = points[indices]
    for point in points:
        assert in_hull_lp(vertices, point, tol=1e-7)
    for position in range(len(indices)):
        others = np.delete(vertices, position, axis=0)
        if others.shape[0]:
            assert not in_hull_lp(others, vertices[position], tol=1e-9)


@pytest.mark.parametrize('seed, n, d', [(0, 60, 2), (1, 80, 3), (2, 40, 5), (3, 200, 3)])
def test_random_clouds(seed, n, d):
    points = np.random.default_rng(seed).normal(size=(n, d))
    assert_is_vertex_set(points, hull_vertex_indices(points))


def test_constant_entries_embedded_in_higher_dimension():
    rng = np.random.default_rng(4)
    varying = rng.normal(size=(100, 3))
    points = np.zeros((100, 6))
    points[:, [0, 3]] = [0.98, 0.95]
    points[:, [1, 2, 5]] = varying
    indices = hull_vertex_indices(points)
    assert_is_vertex_set(points, indices)
    np.testing.assert_array_equal(indices, hull_vertex_indices(varying))


def test_rotated_plane_in_3d():
    rng = np.random.default_rng(5)
    planar = np.column_stack([rng.normal(size=(50, 2)), np.zeros(50)])
    rotation = np.linalg.qr(rng.normal(size=(3, 3)))[0]
    points = planar @ rotation.T + np.array([1.0, -2.0, 0.5])
    assert_is_vertex_set(points, hull_vertex_indices(points))


def test_collinear_points():
    t = np.random.default_rng(6).uniform(-1, 1, 30)
    points = np.outer(t, [1.0, 2.0, -1.0]) + 3.0
    indices = hull_vertex_indices(points)
    assert set(indices) == {int(np.argmin(t)), int(np.argmax(t))}
    assert_is_vertex_set(points, indices)


def test_fewer_points_than_dimensions():
    points = np.random.default_rng(7).normal(size=(3, 6))
    indices = hull_vertex_indices(points)
    np.testing.assert_array_equal(indices, [0, 1, 2])
    assert_is_vertex_set(points, indices)


def test_single_point_and_duplicates():
    np.testing.assert_array_equal(hull_vertex_indices(np.ones((1, 4))), [0])
    np.testing.assert_array_equal(hull_vertex_indices(np.ones((5, 4))), [0])
    square = np.array([[0, 0], [1, 0], [0, 1], [1, 1], [1, 1], [0.5, 0.5]], dtype=float)
    indices = hull_vertex_indices(square)
    assert len(indices) == 4 and 5 not in indices
    assert_is_vertex_set(square, indices)


def test_bad_points_refused():
    with pytest.raises(ValueError, match='points'):
        hull_vertex_indices(np.zeros((0, 3)))
    with pytest.raises(ValueError, match='finite'):
        hull_vertex_indices(np.array([[0.0, np.nan]]))


def test_the_joggled_fallback_when_qhull_refuses(monkeypatch):
    """Qhull's precision error (forced here) falls back to the joggled hull: the same set."""
    rng = np.random.default_rng(8)
    points = np.concatenate([rng.normal(size=(300, 4)), np.zeros((300, 2))], axis=1)
    points = np.concatenate([points, points[:40]])  # duplicates: one of each is kept
    expected = hull_vertex_indices(points)
    calls = []

    def refusing(coords, qhull_options=None):
        calls.append(qhull_options)
        if qhull_options is None:
            raise QhullError('QH6271 qhull precision error (forced by the test)')
        return ConvexHull(coords, qhull_options=qhull_options)

    monkeypatch.setattr(hull, 'ConvexHull', refusing)
    indices = hull_vertex_indices(points)
    assert calls == [None, 'QJ']
    # The same points (Qhull may represent a duplicate by either index; the fallback by the
    # first).
    np.testing.assert_array_equal(np.unique(points[indices], axis=0),
                                  np.unique(points[expected], axis=0))
    assert np.all(indices < 300)
    assert_is_vertex_set(points, indices)


def test_above_the_qhull_rank_the_support_points_are_vertices_and_say_so():
    """Rank 12 > QHULL_MAX_RANK: no Qhull, some vertices (each one, by the LP), exact False."""
    rng = np.random.default_rng(9)
    points = rng.normal(size=(150, 12))
    assert np.linalg.matrix_rank(points - points.mean(axis=0)) > hull.QHULL_MAX_RANK
    indices, exact = hull.hull_selection(points)
    assert not exact
    assert 24 <= len(indices) < len(points)
    for index in indices:
        assert not in_hull_lp(np.delete(points, index, axis=0), points[index], tol=1e-9)
    np.testing.assert_array_equal(hull_vertex_indices(points), indices)


def test_up_to_the_qhull_rank_the_selection_is_exact():
    points = np.random.default_rng(10).normal(size=(80, hull.QHULL_MAX_RANK - 4))
    indices, exact = hull.hull_selection(points)
    assert exact
    assert_is_vertex_set(points, indices)
