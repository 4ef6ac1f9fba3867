r"""
Acceptance of a designed gain by simulation on the known model: a validated trust region.

A certified gain is certified over the models of its scope; when the scope is smaller than
the region the closed loop visits (the relaxations of :mod:`dc_designer.core.relaxations`),
the certificate says nothing about the excursions, and a redesigned gain can be worse than
the gain in force.
In the gain-scheduling case the design already uses the model ``f`` (its Jacobians are the
vertices), so the designer can also check a candidate on ``f`` before it is applied. This
module does that, as a trust-region step between the gain in force ``K_old`` and the design's
gain ``K_sdp``:

.. math::

    K(\alpha) = K_{old} + \alpha \, (K_{sdp} - K_{old}), \qquad
    \alpha \in \{1, 1/2, 1/4, 1/8\}.

For each candidate, ``R`` rollouts of ``H`` steps of the nonlinear model with the noises ``W``
and ``V`` start from states drawn from the newest recorded data; every candidate and the
incumbent see the same draws (common random numbers), from a generator seeded apart from the
plant's noise. The first candidate (largest ``alpha``) with no rollout leaving the bound, a
median rollout cost ``mean_k (x'Qx + u'Ru)`` below the incumbent's, and a lower cost than the
incumbent's in more than half of the rollouts (paired by the common draws, so a step that
only wins on the median's noise is not taken) is accepted; otherwise the gain in force stays
(a refusal). The step is monotone on the simulated cost and never accepts a gain seen to
diverge; both statements are about the ``R`` rollouts, not a proof for the plant.

The redesign step (:mod:`dc_designer.core.redesign`) runs it for the designer node and
``iterate``, and the ``fixedpoint`` relaxation with its own settings.
"""

from dataclasses import dataclass
import time

from dc_designer.core.design import model_vertices
from dc_designer.core.scope import certify_gain_scope
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np

ACCEPT_MODES = ('none', 'simulate')


@dataclass(frozen=True)
class AcceptanceConfig:
    """
    Settings of the simulated acceptance test.

    Attributes
    ----------
    rollouts : int
        Rollouts ``R`` per candidate.
    horizon : int
        Steps ``H`` per rollout.
    alphas : tuple of float
        Trust-region steps tried, largest first, each in ``(0, 1]``.
    bound : float
        A rollout whose ``|x|_inf`` reaches it diverged.
    starts : int
        Newest recorded states the rollouts' initial states are drawn from.

    """

    rollouts: int = 64
    horizon: int = 1000
    alphas: tuple = (1.0, 0.5, 0.25, 0.125)
    bound: float = 100.0
    starts: int = 500

    def __post_init__(self):
        """Check the settings; raise ``ValueError`` naming the field."""
        for name in ('rollouts', 'horizon', 'starts'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) \
                    or value < 1:
                raise ValueError('%s: expected an integer >= 1 but found %r' % (name, value))
        alphas = tuple(float(a) for a in self.alphas)
        if not alphas or not all(0.0 < a <= 1.0 for a in alphas):
            raise ValueError('alphas: expected steps in (0, 1] but found %r' % (self.alphas,))
        object.__setattr__(self, 'alphas', alphas)
        if not (np.isfinite(self.bound) and self.bound > 0):
            raise ValueError('bound: expected a positive finite number but found %r'
                             % (self.bound,))


@dataclass(frozen=True)
class Candidate:
    """
    One trust-region step tried by :func:`check_gain`.

    ``wins`` counts the rollouts cheaper than the incumbent's on the same draws;
    ``certified_scope`` is the step's own certificate (``None`` when none was asked for).
    """

    alpha: float
    median_cost: float
    diverged: int
    wins: int
    certified_scope: object = None

    def to_json_dict(self):
        """Return the candidate's record (a non-finite cost as ``None``)."""
        out = {'alpha': self.alpha,
               'median_cost': float(self.median_cost) if np.isfinite(self.median_cost)
               else None,
               'diverged': self.diverged, 'wins': self.wins}
        if self.certified_scope is not None:
            out['certified_scope'] = self.certified_scope
        return out


