"""The vectorised closed-loop simulation with actuator limits."""

from dc_common.validation import input_limits
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np


def test_actuator_limits_clip_the_rollout_inputs_and_report_saturation():
    model = make_model('paper_example')
    K = np.array([[-0.1, -1.0]])
    x0 = np.array([1.0, 1.0])
    free = simulate_closed_loop(model, K, 200, np.random.default_rng(3), x0=x0, trials=4)
    unlimited = simulate_closed_loop(model, K, 200, np.random.default_rng(3), x0=x0, trials=4,
                                     limits=input_limits((), (), 1))
    np.testing.assert_array_equal(free.X, unlimited.X)  # infinite limits change nothing
    assert np.all(free.saturated == 0) and np.all(unlimited.saturated == 0)
    tight = simulate_closed_loop(model, K, 200, np.random.default_rng(3), x0=x0, trials=4,
                                 limits=input_limits([-0.2], [0.2], 1))
    assert np.nanmax(np.abs(tight.U)) <= 0.2
    assert np.all(tight.saturated > 0.1) and np.all(tight.saturated <= 1.0)
