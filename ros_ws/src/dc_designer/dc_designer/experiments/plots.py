"""
The figures of the offline tools and the live demo, as PNG files (matplotlib, no display).

The only module that imports matplotlib; its object-oriented API (``Figure``) needs no
backend and no global state, so plotting from a worker thread or a test is safe.
"""

import os

from dc_designer.experiments.protocol import BOUND, CONTROLLERS
from dc_plant.model.models import PaperExample
from matplotlib import colormaps
from matplotlib.figure import Figure
import numpy as np

CONTROLLER_TITLES = {'lqr': 'LQR (about the origin)', 'robust': 'robust LQR',
                     'dc': 'data-conforming'}
# Marker styles of the paper's Figure 1.
TRAJECTORY_STYLE = {
    'lqr': {'marker': 'x', 'color': 'red'},
    'robust': {'marker': 'D', 'color': 'gold', 'markeredgecolor': 'darkgoldenrod'},
    'dc': {'marker': '^', 'color': 'hotpink', 'markeredgecolor': 'mediumvioletred'},
}


def plot_figure1(path, outcome, gamma):
    """
    Write the paper's Figure 1 for one trial to ``path`` (PNG, matplotlib Agg).

    Three panels (LQR, robust, DC): the grid's ``(A(1,2), B(2,1))`` as blue circles and the
    same parameters along each controller's closed loop. Trajectory points outside a window
    around the grid (the grid's range widened by one span on each side) are drawn on its
    edge and counted in the title.
    """
    grid_a, grid_b = PaperExample.scheduling_parameters(outcome.grid[0])
    x_window, y_window = _window(grid_a), _window(grid_b, margin=0.25)
    figure = Figure(figsize=(15, 4.8))
    axes = figure.subplots(1, 3, sharey=True)
    keys = {'lqr': 'lqr', 'robust': 'robust', 'dc': ('dc', gamma)}
    verdicts = {'lqr': outcome.lqr, 'robust': outcome.robust, 'dc': outcome.dc[gamma]}
    for axis, name in zip(axes, CONTROLLERS):
        axis.plot(grid_a, grid_b, 'o', markerfacecolor='none', color='tab:blue',
                  markersize=4, alpha=0.6, label='grid points')
        title = CONTROLLER_TITLES[name] + (' (gamma = %g)' % gamma if name == 'dc' else '')
        trajectory = outcome.trajectories.get(keys[name])
        verdict = verdicts[name]
        if trajectory is None:
            title += '\nno design (%s)' % verdict.status
        else:
            X = trajectory[0][1:]
            # The states up to the first one that leaves the stability bound (or is NaN).
            inside = np.all(np.isfinite(X), axis=1) & (np.max(np.abs(np.nan_to_num(
                X, nan=np.inf)), axis=1) < BOUND)
            steps = int(np.argmin(inside)) if not inside.all() else len(X)
            X = X[:steps]
            a, b = PaperExample.scheduling_parameters(X)
            outside = ((a < x_window[0]) | (a > x_window[1]) | (b < y_window[0])
                       | (b > y_window[1]))
            style = dict(TRAJECTORY_STYLE[name])
            marker, color = style.pop('marker'), style.pop('color')
            axis.plot(np.clip(a, *x_window), np.clip(b, *y_window), linestyle='none',
                      marker=marker, color=color, markersize=4, label='closed loop', **style)
            if steps == len(inside):
                title += '\nstable, %d steps' % steps
            else:
                title += '\n%s: |x| >= %g or NaN at step %d' % (
                    'stable by the NaN rule' if verdict.stable else 'unstable',
                    BOUND, steps + 1)
            if np.any(outside):
                title += ', %d clipped to the window' % int(outside.sum())
        axis.set_xlim(*x_window)
        axis.set_ylim(*y_window)
        axis.set_title(title, fontsize=10)
        axis.set_xlabel('A(1,2) = 0.1 + 0.5 x2')
        axis.grid(alpha=0.3)
        axis.legend(loc='lower right', fontsize=8)
    axes[0].set_ylabel('B(2,1) = 0.1 + 0.25 tanh x1')
    figure.suptitle('Distribution shift of the scheduling parameters, trial %d' % outcome.index)
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def plot_sweep(path, sweep):
    """Write the gamma sweep (stable % and median cost against gamma) to ``path`` (PNG)."""
    gammas = [row['gamma'] for row in sweep['dc']]
    figure = Figure(figsize=(11, 4.2))
    left, right = figure.subplots(1, 2)
    left.plot(gammas, [row['stable_pct'] for row in sweep['dc']], 'o-', color='hotpink',
              label='DC')
    left.axhline(sweep['robust']['stable_pct'], color='gold', linestyle='--', label='robust')
    left.axhline(sweep['lqr']['stable_pct'], color='red', linestyle=':', label='LQR')
    left.set_ylabel('stable trials (%)')
    left.set_ylim(-2, 102)
    costs = [np.nan if row['median_cost'] is None else row['median_cost']
             for row in sweep['dc']]
    right.plot(gammas, costs, 'o-', color='hotpink', label='DC')
    if sweep['robust']['median_cost'] is not None:
        right.axhline(sweep['robust']['median_cost'], color='gold', linestyle='--',
                      label='robust')
    right.set_ylabel('median cost over the stable trials')
    for axis in (left, right):
        axis.set_xscale('symlog', linthresh=0.1)
        axis.set_xlabel('gamma')
        axis.grid(alpha=0.3)
        axis.legend(fontsize=8)
    figure.suptitle('gamma sweep, --mode %s, %d trials' % (sweep['mode'], sweep['trials']))
    figure.tight_layout()
    figure.savefig(path, dpi=110)


