"""
``affine``: the paper's two-stage extension (a constant input ``u_bar``) against the linear design.

Usage::

    ros2 run dc_designer affine [--model paper_example] [--designs 20] [--trials 1000]
        [--yardstick-k=-0.1026,-1.7815] [--search-evaluations 150] [--json F] [--plot F.png]

For each of ``--designs`` grids of the reproduction protocol (``docs/numerics.md`` §10,
grid trial ``t`` of ``--seed``) it designs the data-conforming gain (``--mode``, default the
``fixedpoint`` relaxation, ``gamma = 10``), runs stage two on it
(:func:`dc_designer.core.affine.design_offset`: the mean model, then the guard's paired model
rollouts from ``x0 = 0``) and evaluates the linear policy ``(K, 0)`` and the affine one
``(K, u_bar)`` in the yardstick's protocol: ``--trials`` closed loops of ``--steps`` steps of
the true plant from ``x0 = 0``, the same noise for both (common random numbers, seed
``--seed``), median cost over the trials when stable in all (mean cost beside).

With ``--yardstick-k`` (the best linear gain, ``tools/yardstick.py``), the same run also
measures the headroom an affine term has: the yardstick gain's cost, the best affine policy a
Nelder-Mead search over ``(K, u_bar)`` from ``(K_yardstick, 0)`` finds on the same trials, and
stage two run on the yardstick gain (grid 0's data, ``Sigma`` the Lyapunov covariance of the
linearisation at the origin). The share of the headroom found is
``(cost(K, 0) - cost(K, u_bar)) / (cost(K, 0) - best affine cost)``.

Exit status 0; 1 on bad options.
"""

import argparse
import json
import sys
import time

from dc_designer.core.acceptance import AcceptanceConfig
from dc_designer.core.affine import design_offset, origin_covariance
from dc_designer.core.full_design import design_from_data
from dc_designer.experiments.arguments import integer, join_negative_lists, number_list
from dc_designer.experiments.plots import plot_affine
from dc_designer.experiments.progress import Progress
from dc_designer.experiments.protocol import design_seed, project_config, sample_grid
from dc_plant.model.models import make_model, MODELS
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
from scipy.optimize import minimize

GAMMA = 10.0


def policy_cost(model, K, u_bar, trials, steps, seed):
    """
    Return ``(median cost, mean cost, stable fraction)`` of ``u = K x + u_bar + v``.

    The yardstick's protocol: ``trials`` closed loops from ``x0 = 0`` on the noise of
    ``default_rng(seed)``; the costs are ``inf`` unless the policy is stable in every trial.
    """
    run = simulate_closed_loop(model, np.asarray(K, dtype=float).reshape(model.n_u, model.n_x),
                               steps, np.random.default_rng(seed), trials=trials,
                               offset=np.asarray(u_bar, dtype=float).reshape(model.n_u))
    stable = float(np.mean(run.stable))
    if stable < 1.0:
        return float('inf'), float('inf'), stable
    return float(np.median(run.cost)), float(np.mean(run.cost)), stable


def best_affine(model, K, trials, steps, seed, evaluations):
    """
    Return the best ``(K, u_bar)`` a Nelder-Mead search from ``(K, 0)`` finds, and its cost.

    The search minimises the yardstick cost (median, ``inf`` unless stable in every trial) of
    the affine policy over ``K`` and ``u_bar`` together, on the same trials throughout.
    """
    n = model.n_u * model.n_x
    start = np.concatenate([np.ravel(K), np.zeros(model.n_u)])

    def cost(theta):
        return policy_cost(model, theta[:n], theta[n:], trials, steps, seed)[0]

    simplex = [start] + [start + np.eye(len(start))[i] * (0.05 if i < n else -0.1)
                         for i in range(len(start))]
    result = minimize(cost, start, method='Nelder-Mead',
                      options={'maxfev': evaluations, 'initial_simplex': np.array(simplex),
                               'xatol': 1e-3, 'fatol': 1e-4})
    theta = result.x
    return (theta[:n].reshape(model.n_u, model.n_x), theta[n:], float(result.fun),
            int(result.nfev))


