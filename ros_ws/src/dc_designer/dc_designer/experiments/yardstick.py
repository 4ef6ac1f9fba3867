"""
The yardstick: the best fixed linear gain found by a documented direct search.

Definition (``docs/numerics.md``, one for every study): over ``trials`` (1000) closed loops
of ``steps`` (500) steps of the true plant from ``x0 = 0`` with W and V noise, a trial's
cost is its mean of ``x'Qx + u'Ru``; a gain's cost is the median over the trials, counted
only when the gain is stable in every trial (else ``inf``); the yardstick is the lowest
such cost the search finds.

Two searches, each deterministic and with every evaluation on the same noise (common
random numbers: one seed), so costs of different gains are compared on equal terms:

* :func:`find_yardstick` (two states, one input: the paper's example): a coarse grid over
  ``K`` on ``grid_trials`` trials, then Nelder-Mead from the best few grid points on the
  full ``trials``;
* :func:`find_yardstick_multistart` (any size): Nelder-Mead from a stated gain and from
  random gains about it, first on a stability-penalised cost over ``screen_trials``
  trials (it leads a search out of the gains that diverge), then on the definition's cost
  over the full ``trials`` from the best few of those.

Both run their independent parts (grid rows, starts, refinements) through
:func:`dc_designer.experiments.parallel.run_tasks`: here, in ``workers`` processes or on a
Dask ``scheduler``; each part is deterministic, so the result does not depend on where it
ran (only ``elapsed_s`` does).
"""

from dataclasses import dataclass, field
import time

from dc_designer.experiments.parallel import run_tasks
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
from scipy.optimize import minimize

# The first stage's cost of a gain unstable in every trial (far above any stable cost).
UNSTABLE_PENALTY = 1000.0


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
    run = _run(model, K, trials, steps, seed)
    return float(np.median(run.cost)) if run.stable.all() else float('inf')


def gain_stability(model, K, trials=1000, steps=500, seed=0):
    """Return ``(stable fraction, median cost over the stable trials or inf)`` of ``K``."""
    return _stability(_run(model, K, trials, steps, seed))


def penalised_cost(model, K, trials, steps=500, seed=0, penalty=UNSTABLE_PENALTY):
    """
    Return the search cost of :func:`find_yardstick_multistart`'s first stage.

    ``penalty x (unstable fraction + 1 - survival) + c``: ``survival`` is the mean over the
    trials of the fraction of the steps survived, ``c`` the median cost over the stable
    trials (``penalty`` when none is). A gain stable in every trial scores its yardstick
    cost; otherwise the score is lower the more trials are stable and the longer the others
    last, so a simplex among diverging gains moves towards stabilising ones.
    """
    run = _run(model, K, trials, steps, seed)
    fraction, cost = _stability(run)
    # A diverged trial's states are NaN from its divergence on.
    survival = float(np.mean(np.all(np.isfinite(run.X), axis=2)))
    return (penalty * ((1.0 - fraction) + (1.0 - survival))
            + (cost if np.isfinite(cost) else penalty))


def _stability(run):
    """Return the stable fraction of ``run`` and the median cost of its stable trials."""
    stable = run.stable
    return (float(np.mean(stable)),
            float(np.median(run.cost[stable])) if stable.any() else float('inf'))


def _run(model, K, trials, steps, seed):
    return simulate_closed_loop(model, np.asarray(K, dtype=float).reshape(model.n_u, model.n_x),
                                steps, np.random.default_rng(seed), trials=trials)


def _grid_row(model, k1, k2_values, trials, steps, seed):
    """Return the costs of ``K = [k1, k2]`` for each ``k2`` (one task of the grid)."""
    return [gain_cost(model, [k1, k2], trials, steps, seed) for k2 in k2_values]


def _nelder_mead(model, point, trials, steps, seed, options, penalised=False):
    """Return ``(cost, K, evaluations)`` of Nelder-Mead from ``point`` (one task)."""
    cost = penalised_cost if penalised else gain_cost
    found = minimize(lambda k: cost(model, k, trials, steps, seed), point,
                     method='Nelder-Mead', options=options)
    return float(found.fun), np.array(found.x), int(found.nfev)


def _screen(model, point, trials, steps, seed, evaluations):
    """Return the first stage from ``point``: cost, K, evaluations and its stable fraction."""
    cost, K, nfev = _nelder_mead(model, point, trials, steps, seed,
                                 {'maxfev': evaluations,
                                  'initial_simplex': _simplex(point, 0.2)}, penalised=True)
    fraction, _ = gain_stability(model, K, trials, steps, seed)
    return cost, K, nfev + 1, fraction


def _stage_counter(progress, stage, total):
    """Return a :func:`run_tasks` ``on_result`` calling ``progress(stage, done, total)``."""
    done = [0]

    def task_done(index, result):
        done[0] += 1
        if progress:
            progress(stage, done[0], total)
    return task_done


