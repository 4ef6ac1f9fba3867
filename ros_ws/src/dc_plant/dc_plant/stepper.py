"""
The simulated plant as a step machine (no rclpy).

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

The node's parameters are checked in :mod:`dc_plant.config`.
"""

import math

from dc_common.failure import FailureSet
from dc_common.validation import as_vector, check_psd, input_limits, psd_factor
from dc_plant.config import DIVERGENCE_POLICIES, NS_PER_S
import numpy as np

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


class PlantStepper:
    """
    One simulated plant: ``x_{k+1} = f(x_k, u_k) + w_k``, stepped on request.

    Parameters
    ----------
    model : dc_plant.model.models.PlantModel
        The dynamics (see :func:`dc_plant.model.models.make_model`).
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
    state_limits : array_like, shape (n_x,), optional
        Per-state limits (``inf``: none): a state with ``|x_i| > state_limits[i]`` has
        failed too, handled as a divergence (:class:`dc_common.failure.FailureSet`;
        :attr:`failure_reason` says which). Default none.
    on_divergence : {'halt', 'reset'}
        ``'halt'``: stop stepping for good (until :meth:`reset`); ``'reset'``: restart from
        ``x0`` (``k`` continues, one step number skipped) and go on stepping.
    input_bound : float
        Inputs with ``|u|_inf > input_bound`` are refused as absurd.
    max_steps : int
        Stop stepping once ``k`` reaches ``max_steps`` (0: never).
    x_eq, u_eq : array_like, optional
        The operating point (default zeros): the model's state ``xi = x`` is the deviation
        from ``x_eq`` and its input ``u - u_eq``; :attr:`published_state` is ``x_eq + xi``.
        ``x0``, ``divergence_bound`` and ``max_abs_x`` are about ``xi``; inputs, limits
        and ``applied_input`` about ``u``.

    Attributes
    ----------
    k : int
        Step of the current state ``x`` (0 for ``x0`` at start; never restarts, never
        repeats).
    x : ndarray, shape (n_x,)
        Current state ``x_k``.
    held_input : ndarray, shape (n_u,)
        Input applied when no fresh one arrived in time: the last applied input (``u_eq``
        at start and after a reset).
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
                 on_divergence='halt', input_bound=1e6, max_steps=0, u_min=(), u_max=(),
                 x_eq=None, u_eq=None, state_limits=None):
        self.model = model
        self.n_x, self.n_u = model.n_x, model.n_u
        self.x_eq = np.zeros(self.n_x) if x_eq is None else as_vector('x_eq', x_eq, self.n_x)
        self.u_eq = np.zeros(self.n_u) if u_eq is None else as_vector('u_eq', u_eq, self.n_u)
        # Actuator limits: the plant applies clip(u, u_min, u_max) (and reports it applied).
        self.limits = input_limits(u_min, u_max, self.n_u)
        self.saturated_steps = 0
        self.x0 = np.zeros(self.n_x) if x0 is None else as_vector('x0', x0, self.n_x).copy()
        self.W = check_psd('W', model.W if W is None else W, self.n_x)
        # No factor for W = 0: a noise-free plant draws no random numbers at all.
        self._noise_sqrt = psd_factor(self.W) if np.any(self.W) else None
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        self.dt_ns = int(round(dt * NS_PER_S))
        if self.dt_ns < 1:
            raise ValueError('dt: expected at least 1 ns but found %r s' % (dt,))
        if on_divergence not in DIVERGENCE_POLICIES:
            raise ValueError('on_divergence: expected one of %s but found %r'
                             % (DIVERGENCE_POLICIES, on_divergence))
        self.divergence_bound = float(divergence_bound)
        self.failure = FailureSet(self.divergence_bound, state_limits, self.n_x)
        self.failure_reason = None  # why the last failed state failed
        self.on_divergence = on_divergence
        self.input_bound = float(input_bound)
        self.max_steps = int(max_steps)
        self.k = 0
        self.x = self.x0.copy()
        self.held_input = self.u_eq.copy()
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
        """Build the stepper a validated :class:`dc_plant.config.PlantConfig` describes."""
        return cls(config.build_model(), x0=config.x0, W=config.W, seed=config.seed,
                   dt=config.dt, divergence_bound=config.divergence_bound,
                   on_divergence=config.on_divergence, input_bound=config.input_bound,
                   max_steps=config.max_steps, u_min=config.u_min, u_max=config.u_max,
                   x_eq=config.x_eq, u_eq=config.u_eq, state_limits=config.state_limits)

    @property
    def published_state(self):
        """Return the state the plant publishes: ``x_eq + xi``."""
        return self.x_eq + self.x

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

    def check_max_steps(self, max_steps):
        """
        Return why ``max_steps`` cannot be set now, or ``None`` if it can.

        A new ``max_steps`` may not lie in the past (``0 < max_steps < k``), and once the
        plant has finished it stays finished: its last state was published and answered,
        so stepping on would need a restart.
        """
        if self.finished:
            return ('the plant finished at step %d (max_steps=%d); restart it to step on'
                    % (self.k, self.max_steps))
        if 0 < max_steps < self.k:
            return ('expected 0 or a step not yet passed (>= %d) but found %d'
                    % (self.k, max_steps))
        return None

    def set_max_steps(self, max_steps):
        """Stop stepping at ``k = max_steps`` from now on (0: never); see check_max_steps."""
        reason = self.check_max_steps(int(max_steps))
        if reason is not None:
            raise ValueError('max_steps: %s' % reason)
        self.max_steps = int(max_steps)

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

    def take_command(self, u):
        """
        Take a robot's command ``u`` (no stamp): applied by the next :meth:`step`.

        The ``ros2_control`` interface's input (:mod:`dc_plant.robot`): a newer command
        before that step replaces it, as a command interface holds the newest. Malformed
        ones are counted in ``refused_inputs``. Returns ``(taken, reason)`` as
        :meth:`offer_input`.
        """
        u, reason = self.check_input(u)
        if u is None:
            self.refused_inputs += 1
            return False, reason
        if not self.stepping:
            return False, NOT_STEPPING
        self._fresh_input = u
        return True, TAKEN

    def step(self):
        """
        Advance one step with the fresh input of step ``k``, or the held one.

        Without a fresh input the held input is applied and ``late_inputs`` counted. A
        failed next state (non-finite, ``|x|_inf >= divergence_bound`` or past a state
        limit: a divergence) is recorded;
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
            self._fresh_input = None
            self.last_used_held = False
            saturated = np.clip(u, self.limits[0], self.limits[1])
            if not np.array_equal(saturated, u):
                self.saturated_steps += 1
                u = saturated
            self.held_input = u
        w = None
        if self._noise_sqrt is not None:
            w = self._noise_sqrt @ self.rng.standard_normal(self.n_x)
        with np.errstate(over='ignore', invalid='ignore'):
            x_next = self.model.step(self.x, u - self.u_eq, w)
        self.k += 1
        size = self._abs_max(x_next)
        if size > self.max_abs_x:
            self.max_abs_x = size
        reason = self.failure.reason(x_next)
        if reason is None:
            self.x = x_next
            self.applied_input = u
            return True
        self.failure_reason = reason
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
        ``u_eq``); the run-long counters stay. The new step number is ``k``.
        """
        self.k += 2
        self._restart()
        self.diverged = False
        self.diverged_at_step = None
        self.halted = False
        self.max_abs_x = self._abs_max(self.x)

    def _restart(self):
        self.x = self.x0.copy()
        self.held_input = self.u_eq.copy()
        self._fresh_input = None
        self.applied_input = None  # no transition led to x0

    @staticmethod
    def _abs_max(x):
        """Return ``|x|_inf`` with ``inf`` for any non-finite entry."""
        if not x.size:
            return 0.0
        size = float(np.max(np.abs(x)))
        return math.inf if math.isnan(size) else size
