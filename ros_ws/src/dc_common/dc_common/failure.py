r"""
The failure set: when a closed loop's state counts as failed (numpy only).

One definition for every part of the project that judges a state: the plant (its
``divergence_bound`` and ``state_limits``, then ``on_divergence``), the closed-loop
simulation behind the Monte Carlo protocol, ``iterate``, the yardstick and the acceptance
test's rollouts and validation, and the controller's supervisor. A state ``x`` (the model's
state: the deviation from the operating point) has **failed** when

.. math::

    x \notin \mathbb{R}^{n_x} \quad\text{or}\quad \|x\|_\infty \ge b
    \quad\text{or}\quad \exists i:\ |x_i| > \ell_i,

with ``b`` the divergence bound (a state that runs away) and ``l`` the per-state limits (a
physical failure well before that: a pole's angle past where it can be caught, a cart at
the end of its track; ``inf`` where a state has none). Without limits this is the
divergence test the project always used, ``|x|_inf >= b``.
"""

import math

from dc_common.validation import NamedValueError
import numpy as np

# The divergence bound the project's experiments and the plant's parameter default to.
DEFAULT_DIVERGENCE_BOUND = 100.0


def check_state_limits(name, limits, n_x):
    """
    Return per-state limits as an ``(n_x,)`` float array, or ``None`` for none at all.

    ``limits`` is ``None``, an empty sequence (no limits), or ``n_x`` positive numbers
    (``inf`` where a state has no limit).

    Raises
    ------
    NamedValueError
        Wrong length, or a value that is not a positive number; ``name`` is the argument.

    """
    if limits is None:
        return None
    try:
        array = np.array(limits, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise NamedValueError(name, 'expected %d positive numbers (inf: no limit) but found '
                              '%r' % (n_x, limits)) from None
    if array.size == 0:
        return None
    if array.size != n_x or not np.all(array > 0):  # NaN fails ``> 0`` too
        raise NamedValueError(name, 'expected %d positive numbers (inf: no limit) but found %s'
                              % (n_x, array.tolist()))
    return None if np.all(np.isinf(array)) else array


class FailureSet:
    """
    The states that count as failed: non-finite, ``|x|_inf >= bound``, or past a limit.

    Parameters
    ----------
    bound : float
        The divergence bound ``b`` (positive; ``inf``: only non-finite states diverge).
    state_limits : array_like, shape (n_x,), optional
        The per-state limits ``l`` (positive, ``inf`` where none); ``None`` or empty for none.
    n_x : int, optional
        The state's size, required with ``state_limits``.

    Attributes
    ----------
    bound : float
    state_limits : ndarray, shape (n_x,), or None
        ``None`` when no state has a finite limit.

    """

    def __init__(self, bound=DEFAULT_DIVERGENCE_BOUND, state_limits=None, n_x=None):
        bound = float(bound)
        if not bound > 0:
            raise NamedValueError('bound', 'expected a positive number (inf: none) but found '
                                  '%r' % bound)
        self.bound = bound
        if state_limits is not None and n_x is None:
            n_x = np.size(state_limits)
        self.state_limits = check_state_limits('state_limits', state_limits, n_x)

    @classmethod
    def of_model(cls, model, bound=DEFAULT_DIVERGENCE_BOUND):
        """Return the failure set of ``model``: ``bound`` and the model's own limits."""
        return cls(bound, getattr(model, 'state_limits', None), model.n_x)

    @property
    def limited(self):
        """Whether some state has a finite limit."""
        return self.state_limits is not None

    def failed(self, X):
        """
        Return whether each state of ``X`` (last axis: the state) has failed.

        Parameters
        ----------
        X : array_like, shape (..., n_x)
            States, one per row of the last axis.

        Returns
        -------
        ndarray of bool, shape ``X.shape[:-1]``

        """
        X = np.asarray(X, dtype=float)
        with np.errstate(invalid='ignore'):
            magnitude = np.abs(X)
            failed = ~np.all(np.isfinite(X), axis=-1) | (np.max(magnitude, axis=-1) >= self.bound)
            if self.state_limits is not None:
                failed |= np.any(magnitude > self.state_limits, axis=-1)
        return failed

    def fraction(self, X):
        r"""
        Return how far each state of ``X`` is towards failure: 1 on the set's boundary.

        .. math::

            \phi(x) = \max\Big(\frac{\|x\|_\infty}{b},\ \max_i \frac{|x_i|}{\ell_i}\Big),

        ``inf`` for a state with a non-finite entry. ``phi(x) >= 1`` is a failure (past a
        limit: ``> 1``). Without limits, ``phi(x) = |x|_inf / b``.
        """
        X = np.asarray(X, dtype=float)
        with np.errstate(invalid='ignore', divide='ignore'):
            magnitude = np.abs(X)
            phi = np.max(magnitude, axis=-1) / self.bound
            if self.state_limits is not None:
                phi = np.maximum(phi, np.max(magnitude / self.state_limits, axis=-1))
        finite = np.all(np.isfinite(X), axis=-1)
        return np.where(finite, phi, np.inf)

    def failed_finite(self, X):
        """
        Return whether each *finite* state of ``X`` reached the bound or a limit.

        A non-finite state (or one with a non-finite entry) does not count here: the
        authors' Monte Carlo test, which checks only the finite states of a run.
        """
        X = np.asarray(X, dtype=float)
        finite = np.all(np.isfinite(X), axis=-1)
        return finite & self.failed(np.where(finite[..., None], X, 0.0))

    def reason(self, x):
        """
        Return why the state ``x`` failed, as a sentence, or ``None`` when it did not.

        The first reason that holds: a non-finite entry, the bound, then the first state
        past its limit (numbered from 1, as in the docs).
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        if not np.all(np.isfinite(x)):
            return 'a state entry is not finite'
        size = float(np.max(np.abs(x))) if x.size else 0.0
        if size >= self.bound:
            return '|x|_inf = %.6g reached the divergence bound %g' % (size, self.bound)
        if self.state_limits is not None:
            over = np.flatnonzero(np.abs(x) > self.state_limits)
            if over.size:
                i = int(over[0])
                return '|x_%d| = %.6g passed its limit %g' % (
                    i + 1, abs(x[i]), self.state_limits[i])
        return None

    def limits_list(self):
        """Return the limits as a list of floats (``inf`` where none), ``[]`` for none."""
        return [] if self.state_limits is None else [float(v) for v in self.state_limits]

    def describe(self):
        """Return the set as a short text, e.g. ``|x|_inf >= 100 or |x_i| > [1, 0.5, inf]``."""
        text = '|x|_inf >= %g' % self.bound
        if self.state_limits is not None:
            text += ' or |x_i| > [%s]' % ', '.join(
                'inf' if math.isinf(v) else '%g' % v for v in self.state_limits)
        return text

    def __repr__(self):
        return 'FailureSet(bound=%r, state_limits=%r)' % (self.bound, self.limits_list())

    def __eq__(self, other):
        return (isinstance(other, FailureSet) and self.bound == other.bound
                and self.limits_list() == other.limits_list())

    def __hash__(self):
        return hash((self.bound, tuple(self.limits_list())))


def as_failure_set(model, bound):
    """
    Return ``bound`` as a :class:`FailureSet` for ``model``.

    A :class:`FailureSet` is returned as given; a number is the divergence bound, with the
    model's own ``state_limits`` (none when it has none).
    """
    if isinstance(bound, FailureSet):
        return bound
    return FailureSet.of_model(model, bound)
