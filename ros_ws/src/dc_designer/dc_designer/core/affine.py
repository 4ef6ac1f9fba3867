r"""
The paper's two-stage extension to nonzero means: a constant input ``u_bar`` after ``K``.

The design problems assume zero-mean state-input distributions. The paper's Remark after the
data-conforming problem relaxes that: with ``mu_des = [x_bar; u_mean]`` the cost is quadratic
in the means, which obey the certainty-equivalence mean dynamics
``x_bar = (A + B K) x_bar + B u_bar``; so, first ``K`` and ``Sigma`` (the SDP), then the
``u_bar`` of the policy ``u = K x + u_bar + v`` that minimises the cost, repeated.

Stage two here (``docs/numerics.md`` §14). With the policy's mean input
``u_mean = K x_bar + u_bar``, ``mu = [x_bar; u_mean]`` and ``Gamma`` the design covariance of
``(Sigma, K, V)``:

.. math::

    \min_{\bar u} \; \bar x^\top Q \bar x + u_m^\top R u_m
        + \gamma (\mu - \mu_d)^\top (\Gamma_d^{-1} + \Gamma^{-1}) (\mu - \mu_d)
    \quad \text{s.t.} \quad \bar x = A \bar x + B u_m + c,

the mean term of the Jeffreys divergence between ``N(mu, Gamma)`` and the data's
``N(mu_d, Gamma_d)`` (its covariance terms do not depend on ``u_bar``, and the covariance part
of the cost is stage one's). ``(A, B, c)`` is the certainty-equivalence mean model: the
statistical linearisation of the model's drift ``f`` over ``N(mu, Gamma)`` (unscented points,
exact for the quadratic terms of the built-in plants), so ``c`` carries the mean the noise
drives through the nonlinearity, which a linear model at the origin has not. For fixed
``(A, B, c)`` the problem is a least-squares problem in ``u_bar`` (closed form). It is
iterated to a fixed point, each round re-linearising at the new ``mu`` and closing the
moments (``Sigma`` the Lyapunov covariance of ``A + B K`` with noise ``B V B' + W``), damped;
a round with ``A + B K`` not Schur stable, or no fixed point within the rounds, keeps
``u_bar = 0``.

The fixed point is a model's prediction. :func:`guard_offset` then compares ``(K, alpha
u_bar)`` for ``alpha`` in ``(1, 1/2, 1/4)`` with ``(K, 0)`` on paired rollouts of the design's
model (common random numbers) and keeps the cheapest step that passes the acceptance test's
rule (no divergence, a lower median cost, cheaper in more than half of them): otherwise the
policy stays linear, so the extension never replaces the linear design by one its own
rollouts found worse. Both statements are about those rollouts, not a proof for the plant.
"""

from dataclasses import dataclass, field
import time

from dc_common.validation import check_psd
from dc_designer.core.acceptance import paired_starts, rollout_costs
from dc_designer.core.moments import design_covariance
import numpy as np
from scipy.linalg import solve_discrete_lyapunov

OFFSET_MODES = ('zero', 'two_stage')
# Fixed-point rounds, damping and tolerance of stage two (docs/numerics.md §14).
DEFAULT_ROUNDS = 3000
DEFAULT_DAMPING = 0.5
DEFAULT_TOL = 1e-9
# The steps along stage two's u_bar the guard tries (the acceptance test's first three).
GUARD_STEPS = (1.0, 0.5, 0.25)


def check_offset_mode(value, name='offset'):
    """Return ``value`` if it is an offset mode, else raise naming ``name``."""
    if value not in OFFSET_MODES:
        raise ValueError('%s: expected one of %s but found %r' % (name, OFFSET_MODES, value))
    return value


