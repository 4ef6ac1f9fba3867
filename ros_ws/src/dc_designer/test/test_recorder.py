"""
Unit tests of the pure pair recorder (no rclpy).

The recorder must pair by exact stamp in either arrival order, drop inputs the plant did not
apply (judged by the applied input the next state carries, or, without it, by the arrival
after a later state), account for every message, and hand out consistent copies.
"""

import os
import stat
import threading

from dc_designer.recording.datafiles import (DataFileError, load_dataset, save_dataset,
                                             save_json)
from dc_designer.recording.recorder import PairRecorder
import numpy as np
import pytest

STEP = 10_000_000  # 10 ms in ns


def state(k):
    """Return a state whose values encode its step, to check what was paired with what."""
    return [float(k), -float(k)]


def test_pairs_in_order_and_fills_successor():
    recorder = PairRecorder(2, 1)
    for k in range(5):
        assert recorder.add_state(k * STEP, state(k)).kind == 'pending'
        assert recorder.add_input(k * STEP, [10.0 + k]).kind == 'paired'
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.X, [state(k) for k in range(5)])
    np.testing.assert_array_equal(snap.U[:, 0], 10.0 + np.arange(5))
    np.testing.assert_array_equal(snap.stamps, STEP * np.arange(5))
    np.testing.assert_array_equal(snap.X_next[:4], [state(k + 1) for k in range(4)])
    assert np.all(np.isnan(snap.X_next[4])), 'the successor of the newest pair is unknown'
    counts = recorder.counters()
    assert (counts['samples'], counts['unpaired'], counts['dropped_late'],
            counts['refused']) == (5, 0, 0, 0)
    assert counts['step_ns'] == STEP


def test_input_before_its_state_is_paired():
    recorder = PairRecorder(2, 1)
    for k in range(4):
        assert recorder.add_input(k * STEP, [float(k)]).kind == 'pending'
        assert recorder.add_state(k * STEP, state(k)).kind == 'paired'
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.U[:, 0], np.arange(4.0))
    np.testing.assert_array_equal(snap.X_next[:3], [state(k + 1) for k in range(3)])
    assert recorder.counters()['unpaired'] == 0


def test_late_input_is_dropped_and_its_state_unpaired():
    recorder = PairRecorder(2, 1)
    recorder.add_state(0, state(0))
    recorder.add_state(STEP, state(1))  # the plant moved on (lockstep timeout)
    outcome = recorder.add_input(0, [1.0])
    assert outcome.kind == 'dropped_late'
    assert 'moved on' in outcome.reason
    counts = recorder.counters()
    assert counts['samples'] == 0
    assert counts['dropped_late'] == 1
    assert counts['unpaired_states'] == 1
    assert recorder.add_input(STEP, [2.0]).kind == 'paired'
    np.testing.assert_array_equal(recorder.snapshot().X, [state(1)])


def test_reordered_arrival_is_paired_when_the_plant_applied_the_input():
    """x_{k+1} (with effort e_k = u_k) overtakes u_k: the pair is real and recorded."""
    recorder = PairRecorder(2, 1)
    assert recorder.add_state(0, state(0), applied=[]).kind == 'pending'
    for k in range(5):
        u = 0.1 * k + 0.2  # inexact doubles: equality must be exact, not approximate
        assert recorder.add_state((k + 1) * STEP, state(k + 1), applied=[u]).kind == 'pending'
        assert recorder.add_input(k * STEP, [u]).kind == 'paired'
    counts = recorder.counters()
    assert (counts['samples'], counts['dropped_late'], counts['unpaired']) == (5, 0, 0)
    assert counts['pending_states'] == 1  # x_5 waits for u_5
    assert counts['reordered'] == 5
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.stamps, STEP * np.arange(5))
    np.testing.assert_array_equal(snap.U[:, 0], 0.1 * np.arange(5) + 0.2)
    np.testing.assert_array_equal(snap.X_next, [state(k + 1) for k in range(5)])