@dataclass(frozen=True)
class AcceptanceResult:
    """
    Outcome of one acceptance test, with its provenance.

    Attributes
    ----------
    accepted : bool
        A candidate passed.
    K : ndarray or None
        The accepted gain (``None`` when refused).
    alpha : float or None
        Its trust-region step.
    K_incumbent, K_design : ndarray
        The gain in force and the design's gain.
    incumbent_median_cost : float
        Median rollout cost of the incumbent (``inf`` if more than half diverged).
    incumbent_diverged : int
        Rollouts of the incumbent that left the bound.
    candidates : tuple of Candidate
        Each ``alpha`` tried, in order.
    reason : str
        Why it was accepted or refused.
    seed : int
        Seed of the rollouts' generator.
    elapsed_s : float
        Wall time.

    """

    accepted: bool
    K: object
    alpha: object
    K_incumbent: np.ndarray
    K_design: np.ndarray
    incumbent_median_cost: float
    incumbent_diverged: int
    candidates: tuple = ()
    reason: str = ''
    seed: int = 0
    elapsed_s: float = 0.0

    def to_json_dict(self):
        """Return a JSON-ready dict (non-finite costs as ``None``)."""
        def number(value):
            return float(value) if np.isfinite(value) else None

        return {'accepted': bool(self.accepted),
                'K': None if self.K is None else np.asarray(self.K).tolist(),
                'alpha': self.alpha, 'K_incumbent': np.asarray(self.K_incumbent).tolist(),
                'K_design': np.asarray(self.K_design).tolist(),
                'incumbent_median_cost': number(self.incumbent_median_cost),
                'incumbent_diverged': int(self.incumbent_diverged),
                'candidates': [candidate.to_json_dict() for candidate in self.candidates],
                'reason': self.reason, 'seed': int(self.seed),
                'elapsed_s': float(self.elapsed_s)}


def rollout_costs(model, K, x0s, horizon, seed, bound):
    """
    Simulate ``len(x0s)`` rollouts of ``model`` under ``K`` from ``x0s``.

    The generator is ``default_rng(seed)`` afresh, so two gains given the same ``seed`` see the
    same noise sequence (common random numbers).

    Returns
    -------
    stable : ndarray of bool, shape (R,)
    cost : ndarray, shape (R,)
        Mean stage cost per rollout, ``inf`` where it diverged.

    """
    run = simulate_closed_loop(model, K, horizon, np.random.default_rng(seed), x0=x0s,
                               trials=len(x0s), bound=bound)
    return run.stable, run.cost


ACCEPT_RULES = ('improve', 'fewer_divergences')


def _improves(candidate, rule, incumbent_median, incumbent_diverged, rollouts):
    """Tell whether ``candidate`` passes ``rule`` against the incumbent's figures."""
    if candidate.diverged == 0 and candidate.median_cost < incumbent_median and \
            2 * candidate.wins > rollouts:
        return True
    return rule == 'fewer_divergences' and (candidate.diverged < incumbent_diverged
                                            or incumbent_diverged == rollouts)


def _starts(model, states, config, seed):
    """Return the rollouts' initial states and noise seed drawn from ``seed``."""
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] != model.n_x or len(states) == 0:
        raise ValueError('states: expected shape (N >= 1, %d) but found %s'
                         % (model.n_x, states.shape))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0]))
    recent = states[-config.starts:]
    x0s = recent[rng.integers(0, len(recent), config.rollouts)]
    return x0s, int(rng.integers(0, 2 ** 63 - 1))


