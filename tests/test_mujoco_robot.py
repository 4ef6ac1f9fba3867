"""
A MuJoCo robot behind the ros2_control bridge: plant -> dc_bridge -> controller -> designer.

The plant node plays the robot (``interface: ros2_control``: the engine's cart-pole
publishes ``/joint_states`` at 25 Hz and takes ``/cart_effort/commands``), the bridge turns
them into the loop's ``/dc/state`` and forwards ``/dc/input`` as commands, the controller
starts from a cautious gain (LQR of the model's Jacobians at its keyframe with 100 R,
:func:`dc_designer.core.identification.cautious_gain`), and the designer, given the model's
name, redesigns on the recorded data. The redesign is certified and published, the
controller takes it, and the inputs the bridge forwards follow the new gain; the pole never
passes its limit.
"""

from dc_common.contract import CONTROLLER_NODE
from dc_designer.core.identification import cautious_gain
from dc_plant.model.models import make_model
import numpy as np
from probes import controller_gain, counter, Probe
import pytest

RATE_HZ = 25.0  # the cart-pole's control period, 0.04 s of simulated time per step
PAIRS_BEFORE_REDESIGN = 250
RECORDING_S = 120.0  # 10 s at 25 Hz, with room for a loaded machine
PAIRS_AFTER_SWITCH = 50


def explained_by(K, X, U):
    """Return which pairs ``(x, u)`` satisfy ``u = K x`` (to rounding)."""
    return np.all(np.isclose(U, X @ K.T, rtol=1e-9, atol=1e-12), axis=1)


@pytest.fixture(scope='class')
def robot_run(start_loop):
    model = make_model('mujoco_cartpole')
    K0 = cautious_gain(model)
    loop = start_loop(
        'mujoco_robot',
        plant={'model': 'mujoco_cartpole', 'interface': 'ros2_control', 'mode': 'realtime',
               'rate_hz': RATE_HZ, 'dt': model.dt, 'seed': 31, 'on_divergence': 'halt',
               'command_controller': 'cart_effort'},
        bridge={'joints': ['cart', 'pole'], 'command_joints': ['cart'],
                'command_controller': 'cart_effort', 'rate_hz': RATE_HZ},
        # No exploration noise: every forwarded input is exactly K x of its state.
        controller={'n_x': 4, 'n_u': 1, 'K': K0.ravel().tolist(), 'V': [0.0], 'seed': 32},
        designer={'model': 'mujoco_cartpole', 'formulation': 'robust', 'relax': 'none',
                  'accept': 'none', 'min_samples': 100},
        probe=Probe)
    run = {'loop': loop, 'K0': K0, 'model': model}

    def samples():
        return int((loop.observer.diagnostics('dc_designer') or {}).get('samples', 0))

    loop.wait_for(lambda: samples() >= PAIRS_BEFORE_REDESIGN, RECORDING_S,
                  '%d pairs recorded from the bridge' % PAIRS_BEFORE_REDESIGN)
    version = controller_gain(loop.diagnostics(CONTROLLER_NODE))[0]
    run['success'], run['body'] = loop.probe.redesign(timeout_s=120.0)
    loop.wait_for(lambda: controller_gain(loop.diagnostics(CONTROLLER_NODE))[0] > version,
                  30.0, 'the controller to take the new gain')
    run['controller'] = loop.diagnostics(CONTROLLER_NODE)
    K_new = np.array(run['body']['K'], dtype=float).reshape(1, 4) if run['success'] else K0

    def new_gain_pairs():
        _, X, U = loop.observer.pairs()
        return int(np.sum(explained_by(K_new, X, U))) if len(X) else 0

    loop.wait_for(lambda: new_gain_pairs() >= PAIRS_AFTER_SWITCH, RECORDING_S,
                  '%d pairs under the new gain' % PAIRS_AFTER_SWITCH)
    run['pairs'] = loop.observer.pairs()
    run['K_new'] = K_new
    run['plant'] = loop.diagnostics('dc_plant')
    run['bridge'] = loop.diagnostics('dc_bridge')
    return run


class TestMujocoRobot:
    """The engine's cart-pole as a ros2_control robot, redesigned live through the bridge."""

    def test_the_redesign_is_certified_and_published(self, robot_run):
        body = robot_run['body']
        assert robot_run['success'] is True, body
        assert body['status'] == 'optimal' and body['published'] is True, body
        assert body['publish_basis'] == 'certificate', body
        assert body['samples'] >= PAIRS_BEFORE_REDESIGN, body

    def test_the_controller_follows_the_new_gain(self, robot_run):
        version, gains = controller_gain(robot_run['controller'])
        assert version >= 1
        K_new = np.array(robot_run['body']['K'], dtype=float).reshape(1, 4)
        np.testing.assert_allclose(np.array(gains[0]).reshape(1, 4), K_new, rtol=1e-12)
        assert not np.allclose(K_new, robot_run['K0'], rtol=1e-3)
        # Every input the bridge forwarded answered its state with the gain in force: the
        # cautious one, then the new one from one step on.
        steps, X, U = robot_run['pairs']
        old, new = explained_by(robot_run['K0'], X, U), explained_by(K_new, X, U)
        assert np.all(old | new), steps[~(old | new)]
        first_new = int(np.argmax(new & ~old))  # (a state of zeros fits both)
        assert np.all(old[:first_new]) and np.all(new[first_new:])
        assert first_new >= PAIRS_BEFORE_REDESIGN * 0.5 and np.sum(new) >= PAIRS_AFTER_SWITCH

    def test_the_robot_ran_through_the_bridge_without_a_failure(self, robot_run):
        plant, bridge = robot_run['plant'], robot_run['bridge']
        assert plant['diverged'] == 'false' and plant['last_failure'] == '', plant
        assert counter(plant, 'refused_inputs') == 0
        assert counter(bridge, 'commands_forwarded') >= PAIRS_BEFORE_REDESIGN
        assert counter(bridge, 'refused_joint_states') == 0
        assert counter(bridge, 'refused_inputs') == 0
        _, X, _ = robot_run['pairs']
        assert np.all(np.abs(X) <= np.array(robot_run['model'].state_limits))