def test_in_order_pair_waits_for_the_plants_verdict():
    recorder = PairRecorder(2, 1)
    recorder.add_state(0, state(0), applied=[])
    recorder.add_input(0, [1.0])
    recorder.add_state(STEP, state(1), applied=[1.0])  # the plant reports applied inputs
    assert recorder.add_input(STEP, [2.0]).kind == 'pending', 'not yet known to be applied'
    assert recorder.samples == 1 and recorder.counters()['pending_pairs'] == 1
    recorder.add_state(2 * STEP, state(2), applied=[2.0])
    assert recorder.samples == 2
    np.testing.assert_array_equal(recorder.snapshot().X_next, [state(1), state(2)])


@pytest.mark.parametrize('input_first', [True, False])
def test_real_timeout_drops_the_input_and_records_nothing(input_first):
    """The plant held u_0 on step 1 -> 2 (effort e_1 = u_0 != u_1): no pair for step 1."""
    recorder = PairRecorder(2, 1)
    recorder.add_state(0, state(0), applied=[])
    recorder.add_input(0, [1.0])
    recorder.add_state(STEP, state(1), applied=[1.0])
    if input_first:
        assert recorder.add_input(STEP, [2.0]).kind == 'pending'
        assert recorder.add_state(2 * STEP, state(2), applied=[1.0]).kind == 'pending'
    else:
        recorder.add_state(2 * STEP, state(2), applied=[1.0])
        outcome = recorder.add_input(STEP, [2.0])
        assert outcome.kind == 'dropped_late' and 'held' in outcome.reason
    counts = recorder.counters()
    assert (counts['samples'], counts['dropped_late']) == (1, 1)
    assert counts['unpaired_states'] == 1 and counts['unpaired_inputs'] == 0
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.stamps, [0])
    np.testing.assert_array_equal(snap.U, [[1.0]])
    assert recorder.add_input(2 * STEP, [3.0]).kind == 'pending'
    recorder.add_state(3 * STEP, state(3), applied=[3.0])
    np.testing.assert_array_equal(recorder.snapshot().stamps, [0, 2 * STEP])


def test_input_lagging_many_states_is_still_paired_when_the_plant_applied_it():
    """Under load the input queue lags the state queue: a late arrival is not a late input."""
    recorder = PairRecorder(2, 1)
    recorder.add_state(0, state(0), applied=[])
    recorder.add_input(0, [1.0])
    for k in range(1, 8):  # states 1..7 arrive before any of the inputs 1..6
        recorder.add_state(k * STEP, state(k), applied=[1.0 if k == 1 else float(k - 1)])
    for k in range(1, 7):
        assert recorder.add_input(k * STEP, [float(k)]).kind == 'paired'
    counts = recorder.counters()
    assert (counts['samples'], counts['dropped_late'], counts['unpaired']) == (7, 0, 0)
    assert counts['reordered'] == 6


def test_input_after_the_late_horizon_is_dropped_late():
    recorder = PairRecorder(2, 1, late_horizon=2)
    recorder.add_state(0, state(0), applied=[])
    recorder.add_input(0, [1.0])
    recorder.add_state(STEP, state(1), applied=[1.0])
    recorder.add_state(2 * STEP, state(2), applied=[5.0])  # u_1 = 5.0 was applied ...
    assert recorder.counters()['pending_states'] == 2, 'x_1 still waits for u_1'
    recorder.add_state(3 * STEP, state(3), applied=[5.0])  # ... but has not come by x_3
    counts = recorder.counters()
    assert counts['unpaired_states'] == 1 and counts['pending_states'] == 2
    outcome = recorder.add_input(STEP, [5.0])
    assert outcome.kind == 'dropped_late' and 'moved on' in outcome.reason
    counts = recorder.counters()
    assert (counts['samples'], counts['dropped_late'], counts['unpaired']) == (1, 1, 1)
    np.testing.assert_array_equal(recorder.snapshot().stamps, [0])


def test_first_pair_is_withdrawn_when_the_plant_applied_another_input():
    """Before any effort was seen a pair is recorded at once; the next state may refute it."""
    recorder = PairRecorder(2, 1)
    recorder.add_state(0, state(0), applied=[])
    assert recorder.add_input(0, [1.0]).kind == 'paired'
    recorder.add_state(STEP, state(1), applied=[0.0])  # timeout on step 0: held zero
    counts = recorder.counters()
    assert (counts['samples'], counts['dropped_late'], counts['unpaired_states']) == (0, 1, 1)
    assert len(recorder.snapshot().stamps) == 0
    recorder.add_input(STEP, [2.0])
    recorder.add_state(2 * STEP, state(2), applied=[2.0])
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.stamps, [STEP])
    np.testing.assert_array_equal(snap.X_next, [state(2)])


