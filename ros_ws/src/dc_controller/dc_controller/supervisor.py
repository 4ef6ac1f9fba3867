"""
The runtime supervisor: watch the loop after a gain switch and revert a gain that misbehaves.

After every gain switch (a gain from ``/dc/gain`` or a ``K`` set) the new gain is on
probation for ``steps`` states. At each state ``x_k``, before its input is computed, the
supervisor reverts to the last gain that held when

1. **state**: ``max_i |x_k,i| > margin * state_bound``. The revert is immediate: ``u_k``
   already comes from the restored gain. The trigger sits below the stated bound
   ``state_bound`` by the factor ``margin`` so that the one step that follows the crossing
   (under the restored gain) has room before ``state_bound``;
2. **cost**: the mean stage cost ``x' Q x + u' R u`` over the newest ``window`` steps under the
   new gain exceeds ``cost_ratio`` times its mean over the last ``window`` steps of the gain
   that held (only once both windows are full).

A gain whose probation ends without a revert has held: it is the one a later revert restores.
The initial gain holds from the start. A revert makes the restored gain the one in force (a
new version, source ``supervisor``) and produces a :class:`SupervisorEvent` saying why.
"""

from collections import deque, namedtuple
from dataclasses import dataclass

from dc_common.parameters import flag, floats, integer, number, ParameterError
import numpy as np

SUPERVISOR_PARAMETERS = (
    flag('supervise', False, 'watch the loop after each gain switch and revert a gain that '
         'misbehaves to the last one that held', read_only=True),
    number('supervise_state_bound', 100.0, 'stated bound on |x_i| the supervisor keeps the '
           'loop within', 'a positive finite number', read_only=True),
    number('supervise_margin', 0.5, 'revert as soon as |x_i| exceeds this fraction of '
           'supervise_state_bound', 'a number in (0, 1]', high=1.0, read_only=True),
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
)

SupervisorEvent = namedtuple('SupervisorEvent', ['kind', 'reason', 'stamp', 'steps',
                                                 'from_version', 'restored_version',
                                                 'restored_gain', 'max_abs_x', 'cost_ratio',
                                                 'restored_offset'], defaults=(None,))
SupervisorEvent.__doc__ = """What the supervisor did: ``kind`` ``'revert'`` or ``'held'``.

``reason`` is a sentence; ``stamp`` the state's stamp (ns); ``steps`` the states seen since
the switch; ``from_version`` the gain judged; ``restored_version`` the version of the gain
restored (a revert; ``None`` for ``held``); ``restored_gain`` its ``(n_u, n_x)`` list;
``max_abs_x`` the largest ``|x_i|`` seen since the switch; ``cost_ratio`` the windows' ratio
when it was known, else ``None``; ``restored_offset`` the restored policy's ``u_bar`` list
(``None``: a linear policy).
"""


@dataclass(frozen=True)
class SupervisorConfig:
    """Validated supervisor parameters (:func:`supervisor_config`)."""

    enabled: bool
    state_bound: float
    margin: float
    cost_ratio: float
    window: int
    steps: int
    Q: np.ndarray
    R: np.ndarray

    @property
    def trigger(self):
        """Return ``margin * state_bound``: the ``|x_i|`` that triggers a revert."""
        return self.margin * self.state_bound


def _weights(name, values, size):
    if values.size == 0:
        return np.ones(size)
    if values.size != size or np.any(values < 0):
        raise ParameterError(name, 'expected %d non-negative values (a diagonal) but found %s'
                             % (size, values.tolist()))
    return values.astype(float)


def supervisor_config(p, n_x, n_u):
    """Return the :class:`SupervisorConfig` of the checked values ``p`` (names as above)."""
    return SupervisorConfig(enabled=p['supervise'], state_bound=p['supervise_state_bound'],
                            margin=p['supervise_margin'], cost_ratio=p['supervise_cost_ratio'],
                            window=p['supervise_window'], steps=p['supervise_steps'],
                            Q=_weights('supervise_Q', p['supervise_Q'], n_x),
                            R=_weights('supervise_R', p['supervise_R'], n_u))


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

    Notes
    -----
    ``x`` and ``u`` given to :meth:`check` and :meth:`record` are the deviations from the
    operating point (the loop's regulation error and the input the gain adds).

    """

    def __init__(self, config, gain, version=0, offset=None):
        self.config = config
        self.good = (np.array(gain, dtype=float), int(version), _offset(offset))
        self._good_costs = deque(maxlen=config.window)
        self._costs = deque(maxlen=config.window)
        self.watching = None  # version on probation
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

    def on_switch(self, version):
        """Start the probation of the gain ``version`` that went in force (not by a revert)."""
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
        largest = float(np.max(np.abs(x)))
        self._max_abs_x = max(self._max_abs_x, largest)
        ratio = self._cost_ratio()
        reason = None
        if not largest <= self.config.trigger:
            reason = ('max |x_i| = %.6g exceeds %.6g (supervise_margin %g x supervise_state_'
                      'bound %g)' % (largest, self.config.trigger, self.config.margin,
                                     self.config.state_bound))
        elif ratio is not None and ratio > self.config.cost_ratio:
            reason = ('mean stage cost over the last %d steps is %.4g times that of the gain '
                      'that held (supervise_cost_ratio %g)'
                      % (self.config.window, ratio, self.config.cost_ratio))
        if reason is None:
            return None
        offset = self.good[2]
        return SupervisorEvent('revert', reason, int(stamp), self._steps, self.watching,
                               None, self.good[0].tolist(), self._max_abs_x, ratio,
                               None if offset is None else offset.tolist())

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
    for key in ('max_abs_x', 'cost_ratio'):
        if out[key] is not None and not np.isfinite(out[key]):
            out[key] = None
    return out
