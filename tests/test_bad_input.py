"""
Bad input into a running loop and at start-up: refused, counted exactly, harmless.

Every test runs the real node processes over real DDS in a ROS domain of its own (see
``conftest.py``); a :class:`~probes.Probe` node in this process injects messages, calls the
parameter services and records every ``/dc/state``, ``/dc/input`` and ``/dc/gain`` message.

* ``TestBadMessages``: NaN, Inf, wrong sizes, absurd magnitudes and broken layouts on the
  three loop topics are refused and counted exactly (plant ``refused_inputs``, controller
  ``refused_states`` / ``refused_gains``, designer ``refused_messages``), the gain in force
  does not change, no node publishes a non-finite value, and bad parameter sets over
  ``/<node>/set_parameters`` are refused with the reason while the old values stay.
* ``TestBadStartupParameters``: each node exits with status 2 and one log line naming the
  parameter and the expectation, without a traceback.
"""

import concurrent.futures
import math
import subprocess
import sys

from dc_common.contract import (CONTROLLER_NODE, DESIGNER_NODE, GAIN_TOPIC, INPUT_TOPIC,
                                PLANT_NODE, STATE_TOPIC)
from dc_designer.harness.processes import (executable_path, find_install_root,
                                           loop_environment, NODES, params_file_text)
from probes import (controller_gain, counter, gain_msg, GOOD_DIMS, joint_state, K_START,
                    LINEAR_W, log_lines, Probe, wait_counts, WAIT_S)
import pytest

BAD_STATES = [  # to the controller (refused_states) and the designer (refused_messages)
    joint_state([math.nan, 0.0]),
    joint_state([0.0, math.inf]),
    joint_state([1.0, 2.0, 3.0]),                 # wrong size
    joint_state([]),                              # empty
    joint_state([1e9, 0.0]),                      # beyond state_bound 1e6
    joint_state([0.0, -1e300]),
]
BAD_INPUTS = [  # to the plant (refused_inputs) and the designer (refused_messages)
    joint_state(efforts=[math.nan]),
    joint_state(efforts=[math.inf]),
    joint_state(efforts=[-math.inf]),
    joint_state(efforts=[1.0, 2.0]),              # wrong size
    joint_state(efforts=[]),
    joint_state(efforts=[1e7]),                   # beyond input_bound 1e6
    joint_state(efforts=[-1e300]),
]
BAD_GAINS = [  # to the controller (refused_gains)
    gain_msg([math.nan, 0.0], GOOD_DIMS),
    gain_msg([0.0, math.inf], GOOD_DIMS),
    gain_msg([1.0, 2.0, 3.0], [('rows', 1, 3), ('cols', 3, 3)]),  # K of another n_x
    gain_msg([1.0, 2.0, 3.0], GOOD_DIMS),                        # layout 1x2, 3 values
    gain_msg([1.0], GOOD_DIMS),                                  # layout 1x2, 1 value
    gain_msg([-0.3, -0.6], [('cols', 2, 2), ('rows', 1, 2)]),    # labels swapped
    gain_msg([-0.3, -0.6], GOOD_DIMS, data_offset=1),
    gain_msg([-0.3, -0.6], []),                                  # no layout
    gain_msg([1e4, 0.0], GOOD_DIMS),                             # beyond gain_bound 1e3
]