def test_pair_without_a_verdict_follows_the_old_rule():
    """A reset skips a step (no successor, empty effort); an older plant sends no effort."""
    recorder = PairRecorder(2, 1, step_ns=STEP)
    recorder.add_state(0, state(0), applied=[])
    recorder.add_input(0, [1.0])
    recorder.add_state(STEP, state(1), applied=[1.0])
    recorder.add_input(STEP, [2.0])
    recorder.add_state(3 * STEP, state(3), applied=[])  # ~/reset: step 2 skipped
    assert recorder.samples == 2
    assert np.all(np.isnan(recorder.snapshot().X_next[-1]))
    recorder.add_input(3 * STEP, [3.0])
    recorder.add_state(4 * STEP, state(4))  # no effort on a transition: an older plant
    assert recorder.samples == 3
    assert recorder.add_input(4 * STEP, [4.0]).kind == 'paired', 'old rule: at once'
    assert recorder.counters()['dropped_late'] == 0


@pytest.mark.parametrize('applied, needle', [
    ([float('nan')], 'effort (applied input): expected finite'),
    ([1.0, 2.0], 'effort (applied input): expected 1 values but found 2'),
])
def test_malformed_applied_input_refuses_the_state(applied, needle):
    recorder = PairRecorder(2, 1)
    outcome = recorder.add_state(0, state(0), applied=applied)
    assert outcome.kind == 'refused' and needle in outcome.reason
    assert recorder.counters()['pending_states'] == 0


@pytest.mark.parametrize('horizon', [2, 1000])
@pytest.mark.parametrize('seed', [4, 5, 6])
def test_lockstep_plant_with_timeouts_and_reordering(seed, horizon):
    """
    Simulate the plant's verdicts and the designer's arrival order, check every outcome.

    The plant applies u_k (distinct values) unless it timed out (then the held input). At
    the designer, u_k arrives after x_k, up to three states later (inputs stay in order).
    With ``late_horizon = 2`` a pair must be recorded exactly when the plant applied u_k and
    u_k arrived before x_{k+2}; with the default horizon whenever the plant applied u_k.
    Nothing else may be recorded.
    """
    rng = np.random.default_rng(seed)
    steps = 500
    inputs = np.arange(steps + 1) + 0.5
    in_time = rng.random(steps) > 0.1
    applied, held = [], 0.0
    for k in range(steps):
        held = inputs[k] if in_time[k] else held
        applied.append(held)
    delay = rng.choice([0, 1, 2, 3], p=[0.6, 0.25, 0.1, 0.05], size=steps + 1)
    position = np.maximum.accumulate(np.arange(steps + 1) + delay)  # after x_position
    recorder = PairRecorder(2, 1, late_horizon=horizon)
    next_input = 0
    for k in range(steps + 1):
        recorder.add_state(k * STEP, state(k), applied=[] if k == 0 else [applied[k - 1]])
        while next_input <= steps and position[next_input] <= k:
            recorder.add_input(next_input * STEP, [inputs[next_input]])
            next_input += 1
    while next_input <= steps:
        recorder.add_input(next_input * STEP, [inputs[next_input]])
        next_input += 1
    ks = np.arange(steps)
    arrived_in_horizon = position[:steps] <= ks + horizon - 1
    expected = ks[in_time & (arrived_in_horizon | (ks + 2 > steps))]
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.stamps, expected * STEP)
    np.testing.assert_array_equal(snap.U[:, 0], inputs[expected])
    np.testing.assert_array_equal(snap.X_next, [state(k + 1) for k in expected])
    counts = recorder.counters()
    assert counts['samples'] == len(expected)
    assert counts['dropped_late'] == steps - len(expected)
    assert counts['unpaired_states'] == steps - len(expected)
    assert counts['unpaired_inputs'] == 0 and counts['refused'] == 0
    assert counts['pending_pairs'] == 1  # x_steps and its input: no verdict yet
    assert steps + 1 == counts['samples'] + counts['unpaired_states'] + \
        counts['pending_states']
    assert steps + 1 == counts['samples'] + counts['unpaired_inputs'] + \
        counts['dropped_late'] + counts['pending_inputs']


