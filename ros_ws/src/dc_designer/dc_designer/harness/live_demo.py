"""
Live demo: the plant, the controller and the designer as three processes, redesigning in turn.

The demo runs the configuration the launch file ships (``config/live_loop.params.yaml``,
read from the install): the paper example in lockstep with ``on_divergence: reset``, the
controller from ``K0 = 0``, the designer with formulation ``dc``, ``gamma`` 10, ``relax:
soft``, ``accept: simulate`` and ``window: 2000`` (what ``iterate`` measures offline). Its
options change single values of it (``--relax``, ``--accept``, ``--gamma``, ``--window``,
``--K0``, ``--seed``); the designer's files go to the run's own directory. Each node has
DDS discovery confined to this machine and the demo's own ROS domain. A node of its own
(:class:`~dc_designer.harness.observer.LoopObserver`) records ``/dc/state``, ``/dc/input``
and ``/diagnostics``. It lets the loop run a block of steps under the gain in force, calls
``/dc_designer/redesign``, waits until the controller applies a published gain, and
repeats; it prints one line per redesign, writes a figure and a JSON summary, and stops
the processes cleanly.

Exit status 0; 1 when the loop itself broke (a node process died, or no steps happened),
2 on bad options, 130 when interrupted.
"""

import argparse
import json
import os
import shutil
import signal
import sys
import time

from dc_common.contract import (APPROVE_SERVICE, CONTROLLER_NODE, DESIGNER_NODE, PLANT_NODE,
                                PROPOSAL_TOPIC)
from dc_designer.core.acceptance import ACCEPT_MODES
from dc_designer.core.config import VERTICES
from dc_designer.core.identification import cautious_gain
from dc_designer.core.redesign import publish_statement
from dc_designer.core.relaxations import relaxation_names
from dc_designer.experiments.plots import plot_live_run
from dc_designer.harness.observer import LoopError, observe_quiet_domain
from dc_designer.harness.processes import (find_install_root, LoopStartError, NODES,
                                           start_loop, stop_all, wait_alive)
from dc_designer.recording.datafiles import save_json
from dc_plant.model.models import make_model, MODELS
import numpy as np
import yaml

PARAMS_FILE = os.path.join('share', 'dc_designer', 'config', 'live_loop.params.yaml')
# What the demo sets whatever the shipped file says: the run's own output, no persisting.
RUN_LOCAL = {'designer': {'persist_every': 0}}
# --supervise: the shipped plant restarts at |x| = 100; the supervisor reverts at 25.
SUPERVISE_STATE_BOUND = 50.0


def stage_costs(X, U, Q, R):
    """Return the stage costs ``x_k' Q x_k + u_k' R u_k`` of pairs ``X``, ``U``."""
    X, U = np.atleast_2d(X), np.atleast_2d(U)
    Q, R = np.asarray(Q, dtype=float), np.asarray(R, dtype=float)
    return np.einsum('ki,ij,kj->k', X, Q, X) + np.einsum('ki,ij,kj->k', U, R, U)


def format_gain(K):
    """Return a gain as a short text, ``[-0.1225, -1.026]``, or ``-`` for none."""
    if K is None:
        return '-'
    values = np.asarray(K, dtype=float).reshape(-1)
    return '[%s]' % ', '.join('%.4g' % value for value in values)


def shipped_parameters(install_root):
    """Return ``{role: parameters}`` of the launch file's parameter file in the install."""
    path = os.path.join(install_root, 'dc_designer', PARAMS_FILE)
    with open(path) as handle:
        data = yaml.safe_load(handle)
    return {role: dict(data[node]['ros__parameters']) for role, (_, _, node) in NODES.items()}


