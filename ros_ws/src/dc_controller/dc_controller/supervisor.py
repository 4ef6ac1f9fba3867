"""
The runtime supervisor: watch the loop after a gain switch and revert a gain that misbehaves.

After every gain switch (a gain from ``/dc/gain`` or a ``K`` set) the new gain is on
probation for ``steps`` states. At each state ``x_k``, before its input is computed, the
supervisor reverts to the last gain that held when

Sizes are in units of the bound: ``|x| = max_i |x_i|``, or, with per-state limits
``state_limits`` (a pole's angle), ``|x| = state_bound * phi(x)`` with ``phi`` the fraction
of the way to the stated failure set (:meth:`dc_common.failure.FailureSet.fraction`), so
that each state is kept within ``margin`` times its own limit as well.

1. **state**: ``|x_k| > margin * state_bound``. The revert is immediate: ``u_k``
   already comes from the restored gain. The trigger sits below the stated bound
   ``state_bound`` by the factor ``margin`` so that the one step that follows the crossing
   (under the restored gain) has room before ``state_bound``;
2. **prediction** (only with ``supervise_model``, the plant's noise-free step ``f``): the
   state the new gain would produce, ``x^_1 = f(x_k, pi_new(x_k))``, followed by
   ``horizon`` steps of the gain that held, ``x^_{j+1} = f(x^_j, pi_held(x^_j))``, reaches
   ``max_i |x^_j,i| > margin * state_bound`` (or a non-finite value), or (``horizon > 0``)
   the rollout's last state is larger (``max_i |.|``) than ``x_k``: the held gain would not
   bring the state back within the horizon. The revert is immediate as for the state rule,
   so ``u_k`` already comes from the restored gain. The policies are the noise-free
   ``pi(x) = K x + u_bar``, clipped to the actuator limits;
3. **cost**: the mean stage cost ``x' Q x + u' R u`` over the newest ``window`` steps under the
   new gain exceeds ``cost_ratio`` times its mean over the last ``window`` steps of the gain
   that held (only once both windows are full).

What the prediction guarantees (the proof is an induction on the states of the probation):
if the plant is exactly ``x_{k+1} = f(x_k, u_k)`` with the noise-free inputs (no disturbance,
``V = 0``) and the held gain's ``horizon``-step rollout from the state at the switch stays
within the trigger, then every state from the switch to ``horizon`` steps after a revert
stays within ``margin * state_bound``, and ``horizon`` steps after the revert the state is no
larger than one step before it: a kept step lands on the predicted state, whose rollout was
checked, and a revert follows a rollout that was checked one step earlier. After that the
held gain is on its own (the horizon must cover its transient). A disturbance or a model
error can take the state past the trigger; the gap ``(1 - margin) * state_bound`` is what
absorbs it, with no guarantee (measured on the paper's example: ``tools/supervisor_study.py``,
docs/results/robot.md). Without a model only the state rule guards the bound, and only while
one step grows ``|x|`` by less than ``1 / margin``.

A gain whose probation ends without a revert has held: it is the one a later revert restores.
The initial gain holds from the start. A revert makes the restored gain the one in force (a
new version, source ``supervisor``) and produces a :class:`SupervisorEvent` saying why.
"""

from collections import deque, namedtuple
from dataclasses import dataclass
import importlib

from dc_common.failure import check_state_limits, FailureSet
from dc_common.parameters import flag, floats, integer, number, ParameterError, text
from dc_common.validation import NamedValueError
import numpy as np