# (node, parameter, refused value, text the reason must contain)
BAD_RUNTIME_PARAMETERS = [
    ('dc_plant', 'rate_hz', -5.0, 'Parameter rate_hz out of range'),
    ('dc_plant', 'rate_hz', 'fast', 'invalid parameter rate_hz: expected a rate in Hz'),
    ('dc_plant', 'input_timeout_s', 0.0, 'input_timeout_s: expected a positive number'),
    ('dc_plant', 'model', 'linear', 'read-only parameter: model'),
    ('dc_plant', 'dt', 0.5, 'read-only parameter: dt'),
    ('dc_controller', 'K', [math.nan, 0.0], 'expected finite entries'),
    ('dc_controller', 'K', [1.0, 2.0, 3.0], 'expected n_u*n_x = 1*2 = 2'),
    ('dc_controller', 'K', [2e3, 0.0], 'exceeds gain_bound'),
    ('dc_controller', 'V', [-1.0], 'V: expected a positive semidefinite matrix'),
    ('dc_controller', 'gain_bound', 0.0, 'gain_bound: expected a positive'),
    ('dc_controller', 'gain_bound', 0.45, 'the gain in force has max |K_ij| = 0.5'),
    ('dc_controller', 'state_bound', -1.0, 'Parameter state_bound out of range'),
    ('dc_controller', 'state_bound', 0.0, 'state_bound: expected a positive'),
    ('dc_controller', 'n_x', 3, 'read-only parameter: n_x'),
    ('dc_designer', 'gamma', -1.0, 'Parameter gamma out of range'),
    ('dc_designer', 'gamma', 'big', 'invalid parameter gamma: expected a finite number >= 0'),
    ('dc_designer', 'Q', [1.0, 2.0, 0.0, 1.0], 'Q: expected a symmetric matrix'),
    ('dc_designer', 'R', [0.0], 'R: expected a positive definite matrix'),
    ('dc_designer', 'W', [-1.0, 0.0, 0.0, 1.0], 'W: expected a positive semidefinite'),
    ('dc_designer', 'V', [1.0, 0.0, 0.0, 1.0], 'V: expected shape (1, 1)'),
    ('dc_designer', 'window', -3, 'Parameter window out of range'),
    ('dc_designer', 'window', 2.5, 'invalid parameter window: expected an integer >= 0'),
    ('dc_designer', 'state_bound', 0.0, 'state_bound: expected a positive finite number'),
    ('dc_designer', 'formulation', 'h_infinity',
     "invalid parameter formulation: expected one of 'lqr', 'robust', 'dc'"),
    ('dc_designer', 'model', 'linear', 'read-only parameter: model'),
]
REFUSED_K_SETS = sum(1 for node, name, _, _ in BAD_RUNTIME_PARAMETERS
                     if (node, name) == ('dc_controller', 'K'))
# Accepted sets (the check can say yes): node, parameter, new value.
GOOD_RUNTIME_PARAMETERS = [
    ('dc_plant', 'rate_hz', 150.0),
    ('dc_controller', 'gain_bound', 500.0),
    ('dc_designer', 'gamma', 5.0),
]


# An open-loop stable plant (spectral radius 0.95): a realtime plant holds its last input
# when the controller is late, and a starved controller on an unstable plant (the shared
# LINEAR, 1.02) lets the state grow past the divergence bound in a second and a half at
# 150 Hz, as it did under heavy load. Here only an applied bad input can make it diverge.
STABLE_LINEAR = {'linear.A': [0.9, 0.1, 0.0, 0.95], 'linear.B': [0.0, 0.5]}


