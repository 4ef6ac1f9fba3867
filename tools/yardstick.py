"""
Compute the yardstick (docs/numerics.md) for the paper's example and print it.

Usage: ``python tools/yardstick.py [--json FILE]`` (about a minute on 2 cores).
"""

import argparse
import json
import sys

from dc_designer.experiments.yardstick import find_yardstick
from dc_plant.model.models import make_model


def main():
    """Run the search and print the result."""
    parser = argparse.ArgumentParser(description='best fixed linear gain by direct search')
    parser.add_argument('--json', help='write the result here')
    parser.add_argument('--seed', type=int, default=0)
    args = parser.parse_args()
    result = find_yardstick(make_model('paper_example'), seed=args.seed,
                            progress=lambda text: print(text, file=sys.stderr, flush=True))
    print('yardstick: K = [%.4f, %.4f], median cost %.4f over %d trials of %d steps '
          '(seed %d, %d evaluations, %.0f s; %.0f %% of the grid stable in every trial)'
          % (result.K[0, 0], result.K[0, 1], result.cost, result.trials, result.steps,
             result.seed, result.evaluations, result.elapsed_s,
             100 * result.grid['stable_fraction']))
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump(result.to_json_dict(), handle, indent=2)


if __name__ == '__main__':
    main()
