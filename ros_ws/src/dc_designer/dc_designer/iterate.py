"""
``iterate``: the iterative redesign loop, offline, on the true plant.

Usage::

    ros2 run dc_designer iterate [--seeds 20] [--redesigns 20] [--steps 500]
        [--k0 0,0] [--gamma 10] [--relax trim] [--formulation dc] [--window 0]
        [--model paper_example | --model linear --A a11,a12,.. --B b11,..]
        [--seed 0] [--workers 1] [--json FILE] [--plot FILE.png]
        [--accept none|simulate] [--accept-rollouts 64] [--accept-horizon 1000]
        [--yardstick-k K] [--yardstick-cost C] [--no-progress]

Each seed runs one closed loop from ``x0 = 0`` under ``K0``: a block of ``steps`` steps of
the plant (with its ``W`` and ``V`` noise), then a redesign from the recorded ``(x_k, u_k)``
(the newest ``window`` pairs, 0 = all) with the design core of the designer node
(:func:`dc_designer.design.design_from_data`), and so on for ``redesigns`` redesigns; the
plant never restarts. A new gain is applied only when the design returns one
(``has_gain``) and, with ``--accept simulate``, only the step towards it that passes the
acceptance test of :mod:`dc_designer.acceptance` (rollouts on the model from the newest
block's states, noise seeded apart from the plant's); a refusal of either kind keeps the
gain in force and is counted. A seed whose state
leaves ``|x|_inf < 100`` (or becomes non-finite) has diverged: it stops there and its
remaining blocks cost ``inf``.

Every seed draws its noise from ``np.random.SeedSequence([seed, seed_index])``, so the
numbers do not depend on ``--workers``. Exit status 0, 1 when a worker fails, 2 on bad
options, 130 when interrupted.
"""

import argparse
import concurrent.futures
from dataclasses import asdict, dataclass, field
import json
import multiprocessing
import os
import queue
import re
import sys
import time

from dc_designer.acceptance import (ACCEPT_MODES, AcceptanceConfig, certify_step_on_data,
                                    check_gain)
from dc_designer.design import design_from_data, DesignConfig, RELAXATIONS, VARIANTS
from dc_designer.progress import Progress
from dc_designer.sdp import FORMULATIONS
from dc_designer.workers import watch_parent
from dc_plant.models import make_model, MODELS
from dc_plant.simulation import simulate_closed_loop
import numpy as np

DIVERGENCE_BOUND = 100.0
# The yardstick of DESIGN.md section 4 for the paper's example (``python tools/yardstick.py``:
# 1000 trials of 500 steps, seed 0); quoted, not recomputed.
YARDSTICK_K = (-0.1026, -1.7815)
YARDSTICK_COST = 7.165
TARGET_TOLERANCE = 0.10
LIST_OPTIONS = ('--k0', '--A', '--B', '--yardstick-k')
NEGATIVE_LIST = re.compile(r'^-[0-9.]')
DIVERGED_HANDLING = (
    'cost_median_by_redesign, cost_p10_by_redesign and cost_p90_by_redesign count a seed '
    'that has diverged (in that block or earlier) as cost inf, written as null when the '
    'statistic itself is inf; cost_median_survivors_by_redesign is the median over the '
    'seeds still finite at the end of that block (null if none).')


