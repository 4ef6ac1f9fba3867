"""
The Dask back end against the local process pool, measured in one run; and a throughput model.

Usage: ``python tools/bench_dask.py [--trials 1000] [--repeats 3] [--json FILE]``.

1. ``--trials`` strict trials (``reproduce --mode strict``, gamma 10, seed 0) through
   :func:`~dc_designer.experiments.reproduce.run_trials`, alternately on the local pool and
   on a LocalCluster of as many single-threaded worker processes: once at 1 worker (the pool
   of one is this process), ``--repeats`` times at 2; the figure is the median wall time
   (the cluster is started before and is not timed). Every run's outcomes are checked
   equal to the first's.
2. The cost of a task on the cluster beyond its work: 2000 empty tasks through
   :func:`~dc_designer.experiments.parallel.run_tasks` (submission, scheduling, the result's
   return), and the pickled size of a chunk's results.
3. From these, the model of the wall time on ``W`` workers of ``N`` trials in tasks of ``c``
   trials (``n = N / c`` tasks, the split :func:`~dc_designer.experiments.protocol.
   split_trials` makes for ``W``)::

       T(W) = ceil(n / W) c t_trial + n t_task + t_setup

   where the scheduler handles tasks one after another (``n t_task`` does not shrink with
   ``W``) and ``t_setup`` is the fixed cost of a run (the protocol's preparation and the
   client's connection) measured at 1 worker; the speed-up ``T(1) / T(W)`` is reported for
   8, 32 and 128 workers for the strict trials and for the fixedpoint ones
   (``--fixedpoint-trial-s``, a fixedpoint trial's time on one core).
"""

import argparse
import dataclasses
import json
import math
import os
import pickle
import platform
import statistics
import sys
import time

os.environ.setdefault('OMP_NUM_THREADS', '1')
os.environ.setdefault('OPENBLAS_NUM_THREADS', '1')
os.environ.setdefault('MKL_NUM_THREADS', '1')

from dc_designer.experiments import protocol as paper_protocol  # noqa: E402
from dc_designer.experiments.parallel import run_tasks  # noqa: E402
from dc_designer.experiments.reproduce import run_trials  # noqa: E402
import distributed  # noqa: E402


def signature(value):
    """Return ``value`` as nested tuples of exact text (dataclasses: their compared fields)."""
    if dataclasses.is_dataclass(value):
        return tuple((field.name, signature(getattr(value, field.name)))
                     for field in dataclasses.fields(value) if field.compare)
    if isinstance(value, dict):
        return tuple(sorted((repr(key), signature(item)) for key, item in value.items()))
    if isinstance(value, (list, tuple)):
        return tuple(signature(item) for item in value)
    if hasattr(value, 'tobytes'):
        return value.tobytes()
    return repr(value)


def _nothing(index):
    return index


def timed(function, *args, **kwargs):
    """Return ``(result, seconds)``."""
    started = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - started


def local_cluster(workers):
    """Return a LocalCluster of ``workers`` single-threaded processes on 127.0.0.1."""
    return distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                                    host='127.0.0.1', dashboard_address='127.0.0.1:0',
                                    silence_logs=40)


def model_time(trials, workers, trial_s, task_s, setup_s):
    """Return the modelled wall time of ``trials`` on ``workers`` (see the module doc)."""
    chunks = paper_protocol.split_trials(trials, workers)
    size = len(chunks[0])
    rounds = math.ceil(len(chunks) / workers)
    return rounds * size * trial_s + len(chunks) * task_s + setup_s, len(chunks), size


def throughput_model(figures, trials, fixedpoint_trial_s):
    """Return the model's rows for the strict and fixedpoint trials (see the module doc)."""
    model = {}
    for study, trial_s in (('strict', figures['trial_s']), ('fixedpoint', fixedpoint_trial_s)):
        base, _, _ = model_time(trials, 1, trial_s, figures['task_s'], figures['setup_s'])
        rows = []
        for workers in (1, 2, 8, 32, 128):
            wall, tasks, size = model_time(trials, workers, trial_s, figures['task_s'],
                                           figures['setup_s'])
            rows.append({'workers': workers, 'tasks': tasks, 'trials_per_task': size,
                         'wall_s': wall, 'speedup': base / wall,
                         'scheduler_share': tasks * figures['task_s'] / wall})
        model[study] = {'trial_s': trial_s, 'rows': rows}
    return model


