"""
``reproduce``: the paper's 1000-trial Monte Carlo experiment (Table 1 and Figure 1).

Usage::

    ros2 run dc_designer reproduce [--mode strict|published|soft|scenario|trim|fixedpoint]
        [--vertices jacobians|learned] [--model paper_example|paper_actuator|...]
        [--trials 1000] [--seed 0] [--workers 1] [--gamma 10] [--json FILE]
        [--plot FILE.png] [--sweep [--sweep-json FILE] [--sweep-plot FILE.png]]
        [--no-w-zero] [--no-z1-published] [--no-first-hull-dc] [--no-normalise-n]
        [--no-read-iterate] [--no-nan-stable] [--no-progress]

The protocol is :mod:`dc_designer.experiments.protocol`. Trials run in ``--workers``
processes (:mod:`dc_designer.experiments.parallel`), in chunks; every trial's randomness
comes from ``(seed, trial index)``, so the numbers do not depend on the number of workers.
``--sweep`` also runs the gamma sweep 0, 0.1, 1, 10, 100 (in the same trials) and writes its
own JSON and PNG (the ``--json`` and ``--plot`` names with a ``_sweep`` suffix unless
given). ``--model`` runs the protocol on another plant (the same grid, steps and bound;
``published`` and ``--plot`` are the paper's plant's only). Exit status 0, 1 when a worker
fails, 2 on bad options, 130 when interrupted.
"""

import argparse
import os
import sys
import time

from dc_designer.experiments import protocol as paper_protocol
from dc_designer.experiments.arguments import (add_model_arguments, integer,
                                               model_from_arguments, number)
from dc_designer.experiments.parallel import parallelism, run_tasks
from dc_designer.experiments.plots import plot_figure1, plot_sweep
from dc_designer.experiments.progress import Progress
from dc_designer.experiments.protocol import (CONTROLLERS, DEPARTURES, MODES, PAPER_TABLE1,
                                              SWEEP_GAMMAS)
from dc_designer.experiments.scheduler import scheduler_address, SCHEDULER_ENV, SchedulerError
from dc_designer.recording.datafiles import save_json as write_json
import numpy as np

# --no-<flag> of every departure, in DEPARTURES order.
DEPARTURE_FLAGS = {'w_zero': 'no-w-zero', 'z1_published': 'no-z1-published',
                   'first_hull_dc': 'no-first-hull-dc', 'normalise_n': 'no-normalise-n',
                   'read_iterate': 'no-read-iterate', 'nan_stable': 'no-nan-stable'}


