"""The yardstick search: its definition and that the search finds what it claims."""

from dc_designer.experiments.yardstick import find_yardstick, gain_cost
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np


def test_gain_cost_follows_the_definition():
    model = make_model('paper_example')
    K = np.array([[-0.1, -1.8]])
    run = simulate_closed_loop(model, K, 500, np.random.default_rng(3), trials=50)
    assert run.stable.all()
    assert gain_cost(model, K, trials=50, seed=3) == np.median(run.cost)
    # the open-loop drift .25 x2^2 with a destabilising x1 gain diverges in some trial
    assert gain_cost(model, [[0.5, 0.0]], trials=50, seed=3) == float('inf')


def test_search_beats_every_grid_point_it_saw():
    model = make_model('paper_example')
    result = find_yardstick(model, k1_range=(-0.3, 0.1), k2_range=(-2.2, -1.0),
                            grid_shape=(3, 4), grid_trials=40, trials=40, seed=5, starts=1)
    assert np.isfinite(result.cost)
    assert result.K.shape == (1, 2)
    for k1 in np.linspace(-0.3, 0.1, 3):
        for k2 in np.linspace(-2.2, -1.0, 4):
            assert result.cost <= gain_cost(model, [k1, k2], trials=40, seed=5) + 1e-12
