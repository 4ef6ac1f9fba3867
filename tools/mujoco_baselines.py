#!/usr/bin/env python3
"""
The fixed gains a MuJoCo model's redesign is measured against, in ``iterate``'s protocol.

For a model (default the engine's cart-pole) this evaluates

- ``K0``, the cautious gain a user could have found with no designer
  (:func:`dc_designer.core.identification.cautious_gain`: LQR of the model's Jacobians at
  its keyframe, ``mjd_transitionFD``, with ``100 R``);
- the origin's Riccati gain (the same with the model's own ``R``);
- any gains given with ``--gain``,

each in ``iterate``'s evaluation of final gains (its steps and seed by default):
``--trials`` closed loops of ``--steps`` steps from ``x0 = 0`` with the model's noise,
common random numbers, the model's failure set (:mod:`dc_common.failure`). It also says
how far the loop under ``K0`` leaves the linear region: the fraction of its steps whose
noise-free change of state the linearisation at the keyframe predicts with a relative
error above 10 %, ``|f(x, u) - (A x + B u)| / |f(x, u) - x| > 0.1`` (Euclidean norms).
``--noise-scale S`` multiplies the model's noise (its standard deviations) by ``S``, for
the question how much noise takes the loop out of the linear region. Prints a table;
``--json`` writes the figures::

    python tools/mujoco_baselines.py --json docs/results/data/mujoco_baselines_cartpole.json
    python tools/mujoco_baselines.py --noise-scale 3 --json out/cartpole_noise3.json
"""

import argparse
import inspect
import sys
import time

from dc_common.failure import FailureSet
from dc_designer.core.identification import (cautious_gain, cautious_input_scale,
                                             origin_riccati_gain)
from dc_designer.experiments.iterate import evaluate_final_gains
from dc_designer.recording.datafiles import save_json
from dc_plant.model.models import make_model
from dc_plant.model.mujoco_plant import MujocoPlant
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np

LINEAR_TOLERANCE = 0.1
# iterate's evaluation of final gains: its trials, steps and seed, so the figures compare.
_FINAL = inspect.signature(evaluate_final_gains).parameters


def evaluate(model, K, trials, steps, seed):
    """Return stable share, median cost of the stable trials, and the failures' count."""
    run = simulate_closed_loop(model, K, steps, np.random.default_rng(seed), trials=trials)
    costs = run.cost[run.stable]
    return {'stable_pct': float(100.0 * np.mean(run.stable)),
            'failures': int(np.sum(~run.stable)),
            'median_cost': float(np.median(costs)) if costs.size else None}, run


def linear_region_share(model, run, K, A, B):
    """Return the share of ``run``'s steps whose change the linearisation misses by 10 %."""
    X = run.X[:, :-1].reshape(-1, model.n_x)
    X = X[np.all(np.isfinite(X), axis=1)]
    U = X @ K.T
    nonlinear = model.drift(X, U)
    linear = X @ A.T + U @ B.T
    error = np.linalg.norm(nonlinear - linear, axis=1)
    size = np.linalg.norm(nonlinear - X, axis=1)
    outside = error > LINEAR_TOLERANCE * np.maximum(size, 1e-300)
    return float(np.mean(outside)), int(X.shape[0])


def main(argv=None):
    """Evaluate the gains and print (and write) the table; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--model', default='mujoco_cartpole')
    parser.add_argument('--trials', type=int, default=1000)
    parser.add_argument('--steps', type=int, default=_FINAL['steps'].default)
    parser.add_argument('--seed', type=int, default=_FINAL['seed'].default)
    parser.add_argument('--gain', action='append', default=[], metavar='NAME=K',
                        help='another gain to evaluate, row-major, e.g. final=1,30,2,8')
    parser.add_argument('--noise-scale', type=float, default=1.0,
                        help="factor on the model's noise standard deviations (1)")
    parser.add_argument('--json', help='write the figures to this JSON file')
    args = parser.parse_args(argv)
    model = make_model(args.model)
    if args.noise_scale != 1.0:
        # W scales by the square; the gains below are the same (they do not depend on W).
        model = MujocoPlant(args.model, noise=args.noise_scale * np.sqrt(np.diag(model.W)))
    A, B = model.jacobians(np.zeros((1, model.n_x)), np.zeros((1, model.n_u)))
    A, B = A[0], B[0]
    gains = {'K0 (cautious: LQR at the keyframe, %g R)' % cautious_input_scale(model):
             cautious_gain(model),
             "origin's Riccati gain (LQR at the keyframe, R)": origin_riccati_gain(model)}
    for item in args.gain:
        name, _, values = item.partition('=')
        values = [float(v) for v in values.split(',')]
        gains[name] = np.array(values).reshape(model.n_u, model.n_x)
    rows, started = [], time.perf_counter()
    for index, (name, K) in enumerate(gains.items()):
        figures, run = evaluate(model, K, args.trials, args.steps, args.seed)
        row = dict(name=name, K=K.tolist(), **figures)
        if index == 0:
            share, steps = linear_region_share(model, run, K, A, B)
            row.update(outside_linear_region=share, steps_judged=steps)
        rows.append(row)
    failure = FailureSet.of_model(model)
    print('%s (noise x %g): %d trials of %d steps from x0 = 0, seed %d, failure %s'
          % (args.model, args.noise_scale, args.trials, args.steps, args.seed,
             failure.describe()))
    print('| gain | K | stable | median cost |')
    print('|---|---|---:|---:|')
    for row in rows:
        print('| %s | %s | %.1f %% | %s |' % (
            row['name'], ', '.join('%.4g' % v for v in np.ravel(row['K'])), row['stable_pct'],
            '-' if row['median_cost'] is None else '%.4f' % row['median_cost']))
    print('steps under K0 whose change the linearisation misses by more than %g %%: %.2f %% of %d'
          % (100 * LINEAR_TOLERANCE, 100 * rows[0]['outside_linear_region'],
             rows[0]['steps_judged']))
    if args.json:
        record = {'model': args.model, 'noise_scale': args.noise_scale,
                  'noise_std': np.sqrt(np.diag(model.W)).tolist(),
                  'trials': args.trials, 'steps': args.steps,
                  'seed': args.seed, 'failure_set': failure.describe(),
                  'linear_tolerance': LINEAR_TOLERANCE, 'rows': rows,
                  'elapsed_s': time.perf_counter() - started}
        save_json(args.json, record)
    return 0


if __name__ == '__main__':
    sys.exit(main())