def build_parser():
    """Return the argument parser of ``reproduce``."""
    parser = argparse.ArgumentParser(
        prog='reproduce',
        description="Monte Carlo reproduction of the paper's Table 1 and Figure 1: LQR about "
                    'the origin, robust LQR and data-conforming robust LQR on the nonlinear '
                    'example, stable percentage and median cost over the trials.')
    parser.add_argument('--mode', choices=MODES, default='strict',
                        help="strict: the paper's rules, a gain only if certified; "
                        "published: the authors' notebook (departures below); soft, "
                        'scenario, trim, fixedpoint: the relaxations of '
                        'dc_designer.core.relaxations (docs/numerics.md)')
    parser.add_argument('--vertices', choices=paper_protocol.VERTICES, default='jacobians',
                        help="candidate models: the plant's Jacobians at the grid, or a model "
                        "learned from the grid's transitions (one noisy step per point; no "
                        'plant equation is used in the design)')
    add_model_arguments(parser)
    parser.add_argument('--trials', type=integer(1), default=1000)
    parser.add_argument('--seed', type=integer(0), default=0)
    parser.add_argument('--workers', type=integer(1), default=1,
                        help='processes (spawn); the numbers do not depend on it')
    parser.add_argument('--scheduler', default=None,
                        help='a Dask scheduler, tcp://HOST:PORT (default $%s): run the trials '
                        'on its workers instead; the numbers do not change' % SCHEDULER_ENV)
    parser.add_argument('--gamma', type=number(0.0), default=10.0,
                        help='DC regularisation weight (default 10)')
    parser.add_argument('--json', metavar='FILE', help='write the results as JSON')
    parser.add_argument('--plot', metavar='FILE.png', help='write Figure 1 (first trial)')
    parser.add_argument('--sweep', action='store_true',
                        help='also run the gamma sweep %s' % (SWEEP_GAMMAS,))
    parser.add_argument('--sweep-json', metavar='FILE',
                        help='sweep JSON (default: the --json name with _sweep)')
    parser.add_argument('--sweep-plot', metavar='FILE.png',
                        help='sweep PNG (default: the --plot name with _sweep)')
    parser.add_argument('--no-progress', '--quiet', dest='no_progress', action='store_true',
                        help='no progress bar (there is none either when stderr is not a '
                        'terminal)')
    group = parser.add_argument_group(
        'published mode', "departures of the authors' code from the paper (docs/numerics.md), "
        'all on by default in --mode published; each flag switches one off')
    helps = {
        'w_zero': 'use the model W in the design SDPs (theirs: W = 0)',
        'z1_published': "the paper's Z1 block [Sigma; L] and Upsilon = blkdiag(0, V)",
        'first_hull_dc': "DC and robust on each trial's hull (theirs: DC on the first "
                         "trial's hull with each trial's moments, robust on all 500 "
                         'Jacobians)',
        'normalise_n': 'statistics divided by N + 1 (theirs: N)',
        'read_iterate': 'a gain only when the solver reports optimal (theirs: read the '
                        'iterate whatever the status)',
        'nan_stable': 'a NaN run is unstable (theirs: stable)',
    }
    for name in DEPARTURES:
        group.add_argument('--' + DEPARTURE_FLAGS[name], dest='off_' + name,
                           action='store_true', help=helps[name])
    path = paper_protocol.PUBLISHED_PATH
    group.add_argument('--published-lmi', choices=sorted(paper_protocol.LMI_ASSEMBLIES),
                       default=path['lmi'], help='vertex LMI statement (theirs: 2x2; 3x3 is '
                       'the literal block with the B V^1/2 row)')
    group.add_argument('--published-chordal', choices=('on', 'off'), default='on',
                       help="Clarabel's chordal decomposition (theirs: on, the default)")
    group.add_argument('--published-tol', type=float, default=path['tol'],
                       help="Clarabel's tol_gap_abs, tol_gap_rel, tol_feas, tol_infeas_abs, "
                       'tol_infeas_rel (theirs: 1e-8)')
    return parser


def resolve_path(args, parser):
    """Return the published mode's solver path; its options need ``--mode published``."""
    path = {'lmi': args.published_lmi, 'chordal': args.published_chordal == 'on',
            'tol': args.published_tol}
    if args.mode != 'published' and path != paper_protocol.PUBLISHED_PATH:
        parser.error('--published-lmi, --published-chordal, --published-tol: apply to --mode '
                     'published only')
    try:
        return paper_protocol.check_path(path)
    except ValueError as error:
        parser.error(str(error))


def resolve_departures(args, parser):
    """Return ``{departure: bool}`` in force; departure flags need ``--mode published``."""
    departures = paper_protocol.default_departures(args.mode)
    for name in DEPARTURES:
        if getattr(args, 'off_' + name):
            if args.mode != 'published':
                parser.error('--%s: applies to --mode published only'
                             % DEPARTURE_FLAGS[name])
            departures[name] = False
    return departures


def sweep_path(explicit, base):
    """Return ``explicit``, else ``base`` with ``_sweep`` before its extension, else None."""
    if explicit:
        return explicit
    if not base:
        return None
    root, ext = os.path.splitext(base)
    return root + '_sweep' + ext


