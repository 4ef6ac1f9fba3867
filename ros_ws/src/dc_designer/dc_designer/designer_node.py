"""
The designer node: record ``(x_k, u_k)`` pairs, redesign on request, publish certified gains.

Node ``dc_designer`` declares the parameters (DESIGN.md section 3), subscribes ``/dc/input``
and ``/dc/state`` (into a :class:`dc_designer.recorder.PairRecorder`), publishes ``/dc/gain``
and ``/diagnostics``. An internal second node, ``dc_designer_service``, holds the service
``/dc_designer/redesign`` (std_srvs/Trigger) and the auto-redesign timer. Each node is spun
by its own SingleThreadedExecutor in its own thread, so the service callback can block on a
solve while the recording callbacks keep running; the solve itself runs in a separate
process (spawned, ``os.nice(10)``) so it neither holds the GIL nor competes with the loop at
normal priority (DESIGN.md section 7).

Files in ``output_dir`` (default ``$ROS_HOME/dc_designer``, i.e. ``~/.ros/dc_designer``):
``dataset.npz`` (the kept pairs and the recorder's counters; written atomically every
``persist_every`` new pairs, at every redesign and at a clean shutdown, and reloaded at
start-up), ``design_NNNN.json`` (one per redesign, numbering continues after a restart) and
``latest.json`` (a copy of the newest).
"""

from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
import faulthandler
import json
import math
import multiprocessing
import os
import re
import signal
import sys
import threading
import time
from typing import Optional

from dc_designer.acceptance import (ACCEPT_MODES, AcceptanceConfig, certify_step_on_data,
                                    check_gain, fit_gain_in_force)
from dc_designer.dataio import DataFileError, save_dataset, save_json
from dc_designer.design import DesignConfig, DesignResult
from dc_designer.recorder import check_bound, DEFAULT_BOUND, PairRecorder
from dc_designer.workers import watch_parent
from dc_plant.affinity import pin_process
from dc_plant.contract import GAIN_QOS, RECORDER_QOS
from dc_plant.executor import declare_affinity_parameter, declare_executor_parameter, spin
from dc_plant.models import make_model
from dc_plant.ros_env import confine_to_localhost
from dc_plant.validation import check_psd
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
import numpy as np
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, MultiArrayDimension
from std_srvs.srv import Trigger

NODE_NAME = 'dc_designer'
SERVICE_NODE_NAME = 'dc_designer_service'
STATE_TOPIC = '/dc/state'
INPUT_TOPIC = '/dc/input'
GAIN_TOPIC = '/dc/gain'
DIAGNOSTICS_TOPIC = '/diagnostics'
DATASET_FILE = 'dataset.npz'
LATEST_FILE = 'latest.json'

# name -> (default, description, read-only at run time). Empty arrays mean "model default".
PARAMETERS = {
    'model': ('paper_example', "plant model: 'paper_example' or 'linear'", True),
    'linear.A': (None, 'A of model linear, flat row-major (n_x*n_x values)', True),
    'linear.B': (None, 'B of model linear, flat row-major (n_x*n_u values)', True),
    'formulation': ('dc', "'lqr', 'robust' or 'dc'", False),
    'gamma': (10.0, 'DC regularisation weight >= 0', False),
    'Q': (None, 'state cost, flat row-major n_x*n_x (or n_x diagonal); empty = model', False),
    'R': (None, 'input cost, flat row-major n_u*n_u (or n_u diagonal); empty = model', False),
    'V': (None, 'exploration covariance, n_u*n_u (or n_u diagonal); empty = model', False),
    'W': (None, 'design process noise covariance, n_x*n_x (or diagonal); empty = model',
          False),
    'variant': ('paper', "'paper' or 'published' (the authors' code)", False),
    'relax': ('none', "'none' (strict designs only), or a relaxation used when the strict "
              "design fails: 'soft', 'scenario', 'trim' (dc_designer.relax), 'fixedpoint' "
              '(dc_designer.fixedpoint)', False),
    'window': (0, 'design on the newest window pairs only (0 = all)', False),
    'min_samples': (20, 'fewer recorded pairs than this is bad_input', False),
    'output_dir': ('', 'data set and results directory ('' = $ROS_HOME/dc_designer)', True),
    'persist_every': (500, 'persist the data set every this many new pairs (0 = only at '
                      'redesign and shutdown)', False),
    'auto_redesign_period_s': (0.0, 'redesign this long after the previous one ended '
                               '(0 = off)', False),
    'state_bound': (DEFAULT_BOUND, 'largest credible |x_i| of a /dc/state message; a larger '
                    'one is refused', False),
    'input_bound': (DEFAULT_BOUND, 'largest credible |u_i| of a /dc/input message (and of '
                    'the applied input a state carries); a larger one is refused', False),
    'accept': ('none', "'none', or 'simulate': publish a design only through the "
               'trust-region acceptance test on the model (dc_designer.acceptance)', False),
    'accept_rollouts': (64, 'rollouts per candidate of the acceptance test', False),
    'accept_horizon': (1000, 'steps per rollout of the acceptance test', False),
}
# The gain in force, for the acceptance test, is fitted to the pairs recorded since the last
# published gain, skipping the first SWITCH_MARGIN_PAIRS of them (the switch itself), from
# at least MIN_FIT_PAIRS pairs.
SWITCH_MARGIN_PAIRS = 20
SPIN_POLL_S = 0.1  # the main thread's wait, so SIGINT is handled within it
MIN_FIT_PAIRS = 50
MATRIX_PARAMETERS = ('linear.A', 'linear.B', 'Q', 'R', 'V', 'W')