def demo_parameters(args, shipped, designer_dir):
    """
    Return ``{role: parameters}`` of a run: the shipped ones, with the options given on top.

    An option left at ``None`` keeps the shipped value; ``--seed s`` seeds the plant with
    ``s`` and the controller with ``s + 1``.
    """
    params = {role: dict(values) for role, values in shipped.items()}
    for role, values in RUN_LOCAL.items():
        params[role].update(values)
    designer, controller, plant = params['designer'], params['controller'], params['plant']
    designer['output_dir'] = designer_dir
    for option in ('relax', 'accept', 'gamma', 'window'):
        if getattr(args, option) is not None:
            designer[option] = getattr(args, option)
    if getattr(args, 'approve', False):
        designer['publish'] = 'approve'
    if getattr(args, 'supervise', False):
        # The safety net under every new gain: a revert before the plant's divergence bound.
        controller.update(supervise=True, supervise_state_bound=SUPERVISE_STATE_BOUND,
                          supervise_margin=0.5)
    if getattr(args, 'model', None) is not None and args.model != plant['model']:
        # Another plant: its own weights and noise for every node, its own control period,
        # and (unless --K0) its cautious gain to start from.
        model = make_model(args.model)
        plant['model'] = designer['model'] = args.model
        plant['dt'] = float(getattr(model, 'dt', plant['dt']))
        plant.pop('W', None)  # the model's own
        controller.update(n_x=model.n_x, n_u=model.n_u, V=np.ravel(model.V).tolist(),
                          K=np.ravel(cautious_gain(model)).tolist())
        designer.update(Q=np.ravel(model.Q).tolist(), R=np.ravel(model.R).tolist(),
                        V=np.ravel(model.V).tolist(), W=np.ravel(model.W).tolist())
    if args.K0 is not None:
        controller['K'] = [float(value) for value in args.K0.split(',')]
    if args.seed is not None:
        plant['seed'], controller['seed'] = args.seed, args.seed + 1
    if args.vertices == 'learned':
        # No model for the designer: the weights are given, as a user of a robot gives them.
        weights = make_model(plant['model']).defaults()
        designer.pop('W', None)  # the fit's residual covariance (an empty array has no type)
        designer.update(vertices='learned',
                        **{name: np.ravel(weights[name]).tolist() for name in 'QRV'})
    return params


def build_parser():
    """Return the command-line parser of ``live_demo``."""
    parser = argparse.ArgumentParser(
        prog='live_demo', description='Run plant, controller and designer as three processes '
        'with the shipped parameters and redesign the gain from live data, block after block.')
    parser.add_argument('--relax', choices=relaxation_names(),
                        help="designer relaxation (shipped: soft; 'none' = strict designs "
                        'only, which the paper example refuses as infeasible)')
    parser.add_argument('--accept', choices=ACCEPT_MODES,
                        help="designer acceptance test (shipped: 'simulate', publish a design "
                        "only through the trust-region test on the model; 'none' publishes "
                        'every certified design)')
    parser.add_argument('--vertices', choices=VERTICES, default='jacobians',
                        help="the designer's candidate models: the plant model's Jacobians, "
                        'or learned from the recorded transitions (the designer then gets '
                        "no model; Q, R, V are set to the paper's)")
    parser.add_argument('--approve', action='store_true',
                        help='designer with publish: approve: each redesign proposes, and the '
                        'demo, playing the operator, calls /dc_designer/approve')
    parser.add_argument('--supervise', action='store_true',
                        help='controller with supervise: true (state bound %g, margin 0.5): '
                        'a new gain that misbehaves is reverted to the last one that held'
                        % SUPERVISE_STATE_BOUND)
    parser.add_argument('--iterations', type=int, default=6, help='redesigns (default 6)')
    parser.add_argument('--steps-per-iteration', type=int, default=500,
                        help='steps of each block before a redesign (default 500)')
    parser.add_argument('--model', choices=sorted(name for name in MODELS if name != 'linear'),
                        help="the plant model (shipped: paper_example); another model's own "
                        'Q, R, V, W and period go to the nodes, and the controller starts '
                        'from its cautious gain (LQR at the operating point with R x 100, or the '
                        "model's own factor) "
                        'unless --K0 is given')
    parser.add_argument('--K0', help='initial gain of the controller, row-major (shipped: 0,0)')
    parser.add_argument('--seed', type=int, help='seed of the plant noise; the controller '
                        'uses seed + 1 (shipped: 1)')
    parser.add_argument('--gamma', type=float, help='DC weight (shipped: 10)')
    parser.add_argument('--plot', default=os.path.join('out', 'live_demo.png'),
                        help='figure to write (default out/live_demo.png)')
    parser.add_argument('--json', default=os.path.join('out', 'live_demo.json'),
                        help='summary to write (default out/live_demo.json)')
    parser.add_argument('--log-dir', default=os.path.join('out', 'live_demo_run'),
                        help='node logs, parameter files and the designer output '
                        '(default out/live_demo_run)')
    parser.add_argument('--window', type=int, help='designer window: design on the newest '
                        'this many pairs (shipped: 2000; 0 = all data)')
    parser.add_argument('--service-timeout', type=float, default=90.0,
                        help='seconds to wait for one redesign (default 90)')
    return parser