@dataclass
class IterateSettings:
    """
    Options of one run (picklable: it travels to the worker processes).

    Attributes
    ----------
    model_name : str
        ``'paper_example'`` or ``'linear'``.
    model_params : dict
        ``make_model`` arguments (``A``, ``B`` as nested lists for ``linear``).
    k0 : list
        Initial gain, ``n_u`` rows of ``n_x``.
    seeds, redesigns, steps : int
        Closed loops, redesigns per loop, steps per block (``redesigns + 1`` blocks).
    gamma, formulation, relax, variant, backend :
        The :class:`~dc_designer.design.DesignConfig` fields.
    window : int
        Newest recorded pairs each redesign sees (0 = all).
    seed : int
        Base seed; seed ``i`` uses ``SeedSequence([seed, i])``.
    accept : {'none', 'simulate'}
        ``'simulate'``: a designed gain is applied only through the trust-region acceptance
        test of :mod:`dc_designer.acceptance` (its rollouts seeded by
        ``SeedSequence([seed, i, 1, redesign])``, apart from the plant's noise).
    accept_rollouts, accept_horizon : int
        Its rollouts and their length.

    """

    model_name: str = 'paper_example'
    model_params: dict = field(default_factory=dict)
    k0: list = field(default_factory=lambda: [[0.0, 0.0]])
    seeds: int = 20
    redesigns: int = 20
    steps: int = 500
    gamma: float = 10.0
    formulation: str = 'dc'
    relax: str = 'trim'
    variant: str = 'paper'
    backend: str = 'clarabel'
    window: int = 0
    seed: int = 0
    accept: str = 'none'
    accept_rollouts: int = 64
    accept_horizon: int = 1000

    def design_config(self):
        """Return the design settings of every redesign."""
        return DesignConfig(formulation=self.formulation, gamma=self.gamma, relax=self.relax,
                            variant=self.variant, backend=self.backend)

    def acceptance_config(self):
        """Return the acceptance test's settings (``None`` without one)."""
        if self.accept not in ACCEPT_MODES:
            raise ValueError('accept: expected one of %s but found %r'
                             % (', '.join(ACCEPT_MODES), self.accept))
        if self.accept == 'none':
            return None
        return AcceptanceConfig(rollouts=self.accept_rollouts, horizon=self.accept_horizon,
                                bound=DIVERGENCE_BOUND, starts=self.steps)

    def model(self):
        """Build the plant (and design) model."""
        return make_model(self.model_name, **self.model_params)


@dataclass
class SeedOutcome:
    """
    One closed loop's history.

    Attributes
    ----------
    index : int
        Seed index.
    cost_path : list of float
        Mean ``x'Qx + u'Ru`` of each block (``inf`` from the divergence on).
    K_path : list
        Gain in force in each block (``None`` after the divergence block).
    diverged_block : int or None
        Block in which the state left the bound.
    designs : list of dict
        Per redesign: ``status``, ``has_gain``, ``reason``, ``certified_scope``,
        ``discarded``, ``n_samples``, ``applied`` and, with an acceptance test, ``accept``
        (:meth:`dc_designer.acceptance.AcceptanceResult.to_json_dict`).
    design_times_s : list of float
        Wall time of each redesign (kept apart: it is the only non-reproducible output).

    """

    index: int
    cost_path: list
    K_path: list
    diverged_block: object
    designs: list
    design_times_s: list


def seed_rng(base_seed, index):
    """Return seed ``index``'s generator: ``SeedSequence([base_seed, index])``."""
    return np.random.default_rng(np.random.SeedSequence([int(base_seed), int(index)]))


def _design(X, U, model, config):
    """Run one redesign; a crash of the core is a refusal, never an escaping exception."""
    try:
        result = design_from_data(X, U, model, config)
    except Exception as error:  # noqa: B902 - any failure of the solver stack is a refusal
        return None, {'status': 'solver_error', 'has_gain': False,
                      'reason': '%s: %s' % (type(error).__name__, error),
                      'certified_scope': 'none', 'discarded': 0, 'n_samples': len(X)}, 0.0
    record = {'status': result.status, 'has_gain': bool(result.has_gain),
              'reason': result.reason, 'certified_scope': result.certified_scope,
              'discarded': int(result.discarded), 'n_samples': int(result.n_samples)}
    K = np.array(result.K, dtype=float) if result.has_gain else None
    return K, record, result.total_time_s


