"""
Conic data of LMIs in Clarabel's form, assembled with vectorised numpy (no solver here).

Clarabel solves ``min q'x  s.t.  A x + s = b, s in K``. An LMI ``M(x) = C + sum_k x_k G_k
>= 0`` becomes ``s = svec(M(x))`` in a PSD triangle cone of side ``N``, i.e. rows
``A = -svec(G_k)`` and ``b = svec(C)``. ``svec`` stacks the upper triangle column by column,
``(0,0), (0,1), (1,1), (0,2), (1,2), (2,2), ...``, with the off-diagonal entries times
``sqrt(2)`` (so ``svec(X)'svec(Y) = tr(XY)``). A symmetric variable is represented by its
upper-triangle entries (``np.triu_indices`` order), unscaled.

Cones are described as ``(kind, size)`` with kind ``'psd_triangle'`` or ``'nonnegative'``;
the backend turns them into the solver's own cone objects.
"""

import numpy as np
import scipy.sparse as sp

PSD_TRIANGLE = 'psd_triangle'
NONNEGATIVE = 'nonnegative'
_SQRT2 = np.sqrt(2.0)


def svec_indices(size):
    """
    Return the ``(rows, cols, scale)`` of the ``svec`` of a ``size x size`` matrix.

    The upper triangle column by column; ``scale`` is 1 on the diagonal and ``sqrt(2)``
    off it.
    """
    lower_rows, lower_cols = np.tril_indices(size)
    rows, cols = lower_cols, lower_rows
    return rows, cols, np.where(rows == cols, 1.0, _SQRT2)


def svec(matrix):
    """Return the scaled ``svec`` of the symmetric ``matrix`` (or a batch of them)."""
    rows, cols, scale = svec_indices(matrix.shape[-1])
    return matrix[..., rows, cols] * scale


def smat(vector, size):
    """Return the symmetric matrix whose ``svec`` is ``vector`` (inverse of :func:`svec`)."""
    rows, cols, scale = svec_indices(size)
    matrix = np.zeros((size, size))
    matrix[rows, cols] = vector / scale
    matrix[cols, rows] = vector / scale
    return matrix


def symmetric_basis(size):
    """
    Return ``E (size, size, k)``: ``E[..., k]`` is the unit symmetric matrix of entry ``k``.

    Entry ``k`` is the ``k``-th of ``np.triu_indices(size)``; the variable of a symmetric
    matrix is its upper triangle in that order, unscaled.
    """
    rows, cols = np.triu_indices(size)
    basis = np.zeros((size, size, rows.size))
    index = np.arange(rows.size)
    basis[rows, cols, index] = 1.0
    basis[cols, rows, index] = 1.0
    return basis


def general_basis(n_rows, n_cols):
    """Return ``F (n_rows, n_cols, n_rows * n_cols)``, unit matrices in row-major order."""
    return np.eye(n_rows * n_cols).reshape(n_rows, n_cols, n_rows * n_cols)


def upper_from_entries(values, size):
    """Return the symmetric matrix with upper triangle ``values`` (``np.triu_indices``)."""
    rows, cols = np.triu_indices(size)
    matrix = np.zeros((size, size))
    matrix[rows, cols] = values
    matrix[cols, rows] = values
    return matrix


def unit_max_norm(q):
    """Return ``(q / max|q|, 1 / max|q|)``, or ``(q, 1)`` for a zero ``q``."""
    largest = float(np.max(np.abs(q))) if np.size(q) else 0.0
    if largest == 0.0:
        return q, 1.0
    return q / largest, 1.0 / largest


class Layout:
    """Offsets of the named variable blocks in the solver's ``x``."""

    def __init__(self):
        """Start with no variables."""
        self.blocks = {}
        self.size = 0

    def add(self, name, length):
        """Append a block of ``length`` variables called ``name``."""
        self.blocks[name] = (self.size, self.size + length)
        self.size += length

    def columns(self, name):
        """Return the ``slice`` of block ``name`` in ``x``."""
        start, stop = self.blocks[name]
        return slice(start, stop)

    def start(self, name):
        """Return the first index of block ``name``."""
        return self.blocks[name][0]


