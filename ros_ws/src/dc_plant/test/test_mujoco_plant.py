"""MuJoCo robots as plants (:mod:`dc_plant.model.mujoco_plant`) and the shipped MJCF models."""

import os
import pickle
import textwrap

from dc_common.failure import FailureSet
from dc_common.parameters import ParameterError
from dc_plant.config import plant_config
from dc_plant.model.models import check_model, make_model, MUJOCO_MODELS
from dc_plant.model.mujoco_plant import (builtin_class_name, BUILTIN_CLASSES, BUILTIN_MODELS,
                                         MujocoCartpole, MujocoPlant, START_TIME)
from dc_plant.model.simulation import simulate_closed_loop
from dc_plant.stepper import PlantStepper
import mujoco
import numpy as np
import pytest
import scipy.linalg

USER_CLASS = 'dc_plant.model.mujoco_plant:MujocoPlant'
# A damped pendulum with a torque motor (unlimited) and a second, unactuated pendulum.
USER_MJCF = """
<mujoco model="user_pendulum">
  <option timestep="0.005"/>
  <worldbody>
    <body name="link" pos="0 0 1">
      <joint name="swing" type="hinge" axis="0 1 0" damping="0.1"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.6" size="0.02" mass="0.3"/>
    </body>
    <body name="other" pos="1 0 1">
      <joint name="idle" type="hinge" axis="0 1 0"/>
      <geom type="capsule" fromto="0 0 0 0 0 -0.3" size="0.02" mass="0.1"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="swing" gear="2"/>
  </actuator>
  <keyframe>
    <key name="down" qpos="0 0"/>
    <key name="aside" qpos="0.3 0"/>
  </keyframe>
</mujoco>
"""


@pytest.fixture(scope='module')
def plants():
    """Return the shipped models by name, built once."""
    return {name: make_model(name) for name in MUJOCO_MODELS}


@pytest.fixture
def user_mjcf(tmp_path):
    """Return the path of the user's MJCF file."""
    path = tmp_path / 'user_pendulum.xml'
    path.write_text(USER_MJCF)
    return str(path)


def step_rows_one_by_one(plant, x, u):
    """Return ``f(x, u)`` row by row with ``mj_step``, rebuilding the state as documented."""
    model = plant.mj_model
    data = mujoco.MjData(model)
    half = plant.n_x // 2
    qpos_at = [model.jnt_qposadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]
               for name in plant.joint_names]
    dof_at = [model.jnt_dofadr[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)]
              for name in plant.joint_names]
    ctrl_at = [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, name)
               for name in plant.actuator_names]
    result = np.empty_like(x)
    for row in range(x.shape[0]):
        mujoco.mj_resetData(model, data)
        data.time = START_TIME
        data.qpos[:] = plant.qpos_eq
        data.qpos[qpos_at] += x[row, :half]
        data.qvel[:] = plant.qvel_eq
        data.qvel[dof_at] += x[row, half:]
        data.act[:] = plant.act_eq
        data.ctrl[:] = plant.ctrl_eq
        data.ctrl[ctrl_at] += u[row]
        data.qacc_warmstart[:] = 0.0
        for _ in range(plant.substeps):
            mujoco.mj_step(model, data)
        result[row, :half] = data.qpos[qpos_at] - plant.qpos_eq[qpos_at]
        result[row, half:] = data.qvel[dof_at] - plant.qvel_eq[dof_at]
    return result


def central_differences(plant, x, u, h=1e-6):
    """Return ``(A, B)`` of ``plant.drift`` at ``(x, u)`` by central differences."""
    A = np.empty((plant.n_x, plant.n_x))
    B = np.empty((plant.n_x, plant.n_u))
    for j in range(plant.n_x):
        e = np.zeros(plant.n_x)
        e[j] = h
        A[:, j] = (plant.drift(x + e, u) - plant.drift(x - e, u)) / (2 * h)
    for j in range(plant.n_u):
        e = np.zeros(plant.n_u)
        e[j] = h
        B[:, j] = (plant.drift(x, u + e) - plant.drift(x, u - e)) / (2 * h)
    return A, B


