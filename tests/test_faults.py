"""
Faults survived: a node killed with SIGKILL, idle and in the middle of a solve.

* ``TestDesignerKilled``: SIGKILL of the designer, idle and in the middle of a solve; the
  loop goes on under the gain in force, its solver process ends with it, the restarted
  designer reloads its data set and answers redesigns.
* ``TestControllerKilled``: the lockstep plant holds the last input and counts late
  inputs; a restarted controller takes the latest (TRANSIENT_LOCAL) gain and resumes.
"""

import re
import signal
import time

from dc_common.contract import GAIN_TOPIC, REDESIGN_SERVICE
from dc_designer.harness.processes import descendants
import numpy as np
from probes import (alive, controller_gain, counter, gain_msg, GOOD_DIMS, K_START, LINEAR,
                    LINEAR_W, PAPER_K0, persisted_samples, plant_progress, plant_steps_on,
                    Probe, PROGRESS_STEPS, PROGRESS_TIMEOUT_S, wait_log, WAIT_S, wait_until)
import pytest
from std_srvs.srv import Trigger

PERSIST_EVERY = 500
PAIRS_BEFORE_FIRST_KILL = 1000
PAIRS_BEFORE_SOLVE = 2500  # scenario relaxation on the paper example: a solve of seconds
IN_FLIGHT_S = 0.4


# How long a node's diagnostics may be missing after a kill and restart.
AFTER_KILL_S = 30.0
RECORDING_AGAIN_S = 60.0


def restart_designer(loop, tag):
    """Restart the designer; return ``(restored, recorded in all)`` from its log line."""
    process = loop.restart('designer', tag)
    match = wait_log(process, r'restored (\d+) pairs \((\d+) recorded in all\)', 60.0)
    count = loop.observer.diagnostics_count('dc_designer')
    loop.wait_for(lambda: loop.observer.diagnostics_count('dc_designer') > count, 30.0,
                  'the restarted designer to report')
    return int(match.group(1)), int(match.group(2))


@pytest.fixture(scope='class')
def designer_kill_run(start_loop):
    """Kill the designer idle and mid-solve, restart it each time; record what happened."""
    loop = start_loop(
        'designer_kill',
        plant={'model': 'paper_example', 'mode': 'lockstep', 'seed': 21,
               'on_divergence': 'reset', 'input_timeout_s': 10.0},
        controller={'K': PAPER_K0, 'seed': 22},
        designer={'model': 'paper_example', 'formulation': 'dc', 'gamma': 10.0,
                  'relax': 'scenario', 'min_samples': 50, 'persist_every': PERSIST_EVERY,
                  # The relaxed gains here have no certificate and no validation: this
                  # test is about the faults, so it asks for them to be published anyway.
                  'publish_unproven': True},
        probe=Probe)
    output_dir = loop.params['designer']['output_dir']
    run = {'loop': loop}

    def samples():
        return int((loop.observer.diagnostics('dc_designer') or {}).get('samples', 0))

    # 1. Killed while recording.
    loop.wait_for(lambda: samples() >= PAIRS_BEFORE_FIRST_KILL, 90.0,
                  '%d pairs recorded' % PAIRS_BEFORE_FIRST_KILL)
    run['samples_before_kill1'] = counter(loop.diagnostics('dc_designer'), 'samples')
    run['controller_before'] = loop.diagnostics('dc_controller')
    run['kill1_code'] = loop.kill('designer')
    run['persisted1'] = persisted_samples(output_dir)
    run['steps_without1'] = plant_progress(loop)
    run['controller_without1'] = loop.diagnostics('dc_controller', AFTER_KILL_S)
    run['restored1'] = restart_designer(loop, 'restart1')
    # 2. Killed in the middle of a solve.
    target = run['restored1'][1] + PAIRS_BEFORE_SOLVE
    loop.wait_for(lambda: samples() >= target, 90.0, '%d pairs recorded' % target)
    designer = loop.process('designer')
    run['samples_before_call'] = counter(loop.diagnostics('dc_designer'), 'samples')
    done, _ = loop.probe.call_async(Trigger, REDESIGN_SERVICE, Trigger.Request(), WAIT_S)
    time.sleep(IN_FLIGHT_S)
    run['answered_before_kill'] = done.is_set()
    run['children'] = descendants(designer.pid)
    run['kill2_code'] = loop.kill('designer')
    run['log_killed_in_solve'] = designer.log_text()
    run['persisted2'] = persisted_samples(output_dir)
    deadline = time.monotonic() + 10.0
    while any(alive(pid) for pid in run['children']) and time.monotonic() < deadline:
        time.sleep(0.1)
    run['children_left'] = [pid for pid in run['children'] if alive(pid)]
    run['steps_without2'] = plant_progress(loop)
    run['controller_without2'] = loop.diagnostics('dc_controller', AFTER_KILL_S)
    run['restored2'] = restart_designer(loop, 'restart2')
    run['answered_after_kill'] = done.is_set()
    # 3. The restarted designer serves redesigns; the soft relaxation (set at run time)
    # solves in a fraction of the scenario's time and gives a gain on closed-loop data.
    run['set_soft'] = loop.probe.set_parameter('dc_designer', 'relax', 'soft')
    # The controller's 1 Hz diagnostics once went missing for 5 s after the second restart
    # in CI (the transient stall of the remaining participants after a SIGKILL): wait longer.
    version = controller_gain(loop.diagnostics('dc_controller', AFTER_KILL_S))[0]
    run['success'], run['body'] = loop.probe.redesign(timeout_s=120.0)
    loop.wait_for(lambda: controller_gain(
        loop.diagnostics('dc_controller', AFTER_KILL_S))[0] > version,
        AFTER_KILL_S, 'the controller to take the new gain')
    # The restarted designer records the loop again: wait, bounded, for a report that says
    # so (beside two CPU hogs its first report after the redesign still held the restored
    # count).
    # test_restarted_designer_serves_redesigns asserts on the count it saw.
    deadline = time.monotonic() + RECORDING_AGAIN_S
    while samples() <= run['restored2'][1] and time.monotonic() < deadline:
        time.sleep(0.1)
    run['designer_final'] = loop.diagnostics('dc_designer')
    run['final_steps'] = plant_steps_on(loop, 1.0)
    return run


