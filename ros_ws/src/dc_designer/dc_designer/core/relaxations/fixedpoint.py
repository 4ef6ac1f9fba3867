r"""
The ``fixedpoint`` relaxation: iterate design and data region to a self-consistent point.

The paper's argument for the DC regulariser is a fixed point: a gain designed from data
should produce a closed-loop distribution close to those data, so that the models the gain
was certified on are the ones it will meet. One design from open-loop data (the paper's
Table-1 protocol: ``x ~ N(0, .5 I)``, ``u ~ N(0, .5)``) is far from that point, and no
gain is quadratically stabilising over those data. This mode runs the redesign loop of
``iterate --accept simulate`` offline, on the model the design core already holds (the
gain-scheduling case: ``f`` is known, its Jacobians are the candidate models):

1. The strict design on the given data; if it has a gain, that gain is returned untouched.
2. Round ``r`` is one redesign step, as the node's with the gain in force known exactly: the
   ``soft`` relaxation on the current data, with the slack penalty
   ``FIXEDPOINT_SOFT_PENALTY = 1e4`` (in units of ``tr Q + tr R``) instead of soft's 100,
   gives ``K_r``; the trust-region acceptance test, with the gain in force known exactly
   (64 rollouts of the model of 500 steps from ``x0 = 0``, no step certificate,
   common random numbers) applies the largest step ``K + alpha (K_r - K)``, ``alpha`` in
   ``{1, 1/2, 1/4, 1/8}``, by the rule ``'fewer_divergences'``: with a divergence-free
   gain in force, no rollout diverges and the median cost is lower (and lower in more
   than half of the rollouts); with a gain in force that diverges, any step that diverges
   less often, or any step at all if it diverges in every rollout. The gain in force
   before round 0 is the least-squares fit of ``U`` on ``X`` (about 0 for the open-loop
   grid, whose closed loop diverges in every rollout).
3. New data: 16 closed loops of the model under the accepted gain, 500 steps each from
   ``x0 = 0`` with the model's ``W`` and ``V`` noise (the distribution the gain produces);
   the first 4 that stay bounded replace the old data. If all 16 diverge, their steps up
   to the first state outside ``|x|_inf <= FIXEDPOINT_DATA_BOX = 5`` are the data (the
   next design then sees where the gain fails). A refused step keeps the gain in force;
   if that gain is a designed one with no divergent rollout, it stands and the rounds
   stop, otherwise the next round redesigns from 16 fresh closed loops of the gain in
   force (new noise). Stop also after ``fixedpoint_rounds`` rounds (10) or when the gain
   moves by less than ``FIXEDPOINT_K_TOLERANCE`` (relative).
4. The last accepted gain is validated on fresh rollouts of the model
   (:func:`dc_designer.core.acceptance.validate_gain`: 300 rollouts of 1000 steps from
   ``x0 = 0``, a Clopper-Pearson bound at 95 %), drawn after the rounds chose it: that bound
   is what the gain carries (``basis: validation`` when it is at most ``max_divergence``).
   Its Lyapunov coverage is searched for on the Jacobians at its own closed-loop samples
   (:func:`dc_designer.core.scope.certify_gain_scope`) and reported when it reaches
   ``coverage_min``. It is never certified: on the paper example no Lyapunov function
   covers the closed loop's Jacobians (``docs/numerics.md``).

The penalty, the rollout counts and the refusal rules of step 3 are measured choices
(``docs/results/relaxations.md``, with ``tools/probe_fixedpoint.py``).

Every rollout is seeded from ``config.seed`` (``SeedSequence([seed, 0xF1, round, k])``), so
the design is reproducible and its noise is apart from any evaluation's. The rounds'
outcomes travel in the ``fixedpoint`` entry of the result's details.

What this costs and what it is not: it simulates the model (``rounds`` times ``rollouts *
steps`` steps plus the acceptance rollouts), so it needs the dynamics, not only data; a
model-based design, valid as far as the model is, and its statement is statistical.
"""

from dataclasses import dataclass, replace
from typing import Optional

from dc_designer.core.acceptance import (AcceptanceConfig, check_gain, fit_gain_in_force,
                                         validate_gain)
from dc_designer.core.certificate import lyapunov_margins
from dc_designer.core.design import (design_with_relaxation, hull_candidates,
                                     hull_selection_of_models, judged_on_points, model_vertices)
