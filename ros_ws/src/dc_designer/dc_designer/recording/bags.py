"""
rosbag2 in and out, through ``rosbags`` (no ROS install needed, no rclpy).

Reading: :func:`read_bag` takes a rosbag2 directory (sqlite3 or MCAP storage) or a bare
``.mcap`` file, as ``ros2 bag record /dc/state /dc/input`` writes it, and returns the two
topics as :class:`~dc_designer.recording.pairing.Streams` in the order the recorder
received them (the bag's log time). :func:`dataset_from_bag` pairs them with the designer's
own rules (:func:`~dc_designer.recording.pairing.pair_streams`) and returns the data set
``design`` works on, with a :class:`BagReport` of what was skipped.

Writing: :func:`write_bag` exports a data set as a rosbag2 directory in MCAP storage
(metadata version 9, Jazzy type definitions): every kept pair as ``/dc/state`` and
``/dc/input`` with its original header stamp, and each published gain on ``/dc/gain`` (in
the layout of :mod:`dc_common.gain_wire`, ``[K | u_bar]`` for an affine policy). The
bag's log time of a message is its header stamp (an input 1 ns after its state, so the bag's
order is the loop's); a gain's is the stamp of the newest pair recorded when it was
published, the gains' versions and wall-clock times are in the bag's ``custom_data``
(``dc_designer_gains``). A state's ``effort`` carries the input applied on the step before
it where the data set knows that transition (``X_next``), so reading the export pairs it as
recorded; a successor ``X_next`` that is not itself a kept pair's state is written as a
state of its own at ``stamp + step_ns`` (it pairs with nothing: one unpaired state).
"""

from collections import namedtuple
import json
import os

from dc_common.contract import (entry_names, GAIN_TOPIC, INPUT_NAME_PREFIX, INPUT_TOPIC,
                                stamp_ns, STATE_NAME_PREFIX, STATE_TOPIC)
from dc_common.gain_wire import gain_to_fields
from dc_designer.recording.datafiles import DataFileError
from dc_designer.recording.pairing import concatenate, pair_streams, ragged, Streams
from dc_designer.worker_pool import spawn_pool
import numpy as np
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.rosbag2.errors import WriterError
from rosbags.typesys import get_typestore, Stores

JOINT_STATE = 'sensor_msgs/msg/JointState'
GAIN_TYPE = 'std_msgs/msg/Float64MultiArray'
BAG_SUFFIXES = ('.mcap', '.db3')
GAINS_KEY = 'dc_designer_gains'
INPUT_LOG_OFFSET_NS = 1
# Reading is deserialising, one message at a time: a large bag is split over two processes.
PARALLEL_MIN_MESSAGES = 50_000
# This process's share of the time span: the helper starts later (a new interpreter).
PARENT_SHARE = 0.6


class BagError(DataFileError):
    """A bag is missing, unreadable, truncated, or lacks the topics asked for."""


BagReport = namedtuple('BagReport', ['path', 'storage', 'states', 'inputs', 'pairs',
                                     'method', 'why_replayed', 'counts', 'refusals'])
BagReport.__doc__ = """What reading a bag gave: messages per topic, pairs, what was skipped.

``counts`` are the pairing's counters (unpaired states and inputs, dropped_late, refused,
pending at the end of the bag, ...), ``refusals`` the refused messages by category
(non_finite, duplicate, wrong_size, ...).
"""


def is_bag(path):
    """Tell whether ``path`` is a rosbag2 directory or a bare bag file (by its suffix)."""
    path = os.fspath(path)
    if os.path.isdir(path):
        return True
    return os.path.splitext(path)[1].lower() in BAG_SUFFIXES


def _typestore():
    return get_typestore(Stores.ROS2_JAZZY)


