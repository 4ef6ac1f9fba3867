"""Tests of dc_plant.stepper: stamps, inputs, held input, divergence, parameter checks."""

import math

from dc_plant import stepper as st
from dc_plant.model.models import make_model
from dc_plant.stepper import PlantStepper
import numpy as np
import pytest


def doubling_plant(**kwargs):
    """Scalar ``x+ = 2 x + u`` without noise, from ``x0 = 1``, diverging at ``|x| >= 10``."""
    model = make_model('linear', A=[[2.0]], B=[[1.0]], W=[[0.0]])
    options = {'x0': [1.0], 'W': [[0.0]], 'divergence_bound': 10.0}
    options.update(kwargs)
    return PlantStepper(model, **options)


def test_stamps_are_exact_integer_nanoseconds():
    plant = PlantStepper(make_model('paper_example'), dt=0.1)
    assert plant.dt_ns == 100_000_000
    assert plant.stamp(0) == (0, 0)
    assert plant.stamp(3) == (0, 300_000_000)
    # k * 0.1 in floating point drifts (e.g. 3 * 0.1 = 0.30000000000000004); integers do not.
    assert plant.stamp(10 ** 7 + 3) == (10 ** 6, 300_000_000)
    for k in (0, 1, 7, 10, 123_456_789):
        assert plant.stamp_to_k(*plant.stamp(k)) == k
    assert plant.stamp_to_k(0, 50_000_000) is None  # between two steps
    assert plant.stamp_to_k(0, 1_000_000_000) is None  # nanosec out of range
    assert plant.stamp_to_k(-1, 900_000_000) is None


def test_odd_dt_round_trips():
    plant = PlantStepper(make_model('paper_example'), dt=1.0 / 3.0)
    assert plant.dt_ns == 333_333_333
    stamps = [plant.stamp(k) for k in range(10_000)]
    assert len(set(stamps)) == len(stamps)
    assert all(plant.stamp_to_k(*s) == k for k, s in enumerate(stamps))


def test_stamps_unique_and_consecutive_across_resets():
    plant = PlantStepper(make_model('paper_example'), W=np.zeros((2, 2)), x0=[0.3, -0.2])
    seen = [plant.stamp()]
    for index in range(30):
        if index % 7 == 6:
            plant.reset()
            np.testing.assert_array_equal(plant.x, [0.3, -0.2])
        else:
            assert plant.step()
        seen.append(plant.stamp())
    ks = [plant.stamp_to_k(*s) for s in seen]
    assert len(set(seen)) == len(seen)
    # Consecutive after a step, one step number skipped at each of the 4 resets.
    assert np.diff(ks).tolist() == [2 if index % 7 == 6 else 1 for index in range(30)]
    assert plant.k == 34


def test_fresh_input_applied_then_held_and_counted():
    model = make_model('paper_example')
    plant = PlantStepper(model, W=np.zeros((2, 2)), x0=[0.5, -0.4])
    u0 = np.array([0.7])
    assert plant.offer_input(u0, 0) == (True, st.TAKEN)
    x0 = plant.x.copy()
    assert plant.step() and not plant.last_used_held
    np.testing.assert_array_equal(plant.x, model.step(x0, u0))
    assert plant.late_inputs == 0
    x1 = plant.x.copy()
    assert plant.step() and plant.last_used_held  # no input for step 1: hold u0
    np.testing.assert_array_equal(plant.x, model.step(x1, u0))
    assert plant.late_inputs == 1
    np.testing.assert_array_equal(plant.held_input, u0)


def test_held_input_is_zero_at_start_and_after_reset():
    plant = doubling_plant()
    assert plant.step()
    assert plant.x[0] == 2.0 and plant.late_inputs == 1
    plant.offer_input([1.0], 1)
    plant.step()
    assert plant.x[0] == 5.0
    plant.reset()
    plant.step()
    assert plant.x[0] == 2.0  # held input back to zero


