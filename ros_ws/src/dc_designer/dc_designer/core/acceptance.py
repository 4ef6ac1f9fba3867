r"""
Acceptance of a designed gain by simulation on the known model: a validated trust region.

A certificate is about the models it was checked at (the sampled Jacobians), and a relaxed
gain (:mod:`dc_designer.core.relaxations`) has none: a redesigned gain can be worse than the
gain in force where the closed loop goes.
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

The step is chosen *by* those rollouts (the first of up to four that passes), so they cannot
also bound the chosen gain's divergence probability. The accepted gain is validated on fresh
rollouts (new start states, new noise: :class:`~dc_designer.core.evidence.Validation`, a
Clopper-Pearson bound), drawn after the choice; that bound is what the gain carries.

The redesign step (:mod:`dc_designer.core.redesign`) runs it for the designer node and
``iterate``, and the ``fixedpoint`` relaxation with its own settings.
"""

from dataclasses import dataclass
import time

from dc_common.failure import FailureSet
from dc_common.validation import has_limits, input_limits
from dc_designer.core.evidence import DEFAULT_CONFIDENCE, Validation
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
        Rollouts ``R`` per candidate, and of the fresh validation of the accepted one.
    horizon : int
        Steps ``H`` per rollout.
    alphas : tuple of float
        Trust-region steps tried, largest first, each in ``(0, 1]``.
    bound : float
        The divergence bound: a rollout whose ``|x|_inf`` reaches it, or whose state passes
        one of the model's ``state_limits``, failed (:mod:`dc_common.failure`; counted as
        diverged).
    starts : int
        Newest recorded states the rollouts' initial states are drawn from.
    confidence : float
        Confidence of the validation's bound.
    u_min, u_max : tuple of float
        Actuator limits the rollouts clip the inputs to (``n_u`` values each; empty: none).

    """

    rollouts: int = 300
    horizon: int = 1000
    alphas: tuple = (1.0, 0.5, 0.25, 0.125)
    bound: float = 100.0
    starts: int = 500
    confidence: float = DEFAULT_CONFIDENCE
    u_min: tuple = ()
    u_max: tuple = ()

    def limits(self, n_u):
        """Return ``(low, high)`` for ``n_u`` inputs, or ``None`` without limits."""
        limits = input_limits(self.u_min, self.u_max, n_u)
        return limits if has_limits(limits) else None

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
        if not 0.0 < self.confidence < 1.0:
            raise ValueError('confidence: expected a probability in (0, 1) but found %r'
                             % (self.confidence,))
        for name in ('u_min', 'u_max'):
            object.__setattr__(self, name, tuple(float(v) for v in np.ravel(getattr(self, name))))


@dataclass(frozen=True)
class Candidate:
    """
    One trust-region step tried by :func:`check_gain`.

    ``wins`` counts the rollouts cheaper than the incumbent's on the same draws.
    """

    alpha: float
    median_cost: float
    diverged: int
    wins: int

    def to_json_dict(self):
        """Return the candidate's record (a non-finite cost as ``None``)."""
        return {'alpha': self.alpha,
                'median_cost': float(self.median_cost) if np.isfinite(self.median_cost)
                else None,
                'diverged': self.diverged, 'wins': self.wins}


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
    validation : Validation or None
        The accepted gain's fresh rollouts (``None`` when refused).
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
    validation: object = None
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
                'reason': self.reason,
                'validation': (None if self.validation is None else
                               self.validation.to_json_dict()),
                'seed': int(self.seed),
                'elapsed_s': float(self.elapsed_s)}


def rollout_costs(model, K, x0s, horizon, seed, bound, limits=None, offset=None):
    """
    Simulate ``len(x0s)`` rollouts of ``model`` under ``u = K x (+ offset) + v`` from ``x0s``.

    The generator is ``default_rng(seed)`` afresh, so two gains given the same ``seed`` see the
    same noise sequence (common random numbers).

    Returns
    -------
    stable : ndarray of bool, shape (R,)
    cost : ndarray, shape (R,)
        Mean stage cost per rollout, ``inf`` where it diverged.
    saturated : ndarray, shape (R,)
        Fraction of the steps with an input clipped to ``limits`` (0 without).

    """
    run = simulate_closed_loop(model, K, horizon, np.random.default_rng(seed), x0=x0s,
                               trials=len(x0s), bound=bound, limits=limits, offset=offset)
    return run.stable, run.cost, run.saturated


ACCEPT_RULES = ('improve', 'fewer_divergences')


def _improves(candidate, rule, incumbent_median, incumbent_diverged, rollouts):
    """Tell whether ``candidate`` passes ``rule`` against the incumbent's figures."""
    if candidate.diverged == 0 and candidate.median_cost < incumbent_median and \
            2 * candidate.wins > rollouts:
        return True
    return rule == 'fewer_divergences' and (candidate.diverged < incumbent_diverged
                                            or incumbent_diverged == rollouts)


