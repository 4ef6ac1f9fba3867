"""
The controller's supervisor on the real loop: a diverging gain pushed on purpose is reverted.

Two loops. :class:`TestNonlinearRevert`: the paper's nonlinear example (its noise, the plant
halting at ``max |x_i| >= 100``) with the supervisor's defaults (state bound 100, margin 0.5)
and the plant's step named to the controller (``supervise_model``): a good gain pushed holds
through its probation, then ``K = [0, 3]`` is pushed (the ``0.25 x2^2`` term carried the state
past the bound in one step when the supervisor had only its state rule, issue 26 item 6). It
must be reverted to the held gain by the prediction, the state must stay below 100 and the
plant must not halt.

:class:`TestSupervisorRevert`, the linear plant:

The plant (linear, open-loop unstable) runs under a stabilising gain; the probe publishes a
gain under which the closed loop grows by 1.3 per step. The supervisor (state bound 20, margin
0.25: it reverts once ``|x_i| > 5``) must restore the first gain at the first state beyond 5,
with that very state's input already from the restored gain, and the state must stay below 20
(the restored loop's transient after a revert grows ``|x|`` by up to about 1.8 here, measured
in docs/results/robot.md);
and the designer must have recorded every step the plant took with the input sent for it, from
before the push to the end (a step the plant took with its held input, a late input in real
time, is not a pair; the probe tells which from the next state's ``effort``).
"""

import json
import time

from dc_common.contract import EXPORT_BAG_SERVICE
from dc_designer.recording.bags import dataset_from_bag

import numpy as np
from probes import (counter, gain_msg, K_START, LINEAR, LINEAR_W, plant_progress, Probe,
                    wait_until)
import pytest

K_BAD = [0.0, 0.7]  # A + B K_BAD = [[1.02, 0.1], [0, 1.30]]: grows by 1.3 per step
STATE_BOUND, MARGIN = 20.0, 0.25
STEPS = 1000
TRIGGER = STATE_BOUND * MARGIN
GAIN_DIMS = [('rows', 1, 2), ('cols', 2, 2)]


