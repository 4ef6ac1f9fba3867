r"""
MuJoCo robots as plant models: an MJCF file, linearised around one of its keyframes.

:class:`MujocoPlant` turns an MJCF model into a :class:`~dc_plant.model.models.PlantModel`.
The state is the chosen joints' positions then velocities, the input the chosen actuators'
``ctrl``, both as deviations from an operating point (a keyframe):

.. math::

    x = \begin{bmatrix} q_J - q^\star_J \\ \dot q_J - \dot q^\star_J \end{bmatrix},
    \qquad u = c_A - c^\star_A,

with ``J`` the chosen joints, ``A`` the chosen actuators and ``(q*, q̇*, c*)`` the
keyframe. One control step is ``substeps`` MuJoCo steps (``mj_step``) with the input held:
``f(x, u)`` rebuilds the whole MuJoCo state from ``(x, u)`` alone (every joint that is not
chosen at the keyframe, ``act`` at the keyframe's, ``qacc_warmstart`` zero, ``time`` 1 s),
steps it and returns the chosen coordinates minus the keyframe's, so ``f`` is a pure
function of ``(x, u)``, vectorised over batch rows with ``mujoco.rollout`` (on ``threads``
threads; the rows are independent, so the result equals stepping each row with ``mj_step``,
bit for bit, at any thread count).

The Jacobians come from ``mujoco.mjd_transitionFD`` (centred differences), whose state is
``[qpos tangent (nv), qvel (nv), act (na)]``: chained over the substeps along the nominal
trajectory, ``A = A_{s-1} ... A_0`` and ``B = sum_i A_{s-1} ... A_{i+1} B_i``, then the
chosen rows and columns. Only hinge and slide joints are supported, whose ``qpos`` tangent is
``qpos`` itself.

The built-in models (:data:`BUILTIN_MODELS`, MJCF files in ``dc_plant/model/mjcf/``) are
registered in :data:`dc_plant.model.models.MODELS`; ``docs/plant_models.md`` describes them.
"""

import contextlib
import math
import numbers
import os

from dc_common.validation import check_psd, NamedValueError
from dc_plant.model.base import PlantModel
import mujoco
import mujoco.rollout
import numpy as np

MJCF_DIRECTORY = os.path.join(os.path.dirname(os.path.abspath(__file__)), 'mjcf')
# Time at the start of every control step. Not 0: when MuJoCo finds a NaN, Inf or huge
# value it resets the simulation (time 0) and a rollout then repeats that state, so a row
# whose final time is below this start tells a reset, and its successor is made NaN.
START_TIME = 1.0
# Finite-difference step of mjd_transitionFD (centred): truncation O(eps^2), rounding
# O(1e-16 / eps), both near 1e-10 relative on these models.
FD_EPS = 1e-6

# The shipped models: MJCF file (in MJCF_DIRECTORY) and their default arguments. All
# three step 0.01 s and take 4 substeps: a control period of 0.04 s. Weights and noise are
# first sensible values (states in m, rad, m/s, rad/s; inputs in N or N m); how much noise
# takes the loop out of the linear region is a later study.
BUILTIN_MODELS = {
    'mujoco_cartpole': {
        'substeps': 4,
        # states: cart, pole angle, cart velocity, pole rate
        'noise': [0.002, 0.002, 0.02, 0.02],
        'Q': [1.0, 10.0, 0.1, 0.1], 'R': [0.01], 'V': [1.0],
        'state_limits': [1.0, 0.5, math.inf, math.inf],
    },
    'mujoco_double_pendulum': {
        'substeps': 4,
        # states: cart, pole1, pole2 (relative), their velocities
        'noise': [0.002, 0.002, 0.002, 0.02, 0.02, 0.02],
        'Q': [1.0, 10.0, 10.0, 0.1, 0.1, 0.1], 'R': [0.01], 'V': [1.0],
        'state_limits': [1.0, 0.5, 0.5, math.inf, math.inf, math.inf],
        # With 100 R (dc_designer's cautious default) a pole passes its limit in about one
        # trial of seven; with 10 R none of 1000 trials fails (docs/results/mujoco.md).
        'cautious_input_scale': 10.0,
    },
    'mujoco_arm2': {
        'substeps': 4,
        # states: shoulder, elbow (relative), their rates
        'noise': [0.002, 0.002, 0.02, 0.02],
        'Q': [10.0, 10.0, 0.1, 0.1], 'R': [0.1, 0.1], 'V': [0.1, 0.1],
        'state_limits': [1.0, 1.0, math.inf, math.inf],
    },
}
SUPPORTED_JOINTS = (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))


