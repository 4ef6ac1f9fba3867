r"""
Models learned from transitions ``(x_k, u_k, x_{k+1})``: a polynomial library, least squares.

The data-driven case of the paper (Remark 1, case 2): no equation of the plant is known, only
recorded transitions. With ``z = [x; u]`` and the monomials :math:`\phi(z)` of total degree at
most ``d`` (the constant included), the model is

.. math::

    x_{k+1} \approx \Theta' \phi(z_k), \qquad
    \hat\Theta = \arg\min_\Theta \sum_k \lVert x_{k+1} - \Theta'\phi(z_k) \rVert^2
    + \lambda \lVert \Theta \rVert_F^2,

solved by the normal equations of the column-scaled features where they are well
conditioned and by ``numpy.linalg.lstsq`` otherwise (``lambda = 0``, :func:`least_squares`),
or its ridge form.
Its Jacobians are analytic, :math:`[A\ B](z) = \Theta' \partial\phi/\partial z`, so the
candidate models at the recorded points come from the fit exactly as from ``f`` in the
gain-scheduling case. The residual covariance of the fit estimates the process noise ``W``.

:func:`select_degree` picks ``d`` by ``K``-fold cross-validation (the held-out mean squared
one-step error); :func:`bootstrap_jacobians` refits on resampled transitions and returns the
Jacobians of every refit at the given points, so that a hull over them covers the estimation
error as well as the variation along the data.

:class:`LearnedModel` is a fit in the plant-model interface (``drift``, ``jacobians``,
``step``, weights), with the residual covariance as its ``W``, so that rollouts and designs
use it where the gain-scheduling case uses ``f``. :func:`certainty_equivalence_gain` is the
naive baseline: one global linear model and its Riccati gain.
"""

from dataclasses import dataclass, replace
import itertools
import time

from dc_common.validation import check_psd
from dc_designer.core.hull import hull_selection
from dc_plant.model.models import PlantModel
import numpy as np
import scipy.linalg


def monomial_exponents(n_z, degree):
    """
    Return the exponents ``(F, n_z)`` of every monomial of total degree at most ``degree``.

    Ordered by degree, then lexicographically; the first row is the constant.
    """
    if isinstance(degree, bool) or int(degree) != degree or degree < 0:
        raise ValueError('degree: expected an integer >= 0 but found %r' % (degree,))
    rows = []
    for total in range(int(degree) + 1):
        for combination in itertools.combinations_with_replacement(range(n_z), total):
            exponent = np.zeros(n_z, dtype=int)
            for index in combination:
                exponent[index] += 1
            rows.append(exponent)
    return np.array(rows, dtype=int).reshape(-1, n_z)


@dataclass(frozen=True)
class PolynomialLibrary:
    """
    The monomials of ``z = [x; u]`` up to ``degree``, their values and their gradients.

    Attributes
    ----------
    n_x, n_u : int
        State and input dimensions.
    degree : int
        Largest total degree.
    exponents : ndarray, shape (F, n_x + n_u)
        One row per monomial.

    """

    n_x: int
    n_u: int
    degree: int
    exponents: np.ndarray

    @classmethod
    def of(cls, n_x, n_u, degree):
        """Return the library of ``degree`` for ``n_x`` states and ``n_u`` inputs."""
        return cls(int(n_x), int(n_u), int(degree), monomial_exponents(n_x + n_u, degree))

    @property
    def size(self):
        """Return the number of monomials ``F``."""
        return self.exponents.shape[0]

    def _powers(self, Z):
        """Return ``z_k ** d`` for ``d = 0..degree``: shape ``(n_z, degree + 1, N)``."""
        Z = np.asarray(Z, dtype=float)
        powers = np.ones((Z.shape[1], self.degree + 1, Z.shape[0]))
        for d in range(1, self.degree + 1):
            powers[:, d] = powers[:, d - 1] * Z.T
        return powers

    def _products(self, powers, exponents):
        """Return the monomials of ``exponents`` from :meth:`_powers`: shape ``(N, F)``."""
        columns = np.arange(exponents.shape[1])[None, :]
        return np.prod(powers[columns, exponents], axis=1).T

    def features(self, Z):
        """Return ``phi(z)`` for each row of ``Z (N, n_z)``: shape ``(N, F)``."""
        return self._products(self._powers(Z), self.exponents)

    def gradients(self, Z):
        """Return ``d phi / d z`` at each row of ``Z``: shape ``(N, F, n_z)``."""
        powers = self._powers(Z)
        n_z = powers.shape[0]
        out = np.zeros((powers.shape[2], self.size, n_z))
        for k in range(n_z):
            lowered = self.exponents.copy()
            factor = lowered[:, k].astype(float)
            lowered[:, k] = np.maximum(lowered[:, k] - 1, 0)
            out[:, :, k] = factor[None, :] * self._products(powers, lowered)
        return out


