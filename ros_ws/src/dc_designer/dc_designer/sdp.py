r"""
The paper's semidefinite programs, written in cvxpy (the readable reference).

Variables ``Sigma = Sigma'`` (the state covariance bound), ``L = K Sigma`` and
``Z0 >= L Sigma^-1 L'``. For vertices ``(A_i, B_i)``, ``i = 1..m``:

**Robust LQR** (paper eq. "Robust LQR problem controllability"; LQR about a point is the
case ``m = 1``)

.. math::

    \min\ \mathrm{tr}(Q \Sigma) + \mathrm{tr}(R Z_0)
    \quad \text{s.t.}\quad \Sigma \succeq \sigma_{min} I,\quad
    \begin{bmatrix} Z_0 & L \\ L^\top & \Sigma \end{bmatrix} \succeq 0,\quad
    \begin{bmatrix} \Sigma - W & A_i \Sigma + B_i L & B_i V^{1/2} \\
                    \cdot & \Sigma & 0 \\ \cdot & 0 & I \end{bmatrix} \succeq 0.

The vertex LMI is the paper's ``[[Sigma - B V B' - W, A Sigma + B L], [., Sigma]] >= 0``
with the ``B V B'`` term moved into a third block row by a Schur complement, which makes it
affine in ``(A_i, B_i)``: holding at the hull's vertices it holds on the whole hull.

**Data-conforming robust LQR** (paper eq. "state-input-data-conforming Robust LQR problem")
adds ``gamma {tr(Gamma_data^-1 Z1) + tr(V^-1 Z2) + tr(Sigma_data Z3)}`` to the objective and

.. math::

    \begin{bmatrix} Z_1 - \mathcal V & [\Sigma; L] \\ [\Sigma, L^\top] & \Sigma \end{bmatrix}
    \succeq 0,\quad
    \begin{bmatrix} Z_3 & I \\ I & \Sigma \end{bmatrix} \succeq 0,\quad
    \begin{bmatrix} Z_2 & L - H^\top \Sigma_{data}^{-1} \Sigma \\ \cdot & \Sigma
    \end{bmatrix} \succeq 0,

with ``V_cal = blkdiag(0_{n_x}, V)``. ``gamma = 0`` leaves the robust problem (the ``Z``
blocks are then free). The authors' variant (DESIGN.md section 5 item 2) uses
``[Sigma_data; L]`` in the ``Z1`` block and ``Upsilon = blkdiag(V, 0_{n_x})``.

Construction (:func:`build_problem`) is separate from solving (:func:`solve_problem`) so a
faster backend can slot in behind :func:`solve_spec` with this one as the reference.
"""

from dataclasses import dataclass, field
import time
from typing import Optional

import cvxpy as cp
from dc_designer.moments import DataStatistics
import numpy as np

FORMULATIONS = ('lqr', 'robust', 'dc')
Z1_BLOCKS = ('paper', 'published')
ASSEMBLIES = ('reduced', 'literal')