from dc_designer.core.moments import data_statistics, design_covariance, jeffreys_divergence
from dc_designer.core.relaxations import soft
from dc_designer.core.results import without_gain
from dc_designer.core.scope import certify_gain_scope
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np

NAME = 'fixedpoint'
FIXEDPOINT_SOFT_PENALTY = 1e4
FIXEDPOINT_ROLLOUTS = 4
FIXEDPOINT_DRAWN_ROLLOUTS = 16
FIXEDPOINT_DATA_BOX = 5.0
FIXEDPOINT_MIN_SAMPLES = 50
FIXEDPOINT_STEPS = 500
FIXEDPOINT_ACCEPT_ROLLOUTS = 64
FIXEDPOINT_K_TOLERANCE = 1e-3
FIXEDPOINT_BOUND = 100.0
# Each round's trust-region test of the soft gain's step from the gain in force.
FIXEDPOINT_ACCEPTANCE = AcceptanceConfig(rollouts=FIXEDPOINT_ACCEPT_ROLLOUTS,
                                         horizon=FIXEDPOINT_STEPS, bound=FIXEDPOINT_BOUND,
                                         starts=1)
# The final gain's fresh validation: the acceptance test's defaults, from x0 = 0.
FIXEDPOINT_VALIDATION = AcceptanceConfig(bound=FIXEDPOINT_BOUND, starts=1)
_STREAM = 0xF1
_DATA_STREAM, _ACCEPT_STREAM, _FRESH_STREAM, _VALIDATION_STREAM = 0, 1, 2, 3


@dataclass(frozen=True)
class FixedPointReport:
    """
    The relaxation report of a fixedpoint design (``details`` of ``design --json``).

    ``inner`` is the report of the last round's soft design (its figures describe that
    round's data, and are kept as they were); the fields of this design come on top.
    """

    strict_status: str
    strict_reason: Optional[str]
    inner: object
    fixedpoint: dict
    own: dict

    @property
    def stable_point_fraction(self):
        """Return the last round's stable point fraction (``None`` without one)."""
        return getattr(self.inner, 'stable_point_fraction', None)

    def to_json_dict(self):
        """Return the last round's details with this design's fields on top."""
        out = {} if self.inner is None else self.inner.to_json_dict()
        out.update(strict_status=self.strict_status, strict_reason=self.strict_reason,
                   fixedpoint=self.fixedpoint, **self.own)
        return out


@dataclass(frozen=True)
class RoundOutcome:
    """
    One round: the redesign step on the round's data and the data it drew.

    ``K`` and ``data`` are the accepted gain and the next round's data (``None`` when the
    step was refused or no data could be drawn; ``stopped`` says why);
    ``incumbent_diverged`` is ``None`` when no acceptance test ran.
    """

    result: object
    record: dict
    K: Optional[np.ndarray] = None
    data: Optional[tuple] = None
    stopped: Optional[str] = None
    incumbent_diverged: Optional[int] = None
    diverged: Optional[int] = None


@dataclass(frozen=True)
class Rounds:
    """The rounds' outcome: the gain in force at the end, its data and the record."""

    K: np.ndarray
    data: tuple
    records: list
    converged: bool
    stopped: str
    accepted: int
    last: object


def _seed(config, round_index, stream):
    """Return the integer seed of one round's rollouts of ``stream``."""
    sequence = np.random.SeedSequence([int(config.seed), _STREAM, int(round_index),
                                       int(stream)])
    return int(sequence.generate_state(1)[0])


def _initial_gain(X, U, n_x, n_u):
    """Return the least-squares gain of the data, zeros when it cannot be estimated."""
    try:
        K, _ = fit_gain_in_force(X, U, min_pairs=n_x + 1)
    except ValueError:
        return np.zeros((n_u, n_x))
    return K if np.all(np.isfinite(K)) else np.zeros((n_u, n_x))