def builtin_path(name):
    """Return the installed MJCF file of the built-in model ``name``."""
    return os.path.join(MJCF_DIRECTORY, name + '.xml')


def _names(model, kind, count):
    """Return the names of ``count`` objects of ``kind`` (``'#i'`` for an unnamed one)."""
    return [mujoco.mj_id2name(model, kind, i) or '#%d' % i for i in range(count)]


def _select(parameter, wanted, available, label):
    """Return the indices of the names ``wanted`` among ``available``, naming a bad one."""
    if isinstance(wanted, str) or not hasattr(wanted, '__iter__'):
        raise NamedValueError(parameter, 'expected a list of %s names but found %r'
                              % (label, wanted))
    wanted = list(wanted)
    if not wanted:
        raise NamedValueError(parameter, 'expected at least one %s name' % label)
    indices = []
    for name in wanted:
        if name not in available:
            raise NamedValueError(parameter, 'no %s named %r (the model has %s)'
                                  % (label, name, ', '.join(map(repr, available)) or 'none'))
        if available.index(name) in indices:
            raise NamedValueError(parameter, '%s %r given twice' % (label, name))
        indices.append(available.index(name))
    return indices


@contextlib.contextmanager
def _collected_warnings(messages):
    """
    Collect MuJoCo's warnings in ``messages`` instead of letting MuJoCo print them.

    MuJoCo's default handler prints to stdout and appends to ``MUJOCO_LOG.TXT`` in the
    working directory; a diverged row is reported as NaN instead. The previous handler is
    restored on the way out.
    """
    previous = mujoco.get_mju_user_warning()
    mujoco.set_mju_user_warning(messages.append)
    try:
        yield messages
    finally:
        mujoco.set_mju_user_warning(previous)