def run_trials(protocol, n_trials, workers, progress, scheduler=None):
    """
    Run the trials of ``protocol`` here, in ``workers`` processes, or on a Dask ``scheduler``.

    The trials go out in chunks, about eight per worker (:func:`split_trials`; on Dask give
    the cluster's worker threads, :func:`parallelism`); the outcomes do not depend on the
    split.

    Returns
    -------
    list of TrialOutcome
        In trial order.

    """
    chunks = paper_protocol.split_trials(n_trials, workers)
    results = run_tasks(paper_protocol.run_chunk, [(protocol, chunk) for chunk in chunks],
                        workers, progress, scheduler=scheduler,
                        units=[len(chunk) for chunk in chunks])
    return [outcome for chunk in results for outcome in chunk]


def controller_outcomes(outcomes, name, gamma):
    """Return the list of one controller's outcomes (``gamma`` selects the DC gain)."""
    if name == 'dc':
        return [outcome.dc[gamma] for outcome in outcomes]
    return [getattr(outcome, name) for outcome in outcomes]


def _gain_list(design):
    """Return a gain as nested lists (non-finite entries as None), or None."""
    if design is None or design.K is None:
        return None
    return [[float(v) if np.isfinite(v) else None for v in row] for row in design.K]


def controllers_of(outcomes):
    """Return the controllers of a run: :data:`CONTROLLERS`, and ``'ce'`` when it ran."""
    return CONTROLLERS + (('ce',) if outcomes and outcomes[0].ce is not None else ())


def build_report(args, protocol, outcomes, elapsed, workers):
    """Return the JSON object of the run at ``args.gamma``."""
    names = controllers_of(outcomes)
    summaries = {name: paper_protocol.summarise(controller_outcomes(outcomes, name, args.gamma))
                 for name in names}
    n_trials = len(outcomes)
    report = {
        'mode': args.mode,
        'vertices': protocol.vertices,
        'trials': n_trials,
        'seed': args.seed,
        'gamma': args.gamma,
        'stable_pct': {name: summaries[name]['stable_pct'] for name in names},
        'no_design_pct': {name: summaries[name]['no_design_pct'] for name in ('robust', 'dc')},
        'design_status': {name: summaries[name]['design_status'] for name in ('robust', 'dc')},
        'median_cost': {name: summaries[name]['median_cost'] for name in names},
        'cost_trials': {name: summaries[name]['cost_trials'] for name in names},
        'certified_pct': {name: summaries[name]['certified_pct'] for name in ('robust', 'dc')},
        'full_hull_certified_pct': {name: summaries[name]['full_hull_pct']
                                    for name in ('robust', 'dc')},
        'nan_only_stable': {name: summaries[name]['nan_only_stable'] for name in names},
        'by_basis': {name: summaries[name]['by_basis'] for name in names},
        'lqr_status': protocol.lqr.status,
        'gains': {'lqr': _gain_list(protocol.lqr)},
        'elapsed_s': elapsed,
        'workers': workers,
        'departures': dict(protocol.departures),
        'paper': dict(PAPER_TABLE1),
        'protocol': {'grid_points': paper_protocol.GRID_POINTS,
                     'grid_variance': paper_protocol.GRID_VARIANCE, 'steps': paper_protocol.STEPS,
                     'bound': paper_protocol.BOUND, 'model': protocol.model_name,
                     'model_params': dict(protocol.model_params),
                     'noise': 'common random numbers across the controllers of a trial',
                     'median_cost': 'median over the stable trials (finite runs) of the '
                                    "trial's mean x'Qx + u'Ru"},
        'notes': [],
    }
    if 'ce' in names:
        report['notes'].append(
            'ce: certainty equivalence, the naive baseline: one global linear least-squares '
            "model of the grid's transitions and its Riccati gain (scipy "
            'solve_discrete_are), no hull, no regulariser')
    if protocol.first_hull is not None:
        report['dc_first_hull_vertices'] = int(len(protocol.first_hull[0]))
    if args.mode == 'published':
        report['solver_path'] = dict(protocol.path)
        report['notes'].append(
            'published mode: gains are read as the authors did and are never certified '
            '(certified_pct is 0 by construction)')
        report['distance_to_paper'] = {
            name: {'pp': report['stable_pct'][name] - PAPER_TABLE1[name],
                   'se_pp': paper_protocol.difference_se_pct(
                       report['stable_pct'][name], n_trials, PAPER_TABLE1[name],
                       paper_protocol.PAPER_TRIALS)}
            for name in CONTROLLERS}
        report['notes'].append('distance_to_paper: ours minus Table 1 in percentage points; '
                               'se_pp = 100 sqrt(p (1 - p) / n + q (1 - q) / 1000), the '
                               'standard error of the difference of two proportions (ours '
                               'p of n trials, the q of Table 1 over 1000)')
        report['iterate_gains'] = {
            'robust': sum(1 for o in outcomes if o.robust.designed
                          and o.robust.status != 'optimal'),
            'dc': sum(1 for o in outcomes if o.dc[args.gamma].designed
                      and o.dc[args.gamma].status != 'optimal')}
    return report


