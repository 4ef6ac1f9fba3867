"""
Pair the plant's states with the controller's inputs by exact stamp (no rclpy).

The plant publishes ``x_k`` stamped ``k * dt`` (integer nanoseconds here) and the controller
answers with ``u_k`` carrying the same stamp. :class:`PairRecorder` turns the two streams into
the data set ``(X, U, X_next, stamps)`` the designer works on, and accounts for every message.

The two topics come from different writers, so nothing orders ``u_k`` against ``x_{k+1}``
at the designer: even in a lockstep run without a late input at the plant, ``x_{k+1}`` can
overtake ``u_k`` (about once in a hundred steps). Whether ``u_k`` was in time can therefore
not be read off the arrival order; it is read off the plant instead. By the contract
(``docs/interfaces.md``) the ``effort`` of the state ``x_{k+1}`` is the input ``e_k`` the
plant applied on the step ``k -> k+1`` (the fresh ``u_k``, or the input it held after a
timeout); the state of step 0 and the first state after a reset carry an empty ``effort``.
Pass it as ``add_state(stamp, x, applied=effort)``. Buckets:

* **paired** -- ``x_k`` and ``u_k`` both arrived, in either order, and the plant applied
  ``u_k``: the pair is recorded (``samples``). When the plant reports applied inputs, the
  pair is recorded once the verdict is known: when ``x_{k+1}`` brings ``e_k`` equal to
  ``u_k`` (exact float equality; the plant applies the very doubles it received -- equal
  values also mean the transition really happened with ``u_k``'s value), whether ``u_k``
  came before ``x_{k+1}`` or after it (within ``late_horizon`` steps: the designer's input
  queue can lag its state queue by many steps under load).
* **dropped_late** -- an input the plant did not apply: ``u_k`` differs from ``e_k`` (the
  plant held its previous input), or ``u_k`` arrived more than ``late_horizon`` steps after
  ``x_{k+1}`` brought ``e_k``, or, without ``e_k``, after any state with a later stamp
  (the arrival rule: the plant only publishes ``x_{k+1}`` once it has stepped). It is counted
  and discarded, and its state ``x_k`` is counted unpaired: a guessed pair is never
  recorded.
* **unpaired** -- a state whose pair was not recorded (its input is late, lost, or was
  not applied), an input whose state was never seen once a later state arrives, and the
  oldest pending entry when a pending table overflows (bounded by ``max_pending``).
* **refused** -- malformed messages: wrong size, NaN/Inf values (also in ``applied``),
  absurd magnitudes (beyond ``state_bound`` / ``input_bound``), or a stamp seen before
  (duplicate). They change nothing else.
* **pending** -- not decided yet: a state or input waiting for its partner, or a matched
  pair waiting for the plant's ``e_k``.

A state ``x_k`` whose ``e_k`` is known stays pending until its input arrives, or is judged
unpaired ``late_horizon`` steps later. Without effort information (a plant that does not
report applied inputs, a gap in the stamps, the first state of a plant, a restart) the
arrival rule holds: a pair counts if both messages arrived before any later state. The
recorder learns from the states whether the plant reports applied inputs; until it knows
(the very first pair), a pair is recorded at once and withdrawn again (dropped_late +
unpaired) if the following state shows that the plant applied another input.

Every accepted message ends in exactly one bucket, so at any time (for a recorder that
restored nothing; see :meth:`PairRecorder.counters`)::

    states accepted = samples + unpaired_states + pending_states
    inputs accepted = samples + unpaired_inputs + dropped_late + pending_inputs

``X_next`` of the pair at stamp ``k`` is the next state if it arrives directly after ``x_k``
with a stamp gap within ``step_tolerance`` (relative, default 0.1: a robot's clock jitters)
of the nominal step; otherwise (a state was lost, a real gap, the designer restarted, the
plant restarted) it stays NaN. The nominal step is given (``step_ns``), or inferred as the
median of the newest :data:`STEP_GAPS_KEPT` gaps between consecutive state stamps. How a
reset is known: a plant ``~/reset`` skips one step number (dc_plant does: a gap of two steps,
outside any tolerance below 1), and the first state after it carries an empty ``effort``;
a plant that reports applied inputs and then sends a state without one has reset, so no
``X_next`` spans it either. A state stamp that goes backwards is taken as a restarted plant
(a new stamp epoch): pending messages are flushed (matched pairs by the arrival rule) and
the chain of ``X_next`` is broken there.

``window > 0`` keeps only the newest ``window`` pairs (for design and on disk); the counters
count everything. All methods are thread-safe (one lock), so one thread can record while
another takes :meth:`PairRecorder.snapshot`.
"""

