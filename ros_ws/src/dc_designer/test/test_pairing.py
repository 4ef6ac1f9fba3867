"""The vectorised pairing of whole streams against the streaming recorder, message for message."""

from dc_designer.recording.pairing import pair_streams, running_steps, Streams
from dc_designer.recording.recorder import PairRecorder
import numpy as np
import pytest

STEP = 10_000_000


def simulated_streams(seed, steps=400, n_x=2, n_u=1, report_applied=True, hold=0.05,
                      swap=0.05, lag=0.01, lose=0.01, reset=0.01, bad=0.01, jitter=0.0,
                      duplicate=0.0, reset_skips=True):
    """
    Return the messages of a lockstep loop as a designer might receive them.

    The plant holds its previous input with probability ``hold`` (a timeout); ``u_k``
    arrives after ``x_{k+1}`` with probability ``swap``, many steps late with ``lag``;
    messages are lost with ``lose``; a reset skips a step number and sends no effort;
    ``bad`` messages are NaN, of the wrong size or absurd. A reset skips a step number
    unless ``reset_skips`` is false (a plant that restarts from x0 on the next stamp).
    """
    rng = np.random.default_rng(seed)
    events = []  # (arrival key, kind, stamp, values, applied)
    k, held, stamp = 0, None, 0
    applied = np.empty(0)
    for _ in range(steps):
        x = rng.normal(size=n_x)
        u = rng.normal(size=n_u)
        base = 10.0 * len(events)
        state_values = x
        roll = rng.random()
        if roll < bad / 3:
            state_values = np.full(n_x, np.nan)
        elif roll < 2 * bad / 3:
            state_values = np.zeros(n_x + 1)
        elif roll < bad:
            state_values = np.full(n_x, 1e9)
        if rng.random() >= lose:
            events.append((base, 0, stamp, state_values,
                           applied if report_applied else np.empty(0)))
            if rng.random() < duplicate:
                events.append((base + 0.5, 0, stamp, state_values, np.empty(0)))
        when = base + 1
        if rng.random() < swap:
            when = base + 15  # after the next state
        elif rng.random() < lag:
            when = base + 10 * rng.integers(2, 40)
        if rng.random() >= lose:
            events.append((when, 1, stamp, u if rng.random() >= bad else np.full(n_u, np.inf),
                           None))
        applied = held if (held is not None and rng.random() < hold) else u
        held = applied
        k += 1
        if rng.random() < reset:
            k += 1 if reset_skips else 0
            applied = np.empty(0)
            held = None
        offset = int(rng.uniform(-jitter, jitter) * STEP) if jitter else 0
        stamp = k * STEP + offset
    events.sort(key=lambda event: event[0])
    states = [(order, event) for order, event in enumerate(events) if event[1] == 0]
    inputs = [(order, event) for order, event in enumerate(events) if event[1] == 1]
    return Streams(
        state_stamps=np.array([event[2] for _, event in states], dtype=np.int64),
        states=[event[3] for _, event in states],
        applied=[event[4] for _, event in states],
        state_order=np.array([order for order, _ in states], dtype=np.int64),
        input_stamps=np.array([event[2] for _, event in inputs], dtype=np.int64),
        inputs=[event[3] for _, event in inputs],
        input_order=np.array([order for order, _ in inputs], dtype=np.int64))


def streamed(streams, complete=False, **options):
    """Offer the messages to a PairRecorder one by one; return (snapshot by stamp, counters)."""
    recorder = PairRecorder(options.pop('n_x', None), options.pop('n_u', None), **options)
    events = sorted([(order, 0, i) for i, order in enumerate(streams.state_order)]
                    + [(order, 1, i) for i, order in enumerate(streams.input_order)])
    for _, kind, i in events:
        if kind == 0:
            applied = streams.applied[i]
            recorder.add_state(streams.state_stamps[i], streams.states[i],
                               applied=applied if len(applied) else None)
        else:
            recorder.add_input(streams.input_stamps[i], streams.inputs[i])
    if complete:
        recorder.end_of_stream()
    snapshot = recorder.snapshot()
    order = np.argsort(snapshot.stamps, kind='stable')
    return [array[order] for array in snapshot], recorder.counters()


def assert_same(pairing, reference):
    arrays, counters = reference
    for got, want in zip(pairing.snapshot, arrays):
        np.testing.assert_array_equal(got, want)
    assert pairing.counts == counters


@pytest.mark.parametrize('seed', range(12))
@pytest.mark.parametrize('report_applied', [True, False])
def test_vectorised_pairs_as_the_recorder_streams(seed, report_applied):
    streams = simulated_streams(seed, report_applied=report_applied)
    pairing = pair_streams(streams)
    assert pairing.method == 'vectorised', pairing.why_replayed
    assert_same(pairing, streamed(streams))
    assert pairing.counts['samples'] > 250
    complete = pair_streams(streams, complete=True)
    assert_same(complete, streamed(streams, complete=True))
    assert complete.counts['pending_states'] == complete.counts['pending_inputs'] == 0