@dataclass
class SdpSpec:
    """
    Everything that defines one SDP instance.

    Attributes
    ----------
    formulation : {'lqr', 'robust', 'dc'}
    A : ndarray, shape (m, n_x, n_x)
    B : ndarray, shape (m, n_x, n_u)
        The vertices (one for ``'lqr'``).
    Q, R, V, W : ndarray
        Weights and the design's noise covariances.
    gamma : float
        Regularisation weight (``'dc'`` only).
    stats : DataStatistics or None
        Data moments (``'dc'`` only).
    z1_block : {'paper', 'published'}
        The paper's ``Z1`` block, or the authors' (``[Sigma_data; L]``, ``blkdiag(V, 0)``).
    sigma_min : float
        Margin making ``Sigma > 0`` a closed constraint ``Sigma >= sigma_min I``.
    slack_penalty : float or None
        ``None``: strict vertex LMIs. A number ``rho``: soft LMIs, a slack ``s_i >= 0`` per
        vertex added as ``s_i I`` to the ``Sigma - W`` block, and ``rho * sum(s_i)`` added
        to the objective (see :mod:`dc_designer.relax`).
    assembly : {'reduced', 'literal'}
        How the direct Clarabel backend states the problem (the cvxpy reference always
        states the literal one; both have the same optimum). ``'reduced'``: each vertex LMI
        after the Schur complement of its identity block, ``2 n_x`` square instead of
        ``2 n_x + n_u``, with ``B V B'`` moved into the constant, and the cost scaled to unit
        max-norm (fewer interior-point iterations; see :mod:`dc_designer.sdp_clarabel`).
        ``'literal'``: the LMIs as the paper writes them and the cost unscaled, which is what
        a modelling layer such as JuMP hands the solver; the published mode uses it, because
        its gains are read from the iterates of infeasible solves, which depend on the
        solver's path.

    """

    formulation: str
    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    V: np.ndarray
    W: np.ndarray
    gamma: float = 0.0
    stats: Optional[DataStatistics] = None
    z1_block: str = 'paper'
    sigma_min: float = 1e-6
    slack_penalty: Optional[float] = None
    assembly: str = 'reduced'

    @property
    def n_x(self):
        """Return the state dimension."""
        return self.A.shape[1]

    @property
    def n_u(self):
        """Return the input dimension."""
        return self.B.shape[2]

    @property
    def n_vertices(self):
        """Return the number of vertices."""
        return self.A.shape[0]


@dataclass
class SdpSolution:
    """
    What a backend returns: status in the project's vocabulary, variables, statistics.

    ``Sigma`` and ``L`` are ``None`` unless the solver returned values (it does not for an
    infeasible problem through cvxpy).
    """

    status: str
    Sigma: Optional[np.ndarray]
    L: Optional[np.ndarray]
    objective: Optional[float]
    solver_status: str
    setup_time_s: float
    solve_time_s: float
    stats: dict = field(default_factory=dict)
    message: Optional[str] = None
    slacks: Optional[np.ndarray] = None


@dataclass
class CvxpyProblem:
    """A built cvxpy problem and handles to its variables."""

    problem: cp.Problem
    Sigma: cp.Variable
    L: cp.Variable
    build_time_s: float
    slacks: Optional[cp.Variable] = None


def _sym(block):
    """Symmetrise a block expression so cvxpy accepts it as a PSD constraint argument."""
    return 0.5 * (block + block.T)


def vertex_lmi(Sigma, L, A, B, V_sqrt, W, slack=None):
    """Return the (affine in A, B) vertex LMI matrix of the module docstring."""
    n_x, n_u = B.shape
    corner = Sigma - W if slack is None else Sigma - W + slack * np.eye(n_x)
    top = cp.hstack([corner, A @ Sigma + B @ L, B @ V_sqrt])
    middle = cp.hstack([(A @ Sigma + B @ L).T, Sigma, np.zeros((n_x, n_u))])
    bottom = cp.hstack([(B @ V_sqrt).T, np.zeros((n_u, n_x)), np.eye(n_u)])
    return _sym(cp.vstack([top, middle, bottom]))


def psd_sqrt(matrix):
    """Return the symmetric square root of a PSD matrix."""
    vals, vecs = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return (vecs * np.sqrt(np.clip(vals, 0.0, None))) @ vecs.T