from collections import deque, namedtuple, OrderedDict
import threading

from dc_common.validation import check_bound
from dc_designer.recording.datafiles import DataFileError, load_dataset
import numpy as np

# Gaps whose median is the inferred nominal step (robust to jitter, resets and gaps).
STEP_GAPS_KEPT = 101
STEP_MEDIAN_EVERY = 16
DEFAULT_STEP_TOLERANCE = 0.1

Outcome = namedtuple('Outcome', ['kind', 'reason'])
Outcome.__doc__ = """What became of one message.

``kind`` is ``'paired'``, ``'pending'``, ``'dropped_late'`` or ``'refused'``; ``reason`` is
a sentence for ``'dropped_late'`` and ``'refused'``, else ``None``. A state's outcome
describes the state itself; a pair it settles on the way (recorded or dropped) shows in the
counters.
"""

Snapshot = namedtuple('Snapshot', ['X', 'U', 'X_next', 'stamps'])
Snapshot.__doc__ = """Copies of the recorded pairs at one instant.

``X (N, n_x)``, ``U (N, n_u)``, ``X_next (N, n_x)`` (NaN rows where the successor is not
known) and ``stamps (N,)`` int64 nanoseconds, oldest first.
"""

COUNTER_NAMES = ('samples', 'unpaired', 'dropped_late', 'refused')
REFUSAL_CATEGORIES = ('bad_stamp', 'not_numbers', 'wrong_size', 'empty', 'non_finite',
                      'out_of_bounds', 'duplicate')


class Refusal(str):
    """The sentence of a refused message, with its ``category`` (:data:`REFUSAL_CATEGORIES`)."""

    def __new__(cls, text, category):
        refusal = super().__new__(cls, text)
        refusal.category = category
        return refusal


DEFAULT_BOUND = 1e6


class _Rows:
    """Growable float rows with an optional window (amortised O(1) append, cheap copies)."""

    def __init__(self, width, dtype=float, window=0):
        self._dtype = dtype
        self._data = None if width is None else \
            np.empty((64, width) if width else (64,), dtype=dtype)
        self._start = 0
        self._stop = 0
        # Rows appended so far (less the removed ones): row ``i`` is the i-th appended row.
        self.appended = 0
        self.window = window

    def set_width(self, width):
        """Allocate rows of ``width`` (a recorder that takes its sizes from the data)."""
        if self._data is None:
            self._data = np.empty((64, width), dtype=self._dtype)

    def __len__(self):
        length = self._stop - self._start
        return min(length, self.window) if self.window > 0 else length

    def append(self, row):
        if self._stop == self._data.shape[0]:
            self._compact(grow=True)
        self._data[self._stop] = row
        self._stop += 1
        self.appended += 1
        if self.window > 0 and self._stop - self._start > 2 * self.window:
            self._start = self._stop - self.window

    def _compact(self, grow):
        """Move the kept rows to the front, doubling the capacity when still full."""
        kept = self.view()
        capacity = self._data.shape[0]
        if grow and len(kept) * 2 > capacity:
            capacity *= 2
        data = np.empty((capacity,) + self._data.shape[1:], dtype=self._data.dtype)
        data[:len(kept)] = kept
        self._data, self._start, self._stop = data, 0, len(kept)

    def view(self):
        """Return the kept rows (a view; copy before handing it out)."""
        if self._data is None:
            return np.empty((0, 0), dtype=self._dtype)
        return self._data[self._stop - len(self):self._stop]

    def _position(self, index):
        """Return where row ``index`` (its append number) is held, or None if not kept."""
        position = self._stop - (self.appended - index)
        return position if self._stop - len(self) <= position < self._stop else None

    def get_at(self, index):
        position = self._position(index)
        return None if position is None else self._data[position]

    def set_at(self, index, row):
        position = self._position(index)
        if position is not None:
            self._data[position] = row

    def remove_at(self, index):
        """Remove row ``index``; the rows appended after it move up by one."""
        position = self._position(index)
        if position is None:
            return
        self._data[position:self._stop - 1] = self._data[position + 1:self._stop].copy()
        self._stop -= 1
        self.appended -= 1
        self._start = min(self._start, self._stop)

    def set_window(self, window):
        self.window = window
        self._compact(grow=False)


