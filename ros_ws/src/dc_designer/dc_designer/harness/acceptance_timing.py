"""
What the acceptance test costs per redesign: measured for ``bench``.

The test (:func:`dc_designer.core.acceptance.check_gain`) simulates the incumbent, up to four
trust-region steps and, for the step it takes, a fresh validation: at most six batches of
``rollouts x horizon`` steps of the model. :func:`measure_acceptance` times one such batch
at the node's defaults (300 rollouts of 1000 steps of the paper example) and whole tests on
closed-loop data of the paper example, and reports the worst case as six batches.
"""

import time

from dc_designer.core.acceptance import (AcceptanceConfig, check_gain, fit_gain_in_force,
                                         rollout_costs)
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np

# The gain in force and a design's gain on the paper example: K0 of the live demo's
# refusals test and the best linear gain found (docs/results/relaxations.md).
INCUMBENT = np.array([[-0.1, -1.0]])
DESIGN = np.array([[-0.1026, -1.7815]])
BATCHES_AT_MOST = 6  # incumbent, four steps, the fresh validation


def _median_ms(function, repeats):
    times = []
    for _ in range(repeats):
        started = time.perf_counter()
        function()
        times.append(1e3 * (time.perf_counter() - started))
    return float(np.median(times))


def measure_acceptance(repeats, config=None):
    """
    Time the acceptance test at ``config`` (default: the node's) over ``repeats`` runs.

    Returns
    -------
    dict
        ``rollouts``, ``horizon``, ``batch_ms`` (one batch, median), ``test_ms`` (one whole
        test on 2000 closed-loop pairs, median), ``test_alpha`` and ``test_batches`` (the
        step it took, the batches it ran) and ``worst_case_ms`` (six batches).

    """
    config = AcceptanceConfig() if config is None else config
    model = make_model('paper_example')
    run = simulate_closed_loop(model, INCUMBENT, 500, np.random.default_rng(0),
                               x0=np.zeros(2), trials=4, bound=config.bound)
    X, U = run.X[:, :-1].reshape(-1, 2), run.U.reshape(-1, 1)
    K_in_force, _ = fit_gain_in_force(X, U, 50)
    x0s = X[-config.rollouts:]
    batch_ms = _median_ms(lambda: rollout_costs(model, DESIGN, x0s, config.horizon, 1,
                                                config.bound), repeats)
    outcome = check_gain(model, K_in_force, DESIGN, X, config, seed=0)
    test_ms = _median_ms(lambda: check_gain(model, K_in_force, DESIGN, X, config, seed=0),
                         repeats)
    batches = 1 + len(outcome.candidates) + (outcome.validation is not None)
    return {'rollouts': config.rollouts, 'horizon': config.horizon, 'repeats': repeats,
            'batch_ms': batch_ms, 'test_ms': test_ms, 'test_alpha': outcome.alpha,
            'test_batches': batches, 'worst_case_ms': BATCHES_AT_MOST * batch_ms}
