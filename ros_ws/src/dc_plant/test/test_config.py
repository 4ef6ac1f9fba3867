"""The plant node's parameters (:mod:`dc_plant.config`): defaults, checks, run-time changes."""

import math

from dc_common.parameters import ParameterError
from dc_plant.config import (check_runtime_parameter, plant_config, PLANT_PARAMETERS,
                             RUNTIME_PARAMETERS)
from dc_plant.stepper import PlantStepper
import numpy as np
import pytest


def test_default_configuration_and_model():
    config = plant_config({})
    assert config.model == 'paper_example' and config.mode == 'lockstep'
    assert config.dt == 0.1 and config.divergence_bound == 100.0
    assert config.on_divergence == 'halt' and config.wait_for_designer is True
    assert config.input_timeout_s == 1.0 and config.rate_hz == 100.0
    np.testing.assert_array_equal(config.x0, [0.0, 0.0])
    np.testing.assert_array_equal(config.W, np.diag([0.2, 0.1]))
    plant = PlantStepper.from_config(config)
    assert (plant.n_x, plant.n_u) == (2, 1) and plant.input_bound == 1e6


def test_linear_configuration_accepts_integers_and_diagonal_w():
    config = plant_config({
        'model': 'linear', 'linear.A': [1, 0, 0, 1], 'linear.B': [1, 0, 0, 1, 1, 1],
        'x0': [1, 2], 'W': [0.5, 0], 'seed': 3, 'dt': 1, 'max_steps': 7})
    plant = PlantStepper.from_config(config)
    assert (plant.n_x, plant.n_u) == (2, 3)
    np.testing.assert_array_equal(plant.model.B, [[1, 0, 0], [1, 1, 1]])
    np.testing.assert_array_equal(plant.W, np.diag([0.5, 0.0]))
    assert plant.dt_ns == 10 ** 9 and plant.max_steps == 7
    default_w = plant_config({'model': 'linear', 'linear.A': [0.5], 'linear.B': [1.0]}).W
    np.testing.assert_array_equal(default_w, [[0.01]])


@pytest.mark.parametrize('values, parameter, words', [
    ({'model': 'pendulum'}, 'model', 'paper_example'),
    ({'model': 'linear'}, 'linear.A', 'n_x*n_x'),
    ({'model': 'linear', 'linear.A': [1, 2, 3]}, 'linear.A', 'n_x*n_x'),
    ({'model': 'linear', 'linear.A': [1.0]}, 'linear.B', 'n_x*n_u'),
    ({'model': 'linear', 'linear.A': [1, 0, 0, 1], 'linear.B': [1, 2, 3]}, 'linear.B', 'n_x'),
    ({'model': 'linear', 'linear.A': [math.nan], 'linear.B': [1.0]}, 'linear.A', 'finite'),
    ({'linear.A': [1.0]}, 'linear.A', "only used with model 'linear'"),
    ({'x0': [1.0]}, 'x0', '2 values'),
    ({'x0': 'zero'}, 'x0', 'array of numbers'),
    ({'x0': [200.0, 0.0]}, 'x0', 'divergence_bound'),
    ({'W': [1.0, 0.0, 0.0, -1.0]}, 'W', 'positive semidefinite'),
    ({'W': [1.0, 2.0, 0.0, 1.0]}, 'W', 'symmetric'),
    ({'W': [1.0, 2.0, 3.0]}, 'W', 'diagonal'),
    ({'seed': -1}, 'seed', 'integer >= 0'),
    ({'seed': 1.5}, 'seed', 'integer >= 0'),
    ({'dt': 0.0}, 'dt', 'positive'),
    ({'dt': 1e-12}, 'dt', '1e-9'),
    ({'dt': 'fast'}, 'dt', 'positive'),
    ({'mode': 'async'}, 'mode', 'lockstep'),
    ({'rate_hz': -5.0}, 'rate_hz', 'Hz'),
    ({'rate_hz': math.inf}, 'rate_hz', 'Hz'),
    ({'input_timeout_s': 0}, 'input_timeout_s', 'seconds'),
    ({'divergence_bound': math.nan}, 'divergence_bound', 'finite'),
    ({'on_divergence': 'explode'}, 'on_divergence', 'halt'),
    ({'wait_for_designer': 'yes'}, 'wait_for_designer', 'true or false'),
    ({'input_bound': 0.0}, 'input_bound', 'positive'),
    ({'max_steps': -3}, 'max_steps', 'integer >= 0'),
    ({'max_steps': True}, 'max_steps', 'integer >= 0'),
    ({'speed': 3}, 'speed', 'unknown'),
])
def test_bad_parameters_are_named(values, parameter, words):
    with pytest.raises(ParameterError) as caught:
        plant_config(values)
    assert caught.value.name == parameter
    assert str(caught.value).startswith(parameter + ': ')
    assert words in str(caught.value)


def test_runtime_parameters():
    assert check_runtime_parameter('rate_hz', 250) == 250.0
    assert check_runtime_parameter('input_timeout_s', 0.05) == 0.05
    with pytest.raises(ParameterError, match='rate_hz'):
        check_runtime_parameter('rate_hz', 0.0)
    with pytest.raises(ParameterError, match='dt: fixed at start-up'):
        check_runtime_parameter('dt', 0.2)
    config = plant_config({})
    assert config.with_runtime('rate_hz', 300).rate_hz == 300.0 and config.rate_hz == 100.0


def test_only_the_rates_and_max_steps_may_change_at_run_time():
    assert RUNTIME_PARAMETERS == ('rate_hz', 'input_timeout_s', 'max_steps')
    assert all(spec.read_only for spec in PLANT_PARAMETERS if spec.name not in
               RUNTIME_PARAMETERS)
