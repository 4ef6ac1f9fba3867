"""The ``fixedpoint`` relaxation: design and data region iterated on the model."""

from datasets import paper_protocol_data, small_region_data
from dc_designer.core.full_design import design_from_data, DesignConfig
from dc_designer.experiments import protocol as experiment
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest
from scipy.stats import beta


@pytest.fixture(scope='module')
def paper_design():
    model = make_model('paper_example')
    X, U = paper_protocol_data()
    config = DesignConfig(formulation='robust', relax='fixedpoint', seed=3)
    return model, X, U, config, design_from_data(X, U, model, config)


def test_strict_feasible_data_give_the_strict_gain():
    model = make_model('paper_example')
    X, U = small_region_data()
    strict = design_from_data(X, U, model, DesignConfig(formulation='dc'))
    relaxed = design_from_data(X, U, model, DesignConfig(formulation='dc', relax='fixedpoint'))
    assert strict.has_gain and relaxed.has_gain
    np.testing.assert_array_equal(relaxed.K, strict.K)
    assert relaxed.full_hull_certified and relaxed.discarded == 0
    assert relaxed.max_violation == 0.0 and not relaxed.relaxation_report.ran
    assert relaxed.to_json_dict()['details'] == {'strict_status': 'optimal'}
    assert relaxed.to_json_dict()['relaxation'] == 'fixedpoint'


def test_infeasible_data_give_a_validated_gain_never_certified(paper_design):
    model, X, U, config, result = paper_design
    assert result.has_gain and np.all(np.isfinite(result.K))
    assert not result.certified and not result.full_hull_certified
    payload = result.to_json_dict()
    assert payload['relaxation'] == 'fixedpoint'
    assert payload['details']['strict_status'] == 'infeasible'
    report = payload['details']['fixedpoint']
    accepted = [record for record in report['rounds'] if record['accepted']]
    assert len(accepted) == report['rounds_accepted'] >= 1
    assert accepted[-1]['K'] == result.K.tolist()
    # n_samples counts the recorded pairs; the coverage's samples are the gain's own.
    assert result.n_samples == len(X) == 500
    # The validation: fresh rollouts of the model from x0 = 0, drawn after the rounds.
    validation = payload['validation']
    assert validation['rollouts'] == 300 and validation['horizon'] == 1000
    assert validation['starts'].startswith('x0 = ') and 'paper_example' in validation['model']
    run = simulate_closed_loop(model, result.K, 1000, np.random.default_rng(7),
                               x0=np.zeros(2), trials=300, bound=100.0)
    # An independent draw agrees with it to within what 300 rollouts can tell apart.
    assert abs(int(np.sum(~run.stable)) - validation['diverged']) <= 10
    # The bound is the one-sided 95 % Clopper-Pearson bound of what diverged, and the gain
    # carries the validation as its basis exactly when that bound is within max_divergence.
    diverged = validation['diverged']
    upper = 1.0 if diverged == 300 else float(beta.ppf(0.95, diverged + 1, 300 - diverged))
    assert validation['divergence_upper'] == pytest.approx(upper)
    assert result.basis == ('validation' if upper <= config.max_divergence else 'none')
    # No coverage is shown unless it reaches half of the closed-loop samples.
    scope = payload['lyapunov_scope']
    assert scope is None or (scope['data'] == 'closed_loop_model_samples'
                             and scope['fraction'] >= 0.5)


def test_the_gain_is_stable_on_the_true_plant_from_the_protocols_start(paper_design):
    # The protocol's own test, on fresh noise: 200 closed loops of 500 steps from x0 = 0.
    model, _, _, _, result = paper_design
    run = simulate_closed_loop(model, result.K, 500, np.random.default_rng(2024),
                               x0=np.zeros(2), trials=200, bound=100.0)
    assert np.all(run.stable)


def test_reproducible_from_its_seed(paper_design):
    model, X, U, config, result = paper_design
    again = design_from_data(X, U, model, config)
    np.testing.assert_array_equal(again.K, result.K)
    assert again.relaxation_report.fixedpoint['seed'] == config.seed == 3


@pytest.mark.parametrize('fields, message', [({'seed': -1}, 'seed'),
                                             ({'seed': 1.5}, 'seed'),
                                             ({'fixedpoint_rounds': 0}, 'fixedpoint_rounds'),
                                             ({'fixedpoint_rounds': True},
                                              'fixedpoint_rounds')])
def test_config_errors_name_the_field(fields, message):
    with pytest.raises(ValueError, match=message):
        DesignConfig(relax='fixedpoint', **fields)


def test_a_refused_first_round_redesigns_from_the_closed_loop_of_the_gain_in_force():
    # Trial 60 of reproduce's protocol (seed 0): the DC soft gain of the open-loop grid is
    # refused in round 0 against the fitted gain in force (about 0); the next round designs
    # from fresh closed loops of that gain and the procedure still ends with a gain that is
    # stable on the true plant. Found in the 1000-trial run (it had no design before).
    model = make_model('paper_example')
    X, U = experiment.sample_grid(model, 0, 60)
    result = design_from_data(X, U, model, experiment.project_config(
        'fixedpoint', 'dc', 10.0, experiment.design_seed(0, 60)))
    rounds = result.relaxation_report.fixedpoint['rounds']
    assert not rounds[0]['accepted'] and 'fresh_data' in rounds[0]
    assert result.has_gain
    run = simulate_closed_loop(model, result.K, 500, np.random.default_rng(7),
                               x0=np.zeros(2), trials=200, bound=100.0)
    assert np.all(run.stable)
