"""
The SDPs of :mod:`dc_designer.sdp` assembled for Clarabel directly, without cvxpy.

Same problems, same variables, same status vocabulary as the cvxpy reference; the conic
data are built with vectorised numpy (the vertex LMIs, the bulk, in one batch of ``m``) so
a 40-vertex robust problem is assembled in about a millisecond (cvxpy: ~100 ms).

Clarabel solves ``min q'x  s.t.  A x + s = b, s in K``. An LMI ``M(x) = C + sum_k x_k G_k
>= 0`` becomes ``s = svec(M(x))`` in a ``PSDTriangleConeT(N)``, i.e. rows
``A = -svec(G_k)`` and ``b = svec(C)``. ``svec`` stacks the upper triangle column by column,
``(0,0), (0,1), (1,1), (0,2), (1,2), (2,2), ...``, with the off-diagonal entries times
``sqrt(2)`` (so ``svec(X)'svec(Y) = tr(XY)``). A symmetric variable is represented by its
upper-triangle entries, unscaled.

Differences from the cvxpy formulation, none of which changes ``(Sigma, L)`` at the optimum:
with ``gamma == 0`` the ``'dc'`` problem omits the DC LMIs (their ``Z`` blocks are free and
cost nothing, so they are always satisfiable; DESIGN.md section 4: ``gamma = 0`` reduces DC
to robust exactly). ``Sigma`` and ``L`` are returned for ``optimal`` and ``inaccurate`` only;
otherwise the solver's last iterate is kept in ``stats['iterate']`` for diagnosis, never as
a gain. For an infeasible status Clarabel normalises that iterate by ``kappa`` instead of
``tau`` (it reports a certificate), so ``Sigma`` and ``L`` there are tiny, but they share
one positive factor: ``L Sigma^-1`` is the iterate's gain all the same.

Two ways of stating the problem (``spec.assembly``). ``'literal'`` passes the vertex LMIs
as written, ``[[Sigma - W, A Sigma + B L, B V^1/2], [., Sigma, 0], [., 0, I]] >= 0``, and the
cost as it is. ``'reduced'``, the default, takes the Schur complement of the identity block,
``[[Sigma - W - B V B', A Sigma + B L], [., Sigma]] >= 0`` (equivalent because ``I > 0``),
so each vertex cone is ``2 n_x`` square and has no zero block for Clarabel's chordal
decomposition to split (which, on the literal form, doubles the cones and adds the
overlap variables); the decomposition is then switched off. It also hands Clarabel
``q / max|q|``: the DC cost weights ``gamma Gamma^-1`` are in the thousands when the data
are concentrated, while ``Q`` and ``R`` are of order one, and with the scaled cost the
interior-point method needs fewer iterations (on the bench's 40-vertex DC problem, 16
instead of 20). The objective is reported in the original scale, and the tolerances apply
to the scaled problem (relative gap unchanged).
"""

import dataclasses
import time

import clarabel
from dc_designer.sdp import (ASSEMBLIES, DEFAULT_SOLVER_OPTIONS, FORMULATIONS, psd_sqrt,
                             SdpSolution, Z1_BLOCKS)
import numpy as np
import scipy.sparse as sp

_SQRT2 = np.sqrt(2.0)
# Clarabel defaults of the reduced assembly, under the caller's solver_options.
REDUCED_SOLVER_OPTIONS = {'chordal_decomposition_enable': False}

_CLARABEL_STATUS = {
    'Solved': 'optimal',
    'AlmostSolved': 'inaccurate',
    'PrimalInfeasible': 'infeasible',
    'DualInfeasible': 'infeasible',
    'AlmostPrimalInfeasible': 'infeasible',
}


