"""
The plant node's parameters: the schema and the validated configuration (no rclpy).

:data:`PLANT_PARAMETERS` is the declarative table the node declares (with the common
``executor`` and ``cpu_affinity``); :func:`plant_config` checks a whole set of values,
including the rules between parameters (the sizes of ``x0`` and ``W`` follow the model), and
returns a :class:`PlantConfig`. Only :data:`RUNTIME_PARAMETERS` may change while the node
runs.
"""

from dataclasses import dataclass, field, replace
import math

from dc_common.contract import command_topic
from dc_common.failure import check_state_limits, FailureSet
from dc_common.parameters import (check_absolute_topic, check_values, choice, flag, floats,
                                  integer, limits_parameters, number, operating_point,
                                  ParameterError, text)
from dc_common.validation import check_psd, NamedValueError
from dc_plant.model.models import make_model, parse_model_params
from dc_plant.model.selection import model_parameters, user_model
from dc_plant.robot import INTERFACES, RobotInterface
import numpy as np

NS_PER_S = 1_000_000_000
MODES = ('lockstep', 'realtime')
DIVERGENCE_POLICIES = ('halt', 'reset')
MAX_RATE_HZ = 100_000.0


PLANT_PARAMETERS = model_parameters('plant model') + (
    floats('linear.A', "model 'linear': A, n_x*n_x values row-major", read_only=True),
    floats('linear.B', "model 'linear': B, n_x*n_u values row-major", read_only=True),
    floats('x0', 'initial state, n_x values (empty: zeros)', read_only=True),
    floats('W', 'process noise covariance, n_x*n_x values row-major or n_x diagonal values '
           '(empty: the model default)', read_only=True),
    integer('seed', 0, 'seed of the process noise generator', read_only=True),
    number('dt', 0.1, 'step length in seconds; only sets the stamps k*dt',
           'a positive step length in seconds (at least 1e-9)', read_only=True),
    choice('mode', 'lockstep', "'lockstep' (step on each answer) or 'realtime' (step at "
           'rate_hz)', MODES, read_only=True),
    number('rate_hz', 100.0, 'realtime step rate in Hz', 'a rate in Hz in (0, %g]'
           % MAX_RATE_HZ, high=MAX_RATE_HZ),
    number('input_timeout_s', 1.0, 'lockstep: apply the held input after this many seconds',
           'a positive number of seconds'),
    number('divergence_bound', 100.0, 'the state diverged when |x|_inf reaches this bound',
           'a positive finite bound', read_only=True),
    floats('state_limits', 'per-state failure limits on |xi_i|, n_x values (inf: none; empty: '
           "the model's own, e.g. a MuJoCo model's pole angle and cart travel): past one the "
           'state has failed, as past divergence_bound', read_only=True, finite=False),
    choice('on_divergence', 'halt', "'halt' (stop stepping) or 'reset' (back to x0, k "
           'continues)', DIVERGENCE_POLICIES, read_only=True),
    flag('wait_for_designer', True, 'wait for the designer to subscribe /dc/state and '
         '/dc/input, and to report its readers matched, before the first step',
         read_only=True),
    number('start_settle_s', 1.0, 'once every peer is there and matched (as seen and as '
           'reported), wait this long before the first step, for readers no report covers '
           '(0: start at once)', 'a number of seconds in [0, 60]', low=0.0,
           open_low=False, high=60.0, read_only=True),
    number('input_bound', 1e6, 'inputs with |u|_inf above this are refused',
           'a positive finite bound', read_only=True),
    integer('max_steps', 0, 'stop stepping once k reaches this (0: unlimited); may be set '
            'at run time to 0 or a step not yet passed, until it is reached'),
    floats('u_min', 'actuator lower limits, n_u values (empty: none); the plant applies '
           'clip(u, u_min, u_max)', read_only=True, finite=False),
    floats('u_max', 'actuator upper limits, n_u values (empty: none)', read_only=True,
           finite=False),
    floats('x_eq', 'operating point state, n_x values (empty: zeros; with interface '
           "ros2_control the model's keyframe): the plant publishes x_eq + xi, xi the model "
           'state (x0 and divergence_bound are about xi)', read_only=True),
    floats('u_eq', 'operating point input, n_u values (empty: zeros; with interface '
           "ros2_control the keyframe's ctrl): the model is driven by u - u_eq",
           read_only=True),
    choice('interface', 'loop', "'loop' (/dc/state and /dc/input) or 'ros2_control' (play "
           'the robot: JointState on joint_state_topic, commands on '
           '/<command_controller>/commands; realtime only; a MuJoCo model)', INTERFACES,
           read_only=True),
    text('joint_state_topic', '/joint_states', "interface ros2_control: the robot's "
         'JointState topic', read_only=True),
    text('command_controller', 'forward_command_controller', 'interface ros2_control: the '
         'forward_command_controller whose /<name>/commands the robot takes', read_only=True),
)
RUNTIME_PARAMETERS = tuple(spec.name for spec in PLANT_PARAMETERS if not spec.read_only)