class MujocoPlant(PlantModel):
    r"""
    An MJCF model as a discrete-time plant around a keyframe.

    Parameters
    ----------
    mjcf : str
        Path of an MJCF file, or the name of a built-in model (:data:`BUILTIN_MODELS`,
        whose defaults then apply to every argument left out; with some joints or
        actuators chosen, the defaults' entries of those).
    joints : list of str, optional
        Names of the joints whose positions and velocities are the state (default: every
        joint, in the model's order). Only hinge and slide joints: a model with a ball or
        free joint is refused.
    actuators : list of str, optional
        Names of the actuators whose ``ctrl`` is the input (default: every actuator).
    keyframe : str or int, optional
        The operating point: a keyframe's name or index (default: the first keyframe, or
        ``qpos0`` at rest with zero ``ctrl`` when the model has none). When its ``ctrl`` is
        all zero (or absent), the ``ctrl`` of the chosen actuators that holds the pose is
        computed: ``mj_inverse`` at ``qacc = 0`` gives the generalised force ``tau`` the
        actuators must supply, and ``c`` solves ``G c = tau - qfrc_actuator(c*)`` by least
        squares, ``G = d qfrc_actuator / d ctrl`` (moment arm times gain, probed with the
        ctrl clamp off). What no ``c`` supplies (an unactuated direction) is
        :attr:`hold_residual`; where it is not zero the keyframe is no equilibrium.
    substeps : int
        MuJoCo steps per control step (>= 1): the control period is ``substeps`` times the
        MJCF's ``timestep`` (:attr:`dt`). Default 1 (a built-in's own otherwise).
    noise : float, list or matrix, optional
        The process noise ``w_k`` added per control step: a number is the standard deviation
        of every state's noise (``W = noise^2 I``), ``n_x`` numbers per-state standard
        deviations (``W = diag(noise^2)``), an ``n_x`` by ``n_x`` matrix the covariance ``W``
        itself. Default ``0.001`` (a built-in's own otherwise).
    Q, R, V : array_like, optional
        Default design weights (matrices, or their diagonals): default ``I``, ``I`` and
        ``0.05 I`` (a built-in's own otherwise).
    state_limits : list of float, optional
        Per-state failure limits on ``|x_i|`` (``n_x`` positive values, ``inf`` where none;
        default ``inf`` everywhere, a built-in's own otherwise): :attr:`state_limits`.
    threads : int, optional
        Threads that step a batch in :meth:`drift` (``mujoco.rollout``'s pool, >= 1; default
        1, the calling thread). The result does not depend on it.

    Attributes
    ----------
    mj_model : mujoco.MjModel
        The compiled model.
    dt : float
        Control period, ``substeps * timestep`` seconds.
    joint_names, actuator_names : list of str
        The chosen joints and actuators, in state and input order.
    qpos_eq, qvel_eq, act_eq, ctrl_eq : ndarray
        The operating point: full ``qpos``, ``qvel``, ``act`` and ``ctrl``.
    hold_residual : ndarray, shape (nv,)
        Generalised force at the keyframe that the chosen actuators cannot supply (zero
        when the keyframe's ``ctrl`` was given, or when the hold is exact).
    u_min, u_max : ndarray, shape (n_u,)
        Input limits from the actuators' ``ctrlrange`` (where ``ctrllimited``), as
        deviations from ``ctrl_eq``; ``-inf``/``inf`` where an actuator is not limited.
        MuJoCo clamps ``ctrl`` to the range itself; the plant node takes these as its
        ``u_min``/``u_max`` when those are left empty.
    state_limits : list of float
        Per-state failure limits on ``|x_i|`` (``inf``: none).
    cautious_input_scale : float or None
        A built-in's factor on ``R`` for its cautious starting gain
        (``dc_designer.core.identification.cautious_gain``); None: that function's default.

    """

    name = 'mujoco'

    def __init__(self, mjcf, joints=None, actuators=None, keyframe=None, substeps=None,
                 noise=None, Q=None, R=None, V=None, state_limits=None, threads=None):
        self._arguments = {'mjcf': mjcf, 'joints': joints, 'actuators': actuators,
                           'keyframe': keyframe, 'substeps': substeps, 'noise': noise,
                           'Q': Q, 'R': R, 'V': V, 'state_limits': state_limits,
                           'threads': threads}
        defaults = {'substeps': 1, 'noise': 0.001, 'Q': None, 'R': None, 'V': None,
                    'state_limits': None, 'cautious_input_scale': None}
        if not isinstance(mjcf, (str, os.PathLike)):
            raise NamedValueError('mjcf', 'expected the path of an MJCF file or one of %s '
                                  'but found %r' % (', '.join(sorted(BUILTIN_MODELS)), mjcf))
        if isinstance(mjcf, str) and mjcf in BUILTIN_MODELS:
            defaults.update(BUILTIN_MODELS[mjcf])
            path = builtin_path(mjcf)
        else:
            path = os.path.abspath(os.fspath(mjcf))
            self._arguments['mjcf'] = path
            if not os.path.isfile(path):
                raise NamedValueError('mjcf', 'no such file %r (expected an MJCF file or one '
                                      'of %s)' % (path, ', '.join(sorted(BUILTIN_MODELS))))
        self.mjcf_path = path
        try:
            self.mj_model = mujoco.MjModel.from_xml_path(path)
        except ValueError as error:
            raise NamedValueError('mjcf', 'MuJoCo cannot load %r: %s'
                                  % (path, str(error).strip())) from None
        model = self.mj_model
        substeps = defaults['substeps'] if substeps is None else substeps
        if isinstance(substeps, bool) or not isinstance(substeps, numbers.Integral) or \
                substeps < 1:
            raise NamedValueError('substeps', 'expected an integer >= 1 but found %r'
                                  % (substeps,))
        self.substeps = int(substeps)
        self.dt = self.substeps * float(model.opt.timestep)
        self._choose_coordinates(joints, actuators)
        if isinstance(mjcf, str) and mjcf in BUILTIN_MODELS:
            # A built-in's defaults are per state (every joint) and per actuator: keep the
            # entries of the chosen ones.
            states = np.concatenate([self.joint_index, model.njnt + self.joint_index])
            for key in ('noise', 'Q', 'state_limits'):
                defaults[key] = [defaults[key][i] for i in states]
            for key in ('R', 'V'):
                defaults[key] = [defaults[key][i] for i in self.actuator_index]
        self._operating_point(keyframe)
        threads = 1 if threads is None else threads
        if isinstance(threads, bool) or not isinstance(threads, numbers.Integral) or \
                threads < 1:
            raise NamedValueError('threads', 'expected an integer >= 1 but found %r'
                                  % (threads,))
        self.threads = int(threads)
        self.cautious_input_scale = defaults['cautious_input_scale']
        self._data = mujoco.MjData(model)
        # rollout wants one MjData per thread of its pool (0 threads: the calling one).
        self._rollout_data = self._data if self.threads == 1 else \
            [mujoco.MjData(model) for _ in range(self.threads)]
        self._rollout = mujoco.rollout.Rollout(nthread=0 if self.threads == 1 else self.threads)
        self._state_template = self._full_state(self.qpos_eq, self.qvel_eq, self.act_eq)
        n_x, n_u = self.n_x, self.n_u
        self.W = self._noise_covariance(defaults['noise'] if noise is None else noise)
        weights = {'Q': (Q, np.eye(n_x), n_x, False), 'R': (R, np.eye(n_u), n_u, True),
                   'V': (V, 0.05 * np.eye(n_u), n_u, True)}
        for key, (given, fallback, size, strict) in weights.items():
            value = given if given is not None else defaults[key]
            setattr(self, key, check_psd(key, fallback if value is None else value, size,
                                         strict=strict))
        limits = defaults['state_limits'] if state_limits is None else state_limits
        if limits is None:
            self.state_limits = [math.inf] * n_x
        else:
            try:
                limits = np.array(limits, dtype=float).reshape(-1)
            except (TypeError, ValueError):
                raise NamedValueError('state_limits', 'expected %d numbers but found %r'
                                      % (n_x, state_limits)) from None
            if limits.size != n_x or not np.all(limits > 0):
                raise NamedValueError('state_limits', 'expected %d positive numbers (inf: no '
                                      'limit) but found %s' % (n_x, limits.tolist()))
            self.state_limits = [float(value) for value in limits]

    # -- construction -------------------------------------------------------------------

    def _choose_coordinates(self, joints, actuators):
        """Set the chosen joints' ``qpos``/``qvel`` addresses and the chosen actuators."""
        model = self.mj_model
        joint_names = _names(model, mujoco.mjtObj.mjOBJ_JOINT, model.njnt)
        for index, kind in enumerate(model.jnt_type):
            if int(kind) not in SUPPORTED_JOINTS:
                raise NamedValueError('mjcf', 'joint %r is a %s joint: only hinge and slide '
                                      'joints are supported' % (
                                          joint_names[index],
                                          mujoco.mjtJoint(kind).name[6:].lower()))
        if joints is None:
            if model.njnt == 0:
                raise NamedValueError('mjcf', 'the model has no joints (expected at least one '
                                      'hinge or slide joint)')
            chosen = list(range(model.njnt))
        else:
            chosen = _select('joints', joints, joint_names, 'joint')
        self.joint_names = [joint_names[i] for i in chosen]
        self.joint_index = np.array(chosen)
        self.qpos_index = np.array([model.jnt_qposadr[i] for i in chosen])
        self.dof_index = np.array([model.jnt_dofadr[i] for i in chosen])
        actuator_names = _names(model, mujoco.mjtObj.mjOBJ_ACTUATOR, model.nu)
        if actuators is None:
            if model.nu == 0:
                raise NamedValueError('actuators', 'the model has no actuators (expected at '
                                      'least one)')
            picked = list(range(model.nu))
        else:
            picked = _select('actuators', actuators, actuator_names, 'actuator')
        self.actuator_names = [actuator_names[i] for i in picked]
        self.actuator_index = np.array(picked)
        self.n_x = 2 * len(chosen)
        self.n_u = len(picked)

    def _operating_point(self, keyframe):
        """Set ``qpos_eq``, ``qvel_eq``, ``act_eq``, ``ctrl_eq`` and the input limits."""
        model, data = self.mj_model, mujoco.MjData(self.mj_model)
        if keyframe is None:
            key = 0 if model.nkey else None
        elif isinstance(keyframe, str):
            key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, keyframe)
            if key < 0:
                names = _names(model, mujoco.mjtObj.mjOBJ_KEY, model.nkey)
                raise NamedValueError('keyframe', 'no keyframe named %r (the model has %s)'
                                      % (keyframe, ', '.join(map(repr, names)) or 'none'))
        elif isinstance(keyframe, numbers.Integral) and not isinstance(keyframe, bool):
            key = int(keyframe)
            if not 0 <= key < model.nkey:
                raise NamedValueError('keyframe', 'expected an index in [0, %d) but found %d'
                                      % (model.nkey, key))
        else:
            raise NamedValueError('keyframe', 'expected a keyframe name or index but found %r'
                                  % (keyframe,))
        if key is None:
            mujoco.mj_resetData(model, data)
        else:
            mujoco.mj_resetDataKeyframe(model, data, key)
        self.keyframe = key
        self.qpos_eq = data.qpos.copy()
        self.qvel_eq = data.qvel.copy()
        self.act_eq = data.act.copy()
        self.ctrl_eq = data.ctrl.copy()
        self.hold_residual = np.zeros(model.nv)
        if not np.any(self.ctrl_eq):
            self._hold_pose(data)
        low = np.full(self.n_u, -np.inf)
        high = np.full(self.n_u, np.inf)
        for position, index in enumerate(self.actuator_index):
            if model.actuator_ctrllimited[index]:
                low[position], high[position] = model.actuator_ctrlrange[index]
        ctrl = self.ctrl_eq[self.actuator_index]
        outside = (ctrl < low) | (ctrl > high)
        if np.any(outside):
            bad = int(np.flatnonzero(outside)[0])
            raise NamedValueError('keyframe', 'the operating ctrl %g of actuator %r is outside '
                                  'its ctrlrange [%g, %g]' % (ctrl[bad],
                                                              self.actuator_names[bad],
                                                              low[bad], high[bad]))
        self.u_min = low - ctrl
        self.u_max = high - ctrl

    def _hold_pose(self, data):
        """Set the chosen actuators' ``ctrl_eq`` that holds the keyframe pose (``mj_inverse``)."""
        model = self.mj_model
        data.qpos[:], data.qvel[:], data.act[:] = self.qpos_eq, self.qvel_eq, self.act_eq
        data.qacc[:] = 0.0
        mujoco.mj_inverse(model, data)
        needed = data.qfrc_inverse.copy()
        clamp = int(mujoco.mjtDisableBit.mjDSBL_CLAMPCTRL)
        saved_flags = model.opt.disableflags
        model.opt.disableflags = saved_flags | clamp  # probe G beyond the ctrlrange too
        try:
            supplied = self._actuator_force(data, self.ctrl_eq)
            gain = np.empty((model.nv, self.n_u))
            for position, index in enumerate(self.actuator_index):
                probe = self.ctrl_eq.copy()
                probe[index] += 1.0
                gain[:, position] = self._actuator_force(data, probe) - supplied
        finally:
            model.opt.disableflags = saved_flags
        residual = needed - supplied
        if not np.any(residual):
            return
        dynamic = [name for name, index in zip(self.actuator_names, self.actuator_index)
                   if int(model.actuator_dyntype[index]) != int(mujoco.mjtDyn.mjDYN_NONE)]
        if dynamic:
            raise NamedValueError('keyframe', 'its ctrl is zero and the pose needs holding, but '
                                  'actuator %r has activation dynamics: give the keyframe '
                                  'ctrl (and act) that holds it' % dynamic[0])
        solution = np.linalg.lstsq(gain, residual, rcond=None)[0]
        self.ctrl_eq[self.actuator_index] += solution
        self.hold_residual = residual - gain @ solution

    def _actuator_force(self, data, ctrl):
        """Return ``qfrc_actuator`` at the keyframe state with ``ctrl``."""
        data.qpos[:], data.qvel[:], data.act[:] = self.qpos_eq, self.qvel_eq, self.act_eq
        data.ctrl[:] = ctrl
        mujoco.mj_forward(self.mj_model, data)
        return data.qfrc_actuator.copy()

    def _full_state(self, qpos, qvel, act):
        """Return the ``mjSTATE_FULLPHYSICS`` vector of a state at ``START_TIME``."""
        model, data = self.mj_model, mujoco.MjData(self.mj_model)
        data.time = START_TIME
        data.qpos[:], data.qvel[:], data.act[:] = qpos, qvel, act
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        state = np.empty(mujoco.mj_stateSize(model, spec))
        mujoco.mj_getState(model, data, state, spec)
        # The offsets of qpos and qvel in it (its parts come in the order of their bits).
        self._qpos_offset = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_TIME)
        self._qvel_offset = mujoco.mj_stateSize(
            model, mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS)
        return state

    def _noise_covariance(self, noise):
        """Return ``W`` of the argument ``noise`` (standard deviations, or a covariance)."""
        n_x = self.n_x
        try:
            array = np.array(noise, dtype=float)
        except (TypeError, ValueError):
            raise NamedValueError('noise', 'expected a number, %d numbers or a %d by %d matrix '
                                  'but found %r' % (n_x, n_x, n_x, noise)) from None
        if array.ndim == 0 or (array.ndim == 1 and array.size == n_x):
            std = np.broadcast_to(array, (n_x,))
            if not np.all(np.isfinite(std)) or np.any(std < 0):
                raise NamedValueError('noise', 'expected standard deviations >= 0 but found %s'
                                      % std.tolist())
            return np.diag(std ** 2)
        if array.shape != (n_x, n_x):
            raise NamedValueError('noise', 'expected a number, %d numbers (standard '
                                  'deviations) or a %d by %d covariance but found shape %s'
                                  % (n_x, n_x, n_x, array.shape))
        return check_psd('noise', array, n_x)

    # -- dynamics -----------------------------------------------------------------------

    def _batch(self, x, u):
        """Return ``x``, ``u`` as ``(N, n_x)``, ``(N, n_u)`` rows and the batch shape."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        if x.shape[-1:] != (self.n_x,) or u.shape[-1:] != (self.n_u,):
            raise ValueError('%s: expected x (..., %d) and u (..., %d) but found %s and %s'
                             % (self.name, self.n_x, self.n_u, x.shape, u.shape))
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        rows = int(np.prod(batch))
        return (np.broadcast_to(x, batch + (self.n_x,)).reshape(rows, self.n_x),
                np.broadcast_to(u, batch + (self.n_u,)).reshape(rows, self.n_u), batch)

    def _initial(self, x, u):
        """Return the full initial states ``(N, nstate)`` and ctrl ``(N, nu)`` of rows."""
        half = len(self.qpos_index)
        states = np.tile(self._state_template, (x.shape[0], 1))
        states[:, self._qpos_offset + self.qpos_index] += x[:, :half]
        states[:, self._qvel_offset + self.dof_index] += x[:, half:]
        ctrl = np.tile(self.ctrl_eq, (x.shape[0], 1))
        ctrl[:, self.actuator_index] += u
        return states, ctrl

    def drift(self, x, u):
        """
        Return ``f(x, u)``: ``substeps`` MuJoCo steps from the state ``(x, u)`` rebuilds.

        Rows with a non-finite ``x`` or ``u``, and rows on which MuJoCo found a NaN, Inf or
        huge value (it resets the simulation and warns), give NaN successors.
        """
        x, u, batch = self._batch(x, u)
        result = np.full(x.shape, np.nan)
        good = np.all(np.isfinite(x), axis=1) & np.all(np.isfinite(u), axis=1)
        if np.any(good):
            states, ctrl = self._initial(x[good], u[good])
            with _collected_warnings([]):
                trajectory, _ = self._rollout.rollout(
                    self.mj_model, self._rollout_data, states, ctrl[:, None, :],
                    nstep=self.substeps)
            final = trajectory[:, -1, :]
            half = len(self.qpos_index)
            rows = np.empty((final.shape[0], self.n_x))
            rows[:, :half] = final[:, self._qpos_offset + self.qpos_index] - \
                self.qpos_eq[self.qpos_index]
            rows[:, half:] = final[:, self._qvel_offset + self.dof_index] - \
                self.qvel_eq[self.dof_index]
            rows[final[:, 0] < START_TIME] = np.nan  # MuJoCo reset these
            result[good] = rows
        return result.reshape(batch + (self.n_x,))

    def jacobians(self, x, u):
        """
        Return ``(A, B)`` of :meth:`drift` from ``mjd_transitionFD``, chained over substeps.

        Each row: from the state ``(x, u)`` rebuilds, ``mjd_transitionFD`` (centred, step
        :data:`FD_EPS`) linearises each MuJoCo step at the nominal state it starts from;
        ``A = A_{s-1} ... A_0``, ``B = sum_i A_{s-1} ... A_{i+1} B_i`` over the full state
        ``[qpos tangent, qvel, act]``, then the chosen rows and columns. Non-finite rows
        give NaN.
        """
        x, u, batch = self._batch(x, u)
        model, data = self.mj_model, self._data
        nv = model.nv
        size = 2 * nv + model.na
        rows = np.concatenate([self.dof_index, nv + self.dof_index])
        A_all = np.full((x.shape[0], self.n_x, self.n_x), np.nan)
        B_all = np.full((x.shape[0], self.n_x, self.n_u), np.nan)
        states, ctrl = self._initial(x, u)
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        A_step = np.empty((size, size))
        B_step = np.empty((size, model.nu))
        with _collected_warnings([]) as warnings:
            for row in range(x.shape[0]):
                if not (np.all(np.isfinite(x[row])) and np.all(np.isfinite(u[row]))):
                    continue
                mujoco.mj_resetData(model, data)
                mujoco.mj_setState(model, data, states[row], spec)
                data.qacc_warmstart[:] = 0.0
                data.ctrl[:] = ctrl[row]
                A = np.eye(size)
                B = np.zeros((size, model.nu))
                warnings.clear()
                for _ in range(self.substeps):
                    mujoco.mjd_transitionFD(model, data, FD_EPS, True, A_step, B_step, None,
                                            None)
                    A = A_step @ A
                    B = A_step @ B + B_step
                    mujoco.mj_step(model, data)
                if warnings:
                    continue
                A_all[row] = A[np.ix_(rows, rows)]
                B_all[row] = B[np.ix_(rows, self.actuator_index)]
        return (A_all.reshape(batch + (self.n_x, self.n_x)),
                B_all.reshape(batch + (self.n_x, self.n_u)))

    # -- the robot's view ----------------------------------------------------------------

    @property
    def keyframe_state(self):
        """Return the chosen joints' ``qpos`` then ``qvel`` at the operating point (absolute)."""
        return np.concatenate([self.qpos_eq[self.qpos_index], self.qvel_eq[self.dof_index]])

    @property
    def keyframe_input(self):
        """Return the chosen actuators' ``ctrl`` at the operating point (absolute)."""
        return self.ctrl_eq[self.actuator_index].copy()

    # -- rebuilding -----------------------------------------------------------------------

    def arguments(self):
        """Return the constructor's keyword arguments that were given (``mjcf`` absolute)."""
        return {key: value for key, value in self._arguments.items() if value is not None}

    def params(self):
        """
        Return the keyword arguments that rebuild this model with ``make_model``.

        None for a built-in (``make_model('mujoco_cartpole')``), else :meth:`arguments`
        (``make_model('dc_plant.model.mujoco_plant:MujocoPlant', **params)``).
        """
        return {} if self.name in BUILTIN_MODELS else self.arguments()

    def __reduce__(self):
        """Pickle as the arguments: the worker rebuilds the MjModel from the MJCF file."""
        return _rebuild, (type(self), self.name, self.arguments())


