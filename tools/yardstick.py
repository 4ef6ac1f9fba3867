"""
Compute the yardstick (docs/numerics.md §10) of a built-in plant and print it.

Usage: ``python tools/yardstick.py [--model NAME] [--k0 K] [--json FILE] [--workers N]
[--scheduler tcp://HOST:PORT] [--quiet]``.

``paper_example`` (the default): the K-plane grid and Nelder-Mead (about a minute on 2
cores). Any other model: multi-start Nelder-Mead from ``--k0`` (default zeros) with the
budget of :func:`~dc_designer.experiments.yardstick.find_yardstick_multistart` (about 10
minutes for ``paper_actuator``). Beside the yardstick it reports, on the same 1000 trials,
the stability of ``K0`` and of the Riccati gain of the linearisation at the origin.
A tqdm bar per stage of the search shows its progress on a terminal (none with ``--quiet``
or when stderr is not a terminal).
"""

import argparse
import json
import sys

from dc_designer.core.identification import origin_riccati_gain
from dc_designer.experiments.progress import Progress
from dc_designer.experiments.scheduler import scheduler_address, SCHEDULER_ENV, SchedulerError
from dc_designer.experiments.yardstick import (find_yardstick, find_yardstick_multistart,
                                               gain_stability)
from dc_plant.model.models import make_model, MODELS
import numpy as np


def main():
    """Run the search and print the result."""
    parser = argparse.ArgumentParser(description='best fixed linear gain by direct search')
    parser.add_argument('--model', choices=sorted(MODELS.keys() - {'linear'}),
                        default='paper_example')
    parser.add_argument('--k0', help='multi-start search: the stated gain, comma-separated '
                                     '(default zeros)')
    parser.add_argument('--json', help='write the result here')
    parser.add_argument('--seed', type=int, default=0)
    parser.add_argument('--workers', type=int, default=1,
                        help='processes for the grid rows and the starts (same result)')
    parser.add_argument('--scheduler', default=None,
                        help='a Dask scheduler, tcp://HOST:PORT (default $%s)' % SCHEDULER_ENV)
    parser.add_argument('--quiet', action='store_true', help='no progress bars')
    args = parser.parse_args()
    if args.workers < 1:
        parser.error('--workers: expected an integer >= 1 but found %d' % args.workers)
    where = {'workers': args.workers, 'scheduler': scheduler_address(args.scheduler)}
    model = make_model(args.model)

    bars = {}

    def progress(stage, done, total):
        # One bar per stage of the search (grid rows or starts, then refinements).
        if stage not in bars:
            bars[stage] = Progress(total, unit=stage, enabled=not args.quiet)
        bars[stage].update(done - bars[stage].done)

    K0 = (np.zeros((model.n_u, model.n_x)) if args.k0 is None else
          np.array([float(v) for v in args.k0.split(',')]).reshape(model.n_u, model.n_x))
    try:
        if args.model == 'paper_example':
            result = find_yardstick(model, seed=args.seed, progress=progress, **where)
        else:
            result = find_yardstick_multistart(model, K0, seed=args.seed, progress=progress,
                                               **where)
    except SchedulerError as error:
        print('yardstick: %s' % error, file=sys.stderr)
        return 1
    out = dict(result.to_json_dict(), model=args.model)
    for name, K in (('K0', K0), ('origin_riccati', origin_riccati_gain(model))):
        fraction, cost = gain_stability(model, K, result.trials, result.steps, args.seed)
        out[name] = {'K': np.asarray(K).tolist(), 'stable_fraction': fraction,
                     'median_cost_stable': cost if np.isfinite(cost) else None}
    print('%s yardstick: K = %s, median cost %.4f over %d trials of %d steps (seed %d, '
          '%d evaluations, %.0f s)'
          % (args.model, np.round(result.K, 4).tolist(), result.cost, result.trials,
             result.steps, result.seed, result.evaluations, result.elapsed_s))
    for name in ('K0', 'origin_riccati'):
        print('%s: K = %s, stable in %.1f %% of the trials'
              % (name, np.round(out[name]['K'], 4).tolist(), 100 * out[name]['stable_fraction']))
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump(out, handle, indent=2)
    return 0


if __name__ == '__main__':
    sys.exit(main())