def test_the_shipped_models_keep_the_contract(plants):
    sizes = {'mujoco_cartpole': (4, 1), 'mujoco_double_pendulum': (6, 1),
             'mujoco_arm2': (4, 2)}
    for name, plant in plants.items():
        check_model(plant, name)
        assert (plant.n_x, plant.n_u) == sizes[name] and plant.name == name
        assert plant.substeps == 4 and plant.dt == pytest.approx(0.04, rel=1e-15)
        defaults = BUILTIN_MODELS[name]
        np.testing.assert_array_equal(plant.W, np.diag(np.square(defaults['noise'])))
        np.testing.assert_array_equal(plant.Q, np.diag(defaults['Q']))
        assert len(plant.state_limits) == plant.n_x
        assert all(limit > 0 for limit in plant.state_limits)
        assert plant.params() == {}
        # At the keyframe with zero input nothing moves: every keyframe is an equilibrium.
        np.testing.assert_allclose(plant.drift(np.zeros(plant.n_x), np.zeros(plant.n_u)),
                                   0.0, rtol=0, atol=1e-12)
    assert plants['mujoco_cartpole'].joint_names == ['cart', 'pole']
    assert plants['mujoco_cartpole'].state_limits[:2] == [1.0, 0.5]


@pytest.mark.parametrize('name, joints', [
    ('mujoco_cartpole', None), ('mujoco_double_pendulum', None), ('mujoco_arm2', None),
    ('mujoco_double_pendulum', ['pole1', 'cart']),  # pole2 stays at the keyframe
])
def test_batched_drift_is_mj_step_row_by_row_bit_for_bit(name, joints):
    plant = make_model(name) if joints is None else MujocoPlant(name, joints=joints)
    rng = np.random.default_rng(7)
    x = rng.normal(scale=0.2, size=(3, 5, plant.n_x))
    u = rng.normal(scale=2.0, size=(3, 5, plant.n_u))
    u[0, 0] = 50.0  # beyond the ctrlrange: MuJoCo clamps, the same in both
    batched = plant.drift(x, u)
    assert batched.shape == (3, 5, plant.n_x)
    expected = step_rows_one_by_one(plant, x.reshape(15, -1), u.reshape(15, -1))
    assert np.array_equal(batched.reshape(15, -1), expected)
    # One row alone is the same as in the batch, and x = 0 broadcasts against a batch of u.
    assert np.array_equal(plant.drift(x[1, 2], u[1, 2]), batched[1, 2])
    assert plant.drift(np.zeros(plant.n_x), u).shape == (3, 5, plant.n_x)


def test_a_threaded_batch_is_the_one_thread_batch_bit_for_bit(plants):
    plant = plants['mujoco_cartpole']
    threaded = MujocoPlant('mujoco_cartpole', threads=2)
    assert threaded.threads == 2 and threaded.params() == {'mjcf': 'mujoco_cartpole',
                                                           'threads': 2}
    rng = np.random.default_rng(11)
    x = rng.normal(scale=0.2, size=(257, plant.n_x))
    u = rng.normal(scale=2.0, size=(257, plant.n_u))
    x[3, 2] = 1e12  # a row MuJoCo resets: NaN on either path
    one, two = plant.drift(x, u), threaded.drift(x, u)
    assert np.isnan(one[3]).all() and np.array_equal(one, two, equal_nan=True)
    assert np.array_equal(threaded.drift(x[5], u[5]), one[5])
    copy = pickle.loads(pickle.dumps(threaded))
    assert copy.threads == 2 and np.array_equal(copy.drift(x, u), two, equal_nan=True)


