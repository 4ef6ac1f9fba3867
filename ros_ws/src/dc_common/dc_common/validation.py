"""
Argument checking and small matrix helpers shared by the dc-control packages (numpy only).

One place converts user input to float arrays and says, naming the argument (a
:class:`NamedValueError`), what was expected and what was found (in the style of
python-control's ``_check_shape``), and one place factors covariance matrices.
"""

import numbers

import numpy as np


class NamedValueError(ValueError):
    """
    A value is refused: ``parameter`` names it, ``expectation`` says what was expected.

    The message is ``'parameter: expectation'``; a caller that maps the name (a node's
    parameter for a model's argument, say) reads ``parameter`` instead of the text.
    """

    def __init__(self, parameter, expectation):
        super().__init__('%s: %s' % (parameter, expectation))
        self.parameter = parameter
        self.expectation = expectation


class DimensionError(NamedValueError):
    """An argument has the wrong shape."""


def as_matrix(name, value, rows=None, cols=None):
    """
    Return ``value`` as a finite 2-D float array, checking its shape.

    Parameters
    ----------
    name : str
        Argument name used in the error message.
    value : array_like
        Scalars become ``(1, 1)``; 1-D arrays become one column when ``rows`` is given and
        matches, otherwise one row.
    rows, cols : int, optional
        Expected sizes.

    Raises
    ------
    DimensionError
        Wrong shape.
    NamedValueError
        Not numeric, or non-finite entries.

    """
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise NamedValueError(name, 'expected a numeric matrix (%s)' % error) from None
    if array.ndim == 0:
        array = array.reshape(1, 1)
    elif array.ndim == 1:
        array = array.reshape(-1, 1) if rows is not None and array.size == rows and \
            (cols is None or cols == 1) else array.reshape(1, -1)
    if array.ndim != 2:
        raise DimensionError(name, 'expected a 2-D matrix but found %d dimensions'
                             % array.ndim)
    expected = (rows if rows is not None else array.shape[0],
                cols if cols is not None else array.shape[1])
    if array.shape != expected:
        raise DimensionError(name, 'expected shape %s but found %s' % (expected, array.shape))
    if not np.all(np.isfinite(array)):
        raise NamedValueError(name, 'expected finite values but found NaN or Inf')
    return array


def as_vector(name, value, size=None):
    """Return ``value`` as a finite 1-D float array of length ``size`` (if given)."""
    try:
        array = np.array(value, dtype=float).reshape(-1)
    except (TypeError, ValueError) as error:
        raise NamedValueError(name, 'expected a numeric vector (%s)' % error) from None
    if size is not None and array.size != size:
        raise DimensionError(name, 'expected %d values but found %d' % (size, array.size))
    if not np.all(np.isfinite(array)):
        raise NamedValueError(name, 'expected finite values but found NaN or Inf')
    return array


def check_psd(name, value, size, strict=False, sym_tol=1e-9):
    """
    Return ``value`` as a symmetric ``(size, size)`` matrix that is PSD (or PD).

    Parameters
    ----------
    name : str
        Argument name for messages.
    value : array_like
        Matrix, scalar (for ``size == 1``), or flat row-major list of ``size**2`` values;
        a flat list of ``size`` values is read as a diagonal.
    size : int
        Expected dimension.
    strict : bool
        Require positive definite instead of positive semidefinite.
    sym_tol : float
        Relative tolerance on ``|M - M'|`` before the matrix is called non-symmetric.

    """
    array = np.array(value, dtype=float)
    if array.ndim <= 1:
        flat = array.reshape(-1)
        if flat.size == size * size:
            array = flat.reshape(size, size)
        elif flat.size == size:
            array = np.diag(flat)
    matrix = as_matrix(name, array, size, size)
    scale = max(1.0, float(np.max(np.abs(matrix))))
    if np.max(np.abs(matrix - matrix.T)) > sym_tol * scale:
        raise NamedValueError(name, 'expected a symmetric matrix')
    matrix = 0.5 * (matrix + matrix.T)
    smallest = float(np.min(np.linalg.eigvalsh(matrix)))
    if strict and smallest <= 1e-12 * scale:
        raise NamedValueError(name, 'expected a positive definite matrix but the smallest '
                              'eigenvalue is %.3g' % smallest)
    if not strict and smallest < -1e-12 * scale:
        raise NamedValueError(name, 'expected a positive semidefinite matrix but the '
                              'smallest eigenvalue is %.3g' % smallest)
    return matrix


def check_bound(name, value):
    """
    Return ``value`` as a float that is finite and > 0, else raise ``ValueError`` naming it.

    Booleans and strings are refused (a YAML ``true`` or ``'5'`` is a mistake, not a bound).
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise NamedValueError(name, 'expected a positive finite number but found %r' % (value,))
    if not (np.isfinite(value) and value > 0):
        raise NamedValueError(name, 'expected a positive finite number but found %r' % (value,))
    return float(value)


def _eigen(matrix):
    """Return the eigenvalues (clipped at 0) and eigenvectors of ``matrix``'s symmetric part."""
    matrix = np.asarray(matrix, dtype=float)
    values, vectors = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return np.clip(values, 0.0, None), vectors


def psd_factor(matrix):
    """
    Return ``F`` with ``F F' = matrix`` for a symmetric PSD, possibly singular, matrix.

    An eigen factor, ``F = E sqrt(L)`` of ``matrix = E L E'`` (not Cholesky, which fails on a
    singular covariance such as ``V = 0``). Noise ``N(0, matrix)`` is drawn as ``F z`` with
    ``z`` standard normal.
    """
    values, vectors = _eigen(matrix)
    return vectors * np.sqrt(values)


def psd_sqrt(matrix):
    """Return the symmetric square root ``S = S'``, ``S S = matrix``, of a PSD matrix."""
    values, vectors = _eigen(matrix)
    return (vectors * np.sqrt(values)) @ vectors.T


def input_limits(u_min, u_max, n_u):
    """
    Return the actuator limits ``(low, high)`` as ``(n_u,)`` arrays (``-inf``/``inf``: none).

    Parameters
    ----------
    u_min, u_max : array_like
        ``n_u`` values each, or empty for no limit on that side.
    n_u : int
        The input size.

    Raises
    ------
    NamedValueError
        Naming ``u_min`` or ``u_max``: a wrong size, NaN, or ``u_min >= u_max`` somewhere.

    """
    limits = []
    for name, value, default in (('u_min', u_min, -np.inf), ('u_max', u_max, np.inf)):
        array = np.asarray([] if value is None else value, dtype=float).reshape(-1)
        if array.size == 0:
            array = np.full(n_u, default)
        elif array.size != n_u:
            raise DimensionError(name, 'expected %d values (n_u) or none but found %d'
                                 % (n_u, array.size))
        elif np.any(np.isnan(array)):
            raise NamedValueError(name, 'expected numbers but found NaN')
        limits.append(array)
    low, high = limits
    if np.any(low >= high):
        raise NamedValueError('u_max', 'expected every entry above u_min but found u_min %s, '
                              'u_max %s' % (low.tolist(), high.tolist()))
    return low, high


def has_limits(limits):
    """Tell whether ``(low, high)`` limits anything (a finite entry)."""
    return limits is not None and bool(np.any(np.isfinite(limits[0])) or
                                       np.any(np.isfinite(limits[1])))