@pytest.mark.parametrize('seed', range(6))
def test_a_short_late_horizon_and_jittered_stamps(seed):
    streams = simulated_streams(100 + seed, swap=0.1, lag=0.05, jitter=0.08)
    options = {'late_horizon': 5, 'step_tolerance': 0.1}
    pairing = pair_streams(streams, **options)
    assert pairing.method == 'vectorised', pairing.why_replayed
    assert_same(pairing, streamed(streams, **options))
    assert pairing.counts['dropped_late'] > 0


@pytest.mark.parametrize('seed', range(4))
def test_resets_on_the_next_stamp_break_the_successor(seed):
    streams = simulated_streams(200 + seed, reset=0.05, reset_skips=False)
    pairing = pair_streams(streams)
    assert pairing.method == 'vectorised'
    assert_same(pairing, streamed(streams))


def test_given_sizes_and_step_refuse_other_sizes():
    streams = simulated_streams(7, bad=0.05)
    options = {'n_x': 2, 'n_u': 1, 'step_ns': STEP}
    pairing = pair_streams(streams, **options)
    assert pairing.method == 'vectorised'
    assert_same(pairing, streamed(streams, **options))
    assert {'non_finite', 'wrong_size', 'out_of_bounds'} <= set(pairing.refusals)
    assert sum(pairing.refusals.values()) == pairing.counts['refused']


def test_duplicate_states_are_refused_and_counted():
    streams = simulated_streams(8, duplicate=0.05)
    pairing = pair_streams(streams)
    assert pairing.method == 'vectorised'
    assert_same(pairing, streamed(streams))
    assert pairing.refusals['duplicate'] > 5


def test_a_restart_within_the_log_is_replayed_through_the_recorder():
    first, second = simulated_streams(9, steps=100), simulated_streams(10, steps=100)
    shift = first.state_order.max() + first.input_order.max() + 10
    streams = Streams(
        np.concatenate([first.state_stamps, second.state_stamps]),
        first.states + second.states, first.applied + second.applied,
        np.concatenate([first.state_order, second.state_order + shift]),
        np.concatenate([first.input_stamps, second.input_stamps]),
        first.inputs + second.inputs,
        np.concatenate([first.input_order, second.input_order + shift]))
    pairing = pair_streams(streams)
    assert pairing.method == 'replayed'
    assert 'backwards' in pairing.why_replayed
    assert_same(pairing, streamed(streams))
    assert_same(pair_streams(streams, complete=True), streamed(streams, complete=True))
    assert pairing.counts['epochs'] == 1


def test_the_running_step_is_the_recorders_median():
    rng = np.random.default_rng(3)
    gaps = rng.integers(9, 12, size=500) * 1000
    gaps[::37] = 50_000  # real gaps
    recorder = PairRecorder(1, 1)
    stamps = np.concatenate([[0], np.cumsum(gaps)])
    steps = []
    for stamp in stamps:
        recorder.add_state(int(stamp), [0.0])
        steps.append(recorder.counters()['step_ns'])
    np.testing.assert_array_equal(running_steps(gaps), steps[1:])


@pytest.mark.parametrize('applied_on_4', [5.0, 6.0])
def test_a_late_pair_recorded_between_a_pair_and_its_successor(applied_on_4):
    # u_1 arrives three states late and is recorded (the plant applied it) after the pair
    # of stamp 3; state 4 is then the verdict on pair 3 and its successor.
    messages = [('x', 0, 0.0, None), ('u', 0, 1.0), ('x', 1, 1.0, 1.0), ('x', 2, 2.0, 7.0),
                ('x', 3, 3.0, None), ('u', 3, 5.0), ('u', 1, 7.0),
                ('x', 4, 4.0, applied_on_4)]
    states = [(order, m) for order, m in enumerate(messages) if m[0] == 'x']
    inputs = [(order, m) for order, m in enumerate(messages) if m[0] == 'u']
    streams = Streams(np.array([m[1] * STEP for _, m in states]), [[m[2]] for _, m in states],
                      [[] if m[3] is None else [m[3]] for _, m in states],
                      np.array([order for order, _ in states]),
                      np.array([m[1] * STEP for _, m in inputs]), [[m[2]] for _, m in inputs],
                      np.array([order for order, _ in inputs]))
    reference = streamed(streams, step_ns=STEP)
    pairing = pair_streams(streams, step_ns=STEP)
    assert_same(pairing, reference)
    arrays, counters = reference
    if applied_on_4 == 5.0:  # the plant applied u_3: pair 3 stays, with x_4 after it
        np.testing.assert_array_equal(arrays[3] // STEP, [0, 1, 3])
        np.testing.assert_array_equal(arrays[2][:, 0], [1.0, 2.0, 4.0])
    else:  # it did not: pair 3 is withdrawn although it is no longer the newest row
        np.testing.assert_array_equal(arrays[3] // STEP, [0, 1])
        assert counters['dropped_late'] == 1
    assert counters['reordered'] == 1
