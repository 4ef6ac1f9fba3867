"""
Live demo: the plant, the controller and the designer as three processes, redesigning in turn.

The demo starts ``dc_plant`` (paper example, lockstep, ``on_divergence='reset'``),
``dc_controller`` (initial gain ``K0``, default zero) and ``dc_designer`` (formulation
``dc``, ``gamma`` 10, ``--relax`` soft, ``--accept`` simulate, designing on the newest 2000
pairs: the configuration ``iterate`` measures offline) as separate processes, each with DDS
discovery confined to this machine and a ROS domain of the demo's own. A node of its own
(:class:`LoopObserver`) records ``/dc/state``, ``/dc/input`` and ``/diagnostics``. It lets
the loop run a block of steps under the gain in force, calls ``/dc_designer/redesign``,
waits until the controller applies a published gain, and repeats; it prints one line per
redesign, writes a figure and a JSON summary, and stops the processes cleanly.

Exit status 0 unless the loop itself broke (a node process died, or no steps happened).
"""

import argparse
import json
import os
import shutil
import signal
import sys
import threading
import time

from dc_designer.design import RELAXATIONS
from dc_designer.loop_runner import (find_install_root, format_gain, loop_environment,
                                     plot_run, stage_costs, start_node, stop_all)
from dc_plant.contract import LOOP_QOS
from dc_plant.executor import BackgroundNode
from dc_plant.models import make_model
from diagnostic_msgs.msg import DiagnosticArray
import numpy as np
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

REDESIGN_SERVICE = '/dc_designer/redesign'
NS_PER_S = 1_000_000_000
DEFAULT_K0 = (0.0, 0.0)
DEFAULT_WINDOW = 2000
PEER_SETTLE_S = 1.0


class LoopError(RuntimeError):
    """The loop itself broke: a node process died, or the plant stopped stepping."""