class TestDesignerKilled:
    """SIGKILL of the designer: the loop goes on, the data survive, redesigns resume."""

    def test_killed_by_sigkill(self, designer_kill_run):
        assert designer_kill_run['kill1_code'] == -signal.SIGKILL
        assert designer_kill_run['kill2_code'] == -signal.SIGKILL

    def test_loop_goes_on_with_the_gain_in_force(self, designer_kill_run):
        before = controller_gain(designer_kill_run['controller_before'])
        assert before == (0, [PAPER_K0])
        for key in ('steps_without1', 'steps_without2'):
            first, second = designer_kill_run[key]
            assert second >= first + PROGRESS_STEPS, (key, first, second)
        for key in ('controller_without1', 'controller_without2'):
            assert controller_gain(designer_kill_run[key]) == before, key

    def test_restart_restores_the_last_persisted_data(self, designer_kill_run):
        for restored, persisted in (('restored1', 'persisted1'), ('restored2', 'persisted2')):
            kept, in_all = designer_kill_run[restored]
            assert in_all == designer_kill_run[persisted][0], (restored, persisted)
            assert kept == designer_kill_run[persisted][1]
        # Persisted every persist_every pairs: at most that many (one more batch if the kill
        # fell in a write) before the kill.
        assert designer_kill_run['restored1'][1] >= \
            designer_kill_run['samples_before_kill1'] - 2 * PERSIST_EVERY
        assert designer_kill_run['restored2'][1] >= \
            designer_kill_run['samples_before_call'] - 2 * PERSIST_EVERY
        assert designer_kill_run['restored2'][1] > designer_kill_run['restored1'][1]

    def test_killed_in_the_middle_of_a_solve(self, designer_kill_run):
        assert not designer_kill_run['answered_before_kill']
        assert not designer_kill_run['answered_after_kill']
        assert not re.search(r'redesign \d+ \(service\)', designer_kill_run['log_killed_in_solve'])
        assert designer_kill_run['children'], 'no solver process was running'
        assert designer_kill_run['children_left'] == [], 'the solver process outlived the node'

    def test_restarted_designer_serves_redesigns(self, designer_kill_run):
        assert designer_kill_run['set_soft'] == (True, '')
        body = designer_kill_run['body']
        assert body['status'] == 'optimal' and body['relaxation'] == 'soft', body
        assert designer_kill_run['success'] is True and body['published'] is True, body
        assert body['publish_basis'] == 'user_override', body
        assert body['samples'] >= designer_kill_run['restored2'][1], body  # in all
        assert counter(designer_kill_run['designer_final'], 'samples') > \
            designer_kill_run['restored2'][1]
        first, second = designer_kill_run['final_steps']
        assert second > first

    def test_no_node_published_a_non_finite_value(self, designer_kill_run):
        probe = designer_kill_run['loop'].probe
        assert probe.non_finite_from_nodes() == []
        assert len(probe.node_gains()) == 1


HOLD_TIMEOUT_S = 0.5
K_NEW = [-0.3, -0.6]  # A + B K_NEW has spectral radius ~0.97