def _closed_loop_data(model, K, config, index, stream):
    """
    Draw closed loops of the model under ``K`` from ``x0 = 0``: ``(data or None, record)``.

    The first :data:`FIXEDPOINT_ROLLOUTS` bounded ones, or, if all diverge, their steps
    before the state first leaves ``|x|_inf <= FIXEDPOINT_DATA_BOX`` (``None`` when fewer
    than :data:`FIXEDPOINT_MIN_SAMPLES`).
    """
    n_x, n_u = model.n_x, model.n_u
    run = simulate_closed_loop(model, K, FIXEDPOINT_STEPS,
                               np.random.default_rng(_seed(config, index, stream)),
                               x0=np.zeros(n_x), trials=FIXEDPOINT_DRAWN_ROLLOUTS,
                               bound=FIXEDPOINT_BOUND)
    record = {'data_rollouts_diverged': int(np.sum(~run.stable))}
    kept = np.flatnonzero(run.stable)[:FIXEDPOINT_ROLLOUTS]
    if kept.size:
        return (run.X[kept, :-1].reshape(-1, n_x), run.U[kept].reshape(-1, n_u)), record
    # Every rollout diverged: the next design sees where they went wrong.
    inside = np.cumprod(np.all(np.abs(run.X[:, :-1]) <= FIXEDPOINT_DATA_BOX, axis=2),
                        axis=1).astype(bool)
    record['data_truncated_to_box'] = FIXEDPOINT_DATA_BOX
    if np.sum(inside) < FIXEDPOINT_MIN_SAMPLES:
        return None, record
    return (run.X[:, :-1][inside], run.U[inside]), record


def _round(model, soft_config, data, K, config, index):
    """Run round ``index``: the soft design on ``data``, its step from ``K`` tested, new data."""
    result = design_with_relaxation(data[0], data[1], model, soft_config, soft)
    name = soft_config.formulation
    record = {'round': index, 'formulation': name, 'status': result.status,
              'n_samples': int(len(data[0])),
              'designed_K': None if result.K is None else np.asarray(result.K).tolist(),
              'accepted': False, 'alpha': None, 'K': np.asarray(K).tolist()}
    if not result.has_gain:
        return RoundOutcome(result, record, stopped='no soft %s gain in round %d (%s)'
                            % (name, index, result.status))
    # From x0 = 0, where every data rollout starts: the test compares the gains on the
    # closed loops they will produce, not from the open-loop grid's states.
    check = check_gain(model, K, result.K, np.zeros((1, model.n_x)), FIXEDPOINT_ACCEPTANCE,
                       _seed(config, index, _ACCEPT_STREAM), rule='fewer_divergences')
    record['accept'] = check.to_json_dict()
    if check.K is None:
        return RoundOutcome(result, record, stopped='the %s step was refused in round %d'
                            % (name, index), incumbent_diverged=check.incumbent_diverged)
    fresh, fresh_record = _closed_loop_data(model, check.K, config, index, _DATA_STREAM)
    record.update(fresh_record)
    if fresh is None:
        return RoundOutcome(result, record, stopped='every data rollout of the accepted %s '
                            'gain diverged in round %d' % (name, index),
                            incumbent_diverged=check.incumbent_diverged)
    diverged = check.candidates[-1].diverged
    record.update(accepted=True, alpha=check.alpha, K=np.asarray(check.K).tolist(),
                  diverged=int(diverged))
    return RoundOutcome(result, record, K=np.asarray(check.K, dtype=float), data=fresh,
                        incumbent_diverged=check.incumbent_diverged, diverged=int(diverged))


def _run_rounds(problem, soft_config):
    """Run the rounds of the module docstring from the recorded data."""
    model, config = problem.model, problem.config
    K = _initial_gain(problem.X, problem.U, model.n_x, model.n_u)
    data = (problem.X, problem.U)
    records, converged, stopped = [], False, 'rounds'
    K_diverged, accepted, last = None, 0, None
    for index in range(int(config.fixedpoint_rounds)):
        outcome = _round(model, soft_config, data, K, config, index)
        last = outcome.result
        records.append(outcome.record)
        if outcome.K is not None:
            moved = np.linalg.norm(outcome.K - K) / (1.0 + np.linalg.norm(K))
            outcome.record['moved'] = float(moved)
            K, data, K_diverged = outcome.K, outcome.data, outcome.diverged
            accepted += 1
            if moved < FIXEDPOINT_K_TOLERANCE:
                converged, stopped = True, 'converged in round %d' % index
                break
            continue
        stopped = outcome.stopped
        if outcome.incumbent_diverged is None:
            break  # no soft gain: nothing to test
        K_diverged = outcome.incumbent_diverged
        if K_diverged == 0 and accepted:
            break  # refused against a divergence-free designed gain: that gain stands
        # Refused while the gain in force still diverges, or is still the data's own: the
        # next round redesigns from fresh closed-loop data of the gain in force.
        fresh, outcome.record['fresh_data'] = _closed_loop_data(model, K, config, index,
                                                                _FRESH_STREAM)
        if fresh is None:
            break
        data = fresh
    return Rounds(K=K, data=data, records=records, converged=converged, stopped=stopped,
                  accepted=accepted, last=last)