SUPERVISOR_PARAMETERS = (
    flag('supervise', False, 'watch the loop after each gain switch and revert a gain that '
         'misbehaves to the last one that held', read_only=True),
    number('supervise_state_bound', 100.0, 'stated bound on |x_i| the supervisor keeps the '
           'loop within', 'a positive finite number', read_only=True),
    floats('supervise_state_limits', 'stated per-state limits on |x_i|, n_x values (inf: '
           "none; empty: the supervise_model class's own state_limits, else none): the state "
           'rule and the prediction keep each state within margin times its limit too',
           read_only=True, finite=False),
    number('supervise_margin', 0.5, 'revert as soon as |x_i| exceeds this fraction of '
           'supervise_state_bound (or of its state limit)', 'a number in (0, 1]', high=1.0,
           read_only=True),
    number('supervise_cost_ratio', 3.0, 'revert when the mean stage cost over the window '
           'under the new gain exceeds this times that of the gain that held',
           'a number > 1', low=1.0, read_only=True),
    integer('supervise_window', 200, 'steps of the running-cost windows', minimum=1,
            read_only=True),
    integer('supervise_steps', 1000, 'steps of probation after a switch; a gain that lasts '
            'them has held', minimum=1, read_only=True),
    floats('supervise_Q', 'state weights of the stage cost, n_x values (diagonal; empty: '
           'ones)', read_only=True),
    floats('supervise_R', 'input weights of the stage cost, n_u values (diagonal; empty: '
           'ones)', read_only=True),
    text('supervise_model', '', "the plant's noise-free step f(x, u) for the prediction rule: "
         "'package.module:name' naming a callable f(x, u) -> next x, or a class built without "
         'arguments whose drift(x, u) is f (a dc_plant PlantModel); empty: no prediction',
         read_only=True),
    integer('supervise_horizon', 30, 'steps of the held gain the prediction rolls out after '
            "the new gain's next step", minimum=0, read_only=True),
)

SupervisorEvent = namedtuple('SupervisorEvent', ['kind', 'reason', 'stamp', 'steps',
                                                 'from_version', 'restored_version',
                                                 'restored_gain', 'max_abs_x', 'cost_ratio',
                                                 'restored_offset', 'predicted_max_abs_x'],
                             defaults=(None, None))
SupervisorEvent.__doc__ = """What the supervisor did: ``kind`` ``'revert'`` or ``'held'``.

``reason`` is a sentence; ``stamp`` the state's stamp (ns); ``steps`` the states seen since
the switch; ``from_version`` the gain judged; ``restored_version`` the version of the gain
restored (a revert; ``None`` for ``held``); ``restored_gain`` its ``(n_u, n_x)`` list;
``max_abs_x`` the largest ``|x_i|`` seen since the switch; ``cost_ratio`` the windows' ratio
when it was known, else ``None``; ``restored_offset`` the restored policy's ``u_bar`` list
(``None``: a linear policy); ``predicted_max_abs_x`` the largest ``|x^_j,i|`` of the
prediction at that state (``None``: no model; ``inf``: a non-finite prediction).
"""


@dataclass(frozen=True)
class SupervisorConfig:
    """
    Validated supervisor parameters (:func:`supervisor_config`).

    ``failure`` (built from ``state_bound`` and ``state_limits``) is the stated set, a
    :class:`dc_common.failure.FailureSet`: the bound the supervisor keeps the loop within.
    """

    enabled: bool
    state_bound: float
    margin: float
    cost_ratio: float
    window: int
    steps: int
    Q: np.ndarray
    R: np.ndarray
    model: object = None
    model_name: str = ''
    horizon: int = 30
    state_limits: np.ndarray = None

    @property
    def trigger(self):
        """Return ``margin * state_bound``: the size (:meth:`size`) that triggers a revert."""
        return self.margin * self.state_bound

    def __post_init__(self):
        """Build the stated set once: the state rule measures every state with it."""
        object.__setattr__(self, 'failure', FailureSet(
            self.state_bound, self.state_limits,
            None if self.state_limits is None else self.state_limits.size))

    def size(self, x):
        """
        Return the size of ``x`` in units of the bound: ``state_bound * phi(x)``.

        ``phi`` is :meth:`dc_common.failure.FailureSet.fraction` of the stated set, so the
        size is ``max_i |x_i|`` without limits, and with them the largest ``|x_i|`` scaled
        by ``state_bound / min(state_bound, limit_i)`` (``inf`` for a non-finite state).
        """
        if self.state_limits is None:
            size = float(np.max(np.abs(x)))
            return size if size == size else np.inf
        return self.state_bound * float(self.failure.fraction(x))

    def size_text(self):
        """Return what :meth:`size` measures, for the revert's reason."""
        return 'max |x_i|' if self.state_limits is None else \
            'max_i |x_i| x supervise_state_bound / min(supervise_state_bound, limit_i)'