def read_bag(path, state_topic=STATE_TOPIC, input_topic=INPUT_TOPIC, state_effort='applied',
             workers=None):
    """
    Read the state and input topics of a bag; return ``(Streams, storage)``.

    Parameters
    ----------
    path : str or path
        A rosbag2 directory (``metadata.yaml`` with sqlite3 or MCAP files) or an ``.mcap``.
    state_topic, input_topic : str
        Topic names (``sensor_msgs/msg/JointState`` both).
    state_effort : {'applied', 'ignore'}
        What a state's ``effort`` is, as the designer's parameter of that name: the input
        the plant applied on the step before (dc_plant), or measured torques to ignore.
    workers : int, optional
        Processes that deserialise (default: 2 where there are 2 CPUs). A bag of at least
        :data:`PARALLEL_MIN_MESSAGES` messages is split by log time: this process reads the
        first :data:`PARENT_SHARE` of the time span, a spawned one the rest. The result is
        the same for any number.

    Raises
    ------
    BagError
        The bag cannot be read (missing, truncated, corrupt), lacks a topic, or a topic has
        another type.

    """
    if state_effort not in ('applied', 'ignore'):
        raise ValueError("state_effort: expected 'applied' or 'ignore' but found %r"
                         % (state_effort,))
    path = os.fspath(path)
    if not os.path.exists(path):
        raise BagError('bag %s: no such file or directory' % path)
    if os.path.isfile(path) and path.lower().endswith('.db3'):
        raise BagError('bag %s: a sqlite3 bag is read from its directory (the one with '
                       'metadata.yaml): pass %s' % (path, os.path.dirname(path) or '.'))
    applied = state_effort == 'applied'
    try:
        with Reader(path) as reader:
            for topic in (state_topic, input_topic):
                found = [c for c in reader.connections if c.topic == topic]
                if not found:
                    raise BagError('bag %s: no topic %s (topics: %s)' % (
                        path, topic, ', '.join(sorted({c.topic for c in reader.connections}))
                        or 'none'))
                for connection in found:
                    if connection.msgtype != JOINT_STATE:
                        raise BagError('bag %s: topic %s has type %s; expected %s'
                                       % (path, topic, connection.msgtype, JOINT_STATE))
            count, first, last = reader.message_count, reader.start_time, reader.end_time
        workers = min(2, os.cpu_count() or 1) if workers is None else int(workers)
        if workers > 1 and count >= PARALLEL_MIN_MESSAGES and last > first:
            split = first + int(PARENT_SHARE * (last - first))
            pool = spawn_pool(1)
            try:
                later = pool.submit(read_part, path, state_topic, input_topic, applied, split,
                                    None)
                streams = join_parts(read_part(path, state_topic, input_topic, applied, None,
                                               split), later.result())
            finally:
                pool.shutdown(wait=False, cancel_futures=True)  # it exits on its own
        else:
            streams = read_part(path, state_topic, input_topic, applied, None, None)
    except BagError:
        raise
    except Exception as error:  # rosbags, sqlite and the decoders raise many types
        raise BagError('bag %s: cannot read it (%s: %s)' % (path, type(error).__name__,
                                                            error)) from None
    return streams, _storage_of(path)


def _storage_of(path):
    if os.path.isdir(path):
        names = os.listdir(path)
        return 'mcap' if any(name.endswith('.mcap') for name in names) else 'sqlite3'
    return 'mcap' if path.endswith('.mcap') else 'sqlite3'


def read_part(path, state_topic, input_topic, effort_is_applied, start, stop):
    """
    Deserialise both topics between log times ``start`` and ``stop`` (``None``: open).

    Returns :class:`Streams` with :class:`~dc_designer.recording.pairing.Ragged` vectors
    and orders counted from 0 in this part, in the bag's order (by log time).
    """
    deserialize = _typestore().deserialize_cdr
    state_stamps, states, applied, state_order = [], [], [], []
    input_stamps, inputs, input_order = [], [], []
    empty = np.empty(0)
    with Reader(path) as reader:
        state_ids = {c.id for c in reader.connections if c.topic == state_topic}
        chosen = [c for c in reader.connections if c.topic in (state_topic, input_topic)]
        for order, (connection, _, raw) in enumerate(
                reader.messages(connections=chosen, start=start, stop=stop)):
            message = deserialize(raw, JOINT_STATE)
            if connection.id in state_ids:
                state_stamps.append(stamp_ns(message.header))
                states.append(message.position)
                applied.append(message.effort if effort_is_applied else empty)
                state_order.append(order)
            else:
                input_stamps.append(stamp_ns(message.header))
                inputs.append(message.effort)
                input_order.append(order)
    return Streams(np.array(state_stamps, dtype=np.int64), ragged(states), ragged(applied),
                   np.array(state_order, dtype=np.int64),
                   np.array(input_stamps, dtype=np.int64), ragged(inputs),
                   np.array(input_order, dtype=np.int64))


def join_parts(first, second):
    """Join two :class:`Streams` read from consecutive log-time ranges (``first`` earlier)."""
    offset = len(first.state_order) + len(first.input_order)
    return Streams(np.concatenate([first.state_stamps, second.state_stamps]),
                   concatenate(first.states, second.states),
                   concatenate(first.applied, second.applied),
                   np.concatenate([first.state_order, second.state_order + offset]),
                   np.concatenate([first.input_stamps, second.input_stamps]),
                   concatenate(first.inputs, second.inputs),
                   np.concatenate([first.input_order, second.input_order + offset]))


