"""
What a design returns: an immutable, typed result with its provenance (no rclpy).

:class:`DesignResult` is frozen; a relaxation that builds on another design makes its own
with ``dataclasses.replace``. Its parts are typed too: the certificate's scope
(:class:`CertificateScope`), the solver statistics (``SolverStats``), the timings
(:class:`Timings`) and, for a relaxed design, a :class:`RelaxationReport` with the strict
attempt it started from and the relaxation's own typed details. :meth:`DesignResult.to_json_dict`
is the ``design --json`` object, the service reply's core and the design files' content.
"""

from dataclasses import dataclass, field, replace
import time
from typing import Optional

from dc_common.jsonable import json_ready
from dc_designer.core.certificate import DEFAULT_DECREASE_MARGIN, DEFAULT_REL_TOL
from dc_designer.core.evidence import DEFAULT_MAX_DIVERGENCE, LyapunovCoverage, Validation
from dc_designer.core.sdp.spec import SolverStats
import numpy as np

# The status vocabulary of designs (JSON ``status``, diagnostics ``last_status``), the SDP
# backends' too (SdpSolution.status: optimal, inaccurate, infeasible, solver_error).
STATUSES = ('optimal', 'infeasible', 'inaccurate', 'uncertified', 'bad_input', 'solver_error')
# The two statuses an experiment's baseline adds for a record that is no design's: a
# certainty-equivalence gain that is not finite, a redesign the baseline leaves out
# (iterate's ce_once).
NUMERICAL_ERROR = 'numerical_error'
SKIPPED = 'skipped'
# A strict design with one of these statuses lets a relaxation try.
RELAXABLE_STATUSES = ('infeasible', 'inaccurate', 'uncertified')
SCOPE_KINDS = ('none', 'full_hull', 'origin_linearisation')


@dataclass(frozen=True)
class CertificateScope:
    """
    The set of models a gain is certified on.

    Attributes
    ----------
    kind : str
        One of :data:`SCOPE_KINDS`: ``'none'`` (no certificate), ``'full_hull'`` (the
        models at every recorded point, hence their hull), ``'origin_linearisation'`` (the
        one model of an LQR design). A gain certified on part of the data is not
        certified: it carries a :class:`~dc_designer.core.evidence.LyapunovCoverage`.
    text : str
        The sentence of ``certified_scope``.
    points : int
        The data points whose models' hull is the scope.
    of_points : int
        The points the scope was chosen from.
    vertices : int
        Vertices of the scope's hull (0: not enumerated).

    """

    kind: str
    text: str
    points: int = 0
    of_points: int = 0
    vertices: int = 0

    def __post_init__(self):
        """Check the kind."""
        if self.kind not in SCOPE_KINDS:
            raise ValueError('kind: expected one of %s but found %r' % (SCOPE_KINDS, self.kind))

    @property
    def full_hull(self):
        """Tell whether the scope is the hull of every recorded point."""
        return self.kind == 'full_hull'

    def to_json_dict(self):
        """Return the ``scope`` object of ``design --json``."""
        return {'kind': self.kind, 'points': int(self.points),
                'of_points': int(self.of_points), 'vertices': int(self.vertices)}


NO_SCOPE = CertificateScope('none', 'none')


def full_hull_scope(n_vertices, n_points=None, inclusion='sampled-Jacobian inclusion'):
    """
    Return the scope of a certificate at every recorded point (``n_points``, if known).

    The sentence says what is proven: quadratic stability of the difference inclusion of
    the sampled Jacobians, not of the nonlinear plant. ``n_vertices`` ``None``: the hull's
    vertices were not enumerated (``hull_selection``); ``vertices`` is then 0.
    """
    points = '' if n_points is None else 'all %d recorded points, ' % n_points
    if n_vertices is None:  # a hull too high-dimensional to enumerate: every point checked
        text = ('full hull (%svertices not enumerated): quadratic stability of the %s'
                % (points, inclusion))
    else:
        text = ('full hull (%s%d of %d vertices): quadratic stability of the %s'
                % (points, n_vertices, n_vertices, inclusion))
    return CertificateScope('full_hull', text, points=n_points or 0, of_points=n_points or 0,
                            vertices=n_vertices or 0)