def plot_grid_sweep(path, table, settings):
    """
    Write a sweep's aggregate (``sweep`` CLI) to ``path`` (PNG).

    One column per vertex mode; per model, a row of stable percentages and a row of median
    costs against gamma: a line per relaxation for DC, the robust gain of the same
    relaxation as a dashed level.
    """
    models, columns = settings['models'], settings['vertices']
    colours = dict(zip(settings['relaxations'], colormaps['tab10'].colors))
    figure = Figure(figsize=(5.5 * len(columns), 3.4 * 2 * len(models)))
    axes = np.atleast_2d(figure.subplots(2 * len(models), len(columns), squeeze=False))
    for m, model in enumerate(models):
        for v, vertices in enumerate(columns):
            stable_axis, cost_axis = axes[2 * m, v], axes[2 * m + 1, v]
            for relaxation in settings['relaxations']:
                rows = [row for row in table if (row['model'], row['vertices'],
                                                 row['relaxation']) == (model, vertices,
                                                                        relaxation)]
                dc = [row for row in rows if row['formulation'] == 'dc']
                gammas = [float(row['gamma']) for row in dc]
                colour = colours[relaxation]
                if dc:
                    stable_axis.errorbar(gammas, [row['stable_pct'] for row in dc],
                                         yerr=[row['stable_se_pp'] for row in dc], fmt='o-',
                                         color=colour, capsize=2, label='DC, %s' % relaxation)
                    cost_axis.plot(gammas, [np.nan if row['median_cost'] is None
                                            else row['median_cost'] for row in dc], 'o-',
                                   color=colour, label='DC, %s' % relaxation)
                for row in rows:
                    if row['formulation'] == 'robust':
                        stable_axis.axhline(row['stable_pct'], color=colour, linestyle='--',
                                            linewidth=1, label='robust, %s' % relaxation)
                        if row['median_cost'] is not None:
                            cost_axis.axhline(row['median_cost'], color=colour, linestyle='--',
                                              linewidth=1)
            stable_axis.set_ylim(-2, 102)
            stable_axis.set_ylabel('stable trials (%)')
            cost_axis.set_ylabel('median cost (stable trials)')
            stable_axis.set_title('%s, %s vertices' % (model, vertices), fontsize=10)
            for axis in (stable_axis, cost_axis):
                axis.set_xscale('symlog', linthresh=0.1)
                # gamma >= 0: no room for the negative half of the symlog axis.
                axis.set_xlim(-0.02, 1.5 * max(settings['gammas']) + 0.02)
                axis.set_xlabel('gamma')
                axis.grid(alpha=0.3)
            stable_axis.legend(fontsize=7)
    trials = settings['trials'] * len(settings['seeds'])
    figure.suptitle('sweep: %d trials per point (error bars: one binomial standard error)'
                    % trials)
    figure.tight_layout()
    figure.savefig(path, dpi=100)


