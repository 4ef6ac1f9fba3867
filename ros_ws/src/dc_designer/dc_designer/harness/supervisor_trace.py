"""
``supervisor_trace``: push a diverging gain into a live loop and show the supervisor revert it.

The plant is linear and open-loop unstable (``x+ = A x + B u + w``, eigenvalue 1.02), run in
real time; the controller starts from a stabilising gain with ``supervise: true``. After
``--push-after`` states this program publishes ``K_bad`` on ``/dc/gain``; under it the
closed loop grows by 1.3 per step. It records every state and input, waits for the
supervisor's revert and for the plant's last step, stops the nodes, and prints and writes:

- the step of the switch (the first input from ``K_bad``), of the first state beyond the
  trigger (``margin * state_bound``) and of the revert (the first input from the restored
  gain), the steps between them, the largest ``|x_i|`` against the stated bound;
- the supervisor's event as published on ``/dc_controller/supervisor``;
- a figure: ``max_i |x_i|`` per step with the trigger and the bound, and the gain in force.

Usage::

    ros2 run dc_designer supervisor_trace [--json FILE] [--plot FILE] [--log-dir DIR]
"""

import argparse
import json
import os
import sys
import time

from dc_designer.experiments.plots import plot_supervisor_trace
from dc_designer.harness.observer import observe_quiet_domain
from dc_designer.harness.processes import find_install_root, LoopStartError, start_loop, \
    stop_all
from dc_designer.recording.datafiles import save_json
import numpy as np

A = [1.02, 0.1, 0.0, 0.95]
B = [0.0, 0.5]
W = [0.02, 0.0, 0.0, 0.02]
K_START = [-0.4, -0.5]  # A + B K_START: spectral radius about 0.94
K_BAD = [0.0, 0.7]  # A + B K_BAD = [[1.02, 0.1], [0, 1.30]]
DT = 0.1


def build_parser():
    """Return the argument parser of ``supervisor_trace``."""
    parser = argparse.ArgumentParser(
        prog='supervisor_trace', description='Push a diverging gain into a live loop with the '
        "controller's supervisor on; report and plot the revert.")
    parser.add_argument('--steps', type=int, default=1500, help='plant steps (default 1500)')
    parser.add_argument('--push-after', type=int, default=300,
                        help='states before the bad gain is pushed (default 300)')
    parser.add_argument('--rate-hz', type=float, default=100.0,
                        help='real-time plant rate (default 100)')
    parser.add_argument('--state-bound', type=float, default=20.0,
                        help='supervise_state_bound (default 20)')
    parser.add_argument('--margin', type=float, default=0.5,
                        help='supervise_margin (default 0.5)')
    parser.add_argument('--seed', type=int, default=51, help='plant noise seed (default 51)')
    parser.add_argument('--json', default=os.path.join('out', 'supervisor_trace.json'))
    parser.add_argument('--plot', default=os.path.join('out', 'supervisor_trace.png'))
    parser.add_argument('--log-dir', default=os.path.join('out', 'supervisor_trace_run'))
    return parser


def loop_parameters(args, log_dir):
    """Return ``{role: parameters}`` of the run."""
    linear = {'model': 'linear', 'linear.A': A, 'linear.B': B}
    return {
        'plant': dict(linear, W=W, seed=args.seed, mode='realtime', rate_hz=args.rate_hz,
                      dt=DT, divergence_bound=1000.0, max_steps=args.steps),
        'controller': {'K': K_START, 'V': [0.0], 'supervise': True,
                       'supervise_state_bound': args.state_bound,
                       'supervise_margin': args.margin, 'supervise_steps': 2000,
                       'supervise_window': 100},
        'designer': dict(linear, persist_every=0,
                         output_dir=os.path.join(log_dir, 'designer')),
    }


def wait(predicate, timeout_s, what):
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > deadline:
            raise TimeoutError('timed out after %g s waiting for %s' % (timeout_s, what))
        time.sleep(0.05)


