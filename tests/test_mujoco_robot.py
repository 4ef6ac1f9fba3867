"""
A MuJoCo robot behind the ros2_control bridge: plant -> dc_bridge -> controller -> designer.

Three robots: the engine's cart-pole (one input) and a user's MJCF through
``model_params``, three pendulums with a motor each, of which two (``n_u = 2``) or all
three (``n_u = 3``) are the robot; the robust design. The controller's supervisor watches
each new gain, with the shipped model's step as its prediction on the cart-pole; none is
reverted.
The plant node plays the robot (``interface: ros2_control``: it
publishes ``/joint_states`` at 25 Hz and takes ``/<controller>/commands``), the bridge turns
them into the loop's ``/dc/state`` and forwards ``/dc/input`` as commands, the controller
starts from a cautious gain (LQR of the model's Jacobians at its keyframe with heavy R,
:func:`dc_designer.core.identification.cautious_gain`), and the designer, given the model's
name, redesigns on the recorded data. The redesign is certified and published, the
controller takes it, and the inputs the bridge forwards follow the new gain; no state
passes its limit.
"""

import json

from dc_common.contract import CONTROLLER_NODE
from dc_designer.core.identification import cautious_gain
from dc_plant.model.models import make_model
from dc_plant.model.mujoco_plant import builtin_class_name
import numpy as np
from probes import controller_gain, counter, designer_samples, Probe, redesign_and_await_gain
import pytest

RATE_HZ = 25.0  # the cart-pole's control period, 0.04 s of simulated time per step
PAIRS_BEFORE_REDESIGN = 250
RECORDING_S = 120.0  # 10 s at 25 Hz, with room for a loaded machine
PAIRS_AFTER_SWITCH = 50
QUIET_PAIRS = 20  # inputs exactly K0 x once the exploration noise is off


def explained_by(K, X, U):
    """Return which pairs ``(x, u)`` satisfy ``u = K x`` (to rounding)."""
    return np.all(np.isclose(U, X @ K.T, rtol=1e-9, atol=1e-12), axis=1)


# A user's robot with three inputs, through model_params: three pendulums hanging from a
# bar, each with its own motor (n_x = 6, n_u = 3).
THREE_PENDULUMS = """
<mujoco model="three_pendulums">
  <option timestep="0.01"/>
  <default>
    <joint type="hinge" axis="0 1 0" damping="0.02"/>
    <geom type="capsule" size="0.02" mass="0.2"/>
    <motor gear="1" ctrllimited="true" ctrlrange="-2 2"/>
  </default>
  <worldbody>
    <body name="left" pos="-0.5 0 1"><joint name="left"/>
      <geom fromto="0 0 0 0 0 -0.3"/></body>
    <body name="middle" pos="0 0 1"><joint name="middle"/>
      <geom fromto="0 0 0 0 0 -0.4"/></body>
    <body name="right" pos="0.5 0 1"><joint name="right"/>
      <geom fromto="0 0 0 0 0 -0.5"/></body>
  </worldbody>
  <actuator>
    <motor name="left" joint="left"/><motor name="middle" joint="middle"/>
    <motor name="right" joint="right"/>
  </actuator>
</mujoco>
"""
USER_CLASS = 'dc_plant.model.mujoco_plant:MujocoPlant'
JOINTS = ['left', 'middle', 'right']

# model: (joints, commanded joints, command controller, formulation, relaxation, seed,
# supervise_model: the prediction on the shipped models)
ROBOTS = {
    'mujoco_cartpole': (['cart', 'pole'], ['cart'], 'cart_effort', 'robust', 'none', 31,
                        builtin_class_name('mujoco_cartpole')),
    # Two of the pendulums (n_u = 2): the third stays at its keyframe. (The shipped arm's
    # certificate fails on its hull's Lyapunov decrease margin, a few 1e-6 of ||Sigma||,
    # whichever design: docs/results/mujoco.md.)
    'two_pendulums': (JOINTS[:2], JOINTS[:2], 'bar_effort', 'robust', 'none', 41, ''),
    'three_pendulums': (JOINTS, JOINTS, 'bar_effort', 'robust', 'none', 51, ''),
}


def deviations(run, pairs):
    """Return the observer's ``(steps, X, U)`` as deviations from the operating point."""
    steps, X, U = pairs
    if not len(X):
        return pairs
    return steps, np.asarray(X) - run['x_eq'], np.asarray(U) - run['u_eq']