def _rebuild(cls, name, arguments):
    """Return ``cls(**arguments)`` named ``name`` (the inverse of ``__reduce__``)."""
    plant = cls(**arguments)
    plant.name = name
    return plant


class BuiltinMujocoPlant(MujocoPlant):
    """
    A shipped model as a class that builds with no arguments (:attr:`builtin` names it).

    So it can be named where a class is expected, as the controller's ``supervise_model``
    (``'dc_plant.model.mujoco_plant:MujocoCartpole'``). Keyword arguments override the
    shipped defaults as for :class:`MujocoPlant`; with none the plant is named after the
    model, as ``make_model`` names it.
    """

    builtin = None

    def __init__(self, **arguments):
        arguments.setdefault('mjcf', self.builtin)
        if arguments['mjcf'] != self.builtin:
            raise NamedValueError('mjcf', 'expected %r (this class is that model) but found %r'
                                  % (self.builtin, arguments['mjcf']))
        super().__init__(**arguments)
        if len(self.arguments()) == 1:
            self.name = self.builtin


class MujocoCartpole(BuiltinMujocoPlant):
    """The shipped ``mujoco_cartpole`` (4 states, 1 input) as a class."""

    builtin = 'mujoco_cartpole'


class MujocoDoublePendulum(BuiltinMujocoPlant):
    """The shipped ``mujoco_double_pendulum`` (6 states, 1 input) as a class."""

    builtin = 'mujoco_double_pendulum'


class MujocoArm2(BuiltinMujocoPlant):
    """The shipped ``mujoco_arm2`` (4 states, 2 inputs) as a class."""

    builtin = 'mujoco_arm2'


# The shipped models' classes by name, e.g. for supervise_model.
BUILTIN_CLASSES = {cls.builtin: cls for cls in (MujocoCartpole, MujocoDoublePendulum,
                                                MujocoArm2)}


def builtin_class_name(name):
    """Return ``'dc_plant.model.mujoco_plant:Class'`` of the shipped model ``name``."""
    return '%s:%s' % (__name__, BUILTIN_CLASSES[name].__name__)


def builtin_plant(name):
    """Return the built-in MuJoCo plant ``name`` (a key of :data:`BUILTIN_MODELS`)."""
    if name not in BUILTIN_MODELS:
        raise ValueError('model: expected one of %s but found %r'
                         % (', '.join(sorted(BUILTIN_MODELS)), name))
    return BUILTIN_CLASSES[name]()