def print_model(figures):
    """Print the model's tables."""
    for study, model in figures['model'].items():
        print('\nmodel, %s trials (%.3f s each):' % (study, model['trial_s']))
        print('| workers | tasks x trials | wall s | speed-up | scheduler share |')
        print('|---|---|---|---|---|')
        for row in model['rows']:
            print('| %d | %d x %d | %.1f | %.1f | %.0f %% |'
                  % (row['workers'], row['tasks'], row['trials_per_task'], row['wall_s'],
                     row['speedup'], 100 * row['scheduler_share']))


def main():
    """Run the benchmark and print its tables."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--trials', type=int, default=1000)
    parser.add_argument('--repeats', type=int, default=3)
    parser.add_argument('--fixedpoint-trial-s', type=float, default=2.01,
                        help='one fixedpoint trial on one core (default: 1006.8 s for 1000 '
                        'trials on 2 workers, docs/results/dask.md)')
    parser.add_argument('--model-from', metavar='FILE',
                        help="recompute only the model from this file's measurements (with "
                        '--fixedpoint-trial-s) and write it back')
    parser.add_argument('--json', help='write the figures here')
    args = parser.parse_args()
    if args.model_from:
        with open(args.model_from) as handle:
            figures = json.load(handle)
        figures['model'] = throughput_model(figures, args.trials, args.fixedpoint_trial_s)
        print_model(figures)
        with open(args.model_from, 'w') as handle:
            json.dump(figures, handle, indent=2)
            handle.write('\n')
        return 0
    protocol = paper_protocol.prepare_protocol('strict', 0, [10.0])
    figures = {'trials': args.trials, 'repeats': args.repeats, 'mode': 'strict',
               'machine': '%s, %d cores, Python %s' % (platform.platform(), os.cpu_count(),
                                                       platform.python_version()),
               'date': time.strftime('%Y-%m-%d'), 'runs': {}}
    reference = None
    for workers in (1, 2):
        with local_cluster(workers) as cluster:
            address = cluster.scheduler_address
            with distributed.Client(address, set_as_default=False) as client:
                client.wait_for_workers(workers, timeout=60)
            times = {'pool': [], 'dask': []}
            # One run at 1 worker (the in-process baseline of the model), repeats at 2.
            for repeat in range(args.repeats if workers == 2 else 1):
                for back_end in ('pool', 'dask'):
                    outcomes, seconds = timed(
                        run_trials, protocol, args.trials, workers, None,
                        scheduler=address if back_end == 'dask' else None)
                    if reference is None:
                        reference = signature(outcomes)
                    elif signature(outcomes) != reference:
                        raise SystemExit('the %s run at %d workers gave other outcomes'
                                         % (back_end, workers))
                    times[back_end].append(seconds)
                    print('%d worker(s), %s, repeat %d: %.2f s' % (workers, back_end,
                                                                   repeat + 1, seconds),
                          file=sys.stderr, flush=True)
            if workers == 2:
                empty = 2000
                _, seconds = timed(run_tasks, _nothing, [(i,) for i in range(empty)],
                                   scheduler=address)
                figures['task_s'] = seconds / empty
        figures['runs'][workers] = {name: {'median_s': statistics.median(values),
                                           'all_s': values} for name, values in times.items()}
        figures['runs'][workers]['dask_over_pool'] = (
            figures['runs'][workers]['dask']['median_s']
            / figures['runs'][workers]['pool']['median_s'])
    # The second chunk: the first holds the recorded trial's trajectories (Figure 1).
    chunk = paper_protocol.split_trials(args.trials, 2)[1]
    payload = pickle.dumps(paper_protocol.run_chunk(protocol, chunk))
    figures['result_bytes_per_trial'] = len(payload) / len(chunk)
    figures['trial_s'] = figures['runs'][1]['pool']['median_s'] / args.trials
    pool1 = figures['runs'][1]['pool']['median_s']
    figures['setup_s'] = max(0.0, figures['runs'][1]['dask']['median_s'] - pool1
                             - len(paper_protocol.split_trials(args.trials, 1))
                             * figures['task_s'])
    figures['model'] = throughput_model(figures, args.trials, args.fixedpoint_trial_s)
    print('| workers | local pool, median s | Dask LocalCluster, median s | Dask / pool |')
    print('|---|---|---|---|')
    for workers, run in figures['runs'].items():
        print('| %d | %.2f | %.2f | %.3f |' % (workers, run['pool']['median_s'],
                                               run['dask']['median_s'], run['dask_over_pool']))
    print('\nper trial %.4f s (one process); per empty task on the cluster %.2f ms; result '
          '%.0f bytes per trial; fixed cost of a cluster run %.2f s'
          % (figures['trial_s'], 1e3 * figures['task_s'], figures['result_bytes_per_trial'],
             figures['setup_s']))
    print_model(figures)
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump(figures, handle, indent=2)
            handle.write('\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
