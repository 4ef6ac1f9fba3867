"""
Gain logic of the controller: checking, holding and applying ``u = K x + u_bar + v``.

Pure module (numpy only, no rclpy): the controller node converts messages and parameters to
plain Python / numpy values once and calls these functions, so every rule below is
unit-tested without spinning.

``K`` has shape ``(n_u, n_x)``; flat forms are row-major. Its message layout on
``/dc/gain`` is :mod:`dc_common.gain_wire`; :func:`policy_from_multiarray` reads a message's
fields with it and then applies the controller's own rules (finite, within ``gain_bound``).
A policy is the gain and its offset ``u_bar`` (zero for a linear policy: the two-stage
extension's affine policies carry one, ``dc_designer.core.affine``).
"""

from collections import namedtuple
import math
import threading

from dc_common.gain_wire import GainError, policy_from_fields
from dc_common.validation import check_bound, check_psd, psd_factor
import numpy as np

SOURCES = ('initial', 'parameter', 'topic', 'supervisor')


class StateError(ValueError):
    """A state vector is refused (wrong size, NaN/Inf, or absurd magnitude)."""


def _check_size(name, value):
    """Return ``value`` as an int >= 1 or raise ``ValueError`` naming ``name``."""
    if isinstance(value, bool) or int(value) != value or value < 1:
        raise ValueError('%s: expected an integer >= 1 but found %r' % (name, value))
    return int(value)


def validate_gain(K, n_x, n_u, gain_bound=math.inf):
    """
    Return the gain ``K`` as a read-only ``(n_u, n_x)`` float array, or refuse it.

    Parameters
    ----------
    K : array_like
        Flat row-major sequence of ``n_u*n_x`` values (the form of the ``K`` parameter), or
        a 2-D array of shape ``(n_u, n_x)``.
    n_x, n_u : int
        State and input dimensions of the controller.
    gain_bound : float
        Largest admissible ``|K_ij|``; a larger entry is refused, as it is far more likely
        a bug (or a solver's garbage iterate) than a gain worth applying.

    Returns
    -------
    numpy.ndarray
        A fresh copy, ``writeable=False``, so it can be shared between threads.

    Raises
    ------
    GainError
        Non-numeric, wrong size or shape, non-finite entry, or ``|K_ij| > gain_bound``.

    """
    n_x = _check_size('n_x', n_x)
    n_u = _check_size('n_u', n_u)
    try:
        array = np.array(K, dtype=float)
    except (TypeError, ValueError) as error:
        raise GainError('gain: expected numbers (%s)' % error) from None
    if array.ndim <= 1:
        flat = array.reshape(-1)
        if flat.size != n_u * n_x:
            raise GainError(
                'gain: expected n_u*n_x = %d*%d = %d row-major values but found %d'
                % (n_u, n_x, n_u * n_x, flat.size))
        array = flat.reshape(n_u, n_x)
    elif array.shape != (n_u, n_x):
        raise GainError('gain: expected shape (n_u, n_x) = (%d, %d) but found %s'
                        % (n_u, n_x, array.shape))
    bad = np.argwhere(~np.isfinite(array))
    if bad.size:
        raise GainError('gain: expected finite entries but found NaN/Inf at (row, col) %s'
                        % [tuple(int(i) for i in index) for index in bad])
    largest = float(np.max(np.abs(array)))
    if largest > gain_bound:
        row, col = np.unravel_index(int(np.argmax(np.abs(array))), array.shape)
        raise GainError('gain: |K[%d, %d]| = %.6g exceeds gain_bound %.6g'
                        % (row, col, largest, gain_bound))
    array = array.copy()
    array.setflags(write=False)
    return array


def validate_offset(offset, n_u, gain_bound=math.inf):
    """
    Return an affine policy's ``u_bar`` as a read-only ``(n_u,)`` array (``None``: zeros).

    Raises
    ------
    GainError
        Wrong size, a non-finite entry, or ``|u_bar_i| > gain_bound``.

    """
    if offset is None:
        array = np.zeros(n_u)
    else:
        try:
            array = np.array(offset, dtype=float).reshape(-1)
        except (TypeError, ValueError) as error:
            raise GainError('offset: expected numbers (%s)' % error) from None
    if array.shape != (n_u,):
        raise GainError('offset: expected n_u = %d values but found %d' % (n_u, array.size))
    if not np.all(np.isfinite(array)):
        raise GainError('offset: expected finite entries but found %s' % array.tolist())
    if array.size and float(np.max(np.abs(array))) > gain_bound:
        raise GainError('offset: max |u_bar_i| = %.6g exceeds gain_bound %.6g'
                        % (float(np.max(np.abs(array))), gain_bound))
    array.setflags(write=False)
    return array