class ParameterError(ValueError):
    """A parameter value is invalid; ``name`` is the parameter."""

    def __init__(self, name, message):
        super().__init__('parameter %s: %s' % (name, message))
        self.name = name


@dataclass
class Settings:
    """Validated parameters of the designer (see :data:`PARAMETERS`)."""

    model_name: str
    model_params: dict
    model: object
    config_fields: dict
    window: int
    min_samples: int
    output_dir: str
    persist_every: int
    auto_redesign_period_s: float
    state_bound: float = DEFAULT_BOUND
    input_bound: float = DEFAULT_BOUND
    accept_fields: Optional[dict] = None
    warnings: list = field(default_factory=list)


def default_output_dir(env=None):
    """Return ``$ROS_HOME/dc_designer`` (``ROS_HOME`` defaults to ``~/.ros``)."""
    env = os.environ if env is None else env
    ros_home = env.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return os.path.join(ros_home, 'dc_designer')


def _integer(name, value, minimum):
    if isinstance(value, bool) or int(value) != value or value < minimum:
        raise ParameterError(name, 'expected an integer >= %d but found %r' % (minimum, value))
    return int(value)


def parse_settings(values):
    """
    Validate raw parameter values into :class:`Settings`.

    Parameters
    ----------
    values : dict
        Parameter name -> value, as declared in :data:`PARAMETERS` (matrix parameters are
        flat sequences, empty for the default).

    Raises
    ------
    ParameterError
        Naming the first invalid parameter and what was expected.

    """
    warnings = []
    arrays = {name: np.asarray(list(values.get(name) or []), dtype=float)
              for name in MATRIX_PARAMETERS}
    model_name = values['model']
    model_params = {}
    if model_name == 'linear':
        for key in ('A', 'B'):
            if arrays['linear.' + key].size == 0:
                raise ParameterError('linear.' + key, 'model linear needs it (flat row-major)')
        model_params = {'A': arrays['linear.A'], 'B': arrays['linear.B']}
    elif arrays['linear.A'].size or arrays['linear.B'].size:
        warnings.append('linear.A and linear.B are ignored for model %r' % (model_name,))
    try:
        model = make_model(model_name, **dict(model_params))
    except ValueError as error:
        text = str(error)
        culprit = re.match(r'(?:linear\.)?([AB])\b', text)
        raise ParameterError('linear.' + culprit.group(1) if culprit else 'model',
                             text) from None
    if model_name == 'linear':
        model_params = {'A': model.A, 'B': model.B}
    weights = {}
    for name, size, strict in (('Q', model.n_x, False), ('R', model.n_u, True),
                               ('V', model.n_u, True), ('W', model.n_x, False)):
        if arrays[name].size == 0:
            weights[name] = None
            continue
        try:
            weights[name] = check_psd(name, arrays[name], size, strict=strict)
        except ValueError as error:
            raise ParameterError(name, '%s (flat row-major %d*%d values, or %d diagonal '
                                 'values)' % (error, size, size, size)) from None
    min_samples = _integer('min_samples', values['min_samples'], 1)
    fields = dict(formulation=values['formulation'], gamma=values['gamma'],
                  variant=values['variant'], relax=values['relax'], min_samples=min_samples,
                  **weights)
    try:
        config = DesignConfig(**fields)
        config.weights(model)
    except ValueError as error:
        text = str(error)
        raise ParameterError(text.split(':')[0].strip(), text) from None
    fields['gamma'] = config.gamma
    period = values['auto_redesign_period_s']
    if not (isinstance(period, (int, float)) and math.isfinite(period) and period >= 0):
        raise ParameterError('auto_redesign_period_s',
                             'expected a finite number >= 0 (0 = off) but found %r' % (period,))
    bounds = {}
    for name in ('state_bound', 'input_bound'):
        try:
            bounds[name] = check_bound(name, values.get(name, DEFAULT_BOUND))
        except ValueError as error:
            raise ParameterError(name, str(error).split(': ', 1)[-1]) from None
    accept_fields = None
    if values.get('accept', 'none') not in ACCEPT_MODES:
        raise ParameterError('accept', 'expected one of %s but found %r'
                             % (', '.join("'%s'" % mode for mode in ACCEPT_MODES),
                                values.get('accept')))
    if values.get('accept', 'none') == 'simulate':
        accept_fields = {'rollouts': _integer('accept_rollouts',
                                              values.get('accept_rollouts', 64), 1),
                         'horizon': _integer('accept_horizon',
                                             values.get('accept_horizon', 1000), 1)}
        AcceptanceConfig(**accept_fields)
    output_dir = values['output_dir'] or default_output_dir()
    output_dir = os.path.abspath(os.path.expanduser(output_dir))
    try:
        os.makedirs(output_dir, exist_ok=True)
    except OSError as error:
        raise ParameterError('output_dir', 'cannot create %s (%s)' % (output_dir, error)) \
            from None
    if not os.access(output_dir, os.W_OK | os.X_OK):
        raise ParameterError('output_dir', 'expected a writable directory but %s is not'
                             % output_dir)
    return Settings(model_name=model_name, model_params=model_params, model=model,
                    config_fields=fields,
                    window=_integer('window', values['window'], 0),
                    min_samples=min_samples, output_dir=output_dir,
                    persist_every=_integer('persist_every', values['persist_every'], 0),
                    auto_redesign_period_s=float(period), accept_fields=accept_fields,
                    warnings=warnings, **bounds)


