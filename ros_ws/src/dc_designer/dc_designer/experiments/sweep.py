"""
``sweep``: the Monte Carlo protocol over a grid of settings, one row per trial; resumable.

Usage::

    ros2 run dc_designer sweep --out DIR [--models paper_example,paper_actuator]
        [--gammas 0,0.1,1,10,100] [--relaxations none,soft,trim]
        [--vertices jacobians,learned] [--formulations robust,dc] [--seeds 0]
        [--trials 100] [--chunk 10] [--workers N | --scheduler tcp://HOST:PORT] [--quiet]

A *cell* is one (model, relaxation, vertex mode, seed). Its trials are those of the protocol
(:mod:`dc_designer.experiments.protocol`): trial ``i`` of a cell is trial ``i`` of
``reproduce --mode R --vertices V --model M --seed S`` (relaxation ``none`` is the strict
mode), the same grid, noise and designs, so a row can be checked against that run. Every trial
designs each formulation (the DC gain at every gamma) and simulates them on common noise; a
row is one controller of one trial: its settings, design status, gain, stable, cost and wall
times.

A *task* is ``--chunk`` consecutive trials of a cell. As each task finishes, its rows are
written to ``DIR/parts/`` (atomically: a part file is whole or absent), so a sweep that was
interrupted (Ctrl-C, a killed process, a lost machine) and is run again with the same
options computes only the missing tasks. ``DIR/sweep.json`` holds the grid; a run with other
settings on the same directory is refused (exit 2) rather than mixing two sweeps.

Once every task is in: ``DIR/trials.csv`` (every row, in grid order), ``DIR/aggregate.csv``
and ``DIR/aggregate.md`` (per model, relaxation, vertices, formulation and gamma: trials,
designed, stable and certified percentages, the standard error of the stable one, the median
cost over the stable trials and the median design time) and ``DIR/sweep.png``. The numbers do
not depend on ``--workers``, ``--scheduler`` or ``--chunk``; only the wall-time columns do.

Exit status 0; 1 when a task failed or the scheduler cannot be reached (the rows saved so
far stay); 2 on bad options or a directory that holds another sweep; 130 when interrupted.
"""

import argparse
import csv
import functools
import glob
import hashlib
import importlib
import importlib.metadata
import io
import json
import math
import os
import re
import sys
import time

from dc_designer.core.relaxations import relaxation_names
from dc_designer.experiments import protocol as paper_protocol
from dc_designer.experiments.arguments import integer, number_list
from dc_designer.experiments.parallel import report_progress, run_tasks
from dc_designer.experiments.plots import plot_grid_sweep
from dc_designer.experiments.progress import Progress
from dc_designer.experiments.scheduler import scheduler_address, SCHEDULER_ENV, SchedulerError
from dc_designer.recording.datafiles import save_json, save_text
from dc_plant.model.models import check_model_name
import numpy as np

FORMAT = 'dc-control sweep 1'
# The relaxation 'none' is the protocol's strict mode.
RELAXATIONS = relaxation_names()
FORMULATIONS = ('lqr', 'robust', 'dc', 'ce')
COLUMNS = ('model', 'relaxation', 'vertices', 'seed', 'trial', 'formulation', 'gamma',
           'status', 'designed', 'basis', 'certified', 'stable', 'cost', 'K', 'design_s',
           'simulate_s')
# The columns that depend on the machine and its load, not on the settings.
TIMING_COLUMNS = ('design_s', 'simulate_s')
GROUP_COLUMNS = ('model', 'relaxation', 'vertices', 'formulation', 'gamma')
AGGREGATE_COLUMNS = GROUP_COLUMNS + ('trials', 'designed_pct', 'stable_pct', 'stable_se_pp',
                                     'certified_pct', 'median_cost', 'cost_trials',
                                     'median_design_s')
# The settings that define a sweep (a directory holds one).
SETTINGS = ('models', 'gammas', 'relaxations', 'vertices', 'formulations', 'seeds', 'trials',
            'chunk')
DEFAULTS = {'models': ('paper_example', 'paper_actuator'),
            'gammas': (0.0, 0.1, 1.0, 10.0, 100.0), 'relaxations': ('none', 'soft', 'trim'),
            'vertices': ('jacobians', 'learned'), 'formulations': ('robust', 'dc'),
            'seeds': (0,), 'trials': 100, 'chunk': 10}