def _judged(problem, base, rounds, K, report):
    """Return the design of ``K``: validated afresh, judged on its own closed-loop samples."""
    config, model = problem.config, problem.model
    data_X, data_U = rounds.data
    A_all, B_all = model_vertices(model, data_X, data_U, config.formulation)
    scope = certify_gain_scope(K, A_all, B_all, problem.weights, config)
    # Without a Lyapunov matrix of its own, the gain is judged with the last soft one.
    Sigma = base.Sigma if scope is None else scope.Sigma
    V, W = problem.weights[2], problem.weights[3]
    n_points = len(A_all)
    # How far the gain's own closed loop is from a certificate: the LMI violation of
    # (K, Sigma) at the hull vertices of all its closed-loop samples (at every sample when
    # that hull is not enumerated).
    all_vertices, exact = hull_selection_of_models(
        A_all, B_all, hull_candidates(model, data_X, data_U, config.formulation))
    if not exact:
        all_vertices = np.arange(n_points)
    Gamma_data = data_statistics(data_X, data_U, config.resolved_normalisation).Gamma
    if Sigma is None:  # the last round's soft solve failed: nothing to judge with
        margins, Gamma_des, divergence = np.zeros(0), None, None
    else:
        margins = lyapunov_margins(K, Sigma, A_all[all_vertices], B_all[all_vertices], V, W)
        Gamma_des = design_covariance(Sigma, K, V)
        divergence = jeffreys_divergence(Gamma_data, Gamma_des)
    failing = margins < -config.cert_tol
    max_violation = float(-np.min(margins)) if np.any(failing) else 0.0
    violated = int(np.sum(failing))
    own = {'violated_vertices': violated,
           'closed_loop_hull_vertices': int(len(all_vertices)) if exact else None,
           'scope_point_count': None if scope is None else int(scope.points.size),
           'closed_loop_samples': int(n_points)}
    if scope is not None:
        # The prefix's hull vertices as data points, so that anyone can re-derive the
        # models and re-check the coverage (the closed-loop samples are not kept).
        # A learned model names several candidates per point (member-major): point i mod N.
        points = np.asarray(scope.vertices) % len(data_X)
        own['scope_vertex_points'] = {'X': data_X[points].tolist(),
                                      'U': data_U[points].tolist()}
    validation = validate_gain(model, K, np.zeros((1, model.n_x)), FIXEDPOINT_VALIDATION,
                               _seed(config, len(rounds.records), _VALIDATION_STREAM))
    judged = judged_on_points(base, K, Sigma, A_all, B_all, problem.weights, config,
                              data='closed_loop_model_samples')
    return replace(
        judged, validation=validation, n_vertices=int(len(all_vertices)),
        vertex_indices=all_vertices, max_violation=max_violation,
        # The figures of the last soft problem do not describe the returned gain: restate
        # them for the gain and its own closed-loop samples.
        objective=None, n_samples=int(len(problem.X)), Gamma_data=Gamma_data,
        Gamma_des=Gamma_des, divergence=divergence, relaxation_report=replace(report, own=own))


def design(problem, strict):
    """Relax ``problem`` by iterating design and data region (the relaxation protocol)."""
    config = problem.config
    soft_config = replace(config, relax='soft', soft_penalty=(
        FIXEDPOINT_SOFT_PENALTY if config.soft_penalty is None else config.soft_penalty))
    rounds = _run_rounds(problem, soft_config)
    fixedpoint = {'rounds': rounds.records, 'converged': rounds.converged,
                  'stopped': rounds.stopped, 'seed': int(config.seed),
                  'rollouts': FIXEDPOINT_ROLLOUTS, 'steps': FIXEDPOINT_STEPS,
                  'accept_rollouts': FIXEDPOINT_ACCEPT_ROLLOUTS,
                  'soft_penalty': float(soft_config.soft_penalty),
                  'rounds_accepted': rounds.accepted}
    base = strict if rounds.last is None else rounds.last
    report = FixedPointReport(strict.status, strict.reason, base.relaxation_report,
                              fixedpoint, {})
    base = replace(base, relax=config.relax, relaxation_report=report)
    if not rounds.accepted:
        return without_gain(base, 'uncertified', 'fixedpoint: no step was accepted (%s)'
                            % rounds.stopped)
    return _judged(problem, base, rounds, rounds.K, report)