class Demo:
    """
    One run of the live demo (see the module docstring).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed options (:func:`build_parser`).

    """

    STARTUP_TIMEOUT_S = 60.0
    STALL_TIMEOUT_S = 15.0
    GAIN_TIMEOUT_S = 5.0

    def __init__(self, args):
        self.args = args
        self.install_root = find_install_root()
        self.log_dir = os.path.abspath(args.log_dir)
        self.params = demo_parameters(args, shipped_parameters(self.install_root),
                                      os.path.join(self.log_dir, 'designer_output'))
        self.model = make_model(self.params['plant']['model'])
        self.K0 = np.array(self.params['controller']['K'], dtype=float).reshape(
            self.model.n_u, self.model.n_x)
        self.designer = self.params['designer']
        self.processes = []
        self.observer = None
        self.domain_id = None
        self.rows = []
        self.blocks = []
        self.redesign_steps = []
        self.reported_divergences = 0
        self.reported_gaps = 0
        self.window = int(self.designer.get('window', 0))
        self._tty = sys.stdout.isatty()

    def say(self, text):
        """Print a line (after clearing a progress line)."""
        if self._tty:
            sys.stdout.write('\r\033[K')
        print(text, flush=True)

    # -- set-up ----------------------------------------------------------------------------

    def start(self):
        """Start the observer and the three node processes, in the loop's start-up order."""
        designer_dir = self.designer['output_dir']
        # A data set left there by an earlier run would be restored by the designer.
        shutil.rmtree(designer_dir, ignore_errors=True)
        os.makedirs(designer_dir)
        # The observer subscribes first so it sees the plant's first state; it numbers the
        # states by the plant's step length.
        env, self.observer = observe_quiet_domain(self.install_root,
                                                  dt=float(self.params['plant']['dt']))
        env['ROS_LOG_DIR'] = os.path.join(self.log_dir, 'ros_log')
        self.domain_id = int(env['ROS_DOMAIN_ID'])
        self.say('live demo: %s, lockstep, K0 = %s; designer %s, gamma %g, relax '
                 '%s, accept %s, window %s; ROS domain %s, discovery %s; logs in %s'
                 % (self.params['plant']['model'], format_gain(self.K0),
                    self.designer['formulation'],
                    self.designer['gamma'], self.designer['relax'], self.designer['accept'],
                    'the newest %d pairs' % self.window if self.window else 'all data',
                    env['ROS_DOMAIN_ID'], env['ROS_AUTOMATIC_DISCOVERY_RANGE'], self.log_dir))
        started = {}
        try:
            start_loop(self.params, env, self.log_dir, self.install_root,
                       self.observer.peers_ready, timeout_s=self.STARTUP_TIMEOUT_S,
                       started=started)
        except LoopStartError as error:
            raise LoopError(str(error)) from None
        finally:
            self.processes = list(started.values())
        self.say('started %s' % ', '.join('%s (pid %d)' % (p.role, p.pid)
                                          for p in self.processes))

    def check_processes(self):
        """Raise :class:`LoopError` if a node process has exited."""
        for process in self.processes:
            code = process.poll()
            if code is not None:
                raise LoopError('the %s process exited with code %d; its log (%s) ends:\n%s'
                                % (process.role, code, process.log_path,
                                   process.log_text(max_chars=3000)))

    def wait_until(self, predicate, timeout_s, what):
        """Wait for ``predicate`` while watching the processes; LoopError on timeout."""
        try:
            wait_alive(predicate, self.processes, timeout_s, what, poll_s=0.05)
        except LoopStartError as error:
            raise LoopError(str(error)) from None

    # -- blocks ----------------------------------------------------------------------------

    def report_plant_events(self):
        """Say it when the plant diverged and restarted from x0."""
        plant = self.observer.diagnostics(PLANT_NODE) or {}
        divergences = int(plant.get('divergences', 0) or 0)
        gaps = self.observer.gaps()
        if divergences > self.reported_divergences:
            self.say('  !! the plant failed (%s); it restarted from x0 (on_divergence=reset);'
                     ' %d failure(s) so far' % (plant.get('last_failure') or 'diverged',
                                                divergences))
            self.reported_divergences = divergences
        new = gaps[self.reported_gaps:]
        for before, after, x in new:
            if np.allclose(x, 0.0):
                self.say('  !! state jumped back to x0 = 0 after step %d (plant restart at '
                         'step %d)' % (before, after))
        missed = sum(after - before - 1 for before, after, x in new if not np.allclose(x, 0.0))
        if missed:
            self.say('  !! %d state(s) not received by the demo (steps %d..%d)'
                     % (missed, new[0][0] + 1, new[-1][1] - 1))
        self.reported_gaps = len(gaps)

    def run_block(self, label, steps):
        """Let the loop run ``steps`` steps; return ``(first, stop)`` step numbers."""
        observer = self.observer
        first = observer.latest_step()
        stop = first + steps
        last_progress = 0.0
        last_step, last_change = first, time.monotonic()
        while True:
            self.check_processes()
            self.report_plant_events()
            now_step = observer.latest_step()
            now = time.monotonic()
            if now_step != last_step:
                last_step, last_change = now_step, now
            elif now - last_change > self.STALL_TIMEOUT_S:
                raise LoopError('the plant stopped stepping at step %d (no new state for '
                                '%g s)' % (now_step, self.STALL_TIMEOUT_S))
            done = now_step - first
            if done >= steps:
                break
            if now - last_progress >= 0.5:
                last_progress = now
                line = '  %s: %d / %d steps' % (label, max(done, 0), steps)
                if self._tty:
                    sys.stdout.write('\r\033[K' + line)
                    sys.stdout.flush()
                else:
                    print(line, flush=True)
            time.sleep(0.02)
        self.report_plant_events()
        return first, stop

    def block_summary(self, first, stop):
        """Return the recorded pairs of a block and their cost and max |x|."""
        steps, X, U = self.observer.pairs(first, stop)
        if not len(steps):
            return {'first_step': first, 'stop_step': stop, 'pairs': 0, 'cost': None,
                    'max_abs_x': None, 'plant_restarts': 0}, X
        cost = float(np.mean(stage_costs(X, U, self.model.Q, self.model.R)))
        restarts = sum(1 for _, after, x in self.observer.gaps()
                       if first <= after < stop and np.allclose(x, 0.0))
        return {'first_step': int(first), 'stop_step': int(stop), 'pairs': int(len(steps)),
                'cost': cost, 'max_abs_x': float(np.max(np.abs(X))),
                'plant_restarts': restarts}, X

    def gain_in_force(self):
        """Return the controller's gain and version from its newest diagnostics."""
        values = self.observer.diagnostics(CONTROLLER_NODE) or {}
        gain = values.get('gain')
        return (None if gain is None else json.loads(gain),
                int(values['gain_version']) if 'gain_version' in values else None)

    def wait_for_gain(self, K, old_version):
        """Wait until the controller reports a new gain version; return its gain."""
        def applied():
            gain, version = self.gain_in_force()
            return version is not None and version > (old_version or 0)
        self.wait_until(applied, self.GAIN_TIMEOUT_S, 'the controller applying the new gain')
        gain, _ = self.gain_in_force()
        if not np.allclose(np.reshape(gain, -1), np.reshape(K, -1)):
            self.say('  !! the controller reports K = %s, not the published %s'
                     % (format_gain(gain), format_gain(K)))
        return gain

    def run(self):
        """Run the blocks and redesigns (:meth:`summary` reports them)."""
        args = self.args
        self.say('waiting for the loop to start (the plant waits for controller and designer)')
        self.wait_until(lambda: self.observer.state_count() > 0, self.STARTUP_TIMEOUT_S,
                        'the first plant state')
        self.wait_until(lambda: self.gain_in_force()[1] is not None, 5.0,
                        'the controller diagnostics')
        gain, version = self.gain_in_force()
        self.say('loop running; controller gain version %d K = %s' % (version,
                                                                      format_gain(gain)))
        self.say("each line: a block of steps under the gain in force (cost = mean x'Qx + "
                 "u'Ru over it, max |x|), then the redesign called at its end (the designer "
                 'designs on %s)' % ('the newest %d pairs' % self.window if self.window
                                     else 'all pairs recorded so far'))
        for iteration in range(1, args.iterations + 1):
            first, stop = self.run_block('block %d' % iteration, args.steps_per_iteration)
            self.redesign_steps.append(int(self.observer.latest_step()))
            started = time.monotonic()
            try:
                success, body = self.observer.redesign(args.service_timeout)
            except TimeoutError as error:
                raise LoopError(str(error)) from None
            solve_s = time.monotonic() - started
            if body.get('proposed'):
                success, body = self.approve(body)
            block, X = self.block_summary(first, stop)
            self.blocks.append(('block %d, K=%s' % (iteration, format_gain(gain)), X))
            row = dict(iteration=iteration, gain_in_force=gain, gain_version=version, **block)
            row.update(redesign_wall_s=solve_s, success=success,
                       **{key: body.get(key) for key in (
                           'status', 'certified', 'certified_scope', 'K', 'n_samples',
                           'n_vertices', 'divergence', 'reason', 'samples', 'published',
                           'publish_basis', 'not_published', 'vertices')})
            learned = body.get('learned_model') or {}
            row['fit'] = {key: learned.get(key) for key in
                          ('degree', 'validation_rmse', 'n_transitions')} if learned else None
            row['validation'] = body.get('publish_validation') or \
                (body.get('accept') or {}).get('validation') or body.get('validation')
            row['statement'] = publish_statement(body)
            # With the acceptance test, the gain published is the step it took (K_published).
            row['K_published'] = body.get('K_published', body.get('K') if success else None)
            row['accept_alpha'] = (body.get('accept') or {}).get('alpha')
            if success:
                gain = self.wait_for_gain(row['K_published'], version)
                gain, version = self.gain_in_force()
            row['plant_divergences'] = self.reported_divergences
            self.rows.append(row)
            self.say(self.format_row(row))
        # One last block under the final gain, so its cost is measured too.
        first, stop = self.run_block('final block', args.steps_per_iteration)
        block, X = self.block_summary(first, stop)
        self.blocks.append(('final, K=%s' % format_gain(gain), X))
        self.final = dict(gain_in_force=gain, gain_version=version, **block)
        self.say('final block under K = %s: steps %d..%d, cost %s, max|x| %s%s'
                 % (format_gain(gain), first, stop - 1, _number(block['cost']),
                    _number(block['max_abs_x']),
                    ', DIVERGED and restarted %d time(s)' % block['plant_restarts']
                    if block['plant_restarts'] else ''))
        plant = self.observer.fresh_diagnostics(PLANT_NODE, 2.5) or {}
        designer = self.observer.diagnostics(DESIGNER_NODE) or {}
        self.say('plant: %s steps, %s divergence(s), %s late input(s); designer: %s pairs, '
                 '%s dropped late, %s unpaired'
                 % (plant.get('step'), plant.get('divergences'), plant.get('late_inputs'),
                    designer.get('samples'), designer.get('dropped_late'),
                    designer.get('unpaired')))
        controller = self.observer.diagnostics(CONTROLLER_NODE) or {}
        if controller.get('supervisor', 'off') != 'off':
            self.say('supervisor: %s, %s revert(s); last event: %s'
                     % (controller.get('supervisor'), controller.get('reverts'),
                        controller.get('last_supervisor_event') or 'none'))
        self.final_counters = {'plant': plant, 'designer': designer}

    def approve(self, body):
        """Play the operator: show the proposal, call ``~/approve``; return its outcome."""
        shown = self.observer.proposal() or {}
        if shown.get('proposal') != body.get('proposal'):
            shown = {}  # the latched record of this proposal has not arrived yet
        # The gain proposed is the one to apply: the acceptance test's step if it ran.
        K = shown.get('K', body.get('K_published') or body.get('K'))
        self.say('proposal %s on %s: K = %s, basis %s (%s); approving it'
                 % (body.get('proposal'), PROPOSAL_TOPIC, format_gain(K),
                    body.get('publish_basis'), publish_statement(body)))
        try:
            approved, reply = self.observer.trigger(APPROVE_SERVICE, self.args.service_timeout)
        except TimeoutError as error:
            raise LoopError(str(error)) from None
        if not approved:
            self.say('approval refused: %s' % reply.get('reason'))
            return False, body
        return True, dict(body, published=True, approved=True)

    @staticmethod
    def format_row(row):
        """Return the printed line of one iteration."""
        text = ('iter %d | steps %d..%d under K=%s: cost %s, max|x| %s%s | redesign: samples '
                '%s (used %s), vertices %s, %s'
                % (row['iteration'], row['first_step'], row['stop_step'] - 1,
                   format_gain(row['gain_in_force']), _number(row['cost']),
                   _number(row['max_abs_x']),
                   ', DIVERGED and restarted %d time(s)' % row['plant_restarts']
                   if row['plant_restarts'] else '',
                   row['samples'], row['n_samples'], row['n_vertices'], row['status']))
        if row.get('fit'):
            text += ', learned degree %s on %s transitions, validation RMSE %s' % (
                row['fit']['degree'], row['fit']['n_transitions'],
                _number(row['fit']['validation_rmse']))
        if row.get('validation'):
            text += ', validation bound %s (%d of %d diverged)' % (
                _number(row['validation']['divergence_upper']), row['validation']['diverged'],
                row['validation']['rollouts'])
        if row['success']:
            text += ', K=%s, divergence %s' % (format_gain(row['K']),
                                               _number(row['divergence']))
            if row.get('accept_alpha') is not None:
                text += '; acceptance test took alpha %g: K=%s' % (
                    row['accept_alpha'], format_gain(row['K_published']))
            text += '; published on %s: %s' % (row.get('publish_basis'), row.get('statement'))
        else:
            text += ' -- REFUSED, no gain published, K stays %s; reason: %s' % (
                format_gain(row['gain_in_force']), row.get('not_published') or row['reason'])
        return text

    def summary(self):
        """Return the JSON summary of the run."""
        args = self.args
        designer, plant = self.designer, self.params['plant']
        return {
            'ros_domain_id': self.domain_id,
            'config': {'model': plant['model'], 'mode': plant['mode'], 'K0': self.K0.tolist(),
                       'formulation': designer['formulation'], 'gamma': designer['gamma'],
                       'relax': designer['relax'], 'accept': designer['accept'],
                       'vertices': designer.get('vertices', 'jacobians'),
                       'seed': plant['seed'], 'steps_per_iteration': args.steps_per_iteration,
                       'iterations': args.iterations, 'on_divergence': plant['on_divergence'],
                       'window': self.window},
            'parameters': {role: {key: value for key, value in params.items()
                                  if key != 'output_dir'}
                           for role, params in self.params.items()},
            'iterations': self.rows,
            'final': getattr(self, 'final', None),
            'counters': {name: {key: value for key, value in values.items()
                                if not key.startswith('_')}
                         for name, values in getattr(self, 'final_counters', {}).items()},
            'redesign_steps': self.redesign_steps,
            'plant_divergences': self.reported_divergences,
            'processes': [{'role': p.role, 'pid': p.pid, 'log': p.log_path,
                           'exit_code': p.report.returncode if p.report else None,
                           'stopped_by': p.report.how if p.report else None}
                          for p in self.processes],
        }

    def write_outputs(self):
        """Write the figure and the JSON summary."""
        args, designer = self.args, self.designer
        steps, X = self.observer.trajectory()
        if len(steps):
            model_name = self.params['plant']['model']
            plot_live_run(args.plot, self.blocks, steps, X, self.redesign_steps,
                          title='live loop, %s: %s, gamma %g, relax %s, accept %s'
                          % (model_name.replace('_', ' '), designer['formulation'],
                             designer['gamma'], designer['relax'], designer['accept']),
                          scheduling=model_name in ('paper_example', 'paper_actuator'))
            self.say('figure: %s' % args.plot)
        save_json(args.json, self.summary())
        self.say('summary: %s' % args.json)

    def stop_processes(self):
        """Stop the node processes; return whether all exited with 0 on SIGINT."""
        reports = stop_all(self.processes, timeout_s=10.0)
        for report in reports:
            self.say('stopped %s' % report)
        return all(r.returncode == 0 and r.how == 'SIGINT' for r in reports)