def gain_message(K):
    """Return ``K (n_u, n_x)`` as the ``/dc/gain`` Float64MultiArray (row-major)."""
    K = np.asarray(K, dtype=float)
    n_u, n_x = K.shape
    message = Float64MultiArray()
    message.layout.dim = [MultiArrayDimension(label='rows', size=n_u, stride=n_u * n_x),
                          MultiArrayDimension(label='cols', size=n_x, stride=n_x)]
    message.layout.data_offset = 0
    message.data = K.reshape(-1).tolist()
    return message


def stamp_ns(header):
    """Return a message header's stamp in integer nanoseconds."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def json_safe(value):
    """Return ``value`` with non-finite floats replaced by ``None`` (strict JSON)."""
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(item) for item in value]
    if isinstance(value, (float, np.floating)):
        return float(value) if math.isfinite(value) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    return value


def _init_worker(parent_pid, cpus=None):
    """Initialise a solver process: low priority, the node's CPUs, tied to its lifetime."""
    os.nice(10)
    if cpus:
        pin_process(set(cpus))
    watch_parent(parent_pid)  # a SIGKILLed node must not leave it behind


def _warm_up():
    """Import the design core in the worker ahead of the first redesign."""
    import dc_designer.design  # noqa: F401
    return os.getpid()