def test_jacobians_are_central_differences_of_drift(plants):
    # Both sides are centred differences with a step of 1e-6 (mjd_transitionFD on each
    # MuJoCo step, and here on drift): truncation h^2 |f'''| / 6 ~ 1e-12 and rounding
    # ~ 1e-16 |f| / h ~ 1e-10 each, so 1e-7 of the Jacobian's scale holds with margin (the
    # largest difference seen is about 1e-9) while a wrong chaining over the substeps
    # (entries of order dt = 0.04 apart) or a wrong column is far above it.
    rng = np.random.default_rng(11)
    for name, plant in plants.items():
        for _ in range(3):
            x = rng.normal(scale=0.1, size=plant.n_x)
            u = rng.normal(scale=0.5, size=plant.n_u)
            A, B = plant.jacobians(x, u)
            A_fd, B_fd = central_differences(plant, x, u)
            scale = max(1.0, np.max(np.abs(A)), np.max(np.abs(B)))
            np.testing.assert_allclose(A, A_fd, rtol=0, atol=1e-7 * scale, err_msg=name)
            np.testing.assert_allclose(B, B_fd, rtol=0, atol=1e-7 * scale, err_msg=name)
        X = rng.normal(scale=0.1, size=(2, 3, plant.n_x))
        U = rng.normal(scale=0.5, size=(2, 3, plant.n_u))
        A, B = plant.jacobians(X, U)
        assert A.shape == (2, 3, plant.n_x, plant.n_x)
        assert B.shape == (2, 3, plant.n_x, plant.n_u)
        assert np.array_equal(A[1, 2], plant.jacobians(X[1, 2], U[1, 2])[0])


def cartpole_continuous(plant):
    r"""
    Return ``(F, G)`` of the cart-pole linearised upright, from the MjModel's inertias.

    Cart mass ``M``, pole mass ``m``, centre of mass ``l`` above the hinge, inertia ``J``
    about it (about y), motor gear ``g``; ``q = (x, theta)``, ``theta = 0`` upright:

    .. math::

        \begin{bmatrix} M + m & m l \\ m l & J + m l^2 \end{bmatrix} \ddot q
        = \begin{bmatrix} 0 & 0 \\ 0 & m g_0 l \end{bmatrix} q
          + \begin{bmatrix} g \\ 0 \end{bmatrix} u,

    ``F = [[0, I], [a_q, 0]]``, ``G = [[0], [b]]`` with ``(a_q, b)`` the mass matrix's
    inverse times the right-hand side.
    """
    model = plant.mj_model
    cart = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, 'cart')
    pole = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, 'pole')
    assert np.array_equal(model.body_iquat[pole], [1.0, 0.0, 0.0, 0.0])  # principal axes
    M, m = model.body_mass[cart], model.body_mass[pole]
    l = model.body_ipos[pole][2]  # noqa: E741 (the pole's length to its centre of mass)
    J = model.body_inertia[pole][1]
    gravity = -model.opt.gravity[2]
    gear = model.actuator_gear[0][0]
    mass = np.array([[M + m, m * l], [m * l, J + m * l * l]])
    a_q = np.linalg.solve(mass, [[0.0, 0.0], [0.0, m * gravity * l]])
    b = np.linalg.solve(mass, [[gear], [0.0]])
    F = np.block([[np.zeros((2, 2)), np.eye(2)], [a_q, np.zeros((2, 2))]])
    G = np.vstack([np.zeros((2, 1)), b])
    return F, G, a_q, b