@dataclass(frozen=True)
class PlantConfig:
    """Validated parameters of the plant node (see :func:`plant_config`)."""

    model: str
    model_params: str
    linear_A: np.ndarray
    linear_B: np.ndarray
    x0: np.ndarray
    W: np.ndarray
    seed: int
    dt: float
    mode: str
    rate_hz: float
    input_timeout_s: float
    divergence_bound: float
    on_divergence: str
    wait_for_designer: bool
    input_bound: float
    max_steps: int
    u_min: np.ndarray = field(default_factory=lambda: np.empty(0))
    u_max: np.ndarray = field(default_factory=lambda: np.empty(0))
    x_eq: np.ndarray = None
    u_eq: np.ndarray = None
    start_settle_s: float = 1.0
    state_limits: np.ndarray = None
    interface: str = 'loop'
    joint_state_topic: str = '/joint_states'
    command_controller: str = 'forward_command_controller'
    robot: RobotInterface = None

    @property
    def command_topic(self):
        """Return ``/<command_controller>/commands`` (interface ``ros2_control``)."""
        return command_topic(self.command_controller)

    def failure_set(self):
        """Return the plant's :class:`dc_common.failure.FailureSet`."""
        return FailureSet(self.divergence_bound, self.state_limits, self.x0.size)

    def build_model(self):
        """Return the plant model these parameters name."""
        if self.model == 'linear':
            return make_model('linear', A=self.linear_A, B=self.linear_B, W=self.W)
        return make_model(self.model, **parse_model_params(self.model_params))

    def with_runtime(self, name, value):
        """Return a copy with the run-time parameter ``name`` set to its checked ``value``."""
        return replace(self, **{name: check_runtime_parameter(name, value)})


def check_runtime_parameter(name, value):
    """
    Return the checked value of a parameter that may change at run time.

    Raises
    ------
    ParameterError
        ``name`` is fixed at start-up, or ``value`` is invalid.

    """
    spec = next((spec for spec in PLANT_PARAMETERS if spec.name == name), None)
    if spec is None or spec.read_only:
        raise ParameterError(name, 'fixed at start-up (only %s may change at run time)'
                             % ', '.join(RUNTIME_PARAMETERS))
    return spec.validate(value)


def _linear_model(A, B):
    """Return the linear model of flat ``A``, ``B``, naming the parameter that is wrong."""
    n_x = int(round(math.sqrt(A.size)))
    if A.size == 0 or n_x * n_x != A.size:
        raise ParameterError('linear.A', 'expected n_x*n_x values (row-major, n_x >= 1) but '
                                         'found %d' % A.size)
    if B.size == 0 or B.size % n_x:
        raise ParameterError('linear.B', 'expected n_x*n_u values (row-major, n_x=%d, n_u >= '
                                         '1) but found %d' % (n_x, B.size))
    return make_model('linear', A=A.reshape(n_x, n_x), B=B.reshape(n_x, -1))


def model_input_limits(model, u_min, u_max, u_eq):
    """
    Return the parameters ``u_min``, ``u_max`` with the model's own limits where left empty.

    A model with input limits of its own (``model.u_min``, ``model.u_max``, e.g. a MuJoCo
    actuator's ``ctrlrange``) bounds its input ``u - u_eq``; the plant clips ``u``, so an
    empty parameter becomes ``u_eq + model.u_min`` (``u_max`` alike). A given parameter wins.
    """
    limits = []
    for given, own in ((u_min, getattr(model, 'u_min', None)),
                       (u_max, getattr(model, 'u_max', None))):
        given = np.asarray(given, dtype=float).reshape(-1)
        if given.size == 0 and own is not None:
            given = u_eq + np.asarray(own, dtype=float).reshape(-1)
        limits.append(given)
    return tuple(limits)


