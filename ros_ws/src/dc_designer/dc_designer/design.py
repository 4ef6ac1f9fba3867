"""
The design core: data -> statistics -> vertices -> hull -> SDP -> certificate -> gain.

Sign convention: the gain ``K`` is applied as ``u = K x + v`` (no minus sign), so the LQR
gain of a linear model is ``K = -(R + B'PB)^-1 B'PA``.

A gain is returned only when the solver reports ``optimal`` and the independent
certificate (:mod:`dc_designer.certificate`) holds over ``certified_scope``; otherwise
``K`` is ``None`` and ``reason`` says why. This module never imports rclpy.
"""

from dataclasses import dataclass, field
import time
from typing import Optional

from dc_designer.certificate import certify, DEFAULT_REL_TOL
from dc_designer.hull import hull_vertex_indices
from dc_designer.moments import (check_data, data_statistics, design_covariance,
                                 jeffreys_divergence)
from dc_designer.sdp import FORMULATIONS, SdpSpec, solve_spec
from dc_plant.validation import check_psd
import numpy as np

VARIANTS = ('paper', 'published')
RELAXATIONS = ('none', 'soft', 'scenario', 'trim', 'fixedpoint')
STATUSES = ('optimal', 'infeasible', 'inaccurate', 'uncertified', 'bad_input', 'solver_error')


@dataclass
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
        (DESIGN.md section 5 items 1, 2 and 4): ``W = 0`` in the SDP, their ``Z1`` block and
        ``Upsilon``, statistics divided by ``N``. Their margins ``Sigma >= 1e-5 I`` (LQR,
        robust) and ``1e-6 I`` (DC) come with it; the paper variant uses ``1e-6 I``.
    relax : {'none', 'soft', 'scenario', 'trim', 'fixedpoint'}
        ``'none'``: strict. The others (:mod:`dc_designer.relax`,
        :mod:`dc_designer.fixedpoint`) apply only when the strict problem has no certified
        gain, and state what their gain is certified for.
    normalisation : {'n_plus_1', 'n'} or None
        Override the variant's normalisation of the statistics (item 4).
    w_zero : bool or None
        Override the variant's choice of ``W = 0`` in the SDP (item 1).
    z1_block : {'paper', 'published'} or None
        Override the variant's ``Z1`` block and ``Upsilon`` (item 2).
    backend : {'clarabel', 'cvxpy'}
        ``'clarabel'`` (default): the conic problem assembled for Clarabel directly
        (:mod:`dc_designer.sdp_clarabel`, about 10x faster); ``'cvxpy'``: the readable
        reference formulation (:mod:`dc_designer.sdp`). Tests hold them to the same answer.
    min_samples : int
        Fewer recorded pairs is ``bad_input``.
    cert_tol : float
        Relative tolerance of the certificate's LMI check.
    solver_options : dict
        Passed to Clarabel through cvxpy.
    soft_penalty : float or None
        Weight of the slacks of ``relax='soft'`` in units of ``tr Q + tr R``; ``None``:
        :data:`dc_designer.relax.SOFT_PENALTY` (``fixedpoint`` sets its own).
    seed : int
        Seed of the model rollouts of ``relax='fixedpoint'`` (unused otherwise).
    fixedpoint_rounds : int
        Most design rounds of ``relax='fixedpoint'``.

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
    backend: str = 'clarabel'
    min_samples: int = 1
    cert_tol: float = DEFAULT_REL_TOL
    solver_options: dict = field(default_factory=dict)
    soft_penalty: Optional[float] = None
    seed: int = 0
    fixedpoint_rounds: int = 10

    def __post_init__(self):
        """Check the fields that do not need the model."""
        if self.formulation not in FORMULATIONS:
            raise ValueError('formulation: expected one of %s but found %r'
                             % (FORMULATIONS, self.formulation))
        if self.variant not in VARIANTS:
            raise ValueError('variant: expected one of %s but found %r'
                             % (VARIANTS, self.variant))
        if self.relax not in RELAXATIONS:
            raise ValueError('relax: expected one of %s but found %r'
                             % (RELAXATIONS, self.relax))
        try:
            gamma = float(self.gamma)
        except (TypeError, ValueError):
            raise ValueError('gamma: expected a number >= 0 but found %r' % (self.gamma,)) \
                from None
        if not np.isfinite(gamma) or gamma < 0:
            raise ValueError('gamma: expected a finite number >= 0 but found %r' % self.gamma)
        self.gamma = gamma
        if self.z1_block not in (None, 'paper', 'published'):
            raise ValueError("z1_block: expected 'paper' or 'published' but found %r"
                             % (self.z1_block,))
        if self.w_zero not in (None, True, False):
            raise ValueError('w_zero: expected a boolean but found %r' % (self.w_zero,))
        if self.backend not in ('cvxpy', 'clarabel'):
            raise ValueError("backend: expected 'cvxpy' or 'clarabel' but found %r"
                             % (self.backend,))
        if self.normalisation not in (None, 'n_plus_1', 'n'):
            raise ValueError("normalisation: expected 'n_plus_1' or 'n' but found %r"
                             % (self.normalisation,))
        if int(self.min_samples) != self.min_samples or self.min_samples < 1:
            raise ValueError('min_samples: expected an integer >= 1 but found %r'
                             % (self.min_samples,))
        if not (np.isfinite(self.cert_tol) and self.cert_tol >= 0):
            raise ValueError('cert_tol: expected a finite number >= 0')
        if self.soft_penalty is not None and not (
                isinstance(self.soft_penalty, (int, float)) and not isinstance(
                    self.soft_penalty, bool) and np.isfinite(self.soft_penalty)
                and self.soft_penalty > 0):
            raise ValueError('soft_penalty: expected a finite number > 0 or None but found %r'
                             % (self.soft_penalty,))
        if isinstance(self.seed, bool) or int(self.seed) != self.seed or self.seed < 0:
            raise ValueError('seed: expected an integer >= 0 but found %r' % (self.seed,))
        if (isinstance(self.fixedpoint_rounds, bool)
                or int(self.fixedpoint_rounds) != self.fixedpoint_rounds
                or self.fixedpoint_rounds < 1):
            raise ValueError('fixedpoint_rounds: expected an integer >= 1 but found %r'
                             % (self.fixedpoint_rounds,))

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