@dataclass(frozen=True)
class FittedModel:
    """
    A model ``x+ = Theta' phi(x, u)`` fitted to transitions, with its residual covariance.

    Attributes
    ----------
    library : PolynomialLibrary
        The features.
    coefficients : ndarray, shape (F, n_x)
        ``Theta``.
    residual_covariance : ndarray, shape (n_x, n_x)
        Covariance of ``x_{k+1} - Theta' phi(z_k)`` over the fit's transitions (divided by
        ``N - F``): the estimate of the process noise ``W``.
    n_transitions : int
        Transitions fitted.
    z_low, z_high : ndarray, shape (n_x + n_u,)
        The box of the fitted ``z = [x; u]``, per coordinate: where the data are.

    """

    library: PolynomialLibrary
    coefficients: np.ndarray
    residual_covariance: np.ndarray
    n_transitions: int
    z_low: np.ndarray
    z_high: np.ndarray

    @property
    def n_x(self):
        """Return the state dimension."""
        return self.library.n_x

    @property
    def n_u(self):
        """Return the input dimension."""
        return self.library.n_u

    def predict(self, X, U):
        """Return the predicted successors ``(N, n_x)`` of the states ``X`` under ``U``."""
        Z = np.concatenate([np.atleast_2d(X), np.atleast_2d(U)], axis=1)
        return self.library.features(Z) @ self.coefficients

    def jacobians(self, X, U):
        """Return ``(A (N, n_x, n_x), B (N, n_x, n_u))`` of the fitted map at ``(X, U)``."""
        Z = np.concatenate([np.atleast_2d(X), np.atleast_2d(U)], axis=1)
        J = self._jacobian(Z)
        return J[:, :, :self.n_x], J[:, :, self.n_x:]

    def _jacobian(self, Z):
        return np.einsum('fi,nfk->nik', self.coefficients, self.library.gradients(Z))

    def extended_predict(self, X, U):
        r"""
        Return the successors of the fit's first-order extension beyond the data's box.

        With :math:`z_c` the projection of ``z`` on the box ``[z_low, z_high]``:
        :math:`\hat f(z_c) + J(z_c)(z - z_c)`, the polynomial inside the box and its
        tangent at the boundary outside it. A polynomial fitted on a box says nothing of
        the plant outside it and grows as its degree there; the extension grows at most
        linearly, at the rate of the box's boundary.
        """
        Z = np.concatenate([np.atleast_2d(X), np.atleast_2d(U)], axis=1)
        Z_box = np.clip(Z, self.z_low, self.z_high)
        inside = self.library.features(Z_box) @ self.coefficients
        return inside + np.einsum('nik,nk->ni', self._jacobian(Z_box), Z - Z_box)

    def boundary_jacobians(self, X, U):
        """Return the Jacobians at the projections of ``(X, U)`` on the data's box."""
        Z = np.concatenate([np.atleast_2d(X), np.atleast_2d(U)], axis=1)
        J = self._jacobian(np.clip(Z, self.z_low, self.z_high))
        return J[:, :, :self.n_x], J[:, :, self.n_x:]


def _checked_transitions(X, U, X_next):
    """Return the transitions as float arrays, or raise ``ValueError`` saying what is bad."""
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    X_next = np.asarray(X_next, dtype=float)
    if X.ndim != 2 or U.ndim != 2 or X_next.shape != X.shape or U.shape[0] != X.shape[0]:
        raise ValueError('X, U, X_next: expected shapes (N, n_x), (N, n_u), (N, n_x) but '
                         'found %s, %s, %s' % (X.shape, U.shape, X_next.shape))
    for name, array in (('X', X), ('U', U), ('X_next', X_next)):
        if not np.all(np.isfinite(array)):
            raise ValueError('%s: expected finite values; %d rows are not'
                             % (name, int(np.sum(~np.all(np.isfinite(array), axis=1)))))
    return X, U, X_next