def _window(values, margin=1.0):
    """Return ``(low, high)``: the range of ``values`` widened by ``margin`` spans."""
    low, high = float(np.min(values)), float(np.max(values))
    span = max(high - low, 1e-3)
    return low - margin * span, high + margin * span


def plot_iterate(summary, path):
    """
    Write the cost path and the gains' path in the K plane to ``path`` (PNG, Agg).

    Left: median cost per redesign with the 10-90 % band over seeds (diverged seeds
    counted as inf, so the band opens to the top of the axis), the survivors' median and the
    yardstick. Right: one line per seed through its gains (entries 1 and 2 of ``K``), ``K0``
    marked by a circle, the yardstick gain by a star.
    """
    def series(values):
        return np.array([np.nan if v is None else v for v in values], dtype=float)

    blocks = np.arange(summary['redesigns'] + 1)
    median = series(summary['cost_median_by_redesign'])
    p10 = series(summary['cost_p10_by_redesign'])
    p90 = series(summary['cost_p90_by_redesign'])
    survivors = series(summary['cost_median_survivors_by_redesign'])
    yardstick = summary.get('yardstick') or {}
    fig = Figure(figsize=(12, 5))
    left, right = fig.subplots(1, 2)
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


def plot_live_run(path, blocks, steps, states, redesign_steps, title='', scheduling=True):
    """
    Write the live demo's figure: parameter (or state) scatter per block, state trajectory.

    Parameters
    ----------
    path : str
        PNG file to write (its directory is created).
    blocks : list of (str, ndarray (N_i, 2))
        Label and recorded states of each block (paper example: two states).
    steps : ndarray, shape (N,)
        Step numbers of the trajectory.
    states : ndarray, shape (N, n_x)
        The recorded states.
    redesign_steps : list of int
        Steps at which a redesign was called (vertical lines).
    title : str
        Figure title.
    scheduling : bool
        Scatter the paper example's scheduling parameters; else the first two states.

    """
    figure = Figure(figsize=(12, 4.8))
    left, right = figure.subplots(1, 2)
    colours = colormaps['viridis'](np.linspace(0.0, 0.9, max(len(blocks), 1)))
    for (label, X), colour in zip(blocks, colours):
        if len(X):
            a, b = PaperExample.scheduling_parameters(X) if scheduling else (X[:, 0], X[:, 1])
            left.scatter(a, b, s=6, alpha=0.6, color=colour, label=label)
    if scheduling:
        left.set_xlabel('A(1,2) = 0.1 + 0.5 x2')
        left.set_ylabel('B(2,1) = 0.1 + 0.25 tanh x1')
        left.set_title('parameters visited, per block')
    else:
        left.set_xlabel('x1')
        left.set_ylabel('x2')
        left.set_title('states visited (x1, x2), per block')
    if blocks:
        left.legend(fontsize=8, markerscale=2)
    states = np.atleast_2d(states)
    for j in range(states.shape[1] if states.size else 0):
        right.plot(steps, states[:, j], lw=0.7, label='x%d' % (j + 1))
    for index, step in enumerate(redesign_steps):
        right.axvline(step, color='k', ls='--', lw=0.8,
                      label='redesign' if index == 0 else None)
    right.set_xlabel('step k')
    right.set_ylabel('state')
    right.set_title('state trajectory')
    right.legend(fontsize=8)
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    figure.savefig(path, dpi=110)