def test_input_whose_state_never_came_is_unpaired():
    recorder = PairRecorder(2, 1)
    recorder.add_input(0, [1.0])
    recorder.add_input(STEP, [1.0])
    assert recorder.counters()['pending_inputs'] == 2
    recorder.add_state(2 * STEP, state(2))
    counts = recorder.counters()
    assert counts['unpaired_inputs'] == 2
    assert counts['pending_inputs'] == 0
    assert counts['samples'] == 0


def test_lost_state_leaves_successor_unknown():
    recorder = PairRecorder(2, 1, step_ns=STEP)
    for k in (0, 1, 3, 4):  # the state of step 2 is lost
        recorder.add_state(k * STEP, state(k))
        recorder.add_input(k * STEP, [0.0])
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.X_next[0], state(1))
    assert np.all(np.isnan(snap.X_next[1])), 'step 3 is not the successor of step 1'
    np.testing.assert_array_equal(snap.X_next[2], state(4))


@pytest.mark.parametrize('seed', [1, 2, 3])
def test_every_message_is_accounted_for(seed):
    """Random deliveries: early, in-time, late or lost inputs, and lost states."""
    rng = np.random.default_rng(seed)
    recorder = PairRecorder(2, 1)
    steps = 400
    fates = rng.choice(['early', 'in_time', 'late', 'lost'], p=[0.2, 0.6, 0.1, 0.1],
                       size=steps)
    state_lost = rng.random(steps) < 0.05
    states_sent = inputs_sent = 0
    late = []  # late inputs, delivered right after the next state that arrives
    for k in range(steps):
        if fates[k] == 'early':
            recorder.add_input(k * STEP, [1.0])
            inputs_sent += 1
        if not state_lost[k]:
            recorder.add_state(k * STEP, state(k))
            states_sent += 1
            for stamp in late:
                assert recorder.add_input(stamp, [1.0]).kind == 'dropped_late'
                inputs_sent += 1
            late = []
        if fates[k] == 'in_time':
            recorder.add_input(k * STEP, [1.0])
            inputs_sent += 1
        elif fates[k] == 'late':
            late.append(k * STEP)
    last = max(k for k in range(steps) if not state_lost[k])
    answered = np.isin(fates, ['early', 'in_time'])
    before_last = np.arange(steps) < last
    counts = recorder.counters()
    assert counts['samples'] == np.sum(answered & ~state_lost)
    assert counts['unpaired_inputs'] == np.sum(answered & state_lost & before_last)
    assert counts['dropped_late'] == np.sum((fates == 'late') & before_last)
    assert counts['unpaired_states'] == np.sum(~answered & ~state_lost & before_last)
    assert states_sent == counts['samples'] + counts['unpaired_states'] + \
        counts['pending_states']
    assert inputs_sent == counts['samples'] + counts['unpaired_inputs'] + \
        counts['dropped_late'] + counts['pending_inputs']
    assert counts['unpaired'] == counts['unpaired_states'] + counts['unpaired_inputs']
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.X[:, 0] * STEP, snap.stamps)


def test_window_keeps_newest_pairs_and_counts_all():
    recorder = PairRecorder(2, 1, window=3)
    for k in range(10):
        recorder.add_state(k * STEP, state(k))
        recorder.add_input(k * STEP, [float(k)])
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.stamps, STEP * np.arange(7, 10))
    np.testing.assert_array_equal(snap.X, [state(k) for k in range(7, 10)])
    np.testing.assert_array_equal(snap.X_next[:2], [state(8), state(9)])
    assert recorder.samples == 10
    recorder.set_window(2)
    np.testing.assert_array_equal(recorder.snapshot().stamps, STEP * np.arange(8, 10))
    recorder.set_window(0)
    recorder.add_state(10 * STEP, state(10))
    recorder.add_input(10 * STEP, [10.0])
    assert len(recorder.snapshot().X) == 3