def run_seed(settings, index, report=None):
    """
    Run seed ``index``'s closed loop with its redesigns.

    Parameters
    ----------
    settings : IterateSettings
        The run's options.
    index : int
        Seed index (selects the noise).
    report : callable, optional
        Called with the number of blocks finished (or given up, on divergence).

    Returns
    -------
    SeedOutcome

    """
    model = settings.model()
    config = settings.design_config()
    acceptance = settings.acceptance_config()
    rng = seed_rng(settings.seed, index)
    n_blocks = settings.redesigns + 1
    K = np.array(settings.k0, dtype=float).reshape(model.n_u, model.n_x)
    x = np.zeros(model.n_x)
    X_parts, U_parts = [], []
    costs, gains, designs, times = [], [], [], []
    diverged_block = None
    for block in range(n_blocks):
        gains.append(K.tolist())
        run = simulate_closed_loop(model, K, settings.steps, rng, x0=x, trials=1,
                                   bound=DIVERGENCE_BOUND)
        costs.append(float(run.cost[0]))
        if not run.stable[0]:
            diverged_block = block
            remaining = n_blocks - block - 1
            costs.extend([float('inf')] * remaining)
            gains.extend([None] * remaining)
            if report:
                report(remaining + 1)
            break
        x = run.X[0, -1]
        X_parts.append(run.X[0, :-1])
        U_parts.append(run.U[0])
        if block < settings.redesigns:
            X_all, U_all = np.concatenate(X_parts), np.concatenate(U_parts)
            if settings.window:
                X_all, U_all = X_all[-settings.window:], U_all[-settings.window:]
            K_new, record, elapsed = _design(X_all, U_all, model, config)
            if K_new is not None and acceptance is not None:
                check = check_gain(
                    model, K, K_new, X_all, acceptance,
                    np.random.SeedSequence([settings.seed, index, 1, block]).generate_state(1)[0],
                    certify_step=certify_step_on_data(X_all, U_all, model, config))
                record['accept'] = check.to_json_dict()
                elapsed += check.elapsed_s
                K_new = check.K
            record['applied'] = K_new is not None
            designs.append(record)
            times.append(float(elapsed))
            if K_new is not None:
                K = K_new
        if report:
            report(1)
    return SeedOutcome(index=int(index), cost_path=costs, K_path=gains,
                       diverged_block=diverged_block, designs=designs, design_times_s=times)


_REPORT_QUEUE = None


def _init_worker(report_queue, parent_pid):
    """Keep the progress queue of this worker process; end it with its parent."""
    global _REPORT_QUEUE
    _REPORT_QUEUE = report_queue
    watch_parent(parent_pid)


def _run_seed_in_worker(settings, index):
    """Run one seed in a worker, reporting finished blocks through the queue."""
    return run_seed(settings, index, report=_REPORT_QUEUE.put)


def run_seeds(settings, workers=1, progress=None):
    """
    Run every seed, in this process or in ``workers`` spawned processes.

    Returns
    -------
    list of SeedOutcome
        In seed order; identical for any ``workers``.

    """
    update = progress.update if progress else None
    if workers == 1:
        return [run_seed(settings, index, update) for index in range(settings.seeds)]
    context = multiprocessing.get_context('spawn')
    report_queue = context.Queue()
    with concurrent.futures.ProcessPoolExecutor(
            max_workers=workers, mp_context=context, initializer=_init_worker,
            initargs=(report_queue, os.getpid())) as pool:
        futures = [pool.submit(_run_seed_in_worker, settings, index)
                   for index in range(settings.seeds)]
        try:
            pending = set(futures)
            while pending:
                done, pending = concurrent.futures.wait(pending, timeout=0.5)
                for future in done:
                    future.result()  # a worker's exception surfaces here
                _drain(report_queue, update)
            _drain(report_queue, update)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        outcomes = [future.result() for future in futures]
    return sorted(outcomes, key=lambda outcome: outcome.index)


def _drain(report_queue, update):
    """Pass every queued block count to ``update``."""
    while True:
        try:
            count = report_queue.get_nowait()
        except queue.Empty:
            return
        if update:
            update(count)


def _finite_or_none(value):
    """Return ``value`` as a float, or ``None`` when it is not finite."""
    value = float(value)
    return value if np.isfinite(value) else None


