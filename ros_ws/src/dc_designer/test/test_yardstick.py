"""The yardstick search: its definition and that the search finds what it claims."""

from dc_designer.experiments.yardstick import find_yardstick, gain_cost
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np

# Steps per trial where a property holds for any horizon (the search against its own grid,
# the same search in worker processes): a fifth of the definition's 500.
SHORT_STEPS = 100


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
                            grid_shape=(3, 4), grid_trials=40, trials=40, seed=5, starts=1,
                            steps=SHORT_STEPS)
    assert np.isfinite(result.cost)
    assert result.K.shape == (1, 2)
    for k1 in np.linspace(-0.3, 0.1, 3):
        for k2 in np.linspace(-2.2, -1.0, 4):
            assert result.cost <= gain_cost(model, [k1, k2], trials=40, steps=SHORT_STEPS,
                                            seed=5) + 1e-12


def test_multistart_search_on_a_linear_plant_finds_the_riccati_gain():
    """
    With no nonlinearity, the best fixed gain is the LQR gain (up to the trials' noise).

    200 steps per trial, 22 time constants of the LQR loop (spectral radius 0.894): over
    seeds 1 to 4 the found K is within 0.08 to 0.10 of max |K_lqr| (0.07 with 500 steps;
    the bound is 0.25) and costs 0.97 to 0.99 times the LQR gain's (the bound is 1.01).
    """
    import scipy.linalg
    from dc_designer.experiments.yardstick import find_yardstick_multistart
    A, B = np.array([[1.05, 0.1], [0.0, 0.9]]), np.array([[0.0], [0.1]])
    model = make_model('linear', A=A, B=B, Q=np.eye(2), R=np.eye(1), W=0.01 * np.eye(2),
                       V=[[1e-4]])
    P = scipy.linalg.solve_discrete_are(A, B, model.Q, model.R)
    K_lqr = -np.linalg.solve(model.R + B.T @ P @ B, B.T @ P @ A)
    # K0 = 0 diverges (A is unstable): the penalised first stage has to leave it.
    assert gain_cost(model, np.zeros((1, 2)), trials=100, steps=200, seed=4) == float('inf')
    reports = []
    result = find_yardstick_multistart(model, np.zeros((1, 2)), starts=2, start_scale=1.0,
                                       screen_trials=100, screen_evaluations=120, refine=1,
                                       refine_evaluations=120, trials=100, steps=200, seed=4,
                                       progress=lambda *report: reports.append(report))
    assert result.grid['stable_starts'] >= 1 and result.evaluations <= 2 * 121 + 120
    assert reports == [('starts', 1, 2), ('starts', 2, 2), ('refinements', 1, 1)]
    lqr_cost = gain_cost(model, K_lqr, trials=100, steps=200, seed=4)
    assert result.cost <= 1.01 * lqr_cost
    np.testing.assert_allclose(result.K, K_lqr, atol=0.25 * np.abs(K_lqr).max())


def test_the_penalised_cost_ranks_more_stable_gains_lower():
    from dc_designer.experiments.yardstick import penalised_cost, UNSTABLE_PENALTY
    model = make_model('paper_example')
    stable = penalised_cost(model, [[-0.1, -1.8]], trials=50, seed=3)
    assert stable == gain_cost(model, [[-0.1, -1.8]], trials=50, seed=3)
    diverging = penalised_cost(model, [[0.5, 0.0]], trials=50, seed=3)
    faster = penalised_cost(model, [[2.0, 0.0]], trials=50, seed=3)
    assert stable < diverging < faster <= 3 * UNSTABLE_PENALTY


def test_the_search_gives_the_same_yardstick_in_worker_processes():
    model = make_model('paper_example')
    settings = {'k1_range': (-0.3, 0.1), 'k2_range': (-2.2, -1.0), 'grid_shape': (3, 4),
                'grid_trials': 30, 'trials': 30, 'steps': SHORT_STEPS, 'seed': 5, 'starts': 2}
    here = find_yardstick(model, **settings)
    reports = []
    pool = find_yardstick(model, workers=2, progress=lambda *report: reports.append(report),
                          **settings)
    assert pool.K.tobytes() == here.K.tobytes() and pool.cost == here.cost
    assert (pool.evaluations, pool.grid) == (here.evaluations, here.grid)
    # Each stage counts its finished tasks up to its total, whatever order they finish in.
    assert reports == [('grid rows', done, 3) for done in (1, 2, 3)] + [
        ('refinements', done, 2) for done in (1, 2)]