@pytest.fixture(scope='class')
def bad_input_run(start_loop):
    """Inject bad messages and parameter sets into a running linear loop; record it all."""
    loop = start_loop(
        'bad_input',
        # Realtime at 100 Hz: a steady loop that leaves the CPU to the test.
        plant=dict(STABLE_LINEAR, model='linear', W=LINEAR_W, mode='realtime', rate_hz=100.0,
                   seed=11),
        controller={'K': K_START, 'V': [0.05], 'seed': 12},
        designer=dict(STABLE_LINEAR, model='linear', W=LINEAR_W, V=[0.05], persist_every=0),
        probe=Probe)
    probe = loop.probe
    run = {'loop': loop}
    loop.wait_for(lambda: int((loop.observer.diagnostics('dc_plant') or {}).get('step', 0))
                  >= 20, 60.0, 'the first plant steps')
    run['before'] = {name: loop.diagnostics(name)
                     for name in ('dc_plant', 'dc_controller', 'dc_designer')}
    # Readers: /dc/state controller, designer, observer, probe; /dc/input plant, designer,
    # observer, probe; /dc/gain controller, probe.
    probe.inject(STATE_TOPIC, BAD_STATES, readers=4)
    probe.inject(INPUT_TOPIC, BAD_INPUTS, readers=4)
    # /dc/gain keeps only the newest message (depth 1): one at a time, each once the
    # controller has logged the one before (the ack only says it was received).
    controller = loop.process('controller')
    for index, msg in enumerate(BAD_GAINS):
        probe.inject(GAIN_TOPIC, [msg], readers=2)
        loop.wait_for(lambda: len(log_lines(controller, 'refused gain from /dc/gain'))
                      > index, WAIT_S, 'the controller to refuse bad gain %d' % index)
    base = run['before']
    wanted = {
        PLANT_NODE: {'refused_inputs': counter(base['dc_plant'], 'refused_inputs')
                     + len(BAD_INPUTS)},
        CONTROLLER_NODE: {
            'refused_states': counter(base['dc_controller'], 'refused_states')
            + len(BAD_STATES),
            'refused_gains': counter(base['dc_controller'], 'refused_gains') + len(BAD_GAINS)},
        DESIGNER_NODE: {'refused_messages': counter(base['dc_designer'], 'refused_messages')
                        + len(BAD_STATES) + len(BAD_INPUTS)},
    }
    run['wanted'] = wanted
    for name, counts in wanted.items():
        wait_counts(loop, name, counts)
    # One more report each: a late duplicate count would show here.
    run['after'] = {name: loop.diagnostics(name) for name in wanted}
    # Run-time parameter sets.
    run['old_values'] = {(node, name): probe.get_parameter(node, name)
                         for node, name, _, _ in BAD_RUNTIME_PARAMETERS}
    run['refusals'] = [(node, name, value, needle, probe.set_parameter(node, name, value))
                       for node, name, value, needle in BAD_RUNTIME_PARAMETERS]
    run['values_after'] = {(node, name): probe.get_parameter(node, name)
                           for node, name, _, _ in BAD_RUNTIME_PARAMETERS}
    run['accepted'] = [(node, name, value, probe.set_parameter(node, name, value),
                        probe.get_parameter(node, name))
                       for node, name, value in GOOD_RUNTIME_PARAMETERS]
    # The loop steps on after all of it: at 100 Hz, 50 more steps, however loaded the machine
    # (a bounded wait, not a rate: the run itself may have taken less than half a second).
    stepped = counter(base['dc_plant'], 'step') + 50
    loop.wait_for(lambda: int((loop.observer.diagnostics(PLANT_NODE) or {}).get('step', 0))
                  > stepped, 60.0, 'the plant to step on after the bad input')
    run['final'] = {name: loop.diagnostics(name) for name in wanted}
    return run