def _column_statistics(costs):
    """Return per-block median, 10 and 90 % points (inf counted) and survivors' median."""
    median, p10, p90, survivors = [], [], [], []
    for column in costs.T:
        # 'nearest' never interpolates between a finite cost and inf (which gives NaN).
        median.append(_finite_or_none(np.median(column)))
        p10.append(_finite_or_none(np.percentile(column, 10, method='nearest')))
        p90.append(_finite_or_none(np.percentile(column, 90, method='nearest')))
        finite = column[np.isfinite(column)]
        survivors.append(float(np.median(finite)) if finite.size else None)
    return median, p10, p90, survivors


def summarise(settings, outcomes, yardstick, elapsed_s, workers=1):
    """
    Return the ``--json`` object of a run.

    Parameters
    ----------
    settings : IterateSettings
        The run's options.
    outcomes : list of SeedOutcome
        In seed order.
    yardstick : dict or None
        ``{'K': ..., 'cost': ..., 'source': ...}``.
    elapsed_s : float
        Wall time of the run.
    workers : int
        Processes used (reported; the numbers do not depend on it).

    """
    costs = np.array([outcome.cost_path for outcome in outcomes], dtype=float)
    median, p10, p90, survivors = _column_statistics(costs)
    diverged = [outcome.index for outcome in outcomes if outcome.diverged_block is not None]
    by_redesign = [0] * settings.redesigns
    attempted = [0] * settings.redesigns
    by_acceptance = 0
    status_counts = {}
    for outcome in outcomes:
        for redesign, record in enumerate(outcome.designs):
            attempted[redesign] += 1
            if not record['applied']:
                by_redesign[redesign] += 1
            if record['has_gain'] and not record['applied']:
                by_acceptance += 1
            status_counts[record['status']] = status_counts.get(record['status'], 0) + 1
    times = [t for outcome in outcomes for t in outcome.design_times_s]
    final_median = median[-1] if median else None
    summary = {
        'seeds': settings.seeds,
        'redesigns': settings.redesigns,
        'steps': settings.steps,
        'divergences': len(diverged),
        'diverged_seeds': diverged,
        'divergence_blocks': {str(outcome.index): outcome.diverged_block
                              for outcome in outcomes if outcome.diverged_block is not None},
        'refusals': {'total': int(sum(by_redesign)), 'by_redesign': by_redesign,
                     'by_acceptance_test': by_acceptance,
                     'designs_by_redesign': attempted,
                     'status_counts': dict(sorted(status_counts.items()))},
        'diverged_handling': DIVERGED_HANDLING,
        'running_by_redesign': [int(n) for n in np.sum(np.isfinite(costs), axis=0)],
        'cost_median_by_redesign': median,
        'cost_p10_by_redesign': p10,
        'cost_p90_by_redesign': p90,
        'cost_median_survivors_by_redesign': survivors,
        'final_cost_median': final_median,
        'final_cost_median_survivors': survivors[-1] if survivors else None,
        'final_K': [_last_gain(outcome.K_path) for outcome in outcomes],
        'K_path': [outcome.K_path for outcome in outcomes],
        'cost_path': [[_finite_or_none(c) for c in outcome.cost_path] for outcome in outcomes],
        'designs': [outcome.designs for outcome in outcomes],
        'yardstick': yardstick,
        'target': _target(len(diverged), final_median, yardstick),
        'settings': dict(asdict(settings), workers=workers),
        'design_time_s': {'total': float(np.sum(times)) if times else 0.0,
                          'median': float(np.median(times)) if times else None,
                          'max': float(np.max(times)) if times else None},
        'elapsed_s': float(elapsed_s),
    }
    return summary