# Seed streams: the candidates' common draws, and the accepted gain's fresh validation.
_COMPARE_STREAM, _VALIDATE_STREAM = 0, 1


def _starts(model, states, config, seed, stream=_COMPARE_STREAM):
    """Return the rollouts' initial states and noise seed drawn from ``(seed, stream)``."""
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] != model.n_x or len(states) == 0:
        raise ValueError('states: expected shape (N >= 1, %d) but found %s'
                         % (model.n_x, states.shape))
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), int(stream)]))
    recent = states[-config.starts:]
    x0s = recent[rng.integers(0, len(recent), config.rollouts)]
    return x0s, int(rng.integers(0, 2 ** 63 - 1))


def paired_starts(model, states, config, seed):
    """Return the comparison rollouts' initial states and noise seed (common to both gains)."""
    return _starts(model, states, config, seed)


def _describe_starts(states, config):
    """Return where the rollouts start, in words."""
    recent = np.asarray(states, dtype=float)[-config.starts:]
    if np.all(recent == recent[0]):
        return 'x0 = %s' % np.array2string(recent[0], precision=4)
    return 'states drawn from the newest %d recorded' % len(recent)


def validate_gain(model, K, states, config, seed, offset=None):
    """
    Validate a fixed gain on fresh rollouts of ``model``: the :class:`Validation`.

    ``config.rollouts`` rollouts of ``config.horizon`` steps from states drawn from the
    newest ``config.starts`` of ``states``, with the model's ``W`` and ``V`` noise, on the
    seed stream kept for validation (apart from the acceptance test's comparisons).
    """
    x0s, noise_seed = _starts(model, states, config, seed, stream=_VALIDATE_STREAM)
    limits = config.limits(model.n_u)
    failure = FailureSet.of_model(model, config.bound)
    stable, _, saturated = rollout_costs(model, np.asarray(K, dtype=float), x0s,
                                         config.horizon, noise_seed, failure, limits, offset)
    return Validation(rollouts=config.rollouts, horizon=config.horizon,
                      diverged=int(np.sum(~stable)), confidence=config.confidence,
                      model='%s model with its W and V noise%s%s'
                      % (model.name, '' if limits is None else ', inputs clipped to '
                         '[u_min, u_max]', ', failure %s' % failure.describe()
                         if failure.limited else ''),
                      starts=_describe_starts(states, config), bound=config.bound,
                      saturated=None if limits is None else float(np.mean(saturated)))


def check_gain(model, K_incumbent, K_design, states, config, seed, rule='improve'):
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
        Seeds the draws of the initial states and the rollouts' noise (and, apart, the
        fresh validation).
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
        With the accepted gain's fresh :class:`Validation`.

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
    limits = config.limits(model.n_u)
    stable, incumbent_cost, _ = rollout_costs(model, K_old, x0s, config.horizon, noise_seed,
                                              config.bound, limits)
    incumbent_median = float(np.median(incumbent_cost))
    incumbent_diverged = int(np.sum(~stable))
    candidates, accepted = [], None
    for alpha in config.alphas:
        # alpha = 1 is the design's own gain, bit for bit (its certificate is about it).
        K = K_new.copy() if alpha == 1.0 else K_old + alpha * (K_new - K_old)
        stable, cost, _ = rollout_costs(model, K, x0s, config.horizon, noise_seed,
                                        config.bound, limits)
        candidate = Candidate(alpha=alpha, median_cost=float(np.median(cost)),
                              diverged=int(np.sum(~stable)),
                              wins=int(np.sum(cost < incumbent_cost)))
        passes = _improves(candidate, rule, incumbent_median, incumbent_diverged,
                           config.rollouts)
        candidates.append(candidate)
        if passes:
            accepted = (K, candidate)
            break
    validation = None
    if accepted is None:
        reason = ('no step in %s improved on the gain in force (median cost %.4g) without a '
                  'divergent rollout'
                  % (', '.join('%g' % a for a in config.alphas), incumbent_median))
    else:
        validation = validate_gain(model, accepted[0], states, config, seed)
        candidate = accepted[1]
        reason = ('rule %s, alpha %g: median cost %.4g against %.4g of the gain in force, '
                  'lower in %d of %d rollouts of %d steps, %d diverged (the gain in force: '
                  '%d)' % (rule, candidate.alpha, candidate.median_cost, incumbent_median,
                           candidate.wins, config.rollouts, config.horizon,
                           candidate.diverged, incumbent_diverged)) + '; fresh ' + \
            validation.sentence()
    return AcceptanceResult(
        accepted=accepted is not None, K=None if accepted is None else accepted[0],
        alpha=None if accepted is None else accepted[1].alpha, K_incumbent=K_old,
        K_design=K_new, incumbent_median_cost=incumbent_median,
        incumbent_diverged=incumbent_diverged, candidates=tuple(candidates), reason=reason,
        validation=validation, seed=int(seed), elapsed_s=time.perf_counter() - started)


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