def build_sweep_report(args, protocol, outcomes, elapsed, workers):
    """Return the JSON object of the gamma sweep."""
    rows = []
    for gamma in SWEEP_GAMMAS:
        summary = paper_protocol.summarise(controller_outcomes(outcomes, 'dc', gamma))
        rows.append(dict(gamma=gamma, **summary))
    references = {name: paper_protocol.summarise(controller_outcomes(outcomes, name, None))
                  for name in ('lqr', 'robust')}
    return {'mode': args.mode, 'trials': len(outcomes), 'seed': args.seed,
            'gammas': list(SWEEP_GAMMAS), 'dc': rows,
            'robust': references['robust'], 'lqr': references['lqr'],
            'elapsed_s': elapsed, 'workers': workers,
            'departures': dict(protocol.departures), 'paper': dict(PAPER_TABLE1)}


def _fmt(value, spec='%.1f'):
    """Format a number or '-' for None."""
    return '-' if value is None else spec % value


def format_table(report):
    """Return the human-readable summary table of a report."""
    def row(label, cells):
        return '%-24s' % label + ''.join('%15s' % cell for cell in cells)

    stable, no_design = report['stable_pct'], report['no_design_pct']
    names = [name for name in CONTROLLERS + ('ce',) if name in stable]
    titles = {'lqr': 'LQR', 'robust': 'robust', 'dc': 'DC', 'ce': 'CE'}
    lines = ['reproduce --mode %s --vertices %s --model %s: %d trials, seed %d, gamma %g, %d '
             'worker(s), %.1f s' % (report['mode'], report.get('vertices', 'jacobians'),
                                    report['protocol']['model'], report['trials'],
                                    report['seed'], report['gamma'], report['workers'],
                                    report['elapsed_s']),
             row('', (titles[name] for name in names)),
             row('stable %', (_fmt(stable[name]) for name in names)),
             row('no design %', ('-', _fmt(no_design['robust']), _fmt(no_design['dc']))),
             row('median cost (stable)',
                 (_fmt(report['median_cost'][name], '%.3f') for name in names))]
    if report['protocol']['model'] == paper_protocol.MODEL_NAME:
        lines.append(row('paper Table 1 stable %',
                         (_fmt(PAPER_TABLE1.get(name)) for name in names)))
    if 'distance_to_paper' in report:
        distance = report['distance_to_paper']
        lines.append(row('ours - paper (se), pp',
                         ('%+.1f (%.1f)' % (distance[name]['pp'], distance[name]['se_pp'])
                          for name in CONTROLLERS)))
    lines.append('design status: robust %s; dc %s' % (report['design_status']['robust'],
                                                      report['design_status']['dc']))
    for name in CONTROLLERS:
        cells = ['%s %d trials, %s %% stable' % (basis, row['trials'], _fmt(row['stable_pct']))
                 for basis, row in report.get('by_basis', {}).get(name, {}).items()]
        lines.append('by basis, %s: %s' % (name, '; '.join(cells) or 'no gain'))
    if report['mode'] == 'published':
        off = [name for name, on in report['departures'].items() if not on]
        lines.append('departures off: %s' % (', '.join(off) if off else 'none')
                     + '; gains never certified in this mode')
        path = report['solver_path']
        lines.append('solver path: %s vertex LMI, chordal decomposition %s, tolerances %g'
                     % (path['lmi'], 'on' if path['chordal'] else 'off', path['tol']))
    return '\n'.join(lines)


