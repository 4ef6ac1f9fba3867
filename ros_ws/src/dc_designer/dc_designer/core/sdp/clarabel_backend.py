"""
The SDPs of :mod:`dc_designer.core.sdp.spec` assembled for Clarabel directly: the default.

Same problems, same variables, same status vocabulary as the cvxpy reference; the conic
data are built with vectorised numpy (the vertex LMIs, the bulk, in one batch of ``m``) so
a 40-vertex robust problem is assembled in about a millisecond (cvxpy: ~100 ms).

The conic form (``svec``, the LMI batches) is :mod:`dc_designer.core.sdp.conic`.

Differences from the cvxpy formulation, none of which changes ``(Sigma, L)`` at the optimum:
with ``gamma == 0`` the ``'dc'`` problem omits the DC LMIs (their ``Z`` blocks are free and
cost nothing, so they are always satisfiable: ``gamma = 0`` reduces DC to robust exactly).
``Sigma`` and ``L`` are returned for ``optimal`` and ``inaccurate`` only; otherwise the
solver's last iterate is kept in ``SdpSolution.iterate`` for diagnosis, never as a gain.
For an infeasible status Clarabel normalises that iterate by ``kappa`` instead of ``tau``
(it reports a certificate), so ``Sigma`` and ``L`` there are tiny, but they share one
positive factor: ``L Sigma^-1`` is the iterate's gain all the same.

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

from dataclasses import dataclass, replace
import time

import clarabel
from dc_common.validation import psd_sqrt
from dc_designer.core.sdp.conic import (ConicProblem, general_basis, Layout, Lmi, NONNEGATIVE,
                                        PSD_TRIANGLE, svec_indices, symmetric_basis,
                                        unit_max_norm, upper_from_entries)
from dc_designer.core.sdp.spec import (DEFAULT_SOLVER_OPTIONS, Fallback, FixedGainSolution,
                                       Iterate, SdpSolution, SolverStats, upsilon)
import numpy as np
import scipy.sparse as sp

NAME = 'clarabel'
# Clarabel defaults of the reduced assembly, under the caller's solver_options.
REDUCED_SOLVER_OPTIONS = {'chordal_decomposition_enable': False}
# Outcomes of the reduced statement that send the problem to the literal one: the solver
# stalled short of the required accuracy, not a verdict about the problem.
FALLBACK_SOLVER_STATUSES = ('InsufficientProgress', 'NumericalError')

# Only PrimalInfeasible is a verdict of infeasibility. AlmostPrimalInfeasible is one at
# reduced accuracy; DualInfeasible (and its Almost) would mean an unbounded objective, which
# tr((Q + K'RK) Sigma) >= 0 excludes: a numerical failure. Every other status (MaxIterations,
# NumericalError, InsufficientProgress, ...) is a solver_error naming it.
_STATUS = {
    'Solved': 'optimal',
    # With the project's settings AlmostSolved is a stall past spec.REQUIRED_ACCURACY.
    'AlmostSolved': 'optimal',
    'PrimalInfeasible': 'infeasible',
    'AlmostPrimalInfeasible': 'inaccurate',
    'DualInfeasible': 'solver_error',
    'AlmostDualInfeasible': 'solver_error',
}
# The statuses whose variables are a (possibly inaccurate) solution, not a last iterate.
_SOLUTION_STATUSES = ('Solved', 'AlmostSolved')


@dataclass(frozen=True)
class ConicData:
    """Clarabel's problem ``min q'x s.t. A x + s = b, s in cones`` and its variable layout."""

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    cones: list
    layout: Layout


def _layout(spec):
    """Return the variable blocks: ``Sigma``, ``L``, ``Z0``, ``slack``, ``Z1``-``Z3``."""
    n_x, n_u = spec.n_x, spec.n_u
    layout = Layout()
    layout.add('Sigma', n_x * (n_x + 1) // 2)
    layout.add('L', n_u * n_x)
    layout.add('Z0', n_u * (n_u + 1) // 2)
    if spec.slack_penalty is not None:
        layout.add('slack', spec.n_vertices)
    if spec.uses_dc_blocks:
        n_z = n_x + n_u
        layout.add('Z1', n_z * (n_z + 1) // 2)
        layout.add('Z2', n_u * (n_u + 1) // 2)
        layout.add('Z3', n_x * (n_x + 1) // 2)
    return layout


def _add_base_rows(spec, layout, problem, q):
    """Add the LQR cost, the slack bound, ``Sigma >= sigma_min I`` and the ``Z0`` LMI."""
    n_x, n_u = spec.n_x, spec.n_u
    E_x, E_u = symmetric_basis(n_x), symmetric_basis(n_u)
    i_sigma = layout.start('Sigma')
    q[layout.columns('Sigma')] = np.einsum('ij,ijk->k', spec.Q, E_x)
    q[layout.columns('Z0')] = np.einsum('ij,ijk->k', spec.R, E_u)
    soft = spec.slack_penalty is not None
    if soft:
        m = spec.n_vertices
        q[layout.columns('slack')] = spec.slack_penalty
        problem.add_dense(-np.eye(m), np.zeros(m), layout.start('slack'), [(NONNEGATIVE, m)])
    # Sigma >= sigma_min I, and Sigma - W >= 0 for the soft problem (see the cvxpy backend).
    margins = [spec.sigma_min * np.eye(n_x)] + ([np.asarray(spec.W, dtype=float)] if soft
                                                else [])
    bound = Lmi(len(margins), n_x, n_x * (n_x + 1) // 2, i_sigma)
    bound.put(0, 0, E_x, i_sigma)
    bound.put_constant(0, 0, -np.stack(margins))
    problem.add_lmi(bound)
    # [[Z0, L], [L', Sigma]] >= 0
    z0 = Lmi(1, n_u + n_x, layout.size)
    z0.put(0, 0, E_u, layout.start('Z0'))
    z0.put(0, n_u, general_basis(n_u, n_x), layout.start('L'))
    z0.put(n_u, n_u, E_x, i_sigma)
    problem.add_lmi(z0)


def _add_vertex_rows(spec, layout, problem):
    """Add the vertex LMIs, all ``m`` at once over the ``Sigma`` and ``L`` columns."""
    n_x, n_u, m = spec.n_x, spec.n_u, spec.n_vertices
    E_x = symmetric_basis(n_x)
    W = np.asarray(spec.W, dtype=float)
    A_vert = np.asarray(spec.A, dtype=float)
    B_vert = np.asarray(spec.B, dtype=float)
    i_sigma, i_L = layout.start('Sigma'), layout.start('L')
    reduced = spec.assembly == 'reduced'
    size = 2 * n_x if reduced else 2 * n_x + n_u
    vertex = Lmi(m, size, i_L + n_u * n_x - i_sigma, i_sigma)
    vertex.put(0, 0, E_x, i_sigma)
    vertex.put(n_x, n_x, E_x, i_sigma)
    vertex.put(0, n_x, np.einsum('mab,bck->mack', A_vert, E_x), i_sigma)
    vertex.put(0, n_x, np.einsum('mab,bck->mack', B_vert, general_basis(n_u, n_x)), i_L)
    if reduced:
        vertex.put_constant(0, 0, -W - B_vert @ np.asarray(spec.V, dtype=float)
                            @ np.transpose(B_vert, (0, 2, 1)))
    else:
        vertex.put_constant(0, 0, -W)
        vertex.put_constant(0, 2 * n_x, B_vert @ psd_sqrt(spec.V))
        vertex.put_constant(2 * n_x, 2 * n_x, np.eye(n_u))
    first = problem.add_lmi(vertex)
    if spec.slack_penalty is not None:
        # s_i I in the Sigma - W block: the diagonal rows of that block in vertex i's svec.
        rows, cols, _ = svec_indices(size)
        diagonal = np.flatnonzero((rows == cols) & (rows < n_x))
        cone_rows = first + np.arange(m)[:, None] * rows.size + diagonal[None, :]
        slack_cols = np.repeat(layout.start('slack') + np.arange(m), diagonal.size)
        problem.add_entries(cone_rows.ravel(), slack_cols, -np.ones(cone_rows.size))


def _add_dc_rows(spec, layout, problem, q):
    """Append the three DC LMIs and their objective terms (``gamma`` times the traces)."""
    stats = spec.stats
    n_x, n_u = spec.n_x, spec.n_u
    n_z = n_x + n_u
    E_x, E_u, E_z = symmetric_basis(n_x), symmetric_basis(n_u), symmetric_basis(n_z)
    F_L = general_basis(n_u, n_x)
    i_sigma, i_L = layout.start('Sigma'), layout.start('L')

    # [[Z1 - Upsilon, c], [c', Sigma]] >= 0 with c = [Sigma; L] or [Sigma_data; L]
    z1 = Lmi(1, n_z + n_x, layout.size)
    z1.put(0, 0, E_z, layout.start('Z1'))
    z1.put(n_z, n_z, E_x, i_sigma)
    z1.put(n_x, n_z, F_L, i_L)
    if spec.z1_block == 'paper':
        z1.put(0, n_z, E_x, i_sigma)
    else:
        z1.put_constant(0, n_z, stats.Sigma)
    z1.put_constant(0, 0, -upsilon(n_x, spec.V, spec.z1_block))
    problem.add_lmi(z1)

    # [[Z3, I], [I, Sigma]] >= 0
    z3 = Lmi(1, 2 * n_x, layout.size)
    z3.put(0, 0, E_x, layout.start('Z3'))
    z3.put(n_x, n_x, E_x, i_sigma)
    z3.put_constant(0, n_x, np.eye(n_x))
    problem.add_lmi(z3)

    # [[Z2, L - T Sigma], [., Sigma]] >= 0 with T = H' Sigma_data^-1
    T = stats.H.T @ np.linalg.solve(stats.Sigma, np.eye(n_x))
    z2 = Lmi(1, n_u + n_x, layout.size)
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


def build_conic(spec):
    """
    Assemble Clarabel's problem for ``spec`` (checked by the registry).

    Returns
    -------
    ConicData

    """
    layout = _layout(spec)
    q = np.zeros(layout.size)
    problem = ConicProblem(layout.size)
    _add_base_rows(spec, layout, problem, q)
    _add_vertex_rows(spec, layout, problem)
    if spec.uses_dc_blocks:
        _add_dc_rows(spec, layout, problem, q)
    A, b = problem.matrices()
    return ConicData(P=sp.csc_matrix((layout.size, layout.size)), q=q, A=A, b=b,
                     cones=problem.cones, layout=layout)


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


def clarabel_defaults(names):
    """Return Clarabel's own default value of each setting in ``names`` (a dict)."""
    defaults = clarabel.DefaultSettings()
    return {name: getattr(defaults, name) for name in names}


