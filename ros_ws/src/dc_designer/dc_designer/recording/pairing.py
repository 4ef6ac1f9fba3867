"""
Pair whole recorded streams at once: the recorder's rules, vectorised (no rclpy).

A bag (or any complete log) holds every ``/dc/state`` and ``/dc/input`` message with the
order they arrived in. :func:`pair_streams` turns them into the pairs
:class:`~dc_designer.recording.recorder.PairRecorder` records when it is offered the same
messages in the same order, with the same counters: exact-stamp pairs, the plant's verdict
on each input (a state's ``effort`` is the input applied on the step before it), the
arrival rule without that verdict, ``late_horizon``, the successor ``X_next`` by the step
inferred from the stamps (the recorder's running median), refusals of malformed messages.
The module docstring of :mod:`~dc_designer.recording.recorder` states the rules.

The vectorised path covers streams whose accepted state stamps increase in arrival order and
whose input stamps are unique, the form of one recording run. Anything else (a plant restart
within the log, duplicated inputs, pending tables that could overflow) is replayed through a
:class:`PairRecorder` message by message: the same rules by construction, only slower.
``Pairing.method`` says which path ran; the tests hold both to the same results.
"""

from collections import Counter, namedtuple

from dc_designer.recording.recorder import (DEFAULT_BOUND, DEFAULT_STEP_TOLERANCE,
                                            PairRecorder, Snapshot, STEP_GAPS_KEPT,
                                            STEP_MEDIAN_EVERY)
import numpy as np

Pairing = namedtuple('Pairing', ['snapshot', 'counts', 'refusals', 'method', 'why_replayed'])
Pairing.__doc__ = """The pairs of two complete streams and what became of every message.

``snapshot`` is a :class:`~dc_designer.recording.recorder.Snapshot` (rows by stamp);
``counts`` has the keys of :meth:`PairRecorder.counters`; ``refusals`` counts the refused
messages by :data:`~dc_designer.recording.recorder.REFUSAL_CATEGORIES`; ``method`` is
``'vectorised'`` or ``'replayed'``, and ``why_replayed`` the reason for the latter.
"""

Streams = namedtuple('Streams', ['state_stamps', 'states', 'applied', 'state_order',
                                 'input_stamps', 'inputs', 'input_order'])
Streams.__doc__ = """Two recorded topics, in the form :func:`pair_streams` takes.

``state_stamps``, ``input_stamps``: int nanoseconds; ``states``: each state's ``position``;
``applied``: each state's ``effort`` (the input applied on the step before; empty when not
known); ``inputs``: each input's ``effort`` (each a list of vectors or a :class:`Ragged`);
``state_order``, ``input_order``: integers that merge the two streams into arrival order (a
bag's message index), all distinct.
"""

Ragged = namedtuple('Ragged', ['rows', 'lengths'])
Ragged.__doc__ = """Vectors of varied lengths as one array: row ``i`` holds ``lengths[i]`` values.

``rows (N, max length)`` is NaN beyond each length; :func:`ragged` makes one from a list.
"""


def ragged(vectors):
    """Return the list of vectors as a :class:`Ragged` (one stack per distinct length)."""
    lengths = np.fromiter((len(vector) for vector in vectors), dtype=np.int64,
                          count=len(vectors))
    width = int(lengths.max()) if len(lengths) else 0
    rows = np.full((len(vectors), width), np.nan)
    for length in np.unique(lengths):
        if length:
            chosen = np.flatnonzero(lengths == length)
            rows[chosen, :length] = np.asarray([vectors[i] for i in chosen], dtype=float)
    return Ragged(rows, lengths)


def concatenate(first, second):
    """Join two fields of :class:`Streams` (lists or :class:`Ragged`) into a :class:`Ragged`."""
    first, second = (part if isinstance(part, Ragged) else ragged(part)
                     for part in (first, second))
    width = max(first.rows.shape[1], second.rows.shape[1])
    rows = np.full((len(first.lengths) + len(second.lengths), width), np.nan)
    rows[:len(first.lengths), :first.rows.shape[1]] = first.rows
    rows[len(first.lengths):, :second.rows.shape[1]] = second.rows
    return Ragged(rows, np.concatenate([first.lengths, second.lengths]))