def test_cartpole_jacobians_are_its_closed_form_linearisation(plants):
    plant = plants['mujoco_cartpole']
    A, B = plant.jacobians(np.zeros(4), np.zeros(1))
    F, G, a_q, b = cartpole_continuous(plant)
    h, steps = plant.mj_model.opt.timestep, plant.substeps
    # MuJoCo's Euler step is semi-implicit (no damping here): v+ = v + h a(q, v, u),
    # q+ = q + h v+. Linearised, one step is exactly (A_h, B_h) below, and the upright
    # keyframe is an equilibrium, so every substep has the same: A = A_h^s, B = sum A_h^k
    # B_h. Only mjd_transitionFD's rounding differs (1.5e-13 seen; 1e-10 allowed).
    A_h = np.block([[np.eye(2) + h * h * a_q, h * np.eye(2)], [h * a_q, np.eye(2)]])
    B_h = np.vstack([h * h * b, h * b])
    A_exact = np.linalg.matrix_power(A_h, steps)
    B_exact = sum(np.linalg.matrix_power(A_h, k) @ B_h for k in range(steps))
    np.testing.assert_allclose(A, A_exact, rtol=0, atol=1e-10)
    np.testing.assert_allclose(B, B_exact, rtol=0, atol=1e-10)
    # Against the exact zero-order-hold discretisation over T = s h: semi-implicit Euler is
    # first order. One step differs from expm(F h) by (h^2 / 2) [[a_q, 0], [0, -a_q]] in A
    # and (h^2 / 2) b in B's position rows, plus O(h^3); s steps add up to T h / 2 times
    # that, grown at most by exp(|F| T). Allowed: twice the leading term (0.012 for A, 0.002
    # for B; 0.0033 and 0.00035 seen), while a pole mass 10 % off moves A by 0.06.
    T = steps * h
    block = scipy.linalg.expm(np.block([[F, G], [np.zeros((1, 5))]]) * T)
    A_zoh, B_zoh = block[:4, :4], block[:4, 4:]
    growth = np.exp(np.linalg.norm(F, 2) * T)
    norm_a, norm_b = np.linalg.norm(a_q, 2), np.linalg.norm(b)
    assert np.linalg.norm(A - A_zoh, 2) < T * h * norm_a * growth
    assert np.linalg.norm(B - B_zoh, 2) < T * h * norm_b * (1.0 + norm_a * T) * growth
    # Open loop unstable: the pole falls. The continuous unstable root sqrt(eig a_q)
    # becomes exp(lambda T) up to the same O(h T).
    radius = np.max(np.abs(np.linalg.eigvals(A)))
    rate = np.sqrt(np.max(np.linalg.eigvals(a_q).real))
    assert radius > 1.1
    assert abs(radius - np.exp(rate * T)) < T * h * rate ** 2 * np.exp(rate * T)


def test_the_double_pendulum_is_open_loop_unstable(plants):
    A, _ = plants['mujoco_double_pendulum'].jacobians(np.zeros(6), np.zeros(1))
    assert np.max(np.abs(np.linalg.eigvals(A))) > 1.0


def test_the_arm_holds_its_pose_with_the_inverse_dynamics_torques(plants):
    plant = plants['mujoco_arm2']
    model = plant.mj_model
    upper = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, 'upper_arm')
    fore = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, 'forearm')
    m1, m2 = model.body_mass[upper], model.body_mass[fore]
    c1, c2 = model.body_ipos[upper][0], model.body_ipos[fore][0]
    l1 = model.body_pos[fore][0]
    q1, q2 = plant.qpos_eq
    gravity = -model.opt.gravity[2]
    # Static torques of a two-link arm in a vertical plane (angles up from the horizontal).
    elbow = gravity * m2 * c2 * np.cos(q1 + q2)
    shoulder = gravity * (m1 * c1 + m2 * l1) * np.cos(q1) + elbow
    np.testing.assert_allclose(plant.ctrl_eq, [shoulder, elbow], rtol=1e-12)
    assert shoulder > 5.0 and elbow > 0.9  # a pose that needs holding
    np.testing.assert_array_equal(plant.hold_residual, 0.0)
    np.testing.assert_array_equal(plant.u_min, model.actuator_ctrlrange[:, 0] - plant.ctrl_eq)
    np.testing.assert_array_equal(plant.u_max, model.actuator_ctrlrange[:, 1] - plant.ctrl_eq)