ORIGIN_SCOPE = CertificateScope(
    'origin_linearisation', 'the linearisation at the origin (1 model; not the recorded '
    'data): local stability of the noise-free plant at x = 0', points=0, of_points=0,
    vertices=1)


@dataclass(frozen=True)
class Timings:
    """Wall times of a design's phases in seconds (``None``: the phase did not run)."""

    total_s: float = 0.0
    statistics_s: Optional[float] = None
    vertices_hull_s: Optional[float] = None
    build_s: Optional[float] = None
    solve_s: Optional[float] = None

    def to_json_dict(self):
        """Return the phases that ran."""
        fields = (('statistics_s', self.statistics_s), ('vertices_hull_s', self.vertices_hull_s),
                  ('build_s', self.build_s), ('solve_s', self.solve_s),
                  ('total_s', self.total_s))
        return {key: float(value) for key, value in fields if value is not None}


@dataclass(frozen=True)
class RelaxationReport:
    """
    The strict attempt a relaxed design started from, and the relaxation's own record.

    Attributes
    ----------
    strict_status : str
        Status of the strict design on the full hull.
    ran : bool
        Whether the relaxation ran (it does not when the strict design has a gain).
    strict_reason : str or None
        Why the strict design had no gain.
    stable_point_fraction : float or None
        Fraction of the recorded points at which the returned gain's closed loop is Schur.
    details : object or None
        The relaxation's typed details (a frozen dataclass with ``to_json_dict``).

    """

    strict_status: str
    ran: bool = False
    strict_reason: Optional[str] = None
    stable_point_fraction: Optional[float] = None
    details: Optional[object] = None

    def to_json_dict(self):
        """Return the ``details`` object of ``design --json``."""
        if not self.ran:
            return {'strict_status': self.strict_status}
        out = {'strict_status': self.strict_status, 'strict_reason': self.strict_reason,
               'stable_point_fraction': self.stable_point_fraction}
        if self.details is not None:
            out.update(self.details.to_json_dict())
        return out