def build_problem(spec):
    """
    Build the cvxpy problem of ``spec``.

    Returns
    -------
    CvxpyProblem

    """
    start = time.perf_counter()
    if spec.formulation not in FORMULATIONS:
        raise ValueError('formulation: expected one of %s but found %r'
                         % (FORMULATIONS, spec.formulation))
    n_x, n_u = spec.n_x, spec.n_u
    Sigma = cp.Variable((n_x, n_x), symmetric=True, name='Sigma')
    L = cp.Variable((n_u, n_x), name='L')
    Z0 = cp.Variable((n_u, n_u), symmetric=True, name='Z0')
    V_sqrt = psd_sqrt(spec.V)
    constraints = [
        Sigma >> spec.sigma_min * np.eye(n_x),
        _sym(cp.bmat([[Z0, L], [L.T, Sigma]])) >> 0,
    ]
    slacks = None
    if spec.slack_penalty is not None:
        slacks = cp.Variable(spec.n_vertices, nonneg=True, name='slack')
        # Every strictly feasible Sigma satisfies Sigma >= W (the vertex LMI implies it);
        # stating it keeps the slack from buying a smaller Sigma at every vertex.
        constraints.append(Sigma - spec.W >> 0)
    for index, (A_i, B_i) in enumerate(zip(spec.A, spec.B)):
        slack = None if slacks is None else slacks[index]
        constraints.append(vertex_lmi(Sigma, L, A_i, B_i, V_sqrt, spec.W, slack) >> 0)
    objective = cp.trace(spec.Q @ Sigma) + cp.trace(spec.R @ Z0)
    if slacks is not None:
        objective = objective + spec.slack_penalty * cp.sum(slacks)
    if spec.formulation == 'dc':
        objective = objective + spec.gamma * _dc_regulariser_terms(spec, Sigma, L, constraints)
    problem = cp.Problem(cp.Minimize(objective), constraints)
    return CvxpyProblem(problem=problem, Sigma=Sigma, L=L,
                        build_time_s=time.perf_counter() - start, slacks=slacks)


def _dc_regulariser_terms(spec, Sigma, L, constraints):
    """Append the DC LMIs to ``constraints`` and return the regulariser expression."""
    stats = spec.stats
    if stats is None:
        raise ValueError('stats: the dc formulation needs the data statistics')
    n_x, n_u = spec.n_x, spec.n_u
    n_z = n_x + n_u
    Z1 = cp.Variable((n_z, n_z), symmetric=True, name='Z1')
    Z2 = cp.Variable((n_u, n_u), symmetric=True, name='Z2')
    Z3 = cp.Variable((n_x, n_x), symmetric=True, name='Z3')
    if spec.z1_block == 'paper':
        upsilon = np.zeros((n_z, n_z))
        upsilon[n_x:, n_x:] = spec.V
        column = cp.vstack([Sigma, L])
    elif spec.z1_block == 'published':
        # Authors' code: V in the leading block and Sigma_data in place of Sigma.
        upsilon = np.zeros((n_z, n_z))
        upsilon[:n_u, :n_u] = spec.V
        column = cp.vstack([stats.Sigma, L])
    else:
        raise ValueError('z1_block: expected one of %s but found %r'
                         % (Z1_BLOCKS, spec.z1_block))
    constraints.append(_sym(cp.bmat([[Z1 - upsilon, column], [column.T, Sigma]])) >> 0)
    constraints.append(_sym(cp.bmat([[Z3, np.eye(n_x)], [np.eye(n_x), Sigma]])) >> 0)
    shift = L - stats.H.T @ np.linalg.solve(stats.Sigma, np.eye(n_x)) @ Sigma
    constraints.append(_sym(cp.bmat([[Z2, shift], [shift.T, Sigma]])) >> 0)
    Gamma_inv = np.linalg.inv(stats.Gamma)
    V_inv = np.linalg.inv(spec.V)
    return (cp.trace(0.5 * (Gamma_inv + Gamma_inv.T) @ Z1) + cp.trace(V_inv @ Z2)
            + cp.trace(stats.Sigma @ Z3))


def dc_regulariser_value(Sigma, L, stats, V, z1_block='paper'):
    """
    Evaluate the DC regulariser at the smallest ``Z1, Z2, Z3`` that ``(Sigma, L)`` admit.

    Those are the Schur complements of the three DC LMIs:
    ``Z1 = upsilon + c Sigma^-1 c'`` (``c = [Sigma; L]`` or ``[Sigma_data; L]``),
    ``Z2 = s Sigma^-1 s'`` with ``s = L - H' Sigma_data^-1 Sigma``, ``Z3 = Sigma^-1``.
    """
    n_x, n_u = Sigma.shape[0], L.shape[0]
    n_z = n_x + n_u
    Sigma_inv = np.linalg.inv(Sigma)
    upsilon = np.zeros((n_z, n_z))
    if z1_block == 'paper':
        upsilon[n_x:, n_x:] = V
        column = np.vstack([Sigma, L])
    else:
        upsilon[:n_u, :n_u] = V
        column = np.vstack([stats.Sigma, L])
    Z1 = upsilon + column @ Sigma_inv @ column.T
    shift = L - stats.H.T @ np.linalg.solve(stats.Sigma, Sigma)
    Z2 = shift @ Sigma_inv @ shift.T
    Z3 = Sigma_inv
    return float(np.trace(np.linalg.solve(stats.Gamma, Z1)) + np.trace(np.linalg.solve(V, Z2))
                 + np.trace(stats.Sigma @ Z3))