def evaluate_final_gains(settings, outcomes, trials, steps=500, seed=2024, yardstick_K=None):
    """
    Evaluate each seed's final gain in the yardstick's protocol (DESIGN.md section 4).

    ``trials`` closed loops of ``steps`` steps from ``x0 = 0`` with the model's noise, the
    same draws for every gain (``default_rng(seed)``), so the figures compare the gains, not
    the noise: the block costs of a running loop are noisy (a block is 500 steps of one
    trajectory), this is not.

    Returns
    -------
    dict
        ``trials``, ``steps``, ``seed``; ``per_seed``: ``stable_pct`` and ``median_cost``
        (over the stable trials) of each final gain; ``median_cost_over_seeds``,
        ``min_stable_pct``; and ``yardstick`` (the same for ``yardstick_K``) if given.

    """
    model = settings.model()

    def evaluate(K):
        run = simulate_closed_loop(model, np.asarray(K, dtype=float), steps,
                                   np.random.default_rng(seed), trials=trials,
                                   bound=DIVERGENCE_BOUND)
        stable = run.cost[run.stable]
        return {'stable_pct': float(100.0 * np.mean(run.stable)),
                'median_cost': float(np.median(stable)) if stable.size else None}

    per_seed = [evaluate(_last_gain(outcome.K_path)) for outcome in outcomes]
    costs = [entry['median_cost'] for entry in per_seed if entry['median_cost'] is not None]
    out = {'trials': int(trials), 'steps': int(steps), 'seed': int(seed), 'per_seed': per_seed,
           'median_cost_over_seeds': float(np.median(costs)) if costs else None,
           'min_stable_pct': min(entry['stable_pct'] for entry in per_seed)}
    if yardstick_K is not None:
        out['yardstick'] = evaluate(np.reshape(yardstick_K, (model.n_u, model.n_x)))
    return out


def _last_gain(path):
    """Return the last gain in force on a ``K_path`` (the one a diverged seed died with)."""
    return [gain for gain in path if gain is not None][-1]


def _target(divergences, final_median, yardstick):
    """Return the issue's target: no divergence, final median within 10 % of the yardstick."""
    if not yardstick or yardstick.get('cost') is None:
        return None
    limit = (1.0 + TARGET_TOLERANCE) * yardstick['cost']
    within = final_median is not None and final_median <= limit
    return {'zero_divergences': divergences == 0, 'final_cost_limit': limit,
            'final_within_tolerance': bool(within), 'met': bool(within and divergences == 0)}


def write_plot(summary, path):
    """
    Write the cost path and the gains' path in the K plane to ``path`` (PNG, Agg).

    Left: median cost per redesign with the 10-90 % band over seeds (diverged seeds
    counted as inf, so the band opens to the top of the axis), the survivors' median and the
    yardstick. Right: one line per seed through its gains (entries 1 and 2 of ``K``), ``K0``
    marked by a circle, the yardstick gain by a star.
    """
    import matplotlib

    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    def series(values):
        return np.array([np.nan if v is None else v for v in values], dtype=float)

    blocks = np.arange(summary['redesigns'] + 1)
    median = series(summary['cost_median_by_redesign'])
    p10 = series(summary['cost_p10_by_redesign'])
    p90 = series(summary['cost_p90_by_redesign'])
    survivors = series(summary['cost_median_survivors_by_redesign'])
    yardstick = summary.get('yardstick') or {}
    fig, (left, right) = plt.subplots(1, 2, figsize=(12, 5))
    finite = np.concatenate([v[np.isfinite(v)] for v in (median, p10, p90, survivors)])
    top = np.max(finite) * 2.0 if finite.size else 1.0
    left.fill_between(blocks, p10, np.where(np.isnan(p90) & ~np.isnan(p10), top, p90),
                      color='tab:blue', alpha=0.2, label='10-90 % over seeds')
    left.plot(blocks, median, 'o-', color='tab:blue', label='median (diverged = inf)')
    if summary['divergences']:
        left.plot(blocks, survivors, '--', color='tab:blue', label='median of survivors')
    if yardstick.get('cost') is not None:
        left.axhline(yardstick['cost'], color='tab:red', linestyle=':',
                     label='yardstick %.3f' % yardstick['cost'])
        finite = np.append(finite, yardstick['cost'])
    if finite.size and np.min(finite) > 0 and np.max(finite) / np.min(finite) > 20:
        left.set_yscale('log')
    left.set_xlabel('redesign number (block b runs the gain of redesign b)')
    left.set_ylabel("block mean of x'Qx + u'Ru")
    settings = summary['settings']
    left.set_title('%d seeds, %d steps per block, %s gamma=%g relax=%s window=%s accept=%s: '
                   '%d diverged'
                   % (summary['seeds'], summary['steps'], settings['formulation'],
                      settings['gamma'], settings['relax'], settings['window'] or 'all',
                      settings.get('accept', 'none'), summary['divergences']),
                   fontsize=8)
    running = np.sum([[c is not None for c in path] for path in summary['cost_path']], axis=0)
    seeds_axis = left.twinx()
    seeds_axis.step(blocks, running, where='mid', color='tab:gray', linewidth=1.0,
                    label='seeds not diverged')
    seeds_axis.set_ylim(0, 1.05 * summary['seeds'])
    seeds_axis.set_ylabel('seeds not diverged (grey)', color='tab:gray')
    left.legend(fontsize=8)
    for index, path_k in enumerate(summary['K_path']):
        gains = np.array([np.ravel(g)[:2] for g in path_k if g is not None])
        diverged = index in summary['diverged_seeds']
        right.plot(gains[:, 0], gains[:, 1], '.-', linewidth=0.8, markersize=3,
                   color='tab:gray' if diverged else None, alpha=0.8)
        right.plot(gains[-1, 0], gains[-1, 1], 'x' if diverged else 's', markersize=4,
                   color='k' if diverged else 'tab:green')
    k0 = np.ravel(settings['k0'])[:2]
    right.plot(k0[0], k0[1], 'o', color='k', markersize=9, fillstyle='none', label='K0')
    if yardstick.get('K') is not None:
        star = np.ravel(yardstick['K'])[:2]
        right.plot(star[0], star[1], '*', color='tab:red', markersize=16,
                   label='yardstick gain')
    right.plot([], [], 's', color='tab:green', markersize=4, label='final gain')
    if summary['divergences']:
        right.plot([], [], 'x', color='k', markersize=4, label='diverged (gain in force)')
    right.set_xlabel('K[0]')
    right.set_ylabel('K[1]')
    right.set_title('gains in force, one line per seed', fontsize=9)
    right.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _numbers(text, name):
    """Parse a comma-separated list of finite numbers for option ``name``."""
    try:
        values = [float(item) for item in text.split(',') if item.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            '%s: expected comma-separated numbers but found %r' % (name, text)) from None
    if not values or not np.all(np.isfinite(values)):
        raise argparse.ArgumentTypeError(
            '%s: expected finite comma-separated numbers but found %r' % (name, text))
    return values


