"""Tests of the simulated trust-region acceptance test (``dc_designer.core.acceptance``)."""

from dc_designer.core.acceptance import (AcceptanceConfig, check_gain, fit_gain_in_force,
                                         rollout_costs, validate_gain)
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest
import scipy.linalg

A = [[1.02, 0.1], [0.0, 0.95]]
B = [[0.0], [0.5]]
K_POOR = np.array([[-0.2, -0.5]])  # stabilising, spectral radius about 0.92
K_UNSTABLE = np.array([[0.5, 1.0]])  # spectral radius above 1
SMALL = AcceptanceConfig(rollouts=16, horizon=300, starts=200)


def linear_model():
    return make_model('linear', A=A, B=B, W=[[0.02, 0.0], [0.0, 0.02]])


def lqr_gain(model):
    """Return the discrete LQR gain ``u = K x`` from scipy's Riccati solver (independent)."""
    P = scipy.linalg.solve_discrete_are(model.A, model.B, model.Q, model.R)
    return -np.linalg.solve(model.R + model.B.T @ P @ model.B, model.B.T @ P @ model.A)


def recorded_states(model, K, steps=400, seed=0):
    run = simulate_closed_loop(model, K, steps, np.random.default_rng(seed))
    return run.X[0, :-1], run.U[0]


def spectral_radius(model, K):
    return max(abs(np.linalg.eigvals(model.A + model.B @ K)))


def test_better_gain_is_accepted_whole():
    model = linear_model()
    states, _ = recorded_states(model, K_POOR)
    K_lqr = lqr_gain(model)
    result = check_gain(model, K_POOR, K_lqr, states, SMALL, seed=1)
    assert result.accepted and result.alpha == 1.0, result.reason
    np.testing.assert_allclose(result.K, K_lqr)
    assert result.candidates[0].median_cost < result.incumbent_median_cost
    assert result.candidates[0].diverged == 0
    assert 2 * result.candidates[0].wins > SMALL.rollouts


def test_unstable_design_is_never_accepted_as_is():
    model = linear_model()
    states, _ = recorded_states(model, K_POOR)
    config = AcceptanceConfig(rollouts=16, horizon=2000, starts=200)
    result = check_gain(model, K_POOR, K_UNSTABLE, states, config, seed=2)
    # The design and the two steps nearest it are unstable: every rollout diverges.
    assert [c.alpha for c in result.candidates] == [1.0, 0.5, 0.25, 0.125]
    assert [c.diverged for c in result.candidates[:3]] == [config.rollouts] * 3
    assert [spectral_radius(model, K_POOR + a * (K_UNSTABLE - K_POOR)) > 1.0
            for a in (1.0, 0.5, 0.25)] == [True] * 3
    # The shortest step is stable but costs more than the gain in force: refused too.
    assert result.candidates[3].diverged == 0
    assert result.candidates[3].median_cost > result.incumbent_median_cost
    assert not result.accepted and result.K is None and 'no step' in result.reason


def test_a_short_step_is_taken_when_the_whole_one_costs_more():
    model = linear_model()
    states, _ = recorded_states(model, K_POOR)
    K_far = K_POOR + 6.0 * (lqr_gain(model) - K_POOR)  # the LQR gain is half-way
    result = check_gain(model, K_POOR, K_far, states,
                        AcceptanceConfig(rollouts=16, horizon=2000, starts=200), seed=2)
    assert result.accepted and result.alpha == 0.5, result.reason
    assert result.candidates[0].median_cost > result.incumbent_median_cost
    np.testing.assert_allclose(result.K, K_POOR + 0.5 * (K_far - K_POOR))
    assert result.candidates[-1].diverged == 0


def test_a_worse_design_is_refused_and_the_gain_stays():
    # From the optimal gain every step towards a design far from it costs more.
    model = linear_model()
    K_lqr = lqr_gain(model)
    states, _ = recorded_states(model, K_lqr)
    result = check_gain(model, K_lqr, K_lqr + [[2.0, 2.0]], states, SMALL, seed=3)
    assert not result.accepted and result.K is None and result.alpha is None
    assert len(result.candidates) == len(SMALL.alphas)
    assert 'no step' in result.reason