def analyse(states, inputs, events, trigger, state_bound):
    """
    Return the trace's figures from the recorded ``{step: x}``, ``{step: u}`` and events.

    With ``V = 0`` every input is exactly ``K x``: the gain behind each input is read off it.
    """
    steps = sorted(states)
    X = np.array([states[k] for k in steps])

    def from_gain(k, K):
        return k in inputs and np.allclose(inputs[k], np.dot(K, states[k]), rtol=0,
                                           atol=1e-12)

    switch = next(k for k in steps if from_gain(k, K_BAD) and not from_gain(k, K_START))
    crossing = next(k for k in steps if k >= switch and np.max(np.abs(states[k])) > trigger)
    revert = next(k for k in steps if k >= switch and from_gain(k, K_START))
    (event,) = [e for e in events if e['kind'] == 'revert']
    in_force = [('K_bad' if switch <= k < revert else 'K_start') for k in steps]
    return {'switch_step': switch, 'first_step_beyond_trigger': crossing,
            'revert_step': revert, 'steps_switch_to_revert': revert - switch,
            'steps_crossing_to_revert': revert - crossing,
            'max_abs_x': float(np.max(np.abs(X))), 'trigger': trigger,
            'state_bound': state_bound, 'within_bound': bool(np.max(np.abs(X)) < state_bound),
            'event': event, 'event_step': event['stamp'] // int(round(DT * 1e9)),
            'steps': steps, 'max_abs_x_per_step': np.max(np.abs(X), axis=1).tolist(),
            'gain_in_force': in_force}


def main(argv=None):
    """Run the trace; print the figures; exit 0, 1 if the loop or the revert failed."""
    args = build_parser().parse_args(argv)
    log_dir = os.path.abspath(args.log_dir)
    os.makedirs(log_dir, exist_ok=True)
    install_root = find_install_root()
    env, observer = observe_quiet_domain(install_root, node_name='dc_supervisor_trace', dt=DT)
    env['ROS_LOG_DIR'] = os.path.join(log_dir, 'ros_log')
    params = loop_parameters(args, log_dir)
    started = {}
    try:
        start_loop(params, env, log_dir, install_root, observer.peers_ready, started=started)
        wait(lambda: observer.state_count() >= args.push_after, 60.0,
             '%d states' % args.push_after)
        observer.publish_gain(np.reshape(K_BAD, (1, 2)))
        print('pushed K_bad = %s after %d states' % (K_BAD, observer.state_count()))
        wait(lambda: any(e['kind'] == 'revert' for e in observer.supervisor_events()), 30.0,
             'the revert')
        wait(lambda: (observer.diagnostics('dc_plant') or {}).get('finished') == 'true',
             args.steps / args.rate_hz + 60.0, 'the plant to finish')
        time.sleep(0.5)
    except (LoopStartError, TimeoutError) as error:
        print('supervisor_trace: %s' % error, file=sys.stderr)
        return 1
    finally:
        stop_all(list(started.values()))
        with observer._lock:
            states = dict(observer._states)
            inputs = dict(observer._inputs)
        events = observer.supervisor_events()
        observer.close()
    trigger = args.margin * args.state_bound
    result = analyse(states, inputs, events, trigger, args.state_bound)
    result.update(rate_hz=args.rate_hz, seed=args.seed, K_start=K_START, K_bad=K_BAD,
                  plant_steps=args.steps, states_seen=len(states))
    print('switch to K_bad at step %d; first state beyond the trigger %g at step %d; revert '
          'at step %d (%d steps after the switch, %d after the crossing)'
          % (result['switch_step'], trigger, result['first_step_beyond_trigger'],
             result['revert_step'], result['steps_switch_to_revert'],
             result['steps_crossing_to_revert']))
    print('max |x_i| = %.4g against the stated bound %g: %s'
          % (result['max_abs_x'], args.state_bound,
             'within' if result['within_bound'] else 'CROSSED'))
    print('supervisor event: %s' % json.dumps(result['event']))
    plot_supervisor_trace(args.plot, result)
    save_json(args.json, result)
    print('figure: %s\nsummary: %s' % (args.plot, args.json))
    return 0 if result['within_bound'] else 1


if __name__ == '__main__':
    sys.exit(main())