def _typed(name, kind, minimum):
    """Return an argparse type: ``kind`` at least ``minimum``."""
    def convert(text):
        try:
            value = kind(text)
        except ValueError:
            raise argparse.ArgumentTypeError('%s: expected a number but found %r'
                                             % (name, text)) from None
        if not np.isfinite(value) or value < minimum:
            raise argparse.ArgumentTypeError('%s: expected a value >= %s but found %r'
                                             % (name, minimum, text))
        return value
    return convert


def build_parser():
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='iterate',
        description='Iterative redesign offline on the true plant: blocks of closed loop, '
                    'a redesign from the recorded data after each, over several seeds.')
    parser.add_argument('--seeds', type=_typed('--seeds', int, 1), default=20)
    parser.add_argument('--redesigns', type=_typed('--redesigns', int, 0), default=20)
    parser.add_argument('--steps', type=_typed('--steps', int, 1), default=500,
                        help='steps per block (default 500)')
    parser.add_argument('--k0', type=lambda t: _numbers(t, '--k0'), default=[0.0, 0.0],
                        help='initial gain, row-major, comma-separated (default 0,0)')
    parser.add_argument('--gamma', type=_typed('--gamma', float, 0.0), default=10.0)
    parser.add_argument('--relax', choices=RELAXATIONS, default='trim')
    parser.add_argument('--formulation', choices=FORMULATIONS, default='dc')
    parser.add_argument('--variant', choices=VARIANTS, default='paper')
    parser.add_argument('--backend', choices=('clarabel', 'cvxpy'), default='clarabel')
    parser.add_argument('--window', type=_typed('--window', int, 0), default=0,
                        help='newest recorded pairs each redesign sees (0 = all)')
    parser.add_argument('--model', choices=sorted(MODELS), default='paper_example')
    parser.add_argument('--A', type=lambda t: _numbers(t, '--A'),
                        help='linear model A, row-major (with --model linear)')
    parser.add_argument('--B', type=lambda t: _numbers(t, '--B'),
                        help='linear model B, row-major (with --model linear)')
    parser.add_argument('--seed', type=_typed('--seed', int, 0), default=0,
                        help='base seed; seed i draws from SeedSequence([seed, i])')
    parser.add_argument('--workers', type=_typed('--workers', int, 1), default=1,
                        help='processes (spawn); the numbers do not depend on it')
    parser.add_argument('--accept', choices=ACCEPT_MODES, default='none',
                        help="'simulate': apply a design only through the trust-region "
                        'acceptance test on the model (default none)')
    parser.add_argument('--accept-rollouts', type=_typed('--accept-rollouts', int, 1),
                        default=64, help='rollouts per candidate (default 64)')
    parser.add_argument('--accept-horizon', type=_typed('--accept-horizon', int, 1),
                        default=1000, help='steps per rollout (default 1000)')
    parser.add_argument('--evaluate-trials', type=_typed('--evaluate-trials', int, 0),
                        default=1000, help='evaluate each final gain (and the yardstick '
                        'gain) over this many trials of the yardstick protocol, common '
                        'noise (default 1000; 0 = off)')
    parser.add_argument('--json', metavar='FILE', help='write the results as JSON')
    parser.add_argument('--plot', metavar='FILE.png', help='write the cost and gain paths')
    parser.add_argument('--yardstick-k', type=lambda t: _numbers(t, '--yardstick-k'),
                        help='yardstick gain (default for paper_example: %s)'
                        % ','.join(str(k) for k in YARDSTICK_K))
    parser.add_argument('--yardstick-cost', type=_typed('--yardstick-cost', float, 0.0),
                        help='yardstick cost (default for paper_example: %g)'
                        % YARDSTICK_COST)
    parser.add_argument('--no-progress', action='store_true', help='no progress bar')
    return parser