def policy_from_multiarray(data, dims, data_offset, n_x, n_u, gain_bound=math.inf):
    """
    Turn the content of a ``Float64MultiArray`` into ``(K, u_bar)``, or refuse it.

    The layout (linear or affine) is checked by :func:`dc_common.gain_wire.
    policy_from_fields` (each check with its own message), then the entries by
    :func:`validate_gain` and :func:`validate_offset` (``u_bar`` zeros for a linear layout).

    Raises
    ------
    GainError
        A wrong layout, a non-finite entry or an entry above ``gain_bound``.

    """
    n_x = _check_size('n_x', n_x)
    n_u = _check_size('n_u', n_u)
    K, offset = policy_from_fields(data, dims, data_offset, n_x, n_u)
    return (validate_gain(K, n_x, n_u, gain_bound),
            validate_offset(offset, n_u, gain_bound))


GainRecord = namedtuple('GainRecord', ['gain', 'version', 'source', 'offset'])
GainRecord.__doc__ = """The policy in force: read-only ``gain`` array, ``version``, ``source``
and read-only ``offset`` ``u_bar`` (zeros for a linear policy)."""


class GainState:
    """
    The gain in force, its version and source, and the count of refused gains.

    Readers take :attr:`current` (one :class:`GainRecord`, never modified) without a lock, so
    the gain and its version always belong together. Writers go through :meth:`offer`: it
    validates the candidate and, under a ``threading.Lock``, swaps in a new record by a
    single reference assignment.

    Parameters
    ----------
    initial_gain : array_like
        Gain of version 0 (source ``'initial'``).
    n_x, n_u : int
        Sizes every gain is checked against.
    gain_bound : float
        Largest admissible ``|K_ij|``.

    Raises
    ------
    GainError
        The initial gain is refused (this is not counted as a refused gain).
    ValueError
        Bad sizes or ``gain_bound``.

    """

    def __init__(self, initial_gain, n_x, n_u, gain_bound):
        self.n_x = _check_size('n_x', n_x)
        self.n_u = _check_size('n_u', n_u)
        self._gain_bound = check_bound('gain_bound', gain_bound)
        self._lock = threading.Lock()
        self._current = GainRecord(
            validate_gain(initial_gain, self.n_x, self.n_u, self._gain_bound), 0, 'initial',
            validate_offset(None, self.n_u))
        self._refused = 0
        self._last_refusal = ''

    @property
    def current(self):
        """:class:`GainRecord` in force (consistent gain, version and source)."""
        return self._current

    @property
    def gain(self):
        """Read-only ``(n_u, n_x)`` gain in force."""
        return self._current.gain

    @property
    def offset(self):
        """Read-only ``(n_u,)`` offset ``u_bar`` in force (zeros: a linear policy)."""
        return self._current.offset

    @property
    def version(self):
        """Version of the gain in force: 0 for the initial gain, +1 per accepted gain."""
        return self._current.version

    @property
    def source(self):
        """Where the gain in force came from: ``'initial'``, ``'parameter'`` or ``'topic'``."""
        return self._current.source

    @property
    def gain_bound(self):
        """Largest admissible ``|K_ij|``."""
        return self._gain_bound

    @property
    def refused_count(self):
        """Return how many gains were refused (from any source)."""
        return self._refused

    @property
    def last_refusal(self):
        """Reason of the last refused gain, ``''`` if none was refused."""
        return self._last_refusal

    def refuse(self, reason):
        """
        Count a gain refused before it reached :meth:`offer`, and return ``(False, reason)``.

        The node uses this for a parameter set refused as a whole (e.g. ``K`` set together
        with a bad ``gain_bound``), so that every refused gain is counted in one place.
        """
        with self._lock:
            self._refused += 1
            self._last_refusal = str(reason)
        return False, str(reason)

    def offer(self, K, source, gain_bound=None, offset=None):
        """
        Validate ``K`` (and ``offset``) and, if they pass, make them the policy in force.

        Parameters
        ----------
        K : array_like
            Flat row-major or ``(n_u, n_x)`` gain.
        source : str
            ``'parameter'`` or ``'topic'`` (recorded with the gain).
        gain_bound : float, optional
            New bound, checked and applied together with ``K`` (for a parameter set that
            changes both at once); default: keep the current bound.
        offset : array_like, optional
            The policy's ``u_bar`` (``n_u`` values, within ``gain_bound``); ``None``: a
            linear policy (zeros).

        Returns
        -------
        accepted : bool
        reason : str
            ``''`` when accepted, otherwise the reason (also kept as :attr:`last_refusal`).

        """
        if source not in SOURCES:
            raise ValueError('source: expected one of %s but found %r' % (SOURCES, source))
        try:
            bound = self._gain_bound if gain_bound is None else check_bound(
                'gain_bound', gain_bound)
            gain = validate_gain(K, self.n_x, self.n_u, bound)
            offset = validate_offset(offset, self.n_u, bound)
        except ValueError as error:
            return self.refuse(error)
        with self._lock:
            self._gain_bound = bound
            self._current = GainRecord(gain, self._current.version + 1, source, offset)
        return True, ''

    def offer_multiarray(self, data, dims, data_offset, source='topic'):
        """
        Offer the content of a ``Float64MultiArray``, as :meth:`offer` does for ``K``.

        The layout is checked by :func:`policy_from_multiarray` (a linear or an affine
        policy); a layout error is counted as a refused gain too.
        """
        try:
            gain, offset = policy_from_multiarray(data, dims, data_offset, self.n_x, self.n_u,
                                                  self._gain_bound)
        except GainError as error:
            return self.refuse(error)
        return self.offer(gain, source, offset=offset)

    def set_gain_bound(self, gain_bound):
        """
        Change ``gain_bound``; refused (``ValueError``) if the gain in force exceeds it.

        Refusing keeps the invariant that the gain in force always satisfies the bound.
        """
        bound = check_bound('gain_bound', gain_bound)
        with self._lock:
            largest = float(max(np.max(np.abs(self._current.gain)),
                                np.max(np.abs(self._current.offset), initial=0.0)))
            if largest > bound:
                raise ValueError('gain_bound: the gain in force has max |K_ij| = %.6g > %.6g'
                                 % (largest, bound))
            self._gain_bound = bound


