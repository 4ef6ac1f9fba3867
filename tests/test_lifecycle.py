"""
The managed controller and designer as real processes, driven through their transitions.

The probe calls ``lifecycle_msgs/srv/ChangeState`` and ``GetState`` over DDS, as ``ros2
lifecycle set`` and ``ros2 lifecycle get`` do, in the order ``lifecycle.launch.py`` uses:
configure the controller, then the designer, activate the controller, then the designer. A
plain plant steps in real time throughout.

* unconfigured: no controller I/O exists (the plant waits for one);
* configure refuses a bad ``K`` with the parameter named, and succeeds once it is fixed;
* inactive: no input; active: every state answered;
* an inactive designer designs but publishes nothing; active, it publishes;
* deactivate holds the gain in force: a gain pushed meanwhile is refused with the reason.
"""

import json
import os
import time

from dc_designer.harness.processes import (find_install_root, loop_environment, start_node,
                                           stop_all)
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from probes import K_START, LINEAR_W, Probe, WAIT_S, wait_until
import pytest

DT = 0.02
# A stable plant: a deactivated controller leaves it under a held input for seconds.
STABLE = {'linear.A': [0.9, 0.2, 0.0, 0.8], 'linear.B': [0.0, 1.0]}
CONFIGURE, ACTIVATE, DEACTIVATE = (Transition.TRANSITION_CONFIGURE,
                                   Transition.TRANSITION_ACTIVATE,
                                   Transition.TRANSITION_DEACTIVATE)


@pytest.fixture(scope='class')
def managed(tmp_path_factory):
    root = find_install_root()
    log_dir = str(tmp_path_factory.mktemp('lifecycle'))
    env = loop_environment(root)
    env['ROS_LOG_DIR'] = os.path.join(log_dir, 'ros_log')
    env['ROS_HOME'] = os.path.join(log_dir, 'ros_home')
    probe = Probe(int(env['ROS_DOMAIN_ID']), dt=DT)
    processes = []
    try:
        processes.append(start_node('controller_lifecycle',
                                    {'K': [1.0, 2.0, 3.0], 'V': [0.01], 'seed': 81},
                                    env, log_dir, root))
        processes.append(start_node('designer_lifecycle',
                                    dict(STABLE, model='linear', persist_every=0,
                                         output_dir=os.path.join(log_dir, 'designer')),
                                    env, log_dir, root))
        processes.append(start_node('plant', dict(STABLE, model='linear', W=LINEAR_W, seed=82,
                                                  mode='realtime', rate_hz=1.0 / DT, dt=DT,
                                                  input_timeout_s=0.5 * DT,
                                                  wait_for_designer=False),
                                    env, log_dir, root))
        yield probe, processes
    finally:
        stop_all(processes, timeout_s=10.0)
        probe.close()


def transition(probe, node, transition_id):
    request = ChangeState.Request(transition=Transition(id=transition_id))
    return probe.call(ChangeState, '/%s/change_state' % node, request, WAIT_S).success


def state(probe, node):
    return probe.call(GetState, '/%s/get_state' % node, GetState.Request(), WAIT_S,
                      attempts=3).current_state.id


def log_text(process):
    return process.log_text(max_chars=200000)


class TestManagedNodes:
    """Transitions in order; each test goes on from the state the previous one left."""

    def test_nothing_answers_before_configure(self, managed):
        probe, processes = managed
        assert state(probe, 'dc_controller') == State.PRIMARY_STATE_UNCONFIGURED
        assert state(probe, 'dc_designer') == State.PRIMARY_STATE_UNCONFIGURED
        time.sleep(1.0)
        # No controller I/O exists: the plant holds x_0 until a controller is there.
        assert probe.node.count_publishers('/dc/input') == 0
        assert probe.node_inputs() == {}
        assert len(probe.node_states()[0]) <= 1

    def test_configure_names_the_bad_parameter_then_succeeds(self, managed):
        probe, processes = managed
        assert not transition(probe, 'dc_controller', CONFIGURE)
        assert state(probe, 'dc_controller') == State.PRIMARY_STATE_UNCONFIGURED
        wait_until(lambda: 'configure failed: invalid parameter K: gain: expected '
                   'n_u*n_x = 1*2 = 2' in log_text(processes[0]), WAIT_S, 'the refusal')
        assert probe.set_parameter('dc_controller', 'K', K_START) == (True, '')
        assert transition(probe, 'dc_controller', CONFIGURE)
        assert state(probe, 'dc_controller') == State.PRIMARY_STATE_INACTIVE
        assert transition(probe, 'dc_designer', CONFIGURE)
        assert state(probe, 'dc_designer') == State.PRIMARY_STATE_INACTIVE
        # Configured, inactive: the plant steps (its peers exist), no state is answered.
        wait_until(lambda: len(probe.node_states()[0]) > 50, WAIT_S, 'the plant to step')
        assert probe.node_inputs() == {}

    def test_active_controller_answers_every_state(self, managed):
        probe, _ = managed
        assert transition(probe, 'dc_controller', ACTIVATE)
        assert state(probe, 'dc_controller') == State.PRIMARY_STATE_ACTIVE
        wait_until(lambda: len(probe.node_inputs()) > 300, 30.0, '300 inputs')
        steps, _, _ = probe.node_states()
        inputs = probe.node_inputs()
        first = min(inputs)
        answered = [k for k in steps if first <= k <= max(inputs)]
        assert len(inputs) >= 0.95 * len(answered)  # a step of 20 ms now and then too late

    def test_inactive_designer_publishes_nothing_active_it_does(self, managed):
        probe, _ = managed
        done, body = probe.redesign(120.0)
        assert not done and not body['published'], body
        assert body['status'] == 'optimal' and body['has_gain'], body
        assert 'not active' in body['not_published']
        assert probe.gains == []
        assert transition(probe, 'dc_designer', ACTIVATE)
        done, body = probe.redesign(120.0)
        assert done and body['published'], body
        wait_until(lambda: len(probe.gains) == 1, WAIT_S, 'the published gain')

    def test_deactivate_holds_the_gain_in_force(self, managed):
        probe, _ = managed
        wait_until(lambda: (probe.diagnostics('dc_controller') or {}).get('gain_version')
                   == '1', WAIT_S, 'the designer gain in force')
        held = json.loads(probe.diagnostics('dc_controller')['gain'])
        assert transition(probe, 'dc_controller', DEACTIVATE)
        assert state(probe, 'dc_controller') == State.PRIMARY_STATE_INACTIVE
        time.sleep(0.5)
        count = len(probe.node_inputs())
        probe.publish_gain([[-0.3, -0.3]])
        time.sleep(1.5)
        assert len(probe.node_inputs()) == count
        values = probe.fresh_diagnostics('dc_controller', WAIT_S)
        assert json.loads(values['gain']) == held
        assert 'not active' in values['last_refusal']
        assert values['gain_version'] == '1'
        assert transition(probe, 'dc_controller', ACTIVATE)
        wait_until(lambda: len(probe.node_inputs()) > count + 50, WAIT_S, 'inputs again')