@pytest.fixture(scope='class')
def revert_run(start_loop):
    """Run the loop, push K_BAD, wait for the revert and 300 more steps; stop the plant."""
    loop = start_loop(
        'supervisor',
        plant=dict(LINEAR, model='linear', W=LINEAR_W, seed=51, mode='realtime',
                   rate_hz=50.0, divergence_bound=1000.0, max_steps=STEPS),
        controller={'K': K_START, 'V': [0.0], 'supervise': True,
                    'supervise_state_bound': STATE_BOUND, 'supervise_margin': MARGIN,
                    'supervise_steps': 2000, 'supervise_window': 100},
        designer=dict(LINEAR, model='linear', persist_every=0),
        probe=Probe, designer_last=True)  # the plant's first step waits for the probe too
    plant_progress(loop, steps=300)
    loop.probe.inject('/dc/gain', [gain_msg(K_BAD, GAIN_DIMS)], readers=2)
    loop.wait_for(lambda: (loop.observer.diagnostics('dc_controller') or {}).get('reverts')
                  == '1', 30.0, 'the supervisor to revert')
    loop.wait_for(lambda: (loop.observer.diagnostics('dc_plant') or {}).get('finished')
                  == 'true', 60.0, 'the plant to finish its %d steps' % STEPS)
    wait_until(lambda: len(loop.probe.node_inputs()) > STEPS, 10.0, 'the last input')
    time.sleep(1.0)  # the designer's readers drain
    # The pairs the designer recorded, by stamp, through its bag export (no redesign: that
    # would publish a gain).
    exported, reply = loop.probe.trigger(EXPORT_BAG_SERVICE, 60.0)
    assert exported, reply
    data, _ = dataset_from_bag(reply['path'])
    run = {'loop': loop, 'plant': loop.diagnostics('dc_plant'),
           'recorded': set((data['stamps'] // loop.probe.dt_ns).tolist())}
    run['steps'], run['X'], run['efforts'] = loop.probe.node_states()
    run['inputs'] = loop.probe.node_inputs()
    run['controller'] = loop.diagnostics('dc_controller')
    run['designer'] = loop.diagnostics('dc_designer')
    run['events'] = loop.probe.supervisor_events()
    return run


def switch_step(run):
    """Return the first step whose input came from K_BAD (and not from K_START)."""
    x = dict(zip(run['steps'], run['X']))

    def from_gain(k, K):
        return np.allclose(run['inputs'][k], np.dot(K, x[k]), rtol=0, atol=1e-12)

    return min(k for k in run['steps'] if k in run['inputs'] and from_gain(k, K_BAD)
               and not from_gain(k, K_START))


class TestSupervisorRevert:
    """A diverging gain pushed on purpose: reverted in time, inside the bound, nothing lost."""

    def test_the_revert_restored_the_gain_that_held(self, revert_run):
        (event,) = [e for e in revert_run['events'] if e['kind'] == 'revert']
        assert event['restored_gain'] == [K_START] and event['from_version'] == 1
        assert event['restored_version'] == 2 and 'exceeds 5 ' in event['reason']
        assert json.loads(revert_run['controller']['gain']) == [K_START]
        assert revert_run['controller']['gain_source'] == 'supervisor'

    def test_the_state_never_crossed_the_stated_bound(self, revert_run):
        X = np.abs(np.array(revert_run['X']))
        assert X.max() < STATE_BOUND
        assert X.max() > TRIGGER  # the bad gain did push the state past the trigger

    def test_the_revert_came_at_the_first_state_beyond_the_trigger(self, revert_run):
        (event,) = [e for e in revert_run['events'] if e['kind'] == 'revert']
        dt_ns = revert_run['loop'].probe.dt_ns
        steps, X, inputs = revert_run['steps'], revert_run['X'], revert_run['inputs']
        beyond = [k for k, x in zip(steps, X) if np.max(np.abs(x)) > TRIGGER]
        assert event['stamp'] == beyond[0] * dt_ns
        x = dict(zip(steps, X))
        k = beyond[0]
        # V = 0: every input is exactly K x. The crossing state's input is the restored one.
        np.testing.assert_allclose(inputs[k], np.dot(K_START, x[k]), rtol=0, atol=1e-12)
        np.testing.assert_allclose(inputs[k - 1], np.dot(K_BAD, x[k - 1]), rtol=0, atol=1e-12)
        # The probation counted every state from the switch (the first input from K_BAD).
        switch = switch_step(revert_run)
        assert event['steps'] == k - switch + 1 and event['steps'] < 100

    def test_nothing_was_lost_from_the_recording(self, revert_run):
        # From 100 steps before the switch to the last step: each step the plant took with
        # the input sent for it (the next state's effort is that input) is a recorded pair,
        # and no other step is.
        steps, inputs = revert_run['steps'], revert_run['inputs']
        effort = dict(zip(steps, revert_run['efforts']))
        switch = switch_step(revert_run)
        window = range(switch - 100, STEPS)
        applied = [k for k in window if list(effort[k + 1]) == list(inputs[k])]
        assert len(applied) >= 100  # how many steps come late depends on the load
        assert [k for k in applied if k not in revert_run['recorded']] == []
        assert [k for k in window if k not in applied and k in revert_run['recorded']] == []
        assert revert_run['designer']['refused_messages'] == '0'
        assert steps == list(range(STEPS + 1))  # the probe saw every state


# -- the paper's nonlinear example, the prediction rule ------------------------------------------

PAPER_HELD = [-0.1, -2.0]  # holds on the paper's example under its noise (tools/supervisor_study)
PAPER_BAD = [0.0, 3.0]
PAPER_MODEL = 'dc_plant.model.models:PaperExample'
PAPER_PROBATION = 200
PAPER_STEPS_AFTER = 200


def held_then_bad(loop, held, bad, dims, steps_after):
    """
    Push ``held`` on ``/dc/gain`` until it holds, then ``bad`` until it is reverted.

    Returns the supervisor's events, and the plant's and the controller's diagnostics
    ``steps_after`` plant steps after the revert.
    """
    plant_progress(loop, steps=50)

    def events(kind):
        return [e for e in loop.probe.supervisor_events() if e['kind'] == kind]

    loop.probe.inject('/dc/gain', [gain_msg(held, dims)], readers=2)
    wait_until(lambda: events('held'), 60.0, 'the pushed gain to hold')
    loop.probe.inject('/dc/gain', [gain_msg(bad, dims)], readers=2)
    wait_until(lambda: events('revert'), 60.0, 'the supervisor to revert')
    plant_progress(loop, steps=steps_after)
    return {'events': loop.probe.supervisor_events(),
            'plant': loop.diagnostics('dc_plant'),
            'controller': loop.diagnostics('dc_controller')}


@pytest.fixture(scope='class')
def paper_run(start_loop):
    """Push PAPER_HELD (it holds), then PAPER_BAD; wait for the revert and 200 more steps."""
    loop = start_loop(
        'supervisor_paper',
        plant={'model': 'paper_example', 'mode': 'lockstep', 'seed': 61},
        controller={'K': PAPER_HELD, 'seed': 62, 'supervise': True,
                    'supervise_model': PAPER_MODEL, 'supervise_steps': PAPER_PROBATION},
        designer={'model': 'paper_example', 'persist_every': 0}, probe=Probe)
    return held_then_bad(loop, PAPER_HELD, PAPER_BAD, GAIN_DIMS, PAPER_STEPS_AFTER)


class TestNonlinearRevert:
    """K = [0, 3] on the paper's example after a held gain: reverted, within the bound."""

    def test_the_bad_gain_was_reverted_to_the_held_one_by_the_prediction(self, paper_run):
        kinds = [(e['kind'], e['from_version']) for e in paper_run['events']]
        assert kinds == [('held', 1), ('revert', 2)], paper_run['events']
        revert = paper_run['events'][1]
        assert revert['restored_gain'] == [PAPER_HELD] and revert['restored_version'] == 3
        assert revert['reason'].startswith('predicted max |x_i|'), revert['reason']
        assert json.loads(paper_run['controller']['gain']) == [PAPER_HELD]
        assert paper_run['controller']['gain_source'] == 'supervisor'

    def test_the_state_never_passed_the_bound_and_the_plant_never_halted(self, paper_run):
        plant = paper_run['plant']
        assert float(plant['max_abs_x']) < 100.0
        assert plant['halted'] == 'false' and plant['diverged'] == 'false'
        assert counter(plant, 'divergences') == 0


# -- the engine's cart-pole, the prediction rule and the failure set -----------------------------

CARTPOLE_PROBATION = 200
CARTPOLE_HORIZON = 100  # 4 s: the held gain's transient (tools/supervisor_study.py)
CARTPOLE_DIMS = [('rows', 1, 4), ('cols', 4, 4)]


@pytest.fixture(scope='class')
def cartpole_run(start_loop):
    """Push the cart-pole's Riccati gain (it holds), then its negative; wait for the revert."""
    from dc_designer.core.identification import origin_riccati_gain
    from dc_plant.model.models import make_model
    from dc_plant.model.mujoco_plant import builtin_class_name

    held = np.ravel(origin_riccati_gain(make_model('mujoco_cartpole'))).tolist()
    bad = [-value for value in held]  # a sign error: the pole falls within a second
    loop = start_loop(
        'supervisor_cartpole',
        plant={'model': 'mujoco_cartpole', 'mode': 'lockstep', 'seed': 71},
        controller={'n_x': 4, 'n_u': 1, 'K': held, 'V': [1.0], 'seed': 72,
                    'u_min': [-20.0], 'u_max': [20.0], 'supervise': True,
                    'supervise_model': builtin_class_name('mujoco_cartpole'),
                    'supervise_horizon': CARTPOLE_HORIZON,
                    'supervise_steps': CARTPOLE_PROBATION},
        designer={'model': 'mujoco_cartpole', 'persist_every': 0},
        probe=Probe)
    return dict(held_then_bad(loop, held, bad, CARTPOLE_DIMS, 200), held=held)


class TestCartpoleRevert:
    """The MuJoCo cart-pole: a sign error in the gain is reverted before the pole falls."""

    def test_the_negated_gain_was_reverted_to_the_held_one(self, cartpole_run):
        kinds = [(e['kind'], e['from_version']) for e in cartpole_run['events']]
        assert kinds == [('held', 1), ('revert', 2)], cartpole_run['events']
        revert = cartpole_run['events'][1]
        np.testing.assert_allclose(revert['restored_gain'], [cartpole_run['held']],
                                   rtol=1e-15)
        assert revert['reason'].startswith('predicted'), revert['reason']
        assert cartpole_run['controller']['gain_source'] == 'supervisor'

    def test_no_state_left_the_failure_set(self, cartpole_run):
        plant = cartpole_run['plant']
        assert plant['halted'] == 'false' and plant['diverged'] == 'false'
        assert counter(plant, 'divergences') == 0 and not plant.get('last_failure')