def test_window_over_many_pairs():
    recorder = PairRecorder(1, 1, window=100)
    for k in range(5000):
        recorder.add_state(k, [float(k)])
        recorder.add_input(k, [0.0])
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.X[:, 0], np.arange(4900, 5000))
    np.testing.assert_array_equal(snap.X_next[:-1, 0], np.arange(4901, 5000))


@pytest.mark.parametrize('method, stamp, values, needle', [
    ('add_state', 0, [1.0], 'expected 2 values but found 1'),
    ('add_state', 0, [1.0, float('nan')], 'finite'),
    ('add_input', 0, [float('inf')], 'finite'),
    ('add_input', 0, [1.0, 2.0], 'expected 1 values but found 2'),
    ('add_state', 'soon', [1.0, 2.0], 'integer stamp'),
])
def test_malformed_messages_are_refused(method, stamp, values, needle):
    recorder = PairRecorder(2, 1)
    outcome = getattr(recorder, method)(stamp, values)
    assert outcome.kind == 'refused'
    assert needle in outcome.reason
    counts = recorder.counters()
    assert counts['refused'] == 1
    assert counts['pending_states'] == counts['pending_inputs'] == counts['samples'] == 0
    assert recorder.last_refusal == outcome.reason


@pytest.mark.parametrize('method, values, needle', [
    ('add_state', [1.0, -2e6], 'max |value| = 2e+06 exceeds the bound 1e+06'),
    ('add_input', [1e300], 'exceeds the bound 1e+06'),
])
def test_absurd_magnitudes_are_refused(method, values, needle):
    recorder = PairRecorder(2, 1)
    outcome = getattr(recorder, method)(0, values)
    assert outcome.kind == 'refused' and needle in outcome.reason
    counts = recorder.counters()
    assert counts['refused'] == 1 and counts['pending_states'] == counts['pending_inputs'] == 0
    # At the bound is credible; the bounds are the recorder's parameters.
    assert getattr(recorder, method)(STEP, [1e6] * len(values)).kind == 'pending'


def test_bounds_apply_to_the_applied_input_and_can_change():
    recorder = PairRecorder(2, 1, state_bound=10.0, input_bound=1.0)
    assert recorder.add_state(0, [10.0, -10.0]).kind == 'pending'
    outcome = recorder.add_state(STEP, state(1), applied=[1.5])
    assert outcome.kind == 'refused' and 'effort (applied input)' in outcome.reason
    recorder.set_bounds(100.0, 2.0)
    assert recorder.add_input(0, [1.5]).kind != 'refused'
    assert recorder.add_state(2 * STEP, [50.0, 0.0]).kind == 'pending'
    with pytest.raises(ValueError, match='state_bound'):
        recorder.set_bounds(float('nan'), 1.0)
    with pytest.raises(ValueError, match='input_bound'):
        PairRecorder(2, 1, input_bound=0)
    assert recorder.counters()['refused'] == 1


def test_duplicates_are_refused():
    recorder = PairRecorder(2, 1)
    recorder.add_state(0, state(0))
    assert recorder.add_state(0, state(5)).kind == 'refused'
    recorder.add_input(0, [1.0])
    assert recorder.add_input(0, [2.0]).kind == 'refused'
    recorder.add_input(STEP, [1.0])
    assert recorder.add_input(STEP, [2.0]).kind == 'refused'
    assert recorder.counters()['refused'] == 3
    np.testing.assert_array_equal(recorder.snapshot().U, [[1.0]])


def test_pending_overflow_counts_unpaired():
    recorder = PairRecorder(2, 1, max_pending=3)
    for k in range(5):
        recorder.add_input(k * STEP, [0.0])
    counts = recorder.counters()
    assert counts['pending_inputs'] == 3
    assert counts['unpaired_inputs'] == 2
    assert recorder.add_state(0, state(0)).kind == 'pending', 'input 0 was evicted'
    assert recorder.add_state(2 * STEP, state(2)).kind == 'paired'


