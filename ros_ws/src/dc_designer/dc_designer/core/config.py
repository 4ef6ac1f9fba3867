"""
The settings of one design (no rclpy): formulation, weights, variant, relaxation, solver.

:class:`DesignConfig` checks every field that does not need the model at construction and
the weights against the model in :meth:`DesignConfig.weights`; it is immutable, so a design
never changes the settings it was given (``dataclasses.replace`` makes a variant).
"""

from dataclasses import dataclass, field
from typing import Optional

from dc_common.validation import check_psd, NamedValueError
from dc_designer.core.certificate import DEFAULT_DECREASE_MARGIN, DEFAULT_REL_TOL
from dc_designer.core.evidence import DEFAULT_MAX_DIVERGENCE
from dc_designer.core.relaxations import check_relaxation
from dc_designer.core.sdp import check_backend, DEFAULT_BACKEND
from dc_designer.core.sdp.spec import FORMULATIONS
import numpy as np

VARIANTS = ('paper', 'published')
VERTICES = ('jacobians', 'learned')


@dataclass(frozen=True)
class DesignConfig:
    """
    Settings of one design.

    Attributes
    ----------
    formulation : {'lqr', 'robust', 'dc'}
        LQR about the origin, robust LQR over the hull, data-conforming robust LQR.
    gamma : float
        DC regularisation weight (``>= 0``; ignored unless ``formulation == 'dc'``).
    Q, R, V, W : array_like or None
        Cost weights, exploration covariance and the design's process noise covariance;
        ``None`` takes the model's default. Flat row-major lists are accepted.
    variant : {'paper', 'published'}
        ``'published'`` switches on the authors' departures that concern the design
        (``docs/numerics.md``, items 1, 2 and 4): ``W = 0`` in the SDP, their ``Z1`` block and
        ``Upsilon``, statistics divided by ``N``. Their margins ``Sigma >= 1e-5 I`` (LQR,
        robust) and ``1e-6 I`` (DC) come with it; the paper variant uses ``1e-6 I``.
    relax : str
        ``'none'``: strict. Otherwise a relaxation of :mod:`dc_designer.core.relaxations`
        (``'soft'``, ``'scenario'``, ``'trim'``, ``'fixedpoint'``): it applies only when the
        strict problem has no certified gain; its gain is never certified unless the
        certificate holds at every recorded point, and carries its Lyapunov coverage.
    normalisation : {'n_plus_1', 'n'} or None
        Override the variant's normalisation of the statistics (item 4).
    w_zero : bool or None
        Override the variant's choice of ``W = 0`` in the SDP (item 1).
    z1_block : {'paper', 'published'} or None
        Override the variant's ``Z1`` block and ``Upsilon`` (item 2).
    backend : str
        An SDP backend of :mod:`dc_designer.core.sdp`: ``'clarabel'`` (default, the conic
        problem assembled for Clarabel directly, about 10x faster) or ``'cvxpy'`` (the
        readable reference). Tests hold them to the same answer.
    min_samples : int
        Fewer recorded pairs is ``bad_input``.
    cert_tol : float
        Relative tolerance of the certificate's cost bound.
    cert_margin : float
        Relative margin ``m > 0`` of the certificate's strict Lyapunov decrease.
    coverage_min : float
        Smallest fraction of the points a gain's Lyapunov coverage must reach to be
        reported (``lyapunov_scope``); in ``[0, 1]``.
    max_divergence : float
        A validation is a basis for a gain when its upper bound on the divergence
        probability is at most this (in ``(0, 1)``).
    solver_options : dict
        Clarabel settings by name (over the project's tolerances).
    soft_penalty : float or None
        Weight of the slacks of ``relax='soft'`` in units of ``tr Q + tr R``; ``None``:
        the soft relaxation's default (``fixedpoint`` sets its own).
    seed : int
        Seed of the model rollouts of ``relax='fixedpoint'`` (unused otherwise).
    fixedpoint_rounds : int
        Most design rounds of ``relax='fixedpoint'``.
    vertices : {'jacobians', 'learned'}
        Where the candidate models come from: the model's Jacobians at the recorded points
        (the gain-scheduling case), or a model learned from the recorded transitions
        (:mod:`dc_designer.core.identification`; no equation of the plant is used, ``Q``,
        ``R``, ``V`` must be given and ``W`` is the fit's residual covariance).
    learn_refits : int
        Bootstrap refits of a learned model (its uncertainty).

    """

    formulation: str = 'dc'
    gamma: float = 10.0
    Q: Optional[object] = None
    R: Optional[object] = None
    V: Optional[object] = None
    W: Optional[object] = None
    variant: str = 'paper'
    relax: str = 'none'
    normalisation: Optional[str] = None
    w_zero: Optional[bool] = None
    z1_block: Optional[str] = None
    backend: str = DEFAULT_BACKEND
    min_samples: int = 1
    cert_tol: float = DEFAULT_REL_TOL
    cert_margin: float = DEFAULT_DECREASE_MARGIN
    coverage_min: float = 0.5
    max_divergence: float = DEFAULT_MAX_DIVERGENCE
    solver_options: dict = field(default_factory=dict)
    soft_penalty: Optional[float] = None
    seed: int = 0
    fixedpoint_rounds: int = 10
    vertices: str = 'jacobians'
    learn_refits: int = 20

    def __post_init__(self):
        """Check the fields that do not need the model."""
        if self.formulation not in FORMULATIONS:
            raise NamedValueError('formulation', 'expected one of %s but found %r'
                                                 % (FORMULATIONS, self.formulation))
        if self.variant not in VARIANTS:
            raise NamedValueError('variant', 'expected one of %s but found %r'
                                             % (VARIANTS, self.variant))
        check_relaxation(self.relax)
        try:
            gamma = float(self.gamma)
        except (TypeError, ValueError):
            raise NamedValueError('gamma', 'expected a number >= 0 but found %r'
                                  % (self.gamma,)) from None
        if not np.isfinite(gamma) or gamma < 0:
            raise NamedValueError('gamma', 'expected a finite number >= 0 but found %r'
                                  % self.gamma)
        object.__setattr__(self, 'gamma', gamma)
        if self.z1_block not in (None, 'paper', 'published'):
            raise NamedValueError('z1_block', "expected 'paper' or 'published' but found %r"
                                              % (self.z1_block,))
        if self.w_zero not in (None, True, False):
            raise NamedValueError('w_zero', 'expected a boolean but found %r' % (self.w_zero,))
        check_backend(self.backend)
        if self.normalisation not in (None, 'n_plus_1', 'n'):
            raise NamedValueError('normalisation', "expected 'n_plus_1' or 'n' but found %r"
                                                   % (self.normalisation,))
        if int(self.min_samples) != self.min_samples or self.min_samples < 1:
            raise NamedValueError('min_samples', 'expected an integer >= 1 but found %r'
                                                 % (self.min_samples,))
        if not (np.isfinite(self.cert_tol) and self.cert_tol >= 0):
            raise NamedValueError('cert_tol', 'expected a finite number >= 0')
        if not (np.isfinite(self.cert_margin) and self.cert_margin > 0):
            raise NamedValueError('cert_margin', 'expected a finite number > 0 but found %r'
                                                 % (self.cert_margin,))
        if not (np.isfinite(self.coverage_min) and 0.0 <= self.coverage_min <= 1.0):
            raise NamedValueError('coverage_min', 'expected a number in [0, 1] but found %r'
                                                  % (self.coverage_min,))
        if not (np.isfinite(self.max_divergence) and 0.0 < self.max_divergence < 1.0):
            raise NamedValueError('max_divergence', 'expected a number in (0, 1) but found %r'
                                                    % (self.max_divergence,))
        if self.soft_penalty is not None and not (
                isinstance(self.soft_penalty, (int, float)) and not isinstance(
                    self.soft_penalty, bool) and np.isfinite(self.soft_penalty)
                and self.soft_penalty > 0):
            raise NamedValueError('soft_penalty', 'expected a finite number > 0 or None but '
                                  'found %r' % (self.soft_penalty,))
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise NamedValueError('seed', 'expected an integer >= 0 but found %r' % (self.seed,))
        if (isinstance(self.fixedpoint_rounds, bool)
                or int(self.fixedpoint_rounds) != self.fixedpoint_rounds
                or self.fixedpoint_rounds < 1):
            raise NamedValueError('fixedpoint_rounds', 'expected an integer >= 1 but found %r'
                                                       % (self.fixedpoint_rounds,))
        self.check_learned()

    def check_learned(self):
        """Raise :class:`~dc_common.validation.NamedValueError` unless the settings suit it."""
        if self.vertices not in VERTICES:
            raise NamedValueError('vertices', 'expected one of %s but found %r'
                                              % (VERTICES, self.vertices))
        if (isinstance(self.learn_refits, bool) or int(self.learn_refits) != self.learn_refits
                or self.learn_refits < 0):
            raise NamedValueError('learn_refits', 'expected an integer >= 0 but found %r'
                                                  % (self.learn_refits,))
        if self.vertices != 'learned':
            return
        missing = [name for name in ('Q', 'R', 'V') if getattr(self, name) is None]
        if missing:
            # Named by the first one unset (a parameter error names one parameter).
            raise NamedValueError(missing[0], 'learned vertices take the weights from the '
                                  'settings (the data carry no cost); expected Q, R and V '
                                  'set but %s %s unset' % (', '.join(missing), 'is' if
                                                           len(missing) == 1 else 'are'))
        if self.W is not None:
            raise NamedValueError('W', 'with learned vertices W is the residual covariance of '
                                  'the fit; expected it unset')
        if self.relax == 'scenario':
            raise NamedValueError('relax', 'the scenario bound needs i.i.d. samples, and '
                                  'learned vertices are %d models per recorded point (the fit '
                                  'and its refits); expected another relaxation than '
                                  "'scenario'" % (int(self.learn_refits) + 1))

    def weights(self, model):
        """
        Return ``(Q, R, V, W)`` checked against ``model``'s sizes.

        ``W`` is the one used in the SDP: zero in the published variant.
        """
        n_x, n_u = model.n_x, model.n_u
        defaults = model.defaults()
        Q = check_psd('Q', defaults['Q'] if self.Q is None else self.Q, n_x)
        R = check_psd('R', defaults['R'] if self.R is None else self.R, n_u, strict=True)
        V = check_psd('V', defaults['V'] if self.V is None else self.V, n_u, strict=True)
        W = check_psd('W', defaults['W'] if self.W is None else self.W, n_x)
        if self.resolved_w_zero:
            W = np.zeros((n_x, n_x))
        return Q, R, V, W

    @property
    def resolved_w_zero(self):
        """Return whether the SDP uses ``W = 0``: the override, else the variant's."""
        return self.variant == 'published' if self.w_zero is None else bool(self.w_zero)

    @property
    def resolved_z1_block(self):
        """Return the ``Z1`` block in force: the override, else the variant's."""
        if self.z1_block is not None:
            return self.z1_block
        return 'published' if self.variant == 'published' else 'paper'

    @property
    def resolved_normalisation(self):
        """Normalisation in force: the override, else the variant's."""
        if self.normalisation is not None:
            return self.normalisation
        return 'n' if self.variant == 'published' else 'n_plus_1'

    @property
    def sigma_min(self):
        """Margin ``Sigma >= sigma_min I`` of the SDP."""
        if self.variant == 'published' and self.formulation != 'dc':
            return 1e-5
        return 1e-6