def solve_in_worker(X, U, model_name, model_params, config_fields, accept_fields=None,
                    pairs_under_gain=None, seed=0):
    """
    Run one design (and its acceptance test) in the worker process; return plain results.

    Parameters
    ----------
    X, U : ndarray
        The recorded pairs, oldest first.
    model_name, model_params, config_fields : str, dict, dict
        The model and the :class:`~dc_designer.design.DesignConfig` fields.
    accept_fields : dict, optional
        :class:`~dc_designer.acceptance.AcceptanceConfig` fields: a design's gain is then
        published only through :func:`~dc_designer.acceptance.check_gain` against the gain
        in force, which is fitted (:func:`~dc_designer.acceptance.fit_gain_in_force`) to
        the newest pairs recorded under it.
    pairs_under_gain : int, optional
        Pairs recorded since the last published gain (``None``: the newest pairs are all
        taken to be under the gain in force).
    seed : int
        Seed of the acceptance test and of the model rollouts of ``relax='fixedpoint'``
        (the node passes its redesign count).

    Returns
    -------
    dict
        ``result`` (the ``design --json`` object, with ``accept`` and ``K_published`` when
        the test ran), ``K`` (the gain to publish, ndarray or None) and ``has_gain``.

    """
    from dc_designer.design import design_from_data
    model = make_model(model_name, **model_params)
    config = DesignConfig(**dict(config_fields, seed=int(seed)))
    result = design_from_data(X, U, model, config)
    out = {'result': result.to_json_dict(),
           'K': None if result.K is None else np.asarray(result.K, dtype=float),
           'has_gain': bool(result.has_gain)}
    if accept_fields is None or not out['has_gain']:
        return out
    accept = AcceptanceConfig(**accept_fields)
    available = len(X) if pairs_under_gain is None else \
        min(len(X), max(0, int(pairs_under_gain) - SWITCH_MARGIN_PAIRS))
    n_fit = min(available, accept.starts)
    try:
        K_in_force, residual_std = fit_gain_in_force(X[len(X) - n_fit:], U[len(U) - n_fit:],
                                                     MIN_FIT_PAIRS)
    except ValueError as error:
        record = {'accepted': False, 'reason': 'the gain in force: %s' % error}
    else:
        check = check_gain(model, K_in_force, out['K'], X[len(X) - n_fit:], accept, seed,
                           certify_step=certify_step_on_data(X, U, model, config))
        record = dict(check.to_json_dict(), fitted_pairs=int(n_fit),
                      fit_residual_std=residual_std.tolist())
        if check.accepted:
            out['K'] = np.asarray(check.K, dtype=float)
    out['has_gain'] = bool(record['accepted'])
    if not record['accepted']:
        out['K'] = None
        out['result']['reason'] = 'refused by the acceptance test: %s' % record['reason']
    out['result']['accept'] = record
    out['result']['K_published'] = None if out['K'] is None else out['K'].tolist()
    return out


def failed_result(config_fields, status, reason, n_samples):
    """Return the ``design --json`` object of a design that did not run or crashed."""
    result = DesignResult(status=status, formulation=config_fields['formulation'],
                          variant=config_fields['variant'], relax=config_fields['relax'],
                          gamma=float(config_fields['gamma']), reason=reason,
                          n_samples=int(n_samples))
    return result.to_json_dict()


def _existing_iterations(output_dir):
    numbers = [int(match.group(1)) for match in
               (re.fullmatch(r'design_(\d+)\.json', name) for name in os.listdir(output_dir))
               if match]
    return max(numbers, default=0)