def test_backward_stamps_start_a_new_epoch():
    recorder = PairRecorder(2, 1)
    for k in (100, 101, 102):
        recorder.add_state(k * STEP, state(k))
        recorder.add_input(k * STEP, [0.0])
    recorder.add_state(103 * STEP, state(103))  # its input never comes
    recorder.add_input(105 * STEP, [0.0])  # an input ahead of a state that never comes
    recorder.add_state(0, state(0))  # the plant restarted
    counts = recorder.counters()
    assert counts['epochs'] == 1
    assert counts['unpaired_states'] == 1 and counts['unpaired_inputs'] == 1
    assert recorder.add_input(0, [0.0]).kind == 'paired'
    recorder.add_state(STEP, state(1))
    snap = recorder.snapshot()
    np.testing.assert_array_equal(snap.stamps, STEP * np.array([100, 101, 102, 0]))
    np.testing.assert_array_equal(snap.X_next[2], state(103))
    np.testing.assert_array_equal(snap.X_next[3], state(1))
    recorder.add_input(STEP, [0.0])
    recorder.add_state(50 * STEP, state(50))  # states were lost in between
    assert np.all(np.isnan(recorder.snapshot().X_next[-1])), 'no successor across a gap'
    recorder.add_input(50 * STEP, [0.0])
    recorder.add_state(2 * STEP, state(2))  # a restart right after a pair
    assert np.all(np.isnan(recorder.snapshot().X_next[-1])), 'no successor across a restart'
    assert recorder.counters()['epochs'] == 2


def test_snapshot_restore_round_trip(tmp_path):
    recorder = PairRecorder(2, 1, window=50)
    for k in range(60):
        recorder.add_state(k * STEP, state(k))
        if k % 7:
            recorder.add_input(k * STEP, [0.5 * k])
    path = tmp_path / 'dataset.npz'
    save_dataset(path, **recorder.dataset_arrays())
    data = load_dataset(path)
    before = recorder.snapshot()
    restored = PairRecorder(2, 1, window=50)
    assert restored.restore(data) == len(before.X)
    after = restored.snapshot()
    for name in before._fields:
        np.testing.assert_array_equal(getattr(after, name), getattr(before, name))
    assert restored.samples == recorder.samples
    for key in ('unpaired', 'dropped_late', 'refused'):
        assert restored.counters()[key] == recorder.counters()[key]
    # Recording goes on after a restore; a restored recorder refuses a second restore.
    restored.add_state(100 * STEP, state(100))
    restored.add_input(100 * STEP, [1.0])
    assert restored.samples == recorder.samples + 1
    with pytest.raises(ValueError, match='already holds'):
        restored.restore(data)
    smaller = PairRecorder(2, 1, window=10)
    assert smaller.restore(path) == 10
    np.testing.assert_array_equal(smaller.snapshot().stamps, before.stamps[-10:])


def test_restore_refuses_other_sizes(tmp_path):
    path = tmp_path / 'dataset.npz'
    save_dataset(path, np.zeros((3, 3)), np.zeros((3, 1)))
    with pytest.raises(DataFileError, match='expected 2 state and 1 input columns'):
        PairRecorder(2, 1).restore(path)


def test_snapshots_are_consistent_while_recording():
    recorder = PairRecorder(2, 1)
    done = threading.Event()

    def record():
        for k in range(20000):
            recorder.add_state(k, state(k))
            recorder.add_input(k, [float(k)])
        done.set()

    writer = threading.Thread(target=record)
    writer.start()
    checked = 0
    while not done.is_set() or checked == 0:
        snap = recorder.snapshot()
        n = len(snap.stamps)
        assert snap.X.shape == (n, 2) and snap.U.shape == (n, 1) and snap.X_next.shape == (n, 2)
        np.testing.assert_array_equal(snap.X[:, 0], snap.stamps)
        np.testing.assert_array_equal(snap.U[:, 0], snap.stamps)
        if n > 1:
            np.testing.assert_array_equal(snap.X_next[:-1, 0], snap.stamps[1:])
        checked += 1
    writer.join(timeout=30)
    assert recorder.samples == 20000


def test_saved_files_get_the_permissions_of_a_plain_open(tmp_path):
    previous = os.umask(0o027)
    try:
        save_dataset(tmp_path / 'dataset.npz', np.zeros((3, 2)), np.zeros((3, 1)))
        save_json(tmp_path / 'latest.json', {'status': 'optimal'})
    finally:
        os.umask(previous)
    for name in ('dataset.npz', 'latest.json'):
        assert stat.S_IMODE(os.stat(tmp_path / name).st_mode) == 0o640, name