def fit_transitions(X, U, X_next, degree, ridge=0.0):
    """
    Fit ``x_{k+1} = Theta' phi(x_k, u_k)`` by (ridge) least squares.

    Parameters
    ----------
    X, U, X_next : array_like
        Transitions: states ``(N, n_x)``, inputs ``(N, n_u)``, successors ``(N, n_x)``.
    degree : int
        Largest total degree of the monomials.
    ridge : float
        ``lambda >= 0`` of the ridge penalty (0: plain least squares).

    Returns
    -------
    FittedModel

    Raises
    ------
    ValueError
        Fewer transitions than the ``F + 1`` the residual covariance needs, features of
        deficient rank (for example a constant input: no exploration), or bad arrays.

    """
    X, U, X_next = _checked_transitions(X, U, X_next)
    library = PolynomialLibrary.of(X.shape[1], U.shape[1], degree)
    Z = np.concatenate([X, U], axis=1)
    return _fit_features(library, library.features(Z), Z, X_next, ridge)


# The normal equations serve a fit whose column-scaled Gram matrix has a condition number
# below this (the features' below 1e5): their solution then agrees with the SVD's to about
# 1e-16 x 1e10 relative, far below the noise. Otherwise numpy's SVD least squares decides.
NORMAL_EQUATIONS_MAX_CONDITION = 1e10


def gram_solution(gram, moment):
    """
    Return ``Theta`` solving the normal equations ``gram Theta = moment``, or ``None``.

    ``gram = Phi' C Phi`` and ``moment = Phi' C Y`` (``C`` a diagonal of weights, e.g.
    bootstrap counts). ``None`` when a feature has no weight or the column-scaled ``gram``
    is conditioned beyond :data:`NORMAL_EQUATIONS_MAX_CONDITION`: the caller then solves
    by the SVD.
    """
    diagonal = np.diag(gram)
    if not np.all(diagonal > 0):
        return None
    scale = 1.0 / np.sqrt(diagonal)
    scaled = gram * np.outer(scale, scale)
    eigenvalues = np.linalg.eigvalsh(scaled)
    if not eigenvalues[0] > eigenvalues[-1] / NORMAL_EQUATIONS_MAX_CONDITION:
        return None
    return np.linalg.solve(scaled, moment * scale[:, None]) * scale[:, None]


def least_squares(Phi, Y):
    """
    Return ``(Theta, rank)``: the least-squares solution of ``Phi Theta = Y`` and its rank.

    By the normal equations where they are well conditioned (:func:`gram_solution`; several
    times faster than the SVD at 2000 x 20, and a redesign fits 36 times), else by
    ``numpy.linalg.lstsq`` (the SVD, and its rank rule).
    """
    Theta = gram_solution(Phi.T @ Phi, Phi.T @ Y)
    if Theta is not None:
        return Theta, Phi.shape[1]
    Theta, _, rank, _ = np.linalg.lstsq(Phi, Y, rcond=None)
    return Theta, int(rank)


def _fit_features(library, Phi, Z, X_next, ridge=0.0):
    """Fit on the features ``Phi`` of the points ``Z``; see :func:`fit_transitions`."""
    n, size, degree = Phi.shape[0], library.size, library.degree
    n_x, n_u = library.n_x, library.n_u
    if n <= size:
        raise ValueError('transitions: a degree-%d model of %d states and %d inputs has %d '
                         'coefficients per state; at least %d transitions are needed but '
                         'found %d' % (degree, n_x, n_u, size, size + 1, n))
    if ridge < 0 or not np.isfinite(ridge):
        raise ValueError('ridge: expected a finite number >= 0 but found %r' % (ridge,))
    if ridge == 0:
        Theta, rank = least_squares(Phi, X_next)
        if rank < size:
            raise ValueError('transitions: the %d features have rank %d on these data (an '
                             'input or a state that does not vary, e.g. no exploration '
                             'noise); the degree-%d model cannot be identified'
                             % (size, rank, degree))
    else:
        Theta = np.linalg.solve(Phi.T @ Phi + ridge * np.eye(size), Phi.T @ X_next)
    residual = X_next - Phi @ Theta
    covariance = residual.T @ residual / (n - size)
    return FittedModel(library=library, coefficients=Theta,
                       residual_covariance=0.5 * (covariance + covariance.T), n_transitions=n,
                       z_low=Z.min(axis=0), z_high=Z.max(axis=0))