def dataset_from_bag(path, n_x=None, n_u=None, state_topic=STATE_TOPIC,
                     input_topic=INPUT_TOPIC, state_effort='applied', workers=None, **pairing):
    """
    Read a bag and pair it as the designer node would; return ``(data, BagReport)``.

    ``data`` has ``X``, ``U``, ``X_next`` and ``stamps`` like
    :func:`~dc_designer.recording.datafiles.load_dataset`; ``pairing`` options go to
    :func:`~dc_designer.recording.pairing.pair_streams` (``step_ns``, ``step_tolerance``,
    ``late_horizon``, bounds). The bag is complete: what is still pending at its end is
    settled (a pair waiting for the next state's verdict is kept by the arrival rule, a lone
    state or input is unpaired). Raises :class:`BagError` when the bag gives no pair.
    """
    streams, storage = read_bag(path, state_topic, input_topic, state_effort, workers)
    result = pair_streams(streams, n_x=n_x, n_u=n_u, complete=True, **pairing)
    snapshot = result.snapshot
    report = BagReport(os.fspath(path), storage, len(streams.state_stamps),
                       len(streams.input_stamps), len(snapshot.stamps), result.method,
                       result.why_replayed, result.counts, result.refusals)
    if not len(snapshot.stamps):
        raise BagError('bag %s: no state-input pair (%d states on %s, %d inputs on %s; %s)'
                       % (path, report.states, state_topic, report.inputs, input_topic,
                          skipped_sentence(report)))
    data = {'X': snapshot.X, 'U': snapshot.U, 'X_next': snapshot.X_next,
            'stamps': snapshot.stamps}
    return data, report


def skipped_sentence(report):
    """Return what a bag's pairing skipped, with counts, as one line."""
    counts = report.counts
    refused = ', '.join('%s %d' % item for item in sorted(report.refusals.items()))
    return ('skipped: unpaired %d (states %d, inputs %d), dropped late or not applied %d, '
            'refused %d%s' % (counts['unpaired'], counts['unpaired_states'],
                              counts['unpaired_inputs'], counts['dropped_late'],
                              counts['refused'], ' (%s)' % refused if refused else ''))


def report_json(report):
    """Return the :class:`BagReport` as a JSON-ready dict."""
    return dict(report._asdict(), counts=dict(report.counts), refusals=dict(report.refusals))


# -- writing ------------------------------------------------------------------------------

def _joint_state(typestore, stamp, names, position=(), effort=()):
    types = typestore.types
    seconds, nanoseconds = divmod(int(stamp), 1_000_000_000)
    time = types['builtin_interfaces/msg/Time'](sec=seconds, nanosec=nanoseconds)
    header = types['std_msgs/msg/Header'](stamp=time, frame_id='')
    return types[JOINT_STATE](header=header, name=list(names),
                              position=np.asarray(position, dtype=float),
                              velocity=np.empty(0), effort=np.asarray(effort, dtype=float))


def _gain_message(typestore, K, offset=None):
    """Return the policy as the ``/dc/gain`` message: :mod:`dc_common.gain_wire`'s fields."""
    types = typestore.types
    data, dims, data_offset = gain_to_fields(K, offset)
    dim = types['std_msgs/msg/MultiArrayDimension']
    layout = types['std_msgs/msg/MultiArrayLayout'](
        dim=[dim(label=label, size=size, stride=stride) for label, size, stride in dims],
        data_offset=data_offset)
    return types[GAIN_TYPE](layout=layout, data=np.asarray(data, dtype=float))


