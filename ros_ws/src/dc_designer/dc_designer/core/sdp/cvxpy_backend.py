"""
The SDPs of :mod:`dc_designer.core.sdp.spec` written in cvxpy: the readable reference.

Each LMI is one ``cp.bmat`` of named variables, as the paper writes it (the literal
statement), solved by Clarabel through cvxpy. Construction (:func:`build_problem`) is apart
from solving so the tests can look at the problem; :func:`solve` and :func:`solve_fixed_gain`
are this backend's part of the protocol of :mod:`dc_designer.core.sdp`. cvxpy compiles the
problem afresh on every call (about 0.1 s for 40 vertices, 90 % of the time), which is why
the direct backend is the default.
"""

from dataclasses import dataclass
import time
from typing import Optional
import warnings

import cvxpy as cp
from dc_common.validation import psd_sqrt
from dc_designer.core.sdp.spec import (DEFAULT_SOLVER_OPTIONS, FixedGainSolution,
                                       SdpSolution, SolverStats, upsilon)
import numpy as np

NAME = 'cvxpy'

# As the Clarabel backend: cvxpy's optimal_inaccurate is Clarabel's AlmostSolved, a stall past
# spec.REQUIRED_ACCURACY (the reduced tolerances); infeasibility at reduced accuracy is
# 'inaccurate', an unbounded objective (excluded by tr((Q + K'RK) Sigma) >= 0) a solver_error.
_STATUS = {
    cp.OPTIMAL: 'optimal',
    cp.OPTIMAL_INACCURATE: 'optimal',
    cp.INFEASIBLE: 'infeasible',
    cp.INFEASIBLE_INACCURATE: 'inaccurate',
}


@dataclass(frozen=True)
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
    """Return the (affine in A, B) vertex LMI matrix of the spec's docstring."""
    n_x, n_u = B.shape
    corner = Sigma - W if slack is None else Sigma - W + slack * np.eye(n_x)
    top = cp.hstack([corner, A @ Sigma + B @ L, B @ V_sqrt])
    middle = cp.hstack([(A @ Sigma + B @ L).T, Sigma, np.zeros((n_x, n_u))])
    bottom = cp.hstack([(B @ V_sqrt).T, np.zeros((n_u, n_x)), np.eye(n_u)])
    return _sym(cp.vstack([top, middle, bottom]))


def build_problem(spec):
    """
    Build the cvxpy problem of ``spec`` (checked by the registry).

    Returns
    -------
    CvxpyProblem

    """
    start = time.perf_counter()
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
    n_x, n_u = spec.n_x, spec.n_u
    n_z = n_x + n_u
    Z1 = cp.Variable((n_z, n_z), symmetric=True, name='Z1')
    Z2 = cp.Variable((n_u, n_u), symmetric=True, name='Z2')
    Z3 = cp.Variable((n_x, n_x), symmetric=True, name='Z3')
    column = cp.vstack([Sigma if spec.z1_block == 'paper' else stats.Sigma, L])
    ups = upsilon(n_x, spec.V, spec.z1_block)
    constraints.append(_sym(cp.bmat([[Z1 - ups, column], [column.T, Sigma]])) >> 0)
    constraints.append(_sym(cp.bmat([[Z3, np.eye(n_x)], [np.eye(n_x), Sigma]])) >> 0)
    shift = L - stats.H.T @ np.linalg.solve(stats.Sigma, np.eye(n_x)) @ Sigma
    constraints.append(_sym(cp.bmat([[Z2, shift], [shift.T, Sigma]])) >> 0)
    Gamma_inv = np.linalg.inv(stats.Gamma)
    V_inv = np.linalg.inv(spec.V)
    return (cp.trace(0.5 * (Gamma_inv + Gamma_inv.T) @ Z1) + cp.trace(V_inv @ Z2)
            + cp.trace(stats.Sigma @ Z3))


def solve_problem(built, solver_options=None):
    """
    Solve a built cvxpy problem with Clarabel.

    Returns
    -------
    SdpSolution
        The variables are returned only when the solver produced values.

    """
    options = dict(DEFAULT_SOLVER_OPTIONS, **(solver_options or {}))
    start = time.perf_counter()
    problem = built.problem
    try:
        with warnings.catch_warnings():
            # cvxpy warns on optimal_inaccurate, which here is the required accuracy met.
            warnings.filterwarnings('ignore', message='Solution may be inaccurate')
            problem.solve(solver=cp.CLARABEL, **options)
    except (cp.error.SolverError, ValueError, ArithmeticError) as error:
        return SdpSolution(status='solver_error', Sigma=None, L=None, objective=None,
                           setup_time_s=built.build_time_s,
                           solve_time_s=time.perf_counter() - start,
                           stats=SolverStats(backend=NAME, solver_status='exception'),
                           message='%s: %s' % (type(error).__name__, error))
    elapsed = time.perf_counter() - start
    solver_stats = problem.solver_stats
    stats = SolverStats(
        backend=NAME, solver_status=str(problem.status),
        iterations=None if solver_stats is None else solver_stats.num_iters,
        solver_time_s=None if solver_stats is None else solver_stats.solve_time,
        compile_time_s=getattr(problem, 'compilation_time', None))
    has_values = built.Sigma.value is not None and built.L.value is not None
    Sigma = np.array(built.Sigma.value) if has_values else None
    if Sigma is not None:
        Sigma = 0.5 * (Sigma + Sigma.T)
    return SdpSolution(
        status=_STATUS.get(problem.status, 'solver_error'), Sigma=Sigma,
        L=np.array(built.L.value) if has_values else None,
        objective=float(problem.value) if has_values and problem.value is not None else None,
        setup_time_s=built.build_time_s, solve_time_s=elapsed, stats=stats,
        slacks=(np.clip(np.array(built.slacks.value), 0.0, None)
                if has_values and built.slacks is not None else None))


def solve(spec, solver_options=None):
    """Build and solve ``spec`` (the backend protocol of :mod:`dc_designer.core.sdp`)."""
    return solve_problem(build_problem(spec), solver_options)


def solve_fixed_gain(problem, solver_options=None):
    """
    Solve the fixed-gain Lyapunov problem in cvxpy (the project's tolerances).

    Returns
    -------
    FixedGainSolution
        ``Sigma`` when the solve is optimal.

    """
    K, A, B = problem.K, problem.A, problem.B
    n_x = A.shape[1]
    Sigma = cp.Variable((n_x, n_x), symmetric=True)
    constraints = [Sigma >> 0]
    for A_i, B_i in zip(A, B):
        A_cl = A_i + B_i @ K
        residual = Sigma - A_cl @ Sigma @ A_cl.T - B_i @ problem.V @ B_i.T - problem.W
        constraints.append(0.5 * (residual + residual.T) >> 0)
    cost = cp.trace((problem.Q + K.T @ problem.R @ K) @ Sigma)
    lyapunov = cp.Problem(cp.Minimize(cost), constraints)
    try:
        with warnings.catch_warnings():
            warnings.filterwarnings('ignore', message='Solution may be inaccurate')
            lyapunov.solve(solver=cp.CLARABEL,
                           **dict(DEFAULT_SOLVER_OPTIONS, **(solver_options or {})))
    except (cp.error.SolverError, ValueError, ArithmeticError):
        return FixedGainSolution('solver_error')
    status = _STATUS.get(lyapunov.status, 'solver_error')
    if status != 'optimal' or Sigma.value is None:
        return FixedGainSolution(status)
    return FixedGainSolution('optimal', 0.5 * (Sigma.value + Sigma.value.T))
