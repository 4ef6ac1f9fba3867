"""
Extreme points of a cloud of linear models ``[A_i B_i]`` (convex hull vertices).

The entries of ``[A B]`` that do not vary (constants of the model, for example the
``.98`` and ``.95`` of the paper's example) make the cloud lie in a lower-dimensional
affine subspace, where Qhull fails. So the points are first projected onto their affine
span (SVD of the centred cloud), and the hull is taken there. Two thresholds read the
singular values ``s_1 >= s_2 >= ...`` (``docs/numerics.md`` §3):

* the *rounding* rule, ``s_i > 1e-9 max(1, max|p|) sqrt(N)``: the span's dimension
  ``r_exact``; what it drops is rounding, so a hull in ``r_exact`` dimensions is the
  recorded cloud's;
* the *noise* rule, ``s_i >`` :data:`NOISE_REL_TOL` ``s_1`` as well: the *signal* rank
  ``r <= r_exact``. Finite-difference Jacobians carry noise of about ``1e-8`` of their
  entries in every direction of ``[A B]``; it lifts ``r_exact`` to 8 and more while the
  signal spans 5 (a MuJoCo pendulum: ``6.9e-2 .. 6.0e-5``, then ``2.4e-7 .. 6.2e-8``), and
  Qhull in the noise's dimensions finds nearly every point a vertex.

The hull is enumerated in the ``r`` signal coordinates. Where ``r < r_exact`` its vertices
are only *candidates*: indices of recorded points whose recorded (unprojected) models the
SDP constrains, and the selection is marked incomplete, so that
:func:`dc_designer.core.design.design_on_models` certifies the gain at every recorded model
and adds any that fails (constraint generation). Then, by ``r``:

* ``r = 0`` (all points equal): one vertex;
* ``r = 1`` (collinear): the two extreme points along the line;
* ``2 <= r <=`` :data:`QHULL_MAX_RANK`, when the cost rule (:func:`qhull_cost_estimate`)
  allows it: ``scipy.spatial.ConvexHull`` in ``r`` dimensions; should Qhull's precision
  checks still fail (a nearly flat cloud the rank test kept), the hull of the distinct
  points joggled by Qhull's ``QJ`` (a vertex it can miss lies within the joggle, about
  ``1e-11`` of the cloud's extent, of that hull: far inside the SDP solver's tolerances,
  and every certificate is checked at every point independently);
* otherwise (a rank above :data:`QHULL_MAX_RANK`, e.g. a learned model of 4 states spans
  ``r = 20``, or a hull the cost rule expects above :data:`QHULL_MAX_FACETS` facets): the
  vertices are not enumerated. :func:`support_point_indices` gives the points that
  maximise a set of linear functionals instead (in the ``r_exact`` coordinates): vertices
  of the hull, but not all of them (an *inner* hull), from which the designs complete
  their constraints by constraint generation.

Only the vertices enter the SDPs: the vertex LMI is affine in ``(A, B)``
(``docs/numerics.md``), so it holds on the whole hull when it holds at the vertices.
"""

from dataclasses import dataclass
from math import comb, log

import numpy as np
from scipy.optimize import linprog
from scipy.spatial import ConvexHull, QhullError

# The largest affine rank whose hull Qhull enumerates (docs/numerics.md §3 and §12).
QHULL_MAX_RANK = 8
# The most facets the cost rule lets Qhull build (about 50 MB and 3 s at r = 8, measured
# 26 us and 0.5 kB a facet; under a second at r <= 6): docs/numerics.md §12.
QHULL_MAX_FACETS = 100_000
# Directions of singular value below this fraction of the largest are noise (module text).
NOISE_REL_TOL = 1e-4
# The rounding rule's relative threshold (times max(1, max|p|) sqrt(N)).
ROUNDING_REL_TOL = 1e-9
# Random directions of the support points, beyond the 2 r coordinate directions.
SUPPORT_RANDOM_DIRECTIONS = 64


@dataclass(frozen=True)
class AffineSpan:
    """
    The affine span of a cloud of points and the ranks the two rules read off it.

    Attributes
    ----------
    coords : ndarray, shape (N, r_exact)
        Coordinates of the centred points in the span's orthonormal basis, largest
        singular direction first.
    singular : ndarray
        The centred cloud's singular values, largest first.
    exact_rank : int
        ``r_exact``: the singular values above the rounding threshold.
    signal_rank : int
        ``r``: those also above ``noise_rel_tol`` times the largest.
    rounding_threshold : float
        ``rel_tol max(1, max|p|) sqrt(N)``.

    """

    coords: np.ndarray
    singular: np.ndarray
    exact_rank: int
    signal_rank: int
    rounding_threshold: float

    @property
    def signal_coords(self):
        """Return the coordinates along the ``signal_rank`` signal directions."""
        return self.coords[:, :self.signal_rank]

    @property
    def dropped(self):
        """Return the singular values dropped as noise (above the rounding threshold)."""
        return self.singular[self.signal_rank:self.exact_rank]