@dataclass
class DesignResult:
    """
    Outcome of a design with its provenance.

    ``K`` is set only when ``has_gain``: the solve was optimal and the certificate holds
    over ``certified_scope``. ``Sigma``, ``objective`` and the certificate figures are kept
    for failed designs too when the solver produced them, for diagnosis.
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
    certified_scope: str = 'none'
    full_hull_certified: bool = False
    reason: Optional[str] = None
    n_samples: int = 0
    n_points: int = 0
    n_vertices: int = 0
    vertex_indices: Optional[np.ndarray] = None
    Gamma_des: Optional[np.ndarray] = None
    Gamma_data: Optional[np.ndarray] = None
    divergence: Optional[float] = None
    max_spectral_radius: Optional[float] = None
    worst_lmi_margin: Optional[float] = None
    cert_tol: float = DEFAULT_REL_TOL
    discarded: int = 0
    max_violation: float = 0.0
    solver: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    extras: dict = field(default_factory=dict)

    @property
    def has_gain(self):
        """Return whether a finite gain certified over its stated scope exists."""
        return self.K is not None and self.certified and bool(np.all(np.isfinite(self.K)))

    @property
    def solve_time_s(self):
        """Time inside the solver call (build excluded)."""
        return self.timings.get('solve_s', 0.0)

    @property
    def total_time_s(self):
        """Wall time of the whole design."""
        return self.timings.get('total_s', 0.0)

    def to_json_dict(self):
        """Return the ``design --json`` object (JSON-serialisable, no NaN)."""
        def matrix(value):
            return None if value is None else np.asarray(value, dtype=float).tolist()

        def number(value):
            if value is None or not np.isfinite(value):
                return None
            return float(value)

        return {
            'status': self.status,
            'certified': bool(self.certified),
            'certified_scope': self.certified_scope,
            'full_hull_certified': bool(self.full_hull_certified),
            'K': matrix(self.K),
            'objective': number(self.objective),
            'n_samples': int(self.n_samples),
            'n_vertices': int(self.n_vertices),
            'solve_time_s': float(self.solve_time_s),
            'total_time_s': float(self.total_time_s),
            'divergence': number(self.divergence),
            'reason': self.reason,
            'formulation': self.formulation,
            'variant': self.variant,
            'gamma': float(self.gamma),
            'relaxation': self.relax,
            'discarded': int(self.discarded),
            'max_violation': number(self.max_violation),
            'max_spectral_radius': number(self.max_spectral_radius),
            'worst_lmi_margin': number(self.worst_lmi_margin),
            'cert_tol': float(self.cert_tol),
            'Sigma': matrix(self.Sigma),
            'Gamma_des': matrix(self.Gamma_des),
            # The iterate of a failed solve is diagnostic, never a gain: not reported.
            'solver': _jsonable({key: value for key, value in self.solver.items()
                                 if key != 'iterate'}),
            'timings': {key: float(value) for key, value in self.timings.items()},
            'details': _jsonable(self.extras),
        }


def _jsonable(value):
    """Return ``value`` with arrays as lists and non-finite floats as ``None``."""
    if isinstance(value, dict):
        return {str(key): _jsonable(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(item) for item in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        return float(value) if np.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    return value


def model_vertices(model, X, U, formulation):
    """
    Return the candidate linear models ``(A (N, n, n), B (N, n, m))`` for a design.

    ``'lqr'``: the single Jacobian at the origin. Otherwise the Jacobians at the recorded
    points (the gain-scheduling case, paper eq. "samples2vertex").
    """
    if formulation == 'lqr':
        A, B = model.jacobians(np.zeros((1, model.n_x)), np.zeros((1, model.n_u)))
        return A, B
    return model.jacobians(X, U)


def hull_of_models(A, B):
    """Return the indices of the models that are vertices of the hull of ``[A_i B_i]``."""
    points = np.concatenate([A.reshape(A.shape[0], -1), B.reshape(B.shape[0], -1)], axis=1)
    return hull_vertex_indices(points)


def _violation(worst_margin, tol):
    """Return the LMI violation ``-margin`` beyond the certificate's tolerance, else 0."""
    return float(-worst_margin) if worst_margin < -tol else 0.0