def svec_indices(size):
    """
    Return the ``(rows, cols, scale)`` of Clarabel's ``svec`` of a ``size x size`` matrix.

    The upper triangle column by column; ``scale`` is 1 on the diagonal and ``sqrt(2)``
    off it.
    """
    lower_rows, lower_cols = np.tril_indices(size)
    rows, cols = lower_cols, lower_rows
    return rows, cols, np.where(rows == cols, 1.0, _SQRT2)


def svec(matrix):
    """Return Clarabel's scaled ``svec`` of the symmetric ``matrix`` (or a batch of them)."""
    rows, cols, scale = svec_indices(matrix.shape[-1])
    return matrix[..., rows, cols] * scale


def smat(vector, size):
    """Return the symmetric matrix whose Clarabel ``svec`` is ``vector`` (inverse of svec)."""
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


def _upper_from_entries(values, size):
    """Return the symmetric matrix with upper triangle ``values`` (``np.triu_indices``)."""
    rows, cols = np.triu_indices(size)
    matrix = np.zeros((size, size))
    matrix[rows, cols] = values
    matrix[cols, rows] = values
    return matrix


class _Layout:
    """Offsets of the variable blocks in Clarabel's ``x``."""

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


class _Lmi:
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


class _ConicProblem:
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
        return self.add_dense(A_dense, b, lmi.column_start,
                              [clarabel.PSDTriangleConeT(lmi.size)] * batch)

    def matrices(self):
        """Return ``(A csc, b)``."""
        A = sp.csc_matrix((np.concatenate(self.value_parts),
                           (np.concatenate(self.row_parts), np.concatenate(self.col_parts))),
                          shape=(self.n_rows, self.n_vars))
        return A, np.concatenate(self.b_parts)


def _check_spec(spec):
    """Raise ``ValueError`` for the spec errors the cvxpy builder rejects too."""
    if spec.formulation not in FORMULATIONS:
        raise ValueError('formulation: expected one of %s but found %r'
                         % (FORMULATIONS, spec.formulation))
    if spec.assembly not in ASSEMBLIES:
        raise ValueError('assembly: expected one of %s but found %r'
                         % (ASSEMBLIES, spec.assembly))
    if spec.formulation == 'dc':
        if spec.stats is None:
            raise ValueError('stats: the dc formulation needs the data statistics')
        if spec.z1_block not in Z1_BLOCKS:
            raise ValueError('z1_block: expected one of %s but found %r'
                             % (Z1_BLOCKS, spec.z1_block))


def _uses_dc_blocks(spec):
    """Return whether the DC LMIs enter (``'dc'`` with ``gamma != 0``)."""
    return spec.formulation == 'dc' and spec.gamma != 0


