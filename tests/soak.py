"""
Soak test of the live loop, on demand (not collected by pytest): ``python tests/soak.py``.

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

Needs the built workspace: ``source .venv/bin/activate && source ros_ws/install/setup.bash``.
"""

import argparse
import json
import os
import sys
import tempfile
import threading
import time

from dc_designer.loop_runner import (find_install_root, loop_environment, start_node,
                                     stop_all)
from dc_plant.executor import BackgroundNode
from diagnostic_msgs.msg import DiagnosticArray

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
LINEAR = {'linear.A': [1.02, 0.1, 0.0, 0.95], 'linear.B': [0.0, 0.5]}
LINEAR_W = [0.02, 0.0, 0.0, 0.02]
K_START = [-0.4, -0.5]
NODES = ('dc_plant', 'dc_controller', 'dc_designer')


class DiagnosticsMonitor(BackgroundNode):
    """
    Subscribe ``/diagnostics`` only (no loop topics: no load on the loop) and keep the newest.

    Parameters
    ----------
    domain_id : int
        ROS domain of the loop.

    """

    def __init__(self, domain_id):
        self._lock = threading.Lock()
        self._latest = {}
        self._counts = {}
        super().__init__('dc_soak_monitor', domain_id)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_message, 10)
        self.start_spinning()

    def _on_message(self, msg):
        with self._lock:
            for status in msg.status:
                self._latest[status.name] = {kv.key: kv.value for kv in status.values}
                self._counts[status.name] = self._counts.get(status.name, 0) + 1

    def latest(self, name):
        """Return the newest diagnostics values of ``name`` (``{}`` before any)."""
        with self._lock:
            return dict(self._latest.get(name, {}))

    def fresh(self, name, timeout_s=5.0):
        """Return the next diagnostics values of ``name`` (``{}`` after ``timeout_s``)."""
        with self._lock:
            count = self._counts.get(name, 0)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self._lock:
                if self._counts.get(name, 0) > count:
                    return dict(self._latest[name])
            time.sleep(0.02)
        return {}


def rss_mb(pid):
    """Return the resident memory of ``pid`` in MB (``None`` if it is gone)."""
    try:
        with open('/proc/%d/status' % pid) as handle:
            for line in handle:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


def children(pid):
    """Return the pids of the direct children of ``pid``."""
    found = []
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                with open('/proc/%s/stat' % entry) as handle:
                    if int(handle.read().rsplit(')', 1)[1].split()[1]) == pid:
                        found.append(int(entry))
            except (OSError, IndexError, ValueError):
                continue
    return found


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
    parser.add_argument('--out', default=os.path.join(ROOT, 'out', 'soak.json'),
                        help='JSON report (out/soak.json)')
    return parser


def _fmt(value, pattern='%.1f'):
    return '-' if value is None else pattern % value


def run(args):
    """Run the soak; return the report (a dict)."""
    install_root = find_install_root()
    env = loop_environment(install_root)
    log_dir = tempfile.mkdtemp(prefix='dc_soak_')
    env['ROS_LOG_DIR'] = os.path.join(log_dir, 'ros_log')
    monitor = DiagnosticsMonitor(int(env['ROS_DOMAIN_ID']))
    params = {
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
    processes = {}
    rows = []
    report = {'log_dir': log_dir, 'domain_id': int(env['ROS_DOMAIN_ID']), 'params': params}
    try:
        for role in ('designer', 'controller'):
            processes[role] = start_node(role, params[role], env, log_dir, install_root)
        for name in ('dc_designer', 'dc_controller'):
            if not monitor.fresh(name, timeout_s=60.0):
                raise RuntimeError('%s did not come up (logs in %s)' % (name, log_dir))
        time.sleep(1.0)
        processes['plant'] = start_node('plant', params['plant'], env, log_dir, install_root)
        if not monitor.fresh('dc_plant', timeout_s=60.0):
            raise RuntimeError('dc_plant did not come up (logs in %s)' % log_dir)
        started = time.monotonic()
        print('%6s %9s %7s %9s %5s %5s %8s %8s %8s %8s' % (
            't_s', 'step', 'steps/s', 'samples', 'redes', 'gain', 'plant_MB', 'ctrl_MB',
            'desg_MB', 'solv_MB'))
        previous = None
        while True:
            elapsed = time.monotonic() - started
            plant, designer = monitor.latest('dc_plant'), monitor.latest('dc_designer')
            controller = monitor.latest('dc_controller')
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
            rate = None if previous is None else \
                (row['step'] - previous['step']) / max(row['t_s'] - previous['t_s'], 1e-9)
            row['steps_per_s'] = rate
            rows.append(row)
            previous = row
            print('%6.1f %9d %7s %9d %5d %5d %8s %8s %8s %8s' % (
                row['t_s'], row['step'], _fmt(rate, '%.0f'), row['samples'], row['redesigns'],
                row['gain_version'], _fmt(row['rss_mb']['plant']),
                _fmt(row['rss_mb']['controller']), _fmt(row['rss_mb']['designer']),
                _fmt(row['rss_mb']['solver'])), flush=True)
            dead = [role for role, process in processes.items() if process.poll() is not None]
            if dead:
                report['died'] = dead
                break
            if elapsed >= args.duration:
                break
            time.sleep(max(0.0, args.sample_every - (time.monotonic() - started - elapsed)))
        # Stop the controller: the plant then waits at step K for an answer that never comes.
        stop_all([processes['controller']], timeout_s=10.0)
        final = {}
        for _ in range(30):  # until two reports in a row agree (bounded: ~30 s)
            plant, designer = monitor.fresh('dc_plant'), monitor.fresh('dc_designer')
            now = (plant.get('step'), designer.get('samples'))
            if final.get('key') == now and None not in now:
                break
            final = {'key': now, 'plant': plant, 'designer': designer}
        report['final_plant'], report['final_designer'] = final['plant'], final['designer']
    finally:
        monitor.close()
        report['stops'] = [str(stop) for stop in stop_all(list(processes.values()),
                                                          timeout_s=20.0)]
    plant, designer = report['final_plant'], report['final_designer']
    tracebacks = {role: process.log_text().count('Traceback')
                  for role, process in processes.items()}
    quarter = next((row for row in rows if row['t_s'] >= args.duration / 4), rows[0])
    growth = {role: (None if rows[-1]['rss_mb'][role] is None or quarter['rss_mb'][role] is None
                     else rows[-1]['rss_mb'][role] - quarter['rss_mb'][role])
              for role in ('plant', 'controller', 'designer', 'solver')}
    steps = int(plant['step'])
    samples = int(designer['samples'])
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
        'tracebacks': tracebacks, 'rss_growth_after_first_quarter_mb': growth,
    })
    return report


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
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    with open(args.out, 'w') as handle:
        json.dump(report, handle, indent=1, default=str)
    print('wrote %s' % args.out)
    return 1 if problems else 0


if __name__ == '__main__':
    sys.exit(main())