def _cones(cones):
    """Return Clarabel's cone objects for ``(kind, size)`` descriptions."""
    return [clarabel.PSDTriangleConeT(size) if kind == PSD_TRIANGLE else
            clarabel.NonnegativeConeT(size) for kind, size in cones]


def _run(P, q, A, b, cones, settings):
    """
    Return Clarabel's result, or the exception it raised (a Rust panic included).

    Clarabel's panics surface as ``BaseException``; a ``KeyboardInterrupt`` or
    ``SystemExit`` passes through.
    """
    try:
        return clarabel.DefaultSolver(P, q, A, b, _cones(cones), settings).solve()
    except BaseException as error:  # noqa: B036 - Clarabel's Rust panics are BaseException
        if isinstance(error, (KeyboardInterrupt, SystemExit)):
            raise
        return error


def _variables(x, layout, n_x, n_u):
    """Return ``(Sigma, L, slacks or None)`` read from Clarabel's ``x``."""
    Sigma = upper_from_entries(x[layout.columns('Sigma')], n_x)
    L = x[layout.columns('L')].reshape(n_u, n_x).copy()
    slacks = x[layout.columns('slack')].copy() if 'slack' in layout.blocks else None
    return Sigma, L, slacks


def _solve_once(spec, solver_options):
    """Solve ``spec`` in its own assembly (see :func:`solve`)."""
    start = time.perf_counter()
    conic = build_conic(spec)
    settings = _settings(solver_options, spec.assembly)
    q_solver, cost_scale = conic.q, 1.0
    if spec.assembly == 'reduced' and spec.scale_cost:
        q_solver, cost_scale = unit_max_norm(q_solver)
    setup_time = time.perf_counter() - start
    start = time.perf_counter()
    result = _run(conic.P, q_solver, conic.A, conic.b, conic.cones, settings)
    elapsed = time.perf_counter() - start
    if isinstance(result, BaseException):
        return SdpSolution(status='solver_error', Sigma=None, L=None, objective=None,
                           setup_time_s=setup_time, solve_time_s=elapsed,
                           stats=SolverStats(backend=NAME, solver_status='exception',
                                             assembly=spec.assembly, cost_scale=cost_scale),
                           message='%s: %s' % (type(result).__name__, result))
    solver_status = str(result.status)
    status = _STATUS.get(solver_status, 'solver_error')
    stats = SolverStats(backend=NAME, solver_status=solver_status,
                        iterations=int(result.iterations),
                        solver_time_s=float(result.solve_time), assembly=spec.assembly,
                        cost_scale=cost_scale)
    x = np.asarray(result.x, dtype=float)
    Sigma, L, slacks = _variables(x, conic.layout, spec.n_x, spec.n_u)
    if solver_status in _SOLUTION_STATUSES and np.all(np.isfinite(x)):
        return SdpSolution(status=status, Sigma=Sigma, L=L, objective=float(conic.q @ x),
                           setup_time_s=setup_time, solve_time_s=elapsed, stats=stats,
                           slacks=None if slacks is None else np.clip(slacks, 0.0, None))
    if solver_status in _SOLUTION_STATUSES:
        status = 'solver_error'
    return SdpSolution(status=status, Sigma=None, L=None, objective=None,
                       setup_time_s=setup_time, solve_time_s=elapsed, stats=stats,
                       message=None if status == 'infeasible' else
                       'Clarabel stopped with status %s' % solver_status,
                       iterate=Iterate(Sigma=Sigma, L=L, slacks=slacks))