def test_ctrlrange_becomes_the_plants_input_limits(plants, user_mjcf):
    arm = plants['mujoco_arm2']
    config = plant_config({'model': 'mujoco_arm2'})
    np.testing.assert_array_equal(config.u_min, arm.u_min)
    np.testing.assert_array_equal(config.u_max, arm.u_max)
    # The plant clips u = u_eq + model input: the model's limits shift by u_eq; a given
    # parameter wins on its side.
    config = plant_config({'model': 'mujoco_arm2', 'u_eq': [1.0, 2.0], 'u_max': [3.0, 3.0]})
    np.testing.assert_array_equal(config.u_min, arm.u_min + [1.0, 2.0])
    np.testing.assert_array_equal(config.u_max, [3.0, 3.0])
    stepper = PlantStepper.from_config(plant_config({'model': 'mujoco_cartpole'}))
    stepper.offer_input([100.0], 0)
    stepper.step()
    np.testing.assert_array_equal(stepper.applied_input, [20.0])
    assert stepper.saturated_steps == 1
    # An actuator without ctrlrange has no limit; models without limits keep none.
    user = MujocoPlant(user_mjcf)
    np.testing.assert_array_equal(user.u_min, [-np.inf])
    np.testing.assert_array_equal(user.u_max, [np.inf])
    assert plant_config({'model': 'paper_example'}).u_min.size == 0


def test_each_shipped_model_states_its_limits_and_the_plant_takes_them(plants):
    for name, plant in plants.items():
        limits = np.array(plant.state_limits)
        assert limits.shape == (plant.n_x,) and np.all(limits > 0)
        assert np.any(np.isfinite(limits)), name  # a pole angle, a cart's travel, a joint
        config = plant_config({'model': name})
        np.testing.assert_array_equal(config.state_limits, limits)
    # A given parameter wins; a wrong one is refused naming it.
    config = plant_config({'model': 'mujoco_cartpole', 'state_limits': [2.0, 1.0, 9.0, 9.0]})
    np.testing.assert_array_equal(config.state_limits, [2.0, 1.0, 9.0, 9.0])
    with pytest.raises(ParameterError, match=r'^state_limits: expected 4 positive numbers'):
        plant_config({'model': 'mujoco_cartpole', 'state_limits': [1.0]})
    with pytest.raises(ParameterError, match=r'^x0: .*\|x_2\| = 0.6 passed its limit 0.5'):
        plant_config({'model': 'mujoco_cartpole', 'x0': [0.0, 0.6, 0.0, 0.0]})
    assert plant_config({'model': 'paper_example'}).state_limits is None


def test_a_fallen_pole_is_a_failure_not_a_stable_loop(plants):
    # K = 0: the pole falls. The joint range keeps every state far below the divergence
    # bound 100, so the bound alone calls the loop stable; the model's limits do not.
    cartpole = plants['mujoco_cartpole']
    K = np.zeros((1, 4))
    run = simulate_closed_loop(cartpole, K, 200, np.random.default_rng(0), trials=20)
    assert not np.any(run.stable)
    bound_only = simulate_closed_loop(cartpole, K, 200, np.random.default_rng(0), trials=20,
                                      bound=FailureSet(100.0))
    assert np.all(bound_only.stable)
    assert np.all(np.nanmax(np.abs(bound_only.X[:, :, 1]), axis=1) > 0.5)
    stepper = PlantStepper.from_config(plant_config({'model': 'mujoco_cartpole'}))
    while stepper.step():
        assert abs(stepper.x[1]) <= 0.5
    assert stepper.halted and 'x_2' in stepper.failure_reason