def _weights(name, values, size):
    if values.size == 0:
        return np.ones(size)
    if values.size != size or np.any(values < 0):
        raise ParameterError(name, 'expected %d non-negative values (a diagonal) but found %s'
                             % (size, values.tolist()))
    return values.astype(float)


def supervisor_config(p, n_x, n_u):
    """
    Return the :class:`SupervisorConfig` of the checked values ``p`` (names as above).

    A non-empty ``supervise_model`` is imported here (:func:`load_step_model`), so a name
    that does not give a working ``f`` is refused at start-up, ``supervise`` on or off.
    """
    name = p['supervise_model']
    model = load_step_model(name, n_x, n_u) if name else None
    limits = p['supervise_state_limits']
    if np.size(limits) == 0:
        # A PlantModel class named as the model states its own limits (a MuJoCo model's).
        limits = getattr(getattr(model, '__self__', None), 'state_limits', None)
    try:
        limits = check_state_limits('supervise_state_limits', limits, n_x)
    except NamedValueError as error:
        raise ParameterError.of(error) from None
    return SupervisorConfig(enabled=p['supervise'], state_bound=p['supervise_state_bound'],
                            margin=p['supervise_margin'], cost_ratio=p['supervise_cost_ratio'],
                            window=p['supervise_window'], steps=p['supervise_steps'],
                            Q=_weights('supervise_Q', p['supervise_Q'], n_x),
                            R=_weights('supervise_R', p['supervise_R'], n_u),
                            model=model, model_name=name, horizon=p['supervise_horizon'],
                            state_limits=limits)


def load_step_model(name, n_x, n_u):
    """
    Import the step ``f(x, u)`` that ``name`` (``'package.module:attribute'``) names.

    The attribute is a callable ``f(x, u)`` returning the next state, or a class: it is built
    without arguments and its ``drift(x, u)`` is ``f`` (the interface of the plant's models,
    docs/plant_models.md, so the class given to the plant's ``model`` can be named here; this
    package never imports dc_plant itself). ``x`` and ``u`` are the deviations from the
    operating point, float arrays of ``n_x`` and ``n_u`` values.

    Raises
    ------
    ParameterError
        ``supervise_model`` malformed, not importable, no such attribute, or an ``f`` that
        does not map the zero state and input to ``n_x`` finite values.

    """
    module_name, _, attribute = name.partition(':')
    if not attribute or not all(part.isidentifier()
                                for part in module_name.split('.') + [attribute]):
        raise ParameterError('supervise_model', "expected 'package.module:name' but found %r"
                             % (name,))
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ParameterError('supervise_model', 'cannot import module %r (%s)'
                             % (module_name, error)) from None
    target = getattr(module, attribute, None)
    if target is None:
        raise ParameterError('supervise_model', 'module %r has no attribute %r'
                             % (module_name, attribute))
    if isinstance(target, type):
        try:
            target = target().drift
        except Exception as error:  # user code: any failure is a refused parameter
            raise ParameterError('supervise_model', 'cannot build %r without arguments and '
                                 'take its drift(x, u) (%s)' % (name, error)) from None
    if not callable(target):
        raise ParameterError('supervise_model', 'expected a callable f(x, u) or a class but '
                             'found %r' % (target,))
    try:
        probe = np.asarray(target(np.zeros(n_x), np.zeros(n_u)), dtype=float)
    except Exception as error:  # user code: any failure is a refused parameter
        raise ParameterError('supervise_model', '%r failed on the zero state and input (%s)'
                             % (name, error)) from None
    if probe.shape != (n_x,) or not np.all(np.isfinite(probe)):
        raise ParameterError('supervise_model', 'expected f(0, 0) to be %d finite values but '
                             'found %r' % (n_x, probe.tolist()))
    return target