@dataclass(frozen=True)
class DesignResult:
    """
    Outcome of a design with its provenance.

    ``K`` is set only for a finite gain from an optimal solve (:attr:`has_gain`), certified
    or not: :attr:`basis` says what stands behind it. A strict design sets it only with its
    certificate (a strict solve whose certificate fails is ``'uncertified'``, no gain);
    a relaxed design sets it with ``certified`` false unless the certificate holds at every
    recorded point, and carries its :attr:`lyapunov_scope` and, where rollouts judged it,
    its :attr:`validation`. ``learned_model`` is the fit's record when the candidate models
    were learned from the transitions (:func:`dc_designer.core.identification.learn_model`).
    ``Sigma``, ``objective`` and the certificate figures are kept for
    failed designs too when the solver produced them, for diagnosis.
    """

    status: str
    formulation: str
    variant: str
    relax: str
    gamma: float
    K: Optional[np.ndarray] = None
    Sigma: Optional[np.ndarray] = None
    objective: Optional[float] = None
    certified: bool = False
    scope: CertificateScope = NO_SCOPE
    reason: Optional[str] = None
    n_samples: int = 0
    n_points: int = 0
    n_vertices: int = 0
    vertex_indices: Optional[np.ndarray] = None
    Gamma_des: Optional[np.ndarray] = None
    Gamma_data: Optional[np.ndarray] = None
    divergence: Optional[float] = None
    dc_regulariser: Optional[float] = None
    max_spectral_radius: Optional[float] = None
    worst_lmi_margin: Optional[float] = None
    cert_tol: float = DEFAULT_REL_TOL
    cert_margin: float = DEFAULT_DECREASE_MARGIN
    lyapunov_scope: Optional[LyapunovCoverage] = None
    validation: Optional[Validation] = None
    max_divergence: float = DEFAULT_MAX_DIVERGENCE
    discarded: int = 0
    max_violation: float = 0.0
    solver: Optional[SolverStats] = None
    timings: Timings = field(default_factory=Timings)
    relaxation_report: Optional[RelaxationReport] = None
    learned_model: Optional[dict] = None

    def __post_init__(self):
        """Check the status."""
        if self.status not in STATUSES:
            raise ValueError('status: expected one of %s but found %r' % (STATUSES, self.status))

    @property
    def has_gain(self):
        """Return whether a finite gain from an optimal solve exists (certified or not)."""
        return self.K is not None and self.status == 'optimal' and \
            bool(np.all(np.isfinite(self.K)))

    @property
    def basis(self):
        """Return what stands behind the gain: ``'certificate'``, ``'validation'``, ``'none'``."""
        if not self.has_gain:
            return 'none'
        if self.certified:
            return 'certificate'
        if self.validation is not None and self.validation.passes(self.max_divergence):
            return 'validation'
        return 'none'

    def statement(self):
        """Return the one-line claim the gain carries (what a user may say of it)."""
        if not self.has_gain:
            return 'no gain'
        if self.certified:
            return 'certified on ' + self.scope.text
        parts = [self.validation.sentence()] if self.validation is not None else []
        if self.lyapunov_scope is not None:
            parts.append(self.lyapunov_scope.sentence())
        return '; '.join(parts) or 'no certificate, no validation'

    @property
    def certified_scope(self):
        """Return the sentence saying what the gain is certified on."""
        return self.scope.text

    @property
    def full_hull_certified(self):
        """Return whether the scope is the hull of every recorded point."""
        return self.scope.full_hull

    @property
    def solve_time_s(self):
        """Time inside the solver call (build excluded)."""
        return self.timings.solve_s or 0.0

    @property
    def total_time_s(self):
        """Wall time of the whole design."""
        return self.timings.total_s

    def finished(self, started, **timings):
        """Return a copy whose total time runs from ``started`` (``perf_counter``) to now."""
        return replace(self, timings=replace(self.timings, total_s=time.perf_counter() - started,
                                             **timings))

    def to_json_dict(self):
        """Return the ``design --json`` object (JSON-serialisable, no NaN)."""
        return json_ready({
            'status': self.status,
            'has_gain': bool(self.has_gain),
            'basis': self.basis,
            'certified': bool(self.certified),
            'statement': self.statement(),
            'lyapunov_scope': (None if self.lyapunov_scope is None else
                               self.lyapunov_scope.to_json_dict()),
            'validation': None if self.validation is None else self.validation.to_json_dict(),
            'certified_scope': self.certified_scope,
            'full_hull_certified': bool(self.full_hull_certified),
            'scope': self.scope.to_json_dict(),
            'K': self.K,
            'objective': self.objective,
            'n_samples': int(self.n_samples),
            'n_vertices': int(self.n_vertices),
            'solve_time_s': float(self.solve_time_s),
            'total_time_s': float(self.total_time_s),
            'divergence': self.divergence,
            'dc_regulariser': self.dc_regulariser,
            'reason': self.reason,
            'formulation': self.formulation,
            'variant': self.variant,
            'gamma': float(self.gamma),
            'relaxation': self.relax,
            'discarded': int(self.discarded),
            'max_violation': self.max_violation,
            'max_spectral_radius': self.max_spectral_radius,
            'worst_lmi_margin': self.worst_lmi_margin,
            'cert_tol': float(self.cert_tol),
            'cert_margin': float(self.cert_margin),
            'Sigma': self.Sigma,
            'Gamma_des': self.Gamma_des,
            # The iterate of a failed solve is diagnostic, never a gain: not reported.
            'solver': {} if self.solver is None else self.solver.to_json_dict(),
            'timings': self.timings.to_json_dict(),
            'details': ({} if self.relaxation_report is None else
                        self.relaxation_report.to_json_dict()),
            'vertices': 'jacobians' if self.learned_model is None else 'learned',
            'learned_model': self.learned_model,
        })


def failed_design(config, status, reason, started=None, **fields):
    """Return a result without a gain (the total time from ``started``, if given)."""
    result = DesignResult(status=status, formulation=config.formulation,
                          variant=config.variant, relax=config.relax, gamma=config.gamma,
                          reason=reason, cert_tol=config.cert_tol,
                          cert_margin=config.cert_margin,
                          max_divergence=config.max_divergence, **fields)
    return result if started is None else result.finished(started)


def without_gain(result, status, reason):
    """Return ``result`` with no gain, no certificate, no coverage and ``status``, ``reason``."""
    return replace(result, status=status, reason=reason, K=None, certified=False,
                   scope=NO_SCOPE, lyapunov_scope=None)