def plot_supervisor_trace(path, trace):
    """
    Write the supervisor's revert trace: ``max_i |x_i|`` per step and the gain in force.

    Three panels: the whole run (log scale), the steps around the switch and the revert
    (linear, one marker per step), and the gain in force.

    Parameters
    ----------
    path : str
        PNG file to write (its directory is created).
    trace : dict
        :func:`dc_designer.harness.supervisor_trace.analyse`'s result: ``steps``,
        ``max_abs_x_per_step``, ``gain_in_force``, ``trigger``, ``state_bound``,
        ``switch_step``, ``revert_step``.

    """
    figure = Figure(figsize=(10, 7.5))
    run_axis, zoom, gains = figure.subplots(3, 1, height_ratios=[2, 2, 1])
    steps = np.asarray(trace['steps'])
    size = np.asarray(trace['max_abs_x_per_step'])
    switch, revert = trace['switch_step'], trace['revert_step']
    near = (steps >= switch - 15) & (steps <= revert + 25)
    run_axis.semilogy(steps, np.maximum(size, 1e-4), lw=0.8, label='max |x_i|')
    zoom.plot(steps[near], size[near], marker='.', lw=0.8, label='max |x_i|, one dot per step')
    for axis in (run_axis, zoom):
        axis.axhline(trace['trigger'], color='tab:orange', ls='--', lw=1,
                     label='trigger %g (margin x bound)' % trace['trigger'])
        axis.axhline(trace['state_bound'], color='tab:red', lw=1,
                     label='stated bound %g' % trace['state_bound'])
    for axis in (run_axis, zoom, gains):
        axis.axvline(switch, color='k', ls=':', lw=1)
        axis.axvline(revert, color='tab:green', ls='-.', lw=1)
    run_axis.set_ylabel('max |x_i| (log)')
    run_axis.set_title('a diverging gain pushed at step %d (dotted), reverted at step %d '
                       '(dash-dot): %d steps later, largest |x_i| %.3g'
                       % (switch, revert, revert - switch, trace['max_abs_x']))
    run_axis.legend(fontsize=8, loc='lower right')
    zoom.set_ylabel('max |x_i|')
    zoom.legend(fontsize=8, loc='upper right')
    bad = np.array([gain == 'K_bad' for gain in trace['gain_in_force']], dtype=float)
    gains.step(steps, bad, where='post', color='k', lw=1)
    gains.set_yticks([0, 1], ['K_start', 'K_bad'])
    gains.set_ylim(-0.3, 1.3)
    gains.set_xlabel('step k')
    gains.set_ylabel('gain in force')
    figure.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    figure.savefig(path, dpi=110)


def plot_affine(path, report, gamma):
    """
    Write each design's linear cost against its two-stage cost (the ``affine`` study).

    One pair of markers per design joined by a line, and the yardstick gain's and the best
    affine policy's costs as horizontal lines when the report has them.
    """
    rows = [row for row in report['rows'] if 'linear' in row]
    figure = Figure(figsize=(6.4, 4.2))
    axis = figure.subplots()
    linear = [row['linear']['median_cost'] for row in rows]
    affine = [row['affine']['median_cost'] for row in rows]
    for index, (a, b) in enumerate(zip(linear, affine)):
        axis.plot([index, index], [a, b], color='0.7', lw=1)
    axis.scatter(range(len(rows)), linear, marker='o', label='linear design (K, 0)')
    axis.scatter(range(len(rows)), affine, marker='v',
                 label='two-stage (K, u_bar); u_bar = 0 where not applied')
    yardstick = report.get('yardstick')
    if yardstick:
        axis.axhline(yardstick['linear_median_cost'], ls='--', color='k', lw=1,
                     label='best linear gain %.3f' % yardstick['linear_median_cost'])
        axis.axhline(yardstick['best_affine']['median_cost'], ls=':', color='k', lw=1,
                     label='best affine policy %.3f' % yardstick['best_affine']['median_cost'])
    finite = [value for value in linear + affine if np.isfinite(value)]
    if finite:
        axis.set_ylim(*_window(finite, margin=0.1))
    axis.set_xlabel('design (grid trial); unstable designs off the chart')
    axis.set_ylabel('median cost, %d trials x %d steps' % (report['trials'], report['steps']))
    axis.set_title('%s: two-stage u_bar after the DC gain (gamma %g)'
                   % (report['model'], gamma))
    axis.legend(fontsize=7)
    figure.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    figure.savefig(path, dpi=120)