class Supervisor:
    """
    The probation of each new gain (the rules in the module docstring); no rclpy.

    Parameters
    ----------
    config : SupervisorConfig
    gain : array_like
        The initial gain (it holds).
    version : int
        Its version.
    offset : array_like, optional
        Its policy's ``u_bar`` (``None``: linear).
    input_limits : tuple of ndarray, optional
        ``(low, high)`` of the input deviation ``u - u_eq`` (the actuator limits shifted by
        ``u_eq``): the prediction clips its inputs as the controller does. ``None``: none.

    Notes
    -----
    ``x`` and ``u`` given to :meth:`check` and :meth:`record` are the deviations from the
    operating point (the loop's regulation error and the input the gain adds).

    """

    def __init__(self, config, gain, version=0, offset=None, input_limits=None):
        self.config = config
        self.good = (np.array(gain, dtype=float), int(version), _offset(offset))
        self.input_limits = input_limits
        self._good_costs = deque(maxlen=config.window)
        self._costs = deque(maxlen=config.window)
        self.watching = None  # version on probation
        self._watched_policy = None  # (gain, offset) on probation, for the prediction
        self._steps = 0
        self._max_abs_x = 0.0
        self.reverts = 0
        self.last_event = None

    @property
    def state(self):
        """Return ``'off'``, ``'watching'`` (a gain on probation) or ``'holding'``."""
        if not self.config.enabled:
            return 'off'
        return 'watching' if self.watching is not None else 'holding'

    def on_switch(self, version, gain=None, offset=None):
        """
        Start the probation of the gain ``version`` that went in force (not by a revert).

        ``gain`` and ``offset`` (its ``u_bar``) are the policy the prediction steps with; the
        gain is required when a model is set.
        """
        if self.config.model is not None and gain is None:
            raise ValueError('gain: the prediction (supervise_model) needs the gain on '
                             'probation but found None')
        self._watched_policy = None if gain is None else (np.array(gain, dtype=float),
                                                          _offset(offset))
        if self.watching is None:
            # The costs so far ran under the gain that held: the reference of the probation.
            self._good_costs = deque(self._costs, maxlen=self.config.window)
        self._costs.clear()
        self.watching = int(version)
        self._steps = 0
        self._max_abs_x = 0.0

    def check(self, x, stamp):
        """
        Judge the state ``x`` (before its input); return a ``revert`` event or ``None``.

        A revert restores :attr:`good`: the caller makes it the gain in force and then calls
        :meth:`reverted` with its new version.
        """
        if not self.config.enabled or self.watching is None:
            return None
        self._steps += 1
        largest = self.config.size(x)
        self._max_abs_x = max(self._max_abs_x, largest)
        ratio = self._cost_ratio()
        reason = predicted = None
        if not largest <= self.config.trigger:
            reason = ('%s = %.6g exceeds %.6g (supervise_margin %g x supervise_state_'
                      'bound %g)' % (self.config.size_text(), largest, self.config.trigger,
                                     self.config.margin, self.config.state_bound))
        elif self.config.model is not None:
            reason, predicted = self._prediction_reason(x, largest)
        if reason is None and ratio is not None and ratio > self.config.cost_ratio:
            reason = ('mean stage cost over the last %d steps is %.4g times that of the gain '
                      'that held (supervise_cost_ratio %g)'
                      % (self.config.window, ratio, self.config.cost_ratio))
        if reason is None:
            return None
        offset = self.good[2]
        return SupervisorEvent('revert', reason, int(stamp), self._steps, self.watching,
                               None, self.good[0].tolist(), self._max_abs_x, ratio,
                               None if offset is None else offset.tolist(), predicted)

    def _policy_input(self, policy, x):
        """Return the noise-free input ``K x + u_bar`` of ``policy``, clipped to the limits."""
        gain, offset = policy
        u = gain @ x if offset is None else gain @ x + offset
        if self.input_limits is not None:
            u = np.clip(u, self.input_limits[0], self.input_limits[1])
        return u

    def prediction(self, x):
        r"""
        Return ``(largest, step, end, failure)`` of the prediction from the state ``x``.

        .. math::

            \hat x_1 = f(x, \pi_{new}(x)), \qquad
            \hat x_{j+1} = f(\hat x_j, \pi_{held}(\hat x_j)), \quad j = 1 \dots H,

        with ``H = horizon``; ``largest`` is ``max_j max_i |\hat x_{j,i}|`` (``inf`` for a
        non-finite state), ``step`` the ``j`` where it was reached and ``end`` the size
        ``max_i |\hat x_{H+1,i}|`` of the last state (``None`` when the rollout stopped at
        the first state beyond the trigger: the verdict is known). ``failure`` is the error
        the model raised, else ``None``.
        """
        model, trigger, size_of = self.config.model, self.config.trigger, self.config.size
        held = (self.good[0], self.good[2])
        policy, largest, worst_step, size = self._watched_policy, 0.0, 0, None
        state = np.asarray(x, dtype=float)
        try:
            for step in range(1, self.config.horizon + 2):
                state = np.asarray(model(state, self._policy_input(policy, state)),
                                   dtype=float).reshape(-1)
                # The rollout runs at every state of a probation, within the loop's
                # period (NaN fails the comparison).
                size = size_of(state)
                if not size <= trigger:
                    return (size if size == size else np.inf), step, None, None
                if size > largest:
                    largest, worst_step = size, step
                policy = held
        except Exception as error:  # user code: a failing model reverts, it does not crash
            return None, None, None, '%s: %s' % (type(error).__name__, error)
        return largest, worst_step, size, None

    def _prediction_reason(self, x, largest_now):
        """Return ``(reason or None, predicted largest)`` of the prediction rule at ``x``."""
        predicted, step, end, failure = self.prediction(x)
        config = self.config
        if failure is not None:
            return ('the prediction failed: supervise_model %r raised %s'
                    % (config.model_name, failure)), None
        if not predicted <= config.trigger:
            return ('predicted %s = %.6g exceeds %.6g (supervise_margin %g x '
                    'supervise_state_bound %g) %d step(s) ahead: one of the new gain, then '
                    'the gain that held' % (config.size_text(), predicted, config.trigger,
                                            config.margin, config.state_bound, step)), predicted
        if config.horizon > 0 and end > largest_now:
            # The held gain would not undo the new gain's step within the horizon: a revert
            # now is the last one after which the held rollout is known to come back.
            reason = ('predicted %s = %.6g after one step of the new gain and %d of the '
                      'gain that held, above %.6g now: the gain that held would not bring it '
                      'back within supervise_horizon')
            return reason % (config.size_text(), end, config.horizon, largest_now), predicted
        return None, predicted

    def _cost_ratio(self):
        window = self.config.window
        if len(self._costs) < window or len(self._good_costs) < window:
            return None
        reference = float(np.mean(self._good_costs))
        current = float(np.mean(self._costs))
        return np.inf if reference <= 0 and current > 0 else \
            (current / reference if reference > 0 else 1.0)

    def reverted(self, event, version):
        """Record a revert carried out (the restored gain is in force as ``version``)."""
        self.reverts += 1
        self.good = (self.good[0], int(version), self.good[2])
        self.watching = None
        self._costs = deque(self._good_costs, maxlen=self.config.window)
        self.last_event = event._replace(restored_version=int(version))
        return self.last_event

    def record(self, x, u, gain, version, stamp, offset=None):
        """
        Add the step ``(x, u)`` under ``gain`` of ``version``; return a ``held`` event or None.

        ``offset`` is the policy's ``u_bar`` (restored with the gain if it holds).

        Called after the input was computed (the stage cost of the step).
        """
        if not self.config.enabled:
            return None
        cost = float(np.dot(self.config.Q, np.square(x)) + np.dot(self.config.R, np.square(u)))
        self._costs.append(cost)
        if self.watching is None or self._steps < self.config.steps:
            return None
        self.good = (np.array(gain, dtype=float), int(version), _offset(offset))
        event = SupervisorEvent('held', 'version %d lasted %d steps of probation within the '
                                'limits' % (version, self._steps), int(stamp), self._steps,
                                self.watching, None, None, self._max_abs_x, self._cost_ratio())
        self.watching = None
        self.last_event = event
        return event


def _offset(offset):
    """Return an offset as a float array, or ``None`` for a linear policy (no or zero offset)."""
    if offset is None:
        return None
    offset = np.array(offset, dtype=float).reshape(-1)
    return offset if np.any(offset != 0.0) else None


def event_json(event):
    """Return a :class:`SupervisorEvent` as a JSON-ready dict."""
    out = event._asdict()
    for key in ('max_abs_x', 'cost_ratio', 'predicted_max_abs_x'):
        if out[key] is not None and not np.isfinite(out[key]):
            out[key] = None
    return out