def _failure(config, status, reason, started, **extra):
    """Build a result without a gain."""
    result = DesignResult(status=status, formulation=config.formulation,
                          variant=config.variant, relax=config.relax, gamma=config.gamma,
                          reason=reason, cert_tol=config.cert_tol, **extra)
    result.timings['total_s'] = time.perf_counter() - started
    return result


def design_from_data(X, U, model, config, X_next=None):
    """
    Design a gain from recorded data.

    Parameters
    ----------
    X : array_like, shape (N, n_x)
        Recorded states.
    U : array_like, shape (N, n_u)
        The inputs applied at them.
    model : dc_plant.models.PlantModel
        Supplies the Jacobians (gain-scheduling case) and default weights.
    config : DesignConfig
        Formulation, weights, variant and solver settings.
    X_next : array_like, optional
        Successor states; kept for the data-driven vertices of a later issue.

    Returns
    -------
    DesignResult
        ``status == 'bad_input'`` (with the reason) for data or weights that fail their
        checks; no exception escapes for bad input.

    """
    started = time.perf_counter()
    try:
        weights = config.weights(model)
        X, U = check_data(X, U, min_samples=config.min_samples)
        if X.shape[1] != model.n_x or U.shape[1] != model.n_u:
            raise ValueError('X, U: expected %d state and %d input columns for model %s but '
                             'found %d and %d' % (model.n_x, model.n_u, model.name,
                                                  X.shape[1], U.shape[1]))
        stats = data_statistics(X, U, config.resolved_normalisation)
        if config.formulation == 'dc' and np.min(np.linalg.eigvalsh(stats.Gamma)) <= 0:
            raise ValueError('X, U: Gamma_data is singular (the data do not excite every '
                             'state-input direction); the dc formulation needs it invertible')
    except ValueError as error:
        return _failure(config, 'bad_input', str(error), started,
                        n_samples=int(np.shape(X)[0]) if np.ndim(X) == 2 else 0)
    t_stats = time.perf_counter()
    if config.relax == 'fixedpoint' and config.formulation != 'lqr':
        from dc_designer.fixedpoint import design_fixed_point

        result = design_fixed_point(X, U, model, config, started)
        result.timings['statistics_s'] = t_stats - started
        return result
    A_all, B_all = model_vertices(model, X, U, config.formulation)
    if config.relax != 'none' and config.formulation != 'lqr':
        from dc_designer.relax import design_relaxed

        result = design_relaxed(A_all, B_all, X, U, stats, weights, config, started)
        result.n_points = A_all.shape[0]
        result.timings['statistics_s'] = t_stats - started
        return result
    indices = hull_of_models(A_all, B_all)
    t_hull = time.perf_counter()
    result = design_from_vertices(A_all[indices], B_all[indices], stats, weights, config,
                                  started=started)
    result.n_points = A_all.shape[0]
    result.vertex_indices = indices
    result.timings['statistics_s'] = t_stats - started
    result.timings['vertices_hull_s'] = t_hull - t_stats
    return result


