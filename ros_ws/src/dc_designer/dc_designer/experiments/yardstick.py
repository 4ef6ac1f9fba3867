"""
The yardstick: the best fixed linear gain found by a documented direct search.

Definition (``docs/numerics.md``, one for every study): over ``trials`` (1000) closed loops
of ``steps`` (500) steps of the true plant from ``x0 = 0`` with W and V noise, a trial's
cost is its mean of ``x'Qx + u'Ru``; a gain's cost is the median over the trials, counted
only when the gain is stable in every trial (else ``inf``); the yardstick is the lowest
such cost the search finds.

Search: a coarse grid over ``K`` evaluated on ``grid_trials`` trials, then Nelder-Mead
from the best few grid points on the full ``trials``; every evaluation uses the same noise
(common random numbers: one seed), so costs of different gains are compared on equal
terms and the search is deterministic.
"""

from dataclasses import dataclass, field
import time

from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
from scipy.optimize import minimize


@dataclass
class Yardstick:
    """Result of :func:`find_yardstick`."""

    K: np.ndarray
    cost: float
    trials: int
    steps: int
    seed: int
    evaluations: int
    elapsed_s: float
    grid: dict = field(default_factory=dict)

    def to_json_dict(self):
        """Return a JSON-serialisable summary."""
        return {'K': self.K.tolist(), 'cost': self.cost, 'trials': self.trials,
                'steps': self.steps, 'seed': self.seed, 'evaluations': self.evaluations,
                'elapsed_s': self.elapsed_s, 'grid': self.grid}


def gain_cost(model, K, trials=1000, steps=500, seed=0):
    """Return the yardstick cost of ``K``: median trial cost if stable in every trial."""
    run = simulate_closed_loop(model, np.asarray(K, dtype=float).reshape(model.n_u, model.n_x),
                               steps, np.random.default_rng(seed), trials=trials)
    return float(np.median(run.cost)) if run.stable.all() else float('inf')


def find_yardstick(model, k1_range=(-1.5, 1.0), k2_range=(-3.0, 0.5), grid_shape=(26, 36),
                   grid_trials=200, trials=1000, steps=500, seed=0, starts=3,
                   progress=None):
    """
    Search for the best fixed gain of a single-input, two-state model.

    Parameters
    ----------
    model : dc_plant.model.models.PlantModel
        Needs ``n_x == 2`` and ``n_u == 1`` (the search is over the K plane).
    k1_range, k2_range : tuple of float
        Grid bounds for ``K = [k1, k2]``.
    grid_shape : tuple of int
        Grid points along ``k1`` and ``k2``.
    grid_trials : int
        Trials per grid evaluation (the refinement uses ``trials``).
    trials, steps, seed : int
        The definition's trials and steps, and the one noise seed.
    starts : int
        Nelder-Mead runs, from the best grid points.
    progress : callable, optional
        Called with a short text after each grid row and refinement.

    Returns
    -------
    Yardstick

    """
    if (model.n_x, model.n_u) != (2, 1):
        raise ValueError('model: the K-plane search needs n_x = 2 and n_u = 1')
    started = time.perf_counter()
    evaluations = 0
    grid = []
    for row, k1 in enumerate(np.linspace(*k1_range, grid_shape[0])):
        for k2 in np.linspace(*k2_range, grid_shape[1]):
            grid.append((gain_cost(model, [k1, k2], grid_trials, steps, seed), k1, k2))
            evaluations += 1
        if progress:
            progress('grid row %d/%d' % (row + 1, grid_shape[0]))
    finite = sorted(item for item in grid if np.isfinite(item[0]))
    if not finite:
        raise RuntimeError('no gain on the grid is stable in every trial')
    best_K, best_cost = None, float('inf')
    for _, k1, k2 in finite[:starts]:
        found = minimize(lambda k: gain_cost(model, k, trials, steps, seed), [k1, k2],
                         method='Nelder-Mead',
                         options={'xatol': 1e-3, 'fatol': 1e-4, 'maxfev': 120,
                                  'initial_simplex': [[k1, k2], [k1 + 0.05, k2],
                                                      [k1, k2 + 0.1]]})
        evaluations += found.nfev
        if found.fun < best_cost:
            best_K, best_cost = np.array(found.x).reshape(1, 2), float(found.fun)
        if progress:
            progress('refined from (%.2f, %.2f): cost %.4f' % (k1, k2, found.fun))
    return Yardstick(K=best_K, cost=best_cost, trials=trials, steps=steps, seed=seed,
                     evaluations=evaluations, elapsed_s=time.perf_counter() - started,
                     grid={'k1_range': list(k1_range), 'k2_range': list(k2_range),
                           'shape': list(grid_shape), 'grid_trials': grid_trials,
                           'stable_fraction': len(finite) / len(grid)})