class DesignerNode(Node):
    """
    Record pairs, redesign on ``/dc_designer/redesign``, publish certified gains.

    Parameters
    ----------
    **kwargs
        Passed to :class:`rclpy.node.Node` (e.g. ``context``, ``parameter_overrides``).

    Raises
    ------
    ParameterError
        A parameter is invalid at start-up (the node is destroyed before raising).
    DataFileError
        ``output_dir/dataset.npz`` exists but does not fit the model.

    """

    def __init__(self, **kwargs):
        super().__init__(NODE_NAME, **kwargs)
        self._closing = False
        self.service_node = None
        self._pool = None
        self._persister = None
        try:
            self._values = self._declare_parameters()
            # The recorder's executor (parameter ``executor``, as for the plant and the
            # controller): 'events' costs less per recorded message, CPU the loop shares.
            self.executor_kind = declare_executor_parameter(self)
            # Read-only CPU pinning (dc_plant.affinity), before the solver process starts:
            # it inherits the affinity, and pins itself to the same CPUs as well.
            self.cpus = declare_affinity_parameter(self)
            self._settings = parse_settings(self._values)
            for warning in self._settings.warnings:
                self.get_logger().warning(warning)
            self._setup()
        except BaseException:
            self.destroy_node()
            raise

    # -- set-up ---------------------------------------------------------------------------

    def _declare_parameters(self):
        values = {}
        for name, (default, description, read_only) in PARAMETERS.items():
            # An empty array default needs one set after declaring it (rclpy infers the type
            # of [] as a byte array), so those are made read-only by the set callback.
            descriptor = ParameterDescriptor(description=description,
                                             read_only=read_only and default is not None)
            try:
                if default is None:
                    parameter = self.declare_parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                                       descriptor)
                    if parameter.type_ == Parameter.Type.NOT_SET:
                        self.set_parameters([Parameter(name, Parameter.Type.DOUBLE_ARRAY,
                                                       [])])
                        parameter = self.get_parameter(name)
                else:
                    parameter = self.declare_parameter(name, default, descriptor)
            except Exception as error:
                # rclpy raises InvalidParameterTypeException for a value of the wrong type.
                raise ParameterError(name, 'expected a value of the type of %r (%s)'
                                     % (default if default is not None else [0.0],
                                        error)) from None
            values[name] = parameter.value
        return values

    def _setup(self):
        settings = self._settings
        self.n_x, self.n_u = settings.model.n_x, settings.model.n_u
        self.output_dir = settings.output_dir
        self.dataset_path = os.path.join(self.output_dir, DATASET_FILE)
        # The pairing horizon and the pending tables match the reader history: the input
        # queue may lag the state queue by as much as the history holds.
        self.recorder = PairRecorder(self.n_x, self.n_u, window=settings.window,
                                     state_bound=settings.state_bound,
                                     input_bound=settings.input_bound,
                                     late_horizon=RECORDER_QOS.depth,
                                     max_pending=2 * RECORDER_QOS.depth)
        if os.path.exists(self.dataset_path):
            try:
                restored = self.recorder.restore(self.dataset_path)
            except DataFileError as error:
                raise DataFileError('parameter output_dir: %s does not fit model %s (%s); move '
                                    'it away or choose another output_dir'
                                    % (self.dataset_path, settings.model_name, error)) from None
            self.get_logger().info('restored %d pairs (%d recorded in all) from %s'
                                   % (restored, self.recorder.samples, self.dataset_path))
        self._settings_lock = threading.Lock()
        self._redesign_lock = threading.Lock()
        self._persist_lock = threading.Lock()
        self._persist_due = threading.Event()
        self._persisted_at = self.recorder.samples
        self.iteration = _existing_iterations(self.output_dir)
        self.redesigns = 0
        self.published_gains = 0
        self._published_at = None  # pairs recorded in all when the last gain was published
        self.last_result = None
        self.last_redesign_s = None
        self._last_redesign_end = time.monotonic()
        self._redesign_running = False

        # The input subscription first: when both topics are ready in one wait, the
        # executor then takes u_k before x_{k+1}, so no in-time input is called late.
        self._input_sub = self.create_subscription(JointState, INPUT_TOPIC, self._on_input,
                                                   RECORDER_QOS)
        self._state_sub = self.create_subscription(JointState, STATE_TOPIC, self._on_state,
                                                   RECORDER_QOS)
        self.gain_publisher = self.create_publisher(Float64MultiArray, GAIN_TOPIC, GAIN_QOS)
        self._diagnostics_publisher = self.create_publisher(DiagnosticArray,
                                                            DIAGNOSTICS_TOPIC, 10)
        self._diagnostics_timer = self.create_timer(1.0, self.publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)

        self._persister = threading.Thread(target=self._persist_loop, name='dc_designer_persist',
                                           daemon=True)
        self._persister.start()
        self._start_pool()

        # Global arguments (a launch file's __node:= remap, -p overrides) are for the main
        # node only: the helper keeps its own name and has no parameters.
        self.service_node = Node(SERVICE_NODE_NAME, namespace=self.get_namespace(),
                                 context=self.context, use_global_arguments=False,
                                 start_parameter_services=False)
        self.redesign_service = self.service_node.create_service(
            Trigger, self.get_name() + '/redesign', self._on_redesign)
        self._auto_timer = self.service_node.create_timer(0.1, self._on_auto_tick)
        self.get_logger().info(
            'recording %s and %s for model %s (n_x=%d, n_u=%d); %s; output_dir %s'
            % (STATE_TOPIC, INPUT_TOPIC, settings.model_name, self.n_x, self.n_u,
               ', '.join(['%s=%s' % item for item in sorted(settings.config_fields.items())
                          if item[1] is not None]
                         + ['accept=%s' % ('none' if settings.accept_fields is None else
                                           'simulate %s' % settings.accept_fields)]),
               self.output_dir))

    def _start_pool(self):
        self._pool = ProcessPoolExecutor(max_workers=1,
                                         mp_context=multiprocessing.get_context('spawn'),
                                         initializer=_init_worker,
                                         initargs=(os.getpid(), sorted(self.cpus or ())))
        self._pool.submit(_warm_up)

    # -- parameters -----------------------------------------------------------------------

    def _on_set_parameters(self, parameters):
        candidate = dict(self._values)
        for parameter in parameters:
            if parameter.name not in PARAMETERS:
                continue
            if PARAMETERS[parameter.name][2]:
                return SetParametersResult(
                    successful=False, reason='parameter %s: fixed at start-up (restart the '
                    'node to change it)' % parameter.name)
            candidate[parameter.name] = parameter.value
        try:
            settings = parse_settings(candidate)
        except ParameterError as error:
            return SetParametersResult(successful=False, reason=str(error))
        with self._settings_lock:
            old_window = self._settings.window
            self._values, self._settings = candidate, settings
        if settings.window != old_window:
            self.recorder.set_window(settings.window)
        self.recorder.set_bounds(settings.state_bound, settings.input_bound)
        return SetParametersResult(successful=True)

    @property
    def settings(self):
        """Return the validated settings in force."""
        with self._settings_lock:
            return self._settings

    # -- recording ------------------------------------------------------------------------

    def _on_state(self, message):
        # effort = the input the plant applied on the step that produced this state (the
        # dc_plant extension of the contract): the recorder's verdict on the pair before.
        outcome = self.recorder.add_state(stamp_ns(message.header), message.position,
                                          applied=message.effort)
        self._after(outcome)

    def _on_input(self, message):
        outcome = self.recorder.add_input(stamp_ns(message.header), message.effort)
        self._after(outcome)

    def _after(self, outcome):
        if outcome.kind in ('paired', 'pending'):
            # A state may record the pair before it (once the plant's verdict is in), so
            # check the count on both kinds.
            every = self._settings.persist_every
            samples = self.recorder.samples
            if every and samples - self._persisted_at >= every:
                self._persisted_at = samples
                self._persist_due.set()
        elif outcome.kind == 'refused':
            self.get_logger().warning('refused: %s' % outcome.reason, throttle_duration_sec=5.0)
        elif outcome.kind == 'dropped_late':
            self.get_logger().info('dropped: %s' % outcome.reason, throttle_duration_sec=5.0)

    # -- persistence ----------------------------------------------------------------------

    def persist(self):
        """Write ``output_dir/dataset.npz`` atomically from the recorder; return the path."""
        with self._persist_lock:
            save_dataset(self.dataset_path, **self.recorder.dataset_arrays())
        return self.dataset_path

    def _persist_loop(self):
        while not self._closing:
            if self._persist_due.wait(timeout=0.5) and not self._closing:
                self._persist_due.clear()
                try:
                    self.persist()
                except OSError as error:
                    self.get_logger().error('cannot persist %s: %s' % (self.dataset_path, error))

    # -- redesign -------------------------------------------------------------------------

    def _on_redesign(self, request, response):
        body = self.redesign(trigger='service')
        response.success = bool(body['published'])
        response.message = json.dumps(body)
        return response

    def _on_auto_tick(self):
        period = self.settings.auto_redesign_period_s
        if period > 0 and time.monotonic() - self._last_redesign_end >= period:
            self.redesign(trigger='timer')

    def _solve(self, snapshot, settings, pairs_under_gain=None):
        """Run the design in the worker process; return ``(result dict, K, has_gain)``."""
        fields = settings.config_fields
        try:
            future = self._pool.submit(solve_in_worker, snapshot.X, snapshot.U,
                                       settings.model_name, settings.model_params, fields,
                                       settings.accept_fields, pairs_under_gain,
                                       self.iteration)
            out = future.result()
            return out['result'], out['K'], out['has_gain']
        except BrokenProcessPool as error:
            reason = 'the solver process died (%s); a new one is started' % (error,)
            self._pool.shutdown(wait=False, cancel_futures=True)
            if not self._closing:
                self._start_pool()
        except Exception as error:  # noqa: B902 -- any failure in the worker is reported
            reason = 'the design raised %s: %s' % (type(error).__name__, error)
        return (failed_result(fields, 'solver_error', reason, len(snapshot.X)), None, False)

    def redesign(self, trigger='call'):
        """
        Design from the recorded pairs, save the results, publish a certified gain.

        Returns
        -------
        dict
            The ``design --json`` object plus ``iteration``, ``samples`` (pairs recorded in
            all), ``published`` and ``trigger``; it is also the service's response message.

        """
        with self._redesign_lock:
            self._redesign_running = True
            started = time.perf_counter()
            try:
                return self._redesign(trigger, started)
            finally:
                self._redesign_running = False
                self.last_redesign_s = time.perf_counter() - started
                self._last_redesign_end = time.monotonic()

    def _redesign(self, trigger, started):
        settings = self.settings
        self.iteration += 1
        self.redesigns += 1
        iteration = self.iteration
        snapshot = self.recorder.snapshot()
        samples = self.recorder.samples
        n = snapshot.X.shape[0]
        K, has_gain = None, False
        if n < settings.min_samples:
            result = failed_result(settings.config_fields, 'bad_input',
                                   'only %d recorded pairs; min_samples is %d'
                                   % (n, settings.min_samples), n)
        else:
            under_gain = None if self._published_at is None else \
                samples - self._published_at
            result, K, has_gain = self._solve(snapshot, settings, under_gain)
        publish = bool(has_gain and K is not None and np.shape(K) == (self.n_u, self.n_x)
                       and np.all(np.isfinite(K)))
        body = json_safe(dict(result, iteration=iteration, samples=samples,
                              published=publish, trigger=trigger))
        try:
            self.persist()
            save_json(os.path.join(self.output_dir, 'design_%04d.json' % iteration), body)
            save_json(os.path.join(self.output_dir, LATEST_FILE), body)
        except OSError as error:
            self.get_logger().error('cannot write the results of redesign %d to %s: %s'
                                    % (iteration, self.output_dir, error))
        if publish and not self._closing:
            self.gain_publisher.publish(gain_message(K))
            self.published_gains += 1
            self._published_at = self.recorder.samples
        self.last_result = body
        accept = body.get('accept')
        self.get_logger().info(
            'redesign %d (%s): samples %d (used %d), status %s, K %s, scope %s, %.0f ms%s%s'
            % (iteration, trigger, samples, n, body['status'],
               np.array2string(np.asarray(K), precision=4) if publish else 'none',
               body.get('certified_scope'), 1000 * (time.perf_counter() - started),
               '' if body.get('reason') is None else ', reason: %s' % body['reason'],
               ', acceptance test: %s' % accept['reason']
               if accept is not None and accept['accepted'] else ''))
        return body

    # -- diagnostics ----------------------------------------------------------------------

    def diagnostics_values(self):
        """Return the diagnostics key-value pairs as a dict of strings."""
        counts = self.recorder.counters()
        last = self.last_result or {}
        solve_s = last.get('total_time_s')
        return {
            'samples': str(counts['samples']),
            'unpaired': str(counts['unpaired']),
            'dropped_late': str(counts['dropped_late']),
            'last_status': str(last.get('status', 'none')),
            'last_solve_ms': '%.1f' % (1000 * solve_s) if solve_s is not None else 'nan',
            'last_certified_scope': str(last.get('certified_scope', 'none')),
            'refused_messages': str(counts['refused']),
            'redesigns': str(self.redesigns),
            'published_gains': str(self.published_gains),
            'kept_pairs': str(counts['kept']),
            'pending_states': str(counts['pending_states']),
            'pending_inputs': str(counts['pending_inputs']),
            'reordered_pairs': str(counts['reordered']),
            'last_redesign_ms': ('%.1f' % (1000 * self.last_redesign_s)
                                 if self.last_redesign_s is not None else 'nan'),
            'redesign_running': str(self._redesign_running).lower(),
            'output_dir': self.output_dir,
        }

    def publish_diagnostics(self):
        """Publish one DiagnosticArray with the status ``dc_designer``."""
        values = self.diagnostics_values()
        status = DiagnosticStatus(name=NODE_NAME, hardware_id='')
        last = self.last_result
        if last is not None and not last['published']:
            status.level = DiagnosticStatus.WARN
            status.message = 'last redesign published no gain: %s' % last['status']
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'recording; %s pairs' % values['samples']
        status.values = [KeyValue(key=key, value=value) for key, value in values.items()]
        array = DiagnosticArray(status=[status])
        array.header.stamp = self.get_clock().now().to_msg()
        self._diagnostics_publisher.publish(array)

    # -- shutdown -------------------------------------------------------------------------

    def destroy_node(self):
        """Persist the data set, stop the worker and the helper node, destroy the node."""
        if not self._closing:
            self._closing = True
            if self._persister is not None:
                self._persist_due.set()
                self._persister.join(timeout=5.0)
                try:
                    self.persist()
                except OSError as error:
                    self.get_logger().error('cannot persist %s at shutdown: %s'
                                            % (self.dataset_path, error))
            if self._pool is not None:
                processes = list((getattr(self._pool, '_processes', None) or {}).values())
                self._pool.shutdown(wait=False, cancel_futures=True)
                for process in processes:
                    process.join(timeout=2.0)
                    if process.is_alive():
                        # A solve still running would hold the shutdown; the process is ours.
                        process.terminate()
                        process.join(timeout=2.0)
            if self.service_node is not None:
                self.service_node.destroy_node()
        return super().destroy_node()


