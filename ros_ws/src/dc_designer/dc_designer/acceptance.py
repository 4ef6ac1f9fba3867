r"""
Acceptance of a designed gain by simulation on the known model: a validated trust region.

A certified gain is certified over the models of its scope; when the scope is smaller than the
region the closed loop visits (the relaxations of :mod:`dc_designer.relax`), the certificate
says nothing about the excursions, and a redesigned gain can be worse than the gain in force.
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
(a refusal). The step is monotone on the simulated
cost and never accepts a gain seen to diverge; both statements are about the ``R`` rollouts,
not a proof for the plant.

Used by ``iterate --accept simulate`` and the designer node's ``accept`` parameter.
"""

from dataclasses import dataclass, field
import time

from dc_plant.simulation import simulate_closed_loop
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


@dataclass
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
    candidates : list of dict
        Per ``alpha`` tried: ``alpha``, ``median_cost``, ``diverged``, ``wins`` (rollouts
        cheaper than the incumbent's on the same draws).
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
    candidates: list = field(default_factory=list)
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
                'candidates': [dict(c, median_cost=number(c['median_cost']))
                               for c in self.candidates],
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


def check_gain(model, K_incumbent, K_design, states, config, seed, certify_step=None,
               rule='improve'):
    """
    Run the trust-region acceptance test of ``K_design`` against ``K_incumbent``.

    Parameters
    ----------
    model : dc_plant.models.PlantModel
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
        unstable, :mod:`dc_designer.fixedpoint`; with a divergence-free incumbent it is
        ``'improve'``).

    Returns
    -------
    AcceptanceResult
        ``certified_scope`` of the accepted step in ``candidates[-1]['certified_scope']``
        when ``certify_step`` ran.

    """
    started = time.perf_counter()
    if rule not in ACCEPT_RULES:
        raise ValueError('rule: expected one of %s but found %r' % (', '.join(ACCEPT_RULES),
                                                                    rule))
    shape = (model.n_u, model.n_x)
    K_old = np.asarray(K_incumbent, dtype=float).reshape(shape)
    K_new = np.asarray(K_design, dtype=float).reshape(shape)
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] != model.n_x or len(states) == 0:
        raise ValueError('states: expected shape (N >= 1, %d) but found %s'
                         % (model.n_x, states.shape))
    if not (np.all(np.isfinite(K_old)) and np.all(np.isfinite(K_new))):
        raise ValueError('K_incumbent, K_design: expected finite gains')
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0]))
    recent = states[-config.starts:]
    x0s = recent[rng.integers(0, len(recent), config.rollouts)]
    noise_seed = int(rng.integers(0, 2 ** 63 - 1))

    stable, incumbent_cost = rollout_costs(model, K_old, x0s, config.horizon, noise_seed,
                                           config.bound)
    incumbent_median = float(np.median(incumbent_cost))
    result = AcceptanceResult(accepted=False, K=None, alpha=None, K_incumbent=K_old,
                              K_design=K_new, incumbent_median_cost=incumbent_median,
                              incumbent_diverged=int(np.sum(~stable)), seed=int(seed))
    for alpha in config.alphas:
        K = K_old + alpha * (K_new - K_old)
        stable, cost = rollout_costs(model, K, x0s, config.horizon, noise_seed, config.bound)
        median = float(np.median(cost))
        diverged = int(np.sum(~stable))
        wins = int(np.sum(cost < incumbent_cost))
        candidate = {'alpha': alpha, 'median_cost': median, 'diverged': diverged,
                     'wins': wins}
        result.candidates.append(candidate)
        improves = diverged == 0 and median < incumbent_median and 2 * wins > config.rollouts
        if rule == 'fewer_divergences' and (
                diverged < result.incumbent_diverged
                or result.incumbent_diverged == config.rollouts):
            improves = True
        if improves:
            if alpha < 1.0 and certify_step is not None:
                certified, candidate['certified_scope'] = certify_step(K)
                if not certified:
                    continue
            result.accepted, result.K, result.alpha = True, K, alpha
            result.reason = ('rule %s, alpha %g: median cost %.4g against %.4g of the gain in '
                             'force, '
                             'lower in %d of %d rollouts of %d steps, %d diverged (the gain '
                             'in force: %d)'
                             % (rule, alpha, median, incumbent_median, wins, config.rollouts,
                                config.horizon, diverged, result.incumbent_diverged))
            break
    if not result.accepted:
        result.reason = ('no step in %s improved on the gain in force (median cost %.4g) '
                         'without a divergent rollout (and with a certificate)'
                         % (', '.join('%g' % a for a in config.alphas), incumbent_median))
    result.elapsed_s = time.perf_counter() - started
    return result


def certify_step_on_data(X, U, model, design_config):
    """
    Return ``certify_step(K)`` for :func:`check_gain`: a fixed gain certified on the data.

    The gain is certified with its own Lyapunov matrix on the largest prefix of the recorded
    points, ranked by closed-loop spectral radius, whose hull admits one
    (:func:`dc_designer.relax.certify_gain_scope`, as for the ``soft`` relaxation).
    """
    from dc_designer.design import model_vertices
    from dc_designer.relax import certify_gain_scope

    A_all, B_all = model_vertices(model, X, U, design_config.formulation)
    weights = design_config.weights(model)

    def certify_step(K):
        scope = certify_gain_scope(np.asarray(K, dtype=float), A_all, B_all, weights,
                                   design_config)
        if scope is None:
            return False, 'none'
        points, vertices, _ = scope
        text = ('hull of %d of %d recorded points (the step certified with its own '
                'Lyapunov matrix; %d vertices)' % (points.size, len(A_all), len(vertices)))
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