def affine_span(points, rel_tol=ROUNDING_REL_TOL, noise_rel_tol=NOISE_REL_TOL):
    """
    Return the :class:`AffineSpan` of ``points (N, d)``: an SVD of the centred cloud.

    A singular value counts towards ``exact_rank`` when it exceeds
    ``rel_tol max(1, max|p|) sqrt(N)`` (rounding of the entries), and towards
    ``signal_rank`` when it also exceeds ``noise_rel_tol s_1``: each recorded point differs
    from its projection on the signal directions by at most the largest dropped value.
    """
    points = np.asarray(points, dtype=float)
    if points.shape[0] < 2:
        return AffineSpan(np.zeros((points.shape[0], 0)), np.zeros(0), 0, 0, 0.0)
    centred = points - points.mean(axis=0)
    # The singular values and right vectors of the centred cloud are those of its QR
    # factor R (d x d): the same numbers from a small SVD, twice as fast on a tall cloud
    # (the 42,000 models of a learned inclusion).
    _, singular, vt = np.linalg.svd(np.linalg.qr(centred, mode='r'), full_matrices=False)
    scale = max(float(np.max(np.abs(points))), 1.0)
    threshold = rel_tol * scale * np.sqrt(points.shape[0])
    rank = int(np.sum(singular > threshold))
    signal = int(np.sum(singular[:rank] > noise_rel_tol * singular[0])) if rank else 0
    return AffineSpan(centred @ vt[:rank].T, singular, rank, signal, float(threshold))


def affine_coordinates(points, rel_tol=ROUNDING_REL_TOL):
    """
    Project ``points (N, d)`` onto their affine span (the rounding rule alone).

    Returns
    -------
    coords : ndarray, shape (N, r)
        Coordinates in an orthonormal basis of the span, ``r`` its dimension.

    """
    return affine_span(points, rel_tol).coords


def upper_bound_facets(n_points, rank):
    """
    Return the most facets a simplicial ``rank``-sphere on ``n_points`` vertices can have.

    McMullen's upper bound theorem (Stanley's for spheres, which covers Qhull's triangulated
    output): the cyclic polytope's ``C(n - ceil(r/2), floor(r/2)) + C(n - floor(r/2) - 1,
    ceil(r/2) - 1)``, of order ``n^floor(r/2)``.
    """
    n, r = int(n_points), int(rank)
    if n <= r + 1:
        return n
    half_low, half_high = r // 2, (r + 1) // 2
    return comb(n - half_high, half_low) + comb(n - half_low - 1, half_high - 1)


def _largest_bounded_sample(rank, budget):
    """Return the most points whose hull has at most ``budget`` facets in any position."""
    n = rank + 2
    while upper_bound_facets(n + 1, rank) <= budget:
        n += 1
    return n


def _spread_sample(n_points, size):
    """Return ``size`` indices spread evenly over ``range(n_points)`` (deterministic)."""
    return (np.arange(size) * n_points) // size


def _facet_count(coords):
    """Return the facets of the triangulated hull of ``coords`` (joggled if Qhull refuses)."""
    try:
        return len(ConvexHull(coords).simplices)
    except QhullError:
        return len(ConvexHull(coords, qhull_options='QJ').simplices)


