"""
Actuator limits through real processes: the controller clips, the plant saturates.

The recording keeps the input as applied.

* ``TestClippedByTheController``: plant and controller share the limits. Every input on
  ``/dc/input`` is within them, the controller counts the clipped steps, the plant never has
  to saturate, and the designer records every step (the input it records is the one applied).
* ``TestSaturatedByThePlant``: only the plant has limits. It saturates and counts it; the
  designer drops exactly those pairs (the plant applied another input than the one sent),
  and records all others.
"""


from dc_common.contract import EXPORT_BAG_SERVICE
from dc_designer.recording.bags import dataset_from_bag
import numpy as np
from probes import counter, designer_samples, Probe, wait_until
import pytest

STABLE = {'linear.A': [0.9, 0.2, 0.0, 0.8], 'linear.B': [0.0, 1.0]}
K = [-0.4, -0.5]
LIMIT = 0.1
STEPS = 600


def limits_loop(start_loop, name, controller_limits, plant_limits):
    limits = {'u_min': [-LIMIT], 'u_max': [LIMIT]}
    loop = start_loop(
        name,
        plant=dict(STABLE, model='linear', W=[0.02, 0.0, 0.0, 0.02], x0=[1.0, 1.0], seed=61,
                   mode='lockstep', input_timeout_s=10.0, max_steps=STEPS,
                   **(limits if plant_limits else {})),
        controller=dict({'K': K, 'V': [0.01], 'seed': 62},
                        **(limits if controller_limits else {})),
        designer=dict(STABLE, model='linear', persist_every=0),
        probe=Probe, designer_last=True)
    loop.wait_for(lambda: (loop.observer.diagnostics('dc_plant') or {}).get('finished')
                  == 'true', 60.0, 'the plant to finish')
    wait_until(lambda: len(loop.probe.node_inputs()) > STEPS, 10.0, 'the last input')
    # The designer's readers drain: every pair the plant applied as sent is recorded before
    # the export (a fixed second was too short for a loaded designer).
    expected = STEPS - counter(loop.diagnostics('dc_plant'), 'saturated_steps')
    loop.wait_for(lambda: designer_samples(loop.observer) >= expected, 60.0,
                  'the designer to record the %d pairs applied as sent' % expected)
    exported, reply = loop.probe.trigger(EXPORT_BAG_SERVICE, 60.0)
    assert exported, reply
    data, _ = dataset_from_bag(reply['path'])
    steps, _, efforts = loop.probe.node_states()
    return {'plant': loop.diagnostics('dc_plant'),
            'controller': loop.diagnostics('dc_controller'),
            'designer': loop.diagnostics('dc_designer'),
            'inputs': loop.probe.node_inputs(), 'states': (steps, efforts),
            'recorded': dict(zip((data['stamps'] // loop.probe.dt_ns).tolist(),
                                 data['U'][:, 0].tolist()))}


def applied_as_sent(run):
    """Return the steps the plant took with the very input sent (the next state's effort)."""
    steps, efforts = run['states']
    effort = dict(zip(steps, efforts))
    return [k for k in range(STEPS) if list(effort[k + 1]) == list(run['inputs'][k])]


@pytest.fixture(scope='class')
def clipped_run(start_loop):
    return limits_loop(start_loop, 'limits_controller', True, True)


@pytest.fixture(scope='class')
def saturated_run(start_loop):
    return limits_loop(start_loop, 'limits_plant', False, True)


class TestClippedByTheController:
    """Both limit the input: the controller's clipped input is what the plant applies."""

    def test_every_published_input_is_within_the_limits(self, clipped_run):
        inputs = np.array(list(clipped_run['inputs'].values()))
        assert np.max(np.abs(inputs)) <= LIMIT
        assert np.sum(np.abs(inputs) == LIMIT) == counter(clipped_run['controller'],
                                                          'clipped_steps') > 50

    def test_the_plant_never_saturates_and_reports_the_clipped_input(self, clipped_run):
        assert clipped_run['plant']['saturated_steps'] == '0'
        _, efforts = clipped_run['states']
        assert max(abs(e[0]) for e in efforts if e) <= LIMIT

    def test_every_step_is_recorded_as_applied(self, clipped_run):
        applied = applied_as_sent(clipped_run)
        assert applied == list(range(STEPS))
        recorded = clipped_run['recorded']
        # The plant's first step waited for the designer's readers to report their matches.
        assert sorted(recorded) == list(range(STEPS))
        assert all(recorded[k] == clipped_run['inputs'][k][0] for k in recorded)


class TestSaturatedByThePlant:
    """Only the plant limits: the pairs whose input it did not apply are not recorded."""

    def test_the_plant_saturates_and_counts_it(self, saturated_run):
        assert counter(saturated_run['plant'], 'saturated_steps') > 50
        assert saturated_run['controller']['clipped_steps'] == '0'
        inputs = np.array(list(saturated_run['inputs'].values()))
        assert np.max(np.abs(inputs)) > LIMIT

    def test_exactly_the_saturated_pairs_are_dropped(self, saturated_run):
        applied = set(applied_as_sent(saturated_run))
        assert STEPS - len(applied) == counter(saturated_run['plant'], 'saturated_steps')
        recorded = saturated_run['recorded']
        assert sorted(recorded) == sorted(applied)
        assert saturated_run['plant']['late_inputs'] == '0'