# Clarabel's defaults stop at 1e-8; the gain K = L Sigma^-1 sits on a flat (quadratic)
# optimum, so its error is about the square root of the objective's: 1e-9 keeps K within
# ~5e-5 of the Riccati gain (test_sdp.py) at one or two extra iterations.
DEFAULT_SOLVER_OPTIONS = {'tol_gap_abs': 1e-9, 'tol_gap_rel': 1e-9, 'tol_feas': 1e-9}

_CVXPY_STATUS = {
    cp.OPTIMAL: 'optimal',
    cp.OPTIMAL_INACCURATE: 'inaccurate',
    cp.INFEASIBLE: 'infeasible',
    cp.INFEASIBLE_INACCURATE: 'infeasible',
}


def solve_problem(built, solver_options=None):
    """
    Solve a built cvxpy problem with Clarabel.

    Returns
    -------
    SdpSolution
        ``status`` is ``optimal``, ``inaccurate``, ``infeasible`` or ``solver_error``;
        the variables are returned only when the solver produced values.

    """
    options = dict(DEFAULT_SOLVER_OPTIONS, **(solver_options or {}))
    start = time.perf_counter()
    problem = built.problem
    try:
        problem.solve(solver=cp.CLARABEL, **options)
    except (cp.error.SolverError, ValueError, ArithmeticError) as error:
        return SdpSolution(status='solver_error', Sigma=None, L=None, objective=None,
                           solver_status='exception', setup_time_s=built.build_time_s,
                           solve_time_s=time.perf_counter() - start,
                           message='%s: %s' % (type(error).__name__, error))
    elapsed = time.perf_counter() - start
    status = _CVXPY_STATUS.get(problem.status, 'solver_error')
    stats = {'solver': 'CLARABEL', 'backend': 'cvxpy', 'solver_status': problem.status}
    solver_stats = problem.solver_stats
    if solver_stats is not None:
        stats['iterations'] = solver_stats.num_iters
        stats['solver_time_s'] = solver_stats.solve_time
    compile_time = getattr(problem, 'compilation_time', None)
    if compile_time is not None:
        stats['compile_time_s'] = compile_time
    has_values = built.Sigma.value is not None and built.L.value is not None
    Sigma = np.array(built.Sigma.value) if has_values else None
    if Sigma is not None:
        Sigma = 0.5 * (Sigma + Sigma.T)
    return SdpSolution(
        status=status, Sigma=Sigma, L=np.array(built.L.value) if has_values else None,
        objective=float(problem.value) if has_values and problem.value is not None else None,
        solver_status=str(problem.status), setup_time_s=built.build_time_s,
        solve_time_s=elapsed, stats=stats,
        slacks=(np.clip(np.array(built.slacks.value), 0.0, None)
                if has_values and built.slacks is not None else None))


def solve_spec(spec, backend='cvxpy', solver_options=None):
    """
    Build and solve ``spec`` with the named backend.

    ``'cvxpy'`` is the reference; ``'clarabel'`` assembles the same problem for Clarabel
    directly (:mod:`dc_designer.sdp_clarabel`).
    """
    if backend == 'clarabel':
        from dc_designer.sdp_clarabel import solve_spec_clarabel

        return solve_spec_clarabel(spec, solver_options)
    if backend != 'cvxpy':
        raise ValueError("backend: expected 'cvxpy' or 'clarabel' but found %r" % (backend,))
    return solve_problem(build_problem(spec), solver_options)
