"""
The simulated plant as a step machine, and the checks of its start-up parameters (no rclpy).

:class:`PlantStepper` owns everything the plant node simulates: the model, the state
``x_k``, the step counter ``k``, the process noise ``w_k ~ N(0, W)``, the input held between
steps and the counters the node reports. The node only converts messages and calls
:meth:`PlantStepper.offer_input` and :meth:`PlantStepper.step`, so the same logic is tested
here without spinning.

Time stamps are exact: the stamp of step ``k`` is ``k * dt_ns`` nanoseconds with
``dt_ns = round(dt * 1e9)`` in integer arithmetic, so stamps never drift, never repeat (``k``
never restarts, not on :meth:`PlantStepper.reset` and not on a divergence reset) and
:meth:`PlantStepper.stamp_to_k` inverts them exactly.

A restart from ``x0`` (:meth:`PlantStepper.reset`, or a divergence with
``on_divergence='reset'``) leaves one step number unused, so two states with consecutive
stamps are always a real transition ``x_{k+1} = f(x_k, u_k) + w_k``: a recorder that pairs
``x_k`` with the state stamped ``k + 1`` never mistakes ``x0`` for a successor.

:func:`plant_config_from_parameters` checks the node's parameters once, naming the
parameter and the expectation in every error (:class:`ParameterError`).
"""

from dataclasses import dataclass
import math
import numbers

from dc_plant.models import make_model
from dc_plant.validation import as_vector, check_psd
import numpy as np

NS_PER_S = 1_000_000_000

MODES = ('lockstep', 'realtime')
DIVERGENCE_POLICIES = ('halt', 'reset')

# Reasons returned by PlantStepper.offer_input.
TAKEN = 'taken'
LATE = 'late'                  # for a step the plant has already left (not applied)
DUPLICATE = 'duplicate'        # a second input for the current step (the first one stays)
NOT_STEPPING = 'not_stepping'  # the plant has halted or reached max_steps
BAD_STAMP = 'bad_stamp'        # not a step stamp, or a step that has not been published yet
WRONG_SIZE = 'wrong_size'
NON_FINITE = 'non_finite'
TOO_LARGE = 'too_large'
# Reasons that count as refused inputs (never applied, a fault of the sender).
REFUSALS = (BAD_STAMP, WRONG_SIZE, NON_FINITE, TOO_LARGE)


class ParameterError(ValueError):
    """A plant parameter is invalid; ``parameter`` names it, the message says what is expected."""

    def __init__(self, parameter, message):
        super().__init__('%s: %s' % (parameter, message))
        self.parameter = parameter


def psd_sqrt(matrix):
    """
    Return ``S`` with ``S S' = matrix`` for a PSD, possibly singular, matrix.

    An eigen square root (not Cholesky, which fails on singular ``W``); ``None`` when the
    matrix is zero, so that a noise-free plant draws no random numbers at all.
    """
    matrix = np.asarray(matrix, dtype=float)
    if not np.any(matrix):
        return None
    vals, vecs = np.linalg.eigh(0.5 * (matrix + matrix.T))
    return vecs * np.sqrt(np.clip(vals, 0.0, None))