# What computes a row: a sweep's rows must all come from one version of it.
CODE_PACKAGES = ('dc_common', 'dc_designer.core', 'dc_plant.model')
CODE_MODULES = ('dc_designer.experiments.protocol', 'dc_designer.experiments.sweep')
CODE_LIBRARIES = ('numpy', 'scipy', 'cvxpy', 'clarabel')


class SweepError(ValueError):
    """The sweep's directory or settings cannot be used; the message says why."""


@functools.lru_cache(maxsize=1)
def code_identity():
    """
    Return the identity of the code that computes a row, as a dict.

    ``sources_sha256``: the SHA-256 of the Python sources of :data:`CODE_PACKAGES` and
    :data:`CODE_MODULES` (each file's name and bytes, in sorted order); ``libraries``: the
    installed versions of :data:`CODE_LIBRARIES`. A sweep records it and every task returns
    its worker's, so rows of two versions (a resumed sweep after an update, a worker host
    with another installation) are refused, not mixed.
    """
    files = []
    for name in CODE_PACKAGES:
        for root in importlib.import_module(name).__path__:
            for path in glob.glob(os.path.join(root, '**', '*.py'), recursive=True):
                files.append((name + ':' + os.path.relpath(path, root).replace(os.sep, '/'),
                              path))
    files.extend((name, importlib.import_module(name).__file__) for name in CODE_MODULES)
    digest = hashlib.sha256()
    for label, path in sorted(files):
        with open(path, 'rb') as handle:
            digest.update(label.encode() + b'\0' + handle.read() + b'\0')
    libraries = {}
    for name in CODE_LIBRARIES:
        try:
            libraries[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            libraries[name] = None
    return {'sources_sha256': digest.hexdigest(), 'libraries': libraries}


def mode_of(relaxation):
    """Return the protocol mode of ``relaxation`` (``'none'`` is ``'strict'``)."""
    return 'strict' if relaxation == 'none' else relaxation


def check_settings(settings):
    """
    Return the settings with every list a tuple, or raise ``SweepError`` naming the bad one.

    Parameters
    ----------
    settings : dict
        The keys of :data:`SETTINGS`.

    """
    settings = dict(settings)
    missing = [key for key in SETTINGS if key not in settings]
    if missing:
        raise SweepError('settings: missing %s' % ', '.join(missing))
    for key in ('models', 'gammas', 'relaxations', 'vertices', 'formulations', 'seeds'):
        values = tuple(settings[key])
        if not values:
            raise SweepError('%s: expected at least one value' % key)
        if len(set(values)) != len(values):
            raise SweepError('%s: expected distinct values but found %s' % (key, list(values)))
        settings[key] = values
    for name in settings['models']:
        try:
            check_model_name(name)
        except ValueError as error:
            raise SweepError('models: %s' % error) from None
    settings['gammas'] = tuple(float(gamma) for gamma in settings['gammas'])
    if not all(math.isfinite(gamma) and gamma >= 0 for gamma in settings['gammas']):
        raise SweepError('gammas: expected finite numbers >= 0 but found %s'
                         % list(settings['gammas']))
    choices = {'relaxations': RELAXATIONS, 'vertices': paper_protocol.VERTICES,
               'formulations': FORMULATIONS}
    for key, allowed in choices.items():
        unknown = [value for value in settings[key] if value not in allowed]
        if unknown:
            raise SweepError('%s: expected values among %s but found %s'
                             % (key, ', '.join(allowed), ', '.join(map(str, unknown))))
    if not all(isinstance(seed, int) and seed >= 0 for seed in settings['seeds']):
        raise SweepError('seeds: expected integers >= 0 but found %s' % list(settings['seeds']))
    for key in ('trials', 'chunk'):
        if not isinstance(settings[key], int) or settings[key] < 1:
            raise SweepError('%s: expected an integer >= 1 but found %r' % (key, settings[key]))
    return settings


def cells_of(settings):
    """
    Return ``(cells, skipped)`` of the grid, in grid order.

    A cell is ``(model, relaxation, vertices, seed)``. A combination the protocol refuses
    (the scenario relaxation with learned vertices) is skipped: ``skipped`` lists it with the
    protocol's reason.
    """
    cells, skipped = [], []
    for model in settings['models']:
        for relaxation in settings['relaxations']:
            for vertices in settings['vertices']:
                reason = _refusal(model, relaxation, vertices)
                if reason:
                    skipped.append({'model': model, 'relaxation': relaxation,
                                    'vertices': vertices, 'reason': reason})
                    continue
                cells.extend((model, relaxation, vertices, seed) for seed in settings['seeds'])
    return cells, skipped


def _refusal(model, relaxation, vertices):
    """Return why the protocol refuses the combination, or '' (it prepares a run to see)."""
    try:
        paper_protocol.prepare_protocol(mode_of(relaxation), 0, (), vertices=vertices,
                                        model_name=model)
    except ValueError as error:
        return str(error)
    return ''


def tasks_of(settings, cells):
    """Return the tasks ``(cell, start, stop)``: ``chunk`` trials of each cell, in order."""
    trials, chunk = settings['trials'], settings['chunk']
    return [(cell, start, min(trials, start + chunk))
            for cell in cells for start in range(0, trials, chunk)]


def task_file(task):
    """Return the part file name of ``task`` (a model class name is made file-safe)."""
    (model, relaxation, vertices, seed), start, stop = task
    safe = re.sub(r'[^A-Za-z0-9_.-]', '_', model)
    return '%s__%s__%s__seed%d__trials%06d-%06d.csv' % (
        safe, relaxation, vertices, seed, start, stop)


def rows_per_trial(settings):
    """Return the rows of one trial: one per formulation, the DC one per gamma."""
    return sum(len(settings['gammas']) if name == 'dc' else 1
               for name in settings['formulations'])


def run_sweep_task(cell, start, stop, gammas, formulations):
    """
    Run trials ``start .. stop - 1`` of ``cell`` and return their rows (the unit of work).

    Parameters
    ----------
    cell : tuple
        ``(model, relaxation, vertices, seed)``.
    start, stop : int
        The trials.
    gammas : tuple of float
        The DC weights.
    formulations : tuple of str
        The controllers to report (:data:`FORMULATIONS`).

    Returns
    -------
    dict
        ``rows``: one per controller and trial, with the keys of :data:`COLUMNS`; ``code``:
        this process's :func:`code_identity`.

    """
    model_name, relaxation, vertices, seed = cell
    protocol = paper_protocol.prepare_protocol(
        mode_of(relaxation), seed, gammas if 'dc' in formulations else (), vertices=vertices,
        model_name=model_name)
    model = protocol.model()
    rows = []
    for trial in range(start, stop):
        outcome = paper_protocol.run_trial(model, protocol, trial)
        for name in formulations:
            if name == 'dc':
                named = [(gamma, outcome.dc[gamma]) for gamma in protocol.gammas]
            else:
                named = [(None, getattr(outcome, name))]
            for gamma, result in named:
                rows.append({
                    'model': model_name, 'relaxation': relaxation, 'vertices': vertices,
                    'seed': seed, 'trial': trial, 'formulation': name, 'gamma': gamma,
                    'status': result.status, 'designed': result.designed,
                    'basis': result.basis, 'certified': result.certified,
                    'stable': result.stable, 'cost': result.cost, 'K': result.K,
                    'design_s': result.design_s, 'simulate_s': outcome.simulate_s})
        report_progress(1)
    return {'rows': rows, 'code': code_identity()}


def _cell_text(value):
    """Return a row value as CSV text that reads back exactly (floats by ``repr``)."""
    if value is None:
        return ''
    if isinstance(value, bool):
        return 'true' if value else 'false'
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, tuple):
        return json.dumps([[None if not math.isfinite(v) else v for v in line]
                           for line in value])
    return str(value)


