"""
``design``: offline design of a gain from a recorded data file.

Usage::

    ros2 run dc_designer design DATA.npz [--formulation dc] [--gamma 10] [--json]
    ros2 run dc_designer design DATA.npz --gain K11,K12 [--rollouts 300] [--horizon 1000]
    ros2 run dc_designer design DATA.npz --vertices learned --Q 1,0,0,.5 --R 1 --V .05
    ros2 run dc_designer design BAG [--state-topic /dc/state] [--input-topic /dc/input]

``BAG`` is a rosbag2 directory (sqlite3 or MCAP, as ``ros2 bag record /dc/state /dc/input``
writes it) or a bare ``.mcap`` file: its states and inputs are paired by stamp with the
designer node's rules (:mod:`dc_designer.recording.pairing`) and what was skipped is
reported with counts.

``--vertices learned`` uses no equation of the plant: the candidate models are those of a
model fitted to the file's transitions (``X_next``), ``--Q``, ``--R``, ``--V`` are required
and ``W`` is the fit's residual covariance; ``--model`` is not used.

Exit status: 0 when a gain was returned (certified or not: ``basis`` says what stands
behind it), 2 when none was (the reason is printed), 1 on bad input (file, options,
weights, data). With ``--gain``, the given gain is judged instead of designed
(:func:`dc_designer.core.judgement.judge_gain`): 0 when a certificate or a validation stands
behind it, 2 when neither does.
"""

import argparse
import json
import sys

from dc_common.contract import INPUT_TOPIC, STATE_TOPIC
from dc_designer.core.acceptance import AcceptanceConfig
from dc_designer.core.config import VARIANTS, VERTICES
from dc_designer.core.full_design import design_from_data, DesignConfig
from dc_designer.core.judgement import judge_gain
from dc_designer.core.relaxations import relaxation_names
from dc_designer.core.sdp.spec import FORMULATIONS
from dc_designer.experiments.arguments import (add_model_arguments, integer,
                                               join_negative_lists, model_from_arguments,
                                               MODEL_LIST_OPTIONS, number, parse_numbers)
from dc_designer.recording.bags import dataset_from_bag, is_bag, report_json, skipped_sentence
from dc_designer.recording.datafiles import DataFileError, load_dataset
from dc_designer.recording.provenance import Provenance
import numpy as np

EXIT_GAIN, EXIT_BAD_INPUT, EXIT_NO_GAIN = 0, 1, 2


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors exit with :data:`EXIT_BAD_INPUT` (2 means no gain)."""

    def error(self, message):
        """Print the usage and the error; exit with :data:`EXIT_BAD_INPUT`."""
        self.print_usage(sys.stderr)
        self.exit(EXIT_BAD_INPUT, '%s: error: %s\n' % (self.prog, message))


def build_parser():
    """Return the argument parser of ``design``."""
    parser = _Parser(
        prog='design',
        description='Design a state-feedback gain u = K x + v from recorded data (LQR about '
                    'the origin, robust LQR, or data-conforming robust LQR).')
    parser.add_argument('data', help='.npz with X (N, n_x), U (N, n_u), optional X_next; or a '
                        'rosbag2 directory or .mcap file with the state and input topics')
    parser.add_argument('--state-topic', default=STATE_TOPIC,
                        help='state topic of a bag (default %(default)s)')
    parser.add_argument('--input-topic', default=INPUT_TOPIC,
                        help='input topic of a bag (default %(default)s)')
    parser.add_argument('--state-effort', choices=('applied', 'ignore'), default='applied',
                        help="a bag's state effort: the input the plant applied (dc_plant) or "
                        'measured torques to ignore (default %(default)s)')
    parser.add_argument('--formulation', choices=FORMULATIONS, default='dc')
    parser.add_argument('--gamma', type=number(0.0), default=10.0,
                        help='DC regularisation weight (default 10)')
    parser.add_argument('--variant', choices=VARIANTS, default='paper',
                        help="'published': the authors' Z1 block and Upsilon, W = 0 in the "
                        'design, statistics divided by N')
    parser.add_argument('--relax', choices=relaxation_names(), default='none')
    parser.add_argument('--seed', type=integer(0), default=0,
                        help='seed of the model rollouts of --relax fixedpoint (default 0)')
    parser.add_argument('--vertices', choices=VERTICES, default='jacobians',
                        help="candidate models: the model's Jacobians at the points, or a "
                        "model learned from the file's transitions (default jacobians)")
    parser.add_argument('--refits', type=integer(0), default=DesignConfig.learn_refits,
                        help='bootstrap refits of a learned model (default %(default)s)')
    add_model_arguments(parser, parse=False)
    for name in ('Q', 'R', 'V', 'W'):
        parser.add_argument('--' + name, help='%s, comma-separated row-major (default: the '
                            "model's)" % name)
    parser.add_argument('--gain', help='judge this gain (comma-separated row-major n_u x n_x) '
                        'instead of designing one: certificate, Lyapunov coverage, validation')
    parser.add_argument('--rollouts', type=integer(1), default=AcceptanceConfig.rollouts,
                        help='validation rollouts of --gain (default %(default)s)')
    parser.add_argument('--horizon', type=integer(1), default=AcceptanceConfig.horizon,
                        help='steps per validation rollout of --gain (default %(default)s)')
    parser.add_argument('--json', action='store_true', help='print one JSON object')
    return parser


def summary(result, path):
    """Return a human-readable multi-line summary of a design result."""
    generation = getattr(result.solver, 'constraint_generation', None)
    vertices = ('hull vertices %d' % result.n_vertices if generation is None else
                'hull not enumerated: %d models constrained after %d constraint-generation '
                'rounds' % (generation.final_points, generation.rounds))
    lines = ['design of %s: formulation %s, variant %s, relax %s, gamma %g'
             % (path, result.formulation, result.variant, result.relax, result.gamma),
             '  samples %d, candidate models %d, %s'
             % (result.n_samples, result.n_points, vertices),
             '  status %s, basis %s: %s'
             % (result.status, result.basis, result.statement())]
    if result.has_gain:
        lines.append('  K = %s   (u = K x + v)' % np.array2string(result.K, precision=5))
        figures = (result.objective, result.divergence, result.max_spectral_radius)
        lines.append('  objective %.6g, Jeffreys divergence to the data %.4g, max closed-loop '
                     'spectral radius %.4f' % figures)
    else:
        lines.append('  NO GAIN: %s' % result.reason)
    learned = result.learned_model
    if learned is not None:
        lines.append('  learned model: degree %d on %d transitions, validation RMSE %.4g '
                     '(%d-fold), %d bootstrap refits; W = residual covariance %s'
                     % (learned['degree'], learned['n_transitions'],
                        learned['validation_rmse'], learned['folds'], learned['refits'],
                        np.array2string(np.asarray(learned['residual_covariance']),
                                        precision=4).replace('\n', '')))
    lines.append('  time: solve %.1f ms, total %.1f ms'
                 % (1e3 * result.solve_time_s, 1e3 * result.total_time_s))
    return '\n'.join(lines)


def data_runs(data):
    """Return the recording runs a designer's data file holds (``None``: no provenance)."""
    try:
        record = Provenance.from_dataset(data)
    except ValueError as error:
        print('design: warning: the provenance of the data file is unreadable (%s)' % error,
              file=sys.stderr)
        return None
    return None if record is None else record.runs_of_newest(len(data['X']))


