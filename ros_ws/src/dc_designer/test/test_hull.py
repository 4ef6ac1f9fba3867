"""Convex hull vertices against an independent LP membership test."""

from datasets import noisy_jacobian_cloud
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


class QhullSpy:
    """Call the real ``ConvexHull``, recording the shape of the points of every call."""

    def __init__(self):
        self.shapes = []

    def __call__(self, coords, qhull_options=None):
        self.shapes.append(np.shape(coords))
        return ConvexHull(coords, qhull_options=qhull_options)


def test_noise_directions_are_dropped_and_the_selection_says_it_is_incomplete(monkeypatch):
    """The pendulum's cloud: rank 8 by rounding, 5 of signal; Qhull runs in 5 dimensions."""
    points = noisy_jacobian_cloud(500)
    singular = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
    assert np.all(singular[5:8] < 1e-6) and singular[4] > 1e-5  # the cloud is as intended
    spy = QhullSpy()
    monkeypatch.setattr(hull, 'ConvexHull', spy)
    selection = hull.select_hull(points)
    assert (selection.exact_rank, selection.rank) == (8, 5)
    assert selection.method == 'qhull' and not selection.complete
    assert len(selection.dropped) == 3 and max(selection.dropped) < 1e-6
    assert spy.shapes and all(shape[1] == 5 for shape in spy.shapes)  # never in 8 dimensions
    assert selection.estimated_facets <= hull.QHULL_MAX_FACETS
    indices, complete = hull.hull_selection(points)
    np.testing.assert_array_equal(indices, selection.indices)
    assert not complete
    # The candidates are the vertices of the projected cloud (the LP, in the signal
    # coordinates): every recorded point's projection lies in their hull.
    span = hull.affine_span(points)
    coords = span.signal_coords
    for point in coords[::25]:
        assert in_hull_lp(coords[indices], point, tol=1e-9)
    # Without the noise rule the rank is 8, as before.
    assert hull.affine_span(points, noise_rel_tol=0.0).signal_rank == 8


def test_a_clean_cloud_keeps_its_exact_selection():
    """No direction between the rounding and the noise thresholds: the exact hull, complete."""
    rng = np.random.default_rng(12)
    points = np.zeros((80, 6))
    points[:, [0, 3]] = [0.98, 0.95]
    points[:, [1, 2, 5]] = rng.normal(size=(80, 3)) * [1.0, 0.2, 1e-3]
    selection = hull.select_hull(points)
    assert (selection.rank, selection.exact_rank, selection.complete) == (3, 3, True)
    assert selection.dropped == ()
    assert_is_vertex_set(points, selection.indices)


def test_the_upper_bound_theorem():
    """The cyclic polytope's facets: closed forms for r = 2, 3, 4 and a simplex."""
    for n in (5, 10, 40):
        assert hull.upper_bound_facets(n, 2) == n
        assert hull.upper_bound_facets(n, 3) == 2 * n - 4
        assert hull.upper_bound_facets(n, 4) == n * (n - 3) // 2
    assert hull.upper_bound_facets(6, 5) == 6  # a simplex


def moment_curve(n_points, rank):
    """Return points on the moment curve ``(t, t^2, ..)``: every one a vertex (cyclic)."""
    t = np.linspace(-1.0, 1.0, n_points)
    return np.column_stack([t ** power for power in range(1, rank + 1)])


def test_a_hull_beyond_the_facet_budget_is_not_enumerated(monkeypatch):
    """
    A cyclic polytope in 6 dimensions has ~N^3 / 6 facets: the support points stand in.

    Deterministic: the cost rule probes subsamples (each within the budget) and never gives
    Qhull the whole cloud.
    """
    points = moment_curve(400, 6)
    assert hull.upper_bound_facets(400, 6) > 100 * hull.QHULL_MAX_FACETS
    spy = QhullSpy()
    monkeypatch.setattr(hull, 'ConvexHull', spy)
    selection = hull.select_hull(points)
    assert selection.method == 'support' and not selection.complete
    assert selection.rank == selection.exact_rank == 6
    assert selection.estimated_facets == np.inf
    assert spy.shapes and max(shape[0] for shape in spy.shapes) < len(points)
    first = hull._largest_bounded_sample(6, hull.QHULL_MAX_FACETS)
    assert spy.shapes[0][0] == first
    assert hull.upper_bound_facets(first, 6) <= hull.QHULL_MAX_FACETS
    for index in selection.indices[::4]:
        assert not in_hull_lp(np.delete(points, index, axis=0), points[index], tol=1e-9)
    # The same cloud with a budget above its bound is enumerated: every point a vertex.
    small = moment_curve(60, 6)
    assert hull.upper_bound_facets(60, 6) <= hull.QHULL_MAX_FACETS
    np.testing.assert_array_equal(hull.select_hull(small).indices, np.arange(60))


def test_the_cost_rule_lets_a_blob_of_many_points_through():
    """Gaussian points in 6 dimensions: facets grow slowly; the estimate is within 2 x."""
    points = np.random.default_rng(13).normal(size=(1200, 6))
    assert hull.upper_bound_facets(1200, 6) > hull.QHULL_MAX_FACETS
    estimate = hull.qhull_cost_estimate(points)
    facets = len(ConvexHull(points).simplices)
    assert 0.5 * facets <= estimate <= 2.0 * facets <= hull.QHULL_MAX_FACETS
    selection = hull.select_hull(points)
    assert selection.method == 'qhull' and selection.complete