@dataclass(frozen=True)
class OffsetDesign:
    """
    Stage two's outcome, with its provenance.

    Attributes
    ----------
    status : str
        ``'applied'`` (``u_bar`` kept), ``'refused'`` (the rollouts found it no better),
        ``'no_fixed_point'`` (rounds exhausted or an unstable mean model), ``'bad_input'``.
    u_bar : ndarray, shape (n_u,)
        The policy's constant input: the candidate when applied, else zeros.
    candidate : ndarray or None
        Stage two's solution before the rollouts judged it.
    x_bar : ndarray or None
        The mean state the mean model predicts under the candidate.
    predicted_cost_zero, predicted_cost : float or None
        The stage-two objective at ``u_bar = 0`` and at the candidate (same mean model).
    rounds : int
        Fixed-point rounds run.
    gamma : float
        Weight of the mean term.
    guard : dict
        The paired rollouts: ``rollouts``, ``horizon``, ``seed``, ``median_cost_zero``,
        ``median_cost``, ``wins``, ``diverged_zero``, ``diverged``.
    reason : str or None
        Why the candidate was not applied.
    elapsed_s : float

    """

    status: str
    u_bar: np.ndarray
    candidate: np.ndarray = None
    x_bar: np.ndarray = None
    predicted_cost_zero: float = None
    predicted_cost: float = None
    rounds: int = 0
    gamma: float = 0.0
    guard: dict = field(default_factory=dict)
    reason: str = None
    elapsed_s: float = 0.0

    @property
    def applied(self):
        """Tell whether the policy carries a nonzero ``u_bar``."""
        return self.status == 'applied'

    def to_json_dict(self):
        """Return a JSON-serialisable summary."""
        def listed(array):
            return None if array is None else [float(v) for v in np.ravel(array)]
        return {'status': self.status, 'u_bar': listed(self.u_bar),
                'candidate': listed(self.candidate), 'x_bar': listed(self.x_bar),
                'predicted_cost_zero': self.predicted_cost_zero,
                'predicted_cost': self.predicted_cost, 'rounds': int(self.rounds),
                'gamma': float(self.gamma), 'guard': dict(self.guard), 'reason': self.reason,
                'elapsed_s': float(self.elapsed_s)}


def unscented_points(mu, Gamma):
    """
    Return the ``2 n`` symmetric unscented points of ``N(mu, Gamma)``, equally weighted.

    ``mu +- sqrt(n) L e_i`` with ``L L' = Gamma``: their mean is ``mu`` and their covariance
    ``Gamma``, so the mean of a quadratic function over them is its exact expectation.
    """
    n = len(mu)
    scale = np.sqrt(n)
    values, vectors = np.linalg.eigh(0.5 * (Gamma + Gamma.T))
    root = vectors * np.sqrt(np.clip(values, 0.0, None))
    return np.vstack([mu + scale * root.T, mu - scale * root.T])


def mean_model(drift, mu, Gamma, n_x):
    """
    Return the statistical linearisation ``(A, B, c)`` of ``drift`` over ``N(mu, Gamma)``.

    ``E f(z) = A x_bar + B u_mean + c`` at ``mu`` and ``[A B]`` the least-squares slope of
    ``f`` over the unscented points (``c`` holds the mean the nonlinearity adds).
    """
    points = unscented_points(mu, Gamma)
    values = drift(points[:, :n_x], points[:, n_x:])
    mean = values.mean(axis=0)
    slope = np.linalg.lstsq(points - mu, values - mean, rcond=None)[0].T
    A, B = slope[:, :n_x], slope[:, n_x:]
    return A, B, mean - slope @ mu


def _mean_quadratic(A, B, c, K, S, M, gamma, mu_data):
    """Return the closed-form minimiser ``u_bar`` and the affine map ``u_bar -> mu``."""
    n_x, n_u = K.shape[1], K.shape[0]
    closed = np.eye(n_x) - A - B @ K
    G = np.linalg.solve(closed, B)
    h = np.linalg.solve(closed, c)
    P = np.vstack([G, K @ G + np.eye(n_u)])
    p = np.concatenate([h, K @ h])
    weight = S + gamma * M
    u_bar = -np.linalg.solve(P.T @ weight @ P, P.T @ (S @ p + gamma * M @ (p - mu_data)))
    return u_bar, P, p