def judgement_summary(judgement, path):
    """Return a human-readable summary of a judged gain."""
    lines = ['gain %s judged on %s (%d recorded points): basis %s'
             % (np.array2string(judgement.K, precision=5), path, judgement.n_points,
                judgement.basis),
             '  certified %s%s' % (judgement.certified, '' if judgement.certified else
                                   ' (%s)' % judgement.reason),
             '  %s' % ('no Lyapunov coverage reported' if judgement.lyapunov_scope is None
                       else judgement.lyapunov_scope.sentence()),
             '  %s' % judgement.validation.sentence()]
    return '\n'.join(lines)


def _judge(args, model, config, data):
    """Run ``--gain``: print the judgement, return the exit status."""
    try:
        K = parse_numbers(args.gain)
        validation = AcceptanceConfig(rollouts=args.rollouts, horizon=args.horizon)
        judgement = judge_gain(K, data['X'], data['U'], model, config, validation,
                               seed=args.seed)
    except ValueError as error:
        print('design: bad input: --gain: %s' % error, file=sys.stderr)
        return EXIT_BAD_INPUT
    if args.json:
        print(json.dumps(judgement.to_json_dict(), allow_nan=False))
    else:
        print(judgement_summary(judgement, args.data))
    return EXIT_GAIN if judgement.basis != 'none' else EXIT_NO_GAIN


def main(argv=None):
    """Run the CLI; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(join_negative_lists(sys.argv[1:] if argv is None else argv,
                                                 MODEL_LIST_OPTIONS + ('--gain',)))
    try:
        model, _ = model_from_arguments(args)
        weights = {}
        for name in ('Q', 'R', 'V', 'W'):
            if getattr(args, name):
                try:
                    weights[name] = parse_numbers(getattr(args, name))
                except ValueError as error:
                    raise ValueError('--%s: %s' % (name, error)) from None
        config = DesignConfig(formulation=args.formulation, gamma=args.gamma,
                              variant=args.variant, relax=args.relax, seed=args.seed,
                              vertices=args.vertices, learn_refits=args.refits, **weights)
        if args.vertices == 'learned' and args.gain is not None:
            raise ValueError('--gain: judges a gain on the model; not with --vertices learned')
        bag = None
        if is_bag(args.data):
            sizes = (None, None) if args.vertices == 'learned' else (model.n_x, model.n_u)
            data, bag = dataset_from_bag(args.data, *sizes, state_topic=args.state_topic,
                                         input_topic=args.input_topic,
                                         state_effort=args.state_effort)
        else:
            data = load_dataset(args.data)
    except (ValueError, DataFileError) as error:
        print('design: bad input: %s' % error, file=sys.stderr)
        return EXIT_BAD_INPUT
    if bag is not None and not args.json:
        print('bag %s (%s): %d states, %d inputs -> %d pairs (%s pairing)\n  %s'
              % (bag.path, bag.storage, bag.states, bag.inputs, bag.pairs, bag.method,
                 skipped_sentence(bag)))
    if args.gain is not None:
        return _judge(args, model, config, data)
    result = design_from_data(data['X'], data['U'],
                              None if args.vertices == 'learned' else model, config,
                              X_next=data.get('X_next'))
    runs = data_runs(data)
    if args.json:
        payload = result.to_json_dict()
        payload['data_runs'] = runs
        if bag is not None:
            payload['bag'] = report_json(bag)
        print(json.dumps(payload, allow_nan=False))
    else:
        print(summary(result, args.data))
        if runs is not None:
            print('  data from recording runs %s' % ', '.join(str(run) for run in runs))
    if result.status == 'bad_input':
        print('design: bad input: %s' % result.reason, file=sys.stderr)
        return EXIT_BAD_INPUT
    if not result.has_gain:
        print('design: no gain (%s): %s' % (result.status, result.reason), file=sys.stderr)
        return EXIT_NO_GAIN
    return EXIT_GAIN