class Lmi:
    """
    A batch of affine matrix functions ``M(x) = C + sum_k x_k G_k`` of one size.

    ``G`` covers the variable columns ``[column_start, column_start + n_columns)`` only;
    blocks are placed with :meth:`put` (coefficients) and :meth:`put_constant`, each
    off-diagonal block mirrored so ``M`` is symmetric.
    """

    def __init__(self, batch, size, n_columns, column_start=0):
        """Allocate zero coefficients for ``batch`` matrices of ``size x size``."""
        self.size = size
        self.column_start = column_start
        self.coefficients = np.zeros((batch, size, size, n_columns))
        self.constant = np.zeros((batch, size, size))

    def put(self, row, col, block, column):
        """Add ``block (batch?, r, c, k)`` at ``(row, col)`` for variables from ``column``."""
        block = np.asarray(block)
        n_rows, n_cols, n_vars = block.shape[-3:]
        window = slice(column - self.column_start, column - self.column_start + n_vars)
        self.coefficients[:, row:row + n_rows, col:col + n_cols, window] += block
        if row != col:
            self.coefficients[:, col:col + n_cols, row:row + n_rows, window] += \
                np.swapaxes(block, -3, -2)

    def put_constant(self, row, col, block):
        """Add the constant ``block (batch?, r, c)`` at ``(row, col)``, mirrored."""
        block = np.asarray(block, dtype=float)
        n_rows, n_cols = block.shape[-2:]
        self.constant[:, row:row + n_rows, col:col + n_cols] += block
        if row != col:
            self.constant[:, col:col + n_cols, row:row + n_rows] += np.swapaxes(block, -2, -1)

    def conic_rows(self):
        """Return ``(A_dense (batch * d, n_columns), b (batch * d,))`` of ``s = svec(M)``."""
        rows, cols, scale = svec_indices(self.size)
        batch = self.constant.shape[0]
        A_dense = -(self.coefficients[:, rows, cols, :] * scale[:, None])
        b = self.constant[:, rows, cols] * scale
        return A_dense.reshape(batch * rows.size, -1), b.reshape(-1)


class ConicProblem:
    """Collects the rows of ``A x + s = b`` cone by cone, as sparse triplets."""

    def __init__(self, n_vars):
        """Start with no rows."""
        self.n_vars = n_vars
        self.row_parts, self.col_parts, self.value_parts, self.b_parts = [], [], [], []
        self.cones = []
        self.n_rows = 0

    def add_dense(self, A_dense, b, column_start, cones):
        """Append dense rows whose columns start at ``column_start``, and their ``cones``."""
        rows, cols = np.nonzero(A_dense)
        self.row_parts.append(rows + self.n_rows)
        self.col_parts.append(cols + column_start)
        self.value_parts.append(A_dense[rows, cols])
        self.b_parts.append(b)
        self.cones.extend(cones)
        first_row = self.n_rows
        self.n_rows += b.size
        return first_row

    def add_entries(self, rows, cols, values):
        """Add triplets to rows already appended (``rows`` are global row indices)."""
        self.row_parts.append(np.asarray(rows))
        self.col_parts.append(np.asarray(cols))
        self.value_parts.append(np.asarray(values, dtype=float))

    def add_lmi(self, lmi):
        """Append the PSD cones of ``lmi``; return the index of its first row."""
        A_dense, b = lmi.conic_rows()
        batch = lmi.constant.shape[0]
        return self.add_dense(A_dense, b, lmi.column_start, [(PSD_TRIANGLE, lmi.size)] * batch)

    def matrices(self):
        """Return ``(A csc, b)``."""
        A = sp.csc_matrix((np.concatenate(self.value_parts),
                           (np.concatenate(self.row_parts), np.concatenate(self.col_parts))),
                          shape=(self.n_rows, self.n_vars))
        return A, np.concatenate(self.b_parts)