def vector(field, index):
    """Return vector ``index`` of a field of :class:`Streams` (a list or :class:`Ragged`)."""
    if isinstance(field, Ragged):
        return field.rows[index, :field.lengths[index]]
    return field[index]


def _rows(vectors, size):
    """Stack the vectors of length ``size`` into ``(N, size)``; others become NaN rows."""
    if isinstance(vectors, Ragged):
        out = np.full((len(vectors.lengths), size), np.nan)
        fits = vectors.lengths == size
        if size and fits.any():
            out[fits] = vectors.rows[fits, :size]
        return out, vectors.lengths
    if len(vectors) and size:
        try:  # the usual case: every message of a topic has the same size
            stacked = np.asarray(vectors, dtype=float)
        except ValueError:
            stacked = None
        if stacked is not None and stacked.shape == (len(vectors), size):
            return stacked, np.full(len(vectors), size, dtype=np.int64)
    lengths = np.fromiter((len(vector) for vector in vectors), dtype=np.int64,
                          count=len(vectors))
    out = np.full((len(vectors), size), np.nan)
    fits = lengths == size
    if size and fits.any():
        out[fits] = np.asarray([vectors[i] for i in np.flatnonzero(fits)], dtype=float)
    return out, lengths


def _sound(rows, lengths, size, bound):
    """Return the category of each message: '' when sound (the recorder's ``_check``)."""
    category = np.full(len(lengths), '', dtype=object)
    finite = np.all(np.isfinite(rows), axis=1) if rows.shape[1] else np.ones(len(rows), bool)
    largest = np.max(np.abs(np.where(np.isfinite(rows), rows, 0.0)), axis=1) \
        if rows.shape[1] else np.zeros(len(rows))
    category[(largest > bound) & finite] = 'out_of_bounds'
    category[~finite] = 'non_finite'
    category[lengths == 0] = 'empty'
    category[lengths != size] = 'wrong_size'
    if size == 0:
        category[:] = 'empty'
    return category


def _first_size(vectors, bound, order):
    """Return the size of the first (by ``order``) non-empty, finite, bounded vector."""
    if isinstance(vectors, Ragged):
        rows = np.where(np.isnan(vectors.rows) & (np.arange(vectors.rows.shape[1])
                                                  >= vectors.lengths[:, None]), 0.0,
                        vectors.rows)
        sound = (vectors.lengths > 0) & (np.max(np.abs(rows), axis=1, initial=0.0) <= bound)
        if not sound.any():
            return None, None
        index = np.flatnonzero(sound)[np.argmin(order[sound])]
        return int(vectors.lengths[index]), order[index]
    for index in np.argsort(order, kind='stable'):
        values = np.asarray(vector(vectors, index), dtype=float).reshape(-1)
        if values.size and np.max(np.abs(values)) <= bound:
            return values.size, order[index]
    return None, None


def running_steps(gaps, step_ns=None):
    """
    Return the nominal step in force after each gap: the recorder's running median.

    ``gaps[i]`` is the stamp difference of the ``i+1``-th state to the one before it. The
    recorder takes the median of the newest :data:`STEP_GAPS_KEPT` gaps after each of the
    first :data:`STEP_MEDIAN_EVERY` gaps and then after every :data:`STEP_MEDIAN_EVERY`-th,
    truncated to integer nanoseconds; a given ``step_ns`` is used throughout.
    """
    gaps = np.asarray(gaps, dtype=np.int64)
    if step_ns is not None or not len(gaps):
        return np.full(len(gaps), 0 if step_ns is None else int(step_ns), dtype=np.int64)
    count = np.arange(1, len(gaps) + 1)
    at = np.flatnonzero((count <= STEP_MEDIAN_EVERY) | (count % STEP_MEDIAN_EVERY == 0))
    medians = np.empty(len(at), dtype=np.int64)
    short = at < STEP_GAPS_KEPT - 1
    for j in np.flatnonzero(short):
        medians[j] = int(np.median(gaps[:at[j] + 1]))
    if (~short).any():
        windows = np.lib.stride_tricks.sliding_window_view(gaps, STEP_GAPS_KEPT)
        long_at = at[~short] - (STEP_GAPS_KEPT - 1)
        medians[~short] = [int(value) for value in np.median(windows[long_at], axis=1)]
    return medians[np.searchsorted(at, np.arange(len(gaps)), side='right') - 1]