def test_common_random_numbers_and_reproducibility():
    model = linear_model()
    states, _ = recorded_states(model, K_POOR)
    x0s = states[:8]
    stable_a, cost_a, _ = rollout_costs(model, K_POOR, x0s, 200, seed=5, bound=100.0)
    stable_b, cost_b, _ = rollout_costs(model, K_POOR, x0s, 200, seed=5, bound=100.0)
    np.testing.assert_array_equal(cost_a, cost_b)
    assert stable_a.all() and stable_b.all()
    first = check_gain(model, K_POOR, lqr_gain(model), states, SMALL, seed=9).to_json_dict()
    second = check_gain(model, K_POOR, lqr_gain(model), states, SMALL, seed=9).to_json_dict()
    first.pop('elapsed_s')
    second.pop('elapsed_s')
    assert first == second


def test_the_accepted_gain_is_validated_on_fresh_rollouts():
    # The step is chosen by the comparison rollouts; its bound comes from rollouts drawn
    # after the choice, on a seed stream of their own.
    model = linear_model()
    states, _ = recorded_states(model, K_POOR)
    config = AcceptanceConfig(rollouts=40, horizon=300, starts=200)
    result = check_gain(model, K_POOR, lqr_gain(model), states, config, seed=3)
    assert result.accepted
    validation = result.validation
    assert validation.rollouts == 40 and validation.horizon == 300
    assert validation.diverged == 0
    assert validation.divergence_upper == pytest.approx(1.0 - 0.05 ** (1.0 / 40), rel=1e-9)
    assert validation == validate_gain(model, result.K, states, config, seed=3)
    assert 'linear' in validation.model and 'recorded' in validation.starts
    assert 'fresh validated: 0 of 40 rollouts' in result.reason
    # An unstable gain's validation: every rollout diverges, the bound is 1.
    unstable = validate_gain(model, K_UNSTABLE, states, config, seed=3)
    assert unstable.diverged == 40 and unstable.divergence_upper == 1.0
    assert not unstable.passes(0.02)


def test_a_refused_step_carries_no_validation():
    model = linear_model()
    states, _ = recorded_states(model, K_POOR)
    result = check_gain(model, K_POOR, K_UNSTABLE, states, SMALL, seed=1)
    assert not result.accepted and result.validation is None
    assert result.to_json_dict()['validation'] is None


def test_fit_gain_in_force_recovers_the_gain():
    model = linear_model()
    X, U = recorded_states(model, K_POOR, steps=2000, seed=4)
    K, residual_std = fit_gain_in_force(X, U, 50)
    np.testing.assert_allclose(K, K_POOR, atol=0.03)
    np.testing.assert_allclose(residual_std, np.sqrt(np.diag(model.V)), rtol=0.1)
    with pytest.raises(ValueError, match='only 10 pairs under the gain in force'):
        fit_gain_in_force(X[:10], U[:10], 50)
    with pytest.raises(ValueError, match='rank 1'):
        fit_gain_in_force(np.ones((60, 2)), np.ones((60, 1)), 50)


@pytest.mark.parametrize('fields, message', [
    ({'rollouts': 0}, 'rollouts: expected an integer >= 1'),
    ({'horizon': 2.5}, 'horizon: expected an integer >= 1'),
    ({'alphas': (1.0, 0.0)}, r'alphas: expected steps in \(0, 1\]'),
    ({'bound': float('inf')}, 'bound: expected a positive finite number'),
])
def test_config_errors_name_the_field(fields, message):
    with pytest.raises(ValueError, match=message):
        AcceptanceConfig(**fields)


def test_bad_input_is_refused_with_a_clear_error():
    model = linear_model()
    with pytest.raises(ValueError, match='states: expected shape'):
        check_gain(model, K_POOR, K_POOR, np.zeros((5, 3)), SMALL, seed=0)
    with pytest.raises(ValueError, match='expected finite gains'):
        check_gain(model, K_POOR, [[np.nan, 0.0]], np.zeros((5, 2)), SMALL, seed=0)


