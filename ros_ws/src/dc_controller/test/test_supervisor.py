"""The supervisor's probation rules, without ROS: state trigger, running cost, held gains."""

from dataclasses import replace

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


def test_state_limits_keep_each_state_within_margin_times_its_limit():
    # Bound 10, x2 limited to 2: margin 0.5 reverts at |x2| > 1 (a size of 5 in units of the
    # bound), while x1 keeps the bound's trigger 5.
    sup = supervisor(supervise_state_limits=[float('inf'), 2.0])
    assert sup.config.size([4.0, 0.5]) == 4.0 and sup.config.size([0.0, 1.5]) == 7.5
    sup.on_switch(1)
    event, k = run(sup, [[4.0, 0.0], [4.9, 0.9], [0.0, 1.1]], K2, 1)
    assert event.kind == 'revert' and k == 2
    assert 'supervise_state_bound / min(supervise_state_bound, limit_i) = 5.5 exceeds 5' \
        in event.reason
    with pytest.raises(ParameterError, match=r'^supervise_state_limits: expected 2 positive'):
        supervisor(supervise_state_limits=[1.0])


def test_a_model_class_brings_its_state_limits(tmp_path, monkeypatch):
    (tmp_path / 'limited_model.py').write_text(LIMITED_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    values = {'supervise': True, 'supervise_model': 'limited_model:Limited'}
    config = controller_config(values).supervisor
    np.testing.assert_array_equal(config.state_limits, [0.5, np.inf])
    given = controller_config(dict(values, supervise_state_limits=[1.0, 1.0])).supervisor
    np.testing.assert_array_equal(given.state_limits, [1.0, 1.0])


LIMITED_MODULE = """
import math
import numpy as np


class Limited:
    state_limits = [0.5, math.inf]

    def drift(self, x, u):
        return 0.5 * np.asarray(x, dtype=float)
"""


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


# -- the prediction rule (supervise_model) ----------------------------------------------------

PAPER_K0 = [[-0.1, -1.0]]
BAD_PAPER_GAINS = ([[0.0, 3.0]], [[2.0, 2.0]], [[0.5, 1.5]])


def paper_step(x, u):
    """Step the paper's example, noise-free (written out: this package never imports dc_plant)."""
    return np.array([0.98 * x[0] + 0.1 * x[1] + 0.25 * x[1] ** 2,
                     0.95 * x[1] + (0.1 + 0.25 * np.tanh(x[0])) * u[0]])


def halves_step(x, u):
    """``x+ = 0.5 x + [0, u]``: the zero gain halves the state, ``[0, 1.5]`` doubles x2."""
    return np.array([0.5 * x[0], 0.5 * x[1] + u[0]])


def predicting(model, held=K0, input_limits=None, **overrides):
    values = {'supervise': True, 'supervise_state_bound': 10.0, 'supervise_margin': 0.5,
              'supervise_window': 5, 'supervise_steps': 20}
    values.update(overrides)
    config = controller_config(values).supervisor
    return Supervisor(replace(config, model=model, model_name='test'), held,
                      input_limits=input_limits)


def closed_loop(sup, x0, gain, steps, plant=None):
    """Run ``x+ = plant(x, K x)`` (default: the model) with the supervisor; states, events."""
    plant = plant or sup.config.model
    sup.on_switch(1, gain)
    in_force, x, states, events = np.array(gain, dtype=float), np.array(x0, dtype=float), [], []
    for k in range(steps):
        states.append(x)
        event = sup.check(x, k)
        if event is not None:
            events.append(sup.reverted(event, 2))
            in_force = np.array(event.restored_gain)
        u = in_force @ x
        held = sup.record(x, u, in_force, 1, k)
        if held is not None:
            events.append(held)
        x = plant(x, u)
    return np.array(states), events


def test_the_prediction_reverts_one_step_before_the_state_would_pass_the_trigger():
    # From x2 = 1 under [0, 1.5]: 1, 2, 4; the new gain's step from 4 would give 8 > 5.
    sup = predicting(halves_step)
    states, events = closed_loop(sup, [0.0, 1.0], [[0.0, 1.5]], 10)
    (event,) = events
    assert event.kind == 'revert' and event.steps == 3 and event.stamp == 2
    assert event.predicted_max_abs_x == 8.0 and '1 step(s) ahead' in event.reason
    restored = [4.0 * 0.5 ** j for j in range(1, 8)]
    np.testing.assert_allclose(states[:, 1], [1.0, 2.0, 4.0] + restored)
    # The state rule alone reverts only at 8, past the trigger.
    alone, events = closed_loop(supervisor(), [0.0, 1.0], [[0.0, 1.5]], 10, halves_step)
    assert events[0].steps == 4 and alone.max() == 8.0


def test_the_horizon_rolls_the_held_gain_out():
    # The held (zero) gain lets x1 grow by 1.2 per step: 1.2 ** 11 > 5 > 1.2.
    def growing(x, u):
        return np.array([1.2 * x[0], 0.5 * x[1] + u[0]])

    short = predicting(growing, supervise_horizon=0)
    short.on_switch(1, [[0.0, 0.0]])
    assert short.prediction(np.array([1.0, 0.0])) == (1.2, 1, 1.2, None)
    assert short.check(np.array([1.0, 0.0]), 0) is None
    long = predicting(growing, supervise_horizon=10)
    long.on_switch(1, [[0.0, 0.0]])
    event = long.check(np.array([1.0, 0.0]), 0)
    assert event.kind == 'revert'
    assert np.isclose(event.predicted_max_abs_x, 1.2 ** 9) and '9 step(s) ahead' in event.reason


def test_the_prediction_clips_the_inputs_to_the_limits():
    # |u| <= 0.1: x2+ = 0.5 x2 + u stays below 0.2 from x2 = 0.1, whatever the gain.
    sup = predicting(halves_step, input_limits=(np.array([-0.1]), np.array([0.1])))
    sup.on_switch(1, [[0.0, 100.0]])
    assert sup.check(np.array([0.0, 0.1]), 0) is None
    unclipped = predicting(halves_step)
    unclipped.on_switch(1, [[0.0, 100.0]])
    assert unclipped.check(np.array([0.0, 0.1]), 0).predicted_max_abs_x == 10.05


def test_a_failing_model_reverts_and_a_probation_needs_the_gain():
    def broken(x, u):
        raise RuntimeError('no model here')

    sup = predicting(broken)
    with pytest.raises(ValueError, match='gain'):
        sup.on_switch(1)
    sup.on_switch(1, [[0.0, 1.0]])
    event = sup.check(np.array([0.1, 0.1]), 0)
    assert event.kind == 'revert' and 'RuntimeError: no model here' in event.reason


@pytest.mark.parametrize('bad', BAD_PAPER_GAINS)
@pytest.mark.parametrize('x0', [[2.9, -0.6], [4.2, -0.7], [-1.0, 1.0], [0.5, 0.5]])
def test_on_the_paper_example_the_prediction_keeps_the_bound(bad, x0):
    # Noise-free with the exact model: the states stay within the trigger (50) from the switch
    # on, the revert comes, and the held K0 brings the state back.
    sup = predicting(paper_step, held=PAPER_K0, supervise_state_bound=100.0,
                     supervise_steps=1000)
    states, events = closed_loop(sup, x0, bad, 400)
    assert [e.kind for e in events] == ['revert'] and events[0].restored_gain == PAPER_K0
    assert np.abs(states).max() <= 50.0
    assert np.abs(states[-1]).max() < 1e-2 * np.abs(states).max()


def test_on_the_paper_example_the_state_rule_alone_lets_the_state_pass_the_bound():
    # The filed defect: K = [0, 3] after K0, no model: the 0.25 x2^2 term carries the state
    # from below the trigger (50) past the bound (100) in one step.
    config = controller_config({'supervise': True}).supervisor
    assert (config.state_bound, config.margin, config.model) == (100.0, 0.5, None)
    states, events = closed_loop(Supervisor(config, PAPER_K0), [2.9, -0.6], [[0.0, 3.0]], 8,
                                 paper_step)
    crossing = np.argmax(np.abs(states).max(axis=1) > 50.0)
    assert np.abs(states[crossing - 1]).max() <= 50.0 and np.abs(states[crossing]).max() > 100.0


def test_a_good_gain_on_the_paper_example_holds_under_the_prediction():
    sup = predicting(paper_step, held=PAPER_K0, supervise_state_bound=100.0,
                     supervise_steps=200)
    states, events = closed_loop(sup, [2.0, -0.5], [[-0.1, -2.0]], 300)
    assert [e.kind for e in events] == ['held']


STEP_MODULE = """
import numpy as np


class Doubling:
    def drift(self, x, u):
        return 2.0 * np.asarray(x) + np.sum(u)


def wrong_size(x, u):
    return np.zeros(3)
"""


@pytest.mark.parametrize('name, expected', [
    ('operator', "expected 'package.module:name'"),
    ('no_such_module_here:f', 'cannot import module'),
    ('operator:no_such_attribute', 'has no attribute'),
    ('math:pi', 'expected a callable'),
    ('supervisor_step_module:wrong_size', 'expected f(0, 0) to be 2 finite values'),
])
def test_a_bad_model_name_is_refused_naming_supervise_model(name, expected, tmp_path,
                                                            monkeypatch):
    (tmp_path / 'supervisor_step_module.py').write_text(STEP_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    with pytest.raises(ParameterError) as caught:
        controller_config({'supervise': True, 'supervise_model': name})
    assert caught.value.name == 'supervise_model' and expected in str(caught.value)


def test_a_model_is_a_callable_or_a_class_with_drift(tmp_path, monkeypatch):
    (tmp_path / 'supervisor_step_module.py').write_text(STEP_MODULE)
    monkeypatch.syspath_prepend(str(tmp_path))
    added = controller_config({'supervise_model': 'operator:add'}).supervisor
    np.testing.assert_array_equal(added.model(np.array([1.0, 2.0]), np.array([3.0])),
                                  [4.0, 5.0])
    doubling = controller_config({'supervise_model': 'supervisor_step_module:Doubling',
                                  'supervise_horizon': 7}).supervisor
    np.testing.assert_array_equal(doubling.model(np.array([1.0, 2.0]), np.array([3.0])),
                                  [5.0, 7.0])
    assert doubling.horizon == 7 and doubling.model_name == 'supervisor_step_module:Doubling'
    assert controller_config({}).supervisor.model is None