def _jittered_stamps(n, jitter, seed):
    """Return ``n`` state stamps whose gaps are ``STEP (1 + e)``, ``|e| <= jitter``."""
    gaps = STEP * (1.0 + np.random.default_rng(seed).uniform(-jitter, jitter, n - 1))
    return np.concatenate([[0], np.cumsum(np.round(gaps).astype(np.int64))])


@pytest.mark.parametrize('inferred', [True, False])
def test_a_jittering_clock_within_five_percent_still_gives_every_transition(inferred):
    stamps = _jittered_stamps(400, 0.05, seed=1)
    recorder = PairRecorder(2, 1, step_ns=None if inferred else STEP)
    for k, stamp in enumerate(stamps):
        recorder.add_state(int(stamp), state(k), applied=[] if k == 0 else [float(k - 1)])
        recorder.add_input(int(stamp), [float(k)])
    snap = recorder.snapshot()
    # The newest pair waits for the next state's word on its input: 399 recorded.
    assert len(snap.X) == 399
    np.testing.assert_array_equal(snap.X_next, [state(k + 1) for k in range(399)])
    assert abs(recorder.counters()['step_ns'] - STEP) <= 0.01 * STEP


@pytest.mark.parametrize('gap_steps', [1.5, 2.0, 10.0])
def test_no_transition_spans_a_gap_beyond_the_tolerance(gap_steps):
    stamps = list(_jittered_stamps(50, 0.05, seed=2))
    stamps += [stamps[-1] + int(gap_steps * STEP) + k * STEP for k in range(50)]
    recorder = PairRecorder(2, 1)
    for k, stamp in enumerate(stamps):
        recorder.add_state(int(stamp), state(k))
        recorder.add_input(int(stamp), [0.0])
    snap = recorder.snapshot()
    assert np.all(np.isnan(snap.X_next[49])), 'the last state before the gap has no successor'
    assert np.sum(np.all(np.isnan(snap.X_next), axis=1)) == 2  # before the gap, the newest
    np.testing.assert_array_equal(snap.X_next[50], state(51))


def test_the_state_after_a_reset_is_not_a_successor_even_on_the_next_stamp():
    # The plant reports applied inputs; after a reset its first state carries none. Even a
    # plant that does not skip a step number is caught by that.
    recorder = PairRecorder(2, 1, step_ns=STEP)
    for k in range(10):
        applied = [] if k in (0, 5) else [float(k - 1)]
        recorder.add_state(k * STEP, state(k), applied=applied)
        recorder.add_input(k * STEP, [float(k)])
    snap = recorder.snapshot()
    assert np.all(np.isnan(snap.X_next[4])), 'no transition into the reset state'
    np.testing.assert_array_equal(snap.X_next[:4], [state(k + 1) for k in range(4)])
    np.testing.assert_array_equal(snap.X_next[5:9], [state(k + 1) for k in range(5, 9)])


def test_the_step_tolerance_is_checked():
    with pytest.raises(ValueError, match=r'step_tolerance: expected a number in \[0, 0.5\)'):
        PairRecorder(2, 1, step_tolerance=0.5)


def test_a_recorder_without_sizes_takes_them_from_the_first_sound_messages():
    recorder = PairRecorder(None, None)
    assert recorder.snapshot().X.shape == (0, 0)
    assert recorder.add_state(0, [float('nan'), 0.0, 1.0]).kind == 'refused'
    assert recorder.n_x is None, 'a refused message fixes nothing'
    for k in range(3):
        recorder.add_state(k * STEP, state(k))
        recorder.add_input(k * STEP, [float(k)])
    assert (recorder.n_x, recorder.n_u) == (2, 1)
    assert recorder.add_state(3 * STEP, [1.0, 2.0, 3.0]).kind == 'refused'
    snap = recorder.snapshot()
    assert snap.X.shape == (3, 2) and snap.U.shape == (3, 1)
    np.testing.assert_array_equal(snap.X_next[:2], [state(1), state(2)])
    restored = PairRecorder(None, None)
    assert restored.restore(recorder.dataset_arrays()) == 3
    assert (restored.n_x, restored.n_u) == (2, 1)