def design_from_vertices(A, B, stats, weights, config, started=None, slack_penalty=None):
    """
    Solve the SDP of ``config`` on the vertices ``A (m, n_x, n_x)``, ``B (m, n_x, n_u)``.

    Parameters
    ----------
    A, B : ndarray
        Vertices.
    stats : DataStatistics
        Data moments (regulariser of the DC formulation and the divergence report).
    weights : tuple
        ``(Q, R, V, W)`` as returned by :meth:`DesignConfig.weights`.
    config : DesignConfig
        Formulation, variant and solver settings.
    started : float, optional
        ``time.perf_counter()`` at the start of the enclosing design, for its total time.
    slack_penalty : float, optional
        Solve the soft problem instead (:mod:`dc_designer.relax`); the result then carries
        no gain but ``extras['K_raw']`` and ``extras['slacks_rel']`` (slack / ||Sigma||)
        for the relaxation to certify.

    """
    started = time.perf_counter() if started is None else started
    Q, R, V, W = weights
    spec = SdpSpec(formulation=config.formulation, A=A, B=B, Q=Q, R=R, V=V, W=W,
                   gamma=config.gamma, stats=stats,
                   z1_block=config.resolved_z1_block, sigma_min=config.sigma_min,
                   slack_penalty=slack_penalty)
    solution = solve_spec(spec, backend=config.backend, solver_options=config.solver_options)
    common = {'n_samples': stats.n_samples, 'n_vertices': A.shape[0], 'Gamma_data': stats.Gamma,
              'solver': dict(solution.stats, solver_status=solution.solver_status),
              'Sigma': solution.Sigma, 'objective': solution.objective}
    timings = {'build_s': solution.setup_time_s, 'solve_s': solution.solve_time_s}
    if solution.status != 'optimal':
        reason = {
            'infeasible': 'the %s SDP is infeasible on %d vertices: no gain makes every '
                          'vertex quadratically stable with one Lyapunov matrix'
                          % (config.formulation, A.shape[0]),
            'inaccurate': 'the solver stopped at reduced accuracy (%s); its iterate is not '
                          'used' % solution.solver_status,
        }.get(solution.status, 'solver failed: %s' % (solution.message or
                                                      solution.solver_status))
        result = _failure(config, solution.status, reason, started, **common)
        result.timings.update(timings)
        result.timings['total_s'] = time.perf_counter() - started
        return result
    K = solution.L @ np.linalg.inv(solution.Sigma)
    if slack_penalty is not None:
        result = _failure(config, 'optimal', 'soft solution, not yet certified', started,
                          **common)
        result.extras['K_raw'] = K
        result.extras['slacks_rel'] = solution.slacks / np.linalg.norm(solution.Sigma, 2)
        Gamma_des = design_covariance(solution.Sigma, K, V)
        result.Gamma_des = Gamma_des
        result.divergence = jeffreys_divergence(stats.Gamma, Gamma_des)
        result.timings.update(timings)
        return result
    certificate = certify(K, solution.Sigma, A, B, V, W, rel_tol=config.cert_tol)
    Gamma_des = design_covariance(solution.Sigma, K, V)
    n_vertices = A.shape[0]
    result = DesignResult(
        status='optimal' if certificate.certified else 'uncertified',
        formulation=config.formulation, variant=config.variant, relax=config.relax,
        gamma=config.gamma, K=K if certificate.certified else None,
        certified=certificate.certified,
        certified_scope=('full hull (%d of %d vertices)' % (n_vertices, n_vertices)
                         if certificate.certified else 'none'),
        full_hull_certified=certificate.certified,
        reason=None if certificate.certified else 'certificate failed: ' + certificate.reason,
        Gamma_des=Gamma_des, divergence=jeffreys_divergence(stats.Gamma, Gamma_des),
        max_spectral_radius=certificate.max_spectral_radius,
        worst_lmi_margin=certificate.worst_lmi_margin, cert_tol=config.cert_tol,
        max_violation=_violation(certificate.worst_lmi_margin, config.cert_tol), **common)
    result.timings.update(timings)
    result.timings['total_s'] = time.perf_counter() - started
    return result