def model_state_limits(model, given):
    """
    Return the plant's state limits: the parameter, or the model's own when it is empty.

    Raises
    ------
    ParameterError
        ``state_limits`` is given with the wrong length or a value that is not positive.

    """
    given = np.asarray(given, dtype=float).reshape(-1)
    if given.size == 0:
        own = getattr(model, 'state_limits', None)
        return check_state_limits('state_limits', own, model.n_x)
    try:
        return check_state_limits('state_limits', given, model.n_x)
    except NamedValueError as error:
        raise ParameterError.of(error) from None


def plant_config(values):
    """
    Check the plant node's parameters and return them as a :class:`PlantConfig`.

    Parameters
    ----------
    values : dict
        Parameter name to value, as ROS delivers them; missing names take the defaults.

    Raises
    ------
    ParameterError
        The first invalid parameter, with what was expected and what was found.

    """
    checked = check_values(PLANT_PARAMETERS, values)
    A, B = checked['linear.A'], checked['linear.B']
    model = user_model(checked['model'], checked['model_params'], A, B)
    if model is None and checked['model'] == 'linear':
        model = _linear_model(A, B)
        A, B = model.A, model.B
    elif model is None:
        for name, array in (('linear.A', A), ('linear.B', B)):
            if array.size:
                raise ParameterError(name, "only used with model 'linear'; expected it empty "
                                           'with model %r' % checked['model'])
        model = make_model(checked['model'])
    n_x = model.n_x
    x0 = checked['x0']
    if x0.size == 0:
        x0 = np.zeros(n_x)
    elif x0.size != n_x:
        raise ParameterError('x0', 'expected %d values (n_x) but found %d' % (n_x, x0.size))
    W = checked['W']
    if W.size == 0:
        W = model.W.copy()
    elif W.size not in (n_x, n_x * n_x):
        raise ParameterError('W', 'expected %d values (n_x*n_x, row-major) or %d (diagonal) '
                                  'but found %d' % (n_x * n_x, n_x, W.size))
    try:
        W = check_psd('W', W, n_x)
    except ValueError as error:
        raise ParameterError.wrap('W', error) from None
    robot = None
    if checked['interface'] == 'ros2_control':
        robot = RobotInterface.of_model(model, checked['model'])
        if checked['mode'] != 'realtime':
            raise ParameterError('mode', "expected 'realtime' with interface 'ros2_control' "
                                 '(a robot steps at its own rate) but found %r'
                                 % checked['mode'])
        check_absolute_topic('joint_state_topic', checked['joint_state_topic'])
        controller = checked['command_controller']
        if not controller or '/' in controller or ' ' in controller:
            raise ParameterError('command_controller', 'expected a controller name (no /, '
                                 'no spaces) but found %r' % controller)
        for name, own in (('x_eq', robot.keyframe_state), ('u_eq', robot.keyframe_input)):
            if checked[name].size == 0:
                checked[name] = own
    x_eq, u_eq = operating_point(checked['x_eq'], checked['u_eq'], n_x, model.n_u)
    u_min, u_max = model_input_limits(model, checked['u_min'], checked['u_max'], u_eq)
    limits_parameters(u_min, u_max, model.n_u)
    if round(checked['dt'] * NS_PER_S) < 1:
        raise ParameterError('dt', 'expected at least 1e-9 s but found %r' % checked['dt'])
    if np.max(np.abs(x0)) >= checked['divergence_bound']:
        raise ParameterError('x0', 'expected |x0|_inf below divergence_bound=%g but found %g'
                             % (checked['divergence_bound'], np.max(np.abs(x0))))
    state_limits = model_state_limits(model, checked['state_limits'])
    failure = FailureSet(checked['divergence_bound'], state_limits, n_x)
    if failure.failed(x0):
        raise ParameterError('x0', 'expected a state that has not failed (%s) but %s'
                             % (failure.describe(), failure.reason(x0)))
    return PlantConfig(model=checked['model'], model_params=checked['model_params'], linear_A=A,
                       linear_B=B, x0=x0, W=W, seed=checked['seed'],
                       dt=checked['dt'], mode=checked['mode'], rate_hz=checked['rate_hz'],
                       input_timeout_s=checked['input_timeout_s'],
                       divergence_bound=checked['divergence_bound'],
                       on_divergence=checked['on_divergence'],
                       wait_for_designer=checked['wait_for_designer'],
                       input_bound=checked['input_bound'], max_steps=checked['max_steps'],
                       u_min=u_min, u_max=u_max, x_eq=x_eq, u_eq=u_eq,
                       start_settle_s=checked['start_settle_s'],
                       state_limits=failure.state_limits, interface=checked['interface'],
                       joint_state_topic=checked['joint_state_topic'],
                       command_controller=checked['command_controller'], robot=robot)
