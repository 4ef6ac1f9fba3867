"""The supervisor's probation rules, without ROS: state trigger, running cost, held gains."""

from dc_common.parameters import ParameterError
from dc_controller.config import controller_config
from dc_controller.supervisor import Supervisor
import numpy as np
import pytest

K0 = [[0.0, 0.0]]
K1 = [[-0.1, -1.0]]
K2 = [[2.0, 2.0]]


def supervisor(**overrides):
    values = {'supervise': True, 'supervise_state_bound': 10.0, 'supervise_margin': 0.5,
              'supervise_window': 5, 'supervise_steps': 20, 'supervise_cost_ratio': 3.0}
    values.update(overrides)
    return Supervisor(controller_config(values).supervisor, K0)


def run(sup, states, gain, version, stamp=0):
    """Feed states (u = 0); return the first event (or None) and the steps fed."""
    for k, x in enumerate(states):
        event = sup.check(np.asarray(x, dtype=float), stamp + k)
        if event is not None:
            return event, k
        held = sup.record(np.asarray(x, dtype=float), np.zeros(1), gain, version, stamp + k)
        if held is not None:
            return held, k
    return None, len(states)


def test_off_and_holding_do_nothing():
    off = supervisor(supervise=False)
    off.on_switch(1)
    assert off.state == 'off' and off.check(np.array([100.0, 0.0]), 0) is None
    sup = supervisor()
    assert sup.state == 'holding' and sup.check(np.array([100.0, 0.0]), 0) is None


def test_a_state_beyond_the_trigger_reverts_at_once_to_the_gain_that_held():
    sup = supervisor()
    sup.on_switch(1)
    event, k = run(sup, [[1.0, 0.0], [2.0, 0.0], [4.9, 0.0], [5.1, 0.0], [8.0, 0.0]], K2, 1,
                   stamp=100)
    assert event.kind == 'revert' and k == 3 and event.steps == 4 and event.stamp == 103
    assert 'max |x_i| = 5.1 exceeds 5' in event.reason
    assert event.restored_gain == K0 and event.from_version == 1
    done = sup.reverted(event, 2)
    assert done.restored_version == 2 and sup.reverts == 1 and sup.state == 'holding'
    assert sup.check(np.array([8.0, 0.0]), 200) is None  # the restored gain is not on trial


def test_a_gain_that_lasts_its_probation_holds_and_is_the_one_restored_later():
    sup = supervisor()
    sup.on_switch(1)
    event, k = run(sup, [[0.1, 0.0]] * 30, K1, 1)
    assert event.kind == 'held' and k == 19 and sup.good[1] == 1
    assert sup.good[0].tolist() == K1
    sup.on_switch(2)
    event, _ = run(sup, [[6.0, 0.0]], K2, 2)
    assert event.kind == 'revert' and event.restored_gain == K1


def test_the_running_cost_against_the_gain_that_held():
    sup = supervisor(supervise_window=5, supervise_steps=100)
    run(sup, [[1.0, 0.0]] * 10, K0, 0)  # the reference: cost 1 per step
    sup.on_switch(1)
    event, k = run(sup, [[1.0, 0.0]] * 3 + [[2.0, 0.0]] * 10, K2, 1)
    # Costs 1, 1, 1, 4, 4 (mean 2.2: within 3x), then 1, 1, 4, 4, 4 ... until the mean of the
    # newest five exceeds 3.
    assert event.kind == 'revert' and 'mean stage cost' in event.reason
    assert event.cost_ratio > 3.0 and k == 7
    costs = [1.0] * 3 + [4.0] * 10
    assert np.mean(costs[k - 5:k]) > 3.0 >= np.mean(costs[k - 6:k - 1])


def test_a_switch_during_probation_keeps_the_gain_that_held():
    sup = supervisor()
    sup.on_switch(1)
    run(sup, [[0.1, 0.0]] * 5, K1, 1)
    sup.on_switch(2)
    event, _ = run(sup, [[9.0, 0.0]], K2, 2)
    assert event.restored_gain == K0 and event.from_version == 2


@pytest.mark.parametrize('overrides, name', [
    ({'supervise_margin': 0.0}, 'supervise_margin'),
    ({'supervise_margin': 1.5}, 'supervise_margin'),
    ({'supervise_cost_ratio': 1.0}, 'supervise_cost_ratio'),
    ({'supervise_state_bound': -1.0}, 'supervise_state_bound'),
    ({'supervise_window': 0}, 'supervise_window'),
    ({'supervise_Q': [1.0, 1.0, 1.0]}, 'supervise_Q'),
    ({'supervise_R': [-1.0]}, 'supervise_R'),
])
def test_bad_supervisor_parameters_name_the_parameter(overrides, name):
    with pytest.raises(ParameterError) as caught:
        controller_config(dict({'supervise': True}, **overrides))
    assert caught.value.name == name