def test_fewer_divergences_rule_only_matters_for_an_unstable_incumbent():
    # Incumbent unstable (diverges in every rollout): a stabilising design is a step up by
    # the lexicographic rule, and by the plain rule too when none of its rollouts diverge.
    model = linear_model()
    states, _ = recorded_states(model, K_POOR)
    config = AcceptanceConfig(rollouts=16, horizon=2000, starts=200)
    plain = check_gain(model, K_UNSTABLE, K_POOR, states, config, seed=4)
    lexicographic = check_gain(model, K_UNSTABLE, K_POOR, states, config, seed=4,
                               rule='fewer_divergences')
    assert plain.incumbent_diverged == config.rollouts
    assert lexicographic.accepted and lexicographic.alpha == 1.0
    assert plain.accepted and plain.alpha == 1.0
    # A design that itself diverges in some rollouts passes only the lexicographic rule.
    K_marginal = np.array([[-0.019, 0.0]])  # spectral radius 1.0016: diverges in 10 of 16
    plain = check_gain(model, K_UNSTABLE, K_marginal, states, config, seed=4)
    lexicographic = check_gain(model, K_UNSTABLE, K_marginal, states, config, seed=4,
                               rule='fewer_divergences')
    first = lexicographic.candidates[0]
    assert 0 < first.diverged < config.rollouts, 'test premise: some rollouts diverge'
    assert not plain.accepted
    assert lexicographic.accepted and lexicographic.alpha == 1.0
    assert 'diverged' in lexicographic.reason
    # With a divergence-free incumbent the flag changes nothing.
    outcomes = []
    for flag in ('improve', 'fewer_divergences'):
        record = check_gain(model, K_POOR, K_UNSTABLE, states, config, seed=2,
                            rule=flag).to_json_dict()
        outcomes.append({key: value for key, value in record.items()
                         if key not in ('elapsed_s', 'reason')})
    assert outcomes[0]['incumbent_diverged'] == 0
    assert outcomes[0] == outcomes[1]


def test_actuator_limits_reach_every_rollout_and_a_saturating_gain_is_reported():
    model = make_model('paper_example')
    states = np.tile([1.0, 1.0], (10, 1))
    free = validate_gain(model, [[-0.1, -1.0]], states, AcceptanceConfig(rollouts=20,
                                                                         horizon=200), 3)
    assert free.saturated is None and 'saturates' not in free.sentence()
    tight = validate_gain(model, [[-0.1, -1.0]], states,
                          AcceptanceConfig(rollouts=20, horizon=200, u_min=[-0.2],
                                           u_max=[0.2]), 3)
    assert tight.saturated > 0.1 and tight.to_json_dict()['saturates_often'] is True
    assert 'the gain saturates often: an input at its limit on' in tight.sentence()
    assert 'inputs clipped to [u_min, u_max]' in tight.model
    wide = validate_gain(model, [[-0.1, -1.0]], states,
                         AcceptanceConfig(rollouts=20, horizon=200, u_min=[-50.0],
                                          u_max=[50.0]), 3)
    assert wide.saturated == 0.0 and wide.diverged == free.diverged
    with pytest.raises(ValueError, match='u_min: expected 1 values'):
        validate_gain(model, [[-0.1, -1.0]], states,
                      AcceptanceConfig(u_min=[-1.0, -1.0]), 3)


def test_the_validation_counts_a_fallen_pole_as_a_failure():
    # The cart-pole under K = 0 stays far below the divergence bound, but its pole passes
    # the model's limit: every rollout failed, and the record says by which set.
    cartpole = make_model('mujoco_cartpole')
    config = AcceptanceConfig(rollouts=10, horizon=150, starts=1)
    validation = validate_gain(cartpole, np.zeros((1, 4)), np.zeros((1, 4)), config, seed=0)
    assert validation.diverged == 10
    assert 'failure |x|_inf >= 100 or |x_i| > [1, 0.5, inf, inf]' in validation.model
    paper = validate_gain(make_model('paper_example'), [[-0.1, -1.0]], np.zeros((1, 2)),
                          AcceptanceConfig(rollouts=10, horizon=50, starts=1), seed=0)
    assert 'failure' not in paper.model
