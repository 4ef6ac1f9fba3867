"""
The wire format of a gain on ``/dc/gain``: one ``std_msgs/Float64MultiArray``, written once.

This module is the format as plain data (no rclpy, no message types): the fields of the
message, ``(data, dims, data_offset)`` with ``dims`` the ``(label, size, stride)`` of each
``layout.dim``. Every writer builds its message from :func:`gain_to_fields` (the designer's
publisher through :func:`dc_common.gain_message.gain_message`, the bag export of
``dc_designer.recording.bags`` through its own type store) and every reader checks the
fields with :func:`policy_from_fields`.

``K`` has shape ``(n_u, n_x)`` and travels row-major with the layout::

    layout.dim = [('rows', n_u, n_u*n_x), ('cols', n_x, n_x)]   # (label, size, stride)
    layout.data_offset = 0,  len(data) == n_u*n_x

An affine policy ``u = K x + u_bar`` (the two-stage extension, ``dc_designer.core.affine``)
travels as the rows ``[K_i, u_bar_i]`` of ``[K | u_bar]``, its second label naming the extra
column, so gain and offset switch together in one message::

    layout.dim = [('rows', n_u, n_u*(n_x+1)), ('cols_offset', n_x+1, n_x+1)]

:func:`gain_to_fields` writes exactly that and :func:`policy_from_fields` reads it back,
refusing any other layout with a message that says which check failed. Whether the gain's
entries are acceptable (finite, bounded) is the controller's rule
(:func:`dc_controller.gain.validate_gain`), not the format's.
"""

import numpy as np

LAYOUT_LABELS = ('rows', 'cols')
AFFINE_LABELS = ('rows', 'cols_offset')


class GainError(ValueError):
    """A gain (or its message layout) is refused; the message says what is wrong."""


def gain_to_fields(K, offset=None):
    """
    Return ``(data, dims, data_offset)`` of ``K``: the fields of its ``Float64MultiArray``.

    Parameters
    ----------
    K : array_like, shape (n_u, n_x)
        The gain.
    offset : array_like, shape (n_u,), optional
        The affine policy's ``u_bar``: the affine layout (``None``: the linear one).

    Returns
    -------
    data : list of float
        Row-major entries (of ``[K | u_bar]`` with an offset).
    dims : list of (str, int, int)
        ``[('rows', n_u, n_u*n_x), ('cols', n_x, n_x)]``; with an offset
        ``[('rows', n_u, n_u*(n_x+1)), ('cols_offset', n_x+1, n_x+1)]``.
    data_offset : int
        Always 0.

    """
    array = np.array(K, dtype=float)
    if array.ndim != 2:
        raise GainError('gain: expected a 2-D (n_u, n_x) array but found %d dimensions'
                        % array.ndim)
    labels = LAYOUT_LABELS
    if offset is not None:
        offset = np.asarray(offset, dtype=float).reshape(-1)
        if offset.shape != (array.shape[0],):
            raise GainError('offset: expected %d values (one per input) but found %d'
                            % (array.shape[0], offset.size))
        array = np.hstack([array, offset[:, None]])
        labels = AFFINE_LABELS
    n_u, n_x = array.shape
    dims = [(labels[0], int(n_u), int(n_u * n_x)), (labels[1], int(n_x), int(n_x))]
    return [float(value) for value in array.reshape(-1)], dims, 0


def policy_from_fields(data, dims, data_offset, n_x, n_u):
    """
    Read a policy ``(K, u_bar or None)`` from the fields of a ``Float64MultiArray``.

    Parameters
    ----------
    data : sequence of float
        ``msg.data``.
    dims : sequence of (str, int, int)
        ``(label, size, stride)`` of each ``msg.layout.dim``.
    data_offset : int
        ``msg.layout.data_offset``.
    n_x, n_u : int
        Sizes the gain must have.

    Returns
    -------
    K : numpy.ndarray
        The ``(n_u, n_x)`` float array (its entries not checked).
    offset : numpy.ndarray or None
        ``u_bar (n_u,)`` of the affine layout; ``None`` for the linear one.

    Raises
    ------
    GainError
        The checks run in this order, each with its own message: number of dimensions,
        labels, ``data_offset``, strides consistent with the sizes, layout agreeing with
        ``len(data)``, sizes agreeing with ``(n_u, n_x)``.

    """
    dims = [tuple(dim) for dim in dims]
    affine = len(dims) == 2 and len(dims[1]) == 3 and dims[1][0] == AFFINE_LABELS[1]
    n_cols = n_x + 1 if affine else n_x
    expected = [(LAYOUT_LABELS[0], n_u, n_u * n_cols), ((AFFINE_LABELS if affine else
                                                         LAYOUT_LABELS)[1], n_cols, n_cols)]
    if any(len(dim) != 3 for dim in dims):
        raise GainError('gain layout: expected (label, size, stride) per dimension but found %s'
                        % dims)
    if len(dims) != 2:
        raise GainError('gain layout: expected 2 dimensions %s = %s but found %d: %s'
                        % ("[('rows', n_u, n_u*n_x), ('cols', n_x, n_x)]", expected,
                           len(dims), dims))
    (rows_label, rows, rows_stride), (cols_label, cols, cols_stride) = dims
    if (rows_label, cols_label) not in (LAYOUT_LABELS, AFFINE_LABELS):
        raise GainError("gain layout: expected labels ('rows', 'cols') or ('rows', "
                        "'cols_offset') but found (%r, %r)" % (rows_label, cols_label))
    if data_offset != 0:
        raise GainError('gain layout: expected data_offset 0 but found %d' % data_offset)
    if cols_stride != cols or rows_stride != rows * cols:
        raise GainError(
            'gain layout: strides disagree with sizes: expected (rows stride, cols stride) '
            '= (rows*cols, cols) = (%d, %d) but found (%d, %d)'
            % (rows * cols, cols, rows_stride, cols_stride))
    if rows_stride != len(data):
        raise GainError('gain layout: layout describes %d x %d = %d values but data has %d'
                        % (rows, cols, rows * cols, len(data)))
    if (rows, cols) != (n_u, n_cols):
        raise GainError('gain size: expected (rows, cols) = (n_u, n_x%s) = (%d, %d) but found '
                        '(%d, %d)' % (' + 1' if affine else '', n_u, n_cols, rows, cols))
    array = np.asarray(data, dtype=float).reshape(n_u, n_cols)
    if affine:
        return array[:, :n_x].copy(), array[:, n_x].copy()
    return array, None