def solve(spec, solver_options=None):
    """
    Build and solve ``spec`` with Clarabel's own API (the backend protocol).

    With ``spec.assembly == 'reduced'`` (and ``spec.scale_cost``), a solve that stalls short
    of the tolerances (:data:`FALLBACK_SOLVER_STATUSES`) is repeated in the literal statement,
    and that answer is returned with ``stats.fallback`` naming the first outcome; its times
    include both solves. The fallback is there because each statement stalls on problems the
    other solves (of 300 random problems, the reduced one on 3, the literal one on 4 others).

    Parameters
    ----------
    spec : dc_designer.core.sdp.spec.SdpSpec
        The problem.
    solver_options : dict, optional
        Clarabel settings by name, over :data:`~dc_designer.core.sdp.spec.DEFAULT_SOLVER_OPTIONS`.

    Returns
    -------
    SdpSolution

    Raises
    ------
    ValueError
        An unknown setting.

    """
    solution = _solve_once(spec, solver_options)
    if spec.assembly != 'reduced' or not spec.scale_cost or \
            solution.solver_status not in FALLBACK_SOLVER_STATUSES:
        return solution
    literal = _solve_once(replace(spec, assembly='literal'), solver_options)
    fallback = Fallback(from_assembly='reduced', solver_status=solution.solver_status,
                        iterations=solution.stats.iterations)
    return replace(literal, stats=replace(literal.stats, fallback=fallback),
                   setup_time_s=literal.setup_time_s + solution.setup_time_s,
                   solve_time_s=literal.solve_time_s + solution.solve_time_s)