def pair_streams(streams, n_x=None, n_u=None, step_ns=None,
                 step_tolerance=DEFAULT_STEP_TOLERANCE, late_horizon=1000,
                 max_pending=10000, state_bound=DEFAULT_BOUND, input_bound=DEFAULT_BOUND,
                 complete=False):
    """
    Pair two complete streams as a :class:`PairRecorder` offered them in arrival order.

    Parameters
    ----------
    streams : Streams
        The messages; ``applied`` entries are empty where not known (``state_effort:
        ignore`` passes all empty).
    n_x, n_u, step_ns, step_tolerance, late_horizon, max_pending, state_bound, input_bound
        As :class:`PairRecorder` (``window`` is 0: every pair is kept).
    complete : bool
        The streams are all there will be (a bag): what is pending at their end is settled
        as :meth:`PairRecorder.end_of_stream` does. Otherwise it stays pending.

    Returns
    -------
    Pairing

    """
    recorder = PairRecorder(n_x, n_u, max_pending=max_pending, step_ns=step_ns,
                            late_horizon=late_horizon, state_bound=state_bound,
                            input_bound=input_bound, step_tolerance=step_tolerance)
    why = _vectorisable(streams, recorder)
    if why is None:
        result = _pair_vectorised(streams, recorder, step_ns, complete)
        if isinstance(result, Pairing):
            return result
        why = result
    return _replay(streams, recorder, why, complete)


def _vectorisable(streams, recorder):
    """Return ``None`` when the vectorised path applies, else why not (a sentence)."""
    for name in ('state_stamps', 'input_stamps', 'state_order', 'input_order'):
        if np.asarray(getattr(streams, name)).dtype.kind not in 'iu':
            return '%s: not all integers' % name
    orders = np.concatenate([np.asarray(streams.state_order, dtype=np.int64),
                             np.asarray(streams.input_order, dtype=np.int64)])
    if np.any(np.diff(np.sort(orders)) == 0):
        return 'arrival orders are not distinct'
    if recorder.late_horizon >= recorder.max_pending:
        return 'late_horizon is not below max_pending'
    return None


def _replay(streams, recorder, why, complete):
    """Offer every message to ``recorder`` in arrival order; return the :class:`Pairing`."""
    events = [(order, 0, i) for i, order in enumerate(streams.state_order)]
    events += [(order, 1, i) for i, order in enumerate(streams.input_order)]
    events.sort()
    refusals = Counter()
    for _, kind, i in events:
        if kind == 0:
            applied = vector(streams.applied, i)
            outcome = recorder.add_state(streams.state_stamps[i], vector(streams.states, i),
                                         applied=applied if len(applied) else None)
        else:
            outcome = recorder.add_input(streams.input_stamps[i], vector(streams.inputs, i))
        if outcome.kind == 'refused':
            refusals[outcome.reason.category] += 1
    if complete:
        recorder.end_of_stream()
    snapshot = recorder.snapshot()
    by_stamp = np.argsort(snapshot.stamps, kind='stable')
    snapshot = Snapshot(*(array[by_stamp] for array in snapshot))
    return Pairing(snapshot, recorder.counters(), dict(refusals), 'replayed', why)


