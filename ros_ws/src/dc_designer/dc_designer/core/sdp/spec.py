r"""
What an SDP backend is given and what it returns: the problem statement, shared by all.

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
blocks are then free). The authors' variant (``docs/numerics.md``) uses ``[Sigma_data; L]``
in the ``Z1`` block and ``Upsilon = blkdiag(V, 0_{n_x})``.

**Soft** problems (``slack_penalty`` set) add a slack ``s_i >= 0`` per vertex as ``s_i I`` to
the ``Sigma - W`` block, ``Sigma >= W``, and ``rho sum(s_i)`` to the objective.

**The fixed-gain Lyapunov problem** (:class:`FixedGainProblem`): for a fixed ``K`` the
quadratic-stability condition is an LMI in ``Sigma`` alone, ``Sigma >= A_cl Sigma A_cl' +
B V B' + W`` at every vertex (``A_cl = A_i + B_i K``); minimise ``tr((Q + K'RK) Sigma)``.

Every backend (a module ``*_backend`` of this package, :mod:`dc_designer.core.sdp`) states
these same problems and answers in the vocabulary below.
"""

from dataclasses import dataclass
from typing import Optional

from dc_designer.core.moments import DataStatistics
import numpy as np

FORMULATIONS = ('lqr', 'robust', 'dc')
Z1_BLOCKS = ('paper', 'published')
ASSEMBLIES = ('reduced', 'literal')
# Two accuracies (docs/numerics.md section 5). Clarabel aims for TARGET_ACCURACY on the gap
# and the feasibility (tol_*): the gain K = L Sigma^-1 sits on a flat optimum, so its error is
# about the square root of the objective's, and 1e-9 keeps K within ~5e-5 of the Riccati gain
# (test_sdp_backends.py). A solve counts as optimal once it has REQUIRED_ACCURACY (the
# reduced_tol_*: Clarabel then says AlmostSolved), because the paper example's problems stall
# between 1e-10 and a few 1e-9 (tools/solver_margin.py), so a status decided at 1e-9 is decided
# by rounding and flips with the CPU. A stall short of the requirement stays 'inaccurate'.
TARGET_ACCURACY = 1e-9
REQUIRED_ACCURACY = 1e-7
DEFAULT_SOLVER_OPTIONS = {
    'tol_gap_abs': TARGET_ACCURACY, 'tol_gap_rel': TARGET_ACCURACY, 'tol_feas': TARGET_ACCURACY,
    'reduced_tol_gap_abs': REQUIRED_ACCURACY, 'reduced_tol_gap_rel': REQUIRED_ACCURACY,
    'reduced_tol_feas': REQUIRED_ACCURACY,
}