def qhull_cost_estimate(coords, budget=QHULL_MAX_FACETS):
    """
    Return an estimate of the facets of the hull of ``coords (N, r)``, or ``inf``: too many.

    Deterministic (the same data give the same answer on every CPU, up to Qhull's own
    rounding): no clock. Up to ``r = 3`` the hull has at most ``2 N`` facets and Qhull
    runs in ``O(N log N)``: ``2 N`` is returned. Otherwise, when the upper bound theorem
    (:func:`upper_bound_facets`) already keeps ``N`` points under ``budget``, that bound.
    Otherwise the hull is probed on evenly spread subsamples of ``n_0``, ``2 n_0``, then
    four times more points each, ``n_0`` the most the bound keeps under ``budget`` (so
    that the first probe is bounded). The facets ``F_k`` of each probe and the growth
    exponent between the last two, ``e_k = log(F_k / F_{k-1}) / log(n_k / n_{k-1})``
    (``floor(r/2)``, the worst case, before the second probe), predict the next probe,
    ``F_k (n_{k+1} / n_k)^e_k``, or once that would reach ``N`` the whole hull,
    ``F_k (N / n_k)^e_k``: the probing stops with ``inf`` as soon as a prediction is above
    ``budget``, and otherwise returns the last.
    """
    coords = np.asarray(coords, dtype=float)
    n_points, rank = coords.shape
    if rank <= 3:
        return float(2 * n_points)
    bound = upper_bound_facets(n_points, rank)
    if bound <= budget:
        return float(bound)
    size = _largest_bounded_sample(rank, budget)
    previous, exponent, factor = None, float(rank // 2), 2
    while True:
        facets = _facet_count(coords[_spread_sample(n_points, size)])
        if previous is not None:
            growth = log(max(facets, 1) / max(previous[1], 1)) / log(size / previous[0])
            exponent = min(max(growth, 0.0), float(rank // 2))
        following = factor * size
        estimate = facets * (min(following, n_points) / size) ** exponent
        if estimate > budget:
            return float('inf')
        if following >= n_points:
            return float(estimate)
        previous, size, factor = (size, facets), following, 4


@dataclass(frozen=True)
class HullSelection:
    """
    What :func:`select_hull` chose, and why.

    Attributes
    ----------
    indices : ndarray of int
        Sorted indices into the points; among duplicate points, one representative.
    complete : bool
        Whether ``indices`` are all the vertices of the recorded cloud's hull. ``False``
        when noise directions were dropped (they are then the vertices of the projected
        cloud: candidates) or the hull was not enumerated (support points).
    rank : int
        The dimension the selection was made in: the signal rank (support points: the
        exact rank).
    exact_rank : int
        The span's dimension by the rounding rule.
    method : str
        ``'point'``, ``'segment'``, ``'qhull'``, ``'qhull_joggled'`` or ``'support'``.
    estimated_facets : float or None
        The cost rule's estimate (``inf``: above :data:`QHULL_MAX_FACETS`), when it ran.
    dropped : tuple of float
        The singular values dropped as noise.

    """

    indices: np.ndarray
    complete: bool
    rank: int
    exact_rank: int
    method: str
    estimated_facets: object = None
    dropped: tuple = ()


def hull_vertex_indices(points, rel_tol=ROUNDING_REL_TOL):
    """
    Return the indices of :func:`hull_selection`: all the vertices, or some.

    Where they are not all (noise dropped, a hull not enumerated) a design must complete
    them (constraint generation) or check every point: :func:`hull_selection` says which.
    """
    return hull_selection(points, rel_tol)[0]


def hull_selection(points, rel_tol=ROUNDING_REL_TOL, noise_rel_tol=NOISE_REL_TOL):
    """
    Return the sorted indices of the points that are vertices of their convex hull.

    Parameters
    ----------
    points : array_like, shape (N, d)
        One point per row, e.g. flattened ``[A_i B_i]``.
    rel_tol : float
        Singular values below ``rel_tol * max(1, max|p|) * sqrt(N)`` count as zero when the
        affine span's dimension is decided.
    noise_rel_tol : float
        Singular values below ``noise_rel_tol`` times the largest count as noise.

    Returns
    -------
    indices : ndarray of int
        Indices into ``points``; among duplicate points, one representative.
    complete : bool
        Whether ``indices`` are all the vertices; ``False`` when noise directions were
        dropped or the hull was not enumerated (:class:`HullSelection`).

    """
    selection = select_hull(points, rel_tol, noise_rel_tol)
    return selection.indices, selection.complete


def select_hull(points, rel_tol=ROUNDING_REL_TOL, noise_rel_tol=NOISE_REL_TOL,
                max_facets=QHULL_MAX_FACETS):
    """
    Return the :class:`HullSelection` of ``points``: :func:`hull_selection` with its reasons.

    ``max_facets``: the cost rule's budget (:func:`qhull_cost_estimate`).
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[0] == 0:
        raise ValueError('points: expected shape (N, d) with N >= 1 but found %s'
                         % (points.shape,))
    if not np.all(np.isfinite(points)):
        raise ValueError('points: expected finite values but found NaN or Inf')
    span = affine_span(points, rel_tol, noise_rel_tol)
    rank, exact_rank = span.signal_rank, span.exact_rank
    noted = {'rank': rank, 'exact_rank': exact_rank,
             'dropped': tuple(float(s) for s in span.dropped)}
    complete = rank == exact_rank
    if rank == 0:
        return HullSelection(np.array([0]), True, method='point', **noted)
    coords = span.signal_coords
    if rank == 1:
        line = coords[:, 0]
        indices = np.unique([int(np.argmin(line)), int(np.argmax(line))])
        return HullSelection(indices, complete, method='segment', **noted)
    estimate = None
    if rank <= QHULL_MAX_RANK:
        estimate = qhull_cost_estimate(coords, max_facets)
        if np.isfinite(estimate):
            try:
                indices = np.sort(ConvexHull(coords).vertices.astype(int))
                method = 'qhull'
            except QhullError:
                indices, method = joggled_hull_vertex_indices(points, coords), 'qhull_joggled'
            return HullSelection(indices, complete, method=method, estimated_facets=estimate,
                                 **noted)
    # Support points cost O(N r): in every direction the rounding rule keeps.
    return HullSelection(support_point_indices(span.coords), False, method='support',
                         estimated_facets=estimate, **dict(noted, rank=exact_rank))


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