class PairRecorder:
    """
    Record ``(x_k, u_k)`` pairs matched by exact stamp, with full accounting.

    Parameters
    ----------
    n_x, n_u : int or None
        State and input sizes; messages of other sizes are refused. ``None``: the first
        accepted message of the kind fixes it (a designer that knows no model).
    window : int
        Keep only the newest ``window`` pairs (``0`` keeps all).
    max_pending : int
        Bound of each table of unmatched states and inputs; overflow evicts the oldest
        entry and counts it as unpaired.
    step_ns : int, optional
        Stamp difference of consecutive plant steps; inferred from the states when omitted.
    step_tolerance : float
        A state follows the previous one (a transition, ``X_next``) when their stamp gap is
        within ``step_tolerance * step`` of the step; in ``[0, 0.5)``.
    late_horizon : int
        How many steps a state whose applied input the plant reported waits for that input
        to arrive (the designer's input queue can lag its state queue under load). The
        node sets it to its readers' keep-last depth: an input lagging more is lost anyway.
    state_bound, input_bound : float
        Largest credible ``|x_i|`` and ``|u_i|`` (default 1e6, the bounds of the controller
        and the plant); a message beyond its bound is refused as absurd (a broken sender,
        or a solver's garbage), so that it never enters the data a design works on.

    """

    def __init__(self, n_x, n_u, window=0, max_pending=10000, step_ns=None, late_horizon=1000,
                 state_bound=DEFAULT_BOUND, input_bound=DEFAULT_BOUND,
                 step_tolerance=DEFAULT_STEP_TOLERANCE):
        for size in (n_x, n_u):
            if size is not None and int(size) < 1:
                raise ValueError('n_x, n_u: expected positive sizes or None but found %r, %r'
                                 % (n_x, n_u))
        self.n_x = None if n_x is None else int(n_x)
        self.n_u = None if n_u is None else int(n_u)
        self._window = self._check_window(window)
        if int(max_pending) < 1:
            raise ValueError('max_pending: expected an integer >= 1 but found %r'
                             % (max_pending,))
        self.max_pending = int(max_pending)
        if int(late_horizon) < 1:
            raise ValueError('late_horizon: expected an integer >= 1 but found %r'
                             % (late_horizon,))
        self.late_horizon = int(late_horizon)
        if step_ns is not None and int(step_ns) <= 0:
            raise ValueError('step_ns: expected a positive integer but found %r' % (step_ns,))
        self.set_bounds(state_bound, input_bound)
        if isinstance(step_tolerance, bool) or not 0 <= float(step_tolerance) < 0.5:
            raise ValueError('step_tolerance: expected a number in [0, 0.5) but found %r'
                             % (step_tolerance,))
        self.step_tolerance = float(step_tolerance)
        self._gaps = deque(maxlen=STEP_GAPS_KEPT)
        self._gap_count = 0
        self._step_fixed = step_ns is not None
        self._step_ns = None if step_ns is None else int(step_ns)
        self._lock = threading.Lock()
        self._X = _Rows(self.n_x, window=self._window)
        self._U = _Rows(self.n_u, window=self._window)
        self._X_next = _Rows(self.n_x, window=self._window)
        self._stamps = _Rows(0, dtype=np.int64, window=self._window)
        self._pending_states = OrderedDict()
        self._pending_inputs = OrderedDict()
        # Matched pairs waiting for the applied input the next state brings.
        self._matched = OrderedDict()
        # Pending state stamp k -> (e_k, x_{k+1}): the plant's verdict, waiting for u_k.
        self._applied = {}
        # Whether the plant reports applied inputs (learned from the states).
        self._expect_applied = False
        # (stamp, row) of a pair recorded before that was known, to check it afterwards.
        self._unconfirmed = None
        # (stamp, row) of the pair of the newest state: the next state is its X_next.
        self._successor_row = None
        self._newest_state_stamp = None
        self._last_pair_stamp = None
        # Stamps of the first and the newest pair recorded here (restored pairs aside).
        self._recorded_range = (None, None)
        self._counts = dict.fromkeys(COUNTER_NAMES, 0)
        self._counts.update(unpaired_states=0, unpaired_inputs=0, restored=0, epochs=0,
                            reordered=0)
        self.last_refusal = None

    @staticmethod
    def _check_window(window):
        if int(window) != window or window < 0:
            raise ValueError('window: expected an integer >= 0 (0 = unlimited) but found %r'
                             % (window,))
        return int(window)

    # -- counters -------------------------------------------------------------------------

    def set_bounds(self, state_bound, input_bound):
        """Set the largest credible ``|x_i|`` and ``|u_i|`` (see the class parameters)."""
        bounds = (check_bound('state_bound', state_bound),
                  check_bound('input_bound', input_bound))
        self.state_bound, self.input_bound = bounds

    @property
    def samples(self):
        """Pairs recorded since start-up, plus the pairs restored from disk."""
        with self._lock:
            return self._counts['samples'] + self._counts['restored']

    @property
    def window(self):
        """Return the number of newest pairs kept (``0`` = all)."""
        return self._window

    def counters(self):
        """
        Return a dict of all counters, the pending sizes and the kept pair count.

        Keys: ``samples`` (recorded + restored), ``recorded`` (pairs made here),
        ``restored``, ``kept`` (pairs in the window), ``unpaired`` (``unpaired_states +
        unpaired_inputs``), ``dropped_late``, ``refused``, ``pending_states``,
        ``pending_inputs`` (both include ``pending_pairs``, matched pairs waiting for the
        plant's applied input), ``epochs`` (backward stamp jumps seen), ``reordered``
        (pairs whose input came after the next state and were recorded on the plant's
        word) and ``step_ns``.
        """
        with self._lock:
            counts = dict(self._counts)
            counts['recorded'] = counts['samples']
            counts['samples'] += counts['restored']
            counts['kept'] = len(self._stamps)
            counts['pending_states'] = len(self._pending_states) + len(self._matched)
            counts['pending_inputs'] = len(self._pending_inputs) + len(self._matched)
            counts['pending_pairs'] = len(self._matched)
            counts['step_ns'] = self._step_ns
            return counts

    # -- recording ------------------------------------------------------------------------

    def _refuse(self, reason):
        self._counts['refused'] += 1
        self.last_refusal = reason
        return Outcome('refused', reason)

    def _check(self, what, stamp_ns, values, dimension, bound):
        """Return ``(stamp, vector, None)`` or ``(None, None, reason)``."""
        try:
            stamp = int(stamp_ns)
        except (TypeError, ValueError):
            return None, None, Refusal('%s: expected an integer stamp in ns but found %r'
                                       % (what, stamp_ns), 'bad_stamp')
        try:
            vector = np.array(values, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            return None, None, Refusal('%s at stamp %d: expected numbers' % (what, stamp),
                                       'not_numbers')
        size = getattr(self, dimension)
        if size is not None and vector.size != size:
            return None, None, Refusal('%s at stamp %d: expected %d values but found %d'
                                       % (what, stamp, size, vector.size), 'wrong_size')
        if vector.size == 0:
            return None, None, Refusal('%s at stamp %d: expected at least 1 value but found 0'
                                       % (what, stamp), 'empty')
        largest = np.max(np.abs(vector))
        if not largest <= bound:  # one reduction on the hot path; NaN fails it too
            if not np.all(np.isfinite(vector)):
                return None, None, Refusal('%s at stamp %d: expected finite values but found '
                                           'NaN or Inf' % (what, stamp), 'non_finite')
            return None, None, Refusal('%s at stamp %d: max |value| = %.6g exceeds the bound '
                                       '%.6g' % (what, stamp, largest, bound), 'out_of_bounds')
        if size is None:  # sizes from the data: the first sound message fixes them
            self._fix_size(dimension, vector.size)
        return stamp, vector, None

    def _fix_size(self, dimension, size):
        """Fix ``n_x`` or ``n_u`` (taken from the data): allocate the rows of that width."""
        setattr(self, dimension, int(size))
        for rows in ((self._X, self._X_next) if dimension == 'n_x' else (self._U,)):
            rows.set_width(int(size))
        return int(size)

    def _check_applied(self, stamp, applied):
        """Return ``(vector or None, None)`` or ``(None, reason)`` for a state's ``effort``."""
        if applied is None or len(applied) == 0:
            return None, None
        _, vector, reason = self._check('state', stamp, applied, 'n_u', self.input_bound)
        if reason is not None:
            return None, Refusal(reason.replace(
                'state at stamp %d:' % stamp, 'state at stamp %d: effort (applied input):'
                % stamp), reason.category)
        return vector, None

    def _add_pending(self, table, stamp, vector, kind):
        table[stamp] = vector
        if len(table) > self.max_pending:
            evicted, _ = table.popitem(last=False)
            self._applied.pop(evicted, None)
            self._counts[kind] += 1
            self._counts['unpaired'] += 1

    def _record(self, stamp, x, u, x_next=None):
        self._X.append(x)
        self._U.append(u)
        self._X_next.append(np.full(len(x), np.nan) if x_next is None else x_next)
        self._stamps.append(stamp)
        self._counts['samples'] += 1
        self._last_pair_stamp = stamp
        first = self._recorded_range[0]
        self._recorded_range = (stamp if first is None else first, stamp)
        if stamp == self._newest_state_stamp:
            # A late input's pair may be recorded after this one: keep the row, not "the last".
            self._successor_row = (stamp, self._stamps.appended - 1)
        return Outcome('paired', None)

    def _match(self, stamp, x, u):
        """Record ``x_k, u_k`` now (arrival rule) or keep them for the plant's verdict."""
        if self._expect_applied:
            self._matched[stamp] = (x, u)
            return Outcome('pending', None)
        outcome = self._record(stamp, x, u)
        self._unconfirmed = (stamp, self._stamps.appended - 1)
        return outcome

    def _drop(self, stamp, why, state_too):
        """Count the input of ``stamp`` dropped_late (and its state unpaired)."""
        self._counts['dropped_late'] += 1
        if state_too:
            self._counts['unpaired_states'] += 1
            self._counts['unpaired'] += 1
        return Outcome('dropped_late', 'input at stamp %d %s' % (stamp, why))

    def _retract_unconfirmed(self):
        """Withdraw the unconfirmed pair: the plant did not apply its input."""
        stamp, index = self._unconfirmed
        for rows in (self._X, self._U, self._X_next, self._stamps):
            rows.remove_at(index)
        self._counts['samples'] -= 1
        if self._last_pair_stamp == stamp:
            self._last_pair_stamp = None
        if self._successor_row is not None and self._successor_row[1] >= index:
            self._successor_row = None if self._successor_row[1] == index else \
                (self._successor_row[0], self._successor_row[1] - 1)
        if self._counts['samples'] == 0:
            self._recorded_range = (None, None)
        elif len(self._stamps):
            self._recorded_range = (self._recorded_range[0], int(self._stamps.view().max()))
        self._drop(stamp, 'was not applied', state_too=True)
        self._unconfirmed = None

    def _flush(self, table, kind, stale):
        for key in stale:
            del table[key]
            self._applied.pop(key, None)
        self._counts[kind] += len(stale)
        self._counts['unpaired'] += len(stale)

    def _flush_before(self, stamp, keep=None):
        """
        Settle everything pending with a stamp before ``stamp`` (except the state ``keep``).

        Pending states and inputs are unpaired, except states whose applied input the plant
        reported and that are less than ``late_horizon`` steps old: their input was applied,
        so it is on its way. Matched pairs still waiting get no verdict any more and are
        recorded by the arrival rule (both arrived before a later state).
        """
        horizon = None if self._step_ns is None else self.late_horizon * self._step_ns

        def settled(key):
            if key >= stamp or key == keep:
                return False
            return not (key in self._applied and horizon is not None
                        and stamp - key < horizon)

        self._flush(self._pending_states, 'unpaired_states',
                    [key for key in self._pending_states if settled(key)])
        self._flush(self._pending_inputs, 'unpaired_inputs',
                    [key for key in self._pending_inputs if key < stamp])
        for key in [key for key in self._matched if key < stamp]:
            self._record(key, *self._matched.pop(key))

    def _judge_previous(self, previous, x, applied):
        """
        Apply the plant's verdict ``applied`` (``e_k``) to the step ``k = previous``.

        ``x`` is the state of the step right after ``previous``. Return the stamp of a
        pending state to keep pending (its input may still come), else ``None``.
        """
        if applied is None:
            self._expect_applied = False  # no effort: the plant does not report it
            return None
        self._expect_applied = True
        if previous in self._matched:
            x_prev, u_prev = self._matched.pop(previous)
            if np.array_equal(u_prev, applied):
                self._record(previous, x_prev, u_prev)
            else:
                self._drop(previous, 'was not applied', state_too=True)
        elif self._unconfirmed is not None and previous == self._unconfirmed[0]:
            if np.array_equal(self._U.get_at(self._unconfirmed[1]), applied):
                self._unconfirmed = None
            else:
                self._retract_unconfirmed()
        elif previous in self._pending_states:
            self._applied[previous] = (applied, x)
            return previous
        return None

    def add_state(self, stamp_ns, x, applied=None):
        """
        Offer the state ``x`` published with stamp ``stamp_ns``; return an :class:`Outcome`.

        Parameters
        ----------
        stamp_ns : int
            The state's stamp in nanoseconds.
        x : array_like, shape (n_x,)
            The state (the message's ``position``).
        applied : array_like, shape (n_u,) or (0,), optional
            The message's ``effort``: the input the plant applied on the step that produced
            this state; empty or ``None`` when not known.

        """
        with self._lock:
            stamp, x, reason = self._check('state', stamp_ns, x, 'n_x', self.state_bound)
            if reason is None:
                applied, reason = self._check_applied(stamp, applied)
            if reason is not None:
                return self._refuse(reason)
            newest = self._newest_state_stamp
            if newest is not None and stamp == newest:
                return self._refuse(Refusal('state at stamp %d: duplicate stamp' % stamp,
                                            'duplicate'))
            if newest is not None and stamp < newest:
                # The plant restarted its counter: nothing pending can be matched any more,
                # except an input that already answered this very state (old inputs all
                # have stamps >= newest > stamp).
                self._counts['epochs'] += 1
                self._flush_before(newest + 1)
                self._flush(self._pending_inputs, 'unpaired_inputs',
                            [key for key in self._pending_inputs if key != stamp])
                self._last_pair_stamp = self._unconfirmed = self._successor_row = None
            else:
                consecutive = newest is not None and self._is_next_step(newest, stamp)
                # A plant that reports applied inputs sends none with its first state after
                # a reset: that state does not follow the previous one.
                after_reset = self._expect_applied and applied is None
                keep = self._judge_previous(newest, x, applied) if consecutive else None
                self._flush_before(stamp, keep)
                wanted = self._successor_row
                if consecutive and not after_reset and wanted is not None and \
                        wanted[0] == newest:
                    self._X_next.set_at(wanted[1], x)  # x is the successor of that pair
            self._newest_state_stamp = stamp
            u = self._pending_inputs.pop(stamp, None)
            if u is not None:
                return self._match(stamp, x, u)
            self._add_pending(self._pending_states, stamp, x, 'unpaired_states')
            return Outcome('pending', None)

    def _is_next_step(self, previous, stamp):
        """Tell whether ``stamp`` is the step right after ``previous`` (infers the step)."""
        gap = stamp - previous
        if not self._step_fixed:
            self._gaps.append(gap)
            self._gap_count += 1
            # The median every STEP_MEDIAN_EVERY gaps (and for the first ones): this runs
            # for every state of a loop at kHz, and the nominal step moves slowly if at all.
            if self._step_ns is None or self._gap_count <= STEP_MEDIAN_EVERY or \
                    self._gap_count % STEP_MEDIAN_EVERY == 0:
                self._step_ns = int(np.median(self._gaps))
        return abs(gap - self._step_ns) <= self.step_tolerance * self._step_ns

    def add_input(self, stamp_ns, u):
        """Offer the input ``u`` answering the state of stamp ``stamp_ns``; return an Outcome."""
        with self._lock:
            stamp, u, reason = self._check('input', stamp_ns, u, 'n_u', self.input_bound)
            if reason is not None:
                return self._refuse(reason)
            x = self._pending_states.pop(stamp, None)
            if x is not None:
                if stamp not in self._applied:
                    return self._match(stamp, x, u)
                applied, x_next = self._applied.pop(stamp)
                if np.array_equal(u, applied):  # it came after x_{k+1}, but was applied
                    self._counts['reordered'] += 1
                    return self._record(stamp, x, u, x_next)
                return self._drop(stamp, 'differs from the input the plant applied (it held '
                                  'its previous input after a timeout)', state_too=True)
            newest = self._newest_state_stamp
            if (stamp == self._last_pair_stamp or stamp in self._pending_inputs
                    or stamp in self._matched):
                return self._refuse(Refusal('input at stamp %d: duplicate stamp' % stamp,
                                            'duplicate'))
            if newest is not None and stamp <= newest:
                # Its state was seen and judged (it is no longer pending: the plant moved
                # past it) or, for stamp == newest, it cannot be: the newest state is pending,
                # matched or paired.
                return self._drop(stamp, 'arrived after the state at stamp %d: the plant had '
                                  'moved on' % newest, state_too=False)
            self._add_pending(self._pending_inputs, stamp, u, 'unpaired_inputs')
            return Outcome('pending', None)

    def end_of_stream(self):
        """
        Settle everything pending: no message will follow (the end of a bag).

        Matched pairs still waiting for the plant's verdict are recorded by the arrival rule
        (both messages came before any later state: there is none); pending states and
        inputs are counted unpaired.
        """
        with self._lock:
            for key in list(self._matched):
                self._record(key, *self._matched.pop(key))
            self._flush(self._pending_states, 'unpaired_states', list(self._pending_states))
            self._flush(self._pending_inputs, 'unpaired_inputs', list(self._pending_inputs))
            self._applied.clear()

    # -- data -----------------------------------------------------------------------------

    def snapshot(self):
        """Return a :class:`Snapshot` of the kept pairs (copies, consistent at one instant)."""
        with self._lock:
            return Snapshot(self._X.view().copy(), self._U.view().copy(),
                            self._X_next.view().copy(), self._stamps.view().copy())

    def set_window(self, window):
        """Change the window; shrinking discards the oldest kept pairs (not recoverable)."""
        window = self._check_window(window)
        with self._lock:
            self._window = window
            for rows in (self._X, self._U, self._X_next, self._stamps):
                rows.set_window(window)

    def recorded_range(self):
        """Return ``(first stamp, newest stamp, pairs)`` of the pairs recorded here."""
        with self._lock:
            return self._recorded_range + (self._counts['samples'],)

    def dataset_arrays(self):
        """
        Return the kept pairs and the counters as arrays for ``datafiles.save_dataset``.

        Use as ``save_dataset(path, **recorder.dataset_arrays())``; the counters ride along
        as ``counter_<name>`` scalars so a restart resumes the accounting.
        """
        with self._lock:
            arrays = {'X': self._X.view().copy(), 'U': self._U.view().copy(),
                      'X_next': self._X_next.view().copy(),
                      'stamps': self._stamps.view().copy()}
            counts = dict(self._counts)
            counts['samples'] += counts.pop('restored')
            for name, value in counts.items():
                arrays['counter_' + name] = np.int64(value)
            if self._step_ns is not None:
                arrays['step_ns'] = np.int64(self._step_ns)
            return arrays

    def restore(self, data):
        """
        Load pairs and counters saved by :meth:`dataset_arrays` (before recording).

        Parameters
        ----------
        data : dict or path
            A dict as returned by ``datafiles.load_dataset`` or the path of the file.

        Returns
        -------
        int
            Number of pairs restored (kept in the window).

        Raises
        ------
        DataFileError
            The arrays do not match ``n_x``/``n_u`` or are not finite.
        ValueError
            Pairs were already recorded.

        """
        if not isinstance(data, dict):
            path = data
            data = load_dataset(path)
        else:
            path = 'data set'
        X, U = np.asarray(data['X'], dtype=float), np.asarray(data['U'], dtype=float)
        with self._lock:
            for dimension, array in (('n_x', X), ('n_u', U)):
                if getattr(self, dimension) is None and array.ndim == 2 and array.shape[1]:
                    self._fix_size(dimension, array.shape[1])
        if X.shape[1] != self.n_x or U.shape[1] != self.n_u:
            raise DataFileError('%s: expected %d state and %d input columns but found %d and '
                                '%d' % (path, self.n_x, self.n_u, X.shape[1], U.shape[1]))
        if not (np.all(np.isfinite(X)) and np.all(np.isfinite(U))):
            raise DataFileError('%s: X and U must be finite' % path)
        n = X.shape[0]
        X_next = np.asarray(data.get('X_next', np.full(X.shape, np.nan)), dtype=float)
        stamps = np.asarray(data.get('stamps', np.full(n, -1)), dtype=np.int64)
        if stamps.shape != (n,):
            raise DataFileError('%s: stamps: expected shape (%d,) but found %s'
                                % (path, n, stamps.shape))
        with self._lock:
            if self._counts['samples'] or self._counts['restored'] or len(self._stamps):
                raise ValueError('restore: the recorder already holds pairs')
            for i in range(n):
                self._X.append(X[i])
                self._U.append(U[i])
                self._X_next.append(X_next[i])
                self._stamps.append(stamps[i])
            for name in self._counts:
                key = 'counter_' + name
                if key in data:
                    self._counts[name] = int(data[key])
            # Restored pairs are counted apart, so the identities of the module docstring
            # hold for what this recorder sees from now on.
            self._counts['restored'] = int(data.get('counter_samples', n))
            self._counts['samples'] = 0
            if 'step_ns' in data and not self._step_fixed:
                self._step_ns = int(data['step_ns'])
            if n:
                self._last_pair_stamp = int(stamps[-1])
            return min(n, self._window) if self._window else n