def test_applied_input_is_the_input_of_the_transition_to_the_current_state():
    plant = doubling_plant(on_divergence='reset', divergence_bound=50.0)
    assert plant.applied_input is None, 'no transition led to x0'
    u0 = 0.1 + 0.2  # an inexact double: it must come back bit for bit
    plant.offer_input([u0], 0)
    plant.step()
    assert plant.applied_input.tolist() == [u0] and not plant.last_used_held
    plant.step()  # timeout: the held u0 is applied
    assert plant.applied_input.tolist() == [u0] and plant.last_used_held
    plant.offer_input([-0.5], 2)
    plant.step()
    assert plant.applied_input.tolist() == [-0.5]
    plant.reset()
    assert plant.applied_input is None, 'no transition led to the state after a reset'
    plant.step()
    assert plant.applied_input.tolist() == [0.0]  # the held input is back to zero
    while plant.divergences == 0:
        plant.offer_input([10.0], plant.k)
        plant.step()
    assert plant.applied_input is None, 'a divergence reset publishes x0 without a transition'


def test_offer_input_reasons_and_counters():
    plant = doubling_plant(input_bound=100.0)
    plant.step()
    plant.step()
    assert plant.k == 2
    assert plant.offer_input([0.0], 1) == (False, st.LATE)
    assert plant.stale_inputs == 1 and plant.refused_inputs == 0
    assert plant.offer_input([0.0], 3) == (False, st.BAD_STAMP)
    assert plant.offer_input([0.0], None) == (False, st.BAD_STAMP)
    assert plant.offer_input([math.nan], 2) == (False, st.NON_FINITE)
    assert plant.offer_input([math.inf], 2) == (False, st.NON_FINITE)
    assert plant.offer_input([1.0, 2.0], 2) == (False, st.WRONG_SIZE)
    assert plant.offer_input([], 2) == (False, st.WRONG_SIZE)
    assert plant.offer_input(['a'], 2) == (False, st.NON_FINITE)
    assert plant.offer_input([100.5], 2) == (False, st.TOO_LARGE)
    assert plant.refused_inputs == 8
    assert not plant.has_fresh_input
    assert plant.offer_input([-1.0], 2) == (True, st.TAKEN)
    assert plant.offer_input([3.0], 2) == (False, st.DUPLICATE)
    plant.step()
    assert plant.x[0] == 2 * 4.0 - 1.0  # the first input was applied
    assert plant.refused_inputs == 8 and plant.late_inputs == 2


def test_refused_input_is_never_applied():
    plant = doubling_plant(divergence_bound=1e9)
    plant.offer_input([0.25], 0)
    plant.step()
    plant.offer_input([math.nan], 1)
    plant.step()
    assert plant.x[0] == 2 * 2.25 + 0.25  # held 0.25, not NaN
    assert plant.refused_inputs == 1 and plant.late_inputs == 1


def test_halt_on_divergence():
    plant = doubling_plant(on_divergence='halt')
    assert [plant.step() for _ in range(3)] == [True] * 3
    assert plant.x[0] == 8.0 and not plant.diverged
    assert plant.step() is False  # 16 >= 10
    assert plant.diverged and plant.halted and plant.diverged_at_step == 4
    assert plant.k == 4 and plant.max_abs_x == 16.0 and plant.divergences == 1
    assert plant.step() is False and plant.k == 4
    assert plant.offer_input([0.0], 4) == (False, st.NOT_STEPPING)
    plant.reset()
    assert plant.k == 6 and plant.x[0] == 1.0 and plant.stepping
    assert not plant.diverged and plant.diverged_at_step is None and plant.max_abs_x == 1.0
    assert plant.step() and plant.x[0] == 2.0


def test_reset_on_divergence_continues_k():
    plant = doubling_plant(on_divergence='reset')
    states = []
    for _ in range(9):
        assert plant.step()
        states.append((plant.k, plant.x[0]))
    # 16 at step 4 diverged: step 4 stays unused, x0 comes back as step 5.
    assert states == [(1, 2.0), (2, 4.0), (3, 8.0), (5, 1.0), (6, 2.0), (7, 4.0), (8, 8.0),
                      (10, 1.0), (11, 2.0)]
    assert plant.divergences == 2
    assert plant.diverged and plant.diverged_at_step == 4 and not plant.halted
    assert plant.max_abs_x == 16.0  # the diverging state stays visible


def test_non_finite_state_diverges():
    model = make_model('linear', A=[[1e308]], B=[[0.0]], W=[[0.0]])
    plant = PlantStepper(model, x0=[50.0], W=[[0.0]], divergence_bound=1e300)
    assert plant.step() is False
    assert plant.halted and math.isinf(plant.max_abs_x)