class NodeSpinner:
    """Spin each node with its own SingleThreadedExecutor in its own daemon thread."""

    def __init__(self, nodes, context=None):
        self._executors = []
        self._threads = []
        for node in nodes:
            executor = SingleThreadedExecutor(context=context or node.context)
            executor.add_node(node)
            thread = threading.Thread(target=self._spin, args=(executor,), daemon=True,
                                      name='spin_%s' % node.get_name())
            self._executors.append(executor)
            self._threads.append(thread)

    @staticmethod
    def _spin(executor):
        try:
            executor.spin()
        except ExternalShutdownException:
            pass

    def start(self):
        """Start the threads; return ``self``."""
        for thread in self._threads:
            thread.start()
        return self

    def stop(self, timeout_s=5.0):
        """Shut the executors down and join the threads (each bounded by ``timeout_s``)."""
        for executor in self._executors:
            # After SIGINT the context is already down and each executor returns by itself.
            # Shutting one down then triggers its guard condition while its thread may still
            # wait on it: the designer crashed there (SIGSEGV, faulthandler stack in
            # GuardCondition.trigger) in about 1 of 10 stops. So only a live context's
            # executors are shut down from here.
            if executor.context.ok():
                executor.shutdown(timeout_sec=timeout_s)
        for thread in self._threads:
            thread.join(timeout=timeout_s)