def test_a_user_mjcf_through_model_params(user_mjcf):
    config = plant_config({'model': USER_CLASS,
                           'model_params': '{mjcf: %s, joints: [swing], substeps: 2, '
                                           'keyframe: aside, noise: [0.01, 0.1]}' % user_mjcf})
    plant = config.build_model()
    assert isinstance(plant, MujocoPlant) and (plant.n_x, plant.n_u) == (2, 1)
    assert plant.dt == pytest.approx(0.01, rel=1e-15) and plant.keyframe == 1
    np.testing.assert_allclose(config.W, np.diag([1e-4, 1e-2]), rtol=1e-15)
    # The keyframe gives no ctrl: the motor holds the pendulum at 0.3 rad against gravity,
    # the torque m g r sin(0.3) (gear 2, capsule's centre of mass r = 0.3 m below the hinge).
    model = plant.mj_model
    torque = model.body_mass[1] * 9.81 * 0.3 * np.sin(0.3)
    np.testing.assert_allclose(plant.ctrl_eq, [torque / 2.0], rtol=1e-6)
    np.testing.assert_allclose(plant.drift(np.zeros(2), np.zeros(1)), 0.0, atol=1e-12)
    A, B = plant.jacobians(np.zeros(2), np.zeros(1))
    A_fd, B_fd = central_differences(plant, np.zeros(2), np.zeros(1))
    np.testing.assert_allclose(A, A_fd, atol=1e-7)
    np.testing.assert_allclose(B, B_fd, atol=1e-7)
    assert plant.params()['mjcf'] == user_mjcf and plant.params()['substeps'] == 2
    rebuilt = make_model(USER_CLASS, **plant.params())
    assert np.array_equal(rebuilt.drift([0.1, 0.2], [0.3]), plant.drift([0.1, 0.2], [0.3]))


def test_a_builtin_name_as_mjcf_takes_its_defaults_and_overrides():
    plant = MujocoPlant('mujoco_cartpole', substeps=2, R=[0.5])
    assert plant.dt == pytest.approx(0.02, rel=1e-15) and plant.name == 'mujoco'
    np.testing.assert_array_equal(plant.R, [[0.5]])
    np.testing.assert_array_equal(plant.Q, make_model('mujoco_cartpole').Q)
    assert plant.params() == {'mjcf': 'mujoco_cartpole', 'substeps': 2, 'R': [0.5]}


def test_each_shipped_model_is_a_class_that_builds_with_no_arguments(plants):
    rng = np.random.default_rng(3)
    for name, plant in plants.items():
        cls = BUILTIN_CLASSES[name]
        assert type(plant) is cls and isinstance(plant, MujocoPlant) and plant.name == name
        module, _, attribute = builtin_class_name(name).partition(':')
        assert getattr(__import__(module, fromlist=[attribute]), attribute) is cls
        x = rng.normal(scale=0.1, size=(3, plant.n_x))
        u = rng.normal(size=(3, plant.n_u))
        assert np.array_equal(cls().drift(x, u), MujocoPlant(name).drift(x, u))
    tuned = MujocoCartpole(substeps=2)
    assert tuned.name == 'mujoco' and tuned.substeps == 2
    with pytest.raises(ValueError, match="mjcf: expected 'mujoco_cartpole'"):
        MujocoCartpole(mjcf='mujoco_arm2')


def test_pickling_rebuilds_the_same_plant(plants, user_mjcf):
    rng = np.random.default_rng(5)
    for plant in (plants['mujoco_double_pendulum'], MujocoPlant(user_mjcf, keyframe='aside')):
        copy = pickle.loads(pickle.dumps(plant))
        assert copy.name == plant.name and copy.params() == plant.params()
        x = rng.normal(scale=0.1, size=(4, plant.n_x))
        u = rng.normal(size=(4, plant.n_u))
        assert np.array_equal(copy.drift(x, u), plant.drift(x, u))
        assert np.array_equal(copy.jacobians(x, u)[1], plant.jacobians(x, u)[1])
        np.testing.assert_array_equal(copy.W, plant.W)


def test_a_row_that_blows_up_is_nan_and_mujoco_writes_no_log(plants, tmp_path, monkeypatch,
                                                             capfd):
    monkeypatch.chdir(tmp_path)
    plant = plants['mujoco_cartpole']
    x = np.array([[0.0, 0.1, 0.0, 0.0], [0.0, 0.0, 1e12, 0.0], [np.nan, 0, 0, 0]])
    result = plant.drift(x, np.zeros((3, 1)))
    assert np.all(np.isfinite(result[0])) and np.all(np.isnan(result[1:]))
    A, _ = plant.jacobians(x, np.zeros((3, 1)))
    assert np.all(np.isfinite(A[0])) and np.all(np.isnan(A[1:]))
    assert not os.path.exists('MUJOCO_LOG.TXT') and 'WARNING' not in capfd.readouterr().out


