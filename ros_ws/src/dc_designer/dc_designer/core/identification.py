r"""
Models learned from transitions ``(x_k, u_k, x_{k+1})``: a polynomial library, least squares.

The data-driven case of the paper (Remark 1, case 2): no equation of the plant is known, only
recorded transitions. With ``z = [x; u]`` and the monomials :math:`\phi(z)` of total degree at
most ``d`` (the constant included), the model is

.. math::

    x_{k+1} \approx \Theta' \phi(z_k), \qquad
    \hat\Theta = \arg\min_\Theta \sum_k \lVert x_{k+1} - \Theta'\phi(z_k) \rVert^2
    + \lambda \lVert \Theta \rVert_F^2,

solved by ``numpy.linalg.lstsq`` on the stacked features (``lambda = 0``) or its ridge form.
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

from dataclasses import dataclass
import itertools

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

    def features(self, Z):
        """Return ``phi(z)`` for each row of ``Z (N, n_z)``: shape ``(N, F)``."""
        Z = np.asarray(Z, dtype=float)
        return np.prod(Z[:, None, :] ** self.exponents[None, :, :], axis=2)

    def gradients(self, Z):
        """Return ``d phi / d z`` at each row of ``Z``: shape ``(N, F, n_z)``."""
        Z = np.asarray(Z, dtype=float)
        n_z = Z.shape[1]
        out = np.zeros((Z.shape[0], self.size, n_z))
        for k in range(n_z):
            lowered = self.exponents.copy()
            factor = lowered[:, k].astype(float)
            lowered[:, k] = np.maximum(lowered[:, k] - 1, 0)
            out[:, :, k] = factor[None, :] * np.prod(Z[:, None, :] ** lowered[None, :, :],
                                                     axis=2)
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

    """

    library: PolynomialLibrary
    coefficients: np.ndarray
    residual_covariance: np.ndarray
    n_transitions: int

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
        J = np.einsum('fi,nfk->nik', self.coefficients, self.library.gradients(Z))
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
    n, size = X.shape[0], library.size
    if n <= size:
        raise ValueError('transitions: a degree-%d model of %d states and %d inputs has %d '
                         'coefficients per state; at least %d transitions are needed but '
                         'found %d' % (degree, X.shape[1], U.shape[1], size, size + 1, n))
    Phi = library.features(np.concatenate([X, U], axis=1))
    if ridge < 0 or not np.isfinite(ridge):
        raise ValueError('ridge: expected a finite number >= 0 but found %r' % (ridge,))
    if ridge == 0:
        Theta, _, rank, _ = np.linalg.lstsq(Phi, X_next, rcond=None)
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
                       residual_covariance=0.5 * (covariance + covariance.T), n_transitions=n)


def cross_validation_error(X, U, X_next, degree, folds=5, seed=0):
    """Return the held-out mean squared one-step error of ``degree`` over ``folds`` folds."""
    X, U, X_next = _checked_transitions(X, U, X_next)
    order = np.random.default_rng(seed).permutation(X.shape[0])
    errors = []
    for held in np.array_split(order, folds):
        train = np.setdiff1d(order, held, assume_unique=True)
        model = fit_transitions(X[train], U[train], X_next[train], degree)
        errors.append(np.mean((X_next[held] - model.predict(X[held], U[held])) ** 2))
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
        No degree could be fitted (the reasons of each).

    """
    errors, reasons = {}, []
    for degree in degrees:
        try:
            errors[int(degree)] = cross_validation_error(X, U, X_next, degree, folds, seed)
        except ValueError as error:
            reasons.append('degree %d: %s' % (degree, error))
    if not errors:
        raise ValueError('; '.join(reasons))
    return min(errors, key=errors.get), errors


def bootstrap_jacobians(X, U, X_next, degree, at_X, at_U, refits=20, seed=0):
    """
    Return the Jacobians of ``refits`` bootstrap refits at ``(at_X, at_U)``.

    Each refit draws ``N`` transitions with replacement; a draw whose features are rank
    deficient is drawn again (at most ``10 refits`` draws in all).

    Returns
    -------
    A : ndarray, shape (refits * M, n_x, n_x)
    B : ndarray, shape (refits * M, n_x, n_u)

    """
    X, U, X_next = _checked_transitions(X, U, X_next)
    rng = np.random.default_rng(seed)
    A_parts, B_parts, draws = [], [], 0
    while len(A_parts) < refits:
        draws += 1
        if draws > 10 * refits:
            raise ValueError('bootstrap: only %d of %d refits were identifiable in %d draws'
                             % (len(A_parts), refits, draws - 1))
        rows = rng.integers(0, X.shape[0], X.shape[0])
        try:
            model = fit_transitions(X[rows], U[rows], X_next[rows], degree)
        except ValueError:
            continue
        A, B = model.jacobians(at_X, at_U)
        A_parts.append(A)
        B_parts.append(B)
    return np.concatenate(A_parts), np.concatenate(B_parts)


class LearnedModel(PlantModel):
    """
    A :class:`FittedModel` as a plant model: its map, its Jacobians, its residual noise.

    Parameters
    ----------
    fitted : FittedModel
        The fit.
    Q, R, V : array_like
        The design weights (the data carry no cost: they are the user's).

    """

    name = 'learned'

    def __init__(self, fitted, Q, R, V):
        self.fitted = fitted
        self.n_x, self.n_u = fitted.n_x, fitted.n_u
        self.Q = np.asarray(Q, dtype=float).reshape(self.n_x, self.n_x)
        self.R = np.asarray(R, dtype=float).reshape(self.n_u, self.n_u)
        self.V = np.asarray(V, dtype=float).reshape(self.n_u, self.n_u)
        self.W = fitted.residual_covariance.copy()

    def drift(self, x, u):
        """Return the fitted successor of ``x`` under ``u`` (any leading axes)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        lead = x.shape[:-1]
        out = self.fitted.predict(x.reshape(-1, self.n_x), u.reshape(-1, self.n_u))
        return out.reshape(lead + (self.n_x,))

    def jacobians(self, x, u):
        """Return the fitted ``(A, B)`` at ``(x, u)`` (any leading axes)."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        lead = x.shape[:-1]
        A, B = self.fitted.jacobians(x.reshape(-1, self.n_x), u.reshape(-1, self.n_u))
        return (A.reshape(lead + (self.n_x, self.n_x)),
                B.reshape(lead + (self.n_x, self.n_u)))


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
    Q = np.asarray(Q, dtype=float)
    R = np.asarray(R, dtype=float)
    try:
        P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as error:
        raise ValueError('certainty equivalence: the fitted (A, B) has no stabilising '
                         'Riccati solution (%s)' % error) from None
    K = -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K, A, B