def check_gain(model, K_incumbent, K_design, states, config, seed, certify_step=None,
               rule='improve'):
    """
    Run the trust-region acceptance test of ``K_design`` against ``K_incumbent``.

    Parameters
    ----------
    model : dc_plant.model.models.PlantModel
        The model the rollouts simulate (with its ``W``, ``V``, ``Q``, ``R``).
    K_incumbent, K_design : array_like, shape (n_u, n_x)
        The gain in force and the design's gain.
    states : array_like, shape (N, n_x)
        Recorded states; the initial states are drawn from the newest ``config.starts``.
    config : AcceptanceConfig
        The settings.
    seed : int
        Seeds the draws of the initial states and the rollouts' noise.
    certify_step : callable, optional
        ``certify_step(K) -> (certified, scope)`` for a step ``alpha < 1`` that passed the
        rollouts (the design's certificate covers ``alpha = 1`` only); a step it does not
        certify is passed over, so every accepted gain carries a certificate.
    rule : {'improve', 'fewer_divergences'}
        ``'improve'``: no rollout diverges, the median cost is lower than the gain in
        force's and lower in more than half of the rollouts. ``'fewer_divergences'``: that,
        or fewer divergent rollouts than the gain in force, or any step when the gain in
        force diverges in every rollout (nothing is lost; for an incumbent that is itself
        unstable, the ``fixedpoint`` relaxation; with a divergence-free incumbent it is
        ``'improve'``).

    Returns
    -------
    AcceptanceResult
        The accepted step's own certificate in ``candidates[-1].certified_scope`` when
        ``certify_step`` ran.

    """
    started = time.perf_counter()
    if rule not in ACCEPT_RULES:
        raise ValueError('rule: expected one of %s but found %r' % (', '.join(ACCEPT_RULES),
                                                                    rule))
    shape = (model.n_u, model.n_x)
    K_old = np.asarray(K_incumbent, dtype=float).reshape(shape)
    K_new = np.asarray(K_design, dtype=float).reshape(shape)
    x0s, noise_seed = _starts(model, states, config, seed)
    if not (np.all(np.isfinite(K_old)) and np.all(np.isfinite(K_new))):
        raise ValueError('K_incumbent, K_design: expected finite gains')
    stable, incumbent_cost = rollout_costs(model, K_old, x0s, config.horizon, noise_seed,
                                           config.bound)
    incumbent_median = float(np.median(incumbent_cost))
    incumbent_diverged = int(np.sum(~stable))
    candidates, accepted = [], None
    for alpha in config.alphas:
        K = K_old + alpha * (K_new - K_old)
        stable, cost = rollout_costs(model, K, x0s, config.horizon, noise_seed, config.bound)
        candidate = Candidate(alpha=alpha, median_cost=float(np.median(cost)),
                              diverged=int(np.sum(~stable)),
                              wins=int(np.sum(cost < incumbent_cost)))
        passes = _improves(candidate, rule, incumbent_median, incumbent_diverged,
                           config.rollouts)
        if passes and alpha < 1.0 and certify_step is not None:
            certified, scope = certify_step(K)
            candidate = Candidate(candidate.alpha, candidate.median_cost, candidate.diverged,
                                  candidate.wins, certified_scope=scope)
            passes = certified
        candidates.append(candidate)
        if passes:
            accepted = (K, candidate)
            break
    if accepted is None:
        reason = ('no step in %s improved on the gain in force (median cost %.4g) without a '
                  'divergent rollout (and with a certificate)'
                  % (', '.join('%g' % a for a in config.alphas), incumbent_median))
    else:
        candidate = accepted[1]
        reason = ('rule %s, alpha %g: median cost %.4g against %.4g of the gain in force, '
                  'lower in %d of %d rollouts of %d steps, %d diverged (the gain in force: '
                  '%d)' % (rule, candidate.alpha, candidate.median_cost, incumbent_median,
                           candidate.wins, config.rollouts, config.horizon,
                           candidate.diverged, incumbent_diverged))
    return AcceptanceResult(
        accepted=accepted is not None, K=None if accepted is None else accepted[0],
        alpha=None if accepted is None else accepted[1].alpha, K_incumbent=K_old,
        K_design=K_new, incumbent_median_cost=incumbent_median,
        incumbent_diverged=incumbent_diverged, candidates=tuple(candidates), reason=reason,
        seed=int(seed), elapsed_s=time.perf_counter() - started)


def certify_step_on_data(X, U, model, design_config):
    """
    Return ``certify_step(K)`` for :func:`check_gain`: a fixed gain certified on the data.

    The gain is certified with its own Lyapunov matrix on the largest prefix of the recorded
    points, ranked by closed-loop spectral radius, whose hull admits one
    (:func:`dc_designer.core.scope.certify_gain_scope`, as for the ``soft`` relaxation).
    """
    A_all, B_all = model_vertices(model, X, U, design_config.formulation)
    weights = design_config.weights(model)

    def certify_step(K):
        scope = certify_gain_scope(np.asarray(K, dtype=float), A_all, B_all, weights,
                                   design_config)
        if scope is None:
            return False, 'none'
        text = ('hull of %d of %d recorded points (the step certified with its own '
                'Lyapunov matrix; %d vertices)'
                % (scope.points.size, len(A_all), len(scope.vertices)))
        return True, text

    return certify_step


def fit_gain_in_force(X, U, min_pairs):
    """
    Least-squares estimate of the gain in force from pairs ``u_k = K x_k + v_k``.

    Parameters
    ----------
    X : ndarray, shape (N, n_x)
        States recorded under one gain.
    U : ndarray, shape (N, n_u)
        The inputs applied at them.
    min_pairs : int
        Fewest pairs accepted.

    Returns
    -------
    K : ndarray, shape (n_u, n_x)
    residual_std : ndarray, shape (n_u,)
        Standard deviation of ``u - K x`` (the exploration noise ``v`` if the fit is right).

    Raises
    ------
    ValueError
        Fewer than ``min_pairs`` pairs, or rank-deficient states.

    """
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    if len(X) < max(int(min_pairs), X.shape[1]):
        raise ValueError('only %d pairs under the gain in force; at least %d needed to '
                         'estimate it' % (len(X), max(int(min_pairs), X.shape[1])))
    solution, _, rank, _ = np.linalg.lstsq(X, U, rcond=None)
    if rank < X.shape[1]:
        raise ValueError('the recorded states have rank %d < n_x = %d: the gain in force '
                         'cannot be estimated' % (rank, X.shape[1]))
    K = solution.T
    return K, np.std(U - X @ solution, axis=0)