def find_yardstick(model, k1_range=(-1.5, 1.0), k2_range=(-3.0, 0.5), grid_shape=(26, 36),
                   grid_trials=200, trials=1000, steps=500, seed=0, starts=3,
                   progress=None, workers=1, scheduler=None):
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
        ``progress(stage, done, total)`` after each grid row (stage ``'grid rows'``) and
        each refinement (``'refinements'``), in the order they finish.
    workers, scheduler
        Where the grid rows and the refinements run (:func:`run_tasks`).

    Returns
    -------
    Yardstick

    """
    if (model.n_x, model.n_u) != (2, 1):
        raise ValueError('model: the K-plane search needs n_x = 2 and n_u = 1')
    started = time.perf_counter()
    k1_values = np.linspace(*k1_range, grid_shape[0])
    k2_values = np.linspace(*k2_range, grid_shape[1])

    costs = run_tasks(_grid_row, [(model, k1, k2_values, grid_trials, steps, seed)
                                  for k1 in k1_values], workers, scheduler=scheduler,
                      on_result=_stage_counter(progress, 'grid rows', grid_shape[0]))
    grid = [(cost, k1, k2) for k1, row in zip(k1_values, costs)
            for k2, cost in zip(k2_values, row)]
    evaluations = len(grid)
    finite = sorted(item for item in grid if np.isfinite(item[0]))
    if not finite:
        raise RuntimeError('no gain on the grid is stable in every trial')
    points = [(k1, k2) for _, k1, k2 in finite[:starts]]
    refined = run_tasks(
        _nelder_mead,
        [(model, [k1, k2], trials, steps, seed,
          {'xatol': 1e-3, 'fatol': 1e-4, 'maxfev': 120,
           'initial_simplex': [[k1, k2], [k1 + 0.05, k2], [k1, k2 + 0.1]]})
         for k1, k2 in points], workers, scheduler=scheduler,
        on_result=_stage_counter(progress, 'refinements', len(points)))
    best_K, best_cost = None, float('inf')
    for cost, K, nfev in refined:
        evaluations += nfev
        if cost < best_cost:
            best_K, best_cost = K.reshape(1, 2), cost
    return Yardstick(K=best_K, cost=best_cost, trials=trials, steps=steps, seed=seed,
                     evaluations=evaluations, elapsed_s=time.perf_counter() - started,
                     grid={'k1_range': list(k1_range), 'k2_range': list(k2_range),
                           'shape': list(grid_shape), 'grid_trials': grid_trials,
                           'stable_fraction': len(finite) / len(grid)})


def find_yardstick_multistart(model, K0, starts=8, start_scale=0.5, screen_trials=200,
                              screen_evaluations=200, refine=3, refine_evaluations=150,
                              trials=1000, steps=500, seed=0, progress=None, workers=1,
                              scheduler=None):
    """
    Search for the best fixed gain of any model by multi-start Nelder-Mead.

    The budget is stated by the arguments: at most ``starts x (screen_evaluations + 1)``
    evaluations on ``screen_trials`` trials and ``refine x refine_evaluations`` on
    ``trials``.

    1. Starts: ``K0`` and ``starts - 1`` gains ``K0 + start_scale * N(0, I)`` (drawn from
       ``SeedSequence([seed, 1])``).
    2. From each, Nelder-Mead on :func:`penalised_cost` over ``screen_trials`` trials
       (initial steps 0.2 along each gain entry).
    3. From the ``refine`` best gains of step 2 stable in every screening trial, Nelder-Mead
       on the definition's cost (:func:`gain_cost`) over ``trials`` trials (initial steps
       0.05; ``xatol`` 1e-3, ``fatol`` 1e-4).

    The starts of step 2, and the refinements of step 3, run as tasks of :func:`run_tasks`
    (``workers``, ``scheduler``).

    Returns
    -------
    Yardstick
        ``grid`` holds the search's settings, each start's screened result and the count of
        starts that reached a gain stable in every screening trial.

    Raises
    ------
    RuntimeError
        No start reached a gain stable in every screening trial.

    """
    started = time.perf_counter()
    K0 = np.asarray(K0, dtype=float).reshape(model.n_u * model.n_x)
    rng = np.random.default_rng([seed, 1])
    points = [K0] + [K0 + start_scale * rng.standard_normal(K0.size)
                     for _ in range(starts - 1)]
    evaluations = 0
    screened = []

    for cost, point, nfev, fraction in run_tasks(
            _screen, [(model, point, screen_trials, steps, seed, screen_evaluations)
                      for point in points], workers, scheduler=scheduler,
            on_result=_stage_counter(progress, 'starts', starts)):
        evaluations += nfev
        screened.append((cost, point, fraction))
    finite = sorted((item for item in screened if item[2] == 1.0), key=lambda item: item[0])
    if not finite:
        raise RuntimeError('no start reached a gain stable in every one of the %d screening '
                           'trials' % screen_trials)
    best_K, best_cost = None, float('inf')
    refined = run_tasks(
        _nelder_mead,
        [(model, point, trials, steps, seed,
          {'xatol': 1e-3, 'fatol': 1e-4, 'maxfev': refine_evaluations,
           'initial_simplex': _simplex(point, 0.05)}) for _, point, _ in finite[:refine]],
        workers, scheduler=scheduler,
        on_result=_stage_counter(progress, 'refinements', len(finite[:refine])))
    for cost, K, nfev in refined:
        evaluations += nfev
        if cost < best_cost:
            best_K, best_cost = K.reshape(model.n_u, model.n_x), cost
    if best_K is None:
        raise RuntimeError('no refined gain was stable in every one of the %d trials' % trials)
    return Yardstick(K=best_K, cost=best_cost, trials=trials, steps=steps, seed=seed,
                     evaluations=evaluations, elapsed_s=time.perf_counter() - started,
                     grid={'search': 'multistart Nelder-Mead', 'K0': K0.tolist(),
                           'starts': starts, 'start_scale': start_scale,
                           'screen_trials': screen_trials,
                           'screen_evaluations': screen_evaluations, 'refine': refine,
                           'refine_evaluations': refine_evaluations,
                           'screened_costs': [item[0] for item in screened],
                           'screened_stable_fractions': [item[2] for item in screened],
                           'stable_starts': len(finite)})


def _simplex(point, step):
    """Return Nelder-Mead's initial simplex: ``point`` and a step along each entry."""
    return [point] + [point + step * unit for unit in np.eye(point.size)]
