"""
Extreme points of a cloud of linear models ``[A_i B_i]`` (convex hull vertices).

The entries of ``[A B]`` that do not vary (constants of the model, for example the
``.98`` and ``.95`` of the paper's example) make the cloud lie in a lower-dimensional
affine subspace, where Qhull fails. So the points are first projected onto their affine
span (SVD of the centred cloud), and the hull is taken there:

* rank 0 (all points equal): one vertex;
* rank 1 (collinear): the two extreme points along the line;
* rank r >= 2: ``scipy.spatial.ConvexHull`` in r dimensions.

Only the vertices enter the SDPs: the vertex LMI is affine in ``(A, B)``
(``docs/numerics.md``), so it holds on the whole hull when it holds at the vertices.
"""

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, QhullError


def affine_coordinates(points, rel_tol=1e-9):
    """
    Project ``points (N, d)`` onto their affine span.

    Returns
    -------
    coords : ndarray, shape (N, r)
        Coordinates in an orthonormal basis of the span, ``r`` its dimension.

    """
    points = np.asarray(points, dtype=float)
    centred = points - points.mean(axis=0)
    if points.shape[0] < 2:
        return np.zeros((points.shape[0], 0))
    _, singular, vt = np.linalg.svd(centred, full_matrices=False)
    scale = max(float(np.max(np.abs(points))), 1.0)
    rank = int(np.sum(singular > rel_tol * scale * np.sqrt(points.shape[0])))
    return centred @ vt[:rank].T


def hull_vertex_indices(points, rel_tol=1e-9):
    """
    Return the sorted indices of the points that are vertices of their convex hull.

    Parameters
    ----------
    points : array_like, shape (N, d)
        One point per row, e.g. flattened ``[A_i B_i]``.
    rel_tol : float
        Singular values below ``rel_tol * max(1, max|p|) * sqrt(N)`` count as zero when the
        affine span's dimension is decided.

    Returns
    -------
    ndarray of int
        Indices into ``points``; among duplicate points, one representative.

    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[0] == 0:
        raise ValueError('points: expected shape (N, d) with N >= 1 but found %s'
                         % (points.shape,))
    if not np.all(np.isfinite(points)):
        raise ValueError('points: expected finite values but found NaN or Inf')
    coords = affine_coordinates(points, rel_tol)
    rank = coords.shape[1]
    if rank == 0:
        return np.array([0])
    if rank == 1:
        line = coords[:, 0]
        return np.unique([int(np.argmin(line)), int(np.argmax(line))])
    try:
        hull = ConvexHull(coords)
        return np.sort(hull.vertices.astype(int))
    except QhullError:
        # Nearly degenerate in a way the rank test did not catch: fall back to the exact
        # (slower) extreme-point test, one LP per point.
        return extreme_point_indices_lp(coords)


def in_hull_lp(vertices, point, tol=1e-9):
    """
    Return whether ``point`` is a convex combination of the rows of ``vertices``.

    An LP feasibility problem independent of Qhull: find ``lambda >= 0`` with
    ``sum(lambda) = 1`` and ``vertices' lambda = point``.
    """
    vertices = np.asarray(vertices, dtype=float)
    point = np.asarray(point, dtype=float)
    m = vertices.shape[0]
    A_eq = np.vstack([vertices.T, np.ones((1, m))])
    b_eq = np.concatenate([point, [1.0]])
    scale = max(1.0, float(np.max(np.abs(A_eq))))
    # Minimise the l1 residual with slacks so a numerically borderline point is judged by
    # its residual, not by the LP solver's feasibility flag.
    n_eq = A_eq.shape[0]
    cost = np.concatenate([np.zeros(m), np.ones(2 * n_eq)])
    A_full = np.hstack([A_eq, np.eye(n_eq), -np.eye(n_eq)])
    result = linprog(cost, A_eq=A_full, b_eq=b_eq, bounds=[(0, None)] * (m + 2 * n_eq),
                     method='highs')
    return bool(result.status == 0 and result.fun <= tol * scale * n_eq)


def extreme_point_indices_lp(points, tol=1e-9):
    """Return the indices of points not in the hull of the others (one LP per point)."""
    points = np.asarray(points, dtype=float)
    keep = []
    _, first = np.unique(points, axis=0, return_index=True)
    for index in np.sort(first):
        others = np.delete(points, index, axis=0)
        others = others[np.any(others != points[index], axis=1)]
        if others.shape[0] == 0 or not in_hull_lp(others, points[index], tol):
            keep.append(int(index))
    return np.array(keep, dtype=int)