@pytest.mark.parametrize('arguments, message', [
    ({'mjcf': 'no/such/file.xml'}, 'mjcf: no such file'),
    ({'mjcf': 3}, 'mjcf: expected the path of an MJCF file'),
    ({'mjcf': '{broken}'}, 'mjcf: MuJoCo cannot load'),
    ({'mjcf': '{free}'}, "mjcf: joint 'body' is a free joint: only hinge and slide"),
    ({'mjcf': '{noactuator}'}, 'actuators: the model has no actuators'),
    ({'mjcf': '{user}', 'joints': ['elbow']}, "joints: no joint named 'elbow' (the model has "
                                              "'swing', 'idle')"),
    ({'mjcf': '{user}', 'joints': ['swing', 'swing']}, "joints: joint 'swing' given twice"),
    ({'mjcf': '{user}', 'joints': 'swing'}, 'joints: expected a list of joint names'),
    ({'mjcf': '{user}', 'actuators': ['push']}, "actuators: no actuator named 'push'"),
    ({'mjcf': '{user}', 'actuators': []}, 'actuators: expected at least one actuator'),
    ({'mjcf': '{user}', 'substeps': 0}, 'substeps: expected an integer >= 1 but found 0'),
    ({'mjcf': '{user}', 'substeps': 2.5}, 'substeps: expected an integer >= 1'),
    ({'mjcf': '{user}', 'substeps': True}, 'substeps: expected an integer >= 1'),
    ({'mjcf': '{user}', 'threads': 0}, 'threads: expected an integer >= 1 but found 0'),
    ({'mjcf': '{user}', 'threads': 1.5}, 'threads: expected an integer >= 1'),
    ({'mjcf': '{user}', 'keyframe': 'up'}, "keyframe: no keyframe named 'up' (the model has "
                                           "'down', 'aside')"),
    ({'mjcf': '{user}', 'keyframe': 2}, 'keyframe: expected an index in [0, 2)'),
    ({'mjcf': '{user}', 'keyframe': 1.0}, 'keyframe: expected a keyframe name or index'),
    ({'mjcf': '{user}', 'noise': [1.0, 2.0]}, 'noise: expected a number, 4 numbers'),
    ({'mjcf': '{user}', 'noise': -1.0}, 'noise: expected standard deviations >= 0'),
    ({'mjcf': '{user}', 'state_limits': [1.0, 0.0, 1.0, 1.0]},
     'state_limits: expected 4 positive numbers'),
    ({'mjcf': '{user}', 'R': [[0.0]]}, 'R:'),
    ({'mjcf': '{weak}', 'keyframe': 'aside'}, 'keyframe: the operating ctrl 0.13'),
])
def test_bad_arguments_are_refused_naming_them(tmp_path, user_mjcf, arguments, message):
    files = {'user': user_mjcf, 'weak': str(tmp_path / 'weak.xml')}
    (tmp_path / 'weak.xml').write_text(USER_MJCF.replace('gear="2"',
                                                         'gear="2" ctrlrange="-0.1 0.1"'))
    for key, text in (('broken', '<mujoco><worldbody><body></mujoco>'),
                      ('free', '<mujoco><worldbody><body><freejoint name="body"/>'
                               '<geom size="0.1"/></body></worldbody></mujoco>'),
                      ('noactuator', '<mujoco><worldbody><body><joint/><geom size="0.1"/>'
                                     '</body></worldbody></mujoco>')):
        files[key] = str(tmp_path / (key + '.xml'))
        (tmp_path / (key + '.xml')).write_text(textwrap.dedent(text))
    arguments = dict(arguments)
    if isinstance(arguments['mjcf'], str):
        arguments['mjcf'] = arguments['mjcf'].format(**files)
    with pytest.raises(ValueError) as caught:
        MujocoPlant(**arguments)
    assert message in str(caught.value)
    # Through make_model the user class's error keeps the message.
    with pytest.raises(ValueError, match='constructing it with model_params'):
        make_model(USER_CLASS, **arguments)
