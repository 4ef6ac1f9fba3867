"""
The design: data -> statistics -> vertices -> hull -> SDP -> certificate -> gain.

Sign convention: the gain ``K`` is applied as ``u = K x + v`` (no minus sign), so the LQR
gain of a linear model is ``K = -(R + B'PB)^-1 B'PA``.

:func:`design_with_relaxation` is the design: it checks the data, takes the model's
Jacobians at the recorded points as candidate models (the gain-scheduling case, paper eq.
"samples2vertex"), their hull, and solves the strict SDP on the hull's vertices
(:func:`design_from_vertices`); where the hull is not enumerated (more than
:data:`GENERATION_MIN_MODELS` models, a rank above 8 or a hull the cost rule of
:mod:`dc_designer.core.hull` expects too large) or was enumerated without the directions of
noise (its vertices then only candidates) by constraint generation
(:func:`design_on_models`), certified at every model all the same. A gain is returned
only when the solver reports ``optimal`` and the independent certificate
(:mod:`dc_designer.core.certificate`) holds on every vertex; otherwise ``K`` is ``None``
and ``reason`` says why. When the strict design has no gain, the relaxation it is given
(a module of :mod:`dc_designer.core.relaxations`) is given the problem and the strict
attempt. This module is below the relaxations (they build on it) and never loads one:
:func:`dc_designer.core.full_design.design_from_data`, the design core's entry, loads the
relaxation ``config.relax`` names and passes it in.
"""

from dataclasses import dataclass, replace
import time

from dc_common.validation import check_psd
from dc_designer.core.certificate import certify, spectral_radii
from dc_designer.core.config import DesignConfig
from dc_designer.core.evidence import coverage_if_reported
from dc_designer.core.hull import hull_selection, support_point_indices
from dc_designer.core.identification import learn_model, LearnedModel
from dc_designer.core.moments import (check_data, data_statistics, design_covariance,
                                      jeffreys_divergence)
from dc_designer.core.results import (DesignResult, failed_design, full_hull_scope, NO_SCOPE,
                                      ORIGIN_SCOPE, RELAXABLE_STATUSES, RelaxationReport,
                                      Timings)
from dc_designer.core.sdp import solve_spec
from dc_designer.core.sdp.spec import ConstraintGeneration, dc_regulariser_value, SdpSpec
import numpy as np

__all__ = ['DesignConfig', 'DesignResult', 'RelaxationProblem', 'design_from_vertices',
           'design_with_relaxation', 'design_on_models', 'design_on_points', 'hull_of_models',
           'hull_selection_of_models', 'judged_on_points', 'learned_model_for',
           'learned_model_of_data', 'model_vertices', 'relaxation_report', 'solve_vertices',
           'verdict_at_points']