def _objective(mu, S, M, gamma, mu_data):
    gap = mu - mu_data
    return float(mu @ S @ mu + gamma * gap @ M @ gap)


def stage_two(drift, K, Sigma, V, W, Q, R, gamma, mu_data, Gamma_data, rounds=DEFAULT_ROUNDS,
              damping=DEFAULT_DAMPING, tol=DEFAULT_TOL):
    """
    Solve stage two for ``u_bar`` by the damped fixed point of the module's docstring.

    Parameters
    ----------
    drift : callable
        ``f(X (P, n_x), U (P, n_u)) -> (P, n_x)``, the design model's noise-free dynamics.
    K : ndarray, shape (n_u, n_x)
        Stage one's gain.
    Sigma : ndarray, shape (n_x, n_x)
        Stage one's covariance: the first round's.
    V, W, Q, R : ndarray
        Exploration and process noise covariances, cost weights.
    gamma : float
        Weight of the mean term (the design's data-conforming weight; 0 for robust, LQR).
    mu_data : ndarray, shape (n_x + n_u,)
        The data's state-input mean.
    Gamma_data : ndarray
        The data's state-input covariance (positive definite).
    rounds, damping, tol : int, float, float
        Most rounds, the damping of each update, the largest change that ends them.

    Returns
    -------
    u_bar, x_bar : ndarray or None
        ``None`` with no fixed point.
    rounds : int
    objective_zero, objective : float or None
        The objective at ``u_bar = 0`` (first round's model) and at the fixed point.
    reason : str or None

    """
    n_u, n_x = K.shape
    S = np.zeros((n_x + n_u, n_x + n_u))
    S[:n_x, :n_x] = Q
    S[n_x:, n_x:] = R
    data_precision = np.linalg.inv(Gamma_data)
    u_bar = np.zeros(n_u)
    x_bar = np.zeros(n_x)
    objective_zero = None
    for round_ in range(1, rounds + 1):
        Gamma = design_covariance(Sigma, K, V)
        M = data_precision + np.linalg.pinv(Gamma)
        mu = np.concatenate([x_bar, K @ x_bar + u_bar])
        A, B, c = mean_model(drift, mu, Gamma, n_x)
        closed = A + B @ K
        if not np.all(np.isfinite(closed)) or max(abs(np.linalg.eigvals(closed))) >= 1.0:
            return None, None, round_, objective_zero, None, (
                'the mean model A + B K is not Schur stable at round %d' % round_)
        candidate, P, p = _mean_quadratic(A, B, c, K, S, M, gamma, mu_data)
        if objective_zero is None:
            objective_zero = _objective(p, S, M, gamma, mu_data)
        x_next = P[:n_x] @ candidate + p[:n_x]
        Sigma_next = solve_discrete_lyapunov(closed, B @ V @ B.T + W)
        change = max(np.max(np.abs(candidate - u_bar)), np.max(np.abs(x_next - x_bar)),
                     np.max(np.abs(Sigma_next - Sigma)))
        u_bar = u_bar + damping * (candidate - u_bar)
        x_bar = x_bar + damping * (x_next - x_bar)
        Sigma = Sigma + damping * (Sigma_next - Sigma)
        if change < tol:
            mu = np.concatenate([x_bar, K @ x_bar + u_bar])
            return u_bar, x_bar, round_, objective_zero, _objective(mu, S, M, gamma, mu_data), \
                None
    return None, None, rounds, objective_zero, None, (
        'no fixed point within %d rounds (last change %.3g)' % (rounds, change))


def mean_drift(model):
    """Return the drift stage two linearises: a learned model's nominal fit, else the model's."""
    fitted = getattr(model, 'fitted', None)
    if fitted is not None:
        return fitted.extended_predict
    return model.drift