def rows_csv(rows):
    """Return ``rows`` as CSV text with the header :data:`COLUMNS`."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator='\n')
    writer.writerow(COLUMNS)
    for row in rows:
        writer.writerow([_cell_text(row[column]) for column in COLUMNS])
    return buffer.getvalue()


def read_rows(path):
    """
    Return the rows of a sweep CSV as dicts of text.

    Raises
    ------
    SweepError
        The header is not :data:`COLUMNS`.

    """
    with open(path, newline='') as handle:
        reader = csv.reader(handle)
        header = next(reader, None)
        if tuple(header or ()) != COLUMNS:
            raise SweepError('%s: expected the columns %s but found %s'
                             % (path, ','.join(COLUMNS), header))
        return [dict(zip(COLUMNS, line)) for line in reader]


class SweepDirectory:
    """
    The files of one sweep: ``sweep.json``, ``parts/``, and the tables when complete.

    Parameters
    ----------
    path : str
        The directory (created if absent).
    settings : dict
        Checked settings (:func:`check_settings`).

    Raises
    ------
    SweepError
        The directory holds a sweep of other settings, naming the first that differs, or
        one computed by other code (:func:`code_identity`).

    """

    def __init__(self, path, settings):
        self.path = path
        self.settings = settings
        self.code = code_identity()
        self.parts = os.path.join(path, 'parts')
        manifest = os.path.join(path, 'sweep.json')
        record = {key: list(value) if isinstance(value, tuple) else value
                  for key, value in settings.items()}
        if os.path.exists(manifest):
            with open(manifest) as handle:
                existing = json.load(handle)
            if existing.get('format') != FORMAT:
                raise SweepError('--out %s: sweep.json is not a %r file' % (path, FORMAT))
            for key in SETTINGS:
                if existing.get(key) != record[key]:
                    raise SweepError(
                        '--out %s holds a sweep with other settings (%s: %s there, %s here); '
                        'give the same options to resume it, or another --out'
                        % (path, key, existing.get(key), record[key]))
            if existing.get('code') != self.code:
                raise SweepError(
                    '--out %s holds rows computed by other code (%s there, %s here): a '
                    'resumed sweep would mix two versions; give another --out'
                    % (path, existing.get('code'), self.code))
        else:
            os.makedirs(path, exist_ok=True)
            save_json(manifest, dict(format=FORMAT, columns=list(COLUMNS), code=self.code,
                                     **record))
        os.makedirs(self.parts, exist_ok=True)

    def done(self, task):
        """Return whether ``task``'s part file is there with all its rows."""
        path = os.path.join(self.parts, task_file(task))
        if not os.path.exists(path):
            return False
        expected = (task[2] - task[1]) * rows_per_trial(self.settings)
        try:
            return len(read_rows(path)) == expected
        except (SweepError, csv.Error, UnicodeDecodeError):
            return False

    def save(self, task, result):
        """
        Write a task's rows (:func:`run_sweep_task`'s result) to its part file, atomically.

        Raises
        ------
        SweepError
            The rows were computed by other code than this sweep's (another installation
            on a worker's host); nothing is written.

        """
        if result['code'] != self.code:
            raise SweepError('task %s was computed by other code (%s) than this sweep (%s): '
                             'install the same version on every worker host'
                             % (task_file(task), result['code'], self.code))
        save_text(os.path.join(self.parts, task_file(task)), rows_csv(result['rows']))

    def rows(self, tasks):
        """Return the rows of ``tasks`` (all done), as text, in task order."""
        rows = []
        for task in tasks:
            rows.extend(read_rows(os.path.join(self.parts, task_file(task))))
        return rows


