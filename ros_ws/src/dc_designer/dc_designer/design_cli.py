"""
``design``: offline design of a gain from a recorded data file.

Usage::

    ros2 run dc_designer design DATA.npz [--formulation dc] [--gamma 10] [--json]

Exit status: 0 when a gain certified over its stated scope was produced, 2 when there is
no such gain (the reason is printed), 1 on bad input (file, options, weights, data).
"""

import argparse
import json
import sys

from dc_designer.dataio import DataFileError, load_dataset
from dc_designer.design import design_from_data, DesignConfig, RELAXATIONS, VARIANTS
from dc_designer.sdp import FORMULATIONS
from dc_plant.models import make_model, MODELS
import numpy as np

EXIT_GAIN, EXIT_BAD_INPUT, EXIT_NO_GAIN = 0, 1, 2


def parse_values(name, text):
    """Parse comma-separated row-major values (``'1,0,0,.5'``) into a float list."""
    try:
        values = [float(item) for item in text.split(',') if item.strip()]
    except ValueError:
        raise ValueError('--%s: expected comma-separated numbers but found %r'
                         % (name, text)) from None
    if not values:
        raise ValueError('--%s: expected at least one value' % name)
    return values


def build_parser():
    """Return the argument parser of ``design``."""
    parser = argparse.ArgumentParser(
        prog='design',
        description='Design a state-feedback gain u = K x + v from recorded data (LQR about '
                    'the origin, robust LQR, or data-conforming robust LQR).')
    parser.add_argument('data', help='.npz with X (N, n_x), U (N, n_u), optional X_next')
    parser.add_argument('--formulation', choices=FORMULATIONS, default='dc')
    parser.add_argument('--gamma', type=float, default=10.0,
                        help='DC regularisation weight (default 10)')
    parser.add_argument('--variant', choices=VARIANTS, default='paper',
                        help="'published': the authors' Z1 block and Upsilon, W = 0 in the "
                        'design, statistics divided by N')
    parser.add_argument('--relax', choices=RELAXATIONS, default='none')
    parser.add_argument('--seed', type=int, default=0,
                        help='seed of the model rollouts of --relax fixedpoint (default 0)')
    parser.add_argument('--model', choices=sorted(MODELS), default='paper_example')
    parser.add_argument('--A', help='linear model: A, comma-separated row-major')
    parser.add_argument('--B', help='linear model: B, comma-separated row-major')
    for name in ('Q', 'R', 'V', 'W'):
        parser.add_argument('--' + name, help='%s, comma-separated row-major (default: the '
                            "model's)" % name)
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def summary(result, path):
    """Return a human-readable multi-line summary of a design result."""
    lines = ['design of %s: formulation %s, variant %s, relax %s, gamma %g'
             % (path, result.formulation, result.variant, result.relax, result.gamma),
             '  samples %d, candidate models %d, hull vertices %d'
             % (result.n_samples, result.n_points, result.n_vertices),
             '  status %s, certified %s, scope: %s'
             % (result.status, result.certified, result.certified_scope)]
    if result.has_gain:
        lines.append('  K = %s   (u = K x + v)' % np.array2string(result.K, precision=5))
        figures = (result.objective, result.divergence, result.max_spectral_radius)
        lines.append('  objective %.6g, Jeffreys divergence to the data %.4g, max closed-loop '
                     'spectral radius %.4f' % figures)
    else:
        lines.append('  NO GAIN: %s' % result.reason)
    lines.append('  time: solve %.1f ms, total %.1f ms'
                 % (1e3 * result.solve_time_s, 1e3 * result.total_time_s))
    return '\n'.join(lines)


def main(argv=None):
    """Run the CLI; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        params = {}
        if args.model == 'linear':
            if not args.A or not args.B:
                raise ValueError('--A and --B: the linear model needs both')
            params = {'A': parse_values('A', args.A), 'B': parse_values('B', args.B)}
        model = make_model(args.model, **params)
        weights = {name: parse_values(name, getattr(args, name))
                   for name in ('Q', 'R', 'V', 'W') if getattr(args, name)}
        config = DesignConfig(formulation=args.formulation, gamma=args.gamma,
                              variant=args.variant, relax=args.relax, seed=args.seed,
                              **weights)
        data = load_dataset(args.data)
    except (ValueError, DataFileError) as error:
        print('design: bad input: %s' % error, file=sys.stderr)
        return EXIT_BAD_INPUT
    result = design_from_data(data['X'], data['U'], model, config,
                              X_next=data.get('X_next'))
    if args.json:
        print(json.dumps(result.to_json_dict(), allow_nan=False))
    else:
        print(summary(result, args.data))
    if result.status == 'bad_input':
        print('design: bad input: %s' % result.reason, file=sys.stderr)
        return EXIT_BAD_INPUT
    if not result.has_gain:
        print('design: no gain (%s): %s' % (result.status, result.reason), file=sys.stderr)
        return EXIT_NO_GAIN
    return EXIT_GAIN