def guard_offset(model, K, u_bar, states, config, seed, steps=GUARD_STEPS):
    """
    Judge ``u_bar`` against ``u_bar = 0`` under ``K`` on paired rollouts of ``model``.

    The rollouts are the acceptance test's (:class:`~dc_designer.core.acceptance.
    AcceptanceConfig`: ``rollouts`` of ``horizon`` steps from the newest ``starts`` of
    ``states``, the model's W and V noise, the actuator limits), every policy on the same
    draws. The candidates are ``alpha u_bar`` for ``alpha`` in ``steps``; one passes the
    acceptance test's rule against the linear policy: it diverges in no rollout, its median
    cost is lower and it is cheaper in more than half of the rollouts. The passing one of
    lowest median cost is kept; the mean paired difference and its standard error are
    reported beside (a policy can lower the median and raise the mean).

    Returns ``(kept u_bar or None, figures)``.
    """
    x0s, noise_seed = paired_starts(model, states, config, seed)
    limits = config.limits(model.n_u)
    stable_zero, cost_zero, _ = rollout_costs(model, K, x0s, config.horizon, noise_seed,
                                              config.bound, limits)
    median_zero = float(np.median(cost_zero))
    figures = {'rollouts': int(config.rollouts), 'horizon': int(config.horizon),
               'seed': int(seed), 'median_cost_zero': _finite_or_none(median_zero),
               'diverged_zero': int(np.sum(~stable_zero)), 'candidates': []}
    best, best_median = None, median_zero
    for alpha in steps:
        stable, cost, _ = rollout_costs(model, K, x0s, config.horizon, noise_seed,
                                        config.bound, limits, offset=alpha * u_bar)
        difference = cost - cost_zero
        finite = bool(np.all(np.isfinite(difference)))
        mean = float(np.mean(difference)) if finite else None
        se = float(np.std(difference, ddof=1) / np.sqrt(len(difference))) if finite else None
        median = float(np.median(cost))
        wins = int(np.sum(cost < cost_zero))
        passes = bool(stable.all() and median < median_zero and 2 * wins > len(cost))
        figures['candidates'].append({
            'alpha': float(alpha), 'median_cost': _finite_or_none(median),
            'wins': wins, 'mean_difference': mean, 'difference_se': se,
            'diverged': int(np.sum(~stable)), 'passes': passes})
        if passes and median < best_median:
            best, best_median = alpha * u_bar, median
    return best, figures


def _finite_or_none(value):
    return float(value) if np.isfinite(value) else None