def solve_fixed_gain(problem, solver_options=None):
    """
    Solve the fixed-gain Lyapunov problem with Clarabel directly.

    An LMI in ``Sigma`` alone: ``n_x (n_x + 1) / 2`` variables, one ``n_x`` cone per vertex,
    the cost scaled to unit max-norm.

    Returns
    -------
    FixedGainSolution
        ``Sigma`` for ``'optimal'`` only.

    """
    K, A, B = (np.asarray(value, dtype=float) for value in (problem.K, problem.A, problem.B))
    V, W, Q, R = (np.asarray(value, dtype=float)
                  for value in (problem.V, problem.W, problem.Q, problem.R))
    m, n_x = A.shape[0], A.shape[1]
    E = symmetric_basis(n_x)
    n_sym = E.shape[-1]
    A_cl = A + B @ K
    conic = ConicProblem(n_sym)
    psd = Lmi(1, n_x, n_sym)
    psd.put(0, 0, E, 0)
    conic.add_lmi(psd)
    # Sigma - A_cl Sigma A_cl' - B V B' - W: the coefficient of entry k is
    # E_k - A_cl,i E_k A_cl,i' (symmetric), the constant -(B V B' + W).
    vertex = Lmi(m, n_x, n_sym)
    vertex.put(0, 0, E[None] - np.einsum('mab,bck,mdc->madk', A_cl, E, A_cl), 0)
    vertex.put_constant(0, 0, -(B @ V @ np.transpose(B, (0, 2, 1)) + W))
    conic.add_lmi(vertex)
    A_conic, b_conic = conic.matrices()
    q, _ = unit_max_norm(np.einsum('ij,ijk->k', Q + K.T @ R @ K, E))
    result = _run(sp.csc_matrix((n_sym, n_sym)), q, A_conic, b_conic, conic.cones,
                  _settings(solver_options, 'reduced'))
    if isinstance(result, BaseException):
        return FixedGainSolution('solver_error')
    status = _STATUS.get(str(result.status), 'solver_error')
    x = np.asarray(result.x, dtype=float)
    if status != 'optimal' or not np.all(np.isfinite(x)):
        return FixedGainSolution(status)
    return FixedGainSolution('optimal', upper_from_entries(x, n_x))