def _acceptance(steps):
    return AcceptanceConfig(rollouts=300, horizon=steps, starts=1)


def design_row(model, trial, args):
    """Design, run stage two and evaluate grid ``trial``: one JSON row."""
    X, U = sample_grid(model, args.seed, trial)
    started = time.perf_counter()
    result = design_from_data(X, U, model, project_config(args.mode, 'dc', GAMMA,
                                                          design_seed(args.seed, trial)))
    row = {'trial': trial, 'design_status': result.status, 'basis': result.basis,
           'design_s': time.perf_counter() - started}
    if not result.has_gain:
        return row
    offset = design_offset(model, result.K, result.Sigma, model.V, X, U, GAMMA,
                           np.zeros((1, model.n_x)), _acceptance(args.steps),
                           seed=design_seed(args.seed, trial))
    linear = policy_cost(model, result.K, np.zeros(model.n_u), args.trials, args.steps,
                         args.seed)
    affine = policy_cost(model, result.K, offset.u_bar, args.trials, args.steps, args.seed)
    row.update(K=result.K.tolist(), offset=offset.to_json_dict(),
               linear={'median_cost': linear[0], 'mean_cost': linear[1], 'stable': linear[2]},
               affine={'median_cost': affine[0], 'mean_cost': affine[1], 'stable': affine[2]})
    return row


def yardstick_rows(model, K, args):
    """Return the yardstick gain's linear, stage-two and best-affine figures (same trials)."""
    K = np.asarray(K, dtype=float).reshape(model.n_u, model.n_x)
    X, U = sample_grid(model, args.seed, 0)
    Sigma = origin_covariance(model, K, model.V, model.W)
    offset = design_offset(model, K, Sigma, model.V, X, U, GAMMA, np.zeros((1, model.n_x)),
                           _acceptance(args.steps), seed=args.seed)
    linear = policy_cost(model, K, np.zeros(model.n_u), args.trials, args.steps, args.seed)
    stage_two = policy_cost(model, K, offset.u_bar, args.trials, args.steps, args.seed)
    started = time.perf_counter()
    K_best, u_best, cost_best, evaluations = best_affine(model, K, args.trials, args.steps,
                                                         args.seed, args.search_evaluations)
    headroom = linear[0] - cost_best
    return {'K': K.tolist(), 'linear_median_cost': linear[0], 'linear_mean_cost': linear[1],
            'offset': offset.to_json_dict(), 'stage_two_median_cost': stage_two[0],
            'stage_two_mean_cost': stage_two[1],
            'best_affine': {'K': K_best.tolist(), 'u_bar': u_best.tolist(),
                            'median_cost': cost_best, 'evaluations': evaluations,
                            'elapsed_s': time.perf_counter() - started},
            'headroom': headroom,
            'share_found': ((linear[0] - stage_two[0]) / headroom if headroom > 0 else None)}


def summarise(rows):
    """Return the aggregate over the designs with a gain."""
    done = [row for row in rows if 'linear' in row
            and np.isfinite(row['linear']['median_cost'])]
    linear = np.array([row['linear']['median_cost'] for row in done])
    affine = np.array([row['affine']['median_cost'] for row in done])
    gain = linear - affine
    applied = [row for row in done if row['offset']['status'] == 'applied']
    return {'designs': len(rows),
            'with_gain': sum('linear' in row for row in rows),
            'stable_linear': len(done), 'applied': len(applied),
            'statuses': {status: sum(row['offset']['status'] == status for row in done)
                         for status in sorted({row['offset']['status'] for row in done})},
            'median_linear_cost': float(np.median(linear)) if done else None,
            'median_affine_cost': float(np.median(affine)) if done else None,
            'median_improvement': float(np.median(gain)) if done else None,
            'mean_improvement': float(np.mean(gain)) if done else None,
            'worse': int(np.sum(gain < 0)), 'largest_loss': float(max(0.0, -gain.min()))
            if done else 0.0,
            'mean_cost_worse': sum(row['affine']['mean_cost'] > row['linear']['mean_cost']
                                   for row in done)}