def _number(text):
    """Return a CSV number, NaN for an empty cell."""
    return float(text) if text not in ('', 'nan') else float('nan')


def aggregate(rows):
    """
    Return the aggregate rows (:data:`AGGREGATE_COLUMNS`) of sweep rows, in first-seen order.

    Per group, percentages are of the group's trials (all seeds); ``stable_se_pp`` is the
    binomial standard error ``100 sqrt(p (1 - p) / n)``; ``median_cost`` is over the stable
    trials with a finite cost (``None`` if none), ``cost_trials`` how many.
    """
    groups = {}
    for row in rows:
        groups.setdefault(tuple(row[column] for column in GROUP_COLUMNS), []).append(row)
    table = []
    for key, members in groups.items():
        n = len(members)
        stable = [row['stable'] == 'true' for row in members]
        costs = [_number(row['cost']) for row, ok in zip(members, stable) if ok]
        costs = [cost for cost in costs if math.isfinite(cost)]
        design_s = [_number(row['design_s']) for row in members]
        stable_pct = 100.0 * sum(stable) / n
        table.append(dict(zip(GROUP_COLUMNS, key), **{
            'trials': n,
            'designed_pct': 100.0 * sum(row['designed'] == 'true' for row in members) / n,
            'stable_pct': stable_pct,
            'stable_se_pp': paper_protocol.binomial_se_pct(stable_pct, n),
            'certified_pct': 100.0 * sum(row['certified'] == 'true' for row in members) / n,
            'median_cost': float(np.median(costs)) if costs else None,
            'cost_trials': len(costs),
            'median_design_s': float(np.nanmedian(design_s)) if any(
                math.isfinite(value) for value in design_s) else None}))
    return table