def settings_from_args(args, parser):
    """Return the :class:`IterateSettings` of parsed ``args`` (``parser.error`` if bad)."""
    if args.model == 'linear':
        if args.A is None or args.B is None:
            parser.error('--model linear: expected --A and --B (row-major, comma-separated)')
        params = {'A': args.A, 'B': args.B}
    else:
        if args.A is not None or args.B is not None:
            parser.error('--A, --B: apply to --model linear only')
        params = {}
    try:
        model = make_model(args.model, **dict(params))
    except ValueError as error:
        parser.error(str(error))
    if model.name == 'linear':
        params = {'A': model.A.tolist(), 'B': model.B.tolist()}
    if len(args.k0) != model.n_u * model.n_x:
        parser.error('--k0: expected %d values (n_u=%d rows of n_x=%d) but found %d'
                     % (model.n_u * model.n_x, model.n_u, model.n_x, len(args.k0)))
    settings = IterateSettings(
        model_name=args.model, model_params=params,
        k0=np.reshape(args.k0, (model.n_u, model.n_x)).tolist(), seeds=args.seeds,
        redesigns=args.redesigns, steps=args.steps, gamma=args.gamma,
        formulation=args.formulation, relax=args.relax, variant=args.variant,
        backend=args.backend, window=args.window, seed=args.seed, accept=args.accept,
        accept_rollouts=args.accept_rollouts, accept_horizon=args.accept_horizon)
    try:
        settings.design_config()
        settings.acceptance_config()
    except ValueError as error:
        parser.error(str(error))
    return settings


def resolve_yardstick(args, model_name):
    """Return the yardstick entry: the options, else the quoted values for paper_example."""
    quoted = model_name == 'paper_example'
    K = args.yardstick_k if args.yardstick_k is not None else (
        list(YARDSTICK_K) if quoted else None)
    cost = args.yardstick_cost if args.yardstick_cost is not None else (
        YARDSTICK_COST if quoted else None)
    if K is None and cost is None:
        return None
    given = args.yardstick_k is not None or args.yardstick_cost is not None
    source = ('command line (quoted values fill what is not given)' if given else
              'DESIGN.md section 4 via tools/yardstick.py (1000 trials x 500 steps, seed 0); '
              'quoted, not recomputed')
    return {'K': K, 'cost': cost, 'source': source}