def format_sweep_table(sweep):
    """Return the human-readable table of the gamma sweep."""
    lines = ['gamma sweep (--mode %s, %d trials): robust stable %.1f %%, LQR stable %.1f %%'
             % (sweep['mode'], sweep['trials'], sweep['robust']['stable_pct'],
                sweep['lqr']['stable_pct']),
             '%8s %10s %12s %12s' % ('gamma', 'DC stable%', 'no design%', 'median cost')]
    for row in sweep['dc']:
        lines.append('%8g %10s %12s %12s' % (row['gamma'], _fmt(row['stable_pct']),
                                             _fmt(row['no_design_pct']),
                                             _fmt(row['median_cost'], '%.3f')))
    return '\n'.join(lines)


def main(argv=None):
    """Run the experiment; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    departures = resolve_departures(args, parser)
    path = resolve_path(args, parser)
    if args.vertices == 'learned' and args.mode == 'published':
        parser.error("--vertices learned: the published mode is the authors' notebook, on "
                     'the Jacobians; choose another --mode')
    try:
        _, model_params = model_from_arguments(args)
    except ValueError as error:
        parser.error(str(error))
    if args.model != paper_protocol.MODEL_NAME and (args.mode == 'published' or args.plot):
        parser.error("--model %s: --mode published and --plot (Figure 1) are the paper's plant's "
                     '(%s) only' % (args.model, paper_protocol.MODEL_NAME))
    if args.sweep_json and not args.sweep or args.sweep_plot and not args.sweep:
        parser.error('--sweep-json and --sweep-plot need --sweep')
    for option in ('plot', 'sweep_plot'):
        value = getattr(args, option)
        if value and not value.lower().endswith('.png'):
            parser.error('--%s: expected a .png file name but found %r'
                         % (option.replace('_', '-'), value))
    gammas = sorted(set([args.gamma] + (list(SWEEP_GAMMAS) if args.sweep else [])))
    workers = min(args.workers, args.trials)
    started = time.perf_counter()
    progress = Progress(args.trials, enabled=not args.no_progress)
    try:
        protocol = paper_protocol.prepare_protocol(args.mode, args.seed, gammas, departures,
                                                   path=path, vertices=args.vertices,
                                                   model_name=args.model,
                                                   model_params=model_params)
        scheduler = scheduler_address(args.scheduler)
        if scheduler is not None:
            workers = parallelism(workers, scheduler)  # the cluster's worker threads
        outcomes = run_trials(protocol, args.trials, workers, progress, scheduler)
    except SchedulerError as error:
        print('\nreproduce: %s' % error, file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('\nreproduce: interrupted', file=sys.stderr)
        return 130
    except Exception as error:  # a failing worker: report it, do not hide it
        print('\nreproduce: a trial failed: %s: %s' % (type(error).__name__, error),
              file=sys.stderr)
        return 1
    elapsed = time.perf_counter() - started
    report = build_report(args, protocol, outcomes, elapsed, workers)
    report['scheduler'] = scheduler
    if args.json:
        write_json(args.json, report)
    if args.plot:
        plot_figure1(args.plot, outcomes[0], args.gamma)
    print(format_table(report))
    if args.sweep:
        sweep = build_sweep_report(args, protocol, outcomes, elapsed, workers)
        json_path = sweep_path(args.sweep_json, args.json)
        plot_path = sweep_path(args.sweep_plot, args.plot)
        if json_path:
            write_json(json_path, sweep)
        if plot_path:
            plot_sweep(plot_path, sweep)
        print(format_sweep_table(sweep))
    return 0


if __name__ == '__main__':
    sys.exit(main())