class TestBadMessages:
    """Bad messages and parameter sets into a running loop: refused, counted, harmless."""

    def test_bad_messages_refused_and_counted_exactly(self, bad_input_run):
        # 6 bad states, 7 bad inputs, 9 bad gains: each refused once, nothing else counted.
        for name, counts in bad_input_run['wanted'].items():
            after = bad_input_run['after'][name]
            for key, count in counts.items():
                assert counter(after, key) == count, (name, key, after)
        assert counter(bad_input_run['after']['dc_designer'], 'refused_messages') == 13

    def test_gain_in_force_unchanged(self, bad_input_run):
        before = controller_gain(bad_input_run['before']['dc_controller'])
        after = controller_gain(bad_input_run['after']['dc_controller'])
        assert before == after == (0, [K_START])
        assert bad_input_run['after']['dc_controller']['gain_source'] == 'initial'

    def test_loop_kept_stepping(self, bad_input_run):
        before = counter(bad_input_run['before']['dc_plant'], 'step')
        final = counter(bad_input_run['final']['dc_plant'], 'step')
        assert final > before + 50
        assert bad_input_run['final']['dc_plant']['diverged'] == 'false'

    def test_no_node_published_a_non_finite_value(self, bad_input_run):
        probe = bad_input_run['loop'].probe
        assert probe.non_finite_from_nodes() == []
        steps, _, _ = probe.node_states()
        assert len(steps) > 50 and len(probe.node_inputs()) > 50
        # The probe saw the injected messages too, so the check above can fail.
        assert probe.injected_seen(STATE_TOPIC) == len(BAD_STATES)
        assert probe.injected_seen(INPUT_TOPIC) == len(BAD_INPUTS)
        assert probe.injected_seen(GAIN_TOPIC) >= 1  # depth 1: at least the last one
        # No input carries the marker beyond the injected ones (the controller copies
        # frame_id): the controller never answered an injected state.

    def test_bad_runtime_parameters_refused_with_reason(self, bad_input_run):
        for node, name, value, needle, (successful, reason) in bad_input_run['refusals']:
            assert not successful, (node, name, value)
            assert needle in reason, (node, name, value, reason)

    def test_old_values_stay(self, bad_input_run):
        assert bad_input_run['values_after'] == bad_input_run['old_values']
        assert bad_input_run['old_values'][('dc_controller', 'K')] == K_START
        final = controller_gain(bad_input_run['final']['dc_controller'])
        assert final == (0, [K_START])
        # Each refused K set is a refused gain as well.
        assert counter(bad_input_run['final']['dc_controller'], 'refused_gains') == \
            bad_input_run['wanted']['dc_controller']['refused_gains'] + REFUSED_K_SETS

    def test_good_runtime_parameters_accepted(self, bad_input_run):
        for node, name, value, (successful, reason), now in bad_input_run['accepted']:
            assert successful, (node, name, reason)
            assert now == value


# -- bad parameters at start-up ----------------------------------------------------------------

