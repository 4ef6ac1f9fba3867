"""
One redesign path: the designer node's solver process and ``iterate`` answer alike.

The node's worker (:func:`dc_designer.node.worker.redesign_reply`, called here in this
process, no rclpy) and ``iterate``'s redesign (:func:`dc_designer.experiments.iterate.
loop_redesign`) are given the same recorded block of ``iterate``'s own loop and must give
the same reply, stage two's ``u_bar`` included; the loop then applies exactly that policy.
"""

from dataclasses import replace

from dc_designer.core.config import DesignConfig
from dc_designer.core.full_design import design_from_data
from dc_designer.core.redesign import redesign_step, run_redesign
from dc_designer.experiments.iterate import (DIVERGENCE_BOUND, IterateSettings, loop_redesign,
                                             redesign_seed, run_seed, seed_rng)
from dc_designer.node.worker import redesign_reply, RedesignRequest
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest

# The paper's plant from a stabilising K0: the soft design returns a gain with no basis
# (published by publish_unproven), the acceptance test takes it, and stage two's guard
# keeps a negative u_bar against the drift of .25 x2^2 (measured: about -0.02).
AFFINE_RUN = IterateSettings(seeds=1, redesigns=1, steps=500, relax='soft', accept='simulate',
                             accept_rollouts=100, accept_horizon=500, offset='two_stage',
                             publish_unproven=True, k0=[[-0.05, -1.0]])


def without_timings(value):
    """Return a reply without its wall times (``*_s`` keys, ``timings``)."""
    if isinstance(value, dict):
        return {key: without_timings(item) for key, item in value.items()
                if not key.endswith('_s') and key != 'timings'}
    if isinstance(value, list):
        return [without_timings(item) for item in value]
    return value


def first_block(settings):
    """Return ``(X, U, X_next)`` of seed 0's first block, as ``iterate`` records it."""
    run = simulate_closed_loop(settings.model(), np.array(settings.k0), settings.steps,
                               seed_rng(settings.seed, 0), trials=1, bound=DIVERGENCE_BOUND)
    return run.X[0, :-1], run.U[0], run.X[0, 1:]


def test_the_node_and_iterate_give_the_same_reply_offset_included():
    settings = AFFINE_RUN
    X, U, X_next = first_block(settings)
    seed = redesign_seed(settings.seed, 0, 0)
    model = settings.model()
    ours = loop_redesign(settings, model, settings.design_config(), settings.acceptance(), X,
                         U, X_next, None, seed)
    node = redesign_reply(RedesignRequest(
        X=X, U=U, X_next=X_next, model=model, config=settings.design_config(),
        accept=(settings.accept_rollouts, settings.accept_horizon), seed=seed,
        publish_unproven=settings.publish_unproven, offset=settings.offset))
    body = ours.to_json_dict()
    # The case is the one it is meant to be: a gain the test took, a kept offset.
    assert body['accept']['accepted'] and body['publish_basis'] == 'user_override', body
    assert body['offset']['status'] == 'applied', body['offset']
    assert node.offset is not None and np.all(node.offset < 0.0)
    assert without_timings(body) == without_timings(node.body)
    np.testing.assert_array_equal(ours.K, node.K)
    np.testing.assert_array_equal(ours.u_bar, node.offset)
    # iterate's loop applies that policy after the block: gain and offset together.
    outcome = run_seed(settings, 0)
    record = outcome.designs[0]
    assert record['applied'] and record['basis'] == 'user_override'
    assert without_timings(record['offset']) == without_timings(body['offset'])
    assert outcome.K_path[1] == np.asarray(node.K).tolist()
    assert outcome.u_bar_path == [[0.0], np.asarray(node.offset).tolist()]


def test_a_linear_run_keeps_u_bar_zero_and_runs_no_stage_two():
    settings = replace(AFFINE_RUN, offset='zero')
    X, U, X_next = first_block(settings)
    reply = loop_redesign(settings, settings.model(), settings.design_config(),
                          settings.acceptance(), X, U, X_next, None,
                          redesign_seed(settings.seed, 0, 0))
    assert reply.K is not None and reply.offset is None and reply.u_bar is None
    assert 'offset' not in reply.to_json_dict()
    outcome = run_seed(settings, 0)
    assert 'offset' not in outcome.designs[0]
    assert outcome.u_bar_path == [[0.0], [0.0]]


def test_a_gain_the_rule_holds_back_gets_no_offset():
    # Without publish_unproven the soft gain (no certificate, no validation) stays out, so
    # stage two has nothing to follow.
    settings = replace(AFFINE_RUN, publish_unproven=False, accept='none')
    X, U, X_next = first_block(settings)
    reply = loop_redesign(settings, settings.model(), settings.design_config(), None, X, U,
                          X_next, None, 0)
    body = reply.to_json_dict()
    assert reply.outcome.K is not None and reply.K is None and reply.offset is None
    assert body['publish_basis'] == 'none' and 'not_published' in body and 'offset' not in body


def test_learned_vertices_without_transitions_fail_as_the_design_does():
    # The failure is built once, with the reason any design on these data gives.
    model = make_model('paper_example')
    config = DesignConfig(formulation='dc', gamma=10.0, vertices='learned', Q=model.Q,
                          R=model.R, V=model.V)
    X, U, _ = first_block(AFFINE_RUN)
    outcome = redesign_step(X, U, None, config)
    direct = design_from_data(X, U, None, config)
    assert outcome.K is None and outcome.model is None
    assert outcome.design.status == direct.status == 'bad_input'
    assert outcome.design.reason == direct.reason
    assert outcome.design.reason.startswith('learned vertices: X_next: ')
    assert outcome.design.n_samples == direct.n_samples == len(X)


def test_bad_offset_mode_is_refused_naming_the_parameter():
    X, U, _ = first_block(AFFINE_RUN)
    with pytest.raises(ValueError, match="offset: expected one of .* but found 'three'"):
        run_redesign(X, U, make_model('paper_example'), DesignConfig(), offset='three')