def build_conic(spec):
    """
    Assemble Clarabel's ``(P, q, A, b, cones)`` for ``spec``.

    Returns
    -------
    dict
        ``P, q, A, b, cones`` and ``layout`` (the variable blocks: ``Sigma``, ``L``, ``Z0``,
        ``slack`` when ``spec.slack_penalty`` is set, ``Z1, Z2, Z3`` for the DC terms).

    """
    _check_spec(spec)
    n_x, n_u, m = spec.n_x, spec.n_u, spec.n_vertices
    n_sym_x = n_x * (n_x + 1) // 2
    E_x, E_u = symmetric_basis(n_x), symmetric_basis(n_u)
    F_L = general_basis(n_u, n_x)
    eye_x, eye_u = np.eye(n_x), np.eye(n_u)
    W = np.asarray(spec.W, dtype=float)
    A_vert = np.asarray(spec.A, dtype=float)
    B_vert = np.asarray(spec.B, dtype=float)

    layout = _Layout()
    layout.add('Sigma', n_sym_x)
    layout.add('L', n_u * n_x)
    layout.add('Z0', n_u * (n_u + 1) // 2)
    soft = spec.slack_penalty is not None
    if soft:
        layout.add('slack', m)
    dc = _uses_dc_blocks(spec)
    if dc:
        n_z = n_x + n_u
        layout.add('Z1', n_z * (n_z + 1) // 2)
        layout.add('Z2', n_u * (n_u + 1) // 2)
        layout.add('Z3', n_sym_x)
    i_sigma, i_L = layout.start('Sigma'), layout.start('L')

    q = np.zeros(layout.size)
    q[layout.columns('Sigma')] = np.einsum('ij,ijk->k', spec.Q, E_x)
    q[layout.columns('Z0')] = np.einsum('ij,ijk->k', spec.R, E_u)

    problem = _ConicProblem(layout.size)
    if soft:
        q[layout.columns('slack')] = spec.slack_penalty
        problem.add_dense(-np.eye(m), np.zeros(m), layout.start('slack'),
                          [clarabel.NonnegativeConeT(m)])

    # Sigma >= sigma_min I, and Sigma - W >= 0 for the soft problem (see sdp.build_problem).
    margins = [spec.sigma_min * eye_x] + ([W] if soft else [])
    bound = _Lmi(len(margins), n_x, n_sym_x, i_sigma)
    bound.put(0, 0, E_x, i_sigma)
    bound.put_constant(0, 0, -np.stack(margins))
    problem.add_lmi(bound)

    # [[Z0, L], [L', Sigma]] >= 0
    z0 = _Lmi(1, n_u + n_x, layout.size)
    z0.put(0, 0, E_u, layout.start('Z0'))
    z0.put(0, n_u, F_L, i_L)
    z0.put(n_u, n_u, E_x, i_sigma)
    problem.add_lmi(z0)

    # The vertex LMIs, all m at once, over the Sigma and L columns only.
    reduced = spec.assembly == 'reduced'
    size = 2 * n_x if reduced else 2 * n_x + n_u
    vertex = _Lmi(m, size, i_L + n_u * n_x - i_sigma, i_sigma)
    vertex.put(0, 0, E_x, i_sigma)
    vertex.put(n_x, n_x, E_x, i_sigma)
    vertex.put(0, n_x, np.einsum('mab,bck->mack', A_vert, E_x), i_sigma)
    vertex.put(0, n_x, np.einsum('mab,bck->mack', B_vert, F_L), i_L)
    if reduced:
        vertex.put_constant(0, 0, -W - B_vert @ np.asarray(spec.V, dtype=float)
                            @ np.transpose(B_vert, (0, 2, 1)))
    else:
        vertex.put_constant(0, 0, -W)
        vertex.put_constant(0, 2 * n_x, B_vert @ psd_sqrt(spec.V))
        vertex.put_constant(2 * n_x, 2 * n_x, eye_u)
    first = problem.add_lmi(vertex)
    if soft:
        # s_i I in the Sigma - W block: the diagonal rows of that block in vertex i's svec.
        rows, cols, _ = svec_indices(size)
        diagonal = np.flatnonzero((rows == cols) & (rows < n_x))
        cone_rows = first + np.arange(m)[:, None] * rows.size + diagonal[None, :]
        slack_cols = np.repeat(layout.start('slack') + np.arange(m), diagonal.size)
        problem.add_entries(cone_rows.ravel(), slack_cols, -np.ones(cone_rows.size))

    if dc:
        _add_dc_blocks(spec, layout, problem, q)
    A, b = problem.matrices()
    P = sp.csc_matrix((layout.size, layout.size))
    return {'P': P, 'q': q, 'A': A, 'b': b, 'cones': problem.cones, 'layout': layout}


def _add_dc_blocks(spec, layout, problem, q):
    """Append the three DC LMIs and their objective terms (``gamma`` times the traces)."""
    stats = spec.stats
    n_x, n_u = spec.n_x, spec.n_u
    n_z = n_x + n_u
    E_x, E_u, E_z = symmetric_basis(n_x), symmetric_basis(n_u), symmetric_basis(n_z)
    F_L = general_basis(n_u, n_x)
    i_sigma, i_L = layout.start('Sigma'), layout.start('L')

    # [[Z1 - Upsilon, c], [c', Sigma]] >= 0 with c = [Sigma; L] or [Sigma_data; L]
    upsilon = np.zeros((n_z, n_z))
    z1 = _Lmi(1, n_z + n_x, layout.size)
    z1.put(0, 0, E_z, layout.start('Z1'))
    z1.put(n_z, n_z, E_x, i_sigma)
    z1.put(n_x, n_z, F_L, i_L)
    if spec.z1_block == 'paper':
        upsilon[n_x:, n_x:] = spec.V
        z1.put(0, n_z, E_x, i_sigma)
    else:
        upsilon[:n_u, :n_u] = spec.V
        z1.put_constant(0, n_z, stats.Sigma)
    z1.put_constant(0, 0, -upsilon)
    problem.add_lmi(z1)

    # [[Z3, I], [I, Sigma]] >= 0
    z3 = _Lmi(1, 2 * n_x, layout.size)
    z3.put(0, 0, E_x, layout.start('Z3'))
    z3.put(n_x, n_x, E_x, i_sigma)
    z3.put_constant(0, n_x, np.eye(n_x))
    problem.add_lmi(z3)

    # [[Z2, L - T Sigma], [., Sigma]] >= 0 with T = H' Sigma_data^-1
    T = stats.H.T @ np.linalg.solve(stats.Sigma, np.eye(n_x))
    z2 = _Lmi(1, n_u + n_x, layout.size)
    z2.put(0, 0, E_u, layout.start('Z2'))
    z2.put(n_u, n_u, E_x, i_sigma)
    z2.put(0, n_u, F_L, i_L)
    z2.put(0, n_u, -np.einsum('ab,bck->ack', T, E_x), i_sigma)
    problem.add_lmi(z2)

    Gamma_inv = np.linalg.inv(stats.Gamma)
    Gamma_inv = 0.5 * (Gamma_inv + Gamma_inv.T)
    gamma = spec.gamma
    q[layout.columns('Z1')] = gamma * np.einsum('ij,ijk->k', Gamma_inv, E_z)
    q[layout.columns('Z2')] = gamma * np.einsum('ij,ijk->k', np.linalg.inv(spec.V), E_u)
    q[layout.columns('Z3')] = gamma * np.einsum('ij,ijk->k', stats.Sigma, E_x)


def _unit_max_norm(q):
    """Return ``(q / max|q|, 1 / max|q|)``, or ``(q, 1)`` for a zero ``q``."""
    largest = float(np.max(np.abs(q))) if np.size(q) else 0.0
    if largest == 0.0:
        return q, 1.0
    return q / largest, 1.0 / largest


def _settings(solver_options, assembly='literal'):
    """
    Return Clarabel settings for one solve.

    Quiet, the project's tolerances, the assembly's defaults
    (:data:`REDUCED_SOLVER_OPTIONS`), then ``solver_options``.
    """
    settings = clarabel.DefaultSettings()
    settings.verbose = False
    options = dict(DEFAULT_SOLVER_OPTIONS)
    if assembly == 'reduced':
        options.update(REDUCED_SOLVER_OPTIONS)
    options.update(solver_options or {})
    for name, value in options.items():
        if not hasattr(settings, name):
            raise ValueError('solver_options: %r is not a Clarabel setting' % (name,))
        setattr(settings, name, value)
    return settings


def _variables(x, layout, n_x, n_u):
    """Return ``(Sigma, L, slacks or None)`` read from Clarabel's ``x``."""
    Sigma = _upper_from_entries(x[layout.columns('Sigma')], n_x)
    L = x[layout.columns('L')].reshape(n_u, n_x).copy()
    slacks = x[layout.columns('slack')].copy() if 'slack' in layout.blocks else None
    return Sigma, L, slacks


# Outcomes of the reduced statement that send the problem to the literal one: the solver
# stalled short of the tolerances, not a verdict about the problem.
_FALLBACK_SOLVER_STATUSES = ('AlmostSolved', 'InsufficientProgress', 'NumericalError')


def solve_spec_clarabel(spec, solver_options=None):
    """
    Build and solve ``spec`` with Clarabel's own API.

    With ``spec.assembly == 'reduced'``, a solve that stalls short of the tolerances
    (``AlmostSolved``, ``InsufficientProgress``, ``NumericalError``) is repeated in the
    literal statement, and that answer is returned with ``stats['fallback']`` naming the
    first outcome; its times include both solves. On 300 random problems this happened in
    3 (and the literal statement alone stalled in 4 others that the reduced one solved).

    Parameters
    ----------
    spec : dc_designer.sdp.SdpSpec
        The problem.
    solver_options : dict, optional
        Clarabel settings by name, over :data:`dc_designer.sdp.DEFAULT_SOLVER_OPTIONS`.

    Returns
    -------
    SdpSolution
        ``status`` as for the cvxpy backend. ``Sigma``, ``L``, ``objective`` and ``slacks``
        are set for ``optimal`` and ``inaccurate`` only; for any other status
        ``stats['iterate']`` holds the solver's last ``{'Sigma', 'L'}`` (diagnosis only).
        ``setup_time_s`` is the assembly, ``solve_time_s`` Clarabel's setup plus solve.

    Raises
    ------
    ValueError
        Bad formulation, ``z1_block``, ``assembly``, missing statistics, or an unknown
        setting.

    """
    solution = _solve_once(spec, solver_options)
    if spec.assembly != 'reduced' or solution.solver_status not in _FALLBACK_SOLVER_STATUSES:
        return solution
    literal = _solve_once(dataclasses.replace(spec, assembly='literal'), solver_options)
    literal.stats['fallback'] = {'from': 'reduced', 'solver_status': solution.solver_status,
                                 'iterations': solution.stats.get('iterations')}
    literal.setup_time_s += solution.setup_time_s
    literal.solve_time_s += solution.solve_time_s
    return literal


def _solve_once(spec, solver_options):
    """Solve ``spec`` in its own assembly (see :func:`solve_spec_clarabel`)."""
    start = time.perf_counter()
    conic = build_conic(spec)
    settings = _settings(solver_options, spec.assembly)
    q_solver, cost_scale = conic['q'], 1.0
    if spec.assembly == 'reduced':
        q_solver, cost_scale = _unit_max_norm(q_solver)
    setup_time = time.perf_counter() - start
    start = time.perf_counter()
    try:
        solver = clarabel.DefaultSolver(conic['P'], q_solver, conic['A'], conic['b'],
                                        conic['cones'], settings)
        result = solver.solve()
    except BaseException as error:  # noqa: B036 - Clarabel's Rust panics are BaseException
        if isinstance(error, (KeyboardInterrupt, SystemExit)):
            raise
        return SdpSolution(status='solver_error', Sigma=None, L=None, objective=None,
                           solver_status='exception', setup_time_s=setup_time,
                           solve_time_s=time.perf_counter() - start,
                           stats={'solver': 'CLARABEL', 'backend': 'clarabel',
                                  'assembly': spec.assembly, 'cost_scale': cost_scale},
                           message='%s: %s' % (type(error).__name__, error))
    elapsed = time.perf_counter() - start
    solver_status = str(result.status)
    status = _CLARABEL_STATUS.get(solver_status, 'solver_error')
    stats = {'solver': 'CLARABEL', 'backend': 'clarabel', 'solver_status': solver_status,
             'iterations': int(result.iterations), 'solver_time_s': float(result.solve_time),
             'assembly': spec.assembly, 'cost_scale': cost_scale}
    x = np.asarray(result.x, dtype=float)
    Sigma, L, slacks = _variables(x, conic['layout'], spec.n_x, spec.n_u)
    if status in ('optimal', 'inaccurate') and np.all(np.isfinite(x)):
        return SdpSolution(status=status, Sigma=Sigma, L=L, objective=float(conic['q'] @ x),
                           solver_status=solver_status, setup_time_s=setup_time,
                           solve_time_s=elapsed, stats=stats,
                           slacks=None if slacks is None else np.clip(slacks, 0.0, None))
    stats['iterate'] = {'Sigma': Sigma, 'L': L}
    if slacks is not None:
        stats['iterate']['slacks'] = slacks
    if status in ('optimal', 'inaccurate'):
        status = 'solver_error'
    return SdpSolution(status=status, Sigma=None, L=None, objective=None,
                       solver_status=solver_status, setup_time_s=setup_time,
                       solve_time_s=elapsed, stats=stats,
                       message=None if status != 'solver_error' else
                       'Clarabel stopped with status %s' % solver_status)


def solve_fixed_gain_lyapunov(K, A, B, V, W, Q, R, solver_options=None):
    """
    Solve the fixed-gain Lyapunov LMI for ``Sigma`` with Clarabel directly.

    Minimise ``tr((Q + K'RK) Sigma)`` s.t. ``Sigma >= 0`` and, at every vertex,
    ``Sigma - A_cl Sigma A_cl' - B V B' - W >= 0`` with ``A_cl = A_i + B_i K`` fixed:
    the fixed-gain certificate problem of :func:`dc_designer.relax.fixed_gain_lyapunov`,
    assembled for Clarabel directly (an LMI in ``Sigma`` alone: ``n_x (n_x + 1) / 2``
    variables, one ``n_x`` cone per vertex). The cvxpy statement there is the reference.

    Returns
    -------
    status : str
        ``'optimal'``, ``'inaccurate'``, ``'infeasible'`` or ``'solver_error'``.
    Sigma : ndarray or None
        The minimiser for ``'optimal'`` only.

    """
    K, A, B = (np.asarray(value, dtype=float) for value in (K, A, B))
    V, W, Q, R = (np.asarray(value, dtype=float) for value in (V, W, Q, R))
    m, n_x = A.shape[0], A.shape[1]
    E = symmetric_basis(n_x)
    n_sym = E.shape[-1]
    A_cl = A + B @ K
    problem = _ConicProblem(n_sym)
    psd = _Lmi(1, n_x, n_sym)
    psd.put(0, 0, E, 0)
    problem.add_lmi(psd)
    # Sigma - A_cl Sigma A_cl' - B V B' - W: the coefficient of entry k is
    # E_k - A_cl,i E_k A_cl,i' (symmetric), the constant -(B V B' + W).
    vertex = _Lmi(m, n_x, n_sym)
    vertex.put(0, 0, E[None] - np.einsum('mab,bck,mdc->madk', A_cl, E, A_cl), 0)
    vertex.put_constant(0, 0, -(B @ V @ np.transpose(B, (0, 2, 1)) + W))
    problem.add_lmi(vertex)
    A_conic, b_conic = problem.matrices()
    q, _ = _unit_max_norm(np.einsum('ij,ijk->k', Q + K.T @ R @ K, E))
    settings = _settings(solver_options, 'reduced')
    try:
        solver = clarabel.DefaultSolver(sp.csc_matrix((n_sym, n_sym)), q, A_conic, b_conic,
                                        problem.cones, settings)
        result = solver.solve()
    except BaseException as error:  # noqa: B036 - Clarabel's Rust panics are BaseException
        if isinstance(error, (KeyboardInterrupt, SystemExit)):
            raise
        return 'solver_error', None
    status = _CLARABEL_STATUS.get(str(result.status), 'solver_error')
    x = np.asarray(result.x, dtype=float)
    if status != 'optimal' or not np.all(np.isfinite(x)):
        return status, None
    return status, _upper_from_entries(x, n_x)