def _pair_vectorised(streams, recorder, step_ns, complete):
    """Return the :class:`Pairing`, or why the streams need the replay (a sentence)."""
    bound_x, bound_u = recorder.state_bound, recorder.input_bound
    state_order = np.asarray(streams.state_order, dtype=np.int64)
    input_order = np.asarray(streams.input_order, dtype=np.int64)
    n_x, n_u = recorder.n_x, recorder.n_u
    if n_x is None:
        n_x, _ = _first_size(streams.states, bound_x, state_order)
        if n_x is None:
            return 'no sound state to take n_x from'
    X_all, x_lengths = _rows(streams.states, n_x)
    x_category = _sound(X_all, x_lengths, n_x, bound_x)
    if n_u is None:
        sizes = [_first_size(streams.inputs, bound_u, input_order)]
        sound_x = np.flatnonzero(x_category == '')
        applied = streams.applied
        applied = Ragged(applied.rows[sound_x], applied.lengths[sound_x]) \
            if isinstance(applied, Ragged) else [applied[i] for i in sound_x]
        sizes.append(_first_size(applied, bound_u, state_order[sound_x]))
        sizes = [size for size in sizes if size[0] is not None]
        if not sizes:
            return 'no sound input to take n_u from'
        n_u = min(sizes, key=lambda size: size[1])[0]
    U_all, u_lengths = _rows(streams.inputs, n_u)
    u_category = _sound(U_all, u_lengths, n_u, bound_u)
    A_all, a_lengths = _rows(streams.applied, n_u)
    a_category = _sound(A_all, a_lengths, n_u, bound_u)
    a_category[a_lengths == 0] = ''
    x_category = np.where(x_category == '', a_category, x_category)
    refusals = Counter(x_category[x_category != ''])
    refusals.update(u_category[u_category != ''])

    sound = np.flatnonzero(x_category == '')
    sound = sound[np.argsort(state_order[sound], kind='stable')]
    S = np.asarray(streams.state_stamps, dtype=np.int64)[sound]
    # A state with the stamp of the state just before it is a duplicate (refused).
    duplicate = np.concatenate([[False], S[1:] == S[:-1]])
    refusals['duplicate'] += int(duplicate.sum())
    sound, S = sound[~duplicate], S[~duplicate]
    if np.any(np.diff(S) <= 0):
        return 'state stamps go backwards (a plant restart within the log)'
    X, A, a_s = X_all[sound], A_all[sound], state_order[sound]
    has_A = a_lengths[sound] > 0
    m = len(S)

    good_u = np.flatnonzero(u_category == '')
    good_u = good_u[np.argsort(input_order[good_u], kind='stable')]
    T = np.asarray(streams.input_stamps, dtype=np.int64)[good_u]
    if np.any(np.diff(np.sort(T)) == 0):
        return 'input stamps repeat'
    U, a_u = U_all[good_u], input_order[good_u]

    gaps = np.diff(S)
    steps = running_steps(gaps, step_ns)
    cons = np.zeros(m, dtype=bool)
    cons[1:] = np.abs(gaps - steps) <= recorder.step_tolerance * steps
    # Whether the recorder expects applied inputs after state i: the effort of the newest
    # consecutive state up to i.
    last_cons = np.maximum.accumulate(np.where(cons, np.arange(m), -1)) if m else \
        np.zeros(0, dtype=np.int64)
    expect = np.where(last_cons >= 0, has_A[np.maximum(last_cons, 0)], False)
    expect_before = np.concatenate([[False], expect[:-1]])
    after_reset = expect_before & ~has_A
    # The verdict on pair i: state i+1 follows it and brings the applied input.
    verdict = np.zeros(m, dtype=bool)
    verdict[:-1] = cons[1:] & has_A[1:]
    next_arrival = np.full(m, np.iinfo(np.int64).max)
    next_arrival[:-1] = a_s[1:]
    successor = np.zeros(m, dtype=bool)
    successor[:-1] = cons[1:] & ~after_reset[1:]
    # The state whose arrival settles a state waiting in the late horizon: the first j with
    # S_j - late_horizon * step_j >= S_i (the running max keeps the search monotone).
    reach = np.full(m, np.iinfo(np.int64).min)
    reach[1:] = S[1:] - recorder.late_horizon * steps
    reach = np.maximum.accumulate(reach) if m else reach
    settle = np.searchsorted(reach, S, side='left')
    settle_arrival = np.where(settle < m, a_s[np.minimum(settle, m - 1)] if m else 0,
                              np.iinfo(np.int64).max)

    at = np.searchsorted(S, T)
    matched = at < m
    matched[matched] = S[at[matched]] == T[matched]
    j_m = np.flatnonzero(matched)
    i_m = at[j_m]
    # Pending tables: an input waiting for its state, or a state for its input, must not
    # crowd out max_pending others, or the recorder would evict: replay those streams.
    waits_for = np.minimum(at, m - 1) if m else at
    wait_end = np.where(at < m, a_s[waits_for] if m else 0, np.iinfo(np.int64).max)
    if len(T) and np.any(np.searchsorted(a_u, wait_end) - np.arange(len(T))
                         >= recorder.max_pending // 2):
        return 'inputs run far ahead of their states (the pending table could overflow)'

    if m and np.any(settle - np.arange(m) >= recorder.max_pending // 2):
        return 'states wait long for late inputs (the pending table could overflow)'

    state_fate = np.full(m, 'unpaired', dtype=object)
    state_fate[np.arange(m) == m - 1] = 'pending'
    state_fate[verdict & (settle >= m)] = 'pending'
    input_fate = np.full(len(T), 'unpaired', dtype=object)
    record_rows = np.zeros(m, dtype=bool)
    U_of = np.full((m, n_u), np.nan)
    counts = Counter()

    if len(j_m):
        u = U[j_m]
        early = a_u[j_m] < next_arrival[i_m]
        has_verdict = verdict[i_m]
        applied_next = A[np.minimum(i_m + 1, m - 1)]
        equal = has_verdict & np.all(u == applied_next, axis=1)
        last = i_m == m - 1
        in_time = a_u[j_m] < settle_arrival[i_m]
        expect_i = expect[i_m]
        record = np.where(
            early,
            np.where(expect_i, ~last & (~has_verdict | equal), ~has_verdict | equal),
            has_verdict & equal & in_time)
        dropped_with_state = np.where(early, has_verdict & ~equal,
                                      has_verdict & ~equal & in_time)
        pending_pair = early & expect_i & last
        if complete:  # the end of the log: recorded by the arrival rule
            record, pending_pair = record | pending_pair, np.zeros_like(pending_pair)
        counts['reordered'] = int(np.sum(~early & record))
        record_rows[i_m[record]] = True
        U_of[i_m[record]] = u[record]
        state_fate[i_m] = np.where(record, 'paired', np.where(
            dropped_with_state, 'dropped', np.where(pending_pair, 'matched', 'unpaired')))
        input_fate[j_m] = np.where(record, 'paired', np.where(
            pending_pair, 'matched', 'dropped'))
    # Inputs with no state of their stamp: too late if a later state was already in, else
    # unpaired once one comes (or still pending at the end).
    j_u = np.flatnonzero(~matched)
    if len(j_u):
        newest = np.searchsorted(a_s, a_u[j_u]) - 1
        late = (newest >= 0) & (S[np.maximum(newest, 0)] > T[j_u]) if m else \
            np.zeros(len(j_u), bool)
        input_fate[j_u] = np.where(late, 'dropped', np.where(at[j_u] < m, 'unpaired',
                                                             'pending'))

    if complete:
        state_fate[state_fate == 'pending'] = 'unpaired'
        input_fate[input_fate == 'pending'] = 'unpaired'
    rows = np.flatnonzero(record_rows)
    X_next = np.full((len(rows), n_x), np.nan)
    has_next = successor[rows]
    X_next[has_next] = X[rows[has_next] + 1]
    snapshot = Snapshot(X[rows].copy(), U_of[rows], X_next, S[rows].copy())

    matched_pending = int(np.sum(state_fate == 'matched'))
    unpaired_states = int(np.sum(state_fate == 'unpaired') + np.sum(state_fate == 'dropped'))
    unpaired_inputs = int(np.sum(input_fate == 'unpaired'))
    pending_states = int(np.sum(state_fate == 'pending'))
    pending_inputs = int(np.sum(input_fate == 'pending'))
    final_step = step_ns if step_ns is not None else (int(steps[-1]) if len(steps) else None)
    counters = {'samples': len(rows), 'recorded': len(rows), 'restored': 0, 'kept': len(rows),
                'unpaired': unpaired_states + unpaired_inputs,
                'unpaired_states': unpaired_states, 'unpaired_inputs': unpaired_inputs,
                'dropped_late': int(np.sum(input_fate == 'dropped')),
                'refused': int(sum(refusals.values())),
                'pending_states': pending_states + matched_pending,
                'pending_inputs': pending_inputs + matched_pending,
                'pending_pairs': matched_pending, 'epochs': 0,
                'reordered': counts['reordered'], 'step_ns': final_step}
    return Pairing(snapshot, counters,
                   {key: int(value) for key, value in refusals.items() if value},
                   'vectorised', None)