# (role, parameters, text the log must contain: the parameter and what was expected)
BAD_STARTUP = [
    ('plant', {'model': 'pendulum'},
     "model: expected one of 'linear', 'mujoco_arm2', 'mujoco_cartpole', "
     "'mujoco_double_pendulum', 'paper_actuator', 'paper_example', or a class "
     "'package.module:ClassName' but found 'pendulum'"),
    ('plant', {'model': 'linear', 'linear.A': [1.0, 0.0, 0.0], 'linear.B': [0.0, 1.0]},
     'linear.A: expected n_x*n_x values'),
    ('plant', {'W': [1.0, 2.0, 0.0, 1.0]}, 'W: expected a symmetric matrix'),
    ('plant', {'W': [1.0, 0.0, 0.0, -1.0]}, 'W: expected a positive semidefinite matrix'),
    ('plant', {'dt': -0.1}, 'dt: expected a positive step length'),
    ('plant', {'rate_hz': 0.0}, 'rate_hz: expected a rate in Hz in (0, 100000]'),
    ('plant', {'mode': 'fast'}, "mode: expected one of 'lockstep', 'realtime'"),
    ('controller', {'K': [1.0, 2.0, 3.0]}, 'K: gain: expected n_u*n_x = 1*2 = 2'),
    ('controller', {'V': [-1.0]}, 'V: expected a positive semidefinite matrix'),
    ('controller', {'n_u': 2, 'K': [0.0] * 4, 'V': [1.0, 2.0, 0.0, 1.0]},
     'V: expected a symmetric matrix'),
    ('controller', {'gain_bound': -1.0}, 'gain_bound: expected a positive finite number'),
    ('controller', {'x_eq': [1.0, 2.0, 3.0]},
     'x_eq: expected n_x = 2 values (or none: zeros) but found 3'),
    ('plant', {'u_eq': [0.5, 0.5]}, 'u_eq: expected n_u = 1 values (or none: zeros) but found 2'),
    ('designer', {'x_eq': [1.0]}, 'x_eq: expected n_x = 2 values (or none: zeros) but found 1'),
    ('designer', {'offset': 'three_stage'},
     "offset: expected one of 'zero', 'two_stage' but found 'three_stage'"),
    ('designer', {'model': 'pendulum'},
     "model: expected one of 'linear', 'mujoco_arm2', 'mujoco_cartpole', "
     "'mujoco_double_pendulum', 'paper_actuator', 'paper_example', or a class "
     "'package.module:ClassName' but found 'pendulum'"),
    ('designer', {'model': 'no_such_package.models:Arm'},
     "model: model 'no_such_package.models:Arm': cannot import module 'no_such_package.models'"),
    ('plant', {'model': 'dc_plant.examples.pendulum:DampedPendulum',
               'model_params': '{mass: -1.0}'},
     "model: model 'dc_plant.examples.pendulum:DampedPendulum': constructing it with "
     "model_params {'mass': -1.0} raised ValueError: mass: expected a positive number"),
    ('designer', {'vertices': 'learned'},
     'Q: learned vertices take the weights from the settings (the data carry no cost); '
     'expected Q, R and V set but Q, R, V are unset'),
    ('designer', {'Q': [1.0, 2.0, 0.0, 1.0]}, 'Q: expected a symmetric matrix'),
    ('designer', {'R': [-1.0]}, 'R: expected a positive definite matrix'),
    ('designer', {'W': [1.0, 0.0, 0.0, -1.0]}, 'W: expected a positive semidefinite'),
    ('designer', {'V': [1.0, 0.0, 0.0, 1.0]}, 'V: expected shape (1, 1)'),
    ('designer', {'auto_redesign_period_s': -1.0},
     'auto_redesign_period_s: expected a finite number >= 0'),
    ('designer', {'state_bound': -1.0}, 'state_bound: expected a positive finite'),
    ('designer', {'executor': 'fast'},
     "invalid parameter executor: expected one of 'single', 'events' but found 'fast'"),
    ('plant', {'cpu_affinity': [4096]},
     'invalid parameter cpu_affinity: expected CPUs among the'),
    ('controller', {'cpu_affinity': [0, 0]},
     'invalid parameter cpu_affinity: expected distinct CPU indices'),
    ('designer', {'cpu_affinity': [4096]},
     'invalid parameter cpu_affinity: expected CPUs among the'),
]


@pytest.fixture(scope='class')
def startup_runs(tmp_path_factory):
    """Start every node with each bad parameter set (in parallel); return the outcomes."""
    root = find_install_root()
    env = loop_environment(root)
    log_dir = tmp_path_factory.mktemp('bad_startup')

    def run(item):
        index, (role, params, _) = item
        params = dict(params)
        if role == 'designer':
            params['output_dir'] = str(log_dir / ('out%d' % index))
        path = log_dir / ('%s_%d.yaml' % (role, index))
        path.write_text(params_file_text(NODES[role][2], params))
        try:
            done = subprocess.run([sys.executable, executable_path(role, root), '--ros-args',
                                   '--params-file', str(path)], env=env, capture_output=True,
                                  text=True, timeout=90)
        except subprocess.TimeoutExpired as error:
            return None, '%s' % error
        return done.returncode, done.stdout + done.stderr

    with concurrent.futures.ThreadPoolExecutor(max_workers=6) as pool:
        return list(pool.map(run, enumerate(BAD_STARTUP)))


class TestBadStartupParameters:
    """Each node refuses bad parameters at start-up: exit 2, the parameter named."""

    @pytest.mark.parametrize('index', range(len(BAD_STARTUP)),
                             ids=['%s-%s' % (role, '-'.join(params)) for role, params, _
                                  in BAD_STARTUP])
    def test_exits_2_naming_the_parameter(self, startup_runs, index):
        role, params, needle = BAD_STARTUP[index]
        code, output = startup_runs[index]
        assert code == 2, (role, params, code, output[-2000:])
        assert 'invalid parameter ' + needle.replace('invalid parameter ', '') in output, \
            (role, params, output[-2000:])
        assert 'Traceback' not in output, output[-2000:]