def aggregate_csv(table):
    """Return the aggregate table as CSV."""
    buffer = io.StringIO()
    writer = csv.writer(buffer, lineterminator='\n')
    writer.writerow(AGGREGATE_COLUMNS)
    for row in table:
        writer.writerow(['' if row[column] is None else
                         repr(row[column]) if isinstance(row[column], float) else row[column]
                         for column in AGGREGATE_COLUMNS])
    return buffer.getvalue()


def aggregate_markdown(table):
    """Return the aggregate table as Markdown (one line per group)."""
    def fmt(value, spec):
        return '-' if value is None else spec % value

    lines = ['| model | relaxation | vertices | formulation | gamma | trials | designed % | '
             'stable % (se) | certified % | median cost | median design s |',
             '|---|---|---|---|---|---|---|---|---|---|---|']
    for row in table:
        lines.append('| %s | %s | %s | %s | %s | %d | %.0f | %.0f (%.1f) | %.0f | %s | %s |' % (
            row['model'], row['relaxation'], row['vertices'], row['formulation'],
            row['gamma'] or '-', row['trials'], row['designed_pct'], row['stable_pct'],
            row['stable_se_pp'], row['certified_pct'], fmt(row['median_cost'], '%.3f'),
            fmt(row['median_design_s'], '%.3f')))
    return '\n'.join(lines) + '\n'


def _names(text):
    """Return the comma-separated names of ``text`` (an argparse type)."""
    names = tuple(item.strip() for item in text.split(',') if item.strip())
    if not names:
        raise argparse.ArgumentTypeError('expected comma-separated names but found %r' % text)
    return names


def _seeds(text):
    """Return the comma-separated seeds of ``text`` (integers >= 0)."""
    try:
        return tuple(integer(0)(item.strip()) for item in text.split(',') if item.strip())
    except argparse.ArgumentTypeError as error:
        raise argparse.ArgumentTypeError('expected comma-separated integers >= 0 (%s)'
                                         % error) from None


def _listed(values):
    return ','.join(str(value) for value in values)


def build_parser():
    """Return the argument parser of ``sweep``."""
    parser = argparse.ArgumentParser(
        prog='sweep', description='The Monte Carlo protocol over a grid of plants, gammas, '
        'relaxations, vertex modes, formulations and seeds: one row per trial, an aggregate '
        'table and a plot; an interrupted sweep run again computes only the missing rows.')
    parser.add_argument('--out', required=True, metavar='DIR',
                        help='the sweep directory (resumed when it holds this sweep)')
    parser.add_argument('--models', type=_names, default=DEFAULTS['models'],
                        help='plants (default %s)' % _listed(DEFAULTS['models']))
    parser.add_argument('--gammas', type=number_list, default=DEFAULTS['gammas'],
                        help='DC weights (default %s)' % _listed(DEFAULTS['gammas']))
    parser.add_argument('--relaxations', type=_names, default=DEFAULTS['relaxations'],
                        help='among %s; none is the strict mode (default %s)'
                        % (', '.join(RELAXATIONS), _listed(DEFAULTS['relaxations'])))
    parser.add_argument('--vertices', type=_names, default=DEFAULTS['vertices'],
                        help='among %s (default %s)' % (', '.join(paper_protocol.VERTICES),
                                                        _listed(DEFAULTS['vertices'])))
    parser.add_argument('--formulations', type=_names, default=DEFAULTS['formulations'],
                        help='among %s; ce is the certainty-equivalence baseline (default %s)'
                        % (', '.join(FORMULATIONS), _listed(DEFAULTS['formulations'])))
    parser.add_argument('--seeds', type=_seeds, default=DEFAULTS['seeds'],
                        help='root seeds, one cell each (default 0)')
    parser.add_argument('--trials', type=integer(1), default=DEFAULTS['trials'],
                        help='trials per cell (default %(default)s)')
    parser.add_argument('--chunk', type=integer(1), default=DEFAULTS['chunk'],
                        help='trials per task, the unit that is saved and resumed (default '
                        '%(default)s)')
    parser.add_argument('--workers', type=integer(1), default=1,
                        help='processes (spawn); the numbers do not depend on it')
    parser.add_argument('--scheduler', default=None,
                        help='a Dask scheduler, tcp://HOST:PORT (default $%s): run the tasks '
                        'on its workers instead; the numbers do not change' % SCHEDULER_ENV)
    parser.add_argument('--quiet', '--no-progress', dest='quiet', action='store_true',
                        help='no progress bar (there is none either when stderr is not a '
                        'terminal)')
    return parser


