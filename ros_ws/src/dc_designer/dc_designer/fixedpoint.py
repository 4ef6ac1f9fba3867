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
2. Round ``r``: the ``soft`` relaxation on the current data (:mod:`dc_designer.relax`),
   with the slack penalty ``FIXEDPOINT_SOFT_PENALTY = 1e4`` (in units of ``tr Q + tr R``)
   instead of soft's 100, gives ``K_r``. The trust-region acceptance test of
   :mod:`dc_designer.acceptance` (64 rollouts of the model of 500 steps from ``x0 = 0``,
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
4. The last accepted gain must have had no divergent acceptance rollout; it is then
   certified with its own Lyapunov matrix (:func:`dc_designer.relax.certify_gain_scope`)
   on the longest prefix, ranked by closed-loop spectral radius, of the Jacobians at its
   own closed-loop samples: the scope is a region the gain itself visits, not the
   open-loop grid. ``full_hull_certified`` is false.

Why these numbers (the first 60 trials of the paper's protocol, DC, gamma 10, ``python
tools/probe_fixedpoint.py``): every slack penalty tried gives 60 of 60 trials stable, and
the median cost falls with it: 8.65 at soft's 100, 7.60 at 1e3, 7.30 at 1e4, 7.28 at 1e5.
With the penalty that high, the round-0 DC and robust soft gains nearly coincide; the DC
term acts from round 1 on, on closed-loop data. The refusal and truncation rules of step 3
were found on the 1000-trial run: stopping at the first refusal, or at a round whose data
rollouts all diverged, left 65 of 1000 trials without a design, all in rounds 0 and 1.

Every rollout is seeded from ``config.seed`` (``SeedSequence([seed, 0xF1, round, k])``), so
the design is reproducible and its noise is apart from any evaluation's. The rounds'
outcomes travel in ``extras['fixedpoint']``.

What this costs and what it is not: it simulates the model (``rounds`` times ``rollouts *
steps`` steps plus the acceptance rollouts), so it needs the dynamics, not only data; a
model-based design, valid as far as the model is. Its certificate says nothing about
states outside the stated scope; the acceptance test is statistical.
"""

import dataclasses
import time

from dc_designer.acceptance import AcceptanceConfig, check_gain, fit_gain_in_force
from dc_designer.certificate import certify, lyapunov_margins
from dc_designer.moments import data_statistics, design_covariance, jeffreys_divergence
from dc_plant.simulation import simulate_closed_loop
import numpy as np

FIXEDPOINT_ROUNDS = 10
FIXEDPOINT_SOFT_PENALTY = 1e4
FIXEDPOINT_ROLLOUTS = 4
FIXEDPOINT_DRAWN_ROLLOUTS = 16
FIXEDPOINT_DATA_BOX = 5.0
FIXEDPOINT_MIN_SAMPLES = 50
FIXEDPOINT_STEPS = 500
FIXEDPOINT_ACCEPT_ROLLOUTS = 64
FIXEDPOINT_K_TOLERANCE = 1e-3
FIXEDPOINT_BOUND = 100.0
_STREAM = 0xF1


def _seed(config, round_index, stream):
    """Return the integer seed of one round's rollouts (data: 0, acceptance: 1)."""
    sequence = np.random.SeedSequence([int(config.seed), _STREAM, int(round_index),
                                       int(stream)])
    return int(sequence.generate_state(1)[0])


def _gain_in_force(X, U, n_x, n_u):
    """Return the least-squares gain of the data, zeros when it cannot be estimated."""
    try:
        K, _ = fit_gain_in_force(X, U, min_pairs=n_x + 1)
    except ValueError:
        return np.zeros((n_u, n_x))
    return K if np.all(np.isfinite(K)) else np.zeros((n_u, n_x))


def design_fixed_point(X, U, model, config, started):
    """
    Design with the ``fixedpoint`` relaxation (see the module docstring).

    Parameters
    ----------
    X, U : ndarray
        The recorded data, checked by the caller.
    model : dc_plant.models.PlantModel
        Jacobians, weights, and the dynamics the rounds simulate.
    config : DesignConfig
        ``relax == 'fixedpoint'``; ``seed``, ``fixedpoint_rounds`` and the design settings.
    started : float
        ``time.perf_counter()`` at the start of the design.

    Returns
    -------
    DesignResult
        With a gain when some round was accepted and the final gain is certified on its
        own closed-loop samples; ``extras['fixedpoint']`` holds ``rounds`` (per round:
        ``status``, ``accepted``, ``alpha``, ``K``, ``n_samples``), ``converged``,
        ``stopped`` and ``seed``.

    """
    from dc_designer.design import design_from_data, hull_of_models, model_vertices
    from dc_designer.relax import certify_gain_scope

    strict = design_from_data(X, U, model, dataclasses.replace(config, relax='none'))
    if strict.has_gain or strict.status not in ('infeasible', 'inaccurate', 'uncertified'):
        strict.relax = config.relax
        strict.extras['strict_status'] = strict.status
        return strict
    soft = dataclasses.replace(config, relax='soft', soft_penalty=(
        FIXEDPOINT_SOFT_PENALTY if config.soft_penalty is None else config.soft_penalty))
    acceptance = AcceptanceConfig(rollouts=FIXEDPOINT_ACCEPT_ROLLOUTS,
                                  horizon=FIXEDPOINT_STEPS, bound=FIXEDPOINT_BOUND,
                                  starts=1)
    n_x, n_u = model.n_x, model.n_u
    K = _gain_in_force(X, U, n_x, n_u)
    data = (X, U)
    rounds, converged, stopped = [], False, 'rounds'
    K_diverged, accepted, last = None, 0, None
    for index in range(int(config.fixedpoint_rounds)):
        outcome = _round(model, soft, data, K, acceptance, config, index)
        last = outcome['result']
        record = outcome['record']
        rounds.append(record)
        if outcome['K'] is not None:
            moved = np.linalg.norm(outcome['K'] - K) / (1.0 + np.linalg.norm(K))
            record['moved'] = float(moved)
            K, data = outcome['K'], outcome['data']
            K_diverged = record['diverged']
            accepted += 1
            if moved < FIXEDPOINT_K_TOLERANCE:
                converged, stopped = True, 'converged in round %d' % index
                break
            continue
        stopped = outcome['stopped']
        if outcome.get('incumbent_diverged') is None:
            break  # no soft gain: nothing to test
        K_diverged = outcome['incumbent_diverged']
        if K_diverged == 0 and accepted:
            break  # refused against a divergence-free designed gain: that gain stands
        # Refused while the gain in force still diverges, or is still the data's own: the
        # next round redesigns from fresh closed-loop data of the gain in force.
        fresh = _closed_loop_data(model, K, config, index, 2)
        record['fresh_data'] = fresh['record']
        if fresh['data'] is None:
            break
        data = fresh['data']
    data_X, data_U = data
    report = {'rounds': rounds, 'converged': converged, 'stopped': stopped,
              'seed': int(config.seed), 'rollouts': FIXEDPOINT_ROLLOUTS,
              'steps': FIXEDPOINT_STEPS, 'accept_rollouts': FIXEDPOINT_ACCEPT_ROLLOUTS,
              'soft_penalty': float(soft.soft_penalty), 'rounds_accepted': accepted}
    result = last if last is not None else strict
    result.relax = config.relax
    result.extras['strict_status'] = strict.status
    result.extras['strict_reason'] = strict.reason
    result.extras['fixedpoint'] = report
    if not accepted:
        return _no_gain(result, 'uncertified', 'fixedpoint: no step was accepted (%s)'
                        % stopped, started)
    if K_diverged:
        return _no_gain(result, 'uncertified', 'fixedpoint: the last accepted gain still '
                        'diverged in %d of %d model rollouts (%s)'
                        % (K_diverged, FIXEDPOINT_ACCEPT_ROLLOUTS, stopped), started)
    A_all, B_all = model_vertices(model, data_X, data_U, config.formulation)
    weights = config.weights(model)
    scope = certify_gain_scope(K, A_all, B_all, weights, config)
    if scope is None:
        return _no_gain(result, 'uncertified', 'fixedpoint: the final gain stabilises no set '
                        'of its own closed-loop samples quadratically', started)
    points, vertices, Sigma = scope
    V, W = weights[2], weights[3]
    certificate = certify(K, Sigma, A_all[vertices], B_all[vertices], V, W,
                          rel_tol=config.cert_tol)
    n_points = len(A_all)
    result.status = 'optimal' if certificate.certified else 'uncertified'
    result.K = K if certificate.certified else None
    result.Sigma = Sigma
    result.certified = certificate.certified
    result.full_hull_certified = False
    result.n_vertices = int(len(vertices))
    result.vertex_indices = vertices
    result.discarded = int(n_points - points.size)
    result.max_spectral_radius = certificate.max_spectral_radius
    result.worst_lmi_margin = certificate.worst_lmi_margin
    # How far the gain's own closed loop leaves its certificate: the LMI violation of
    # (K, Sigma) at the hull vertices of all its closed-loop samples.
    all_vertices = hull_of_models(A_all, B_all)
    margins = lyapunov_margins(K, Sigma, A_all[all_vertices], B_all[all_vertices], V, W)
    result.max_violation = (float(-np.min(margins)) if np.min(margins) < -config.cert_tol
                            else 0.0)
    result.extras['violated_vertices'] = int(np.sum(margins < -config.cert_tol))
    result.extras['closed_loop_hull_vertices'] = int(len(all_vertices))
    result.certified_scope = (
        'hull of %d of %d closed-loop model samples under the gain itself (fixedpoint: %d '
        'rounds, %s; the gain certified with its own Lyapunov matrix; %d discarded; %d of '
        '%d vertices of all its samples violated by up to %.3g; the recorded data are not '
        'in the scope)'
        % (points.size, n_points, len(rounds), stopped, n_points - points.size,
           result.extras['violated_vertices'], len(all_vertices), result.max_violation))
    result.reason = None if certificate.certified else \
        'certificate failed: ' + certificate.reason
    result.extras['scope_point_count'] = int(points.size)
    # The scope's hull vertices as data points, so that anyone can re-derive the models
    # and re-check the certificate (the closed-loop samples themselves are not kept).
    result.extras['scope_vertex_points'] = {'X': data_X[vertices].tolist(),
                                            'U': data_U[vertices].tolist()}
    # The figures of the last soft problem do not describe the returned gain: restate them
    # for the gain and its own closed-loop samples.
    result.objective = None
    result.n_samples = int(len(X))  # the recorded pairs; the closed-loop ones are below
    result.extras['closed_loop_samples'] = int(n_points)
    result.Gamma_data = data_statistics(data_X, data_U, config.resolved_normalisation).Gamma
    result.Gamma_des = design_covariance(Sigma, K, V)
    result.divergence = jeffreys_divergence(result.Gamma_data, result.Gamma_des)
    result.timings['total_s'] = time.perf_counter() - started
    return result


def _round(model, design_config, data, K, acceptance, config, index):
    """
    Run one round: design on ``data``, test the step from ``K``, draw the new data.

    Returns
    -------
    dict
        ``result`` (the soft design), ``record`` (its report), ``K`` (the accepted gain or
        ``None``), ``data`` (the new ``(X, U)``) and ``stopped`` (why ``K`` is ``None``).

    """
    from dc_designer.design import design_from_data

    n_x = model.n_x
    result = design_from_data(data[0], data[1], model, design_config)
    record = {'round': index, 'formulation': design_config.formulation,
              'status': result.status, 'n_samples': int(len(data[0])),
              'designed_K': None if result.K is None else np.asarray(result.K).tolist(),
              'accepted': False, 'alpha': None, 'K': np.asarray(K).tolist()}
    outcome = {'result': result, 'record': record, 'K': None, 'data': None}
    if not result.has_gain:
        outcome['stopped'] = 'no soft %s gain in round %d (%s)' % (
            design_config.formulation, index, result.status)
        return outcome
    # Rollouts from x0 = 0, where every data rollout starts: the test compares the gains
    # on the closed loops they will produce, not from the open-loop grid's states.
    check = check_gain(model, K, np.asarray(result.K, dtype=float), np.zeros((1, n_x)),
                       acceptance, _seed(config, index, 1), rule='fewer_divergences')
    record['accept'] = check.to_json_dict()
    outcome['incumbent_diverged'] = int(check.incumbent_diverged)
    if check.K is None:
        outcome['stopped'] = 'the %s step was refused in round %d' % (
            design_config.formulation, index)
        return outcome
    fresh = _closed_loop_data(model, check.K, config, index, 0)
    record.update(fresh['record'])
    if fresh['data'] is None:
        outcome['stopped'] = ('every data rollout of the accepted %s gain diverged in '
                              'round %d' % (design_config.formulation, index))
        return outcome
    record.update(accepted=True, alpha=check.alpha, K=np.asarray(check.K).tolist(),
                  diverged=int(check.candidates[-1]['diverged']))
    outcome['K'] = np.asarray(check.K, dtype=float)
    outcome['data'] = fresh['data']
    return outcome


def _closed_loop_data(model, K, config, index, stream):
    """
    Draw the next round's data: closed loops of the model under ``K`` from ``x0 = 0``.

    Returns
    -------
    dict
        ``data`` (``(X, U)``, or ``None`` when too few samples stay in the box) and
        ``record`` (``data_rollouts_diverged``, ``data_truncated_to_box`` if it applied).

    """
    n_x, n_u = model.n_x, model.n_u
    run = simulate_closed_loop(model, K, FIXEDPOINT_STEPS,
                               np.random.default_rng(_seed(config, index, stream)),
                               x0=np.zeros(n_x), trials=FIXEDPOINT_DRAWN_ROLLOUTS,
                               bound=FIXEDPOINT_BOUND)
    record = {'data_rollouts_diverged': int(np.sum(~run.stable))}
    kept = np.flatnonzero(run.stable)[:FIXEDPOINT_ROLLOUTS]
    if kept.size:
        return {'data': (run.X[kept, :-1].reshape(-1, n_x), run.U[kept].reshape(-1, n_u)),
                'record': record}
    # Every rollout diverged: the next design sees where they went wrong, the steps of
    # each before its state first leaves the box |x|_inf <= FIXEDPOINT_DATA_BOX.
    inside = np.cumprod(np.all(np.abs(run.X[:, :-1]) <= FIXEDPOINT_DATA_BOX, axis=2),
                        axis=1).astype(bool)
    record['data_truncated_to_box'] = FIXEDPOINT_DATA_BOX
    if np.sum(inside) < FIXEDPOINT_MIN_SAMPLES:
        return {'data': None, 'record': record}
    return {'data': (run.X[:, :-1][inside], run.U[inside]), 'record': record}


def _no_gain(result, status, reason, started):
    """Return ``result`` without a gain, with ``status`` and ``reason``."""
    from dc_designer.relax import _without_gain

    result.status = status
    result.reason = reason
    result.timings['total_s'] = time.perf_counter() - started
    return _without_gain(result)
