"""
``soak``: the live loop at full speed for minutes, on demand (``make soak``).

The three nodes run as processes over real DDS (a ROS domain of this run's own, discovery
on this machine only): a linear plant in lockstep at full speed, the controller, and the
designer with ``window`` 5000 redesigning every 10 s (``auto_redesign_period_s``), for two
minutes. Every 5 s the script reads the resident memory (``VmRSS`` of
``/proc/<pid>/status``) of each node and of the designer's solver process, and the
diagnostics. At the end it stops the controller first, so that the lockstep plant (with a
long ``input_timeout_s``) stops at a step ``K`` with ``x_K`` published and unanswered; by
then the designer has confirmed the pairs ``0 .. K-1`` (the pair of ``x_K`` stays pending)
and

    pairs lost = plant steps K - designer samples   (expected 0)

It also counts ``Traceback`` in the node logs (expected 0), prints a table and writes
``out/soak.json``. Exit status 1 if pairs were lost, a node raised, a node died, the
designer's memory grew beyond ``--max-growth-mb`` after the first quarter of the run, or
no redesign published a gain.

Needs the built workspace (``make soak`` builds it).
"""

import argparse
import os
import sys
import tempfile
import time

from dc_common.contract import CONTROLLER_NODE, DESIGNER_NODE, PLANT_NODE
from dc_designer.harness.observer import LoopObserver
from dc_designer.harness.processes import (children, find_install_root, loop_environment,
                                           rss_mb, start_loop, stop_all)
from dc_designer.recording.datafiles import save_json

LINEAR = {'linear.A': [1.02, 0.1, 0.0, 0.95], 'linear.B': [0.0, 0.5]}
LINEAR_W = [0.02, 0.0, 0.0, 0.02]
K_START = [-0.4, -0.5]


def worker_rss_mb(pid):
    """Return the largest resident memory among the designer's children (its solver)."""
    sizes = [size for size in (rss_mb(child) for child in children(pid)) if size is not None]
    return max(sizes) if sizes else None


def build_parser():
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--duration', type=float, default=120.0, help='seconds (120)')
    parser.add_argument('--redesign-period', type=float, default=10.0,
                        help='auto_redesign_period_s of the designer (10)')
    parser.add_argument('--window', type=int, default=5000, help='designer window (5000)')
    parser.add_argument('--sample-every', type=float, default=5.0, help='seconds (5)')
    parser.add_argument('--max-growth-mb', type=float, default=50.0,
                        help='allowed designer RSS growth after the first quarter (50)')
    parser.add_argument('--out', default=os.path.join('out', 'soak.json'),
                        help='JSON report (default out/soak.json)')
    return parser


def _fmt(value, pattern='%.1f'):
    return '-' if value is None else pattern % value


def soak_parameters(args, log_dir):
    """Return ``{role: parameters}`` of the soak's loop."""
    return {
        'designer': dict(LINEAR, model='linear', W=LINEAR_W, V=[0.05], formulation='dc',
                         gamma=0.1, window=args.window, min_samples=50, persist_every=500,
                         auto_redesign_period_s=args.redesign_period,
                         output_dir=os.path.join(log_dir, 'designer')),
        'controller': {'K': K_START, 'V': [0.05], 'seed': 2},
        # A lockstep timeout far above any answer time: the plant waits for every input,
        # and stops when the controller is stopped at the end.
        'plant': dict(LINEAR, model='linear', W=LINEAR_W, mode='lockstep', seed=1,
                      input_timeout_s=600.0, on_divergence='reset'),
    }


ROW_HEADER = '%6s %9s %7s %9s %5s %5s %8s %8s %8s %8s' % (
    't_s', 'step', 'steps/s', 'samples', 'redes', 'gain', 'plant_MB', 'ctrl_MB', 'desg_MB',
    'solv_MB')


def sample_row(monitor, processes, elapsed, previous):
    """Return one row: the diagnostics counters and every process's resident memory."""
    plant = monitor.diagnostics(PLANT_NODE) or {}
    designer = monitor.diagnostics(DESIGNER_NODE) or {}
    controller = monitor.diagnostics(CONTROLLER_NODE) or {}
    row = {
        't_s': round(elapsed, 1),
        'step': int(plant.get('step', 0)),
        'samples': int(designer.get('samples', 0)),
        'redesigns': int(designer.get('redesigns', 0)),
        'published_gains': int(designer.get('published_gains', 0)),
        'gain_version': int(controller.get('gain_version', 0)),
        'late_inputs': int(plant.get('late_inputs', 0)),
        'rss_mb': {role: rss_mb(process.pid) for role, process in processes.items()},
    }
    row['rss_mb']['solver'] = worker_rss_mb(processes['designer'].pid)
    row['steps_per_s'] = None if previous is None else \
        (row['step'] - previous['step']) / max(row['t_s'] - previous['t_s'], 1e-9)
    return row


def format_row(row):
    """Return a row as a line under :data:`ROW_HEADER`."""
    memory = row['rss_mb']
    return '%6.1f %9d %7s %9d %5d %5d %8s %8s %8s %8s' % (
        row['t_s'], row['step'], _fmt(row['steps_per_s'], '%.0f'), row['samples'],
        row['redesigns'], row['gain_version'], _fmt(memory['plant']),
        _fmt(memory['controller']), _fmt(memory['designer']), _fmt(memory['solver']))