@pytest.fixture(scope='class')
def controller_kill_run(start_loop):
    """Kill the controller of a lockstep loop, publish a new gain, restart it; record."""
    loop = start_loop(
        'controller_kill',
        plant=dict(LINEAR, model='linear', W=LINEAR_W, mode='lockstep', seed=31,
                   input_timeout_s=HOLD_TIMEOUT_S, on_divergence='halt'),
        # No exploration noise: every input is exactly K x.
        controller={'K': K_START, 'V': [0.0], 'seed': 32},
        designer=dict(LINEAR, model='linear', W=LINEAR_W, V=[0.05], persist_every=0),
        probe=Probe)
    probe = loop.probe
    run = {'loop': loop}
    loop.wait_for(lambda: int((loop.observer.diagnostics('dc_plant') or {}).get('step', 0))
                  >= 300, 60.0, '300 plant steps')
    run['plant_before'] = loop.diagnostics('dc_plant')
    run['kill_code'] = loop.kill('controller')
    time.sleep(2 * HOLD_TIMEOUT_S)
    run['plant_dead1'] = loop.diagnostics('dc_plant')
    time.sleep(4 * HOLD_TIMEOUT_S)
    run['plant_dead2'] = loop.diagnostics('dc_plant')
    # While the controller is dead (its reader is still matched until its lease expires,
    # so no wait for acks): the probe's TRANSIENT_LOCAL writer keeps it for late joiners.
    probe.inject(GAIN_TOPIC, [gain_msg(K_NEW, GOOD_DIMS)], readers=1, acked=False)
    wait_until(lambda: probe.injected_seen(GAIN_TOPIC) == 1, WAIT_S,
               'the probe to receive its own gain')
    process = loop.restart('controller', 'restart')
    # The killed controller's last report said version 0; the new one starts at 0 too.
    loop.wait_for(lambda: controller_gain(loop.observer.diagnostics('dc_controller'))[0] >= 1,
                  60.0, 'the restarted controller to take the TRANSIENT_LOCAL gain')
    run['controller_after'] = loop.diagnostics('dc_controller')
    run['restart_log'] = process.log_text()
    first = counter(run['plant_dead2'], 'step')
    loop.wait_for(lambda: counter(loop.diagnostics('dc_plant'), 'step') > first + 500, 30.0,
                  'the plant to step on fresh inputs')
    run['plant_resumed1'] = loop.diagnostics('dc_plant')
    first = counter(run['plant_resumed1'], 'step')
    loop.wait_for(lambda: counter(loop.diagnostics('dc_plant'), 'step') >= first
                  + PROGRESS_STEPS, PROGRESS_TIMEOUT_S, 'the resumed loop to go on')
    # The probe may miss messages of a full-speed loop on a loaded machine (the plant's
    # keep-last history outruns a starved reader); the loop goes on, so wait for its pairs.
    loop.wait_for(lambda: len(resumed_pairs(probe, first)) > RESUMED_PAIRS, 60.0,
                  '%d pairs of the restarted controller seen by the probe' % RESUMED_PAIRS)
    run['plant_resumed2'] = loop.diagnostics('dc_plant')
    return run


RESUMED_PAIRS = 200


def resumed_pairs(probe, first_step):
    """Return the ``(x_k, u_k)`` the probe saw from ``first_step`` on."""
    steps, X, _ = probe.node_states(first_step)
    inputs = probe.node_inputs()
    return [(x, inputs[k]) for k, x in zip(steps, X) if k in inputs]


class TestControllerKilled:
    """Lockstep without a controller: held inputs, counted; a restart resumes the loop."""

    def test_plant_holds_the_last_input_and_counts_late_inputs(self, controller_kill_run):
        assert controller_kill_run['kill_code'] == -signal.SIGKILL
        before, dead1, dead2 = (controller_kill_run[key] for key in
                                ('plant_before', 'plant_dead1', 'plant_dead2'))
        assert counter(before, 'late_inputs') == 0
        steps = counter(dead2, 'step') - counter(dead1, 'step')
        late = counter(dead2, 'late_inputs') - counter(dead1, 'late_inputs')
        # Every step without the controller is a timeout step: one per input_timeout_s.
        assert late == steps and 2 <= steps <= 8, (steps, late)
        assert dead2['diverged'] == 'false'
        # The states of those steps carry the input applied: the same held value each time.
        _, _, efforts = controller_kill_run['loop'].probe.node_states(
            counter(dead1, 'step') + 1)
        held = efforts[:steps]
        assert len(held) == steps and len(set(held)) == 1, held

    def test_restarted_controller_takes_the_latest_gain(self, controller_kill_run):
        values = controller_kill_run['controller_after']
        assert controller_gain(values) == (1, [K_NEW])
        assert values['gain_source'] == 'topic'
        assert 'accepted gain version 1 from topic' in controller_kill_run['restart_log']

    def test_loop_resumes_with_fresh_inputs(self, controller_kill_run):
        first, second = (controller_kill_run[key]
                         for key in ('plant_resumed1', 'plant_resumed2'))
        assert counter(second, 'late_inputs') == counter(first, 'late_inputs')
        assert counter(second, 'step') >= counter(first, 'step') + PROGRESS_STEPS
        # The inputs of the restarted controller are K_NEW x exactly (no exploration).
        pairs = resumed_pairs(controller_kill_run['loop'].probe, counter(first, 'step'))
        assert len(pairs) > RESUMED_PAIRS
        X, U = np.array([p[0] for p in pairs]), np.array([p[1] for p in pairs])
        np.testing.assert_allclose(U[:, 0], X @ np.array(K_NEW), rtol=1e-12, atol=1e-12)

    def test_no_node_published_a_non_finite_value(self, controller_kill_run):
        assert controller_kill_run['loop'].probe.non_finite_from_nodes() == []