def main(args=None):
    """Run the designer: the recorder node on the main thread, the service node beside it."""
    # A crash in native code (rclpy, Fast DDS) prints every thread's Python stack to the log.
    faulthandler.enable()
    confine_to_localhost()
    # No rclpy signal handler: it shuts the context down from the signal, while the service
    # node's thread waits on it, and that wait crashed (SIGSEGV, faulthandler stack in
    # _wait_for_ready_callbacks) in about 1 of 3 SIGINT stops. A KeyboardInterrupt is no
    # better: raised inside rclpy's take it surfaces as a RuntimeError. So SIGINT and SIGTERM
    # only set an event; the main loop polls it (every SPIN_POLL_S) and the stop below is
    # orderly: the service executor is shut down while the context is live.
    stop_requested = threading.Event()

    def request_stop(signum, frame):
        stop_requested.set()

    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    node: Optional[DesignerNode] = None
    spinner = None
    code = 0
    try:
        node = DesignerNode()
        spinner = NodeSpinner([node.service_node]).start()
        spin(node, node.executor_kind, poll_s=SPIN_POLL_S, stop_event=stop_requested)
    except (ParameterError, DataFileError) as error:
        rclpy.logging.get_logger(NODE_NAME).fatal(str(error))
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if spinner is not None:
            spinner.stop(timeout_s=2.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    if code:
        sys.exit(code)


if __name__ == '__main__':
    main()
