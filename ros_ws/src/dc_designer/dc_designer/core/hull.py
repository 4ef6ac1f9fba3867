"""
Extreme points of a cloud of linear models ``[A_i B_i]`` (convex hull vertices).

The entries of ``[A B]`` that do not vary (constants of the model, for example the
``.98`` and ``.95`` of the paper's example) make the cloud lie in a lower-dimensional
affine subspace, where Qhull fails. So the points are first projected onto their affine
span (SVD of the centred cloud), and the hull is taken there:

* rank 0 (all points equal): one vertex;
* rank 1 (collinear): the two extreme points along the line;
* rank ``2 <= r <=`` :data:`QHULL_MAX_RANK`: ``scipy.spatial.ConvexHull`` in r dimensions;
  should Qhull's precision checks still fail (a nearly flat cloud the rank test kept), the
  hull of the distinct points joggled by Qhull's ``QJ`` (a vertex it can miss lies within
  the joggle, about ``1e-11`` of the cloud's extent, of that hull: far inside the SDP
  solver's tolerances, and every certificate is checked at every point independently);
* rank above :data:`QHULL_MAX_RANK` (a learned model of 4 states spans ``r = 20``): the
  vertices are not enumerated, since Qhull's facets grow as ``N^(r/2)`` (40 s at ``r = 8``
  on 2000 points). :func:`support_point_indices` gives the points that maximise a set of
  linear functionals instead: vertices of the hull, but not all of them (an *inner* hull),
  from which the designs complete their constraints by constraint generation
  (:func:`dc_designer.core.design.design_on_models`).

Only the vertices enter the SDPs: the vertex LMI is affine in ``(A, B)``
(``docs/numerics.md``), so it holds on the whole hull when it holds at the vertices.
"""

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, QhullError

# The largest affine rank whose hull Qhull enumerates (docs/numerics.md §3 and §12).
QHULL_MAX_RANK = 8
# Random directions of the support points, beyond the 2 r coordinate directions.
SUPPORT_RANDOM_DIRECTIONS = 64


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
    # The singular values and right vectors of the centred cloud are those of its QR
    # factor R (d x d): the same numbers from a small SVD, twice as fast on a tall cloud
    # (the 42,000 models of a learned inclusion).
    _, singular, vt = np.linalg.svd(np.linalg.qr(centred, mode='r'), full_matrices=False)
    scale = max(float(np.max(np.abs(points))), 1.0)
    rank = int(np.sum(singular > rel_tol * scale * np.sqrt(points.shape[0])))
    return centred @ vt[:rank].T


def hull_vertex_indices(points, rel_tol=1e-9):
    """
    Return the indices of :func:`hull_selection`: all the vertices, or some above rank 8.

    Above :data:`QHULL_MAX_RANK` a design must complete them (constraint generation) or
    check every point: :func:`hull_selection` says which case it is.
    """
    return hull_selection(points, rel_tol)[0]


def hull_selection(points, rel_tol=1e-9):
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
    indices : ndarray of int
        Indices into ``points``; among duplicate points, one representative.
    exact : bool
        Whether ``indices`` are all the vertices; ``False`` above :data:`QHULL_MAX_RANK`,
        where they are the support points (:func:`support_point_indices`), some of them.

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
        return np.array([0]), True
    if rank == 1:
        line = coords[:, 0]
        return np.unique([int(np.argmin(line)), int(np.argmax(line))]), True
    if rank > QHULL_MAX_RANK:
        return support_point_indices(coords), False
    try:
        return np.sort(ConvexHull(coords).vertices.astype(int)), True
    except QhullError:
        return joggled_hull_vertex_indices(points, coords), True


def support_point_indices(coords, n_random=SUPPORT_RANDOM_DIRECTIONS, seed=0, scale=None):
    """
    Return the sorted indices of the points that maximise ``d' p`` over a set of directions.

    The directions are the ``2 r`` signed coordinate axes of ``coords (N, r)`` (affine
    coordinates, :func:`affine_coordinates`, or the varying entries themselves) and
    ``n_random`` Gaussian ones from ``seed`` (fixed, so that a design is repeatable), each
    divided by ``scale`` (per coordinate, e.g. its range) when given. A point maximising a
    direction no other point ties with is a vertex of the hull; a tie picks the first such
    point, on the hull's boundary. Their hull lies inside the cloud's, so an SDP on them is
    a relaxation that constraint generation completes.
    """
    coords = np.asarray(coords, dtype=float)
    rank = coords.shape[1]
    rng = np.random.default_rng(seed)
    directions = np.vstack([np.eye(rank), -np.eye(rank),
                            rng.standard_normal((int(n_random), rank))])
    if scale is not None:
        directions = directions / np.asarray(scale, dtype=float)
    # (D, N) so that each direction's maximum runs along contiguous memory.
    return np.unique(np.argmax(directions @ coords.T, axis=1))


def joggled_hull_vertex_indices(points, coords):
    """
    Return the hull vertex indices from the distinct ``points`` joggled by Qhull (``QJ``).

    The fallback of :func:`hull_vertex_indices` when Qhull's precision checks fail:
    joggling always yields a simplicial hull, in time like the plain one's (an LP per point
    would take minutes for the tens of thousands of models of a learned inclusion).
    Duplicates are removed first, so that one representative of each is a candidate.
    """
    _, first = np.unique(points, axis=0, return_index=True)
    first = np.sort(first)
    if first.shape[0] <= coords.shape[1] + 1:
        return first
    hull = ConvexHull(coords[first], qhull_options='QJ')
    return np.sort(first[hull.vertices.astype(int)])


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