def _number(value):
    return '-' if value is None else '%.4g' % value


def _interrupt(signum, frame):
    raise KeyboardInterrupt


def main(argv=None):
    """Run the live demo; exit status 0 unless the loop broke."""
    args = build_parser().parse_args(argv)
    if args.iterations < 1 or args.steps_per_iteration < 1:
        print('live_demo: --iterations and --steps-per-iteration must be >= 1', file=sys.stderr)
        return 2
    try:
        demo = Demo(args)
    except (FileNotFoundError, KeyError, ValueError) as error:
        print('live_demo: cannot start: %s' % error, file=sys.stderr)
        return 2
    code = 0
    signal.signal(signal.SIGTERM, _interrupt)  # stop the nodes cleanly on SIGTERM too
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        demo.start()
        demo.run()
    except LoopError as error:
        demo.say('LOOP BROKE: %s' % error)
        code = 1
    except KeyboardInterrupt:
        demo.say('interrupted')
        code = 130
    finally:
        if not demo.stop_processes():
            demo.say('not every node exited cleanly on SIGINT (see above)')
        if demo.observer is not None:
            try:
                demo.write_outputs()
            except Exception as error:  # noqa: B902 -- report it, the run itself is done
                demo.say('could not write the outputs: %s' % error)
            if demo.observer.state_count() == 0 and code == 0:
                code = 1
            demo.observer.close()
    return code


if __name__ == '__main__':
    sys.exit(main())