@dataclass(frozen=True)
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
        ``None``: strict vertex LMIs; a number ``rho``: the soft problem.
    assembly : {'reduced', 'literal'}
        How the direct Clarabel backend states the problem (the cvxpy backend always states
        the literal one; both have the same optimum). ``'reduced'``: each vertex LMI after
        the Schur complement of its identity block, ``2 n_x`` square instead of ``2 n_x +
        n_u``, with ``B V B'`` moved into the constant, and the cost scaled to unit
        max-norm. ``'literal'``: each vertex LMI as the ``2 n_x + n_u`` block with the
        ``B_i V^1/2`` row and the cost unscaled, what a modelling layer hands the solver;
        ``reduced`` is also the authors' statement (their Julia code and the paper write the
        2x2 block).
    scale_cost : bool
        The reduced assembly scales the cost to unit max-norm and, when it stalls, solves
        the literal one (the project's path). ``False``: neither, the cost as stated and one
        solve: the authors' statement, for the published mode, whose gains are read from the
        iterates of infeasible solves, which depend on the solver's path.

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
    scale_cost: bool = True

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

    @property
    def uses_dc_blocks(self):
        """Return whether the DC LMIs enter (``'dc'`` with ``gamma != 0``)."""
        return self.formulation == 'dc' and self.gamma != 0

    def check(self):
        """Raise ``ValueError`` naming the field for a spec no backend can state."""
        if self.formulation not in FORMULATIONS:
            raise ValueError('formulation: expected one of %s but found %r'
                             % (FORMULATIONS, self.formulation))
        if self.assembly not in ASSEMBLIES:
            raise ValueError('assembly: expected one of %s but found %r'
                             % (ASSEMBLIES, self.assembly))
        if self.formulation == 'dc':
            if self.stats is None:
                raise ValueError('stats: the dc formulation needs the data statistics')
            if self.z1_block not in Z1_BLOCKS:
                raise ValueError('z1_block: expected one of %s but found %r'
                                 % (Z1_BLOCKS, self.z1_block))


@dataclass(frozen=True)
class FixedGainProblem:
    """The fixed-gain Lyapunov problem of the module docstring (vertices ``A``, ``B``)."""

    K: np.ndarray
    A: np.ndarray
    B: np.ndarray
    V: np.ndarray
    W: np.ndarray
    Q: np.ndarray
    R: np.ndarray


@dataclass(frozen=True)
class Fallback:
    """A reduced solve that stalled and was repeated in the literal statement."""

    from_assembly: str
    solver_status: str
    iterations: Optional[int]

    def to_json_dict(self):
        """Return the ``solver['fallback']`` object."""
        return {'from': self.from_assembly, 'solver_status': self.solver_status,
                'iterations': self.iterations}


@dataclass(frozen=True)
class ConstraintGeneration:
    """
    The rounds of a design whose hull was not enumerated (``design_on_models``).

    Attributes
    ----------
    rounds : int
        SDP solves.
    initial_points, final_points : int
        Models the first and the last solve constrained.
    of_points : int
        Models checked after every solve (all of the data's).
    converged : bool
        The last solve's gain passed at every model checked, or no solve was optimal
        (then the first unsolved subset settles the verdict: more constraints cannot help).

    """

    rounds: int
    initial_points: int
    final_points: int
    of_points: int
    converged: bool

    def to_json_dict(self):
        """Return the fields as a dict."""
        return {'rounds': self.rounds, 'initial_points': self.initial_points,
                'final_points': self.final_points, 'of_points': self.of_points,
                'converged': self.converged}


@dataclass(frozen=True)
class SolverStats:
    """
    What the solver said about one solve (``None`` fields were not reported).

    ``to_json_dict`` is the ``solver`` object of ``design --json``.
    """

    backend: str
    solver_status: str
    solver: str = 'CLARABEL'
    iterations: Optional[int] = None
    solver_time_s: Optional[float] = None
    compile_time_s: Optional[float] = None
    assembly: Optional[str] = None
    cost_scale: Optional[float] = None
    fallback: Optional[Fallback] = None
    constraint_generation: Optional[ConstraintGeneration] = None

    def to_json_dict(self):
        """Return the statistics as a dict, in a fixed order, without unreported fields."""
        fields = (('solver', self.solver), ('backend', self.backend),
                  ('solver_status', self.solver_status), ('iterations', self.iterations),
                  ('solver_time_s', self.solver_time_s),
                  ('compile_time_s', self.compile_time_s), ('assembly', self.assembly),
                  ('cost_scale', self.cost_scale),
                  ('fallback', None if self.fallback is None else
                   self.fallback.to_json_dict()),
                  ('constraint_generation', None if self.constraint_generation is None else
                   self.constraint_generation.to_json_dict()))
        return {key: value for key, value in fields if value is not None}


@dataclass(frozen=True)
class Iterate:
    """The solver's last iterate of a solve that did not succeed (diagnosis, never a gain)."""

    Sigma: np.ndarray
    L: np.ndarray
    slacks: Optional[np.ndarray] = None


@dataclass(frozen=True)
class SdpSolution:
    """
    What a backend returns: status in the project's vocabulary, variables, statistics.

    ``status`` is one of ``'optimal'``, ``'inaccurate'``, ``'infeasible'``,
    ``'solver_error'`` (of :data:`dc_designer.core.results.STATUSES`).

    ``Sigma``, ``L``, ``objective`` and ``slacks`` are set for ``optimal`` and ``inaccurate``
    only; ``iterate`` may hold the solver's last iterate otherwise. ``setup_time_s`` is the
    assembly, ``solve_time_s`` the solver call.
    """

    status: str
    Sigma: Optional[np.ndarray]
    L: Optional[np.ndarray]
    objective: Optional[float]
    setup_time_s: float
    solve_time_s: float
    stats: SolverStats
    message: Optional[str] = None
    slacks: Optional[np.ndarray] = None
    iterate: Optional[Iterate] = None

    @property
    def solver_status(self):
        """Return the solver's own status text."""
        return self.stats.solver_status


@dataclass(frozen=True)
class FixedGainSolution:
    """What a backend returns for a :class:`FixedGainProblem`: ``Sigma`` for optimal only."""

    status: str
    Sigma: Optional[np.ndarray] = None


def upsilon(n_x, V, z1_block):
    """
    Return the constant ``Upsilon`` of the ``Z1`` LMI ``[[Z1 - Upsilon, c], [c', Sigma]]``.

    ``blkdiag(0_{n_x}, V)`` in the paper (with ``c = [Sigma; L]``); ``blkdiag(V, 0_{n_x})``
    in the authors' code (with ``c = [Sigma_data; L]``).
    """
    n_u = V.shape[0]
    matrix = np.zeros((n_x + n_u, n_x + n_u))
    if z1_block == 'paper':
        matrix[n_x:, n_x:] = V
    else:
        matrix[:n_u, :n_u] = V
    return matrix


def dc_regulariser_value(Sigma, L, stats, V, z1_block='paper'):
    """
    Evaluate the DC regulariser at the smallest ``Z1, Z2, Z3`` that ``(Sigma, L)`` admit.

    Those are the Schur complements of the three DC LMIs:
    ``Z1 = upsilon + c Sigma^-1 c'`` (``c = [Sigma; L]`` or ``[Sigma_data; L]``),
    ``Z2 = s Sigma^-1 s'`` with ``s = L - H' Sigma_data^-1 Sigma``, ``Z3 = Sigma^-1``.
    """
    Sigma_inv = np.linalg.inv(Sigma)
    column = np.vstack([Sigma if z1_block == 'paper' else stats.Sigma, L])
    Z1 = upsilon(Sigma.shape[0], V, z1_block) + column @ Sigma_inv @ column.T
    shift = L - stats.H.T @ np.linalg.solve(stats.Sigma, Sigma)
    Z2 = shift @ Sigma_inv @ shift.T
    Z3 = Sigma_inv
    return float(np.trace(np.linalg.solve(stats.Gamma, Z1)) + np.trace(np.linalg.solve(V, Z2))
                 + np.trace(stats.Sigma @ Z3))