@pytest.fixture(scope='class', params=sorted(ROBOTS))
def robot_run(request, start_loop, tmp_path_factory):
    name = request.param
    joints, commanded, controller_name, formulation, relax, seed, step_model = ROBOTS[name]
    chosen = {'model': name}
    if name.endswith('_pendulums'):
        path = tmp_path_factory.mktemp('robot') / 'three_pendulums.xml'
        path.write_text(THREE_PENDULUMS)
        model = make_model(USER_CLASS, mjcf=str(path), substeps=4, joints=joints,
                           actuators=commanded)
        chosen = {'model': USER_CLASS,
                  'model_params': '{mjcf: %s, substeps: 4, joints: [%s], actuators: [%s]}'
                  % (path, ', '.join(joints), ', '.join(commanded))}
    else:
        model = make_model(name)
    K0 = cautious_gain(model)
    # The supervisor watches the new gain (the one-step prediction where the model is
    # shipped); a good gain is not reverted. Horizon 0: the gain that held is K0, whose slow
    # transient (spectral radius 0.97 on the cart-pole) no short rollout sees come back.
    supervisor = {'supervise': True, 'supervise_model': step_model, 'supervise_horizon': 0}
    # The robot's joint states and commands are absolute: the loop works about the keyframe.
    x_eq, u_eq = model.keyframe_state.tolist(), model.keyframe_input.tolist()
    loop = start_loop(
        'robot_' + name,
        plant=dict(chosen, interface='ros2_control', mode='realtime', rate_hz=RATE_HZ,
                   dt=model.dt, seed=seed, on_divergence='halt',
                   command_controller=controller_name),
        bridge={'joints': joints, 'command_joints': commanded,
                'command_controller': controller_name, 'rate_hz': RATE_HZ},
        # The model's exploration noise while the data are recorded (the DC design needs
        # inputs that are not a function of the state), switched off before the redesign.
        controller=dict(supervisor, n_x=model.n_x, n_u=model.n_u, K=K0.ravel().tolist(),
                        V=np.diag(model.V).tolist(), seed=seed + 1, x_eq=x_eq, u_eq=u_eq),
        designer=dict(chosen, formulation=formulation, relax=relax, accept='none',
                      min_samples=100, x_eq=x_eq, u_eq=u_eq),
        probe=Probe)
    run = {'loop': loop, 'K0': K0, 'model': model, 'x_eq': np.array(x_eq),
           'u_eq': np.array(u_eq)}

    loop.wait_for(lambda: designer_samples(loop.observer) >= PAIRS_BEFORE_REDESIGN, RECORDING_S,
                  '%d pairs recorded from the bridge' % PAIRS_BEFORE_REDESIGN)
    ok, reason = loop.probe.set_parameter(CONTROLLER_NODE, 'V', [0.0] * model.n_u)
    assert ok, reason

    def quiet_from():
        """Return the step from which every observed input is K0 x (no noise), or None."""
        steps, X, U = deviations(run, loop.observer.pairs())
        exact = explained_by(K0, X, U) if len(X) else np.zeros(0, bool)
        if exact.size < QUIET_PAIRS or not np.all(exact[-QUIET_PAIRS:]):
            return None
        first = exact.size - int(np.argmin(exact[::-1])) if not np.all(exact) else 0
        return int(steps[first])

    loop.wait_for(lambda: quiet_from() is not None, RECORDING_S,
                  '%d inputs without exploration noise' % QUIET_PAIRS)
    run['quiet_from'] = quiet_from()
    redesign_and_await_gain(loop, run, timeout_s=120.0, gain_timeout_s=30.0)
    assert run['success'], json.dumps(run['body'])  # success: the gain was published
    K_new = np.array(run['body']['K'], dtype=float).reshape(K0.shape)

    def new_gain_pairs():
        _, X, U = deviations(run, loop.observer.pairs())
        return int(np.sum(explained_by(K_new, X, U))) if len(X) else 0

    loop.wait_for(lambda: new_gain_pairs() >= PAIRS_AFTER_SWITCH, RECORDING_S,
                  '%d pairs under the new gain' % PAIRS_AFTER_SWITCH)
    run['pairs'] = deviations(run, loop.observer.pairs())
    run['K_new'] = K_new
    run['plant'] = loop.diagnostics('dc_plant')
    run['bridge'] = loop.diagnostics('dc_bridge')
    run['controller_end'] = loop.diagnostics(CONTROLLER_NODE)
    return run


class TestMujocoRobot:
    """A MuJoCo robot behind ros2_control's interface, redesigned live through the bridge."""

    def test_the_redesign_is_certified_and_published(self, robot_run):
        body = robot_run['body']
        assert robot_run['success'] is True, body
        assert body['status'] == 'optimal' and body['published'] is True, body
        assert body['publish_basis'] == 'certificate', body
        assert body['samples'] >= PAIRS_BEFORE_REDESIGN, body

    def test_the_controller_follows_the_new_gain(self, robot_run):
        version, gains = controller_gain(robot_run['controller_after'])
        assert version >= 1
        shape = robot_run['K0'].shape
        K_new = np.array(robot_run['body']['K'], dtype=float).reshape(shape)
        np.testing.assert_allclose(np.array(gains).reshape(shape), K_new, rtol=1e-12)
        assert not np.allclose(K_new, robot_run['K0'], rtol=1e-3)
        # Once the exploration noise was off, every input the bridge forwarded answered its
        # state with the gain in force: the cautious one, then the new one from one step on.
        steps, X, U = robot_run['pairs']
        quiet = np.asarray(steps) >= robot_run['quiet_from']
        steps, X, U = np.asarray(steps)[quiet], X[quiet], U[quiet]
        old, new = explained_by(robot_run['K0'], X, U), explained_by(K_new, X, U)
        assert np.all(old | new), steps[~(old | new)]
        first_new = int(np.argmax(new & ~old))  # (a state of zeros fits both)
        assert np.all(old[:first_new]) and np.all(new[first_new:])
        assert first_new >= QUIET_PAIRS and np.sum(new) >= PAIRS_AFTER_SWITCH

    def test_the_robot_ran_through_the_bridge_without_a_failure(self, robot_run):
        plant, bridge = robot_run['plant'], robot_run['bridge']
        assert plant['diverged'] == 'false' and plant['last_failure'] == '', plant
        assert counter(plant, 'refused_inputs') == 0
        assert counter(bridge, 'commands_forwarded') >= PAIRS_BEFORE_REDESIGN
        assert counter(bridge, 'refused_joint_states') == 0
        assert counter(bridge, 'refused_inputs') == 0
        assert counter(robot_run['controller_end'], 'reverts') == 0
        _, X, _ = robot_run['pairs']
        assert np.all(np.abs(X) <= np.array(robot_run['model'].state_limits))