def export_messages(X, U, X_next, stamps, step_ns):
    """
    Return the ``/dc/state`` and ``/dc/input`` messages that represent a data set.

    Returns
    -------
    states : list of (stamp, x, effort)
        One per kept pair, plus a successor state where ``X_next`` is known and is not the
        next pair's state; ``effort`` is the input applied on the step before, or empty.
    inputs : list of (stamp, u)
    lost : int
        Successors that could not be written (their stamp is another pair's, a different
        state).

    """
    X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
    X_next = np.asarray(X_next, dtype=float)
    stamps = np.asarray(stamps, dtype=np.int64)
    order = np.argsort(stamps, kind='stable')
    states, inputs, lost = [], [], 0
    previous = None  # (stamp, u, successor or None) of the pair before
    for i in order:
        stamp, x, u = int(stamps[i]), X[i], U[i]
        effort = np.empty(0)
        if previous is not None and previous[2] is not None:
            if np.array_equal(previous[2], x) and stamp - previous[0] <= 1.5 * step_ns:
                effort = previous[1]
            elif previous[0] + step_ns < stamp:
                states.append((previous[0] + step_ns, previous[2], previous[1]))
            else:
                lost += 1
        states.append((stamp, x, effort))
        inputs.append((stamp, u))
        successor = X_next[i] if np.all(np.isfinite(X_next[i])) else None
        previous = (stamp, u, successor)
    if previous is not None and previous[2] is not None:
        states.append((previous[0] + step_ns, previous[2], previous[1]))
    return states, inputs, lost


def write_bag(path, X, U, X_next, stamps, step_ns, gains=(), metadata=None):
    """
    Write a data set as a rosbag2 directory in MCAP storage; return a summary dict.

    Parameters
    ----------
    path : str or path
        The bag directory to create (it must not exist).
    X, U, X_next, stamps
        The data set (``stamps`` int64 ns).
    step_ns : int
        The loop's step, for successor states.
    gains : sequence of dict
        Published gains: ``K`` and ``stamp`` (log time, ns) at least, and the affine
        policy's ``u_bar`` (absent or ``None``: a linear policy), written in the layout of
        :mod:`dc_common.gain_wire`; all their fields go to ``custom_data``
        (``dc_designer_gains``). Gains without a ``stamp`` are left out and counted.
    metadata : dict, optional
        More ``custom_data`` entries (strings).

    Raises
    ------
    BagError
        ``path`` exists, or the bag cannot be written.

    """
    path = os.fspath(path)
    if os.path.exists(path):
        raise BagError('bag %s: exists already; not overwriting' % path)
    X = np.asarray(X, dtype=float)
    U = np.asarray(U, dtype=float)
    n_x, n_u = X.shape[1], U.shape[1]
    if step_ns is None or int(step_ns) <= 0:
        raise BagError('bag %s: step_ns: expected a positive integer but found %r'
                       % (path, step_ns))
    states, inputs, lost = export_messages(X, U, X_next, stamps, int(step_ns))
    typestore = _typestore()
    serialize = typestore.serialize_cdr
    state_names = entry_names(STATE_NAME_PREFIX, n_x)
    input_names = entry_names(INPUT_NAME_PREFIX, n_u)
    written = [gain for gain in gains if gain.get('stamp') is not None]
    try:
        with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            state_connection = writer.add_connection(STATE_TOPIC, JOINT_STATE,
                                                     typestore=typestore)
            input_connection = writer.add_connection(INPUT_TOPIC, JOINT_STATE,
                                                     typestore=typestore)
            gain_connection = writer.add_connection(GAIN_TOPIC, GAIN_TYPE, typestore=typestore)
            events = [(stamp, 0, index) for index, (stamp, _, _) in enumerate(states)]
            events += [(stamp + INPUT_LOG_OFFSET_NS, 1, index)
                       for index, (stamp, _) in enumerate(inputs)]
            events += [(int(gain['stamp']), 2, index) for index, gain in enumerate(written)]
            events.sort()
            for log_time, kind, index in events:
                if kind == 0:
                    stamp, x, effort = states[index]
                    message = _joint_state(typestore, stamp, state_names, x, effort)
                    writer.write(state_connection, log_time, serialize(message, JOINT_STATE))
                elif kind == 1:
                    stamp, u = inputs[index]
                    message = _joint_state(typestore, stamp, input_names, effort=u)
                    writer.write(input_connection, log_time, serialize(message, JOINT_STATE))
                else:
                    gain = written[index]
                    message = _gain_message(typestore, gain['K'], gain.get('u_bar'))
                    writer.write(gain_connection, log_time, serialize(message, GAIN_TYPE))
            writer.set_custom_data(GAINS_KEY, json.dumps(list(written), allow_nan=False))
            for key, value in (metadata or {}).items():
                writer.set_custom_data(key, str(value))
    except (WriterError, OSError, ValueError) as error:
        raise BagError('bag %s: cannot write it (%s: %s)' % (path, type(error).__name__,
                                                             error)) from None
    return {'path': path, 'storage': 'mcap', 'pairs': len(inputs), 'states': len(states),
            'inputs': len(inputs), 'gains': len(written),
            'gains_without_stamp': len(gains) - len(written), 'successors_lost': lost}