def check_state(x, n_x, state_bound=1e6):
    """
    Return the state ``x`` as a float vector of length ``n_x``, or refuse it.

    Parameters
    ----------
    x : array_like
        ``JointState.position`` of a ``/dc/state`` message.
    n_x : int
        Expected length.
    state_bound : float
        Largest credible ``|x_i|`` (parameter ``state_bound``, default 1e6). It is far above
        any state a working loop visits (the plant's own divergence bound is 100); a
        larger value means a broken or diverged plant, and answering it with ``K x`` would
        only feed an absurd input back.

    Raises
    ------
    StateError
        Wrong length, NaN/Inf entry, or ``|x_i| > state_bound``.

    """
    try:
        state = np.array(x, dtype=float).reshape(-1)
    except (TypeError, ValueError) as error:
        raise StateError('state: expected numbers (%s)' % error) from None
    if state.size != n_x:
        raise StateError('state: expected n_x = %d values but found %d' % (n_x, state.size))
    bad = np.flatnonzero(~np.isfinite(state))
    if bad.size:
        raise StateError('state: expected finite values but found NaN/Inf at index %s'
                         % bad.tolist())
    largest = float(np.max(np.abs(state)))
    if largest > state_bound:
        raise StateError('state: max |x_i| = %.6g exceeds state_bound %.6g'
                         % (largest, state_bound))
    return state


def control_input(K, x, v=None, offset=None):
    """
    Return ``u = K x + u_bar + v`` (``v`` and the offset ``u_bar`` default to zero).

    Parameters
    ----------
    K : numpy.ndarray
        ``(n_u, n_x)`` gain.
    x : numpy.ndarray
        ``(n_x,)`` state.
    v : numpy.ndarray, optional
        ``(n_u,)`` exploration noise.
    offset : numpy.ndarray, optional
        ``(n_u,)`` constant input ``u_bar`` of an affine policy.

    """
    u = np.asarray(K, dtype=float) @ np.asarray(x, dtype=float)
    if offset is not None:
        u = u + np.asarray(offset, dtype=float)
    return u if v is None else u + np.asarray(v, dtype=float)


def parse_covariance(V, n_u):
    """
    Return the exploration covariance ``V`` as a PSD ``(n_u, n_u)`` matrix.

    Parameters
    ----------
    V : array_like
        Flat row-major ``n_u*n_u`` values, or ``n_u`` diagonal values (parameter ``V``).
    n_u : int
        Input dimension.

    Raises
    ------
    ValueError
        Wrong number of values, non-finite, non-symmetric, or not PSD.

    """
    flat = np.array(V, dtype=float).reshape(-1)
    if flat.size not in (n_u, n_u * n_u):
        raise ValueError('V: expected n_u = %d diagonal values or n_u*n_u = %d row-major '
                         'values but found %d' % (n_u, n_u * n_u, flat.size))
    return check_psd('V', flat, n_u)


class ExplorationNoise:
    """
    Exploration noise ``v ~ N(0, V)`` drawn from ``np.random.default_rng(seed)``.

    ``V`` may be singular (e.g. zero: no exploration); the factor ``F`` with ``F F' = V``
    comes from the eigendecomposition, so no Cholesky of a PSD matrix is needed.

    Parameters
    ----------
    V : array_like
        Covariance, in any form :func:`parse_covariance` accepts.
    n_u : int
        Input dimension.
    seed : int, optional
        Seed of the generator (recorded as :attr:`seed`).

    """

    def __init__(self, V, n_u, seed=None):
        self.n_u = _check_size('n_u', n_u)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.set_covariance(V)

    def set_covariance(self, V):
        """Replace ``V`` (the generator's stream continues)."""
        covariance = parse_covariance(V, self.n_u)
        self.covariance = covariance
        self._factor = psd_factor(covariance)

    def sample(self, count=None):
        """Return one draw ``(n_u,)``, or ``count`` draws ``(count, n_u)``."""
        shape = (self.n_u,) if count is None else (count, self.n_u)
        return self.rng.standard_normal(shape) @ self._factor.T