def cross_validation_error(X, U, X_next, degree, folds=5, seed=0):
    """Return the held-out mean squared one-step error of ``degree`` over ``folds`` folds."""
    X, U, X_next = _checked_transitions(X, U, X_next)
    library = PolynomialLibrary.of(X.shape[1], U.shape[1], degree)
    Z = np.concatenate([X, U], axis=1)
    Phi = library.features(Z)
    order = np.random.default_rng(seed).permutation(X.shape[0])
    gram, moment = Phi.T @ Phi, Phi.T @ X_next
    errors = []
    for held in np.array_split(order, folds):
        # The training part's normal equations: all of them less the held part's.
        Theta = gram_solution(gram - Phi[held].T @ Phi[held],
                              moment - Phi[held].T @ X_next[held])
        if Theta is None:
            train = np.setdiff1d(order, held, assume_unique=True)
            Theta = _fit_features(library, Phi[train], Z[train], X_next[train]).coefficients
        errors.append(np.mean((X_next[held] - Phi[held] @ Theta) ** 2))
    return float(np.mean(errors))


def select_degree(X, U, X_next, degrees=(1, 2, 3), folds=5, seed=0):
    """
    Choose the degree with the smallest cross-validation error.

    Returns
    -------
    degree : int
    errors : dict
        ``{degree: held-out mean squared error}`` of each degree that could be fitted.

    Raises
    ------
    ValueError
        Too few transitions for every degree (the number needed), or a rank-deficient fit.

    """
    X, U, X_next = _checked_transitions(X, U, X_next)
    n = X.shape[0]
    errors, needs = {}, {}
    for degree in degrees:
        size = PolynomialLibrary.of(X.shape[1], U.shape[1], degree).size
        # Every training part (folds - 1 of folds) must hold more than F transitions.
        needs[int(degree)] = -(-(size + 1) * folds // (folds - 1))
        if n < needs[int(degree)]:
            continue
        errors[int(degree)] = cross_validation_error(X, U, X_next, degree, folds, seed)
    if not errors:
        degree = min(needs, key=needs.get)
        raise ValueError('transitions: the smallest model tried (degree %d, %d states, %d '
                         'inputs) needs at least %d transitions for its %d-fold '
                         'cross-validation but found %d'
                         % (degree, X.shape[1], U.shape[1], needs[degree], folds, n))
    return min(errors, key=errors.get), errors


# The model classes tried by cross-validation, and the bootstrap refits covering the fit's
# estimation error (docs/numerics.md, "Learned mode").
DEFAULT_DEGREES = (1, 2, 3)
DEFAULT_REFITS = 20
DEFAULT_FOLDS = 5
LEARNED_W_STATEMENT = ('W is the residual covariance of the fit (the process noise as the data '
                       'show it), not a parameter')


def bootstrap_fits(X, U, X_next, degree, refits=DEFAULT_REFITS, seed=0):
    """
    Return ``refits`` :class:`FittedModel` refitted on resampled transitions.

    Each refit draws ``N`` transitions with replacement; a draw whose features are rank
    deficient is drawn again (at most ``10 refits`` draws in all).

    Raises
    ------
    ValueError
        Too few identifiable draws.

    """
    X, U, X_next = _checked_transitions(X, U, X_next)
    library = PolynomialLibrary.of(X.shape[1], U.shape[1], degree)
    Z = np.concatenate([X, U], axis=1)
    Phi = library.features(Z)
    rng = np.random.default_rng(seed)
    fits, draws = [], 0
    while len(fits) < refits:
        draws += 1
        if draws > 10 * refits:
            raise ValueError('bootstrap: only %d of %d refits were identifiable in %d draws'
                             % (len(fits), refits, draws - 1))
        rows = rng.integers(0, X.shape[0], X.shape[0])
        fit = _weighted_fit(library, Phi, Z, X_next, np.bincount(rows, minlength=len(Z)))
        if fit is None:  # ill-conditioned: the SVD on the drawn rows decides
            try:
                fit = _fit_features(library, Phi[rows], Z[rows], X_next[rows])
            except ValueError:
                continue
        fits.append(fit)
    return fits


def _weighted_fit(library, Phi, Z, X_next, counts):
    """
    Return the fit on the transitions drawn ``counts`` times each, or ``None``.

    The same fit as on the drawn rows, by normal equations weighted by the counts (no copy
    of the rows); ``None`` where :func:`gram_solution` declines.
    """
    weighted = Phi * counts[:, None]
    Theta = gram_solution(Phi.T @ weighted, weighted.T @ X_next)
    if Theta is None:
        return None
    n = int(counts.sum())
    residual = X_next - Phi @ Theta
    covariance = (residual * counts[:, None]).T @ residual / (n - library.size)
    drawn = Z[counts > 0]
    return FittedModel(library=library, coefficients=Theta,
                       residual_covariance=0.5 * (covariance + covariance.T), n_transitions=n,
                       z_low=drawn.min(axis=0), z_high=drawn.max(axis=0))


def bootstrap_jacobians(X, U, X_next, degree, at_X, at_U, refits=DEFAULT_REFITS, seed=0):
    """
    Return the Jacobians of ``refits`` bootstrap refits at ``(at_X, at_U)``.

    Returns
    -------
    A : ndarray, shape (refits * M, n_x, n_x)
    B : ndarray, shape (refits * M, n_x, n_u)

    """
    fits = bootstrap_fits(X, U, X_next, degree, refits, seed)
    parts = [fit.jacobians(at_X, at_U) for fit in fits]
    return np.concatenate([A for A, _ in parts]), np.concatenate([B for _, B in parts])


class LearnedModel(PlantModel):
    r"""
    A learned plant: the fit on all transitions and its bootstrap refits, as a plant model.

    The *members* are the fit on every transition (member 0, the nominal model) and the
    bootstrap refits. What each part of the designer takes from them:

    Each member is the polynomial inside the box of the data and its tangent outside it
    (:meth:`FittedModel.extended_predict`); its Jacobian at a point outside the box is the
    one at the point's projection on the box.

    - :meth:`candidate_models` (the design's vertices): every member's Jacobians at the
      given points, so the hull covers the fit's estimation error as well as the variation
      along the data (``M N`` models for ``N`` points);
    - :meth:`jacobians`: the nominal member's (the LQR design at the origin);
    - :meth:`drift` on a batch ``(T, n_x)``: row ``t`` follows member ``t mod M``, so the
      rollouts of the acceptance test and of ``fixedpoint`` spread over the members and
      their validation covers the model's uncertainty; a single state follows member 0;
    - ``W``: the nominal fit's residual covariance (:data:`LEARNED_W_STATEMENT`).

    Parameters
    ----------
    members : sequence of FittedModel
        The nominal fit first, then the refits.
    Q, R, V : array_like
        The design weights (the data carry no cost: they are the user's).
    report : dict, optional
        The fit's record (:func:`learn_model`): degree, cross-validation, residuals.

    """

    name = 'learned'
    inclusion = 'learned inclusion'

    def __init__(self, members, Q, R, V, report=None):
        members = list(members)
        if not members:
            raise ValueError('members: expected at least the nominal fit')
        self.members = members
        self.fitted = members[0]
        self.n_x, self.n_u = self.fitted.n_x, self.fitted.n_u
        self.Q = check_psd('Q', Q, self.n_x)
        self.R = check_psd('R', R, self.n_u, strict=True)
        self.V = check_psd('V', V, self.n_u, strict=True)
        self.W = self.fitted.residual_covariance.copy()
        self.report = dict(report or {})
        boxes = {(tuple(m.z_low), tuple(m.z_high)) for m in members}
        if len(boxes) != 1 or len({m.library.degree for m in members}) != 1:
            raise ValueError('members: expected one degree and one box for all members')
        self._coefficients = np.stack([member.coefficients for member in members])

    def drift(self, x, u):
        """Return the members' successors of ``x`` under ``u``: row ``t`` by member ``t mod M``."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        lead = x.shape[:-1]
        Z = np.concatenate([x.reshape(-1, self.n_x),
                            np.broadcast_to(u, lead + (self.n_u,)).reshape(-1, self.n_u)],
                           axis=1)
        # Row t's coefficients are member (t mod M)'s; one evaluation of the features.
        Theta = self._coefficients[np.arange(Z.shape[0]) % len(self.members)]
        fitted = self.fitted
        Z_box = np.clip(Z, fitted.z_low, fitted.z_high)
        out = np.einsum('tf,tfi->ti', fitted.library.features(Z_box), Theta)
        outside = np.flatnonzero(np.any(Z != Z_box, axis=1))
        if outside.size:  # the tangent beyond the box (FittedModel.extended_predict)
            J = np.einsum('tfi,tfk->tik', Theta[outside],
                          fitted.library.gradients(Z_box[outside]))
            out[outside] += np.einsum('tik,tk->ti', J, Z[outside] - Z_box[outside])
        return out.reshape(lead + (self.n_x,))

    def jacobians(self, x, u):
        """Return the nominal fit's ``(A, B)`` at ``(x, u)`` (any leading axes)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        lead = x.shape[:-1]
        A, B = self.fitted.boundary_jacobians(x.reshape(-1, self.n_x),
                                              u.reshape(-1, self.n_u))
        return (A.reshape(lead + (self.n_x, self.n_x)),
                B.reshape(lead + (self.n_x, self.n_u)))

    def candidate_models(self, X, U):
        """Return every member's Jacobians at the points: ``(M N, n_x, n_x)``, ``(M N, ...)``."""
        Z = np.concatenate([np.atleast_2d(X), np.atleast_2d(U)], axis=1)
        # One box for all members: the features' gradients once, then each member's.
        G = self.fitted.library.gradients(np.clip(Z, self.fitted.z_low, self.fitted.z_high))
        # optimize: the contraction over f as one matrix product (0.5 ms instead of 32 ms
        # for 21 members at 2000 points).
        J = np.einsum('mfi,nfk->mnik', self._coefficients, G, optimize=True).reshape(
            -1, self.n_x, self.n_x + self.n_u)
        return J[:, :, :self.n_x], J[:, :, self.n_x:]

    def hull_candidates(self, X, U):
        """
        Return indices into :meth:`candidate_models` that include every hull vertex, or ``None``.

        A member's Jacobian at ``z`` is its polynomial's at the projection ``z_c`` on the
        box. Up to degree 2 that is affine in ``z_c``, so the hull of a member's models is
        the image of the hull of the ``z_c``: its vertices are among the images of those
        points' hull vertices (found once, in the ``n_x + n_u`` dimensions of ``z``).

        ``None`` (search every model) when the ``z`` hull's selection is not complete
        (``hull_selection``: not enumerated, or without its directions of noise), and from
        degree 3. A member's Jacobians then lie on a curved
        surface, where nearly every point is a vertex of that member's own hull and
        Qhull takes seconds per member (8 to 28 s each at 2,500 transitions of the paper's
        example); most of them are inside the union's hull, which Qhull finds directly in
        0.3 s (1.5 s at 20,000 transitions).
        """
        if self.fitted.library.degree > 2:
            return None
        Z = np.concatenate([np.atleast_2d(X), np.atleast_2d(U)], axis=1)
        n = Z.shape[0]
        base, exact = hull_selection(np.clip(Z, self.fitted.z_low, self.fitted.z_high))
        if not exact:  # the z hull was not enumerated, or without its directions of noise
            return None
        return np.concatenate([index * n + base for index in range(self.n_members)])

    @property
    def n_members(self):
        """Return ``M``: the nominal fit and the refits."""
        return len(self.members)


def learn_model(X, U, X_next, Q, R, V, degrees=DEFAULT_DEGREES, refits=DEFAULT_REFITS,
                folds=DEFAULT_FOLDS, seed=0):
    """
    Learn a :class:`LearnedModel` from transitions: model selection, fit, uncertainty.

    The degree with the smallest ``folds``-fold cross-validation error (the held-out mean
    squared one-step error, :func:`select_degree`) is fitted on all transitions; ``refits``
    bootstrap refits of that degree are its uncertainty.

    Returns
    -------
    LearnedModel
        Its ``report``: ``method``, ``degree``, ``cv_mse`` per degree tried,
        ``validation_rmse`` (the root of the chosen degree's held-out error, per state
        component averaged), ``residual_covariance`` (``W``), ``n_transitions``,
        ``n_features``, ``refits``, ``W`` (:data:`LEARNED_W_STATEMENT`) and ``elapsed_s``.

    Raises
    ------
    ValueError
        Bad transitions, too few for any degree (the number needed), rank-deficient data.

    """
    started = time.perf_counter()
    X, U, X_next = _checked_transitions(X, U, X_next)
    degree, errors = select_degree(X, U, X_next, degrees, folds, seed)
    nominal = fit_transitions(X, U, X_next, degree)
    # Every member is extended beyond the same box: that of all the data.
    members = [nominal] + [replace(fit, z_low=nominal.z_low, z_high=nominal.z_high)
                           for fit in bootstrap_fits(X, U, X_next, degree, refits, seed + 1)]
    report = {'method': 'least squares on the monomials of (x, u) up to the degree chosen by '
                        '%d-fold cross-validation; %d bootstrap refits' % (folds, refits),
              'degree': int(degree), 'cv_mse': {str(d): float(e) for d, e in errors.items()},
              'validation_rmse': float(np.sqrt(errors[degree])),
              'residual_covariance': nominal.residual_covariance.tolist(),
              'n_transitions': int(nominal.n_transitions),
              'n_features': int(nominal.library.size), 'refits': int(refits),
              'folds': int(folds),
              'W': LEARNED_W_STATEMENT, 'elapsed_s': time.perf_counter() - started}
    return LearnedModel(members, Q, R, V, report)


def certainty_equivalence_gain(X, U, X_next, Q, R):
    """
    Return the naive baseline: the Riccati gain of one global linear least-squares model.

    Fits ``x+ = A x + B u + c`` (degree 1) and returns ``(K, A, B)`` with
    ``K = -(R + B'PB)^-1 B'PA`` from ``scipy.linalg.solve_discrete_are`` (``u = K x``).

    Raises
    ------
    ValueError
        The fit fails (see :func:`fit_transitions`) or the fitted pair is not stabilisable.

    """
    model = fit_transitions(X, U, X_next, degree=1)
    A, B = model.jacobians(np.zeros((1, model.n_x)), np.zeros((1, model.n_u)))
    A, B = A[0], B[0]
    try:
        K = riccati_gain(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as error:
        raise ValueError('certainty equivalence: the fitted (A, B) has no stabilising '
                         'Riccati solution (%s)' % error) from None
    return K, A, B


def riccati_gain(A, B, Q, R):
    """
    Return the LQR gain ``K = -(R + B'PB)^-1 B'PA`` of ``(A, B)`` (``u = K x``).

    ``P`` from ``scipy.linalg.solve_discrete_are``, whose errors (no stabilising solution)
    pass through.
    """
    Q = np.asarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


# How much heavier than the model's own R the cautious gain weighs the input.
CAUTIOUS_INPUT_SCALE = 100.0


def cautious_input_scale(model):
    """Return the factor on ``R`` of ``model``'s cautious gain: its own, else the default."""
    scale = getattr(model, 'cautious_input_scale', None)
    return CAUTIOUS_INPUT_SCALE if scale is None else float(scale)


def origin_riccati_gain(model, input_scale=1.0):
    """
    Return the Riccati gain of ``model``'s linearisation at ``x = 0, u = 0`` (``u = K x``).

    :func:`riccati_gain` of the model's own Jacobians at its operating point (for a MuJoCo
    model, ``mjd_transitionFD`` at its keyframe) with the weights ``Q`` and
    ``input_scale * R``.

    Raises
    ------
    ValueError
        The linearisation has no stabilising Riccati solution.

    """
    A, B = model.jacobians(np.zeros((1, model.n_x)), np.zeros((1, model.n_u)))
    try:
        return riccati_gain(A[0], B[0], model.Q, input_scale * np.asarray(model.R, dtype=float))
    except (ValueError, np.linalg.LinAlgError) as error:
        raise ValueError('the linearisation of %r at its operating point has no stabilising '
                         'Riccati solution (%s)' % (model.name, error)) from None


def cautious_gain(model, input_scale=None):
    """
    Return a cautious stabilising gain of ``model``: LQR at its operating point, ``R`` heavy.

    The gain a user could find with no designer: :func:`origin_riccati_gain` with the
    input weighted ``input_scale`` times. A heavy ``R`` gives a low, slow gain that still
    stabilises the linearisation: a start for the redesign, not a good gain. Stabilises the
    plant only where the linearisation holds. ``input_scale`` defaults to
    :func:`cautious_input_scale` (a model may state its own: the heaviest ``R`` whose gain
    kept its closed loop within its failure set).

    Raises
    ------
    ValueError
        The linearisation has no stabilising Riccati solution.

    """
    try:
        return origin_riccati_gain(model, cautious_input_scale(model) if input_scale is None
                                   else input_scale)
    except ValueError as error:
        raise ValueError('cautious gain: %s' % error) from None