def finish(directory, tasks):
    """Write the full and aggregate tables and the plot; return the aggregate table."""
    rows = directory.rows(tasks)
    table = aggregate(rows)
    save_text(os.path.join(directory.path, 'trials.csv'), rows_csv(rows))
    save_text(os.path.join(directory.path, 'aggregate.csv'), aggregate_csv(table))
    save_text(os.path.join(directory.path, 'aggregate.md'), aggregate_markdown(table))
    plot_grid_sweep(os.path.join(directory.path, 'sweep.png'), table, directory.settings)
    return table


def main(argv=None):
    """Run (or resume) the sweep; return the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        settings = check_settings({key: getattr(args, key) for key in SETTINGS})
    except SweepError as error:
        parser.error(str(error))
    cells, skipped = cells_of(settings)
    for item in skipped:
        print('sweep: skipped %(model)s, %(relaxation)s, %(vertices)s: %(reason)s' % item,
              file=sys.stderr)
    if not cells:
        parser.error('no cell of the grid can run (every combination was skipped)')
    try:
        directory = SweepDirectory(args.out, settings)
    except SweepError as error:
        parser.error(str(error))
    except OSError as error:
        parser.error('--out %s: cannot use the directory (%s)' % (args.out, error))
    tasks = tasks_of(settings, cells)
    missing = [task for task in tasks if not directory.done(task)]
    trials = sum(stop - start for _, start, stop in missing)
    print('sweep: %d cells, %d tasks of at most %d trials; %d already in %s, computing %d '
          '(%d trials)' % (len(cells), len(tasks), settings['chunk'], len(tasks) - len(missing),
                           args.out, len(missing), trials), file=sys.stderr)
    started = time.perf_counter()
    progress = Progress(trials, enabled=not args.quiet)
    saved = []

    def save(index, result):
        directory.save(missing[index], result)
        saved.append(index)

    try:
        run_tasks(run_sweep_task,
                  [(cell, start, stop, settings['gammas'], settings['formulations'])
                   for cell, start, stop in missing],
                  min(args.workers, max(1, len(missing))), progress,
                  scheduler=scheduler_address(args.scheduler) if missing else None,
                  units=[stop - start for _, start, stop in missing], on_result=save)
    except SchedulerError as error:
        print('\nsweep: %s' % error, file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('\nsweep: interrupted; %d of %d tasks are saved in %s: the same command '
              'resumes' % (len(tasks) - len(missing) + len(saved), len(tasks), args.out),
              file=sys.stderr)
        return 130
    except Exception as error:  # a failing task: report it, do not hide it
        print('\nsweep: a task failed: %s: %s; %d of %d tasks are saved in %s'
              % (type(error).__name__, error, len(tasks) - len(missing) + len(saved),
                 len(tasks), args.out), file=sys.stderr)
        return 1
    progress.close()
    elapsed = time.perf_counter() - started
    table = finish(directory, tasks)
    print(aggregate_markdown(table), end='')
    print('sweep: %d rows in %s (trials.csv, aggregate.csv, aggregate.md, sweep.png); '
          'computed %d tasks in %.1f s'
          % (settings['trials'] * len(cells) * rows_per_trial(settings), args.out,
             len(missing), elapsed))
    return 0


if __name__ == '__main__':
    sys.exit(main())