@dataclass(frozen=True)
class RelaxationProblem:
    """
    What a relaxation is given: the checked data and everything derived from them.

    Attributes
    ----------
    X, U : ndarray
        The recorded points, shapes ``(N, n_x)``, ``(N, n_u)``.
    model : dc_plant.model.models.PlantModel
        Jacobians, weights and (for model-based relaxations) the dynamics.
    config : DesignConfig
        The design settings.
    stats : DataStatistics
        Moments of all the data.
    weights : tuple
        ``(Q, R, V, W)`` of the design.
    A_all, B_all : ndarray
        The candidate models at every recorded point, ``(N, n_x, n_x)``, ``(N, n_x, n_u)``.
    hull_indices : ndarray
        The points whose models are the vertices of their hull, or where it cannot be
        enumerated some of them and the constraints the strict design's rounds added
        (``design_on_models``).
    started : float
        ``time.perf_counter()`` at the start of the design.

    """

    X: np.ndarray
    U: np.ndarray
    model: object
    config: DesignConfig
    stats: object
    weights: tuple
    A_all: np.ndarray
    B_all: np.ndarray
    hull_indices: np.ndarray
    started: float

    @property
    def n_points(self):
        """Return the number of candidate models (``M N`` for ``M`` learned members)."""
        return self.A_all.shape[0]

    @property
    def points_X(self):
        """Return the state of each candidate model's point: ``X`` once per member."""
        return np.tile(self.X, (self.n_points // len(self.X), 1))

    @property
    def points_U(self):
        """Return the input of each candidate model's point: ``U`` once per member."""
        return np.tile(self.U, (self.n_points // len(self.U), 1))


def model_vertices(model, X, U, formulation):
    """
    Return the candidate linear models ``(A (N, n, n), B (N, n, m))`` for a design.

    ``'lqr'``: the single Jacobian at the origin. Otherwise the Jacobians at the recorded
    points (the gain-scheduling case, paper eq. "samples2vertex"); for a model with
    ``candidate_models`` (a learned model, :class:`~dc_designer.core.identification.
    LearnedModel`) the models it names at the points: ``M N`` of them, member-major.
    """
    if formulation == 'lqr':
        A, B = model.jacobians(np.zeros((1, model.n_x)), np.zeros((1, model.n_u)))
        return A, B
    candidates = getattr(model, 'candidate_models', None)
    return model.jacobians(X, U) if candidates is None else candidates(X, U)


def model_points(A, B):
    """Return each model ``[A_i B_i]`` flattened to a row: shape ``(m, n_x (n_x + n_u))``."""
    return np.concatenate([A.reshape(A.shape[0], -1), B.reshape(B.shape[0], -1)], axis=1)


def hull_selection_of_models(A, B, candidates=None):
    """
    Return ``(indices, exact)``: the hull vertices of ``[A_i B_i]``, and whether all of them.

    ``candidates``: indices known to include every vertex (:func:`hull_candidates`); the
    hull is then found among them only. ``exact`` (the selection is complete) is false when
    directions of noise were dropped (``indices`` are then the vertices of the projected
    models: candidates whose recorded models the SDP constrains), or when the hull is not
    enumerated (above :data:`~dc_designer.core.hull.QHULL_MAX_RANK` dimensions or
    :data:`~dc_designer.core.hull.QHULL_MAX_FACETS` facets: some of the vertices,
    :func:`~dc_designer.core.hull.support_point_indices`); :func:`design_on_models`
    completes them either way (:func:`~dc_designer.core.hull.select_hull`).
    """
    points = model_points(A, B)
    if candidates is None:
        return hull_selection(points)
    candidates = np.asarray(candidates, dtype=int)
    indices, exact = hull_selection(points[candidates])
    return candidates[indices], exact


def support_points_of_models(A, B):
    """
    Return the support points of ``[A_i B_i]`` (``hull.support_point_indices``).

    In the varying entries scaled by their ranges: a point that maximises a linear
    functional does so in any affine coordinates, so the span's SVD is not needed.
    """
    points = model_points(A, B)
    high, low = points.max(axis=0), points.min(axis=0)
    spread = high - low
    size = max(1.0, float(np.max(high)), -float(np.min(low)))
    varying = np.flatnonzero(spread > 1e-12 * size)
    if not varying.size:
        return np.array([0])
    if varying.size < points.shape[1]:
        points = points[:, varying]
    return support_point_indices(points, scale=spread[varying])


def hull_of_models(A, B, candidates=None):
    """Return the indices of :func:`hull_selection_of_models` (some vertices if not exact)."""
    return hull_selection_of_models(A, B, candidates)[0]


def hull_candidates(model, X, U, formulation):
    """
    Return indices into :func:`model_vertices` that include every hull vertex, or ``None``.

    ``None`` (search them all) but for a learned model of degree 1 or 2, which knows where
    its vertices can be (:meth:`~dc_designer.core.identification.LearnedModel.hull_candidates`).
    """
    method = getattr(model, 'hull_candidates', None)
    return None if method is None or formulation == 'lqr' else method(X, U)


def _checked(X, U, model, config):
    """Return ``(X, U, stats, weights)`` or raise ``ValueError`` saying what is bad."""
    weights = config.weights(model)
    X, U = check_data(X, U, min_samples=config.min_samples)
    if X.shape[1] != model.n_x or U.shape[1] != model.n_u:
        raise ValueError('X, U: expected %d state and %d input columns for model %s but '
                         'found %d and %d' % (model.n_x, model.n_u, model.name, X.shape[1],
                                              U.shape[1]))
    stats = data_statistics(X, U, config.resolved_normalisation)
    if config.formulation == 'dc' and np.min(np.linalg.eigvalsh(stats.Gamma)) <= 0:
        raise ValueError('X, U: Gamma_data is singular (the data do not excite every '
                         'state-input direction); the dc formulation needs it invertible')
    return X, U, stats, weights


def learned_model_for(X, U, X_next, config):
    """
    Return the :class:`~dc_designer.core.identification.LearnedModel` of the transitions.

    The transitions are the pairs whose successor is known (a NaN row of ``X_next`` is a
    pair without one: the recorder's mark for a lost state, a reset or a gap). The weights
    ``Q``, ``R``, ``V`` are the settings'; ``W`` is the fit's residual covariance.

    Raises
    ------
    ValueError
        ``X_next`` missing, of the wrong shape or with infinite values; too few transitions
        or rank-deficient data (from :func:`~dc_designer.core.identification.learn_model`).

    """
    if X_next is None:
        raise ValueError('X_next: learned vertices need the successor state of each pair '
                         '(a data file with X_next); found none')
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    X_next = np.asarray(X_next, dtype=float)
    if X_next.shape != X.shape:
        raise ValueError('X_next: expected the shape of X %s but found %s'
                         % (X.shape, X_next.shape))
    if np.any(np.isinf(X_next)):
        raise ValueError('X_next: expected finite values or NaN rows (no successor) but '
                         'found Inf in %d rows' % int(np.sum(np.any(np.isinf(X_next), axis=1))))
    known = np.all(np.isfinite(X_next), axis=1)
    partial = np.any(np.isnan(X_next), axis=1) & ~np.all(np.isnan(X_next), axis=1)
    if np.any(partial):
        raise ValueError('X_next: expected whole NaN rows (no successor) but found %d rows '
                         'NaN in part' % int(np.sum(partial)))
    n_x, n_u = X.shape[1], U.shape[1]
    Q = check_psd('Q', config.Q, n_x)
    R = check_psd('R', config.R, n_u, strict=True)
    V = check_psd('V', config.V, n_u, strict=True)
    return learn_model(X[known], U[known], X_next[known], Q, R, V,
                       refits=int(config.learn_refits), seed=int(config.seed))


def learned_model_of_data(X, U, X_next, config, started=None):
    """
    Return ``(model, None)``, the model learned from checked data, or ``(None, failure)``.

    The model is :func:`learned_model_for` of the data once :func:`check_data` passed them;
    ``failure`` is the ``bad_input`` result saying why there is none (its total time from
    ``started``, if given), the answer of any design on these data.
    """
    try:
        X, U = check_data(X, U, min_samples=config.min_samples)
        return learned_model_for(X, U, X_next, config), None
    except ValueError as error:
        return None, failed_design(config, 'bad_input', 'learned vertices: %s' % error, started,
                                   n_samples=int(np.shape(X)[0]) if np.ndim(X) == 2 else 0)


def design_with_relaxation(X, U, model, config, relaxation=None, X_next=None):
    """
    Design a gain from recorded data, relaxed by ``relaxation`` if the strict design has none.

    Parameters
    ----------
    X : array_like, shape (N, n_x)
        Recorded states.
    U : array_like, shape (N, n_u)
        The inputs applied at them.
    model : dc_plant.model.models.PlantModel or None
        Supplies the Jacobians (gain-scheduling case) and default weights; not used (may be
        ``None``) with ``config.vertices == 'learned'``, unless it is the learned model.
    config : DesignConfig
        Formulation, weights, variant, relaxation and solver settings.
    relaxation : module, optional
        The relaxation (its ``design(problem, strict)``), the module ``config.relax`` names;
        ``None``: the strict design alone (``config.relax == 'none'``).
    X_next : array_like, optional
        Successor states (NaN rows: not known). Learned vertices fit their model to the
        transitions (:func:`learned_model_for`); the Jacobian vertices do not use them.

    Returns
    -------
    DesignResult
        ``status == 'bad_input'`` (with the reason) for data or weights that fail their
        checks; no exception escapes for bad input.

    """
    started = time.perf_counter()
    learned = None
    if config.vertices == 'learned' and not isinstance(model, LearnedModel):
        model, failure = learned_model_of_data(X, U, X_next, config, started)
        if failure is not None:
            return failure
    if isinstance(model, LearnedModel):
        learned = model.report
    try:
        X, U, stats, weights = _checked(X, U, model, config)
    except ValueError as error:
        return failed_design(config, 'bad_input', str(error), started,
                             n_samples=int(np.shape(X)[0]) if np.ndim(X) == 2 else 0)
    t_stats = time.perf_counter()
    A_all, B_all = model_vertices(model, X, U, config.formulation)
    candidates = hull_candidates(model, X, U, config.formulation)
    if config.formulation != 'lqr' and A_all.shape[0] > GENERATION_MIN_MODELS:
        # Many models (a learned inclusion): the strict design needs no vertex enumeration.
        indices, exact = support_points_of_models(A_all, B_all), False
    else:
        indices, exact = hull_selection_of_models(A_all, B_all, candidates)
    t_hull = time.perf_counter()
    strict = design_on_models(A_all, B_all, indices, exact, stats, weights, config, started)
    n_points = A_all.shape[0]
    if config.formulation == 'lqr':
        scope = ORIGIN_SCOPE if strict.certified else NO_SCOPE
    elif strict.certified:
        scope = full_hull_scope(strict.n_vertices if exact else None, len(X),
                                inclusion_of(model))
    else:
        scope = NO_SCOPE
    strict = replace(strict, n_points=n_points, scope=scope, learned_model=learned)
    if relaxation is None or config.formulation == 'lqr':
        return replace(strict, timings=replace(strict.timings, statistics_s=t_stats - started,
                                               vertices_hull_s=t_hull - t_stats))
    if strict.has_gain or strict.status not in RELAXABLE_STATUSES:
        return replace(strict, relaxation_report=RelaxationReport(strict.status),
                       timings=replace(strict.timings, statistics_s=t_stats - started))
    hull_indices = strict.vertex_indices
    if not exact:
        # The relaxations take the hull's vertices, or where they cannot be enumerated the
        # support points and the constraints the strict rounds added (docs/numerics.md §3).
        hull_indices, hull_exact = hull_selection_of_models(A_all, B_all, candidates)
        if not hull_exact:
            hull_indices = np.union1d(hull_indices, strict.vertex_indices)
    problem = RelaxationProblem(X=X, U=U, model=model, config=config, stats=stats,
                                weights=weights, A_all=A_all, B_all=B_all,
                                hull_indices=hull_indices, started=started)
    result = relaxation.design(problem, strict)
    return replace(result, n_points=problem.n_points, learned_model=learned).finished(
        started, statistics_s=t_stats - started)


def inclusion_of(model):
    """Return the name of the difference inclusion the candidate models of ``model`` form."""
    if isinstance(model, LearnedModel):
        return ('learned inclusion: the Jacobians of the fit and of its %d bootstrap refits '
                'at the recorded points' % (model.n_members - 1))
    return 'sampled-Jacobian inclusion'


def relaxation_report(problem, strict, K, details):
    """
    Return the :class:`RelaxationReport` of a relaxed design with gain ``K`` (or ``None``).

    ``stable_point_fraction`` is the fraction of the recorded points at which ``A_i + B_i K``
    is Schur.
    """
    fraction = (float(np.mean(spectral_radii(K, problem.A_all, problem.B_all) < 1.0))
                if K is not None else None)
    return RelaxationReport(strict.status, ran=True, strict_reason=strict.reason,
                            stable_point_fraction=fraction, details=details)


def solve_vertices(A, B, stats, weights, config, slack_penalty=None):
    """Solve the SDP of ``config`` (soft with ``slack_penalty``) on vertices ``A``, ``B``."""
    Q, R, V, W = weights
    spec = SdpSpec(formulation=config.formulation, A=A, B=B, Q=Q, R=R, V=V, W=W,
                   gamma=config.gamma, stats=stats, z1_block=config.resolved_z1_block,
                   sigma_min=config.sigma_min, slack_penalty=slack_penalty)
    return solve_spec(spec, backend=config.backend, solver_options=config.solver_options)


def unsolved_reason(solution, config, n_vertices):
    """Return why a solve that was not ``optimal`` gives no gain (naming the solver's status)."""
    if solution.status == 'infeasible':
        return ('the %s SDP is infeasible on %d vertices (solver status %s): no gain makes '
                'every vertex quadratically stable with one Lyapunov matrix'
                % (config.formulation, n_vertices, solution.solver_status))
    if solution.status == 'inaccurate':
        return ('the solver stopped at reduced accuracy (solver status %s); its iterate is '
                'not used' % solution.solver_status)
    return 'solver failed (solver status %s): %s' % (
        solution.solver_status, solution.message or 'no further message')


def _violation(worst_margin, tol):
    """Return the LMI violation ``-margin`` beyond the certificate's tolerance, else 0."""
    return float(-worst_margin) if worst_margin < -tol else 0.0


def design_from_vertices(A, B, stats, weights, config, started=None, check=None):
    """
    Solve the strict SDP of ``config`` on the vertices ``A (m, n_x, n_x)``, ``B (m, n_x, n_u)``.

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
    check : tuple of ndarray, optional
        ``(A, B)`` of the models to certify the gain at (the design passes every recorded
        point's); default: the vertices.

    Returns
    -------
    DesignResult
        With a gain certified at every model of ``check``, or none and the reason.

    """
    started = time.perf_counter() if started is None else started
    solution, K, certificate = _solve_and_certify(A, B, stats, weights, config,
                                                  (A, B) if check is None else check)
    return _design_result(solution, K, certificate, A.shape[0], stats, weights, config,
                          started)


# Constraint generation (design_on_models): the most violated models added per round, the
# rounds allowed, and the number of models above which the strict design uses it even where
# the hull could be enumerated (a learned inclusion: 21 models per point; Qhull took 300 ms
# on 42,000 of them in 6 dimensions).
GENERATION_BATCH = 16
GENERATION_MAX_ROUNDS = 40
GENERATION_MIN_MODELS = 5000


def design_on_models(A_all, B_all, indices, exact, stats, weights, config, started=None):
    r"""
    Solve the strict SDP on the hull of all models ``A_all, B_all``, certified at each.

    With ``exact`` (``indices`` are all the hull's vertices) one solve on them. Otherwise
    (a hull not enumerated, or enumerated without its directions of noise:
    :func:`hull_selection_of_models`) by constraint generation: solve
    on the working set ``S`` (first ``indices``), certify the gain at every model, add the
    :data:`GENERATION_BATCH` models that fail worst, and repeat until the gain passes at every
    model. The result is the strict design on the whole hull: the problem on ``S`` is a
    relaxation of it (fewer LMIs), so its optimum, once feasible at every model (hence on
    their hull, the LMI being affine in ``(A, B)``), is optimal for the whole; and a subset
    that is infeasible makes the whole infeasible.

    Returns
    -------
    DesignResult
        ``vertex_indices`` the models the last solve constrained; ``solver`` with a
        :class:`~dc_designer.core.sdp.spec.ConstraintGeneration` record when not ``exact``.
        A gain only if certified at every model; the rounds running out (it says how many
        models still fail) leaves none.

    """
    started = time.perf_counter() if started is None else started
    working = np.unique(np.asarray(indices, dtype=int))
    if exact:
        result = design_from_vertices(A_all[working], B_all[working], stats, weights, config,
                                      started=started, check=(A_all, B_all))
        return replace(result, vertex_indices=working)
    initial, rounds, build_s, solve_s, failing = working.size, 0, 0.0, 0.0, np.zeros(0, int)
    while True:
        rounds += 1
        solution, K, certificate = _solve_and_certify(A_all[working], B_all[working], stats,
                                                      weights, config, (A_all, B_all))
        build_s += solution.setup_time_s or 0.0
        solve_s += solution.solve_time_s or 0.0
        if solution.status != 'optimal' or certificate.certified \
                or not certificate.lmi_margin.size:
            break
        failing, worst = worst_failing(certificate, working)
        if not failing.size or rounds >= GENERATION_MAX_ROUNDS:
            break  # fails at its own constraints (solver accuracy), or out of rounds
        working = np.union1d(working, worst)
    record = ConstraintGeneration(
        rounds=rounds, initial_points=int(initial), final_points=int(working.size),
        of_points=int(A_all.shape[0]),
        converged=bool(solution.status != 'optimal' or certificate.certified))
    solution = replace(solution, setup_time_s=build_s, solve_time_s=solve_s,
                       stats=replace(solution.stats, constraint_generation=record))
    result = _design_result(solution, K, certificate, working.size, stats, weights, config,
                            started)
    if not record.converged and solution.status == 'optimal':
        result = replace(result, reason='%s (constraint generation: %d rounds, %d of %d '
                                        'models constrained, %d more failing)'
                         % (result.reason, rounds, working.size, A_all.shape[0],
                            failing.size))
    return replace(result, vertex_indices=working)


def worst_failing(certificate, working):
    """
    Return ``(failing, worst)``: the models outside ``working`` the certificate fails at.

    ``worst``: the :data:`GENERATION_BATCH` of them with the largest shortfall (the
    certificate's LMI or decrease condition, whichever misses more), the next round's
    constraints in a constraint generation.
    """
    failing = np.setdiff1d(np.flatnonzero(~certificate.passed), working)
    shortfall = np.minimum(certificate.lmi_margin + certificate.rel_tol,
                           certificate.decrease_margin - certificate.margin)
    return failing, failing[np.argsort(shortfall[failing], kind='stable')[:GENERATION_BATCH]]


def _solve_and_certify(A, B, stats, weights, config, check):
    """Solve on ``A, B``; return ``(solution, K, certificate at check)`` (``None``: unsolved)."""
    solution = solve_vertices(A, B, stats, weights, config)
    if solution.status != 'optimal':
        return solution, None, None
    K = solution.L @ np.linalg.inv(solution.Sigma)
    certificate = certify(K, solution.Sigma, check[0], check[1], weights[2], weights[3],
                          rel_tol=config.cert_tol, margin=config.cert_margin)
    return solution, K, certificate


def _design_result(solution, K, certificate, n_vertices, stats, weights, config, started):
    """Return the :class:`DesignResult` of a strict solve and its certificate."""
    V = weights[2]
    common = {'n_samples': stats.n_samples, 'n_vertices': int(n_vertices),
              'Gamma_data': stats.Gamma, 'solver': solution.stats, 'Sigma': solution.Sigma,
              'objective': solution.objective,
              'timings': Timings(build_s=solution.setup_time_s, solve_s=solution.solve_time_s)}
    if solution.status != 'optimal':
        return failed_design(config, solution.status,
                             unsolved_reason(solution, config, n_vertices), started, **common)
    Gamma_des = design_covariance(solution.Sigma, K, V)
    # What the DC SDP minimises (the paper's surrogate), beside the exact divergence.
    surrogate = (dc_regulariser_value(solution.Sigma, solution.L, stats, V,
                                      config.resolved_z1_block)
                 if config.formulation == 'dc' else None)
    return DesignResult(
        status='optimal' if certificate.certified else 'uncertified',
        formulation=config.formulation, variant=config.variant, relax=config.relax,
        gamma=config.gamma, K=K if certificate.certified else None,
        certified=certificate.certified,
        scope=full_hull_scope(n_vertices) if certificate.certified else NO_SCOPE,
        reason=None if certificate.certified else 'certificate failed: ' + certificate.reason,
        Gamma_des=Gamma_des, divergence=jeffreys_divergence(stats.Gamma, Gamma_des),
        dc_regulariser=surrogate, max_spectral_radius=certificate.max_spectral_radius,
        worst_lmi_margin=certificate.worst_lmi_margin, cert_tol=config.cert_tol,
        cert_margin=config.cert_margin, max_divergence=config.max_divergence,
        max_violation=_violation(certificate.worst_lmi_margin, config.cert_tol),
        **common).finished(started)


def design_on_points(problem, keep, stats=None):
    """
    Return the strict design on the hull of the kept points, and the hull's point indices.

    Parameters
    ----------
    problem : RelaxationProblem
        The data and their candidate models.
    keep : ndarray of bool, shape (N,)
        The points kept.
    stats : DataStatistics, optional
        Moments for the DC regulariser; default: the kept points'.

    Returns
    -------
    result : DesignResult
    vertices : ndarray of int
        Indices (into the recorded points) of the kept hull's vertices.

    """
    kept = np.flatnonzero(keep)
    local, exact = hull_selection_of_models(problem.A_all[kept], problem.B_all[kept])
    config = problem.config
    if stats is None:
        stats = data_statistics(problem.points_X[kept], problem.points_U[kept],
                                config.resolved_normalisation)
    result = design_on_models(problem.A_all[kept], problem.B_all[kept], local, exact, stats,
                              problem.weights, config, started=problem.started)
    vertices = kept[result.vertex_indices]
    return replace(result, vertex_indices=vertices), vertices


def judged_on_points(result, K, Sigma, A, B, weights, config, data='recorded',
                     inclusion='sampled-Jacobian inclusion', n_recorded=None):
    """
    Return ``result`` with the gain ``K``, judged with ``Sigma`` at every point's model.

    Certified (scope: every point) only if the certificate holds at all of ``A, B``;
    otherwise ``certified`` is false and ``lyapunov_scope`` is the coverage, when it reaches
    ``config.coverage_min``. The gain is kept either way (``status`` optimal: it came from
    an optimal solve).

    Parameters
    ----------
    result : DesignResult
        The relaxed design so far.
    K, Sigma : ndarray
        The gain and the Lyapunov matrix it is judged with.
    A, B : ndarray
        The models at every point, ``(N, n_x, n_x)``, ``(N, n_x, n_u)``.
    weights : tuple
        ``(Q, R, V, W)``.
    config : DesignConfig
        Tolerance, margin and the coverage minimum.
    data : str
        What the points are (:data:`dc_designer.core.evidence.COVERAGE_DATA`).
    inclusion : str
        What the models form, as the scope names it (:func:`inclusion_of`).
    n_recorded : int, optional
        The recorded points the models are taken at (a learned inclusion has several
        models per point); default: one model per point.

    """
    certificate, certified, coverage = verdict_at_points(K, Sigma, A, B, weights, config, data)
    points = len(A) if n_recorded is None else int(n_recorded)
    if certified and len(A) > GENERATION_MIN_MODELS:
        scope = full_hull_scope(None, points, inclusion)  # every model checked: no count
    elif certified:
        vertices, exact = hull_selection_of_models(A, B)
        scope = full_hull_scope(len(vertices) if exact else None, points, inclusion)
    else:
        scope = NO_SCOPE
    return replace(
        result, status='optimal', K=K, Sigma=Sigma, certified=certified, scope=scope,
        lyapunov_scope=coverage, max_spectral_radius=certificate.max_spectral_radius,
        worst_lmi_margin=certificate.worst_lmi_margin, reason=None)


def verdict_at_points(K, Sigma, A, B, weights, config, data='recorded'):
    """
    Judge ``(K, Sigma)`` at every point's model; return ``(certificate, certified, coverage)``.

    ``certified``: the certificate holds at all of them and they are the recorded data (a
    gain is never certified on model samples). ``coverage``: otherwise, the
    :class:`~dc_designer.core.evidence.LyapunovCoverage` of the points it passes at, when it
    reaches ``config.coverage_min`` (else ``None``). :func:`judged_on_points` and
    :func:`dc_designer.core.judgement.judge_gain` both judge this way.
    """
    V, W = weights[2], weights[3]
    certificate = certify(K, Sigma, A, B, V, W, rel_tol=config.cert_tol,
                          margin=config.cert_margin)
    certified = certificate.certified and data == 'recorded'
    # A certificate refused before any model was checked (K or Sigma unusable) passes none.
    passed = certificate.passed if certificate.lmi_margin.size else np.zeros(len(A), bool)
    coverage = None if certified else coverage_if_reported(passed, data, config.coverage_min)
    return certificate, certified, coverage
