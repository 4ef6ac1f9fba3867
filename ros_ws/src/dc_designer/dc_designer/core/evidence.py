r"""
What stands behind a gain when no certificate does: Lyapunov coverage and rollout validation.

A gain has one of three *bases* (:data:`BASES`):

- ``'certificate'``: the independent certificate (:mod:`dc_designer.core.certificate`)
  holds at every model the design was made on (every recorded point's Jacobian, or for
  LQR the linearisation at the origin): a proof, about that set of models;
- ``'validation'``: closed-loop rollouts of a model (:class:`Validation`) bound the
  probability that one rollout diverges, at a stated confidence, below a threshold: a
  statistical statement about that model and those start states, nothing more;
- ``'none'``: neither.

A :class:`LyapunovCoverage` says how many of a set of points one common Lyapunov matrix of
the gain covers; it is reported beside a relaxed gain, and is not a basis: a gain covered
on part of its data is not proven on the rest.

The bound is the one-sided Clopper-Pearson upper bound: with ``d`` of ``n`` rollouts
diverged, the ``p`` with :math:`P(\mathrm{Bin}(n, p) \le d) = 1 - c` at confidence ``c``,
i.e. the ``c`` quantile of :math:`\mathrm{Beta}(d + 1, n - d)` (1 when ``d = n``). It holds
for a gain fixed before the rollouts are drawn, so a gain chosen *by* rollouts is validated
on fresh ones.
"""

from dataclasses import dataclass

import numpy as np
from scipy.stats import beta as beta_distribution

BASES = ('certificate', 'validation', 'none')
COVERAGE_DATA = ('recorded', 'closed_loop_model_samples')
DEFAULT_CONFIDENCE = 0.95
# The largest divergence bound a validation may have to be a basis (DesignConfig, node).
DEFAULT_MAX_DIVERGENCE = 0.02


def clopper_pearson_upper(diverged, rollouts, confidence=DEFAULT_CONFIDENCE):
    """
    Return the one-sided upper confidence bound on a divergence probability.

    Parameters
    ----------
    diverged : int
        Rollouts that diverged, ``0 <= diverged <= rollouts``.
    rollouts : int
        Independent rollouts, ``>= 1``.
    confidence : float
        In ``(0, 1)``.

    Examples
    --------
    0 of 64 at 95 %: ``1 - 0.05 ** (1 / 64) = 0.0457``.

    """
    diverged, rollouts = int(diverged), int(rollouts)
    if rollouts < 1 or not 0 <= diverged <= rollouts:
        raise ValueError('diverged, rollouts: expected 0 <= diverged <= rollouts, rollouts '
                         '>= 1 but found %d of %d' % (diverged, rollouts))
    if not 0.0 < confidence < 1.0:
        raise ValueError('confidence: expected a probability in (0, 1) but found %r'
                         % (confidence,))
    if diverged == rollouts:
        return 1.0
    return float(beta_distribution.ppf(confidence, diverged + 1, rollouts - diverged))


# A validated gain whose rollouts had an input at an actuator limit on at least this fraction
# of the steps is reported as saturating often (the design did not know the limits).
SATURATION_OFTEN = 0.1


@dataclass(frozen=True)
class Validation:
    """
    Rollouts of a fixed gain and the bound they give (the ``validation`` JSON object).

    Attributes
    ----------
    rollouts : int
        Independent closed-loop rollouts, drawn after the gain was fixed.
    horizon : int
        Steps per rollout; a rollout diverged when ``|x|_inf`` reached ``bound``.
    diverged : int
        How many did.
    confidence : float
        Confidence of the bound.
    model : str
        What the rollouts simulated (the model's name and its noise).
    starts : str
        Where they started.
    bound : float
        The divergence threshold on ``|x|_inf``.
    saturated : float or None
        With actuator limits: the mean over the rollouts of the fraction of steps with an
        input clipped to its limit; ``None`` without limits.

    """

    rollouts: int
    horizon: int
    diverged: int
    model: str
    starts: str
    bound: float
    confidence: float = DEFAULT_CONFIDENCE
    saturated: float = None

    @property
    def divergence_upper(self):
        """Upper bound on the per-rollout divergence probability over ``horizon`` steps."""
        return clopper_pearson_upper(self.diverged, self.rollouts, self.confidence)

    def passes(self, max_divergence):
        """Tell whether the bound is at most ``max_divergence``."""
        return self.divergence_upper <= max_divergence

    def sentence(self):
        """Return the statement, e.g. ``validated: 0 of 300 rollouts diverged, ...``."""
        text = ('validated: %d of %d rollouts of %d steps diverged, divergence probability '
                '<= %.3g at %g %% (%s, from %s)'
                % (self.diverged, self.rollouts, self.horizon, self.divergence_upper,
                   100 * self.confidence, self.model, self.starts))
        if self.saturates_often:
            text += ('; the gain saturates often: an input at its limit on %.0f %% of the '
                     'steps' % (100 * self.saturated))
        return text

    @property
    def saturates_often(self):
        """Tell whether inputs were at a limit on :data:`SATURATION_OFTEN` of the steps."""
        return self.saturated is not None and self.saturated >= SATURATION_OFTEN

    def to_json_dict(self):
        """Return the ``validation`` object."""
        return {'rollouts': int(self.rollouts), 'horizon': int(self.horizon),
                'diverged': int(self.diverged),
                'divergence_upper': float(self.divergence_upper),
                'confidence': float(self.confidence), 'model': self.model,
                'starts': self.starts, 'bound': float(self.bound),
                'saturated': None if self.saturated is None else float(self.saturated),
                'saturates_often': bool(self.saturates_often)}


@dataclass(frozen=True)
class LyapunovCoverage:
    """
    How many of a set of points one Lyapunov matrix of a gain covers (``lyapunov_scope``).

    Attributes
    ----------
    points : int
        Points at whose models the certificate's two conditions hold with that matrix.
    of : int
        Points considered.
    data : str
        One of :data:`COVERAGE_DATA`: the recorded data, or closed-loop samples of a model.

    """

    points: int
    of: int
    data: str

    def __post_init__(self):
        """Check the fields."""
        if self.data not in COVERAGE_DATA:
            raise ValueError('data: expected one of %s but found %r'
                             % (COVERAGE_DATA, self.data))
        if not 0 <= self.points <= self.of or self.of < 1:
            raise ValueError('points, of: expected 0 <= points <= of, of >= 1 but found %d '
                             'of %d' % (self.points, self.of))

    @property
    def fraction(self):
        """Return ``points / of``."""
        return self.points / self.of

    def sentence(self):
        """Return the statement, e.g. ``Lyapunov coverage 1200 of 2000 recorded points``."""
        what = 'recorded points' if self.data == 'recorded' else 'closed-loop model samples'
        return 'Lyapunov coverage %d of %d %s' % (self.points, self.of, what)

    def to_json_dict(self):
        """Return the ``lyapunov_scope`` object."""
        return {'points': int(self.points), 'of': int(self.of),
                'fraction': float(self.fraction), 'data': self.data}


def coverage_if_reported(passed, data, minimum):
    """
    Return the :class:`LyapunovCoverage` of the per-point checks ``passed`` if it is reported.

    ``None`` when its fraction is below ``minimum`` (so a one-point scope is never shown).
    """
    passed = np.asarray(passed, dtype=bool)
    coverage = LyapunovCoverage(points=int(np.sum(passed)), of=int(passed.size), data=data)
    return coverage if coverage.fraction >= minimum and coverage.points > 0 else None