class PlantStepper:
    """
    One simulated plant: ``x_{k+1} = f(x_k, u_k) + w_k``, stepped on request.

    Parameters
    ----------
    model : dc_plant.models.PlantModel
        The dynamics (see :func:`dc_plant.models.make_model`).
    x0 : array_like, shape (n_x,), optional
        Initial state (default zero); :meth:`reset` and a divergence reset go back to it.
    W : array_like, shape (n_x, n_x), optional
        Process noise covariance, PSD and possibly singular (default ``model.W``).
    seed : int
        Seed of the noise generator ``np.random.default_rng(seed)``.
    dt : float
        Step length in seconds; it only sets the stamps.
    divergence_bound : float
        The state diverged when it is non-finite or ``|x|_inf >= divergence_bound``.
    on_divergence : {'halt', 'reset'}
        ``'halt'``: stop stepping for good (until :meth:`reset`); ``'reset'``: restart from
        ``x0`` (``k`` continues, one step number skipped) and go on stepping.
    input_bound : float
        Inputs with ``|u|_inf > input_bound`` are refused as absurd.
    max_steps : int
        Stop stepping once ``k`` reaches ``max_steps`` (0: never).

    Attributes
    ----------
    k : int
        Step of the current state ``x`` (0 for ``x0`` at start; never restarts, never
        repeats).
    x : ndarray, shape (n_x,)
        Current state ``x_k``.
    held_input : ndarray, shape (n_u,)
        Input applied when no fresh one arrived in time: the last applied input (zero at
        start and after a reset).
    late_inputs : int
        Steps that applied the held input because no input for that step had arrived.
    refused_inputs : int
        Inputs refused as malformed (wrong size, non-finite, ``|u|_inf > input_bound``, or a
        stamp that is not one of a published step); never applied.
    stale_inputs : int
        Well-formed inputs that arrived after the plant had left their step (not applied).
    diverged : bool
        The state diverged since the start or the last :meth:`reset` (stays true across an
        automatic divergence reset, so the fault stays visible).
    divergences : int
        Number of divergences over the whole run.
    diverged_at_step : int or None
        Step ``k`` of the first diverged state since the start or the last :meth:`reset`.
    halted : bool
        Stepping stopped because of a divergence with ``on_divergence='halt'``.
    max_abs_x : float
        ``max |x_j|_inf`` over every state reached since the start or the last
        :meth:`reset`, including a diverged one (``inf`` when it was non-finite); an automatic
        divergence reset does not clear it.
    last_used_held : bool
        The last :meth:`step` applied the held input.
    applied_input : ndarray, shape (n_u,), or None
        The input applied on the transition ``x_{k-1} -> x_k`` that produced the current
        state (the fresh ``u_{k-1}``, or the held input after a timeout), the very doubles
        that were offered; ``None`` when no transition led to the current state (``x0`` at
        start, after :meth:`reset` and after a divergence reset). The node publishes it
        with ``x_k`` so that a recorder can tell which input the plant really applied.

    """

    def __init__(self, model, x0=None, W=None, seed=0, dt=0.1, divergence_bound=100.0,
                 on_divergence='halt', input_bound=1e6, max_steps=0):
        self.model = model
        self.n_x, self.n_u = model.n_x, model.n_u
        self.x0 = np.zeros(self.n_x) if x0 is None else as_vector('x0', x0, self.n_x).copy()
        self.W = check_psd('W', model.W if W is None else W, self.n_x)
        self._noise_sqrt = psd_sqrt(self.W)
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.dt_ns = int(round(dt * NS_PER_S))
        if self.dt_ns < 1:
            raise ValueError('dt: expected at least 1 ns but found %r s' % (dt,))
        if on_divergence not in DIVERGENCE_POLICIES:
            raise ValueError('on_divergence: expected one of %s but found %r'
                             % (DIVERGENCE_POLICIES, on_divergence))
        self.divergence_bound = float(divergence_bound)
        self.on_divergence = on_divergence
        self.input_bound = float(input_bound)
        self.max_steps = int(max_steps)
        self.k = 0
        self.x = self.x0.copy()
        self.held_input = np.zeros(self.n_u)
        self._fresh_input = None
        self.late_inputs = 0
        self.refused_inputs = 0
        self.stale_inputs = 0
        self.divergences = 0
        self.diverged = False
        self.diverged_at_step = None
        self.halted = False
        self.last_used_held = False
        self.applied_input = None
        self.max_abs_x = self._abs_max(self.x)

    @classmethod
    def from_config(cls, config):
        """Build the stepper a validated :class:`PlantConfig` describes."""
        return cls(config.build_model(), x0=config.x0, W=config.W, seed=config.seed,
                   dt=config.dt, divergence_bound=config.divergence_bound,
                   on_divergence=config.on_divergence, input_bound=config.input_bound,
                   max_steps=config.max_steps)

    # -- stamps -------------------------------------------------------------------------

    def stamp(self, k=None):
        """Return the stamp ``(sec, nanosec)`` of step ``k`` (default: the current step)."""
        return divmod((self.k if k is None else k) * self.dt_ns, NS_PER_S)

    def stamp_to_k(self, sec, nanosec):
        """Return the step whose stamp is exactly ``(sec, nanosec)``, else ``None``."""
        if nanosec < 0 or nanosec >= NS_PER_S:
            return None
        k, rest = divmod(sec * NS_PER_S + nanosec, self.dt_ns)
        return k if rest == 0 and k >= 0 else None

    # -- stepping -----------------------------------------------------------------------

    @property
    def finished(self):
        """Tell whether ``max_steps`` is set and has been reached."""
        return 0 < self.max_steps <= self.k

    @property
    def stepping(self):
        """Tell whether the plant still steps (not halted, not finished)."""
        return not self.halted and not self.finished

    @property
    def has_fresh_input(self):
        """Tell whether an input for the current step was taken and waits to be applied."""
        return self._fresh_input is not None

    def check_input(self, u):
        """Return ``(u as float array or None, reason)``; the reason is ``TAKEN`` when good."""
        try:
            u = np.array(u, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return None, NON_FINITE
        if u.size != self.n_u:
            return None, WRONG_SIZE
        if not np.max(np.abs(u)) <= self.input_bound:  # one reduction; NaN fails it too
            return None, NON_FINITE if not np.all(np.isfinite(u)) else TOO_LARGE
        return u, TAKEN

    def offer_input(self, u, stamp_k):
        """
        Offer the input ``u`` answering the state of step ``stamp_k``.

        Only an input for the current step ``k`` is taken; it is applied by the next
        :meth:`step`. Malformed inputs (see :data:`REFUSALS`) are counted in
        ``refused_inputs``, inputs for an earlier step in ``stale_inputs``.

        Parameters
        ----------
        u : array_like, shape (n_u,)
            The input.
        stamp_k : int or None
            Step the input answers (:meth:`stamp_to_k` of its stamp; ``None``: not a step
            stamp).

        Returns
        -------
        taken : bool
        reason : str
            ``TAKEN``, ``LATE``, ``DUPLICATE``, ``NOT_STEPPING`` or one of :data:`REFUSALS`.

        """
        u, reason = self.check_input(u)
        if u is None:
            self.refused_inputs += 1
            return False, reason
        if stamp_k is None or stamp_k > self.k:
            self.refused_inputs += 1
            return False, BAD_STAMP
        if stamp_k < self.k:
            self.stale_inputs += 1
            return False, LATE
        if not self.stepping:
            return False, NOT_STEPPING
        if self._fresh_input is not None:
            return False, DUPLICATE
        self._fresh_input = u
        return True, TAKEN

    def step(self):
        """
        Advance one step with the fresh input of step ``k``, or the held one.

        Without a fresh input the held input is applied and ``late_inputs`` counted. A
        diverged next state (non-finite or ``|x|_inf >= divergence_bound``) is recorded;
        with ``on_divergence='halt'`` the plant stops there (the diverged state keeps its
        step number ``k`` but is not for publishing); with ``'reset'`` the diverged state's
        step number is skipped and the new state is ``x0`` at the step after it.

        Returns
        -------
        bool
            ``True`` when there is a new state ``x_k`` to publish; ``False`` when the plant
            does not step (halted, finished) or has just halted on a divergence.

        """
        if not self.stepping:
            return False
        if self._fresh_input is None:
            u = self.held_input
            self.late_inputs += 1
            self.last_used_held = True
        else:
            u = self._fresh_input
            self.held_input = u
            self._fresh_input = None
            self.last_used_held = False
        w = None
        if self._noise_sqrt is not None:
            w = self._noise_sqrt @ self.rng.standard_normal(self.n_x)
        with np.errstate(over='ignore', invalid='ignore'):
            x_next = self.model.step(self.x, u, w)
        self.k += 1
        size = self._abs_max(x_next)
        if size > self.max_abs_x:
            self.max_abs_x = size
        if size < self.divergence_bound:
            self.x = x_next
            self.applied_input = u
            return True
        self.divergences += 1
        if not self.diverged:
            self.diverged = True
            self.diverged_at_step = self.k
        if self.on_divergence == 'halt':
            self.x = x_next
            self.halted = True
            return False
        self.k += 1  # the diverged state's step number stays unused
        self._restart()
        return True

    def reset(self):
        """
        Restart from ``x0`` two steps on (``k`` continues; ``k + 1`` is skipped).

        Clears the divergence flag, the halt, ``max_abs_x`` and the held input (back to
        zero); the run-long counters stay. The new step number is ``k``.
        """
        self.k += 2
        self._restart()
        self.diverged = False
        self.diverged_at_step = None
        self.halted = False
        self.max_abs_x = self._abs_max(self.x)

    def _restart(self):
        self.x = self.x0.copy()
        self.held_input = np.zeros(self.n_u)
        self._fresh_input = None
        self.applied_input = None  # no transition led to x0

    @staticmethod
    def _abs_max(x):
        """Return ``|x|_inf`` with ``inf`` for any non-finite entry."""
        if not x.size:
            return 0.0
        size = float(np.max(np.abs(x)))
        return math.inf if math.isnan(size) else size


# -- start-up parameters ------------------------------------------------------------------

@dataclass
class PlantConfig:
    """Validated parameters of the plant node (see :func:`plant_config_from_parameters`)."""

    model: str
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

    def build_model(self):
        """Return the plant model these parameters name."""
        if self.model == 'linear':
            return make_model('linear', A=self.linear_A, B=self.linear_B, W=self.W)
        return make_model(self.model)


PARAMETER_DEFAULTS = {
    'model': 'paper_example',
    'linear.A': [],
    'linear.B': [],
    'x0': [],
    'W': [],
    'seed': 0,
    'dt': 0.1,
    'mode': 'lockstep',
    'rate_hz': 100.0,
    'input_timeout_s': 1.0,
    'divergence_bound': 100.0,
    'on_divergence': 'halt',
    'wait_for_designer': True,
    'input_bound': 1e6,
    'max_steps': 0,
}

PARAMETER_DESCRIPTIONS = {
    'model': "plant model: 'paper_example' or 'linear'",
    'linear.A': "model 'linear': A, n_x*n_x values row-major",
    'linear.B': "model 'linear': B, n_x*n_u values row-major",
    'x0': 'initial state, n_x values (empty: zeros)',
    'W': 'process noise covariance, n_x*n_x values row-major or n_x diagonal values '
         '(empty: the model default)',
    'seed': 'seed of the process noise generator (integer >= 0)',
    'dt': 'step length in seconds; only sets the stamps k*dt',
    'mode': "'lockstep' (step on each answer) or 'realtime' (step at rate_hz)",
    'rate_hz': 'realtime step rate in Hz (settable at run time)',
    'input_timeout_s': 'lockstep: apply the held input after this many seconds '
                       '(settable at run time)',
    'divergence_bound': 'the state diverged when |x|_inf reaches this bound',
    'on_divergence': "'halt' (stop stepping) or 'reset' (back to x0, k continues)",
    'wait_for_designer': 'wait for dc_designer to subscribe /dc/state before the first step',
    'input_bound': 'inputs with |u|_inf above this are refused',
    'max_steps': 'stop stepping once k reaches this (0: unlimited)',
}

# Parameters that may change while the node runs; all others are fixed at start-up.
RUNTIME_PARAMETERS = ('rate_hz', 'input_timeout_s')

MAX_RATE_HZ = 100_000.0


def _number(name, value, expectation, low=0.0, strict=True, high=math.inf):
    """Return ``value`` as a finite float in ``(low, high]`` (``[low, high]`` if not strict)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ParameterError(name, 'expected %s but found %r' % (expectation, value))
    value = float(value)
    if not math.isfinite(value) or value < low or (strict and value == low) or value > high:
        raise ParameterError(name, 'expected %s but found %r' % (expectation, value))
    return value


def _integer(name, value, expectation):
    """Return ``value`` as an int ``>= 0``."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < 0:
        raise ParameterError(name, 'expected %s but found %r' % (expectation, value))
    return int(value)


def _choice(name, value, choices):
    if not isinstance(value, str) or value not in choices:
        raise ParameterError(name, 'expected one of %s but found %r'
                             % (', '.join(repr(c) for c in choices), value))
    return value


def _floats(name, value):
    """Return a parameter array as a finite flat float array (empty stays empty)."""
    if isinstance(value, (str, bytes)) or not hasattr(value, '__len__'):
        raise ParameterError(name, 'expected an array of numbers but found %r' % (value,))
    if any(isinstance(v, (bool, str, bytes)) for v in value):
        raise ParameterError(name, 'expected an array of numbers but found %r' % (list(value),))
    try:
        return as_vector(name, list(value))
    except ValueError as error:
        raise ParameterError(name, str(error).split(': ', 1)[-1]) from None


def validate_runtime_parameter(name, value):
    """
    Return the checked value of a parameter that may be set at run time.

    Raises
    ------
    ParameterError
        ``name`` is fixed at start-up, or ``value`` is invalid.

    """
    if name == 'rate_hz':
        return _number(name, value, 'a rate in Hz in (0, %g]' % MAX_RATE_HZ, high=MAX_RATE_HZ)
    if name == 'input_timeout_s':
        return _number(name, value, 'a positive number of seconds')
    raise ParameterError(name, 'fixed at start-up (only %s may change at run time); restart '
                               'the node to change it' % ', '.join(RUNTIME_PARAMETERS))


def plant_config_from_parameters(values):
    """
    Check the plant node's parameters and return them as a :class:`PlantConfig`.

    Parameters
    ----------
    values : dict
        Parameter name to value, as ROS delivers them (arrays as lists; integers where a
        float is expected are accepted). Missing names take :data:`PARAMETER_DEFAULTS`.

    Raises
    ------
    ParameterError
        The first invalid parameter, with what was expected and what was found.

    """
    unknown = sorted(set(values) - set(PARAMETER_DEFAULTS))
    if unknown:
        raise ParameterError(unknown[0], 'unknown plant parameter (known: %s)'
                             % ', '.join(sorted(PARAMETER_DEFAULTS)))
    p = dict(PARAMETER_DEFAULTS, **values)
    model_name = _choice('model', p['model'], ('paper_example', 'linear'))
    A = _floats('linear.A', p['linear.A'])
    B = _floats('linear.B', p['linear.B'])
    if model_name == 'linear':
        n_x = int(round(math.sqrt(A.size)))
        if A.size == 0 or n_x * n_x != A.size:
            raise ParameterError('linear.A', 'expected n_x*n_x values (row-major, n_x >= 1) '
                                             'but found %d' % A.size)
        if B.size == 0 or B.size % n_x:
            raise ParameterError('linear.B', 'expected n_x*n_u values (row-major, n_x=%d, '
                                             'n_u >= 1) but found %d' % (n_x, B.size))
        A, B = A.reshape(n_x, n_x), B.reshape(n_x, -1)
        model = make_model('linear', A=A, B=B)
    else:
        for name, array in (('linear.A', A), ('linear.B', B)):
            if array.size:
                raise ParameterError(name, "only used with model 'linear'; expected it empty "
                                           'with model %r' % model_name)
        model = make_model(model_name)
    n_x = model.n_x
    x0 = _floats('x0', p['x0'])
    if x0.size == 0:
        x0 = np.zeros(n_x)
    elif x0.size != n_x:
        raise ParameterError('x0', 'expected %d values (n_x) but found %d' % (n_x, x0.size))
    W = _floats('W', p['W'])
    if W.size == 0:
        W = model.W.copy()
    elif W.size not in (n_x, n_x * n_x):
        raise ParameterError('W', 'expected %d values (n_x*n_x, row-major) or %d (diagonal) '
                                  'but found %d' % (n_x * n_x, n_x, W.size))
    try:
        W = check_psd('W', W, n_x)
    except ValueError as error:
        raise ParameterError('W', str(error).split(': ', 1)[-1]) from None
    seed = _integer('seed', p['seed'], 'an integer >= 0')
    dt = _number('dt', p['dt'], 'a positive step length in seconds (at least 1e-9)')
    if round(dt * NS_PER_S) < 1:
        raise ParameterError('dt', 'expected at least 1e-9 s but found %r' % dt)
    mode = _choice('mode', p['mode'], MODES)
    rate_hz = validate_runtime_parameter('rate_hz', p['rate_hz'])
    input_timeout_s = validate_runtime_parameter('input_timeout_s', p['input_timeout_s'])
    bound = _number('divergence_bound', p['divergence_bound'], 'a positive finite bound')
    if np.max(np.abs(x0)) >= bound:
        raise ParameterError('x0', 'expected |x0|_inf below divergence_bound=%g but found %g'
                             % (bound, np.max(np.abs(x0))))
    on_divergence = _choice('on_divergence', p['on_divergence'], DIVERGENCE_POLICIES)
    if not isinstance(p['wait_for_designer'], bool):
        raise ParameterError('wait_for_designer', 'expected true or false but found %r'
                             % (p['wait_for_designer'],))
    input_bound = _number('input_bound', p['input_bound'], 'a positive finite bound')
    max_steps = _integer('max_steps', p['max_steps'], 'an integer >= 0 (0: unlimited)')
    return PlantConfig(model=model_name, linear_A=A, linear_B=B, x0=x0, W=W, seed=seed, dt=dt,
                       mode=mode, rate_hz=rate_hz, input_timeout_s=input_timeout_s,
                       divergence_bound=bound, on_divergence=on_divergence,
                       wait_for_designer=p['wait_for_designer'], input_bound=input_bound,
                       max_steps=max_steps)