def join_negative_lists(argv):
    """
    Return ``argv`` with ``--k0 -0.1,-1`` rewritten as ``--k0=-0.1,-1``.

    argparse takes a value that starts with ``-`` and is not a plain number for an option;
    the list options of this tool often start with a minus sign.
    """
    out = []
    argv = list(argv)
    index = 0
    while index < len(argv):
        item = argv[index]
        if item in LIST_OPTIONS and index + 1 < len(argv) and \
                NEGATIVE_LIST.match(argv[index + 1]):
            out.append('%s=%s' % (item, argv[index + 1]))
            index += 2
            continue
        out.append(item)
        index += 1
    return out


def main(argv=None):
    """Parse the options, run the seeds, write the JSON and plot, print a summary."""
    parser = build_parser()
    args = parser.parse_args(join_negative_lists(sys.argv[1:] if argv is None else argv))
    settings = settings_from_args(args, parser)
    yardstick = resolve_yardstick(args, settings.model_name)
    # Redesigns slow down as the data grow (window 0), so the estimate runs low.
    progress = Progress(settings.seeds * (settings.redesigns + 1), unit='blocks',
                        enabled=not args.no_progress, width=24)
    started = time.perf_counter()
    try:
        outcomes = run_seeds(settings, args.workers, progress)
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except Exception as error:  # noqa: B902 - a worker's failure ends the run with status 1
        print('failed: %s: %s' % (type(error).__name__, error), file=sys.stderr)
        return 1
    summary = summarise(settings, outcomes, yardstick, time.perf_counter() - started,
                        workers=args.workers)
    if args.evaluate_trials:
        summary['final_gain_evaluation'] = evaluate_final_gains(
            settings, outcomes, args.evaluate_trials,
            yardstick_K=(yardstick or {}).get('K'))
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump(summary, handle, indent=1, allow_nan=False)
        print('wrote %s' % args.json, file=sys.stderr)
    if args.plot:
        write_plot(summary, args.plot)
        print('wrote %s' % args.plot, file=sys.stderr)
    print(format_summary(summary))
    return 0


def format_summary(summary):
    """Return a short text table of the cost path, divergences and refusals."""
    def cell(value):
        return 'inf' if value is None else '%.3f' % value

    last = summary['redesigns']
    marks = sorted({b for b in (0, 5, 10, 20, last) if b <= last})
    lines = ['block   median(inf counted)  median(survivors)  refusals(after block)']
    for b in marks:
        # refusals of the redesign after block b (none after the last block)
        refused = summary['refusals']['by_redesign'][b] if b < last else '-'
        lines.append('%5d   %19s  %17s  %s'
                     % (b, cell(summary['cost_median_by_redesign'][b]),
                        cell(summary['cost_median_survivors_by_redesign'][b]), refused))
    lines.append('divergences %d of %d seeds %s; refusals %d of %d designs (%d by the '
                 'acceptance test); %.0f s'
                 % (summary['divergences'], summary['seeds'], summary['diverged_seeds'],
                    summary['refusals']['total'],
                    sum(summary['refusals']['designs_by_redesign']),
                    summary['refusals']['by_acceptance_test'], summary['elapsed_s']))
    evaluation = summary.get('final_gain_evaluation')
    if evaluation:
        line = ('final gains in the yardstick protocol (%d trials from x0 = 0, common '
                'noise): the least stable one stable in %.1f %% of trials, median cost over '
                'seeds %s'
                % (evaluation['trials'], evaluation['min_stable_pct'],
                   cell(evaluation['median_cost_over_seeds'])))
        if evaluation.get('yardstick'):
            line += ' (yardstick gain: %s)' % cell(evaluation['yardstick']['median_cost'])
        lines.append(line)
    if summary['target'] is not None:
        lines.append('target (no divergence, final median <= %.3f): %s'
                     % (summary['target']['final_cost_limit'],
                        'met' if summary['target']['met'] else 'not met'))
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