class LoopObserver(BackgroundNode):
    """
    A node in a private rclpy context that records the loop and calls the redesign service.

    It subscribes ``/dc/state``, ``/dc/input`` (the loop's QoS) and ``/diagnostics`` and is
    spun by a SingleThreadedExecutor (``spin_once`` in a loop) in a daemon thread; the
    accessors copy under a lock, so they may be called from any thread.

    Parameters
    ----------
    domain_id : int
        ROS domain of the loop.
    dt : float
        The plant's step length (stamps are ``k * dt``).
    node_name : str
        Name of the observer node.

    """

    def __init__(self, domain_id, dt=0.1, node_name='dc_live_demo'):
        self.dt_ns = int(round(dt * NS_PER_S))
        self._lock = threading.Lock()
        self._states = {}
        self._inputs = {}
        self._state_order = []
        self._gaps = []
        self._diagnostics = {}
        self._diagnostics_count = {}
        super().__init__(node_name, domain_id)
        self.node.create_subscription(JointState, '/dc/state', self._on_state, LOOP_QOS)
        self.node.create_subscription(JointState, '/dc/input', self._on_input, LOOP_QOS)
        self.node.create_subscription(DiagnosticArray, '/diagnostics', self._on_diagnostics,
                                      10)
        self._client = self.node.create_client(Trigger, REDESIGN_SERVICE)
        self.start_spinning()

    # -- callbacks -------------------------------------------------------------------------

    def _step_of(self, header):
        stamp = int(header.stamp.sec) * NS_PER_S + int(header.stamp.nanosec)
        return stamp // self.dt_ns

    def _on_state(self, msg):
        k = self._step_of(msg.header)
        x = np.array(msg.position, dtype=float)
        with self._lock:
            if self._state_order and k > self._state_order[-1] + 1:
                self._gaps.append((self._state_order[-1], k, x))
            self._states[k] = x
            self._state_order.append(k)

    def _on_input(self, msg):
        k = self._step_of(msg.header)
        u = np.array(msg.effort, dtype=float)
        with self._lock:
            self._inputs[k] = u

    def _on_diagnostics(self, msg):
        now = time.monotonic()
        with self._lock:
            for status in msg.status:
                values = {item.key: item.value for item in status.values}
                values['_message'] = status.message
                values['_received'] = now
                self._diagnostics[status.name] = values
                self._diagnostics_count[status.name] = (
                    self._diagnostics_count.get(status.name, 0) + 1)

    # -- accessors -------------------------------------------------------------------------

    def latest_step(self):
        """Return the step number of the newest state received (``-1`` before any)."""
        with self._lock:
            return self._state_order[-1] if self._state_order else -1

    def state_count(self):
        """Return how many states were received."""
        with self._lock:
            return len(self._state_order)

    def gaps(self):
        """Return the jumps ``(k_before, k_after, x_after)`` in the step numbers."""
        with self._lock:
            return list(self._gaps)

    def other_nodes(self):
        """Return the ``namespace/name`` of every other node this observer discovered."""
        own = (self.node.get_namespace(), self.node.get_name())
        return sorted('%s/%s' % (namespace.rstrip('/'), name) for name, namespace
                      in self.node.get_node_names_and_namespaces() if (namespace, name) != own)

    def endpoints(self, topic):
        """Return ``(publishers, subscribers)``: node names on ``topic`` in the graph."""
        publishers = {info.node_name for info in self.node.get_publishers_info_by_topic(topic)}
        subscribers = {info.node_name
                       for info in self.node.get_subscriptions_info_by_topic(topic)}
        return publishers, subscribers

    def peers_ready(self):
        """
        Return whether designer and controller spin and show their loop endpoints.

        Both have published diagnostics, and the graph shows ``dc_controller`` publishing
        ``/dc/input`` and subscribing ``/dc/state``, and ``dc_designer`` subscribing both.
        The plant itself waits only for the designer's ``/dc/state`` subscription, so a
        plant started earlier could step before the designer receives ``/dc/input``.
        """
        if not all(self.diagnostics_count(name) for name in ('dc_designer', 'dc_controller')):
            return False
        input_publishers, input_subscribers = self.endpoints('/dc/input')
        _, state_subscribers = self.endpoints('/dc/state')
        return ('dc_controller' in input_publishers and 'dc_designer' in input_subscribers
                and {'dc_controller', 'dc_designer'} <= state_subscribers)

    def diagnostics(self, name):
        """Return the newest diagnostics values of node ``name`` (a dict, or ``None``)."""
        with self._lock:
            values = self._diagnostics.get(name)
            return None if values is None else dict(values)

    def diagnostics_count(self, name):
        """Return how many diagnostics messages of node ``name`` arrived."""
        with self._lock:
            return self._diagnostics_count.get(name, 0)

    def trajectory(self, first=0, stop=None):
        """Return ``(steps, X)`` of the states with ``first <= k < stop``, in step order."""
        with self._lock:
            steps = [k for k in self._state_order if k >= first and (stop is None or k < stop)]
            X = [self._states[k] for k in steps]
        return np.array(steps, dtype=int), _stack(X)

    def pairs(self, first=0, stop=None):
        """Return ``(steps, X, U)``: the states with ``first <= k < stop`` and their inputs."""
        with self._lock:
            steps = [k for k in self._state_order if k >= first and (stop is None or k < stop)
                     and k in self._inputs]
            X = [self._states[k] for k in steps]
            U = [self._inputs[k] for k in steps]
        return np.array(steps, dtype=int), _stack(X), _stack(U)

    # -- waiting and the service -----------------------------------------------------------

    def wait_for(self, predicate, timeout_s, poll_s=0.02):
        """Return ``True`` once ``predicate()`` holds, ``False`` after ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while True:
            if predicate():
                return True
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)

    def fresh_diagnostics(self, name, timeout_s):
        """Wait for the next diagnostics message of node ``name``; return it or ``None``."""
        count = self.diagnostics_count(name)
        if self.wait_for(lambda: self.diagnostics_count(name) > count, timeout_s):
            return self.diagnostics(name)
        return None

    def redesign(self, timeout_s):
        """
        Call ``/dc_designer/redesign`` and return ``(success, body)``.

        ``body`` is the response's JSON object (``{'unparsed': text}`` if it is not JSON).

        Raises
        ------
        TimeoutError
            The service was not available, or did not answer, within ``timeout_s``.

        """
        deadline = time.monotonic() + timeout_s
        if not self._client.wait_for_service(timeout_sec=timeout_s):
            raise TimeoutError('%s not available after %g s' % (REDESIGN_SERVICE, timeout_s))
        done = threading.Event()
        future = self._client.call_async(Trigger.Request())
        future.add_done_callback(lambda _: done.set())
        if not done.wait(max(deadline - time.monotonic(), 0.0)):
            self._client.remove_pending_request(future)
            raise TimeoutError('%s did not answer within %g s' % (REDESIGN_SERVICE, timeout_s))
        response = future.result()
        try:
            body = json.loads(response.message)
        except ValueError:
            body = {'unparsed': response.message}
        return bool(response.success), body


def observe_quiet_domain(install_root, node_name='dc_live_demo', dt=0.1, listen_s=1.5,
                         attempts=5):
    """
    Return ``(env, observer)`` for a ROS domain in which no other node is found.

    The domain lock of :func:`dc_plant.ros_env.allocate_domain_id` only excludes live
    allocating processes; node processes that outlived theirs still use the domain. So an
    observer listens for ``listen_s`` first, and a domain with nodes in it is left (kept
    locked) for the next free one.

    Raises
    ------
    LoopError
        Every domain tried had other nodes in it.

    """
    busy = []
    for _ in range(attempts):
        env = loop_environment(install_root)
        observer = LoopObserver(int(env['ROS_DOMAIN_ID']), dt=dt, node_name=node_name)
        time.sleep(listen_s)
        others = observer.other_nodes()
        if not others:
            return env, observer
        observer.close()
        busy.append('%s (%s)' % (env['ROS_DOMAIN_ID'], ', '.join(others[:4])))
    raise LoopError('no quiet ROS domain found; nodes found in domains %s' % '; '.join(busy))


def _stack(rows):
    return np.array(rows, dtype=float) if rows else np.zeros((0, 0))


# -- the demo ---------------------------------------------------------------------------------

def build_parser():
    """Return the command-line parser of ``live_demo``."""
    parser = argparse.ArgumentParser(
        prog='live_demo', description='Run plant, controller and designer as three processes '
        'and redesign the gain from live data, block after block.')
    parser.add_argument('--relax', default='soft', choices=RELAXATIONS,
                        help="designer relaxation (default soft; 'none' = strict designs "
                        'only, which the paper example refuses as infeasible)')
    parser.add_argument('--accept', default='simulate', choices=('none', 'simulate'),
                        help="designer acceptance test: 'simulate' (default) publishes a "
                        'design only through the trust-region test on the model '
                        "(dc_designer.acceptance); 'none' publishes every certified design")
    parser.add_argument('--iterations', type=int, default=6, help='redesigns (default 6)')
    parser.add_argument('--steps-per-iteration', type=int, default=500,
                        help='steps of each block before a redesign (default 500)')
    parser.add_argument('--K0', default=','.join('%g' % v for v in DEFAULT_K0),
                        help='initial gain of the controller, row-major (default 0,0)')
    parser.add_argument('--seed', type=int, default=1, help='seed of the plant noise '
                        '(the controller uses seed + 1; default 1)')
    parser.add_argument('--gamma', type=float, default=10.0, help='DC weight (default 10)')
    parser.add_argument('--plot', default=os.path.join('out', 'live_demo.png'),
                        help='figure to write (default out/live_demo.png)')
    parser.add_argument('--json', default=os.path.join('out', 'live_demo.json'),
                        help='summary to write (default out/live_demo.json)')
    parser.add_argument('--log-dir', default=os.path.join('out', 'live_demo_run'),
                        help='node logs, parameter files and the designer output '
                        '(default out/live_demo_run)')
    parser.add_argument('--window', type=int, default=None,
                        help='designer window: design on the newest this many pairs (default '
                        '%d; 0 = all data)' % DEFAULT_WINDOW)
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
        self.model = make_model('paper_example')
        K0 = [float(value) for value in args.K0.split(',')]
        self.K0 = np.array(K0).reshape(self.model.n_u, self.model.n_x)
        self.processes = []
        self.observer = None
        self.domain_id = None
        self.rows = []
        self.blocks = []
        self.redesign_steps = []
        self.reported_divergences = 0
        self.reported_gaps = 0
        self.window = DEFAULT_WINDOW if args.window is None else args.window
        self._tty = sys.stdout.isatty()

    def say(self, text):
        """Print a line (after clearing a progress line)."""
        if self._tty:
            sys.stdout.write('\r\033[K')
        print(text, flush=True)

    # -- set-up ----------------------------------------------------------------------------

    def start(self):
        """Start the observer and the three node processes."""
        args = self.args
        install_root = find_install_root()
        log_dir = os.path.abspath(args.log_dir)
        designer_dir = os.path.join(log_dir, 'designer_output')
        # A data set left there by an earlier run would be restored by the designer.
        shutil.rmtree(designer_dir, ignore_errors=True)
        os.makedirs(designer_dir)
        # The observer subscribes first so it sees the plant's first state.
        env, self.observer = observe_quiet_domain(install_root)
        env['ROS_LOG_DIR'] = os.path.join(log_dir, 'ros_log')
        self.domain_id = int(env['ROS_DOMAIN_ID'])
        self.say('live demo: paper example, lockstep, K0 = %s; designer dc, gamma %g, relax '
                 '%s, accept %s, window %s; ROS domain %s, discovery %s; logs in %s'
                 % (format_gain(self.K0), args.gamma, args.relax, args.accept,
                    'the newest %d pairs' % self.window if self.window else 'all data',
                    env['ROS_DOMAIN_ID'], env['ROS_AUTOMATIC_DISCOVERY_RANGE'], log_dir))
        designer = {'model': 'paper_example', 'formulation': 'dc', 'gamma': args.gamma,
                    'relax': args.relax, 'output_dir': designer_dir, 'persist_every': 0,
                    'window': self.window, 'accept': args.accept,
                    # Cheaper per recorded message: the designer keeps up with the full-speed
                    # lockstep loop on 2 cores better (it is not in the loop; nothing waits).
                    'executor': 'events'}
        controller = {'K': self.K0.reshape(-1).tolist(), 'seed': args.seed + 1}
        plant = {'model': 'paper_example', 'mode': 'lockstep', 'seed': args.seed,
                 'on_divergence': 'reset'}
        for role, params in (('designer', designer), ('controller', controller)):
            self.processes.append(start_node(role, params, env, log_dir, install_root))
        # The plant starts once designer and controller spin (their first diagnostics), so
        # the designer's /dc/input subscription is matched before the first input: the
        # plant itself only waits for the designer's /dc/state subscription.
        self.wait_until(self.observer.peers_ready, self.STARTUP_TIMEOUT_S,
                        'designer and controller to come up')
        time.sleep(PEER_SETTLE_S)  # for the controller-designer match the graph cannot show
        self.processes.append(start_node('plant', plant, env, log_dir, install_root))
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
        deadline = time.monotonic() + timeout_s
        while not predicate():
            self.check_processes()
            if time.monotonic() >= deadline:
                raise LoopError('%s did not happen within %g s' % (what, timeout_s))
            time.sleep(0.05)

    # -- blocks ----------------------------------------------------------------------------

    def report_plant_events(self):
        """Say it when the plant diverged and restarted from x0."""
        plant = self.observer.diagnostics('dc_plant') or {}
        divergences = int(plant.get('divergences', 0) or 0)
        gaps = self.observer.gaps()
        if divergences > self.reported_divergences:
            self.say('  !! the plant diverged (|x| reached the divergence bound 100); it '
                     'restarted from x0 (on_divergence=reset); %d divergence(s) so far'
                     % divergences)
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
        values = self.observer.diagnostics('dc_controller') or {}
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
        """Run the blocks and redesigns; return the summary dict."""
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
            block, X = self.block_summary(first, stop)
            self.blocks.append(('block %d, K=%s' % (iteration, format_gain(gain)), X))
            row = dict(iteration=iteration, gain_in_force=gain, gain_version=version, **block)
            row.update(redesign_wall_s=solve_s, success=success,
                       **{key: body.get(key) for key in (
                           'status', 'certified', 'certified_scope', 'K', 'n_samples',
                           'n_vertices', 'divergence', 'reason', 'samples', 'published')})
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
        plant = self.observer.fresh_diagnostics('dc_plant', 2.5) or {}
        designer = self.observer.diagnostics('dc_designer') or {}
        self.say('plant: %s steps, %s divergence(s), %s late input(s); designer: %s pairs, '
                 '%s dropped late, %s unpaired'
                 % (plant.get('step'), plant.get('divergences'), plant.get('late_inputs'),
                    designer.get('samples'), designer.get('dropped_late'),
                    designer.get('unpaired')))
        self.final_counters = {'plant': plant, 'designer': designer}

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
        if row['success']:
            text += ', K=%s, divergence %s, certified on %s' % (
                format_gain(row['K']), _number(row['divergence']), row['certified_scope'])
            if row.get('accept_alpha') is not None:
                text += '; acceptance test took alpha %g: K=%s published' % (
                    row['accept_alpha'], format_gain(row['K_published']))
        else:
            text += ' -- REFUSED, no gain published, K stays %s; reason: %s' % (
                format_gain(row['gain_in_force']), row['reason'])
        return text

    def summary(self):
        """Return the JSON summary of the run."""
        args = self.args
        return {
            'ros_domain_id': self.domain_id,
            'config': {'model': 'paper_example', 'mode': 'lockstep', 'K0': self.K0.tolist(),
                       'formulation': 'dc', 'gamma': args.gamma, 'relax': args.relax,
                       'accept': args.accept, 'seed': args.seed,
                       'steps_per_iteration': args.steps_per_iteration,
                       'iterations': args.iterations, 'on_divergence': 'reset',
                       'window': self.window},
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
        args = self.args
        steps, X = self.observer.trajectory()
        if len(steps):
            plot_run(args.plot, self.blocks, steps, X, self.redesign_steps,
                     title='live loop, paper example: dc, gamma %g, relax %s, accept %s'
                     % (args.gamma, args.relax, args.accept))
            self.say('figure: %s' % args.plot)
        os.makedirs(os.path.dirname(os.path.abspath(args.json)), exist_ok=True)
        with open(args.json, 'w') as handle:
            json.dump(self.summary(), handle, indent=1)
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
    demo = Demo(args)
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
    except FileNotFoundError as error:
        demo.say('cannot start: %s' % error)
        code = 2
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