def test_a_state_past_its_limit_fails_as_a_divergence():
    # x: 1, 2, 4, 8: 8 passes the limit 5 before the bound 10.
    plant = doubling_plant(on_divergence='halt', state_limits=[5.0])
    assert [plant.step() for _ in range(2)] == [True, True]
    assert plant.failure_reason is None
    assert plant.step() is False
    assert plant.diverged and plant.halted and plant.diverged_at_step == 3
    assert plant.failure_reason == '|x_1| = 8 passed its limit 5'
    bounded = doubling_plant(on_divergence='halt', state_limits=[math.inf])
    assert [bounded.step() for _ in range(4)] == [True, True, True, False]
    assert 'divergence bound 10' in bounded.failure_reason


def test_max_steps_stops_stepping():
    plant = doubling_plant(max_steps=3, divergence_bound=1e9)
    assert [plant.step() for _ in range(5)] == [True, True, True, False, False]
    assert plant.k == 3 and plant.finished and not plant.halted and not plant.stepping


def test_singular_process_noise_and_reproducibility():
    model = make_model('linear', A=np.zeros((2, 2)), B=np.zeros((2, 1)))
    W = np.array([[1.0, 1.0], [1.0, 1.0]])  # singular: noise along (1, 1) only
    runs = []
    for seed in (5, 5, 6):
        plant = PlantStepper(model, W=W, seed=seed, divergence_bound=1e9)
        samples = []
        for _ in range(20_000):
            plant.step()
            samples.append(plant.x.copy())
        runs.append(np.array(samples))
    np.testing.assert_array_equal(runs[0], runs[1])
    assert not np.array_equal(runs[0], runs[2])
    np.testing.assert_allclose(runs[0][:, 0], runs[0][:, 1], atol=1e-12)
    np.testing.assert_allclose(np.cov(runs[0].T), W, atol=0.05)


def test_actuator_limits_clip_the_applied_input_and_count_it():
    model = make_model('linear', A=[[0.9, 0.0], [0.0, 0.9]], B=[[0.0], [1.0]],
                       W=[[0.0, 0.0], [0.0, 0.0]])
    stepper = PlantStepper(model, u_min=[-0.5], u_max=[0.25])
    for u, applied in (([0.1], [0.1]), ([2.0], [0.25]), ([-3.0], [-0.5])):
        stepper.offer_input(np.array(u), stepper.k)
        x = stepper.x.copy()
        assert stepper.step()
        np.testing.assert_array_equal(stepper.applied_input, applied)
        np.testing.assert_allclose(stepper.x, model.step(x, np.array(applied), None))
    assert stepper.saturated_steps == 2
    # The held input after a timeout is the applied (clipped) one.
    assert stepper.step() and np.array_equal(stepper.applied_input, [-0.5])
    with pytest.raises(ValueError, match='u_max: expected every entry above u_min'):
        PlantStepper(model, u_min=[1.0], u_max=[0.0])
    with pytest.raises(ValueError, match='u_min: expected 1 values'):
        PlantStepper(model, u_min=[1.0, 2.0])


def test_operating_point_offsets_the_published_state_and_the_input():
    from dc_plant.model.models import make_model
    from dc_plant.stepper import PlantStepper
    model = make_model('linear', A=[[0.5, 0.0], [0.0, 0.5]], B=[[1.0], [0.0]],
                       W=np.zeros((2, 2)))
    stepper = PlantStepper(model, x0=[0.0, 0.0], W=np.zeros((2, 2)), x_eq=[2.0, -1.0],
                           u_eq=[0.5])
    assert stepper.published_state.tolist() == [2.0, -1.0]
    assert stepper.held_input.tolist() == [0.5]  # holding the operating point
    assert stepper.offer_input([1.5], 0)[0]
    assert stepper.step()
    # xi+ = A xi + B (u - u_eq) = (1, 0); published x_eq + xi; applied the u sent.
    assert stepper.x.tolist() == [1.0, 0.0]
    assert stepper.published_state.tolist() == [3.0, -1.0]
    assert stepper.applied_input.tolist() == [1.5]
    assert stepper.step()  # no fresh input: the held one (1.5)
    assert stepper.x.tolist() == [1.5, 0.0]