def watch(monitor, processes, args):
    """Sample a row every ``args.sample_every`` s for ``args.duration`` s; return the rows."""
    started = time.monotonic()
    print(ROW_HEADER)
    rows, dead = [], []
    while True:
        elapsed = time.monotonic() - started
        rows.append(sample_row(monitor, processes, elapsed, rows[-1] if rows else None))
        print(format_row(rows[-1]), flush=True)
        dead = [role for role, process in processes.items() if process.poll() is not None]
        if dead or elapsed >= args.duration:
            return rows, dead
        time.sleep(max(0.0, args.sample_every - (time.monotonic() - started - elapsed)))


def settled_counts(monitor):
    """Return the plant's and the designer's diagnostics once two reports in a row agree."""
    final = {}
    for _ in range(30):  # bounded: about 30 s
        plant = monitor.fresh_diagnostics(PLANT_NODE, 5.0) or {}
        designer = monitor.fresh_diagnostics(DESIGNER_NODE, 5.0) or {}
        now = (plant.get('step'), designer.get('samples'))
        if final.get('key') == now and None not in now:
            break
        final = {'key': now, 'plant': plant, 'designer': designer}
    return final['plant'], final['designer']


def summarise(report, rows, processes, args):
    """Add the counts, the memory growth and the tracebacks to ``report``."""
    plant, designer = report['final_plant'], report['final_designer']
    quarter = next((row for row in rows if row['t_s'] >= args.duration / 4), rows[0])
    growth = {role: (None if rows[-1]['rss_mb'][role] is None or quarter['rss_mb'][role] is None
                     else rows[-1]['rss_mb'][role] - quarter['rss_mb'][role])
              for role in ('plant', 'controller', 'designer', 'solver')}
    steps, samples = int(plant['step']), int(designer['samples'])
    report.update({
        'duration_s': args.duration, 'window': args.window,
        'redesign_period_s': args.redesign_period, 'rows': rows,
        'plant_steps': steps, 'designer_samples': samples, 'pairs_lost': steps - samples,
        'pending_states': int(designer['pending_states']),
        'pending_inputs': int(designer['pending_inputs']),
        'unpaired': int(designer['unpaired']), 'dropped_late': int(designer['dropped_late']),
        'refused_messages': int(designer['refused_messages']),
        'kept_pairs': int(designer['kept_pairs']),
        'late_inputs': int(plant['late_inputs']), 'refused_inputs': int(plant['refused_inputs']),
        'redesigns': int(designer['redesigns']),
        'published_gains': int(designer['published_gains']),
        'last_status': designer['last_status'],
        'mean_steps_per_s': steps / max(rows[-1]['t_s'], 1e-9),
        'tracebacks': {role: process.log_text().count('Traceback')
                       for role, process in processes.items()},
        'rss_growth_after_first_quarter_mb': growth,
    })
    return report


def run(args):
    """Run the soak; return the report (a dict)."""
    install_root = find_install_root()
    env = loop_environment(install_root)
    log_dir = tempfile.mkdtemp(prefix='dc_soak_')
    env['ROS_LOG_DIR'] = os.path.join(log_dir, 'ros_log')
    # Diagnostics only: the monitor puts no load on the loop.
    monitor = LoopObserver(int(env['ROS_DOMAIN_ID']), node_name='dc_soak_monitor',
                           record_loop=False)
    params = soak_parameters(args, log_dir)
    processes = {}
    report = {'log_dir': log_dir, 'domain_id': int(env['ROS_DOMAIN_ID']), 'params': params}
    try:
        start_loop(params, env, log_dir, install_root,
                   lambda: all(monitor.diagnostics_count(name)
                               for name in (DESIGNER_NODE, CONTROLLER_NODE)),
                   started=processes)
        if monitor.fresh_diagnostics(PLANT_NODE, 60.0) is None:
            raise RuntimeError('dc_plant did not come up (logs in %s)' % log_dir)
        rows, dead = watch(monitor, processes, args)
        if dead:
            report['died'] = dead
        # Stop the controller: the plant then waits at step K for an answer that never comes.
        stop_all([processes['controller']], timeout_s=10.0)
        report['final_plant'], report['final_designer'] = settled_counts(monitor)
    finally:
        monitor.close()
        report['stops'] = [str(stop) for stop in stop_all(list(processes.values()),
                                                          timeout_s=20.0)]
    return summarise(report, rows, processes, args)


def main(argv=None):
    """Run the soak, print the summary, write the JSON; exit 1 on a failed expectation."""
    args = build_parser().parse_args(argv)
    report = run(args)
    problems = []
    if report.get('died'):
        problems.append('node(s) died: %s' % report['died'])
    if report['pairs_lost'] != 0:
        problems.append('%d pairs lost' % report['pairs_lost'])
    if sum(report['tracebacks'].values()):
        problems.append('tracebacks in the logs: %s' % report['tracebacks'])
    growth = report['rss_growth_after_first_quarter_mb']['designer']
    if growth is not None and growth > args.max_growth_mb:
        problems.append('designer RSS grew by %.1f MB' % growth)
    if report['published_gains'] < 1:
        problems.append('no redesign published a gain')
    report['problems'] = problems
    print()
    for key in ('plant_steps', 'designer_samples', 'pairs_lost', 'pending_states',
                'pending_inputs', 'unpaired', 'dropped_late', 'late_inputs', 'kept_pairs',
                'redesigns', 'published_gains', 'last_status', 'mean_steps_per_s',
                'tracebacks', 'rss_growth_after_first_quarter_mb', 'stops', 'log_dir'):
        print('%-36s %s' % (key, report[key]))
    print('%-36s %s' % ('result', 'OK' if not problems else '; '.join(problems)))
    save_json(args.out, report)
    print('wrote %s' % args.out)
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