def parse_arguments(argv):
    """Parse the options."""
    parser = argparse.ArgumentParser(prog='affine', description=__doc__.split('\n')[1])
    parser.add_argument('--model', choices=sorted(MODELS.keys() - {'linear'}),
                        default='paper_example')
    parser.add_argument('--designs', type=integer(1), default=20)
    parser.add_argument('--trials', type=integer(1), default=1000)
    parser.add_argument('--steps', type=integer(1), default=500)
    parser.add_argument('--seed', type=integer(0), default=0)
    parser.add_argument('--mode', default='fixedpoint',
                        help='the DC design: none (strict) or a relaxation (default '
                        '%(default)s)')
    parser.add_argument('--yardstick-k', type=number_list,
                        help='the best linear gain, comma-separated row-major: also measure '
                        'the headroom (best affine policy by a local search)')
    parser.add_argument('--search-evaluations', type=integer(1), default=150)
    parser.add_argument('--json', help='write the report here')
    parser.add_argument('--plot', help='write a PNG here')
    parser.add_argument('--quiet', action='store_true')
    return parser.parse_args(join_negative_lists(argv, ('--yardstick-k',)))


def main(argv=None):
    """Run the study and print the table."""
    args = parse_arguments(sys.argv[1:] if argv is None else argv)
    model = make_model(args.model)
    if args.yardstick_k is not None and len(args.yardstick_k) != model.n_u * model.n_x:
        print('affine: --yardstick-k: expected %d numbers but found %d'
              % (model.n_u * model.n_x, len(args.yardstick_k)), file=sys.stderr)
        return 1
    started = time.perf_counter()
    progress = Progress(args.designs, 'designs', enabled=not args.quiet)
    rows = []
    for trial in range(args.designs):
        rows.append(design_row(model, trial, args))
        progress.update(trial + 1)
    report = {'model': model.name, 'designs': args.designs, 'trials': args.trials,
              'steps': args.steps, 'seed': args.seed, 'mode': args.mode, 'gamma': GAMMA,
              'rows': rows, 'summary': summarise(rows)}
    if args.yardstick_k is not None:
        report['yardstick'] = yardstick_rows(model, args.yardstick_k, args)
    report['elapsed_s'] = time.perf_counter() - started
    print_report(report)
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump(report, handle, indent=1)
    if args.plot:
        plot_affine(args.plot, report, GAMMA)
    return 0


def print_report(report):
    """Print the per-design table and the summary."""
    print('%s: %d designs, each evaluated on %d trials x %d steps (seed %d)'
          % (report['model'], report['designs'], report['trials'], report['steps'],
             report['seed']))
    print('%5s %-14s %9s %9s %9s %9s %9s'
          % ('trial', 'stage two', 'u_bar', 'linear', 'affine', 'lin mean', 'aff mean'))
    for row in report['rows']:
        if 'linear' not in row:
            print('%5d no gain (%s)' % (row['trial'], row['design_status']))
            continue
        print('%5d %-14s %9s %9.3f %9.3f %9.3f %9.3f' % (
            row['trial'], row['offset']['status'],
            ','.join('%.3f' % v for v in row['offset']['u_bar']),
            row['linear']['median_cost'], row['affine']['median_cost'],
            row['linear']['mean_cost'], row['affine']['mean_cost']))
    print('summary: %s' % json.dumps(report['summary']))
    yardstick = report.get('yardstick')
    if yardstick:
        print('yardstick gain: linear %.4f, stage two %.4f (u_bar %s, %s), best affine %.4f '
              '(K %s, u_bar %s, %d evaluations); headroom %.4f, share found %s'
              % (yardstick['linear_median_cost'], yardstick['stage_two_median_cost'],
                 yardstick['offset']['u_bar'], yardstick['offset']['status'],
                 yardstick['best_affine']['median_cost'], yardstick['best_affine']['K'],
                 yardstick['best_affine']['u_bar'], yardstick['best_affine']['evaluations'],
                 yardstick['headroom'], yardstick['share_found']))


if __name__ == '__main__':
    sys.exit(main())