def design_offset(model, K, Sigma, V, X, U, gamma, states, config, seed, W=None, Q=None,
                  R=None, rounds=DEFAULT_ROUNDS, damping=DEFAULT_DAMPING):
    """
    Run stage two after a gain and judge its ``u_bar``: the :class:`OffsetDesign`.

    Parameters
    ----------
    model : dc_plant.model.models.PlantModel
        The design's model (its drift for the mean model, its rollouts for the guard).
    K, Sigma : ndarray
        Stage one's gain and covariance.
    V : ndarray
        Exploration covariance of the design.
    X, U : ndarray
        The design's data (centred on the operating point): their mean and covariance.
    gamma : float
        Weight of the mean term.
    states : ndarray
        States the guard's rollouts start from (the newest ``config.starts``).
    config : dc_designer.core.acceptance.AcceptanceConfig
        The guard's rollouts.
    seed : int
        Seed of the guard's draws.
    W, Q, R : ndarray, optional
        Default to the model's.
    rounds, damping : int, float
        Stage two's most rounds and damping (:func:`stage_two`).

    """
    started = time.perf_counter()
    K = np.asarray(K, dtype=float)
    n_u = K.shape[0]
    zero = np.zeros(n_u)
    W = model.W if W is None else np.asarray(W, dtype=float)
    Q = model.Q if Q is None else np.asarray(Q, dtype=float)
    R = model.R if R is None else np.asarray(R, dtype=float)
    Z = np.hstack([np.asarray(X, dtype=float), np.asarray(U, dtype=float)])
    if len(Z) < Z.shape[1] + 1:
        return OffsetDesign(status='bad_input', u_bar=zero, gamma=float(gamma),
                            reason='X, U: expected at least %d samples for the data '
                            'covariance but found %d' % (Z.shape[1] + 1, len(Z)),
                            elapsed_s=time.perf_counter() - started)
    mu_data = Z.mean(axis=0)
    Gamma_data = np.cov(Z.T).reshape(Z.shape[1], Z.shape[1])
    if np.linalg.eigvalsh(Gamma_data)[0] <= 1e-12 * max(1.0, np.trace(Gamma_data)):
        return OffsetDesign(status='bad_input', u_bar=zero, gamma=float(gamma),
                            reason='X, U: the data covariance is singular',
                            elapsed_s=time.perf_counter() - started)
    u_bar, x_bar, rounds_run, objective_zero, objective, reason = stage_two(
        mean_drift(model), K, np.asarray(Sigma, dtype=float), np.asarray(V, dtype=float), W, Q,
        R, float(gamma), mu_data, Gamma_data, rounds=rounds, damping=damping)
    common = {'gamma': float(gamma), 'rounds': rounds_run,
              'predicted_cost_zero': objective_zero}
    if u_bar is None:
        return OffsetDesign(status='no_fixed_point', u_bar=zero, reason=reason,
                            elapsed_s=time.perf_counter() - started, **common)
    kept, figures = guard_offset(model, K, u_bar, states, config, seed)
    return OffsetDesign(
        status='refused' if kept is None else 'applied',
        u_bar=zero if kept is None else kept, candidate=u_bar, x_bar=x_bar,
        predicted_cost=objective, guard=figures,
        reason=None if kept is not None else 'no step alpha u_bar (alpha in %s) was cheaper '
        'than u_bar = 0 on the paired rollouts (no divergence, a lower median cost, cheaper '
        'in more than half)' % (GUARD_STEPS,),
        elapsed_s=time.perf_counter() - started, **common)


def origin_covariance(model, K, V, W):
    """
    Return a first round's ``Sigma`` for a gain with no design covariance.

    The Lyapunov covariance of the linearisation at the origin under ``K`` (noise
    ``B V B' + W``); the identity when that closed loop is not Schur stable.
    """
    A, B = model.jacobians(np.zeros(model.n_x), np.zeros(model.n_u))
    closed = A + B @ np.asarray(K, dtype=float)
    if max(abs(np.linalg.eigvals(closed))) >= 1.0:
        return np.eye(model.n_x)
    return solve_discrete_lyapunov(closed, B @ V @ B.T + W)


def offset_for_design(model, K, design, X, U, config, acceptance, seed):
    """
    Run :func:`design_offset` for the gain ``K`` a design returned (the designer's step).

    The weights and ``V`` are the design's (``config.weights``), ``W`` the model's process
    noise (``config.W`` if given: not the SDP's ``W = 0`` of the published variant), the mean
    term weighted by the DC ``gamma`` (0 for the robust and LQR formulations), the first
    round's ``Sigma`` the design's (the Lyapunov covariance of the origin's linearisation when
    the design kept none), the guard's rollouts ``acceptance`` from the recorded ``X``.
    """
    Q, R, V, _ = config.weights(model)
    W = model.W if config.W is None else check_psd('W', config.W, model.n_x)
    K = np.asarray(K, dtype=float)
    Sigma = getattr(design, 'Sigma', None)
    if Sigma is None or np.shape(Sigma) != (model.n_x, model.n_x):
        Sigma = origin_covariance(model, K, V, W)
    gamma = config.gamma if config.formulation == 'dc' else 0.0
    return design_offset(model, K, Sigma, V, X, U, gamma, X, acceptance, seed, W=W, Q=Q, R=R)
