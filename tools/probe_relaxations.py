"""
Probe the paper's protocol: strict feasibility and what each relaxation yields.

For ``--seeds`` draws of the paper's grid (500 points, Sigma_data = .5 I, M_data = .5) it
designs robust and DC (gamma 10) gains strictly and with each registered relaxation, then
simulates every gain on the true plant (``--trials`` closed loops of 500 steps from x0 = 0
with W and V noise) and prints, per mode and formulation: designs returned, mean stable
fraction of the closed loops, median cost over the stable ones, mean discarded points. A
quick probe; the 1000-trial figures come from ``reproduce``.

Usage: ``python tools/probe_relaxations.py --seeds 10 --trials 200``
"""

import argparse
import time

from dc_designer.core.config import DesignConfig
from dc_designer.core.full_design import design_from_data
from dc_designer.core.relaxations import relaxation_names
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np


def main():
    """Run the probe and print a table."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--seeds', type=int, default=10)
    parser.add_argument('--trials', type=int, default=200)
    args = parser.parse_args()
    model = make_model('paper_example')
    rows = {}
    started = time.perf_counter()
    for seed in range(args.seeds):
        rng = np.random.default_rng(seed)
        X = rng.normal(size=(500, 2)) * np.sqrt(0.5)
        U = rng.normal(size=(500, 1)) * np.sqrt(0.5)
        for relax in relaxation_names():
            for formulation in ('robust', 'dc'):
                result = design_from_data(X, U, model, DesignConfig(
                    formulation=formulation, gamma=10.0, relax=relax))
                row = rows.setdefault((relax, formulation), {'designs': 0, 'stable': [],
                                                             'cost': [], 'discarded': [],
                                                             'basis': {}})
                if result.has_gain:
                    run = simulate_closed_loop(model, result.K, 500,
                                               np.random.default_rng(1000 + seed),
                                               trials=args.trials)
                    row['designs'] += 1
                    row['stable'].append(run.stable.mean())
                    row['cost'].extend(run.cost[run.stable].tolist())
                    row['discarded'].append(result.discarded)
                    row['basis'][result.basis] = row['basis'].get(result.basis, 0) + 1
        print('seed %d/%d done (%.0f s)'
              % (seed + 1, args.seeds, time.perf_counter() - started), flush=True)
    print('| relax | formulation | designs | stable closed loops | median cost | '
          'discarded | basis |')
    print('|---|---|---|---|---|---|---|')
    for (relax, formulation), row in rows.items():
        stable = '%.1f %%' % (100 * np.mean(row['stable'])) if row['stable'] else '-'
        cost = '%.2f' % np.median(row['cost']) if row['cost'] else '-'
        discarded = '%.0f' % np.mean(row['discarded']) if row['discarded'] else '-'
        basis = ', '.join('%s %d' % item for item in sorted(row['basis'].items())) or '-'
        print('| %s | %s | %d/%d | %s | %s | %s | %s |'
              % (relax, formulation, row['designs'], args.seeds, stable, cost, discarded,
                 basis))


if __name__ == '__main__':
    main()
