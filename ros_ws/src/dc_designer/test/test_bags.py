"""rosbag2 in and out with real files: rosbags writes and reads, mcap-ros2 reads independently."""

import json
import os

from dc_common.contract import GAIN_TOPIC
from dc_common.gain_message import gain_message
from dc_common.gain_wire import policy_from_fields
from dc_designer.experiments import design_cli
from dc_designer.recording import bags
from dc_designer.recording.bags import (BagError, dataset_from_bag, export_messages,
                                        GAINS_KEY, read_bag, write_bag)
from dc_designer.recording.datafiles import save_dataset
from dc_designer.recording.provenance import Provenance
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
import numpy as np
import pytest
from rclpy.serialization import deserialize_message
from rosbags.rosbag2 import Reader, StoragePlugin, Writer
from rosbags.typesys import get_typestore, Stores
from std_msgs.msg import Float64MultiArray
from test_pairing import simulated_streams, STEP, streamed
import yaml

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
JOINT_STATE = 'sensor_msgs/msg/JointState'


def recorded_dataset(seed=0, steps=600):
    """Return a data set as the designer records it: the recorder over a simulated loop."""
    streams = simulated_streams(seed, steps=steps)
    (X, U, X_next, stamps), counters = streamed(streams)
    return X, U, X_next, stamps


def record_like_ros2_bag(path, streams, storage):
    """Write the streams as ``ros2 bag record`` does: log time = arrival, Jazzy types."""
    types = TYPESTORE.types
    events = sorted([(int(order), 0, i) for i, order in enumerate(streams.state_order)]
                    + [(int(order), 1, i) for i, order in enumerate(streams.input_order)])
    with Writer(path, version=9, storage_plugin=storage) as writer:
        state = writer.add_connection('/dc/state', JOINT_STATE, typestore=TYPESTORE)
        inputs = writer.add_connection('/dc/input', JOINT_STATE, typestore=TYPESTORE)
        for order, kind, i in events:
            stamp = int(streams.state_stamps[i] if kind == 0 else streams.input_stamps[i])
            header = types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=stamp // 10**9,
                                                           nanosec=stamp % 10**9),
                frame_id='')
            empty = np.empty(0)
            if kind == 0:
                message = types[JOINT_STATE](
                    header=header, name=['x1', 'x2'],
                    position=np.asarray(streams.states[i], dtype=float), velocity=empty,
                    effort=np.asarray(streams.applied[i], dtype=float))
            else:
                message = types[JOINT_STATE](header=header, name=['u1'], position=empty,
                                             velocity=empty,
                                             effort=np.asarray(streams.inputs[i], dtype=float))
            # Arrival order as log time, 1 ms apart (a receive clock).
            writer.write(state if kind == 0 else inputs, 10**15 + order * 10**6,
                         TYPESTORE.serialize_cdr(message, JOINT_STATE))


def mcap_file(bag):
    names = [name for name in os.listdir(bag) if name.endswith('.mcap')]
    assert len(names) == 1
    return os.path.join(bag, names[0])


@pytest.fixture
def exported(tmp_path):
    X, U, X_next, stamps = recorded_dataset()
    gains = [{'published': 1, 'K': [[-0.1, -1.0]], 'basis': 'certified',
              'stamp': int(stamps[200])},
             {'published': 2, 'K': [[-0.2, -1.5]], 'basis': 'validated',
              'stamp': int(stamps[400])},
             {'published': 3, 'K': [[0.0, 0.0]], 'basis': 'certified', 'stamp': None}]
    path = str(tmp_path / 'export')
    summary = write_bag(path, X, U, X_next, stamps, STEP, gains)
    return path, summary, (X, U, X_next, stamps), gains


def test_the_export_reads_back_message_for_message_with_the_mcap_reader(exported):
    path, summary, (X, U, X_next, stamps), gains = exported
    states, inputs, lost = export_messages(X, U, X_next, stamps, STEP)
    assert summary['gains'] == 2 and summary['gains_without_stamp'] == 1
    assert summary['pairs'] == len(X) and summary['states'] == len(states) and lost == 0
    got = {'/dc/state': [], '/dc/input': [], '/dc/gain': []}
    with open(mcap_file(path), 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            got[channel.topic].append((message.log_time, decoded))
    assert [len(got[topic]) for topic in got] == [len(states), len(inputs), 2]
    for (log_time, msg), (stamp, x, effort) in zip(got['/dc/state'], states):
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp == log_time
        assert list(msg.position) == list(x) and list(msg.effort) == list(effort)
        assert list(msg.name) == ['x1', 'x2']
    for (log_time, msg), (stamp, u) in zip(got['/dc/input'], inputs):
        assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == stamp
        assert log_time == stamp + 1 and list(msg.effort) == list(u)
    for (log_time, msg), gain in zip(got['/dc/gain'], gains[:2]):
        assert log_time == gain['stamp']
        assert [(d.label, d.size, d.stride) for d in msg.layout.dim] == \
            [('rows', 1, 2), ('cols', 2, 2)]
        assert list(msg.data) == list(np.ravel(gain['K']))
    with open(os.path.join(path, 'metadata.yaml')) as handle:
        metadata = yaml.safe_load(handle)
    information = metadata['rosbag2_bagfile_information']
    assert information['version'] == 9 and information['storage_identifier'] == 'mcap'
    assert json.loads(information['custom_data'][GAINS_KEY]) == gains[:2]
    with Reader(path) as reader:  # and rosbags, from the directory, the same messages
        assert reader.message_count == len(states) + len(inputs) + 2
        for connection, log_time, raw in reader.messages():
            if connection.topic == '/dc/state':
                msg = TYPESTORE.deserialize_cdr(raw, connection.msgtype)
                assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == log_time


def test_an_affine_policy_reads_back_from_the_export_with_its_u_bar(tmp_path):
    X, U, X_next, stamps = recorded_dataset(steps=300)
    # The gains as the designer records them (its provenance) and exports them.
    record = Provenance(identity={})
    record.start_run('now', {})
    record.note_gain([[-0.25, -0.75]], 'validation', 100, stamp=int(stamps[100]),
                     u_bar=np.array([0.125]))
    record.note_gain([[-0.5, -1.25]], 'certificate', 200, stamp=int(stamps[200]))
    path = str(tmp_path / 'affine')
    assert write_bag(path, X, U, X_next, stamps, STEP, record.gains)['gains'] == 2
    read = []
    with open(mcap_file(path), 'rb') as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            if channel.topic == GAIN_TOPIC:
                dims = [(d.label, d.size, d.stride) for d in decoded.layout.dim]
                read.append((dims, policy_from_fields(list(decoded.data), dims,
                                                      decoded.layout.data_offset, 2, 1)))
    (affine_dims, (K, u_bar)), (linear_dims, (K_linear, no_offset)) = read
    assert affine_dims == [('rows', 1, 3), ('cols_offset', 3, 3)]
    np.testing.assert_array_equal(K, [[-0.25, -0.75]])
    np.testing.assert_array_equal(u_bar, [0.125])
    assert linear_dims == [('rows', 1, 2), ('cols', 2, 2)] and no_offset is None
    np.testing.assert_array_equal(K_linear, [[-0.5, -1.25]])
    with open(os.path.join(path, 'metadata.yaml')) as handle:
        custom = yaml.safe_load(handle)['rosbag2_bagfile_information']['custom_data']
    assert [gain['u_bar'] for gain in json.loads(custom[GAINS_KEY])] == [[0.125], None]


def test_the_export_writes_the_gain_message_the_designer_publishes(tmp_path):
    # One encoder: rclpy reads from the bag the message the designer's publisher sends (the
    # serialised bytes themselves differ in CDR's unspecified padding).
    X, U, X_next, stamps = recorded_dataset(steps=200)
    policies = [([[-0.25, -0.75]], [0.125]), ([[1.0 / 3.0, -2.0]], None)]
    gains = [{'K': K, 'u_bar': u_bar, 'stamp': int(stamps[50 * (i + 1)])}
             for i, (K, u_bar) in enumerate(policies)]
    path = str(tmp_path / 'bytes')
    write_bag(path, X, U, X_next, stamps, STEP, gains)
    with Reader(path) as reader:
        written = [raw for connection, _, raw in reader.messages()
                   if connection.topic == GAIN_TOPIC]
    assert [deserialize_message(raw, Float64MultiArray) for raw in written] == \
        [gain_message(K, u_bar) for K, u_bar in policies]


def test_the_export_pairs_back_into_the_data_set_it_came_from(exported):
    path, summary, (X, U, X_next, stamps), _ = exported
    assert np.isnan(X_next[:, 0]).sum() > 10  # resets, lost states, withdrawn pairs
    for source in (path, mcap_file(path)):  # the directory and the bare .mcap
        data, report = dataset_from_bag(source)
        assert report.method == 'vectorised' and report.pairs == len(X)
        np.testing.assert_array_equal(data['X'], X)
        np.testing.assert_array_equal(data['U'], U)
        np.testing.assert_array_equal(data['X_next'], X_next)
        np.testing.assert_array_equal(data['stamps'], stamps)
        # Successors that are not a pair's state are written alone: unpaired, nothing else.
        assert report.counts['unpaired_inputs'] == report.counts['dropped_late'] == 0
        assert report.counts['refused'] == 0


@pytest.mark.parametrize('storage', [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
@pytest.mark.parametrize('seed', [1, 2])
def test_a_bag_recorded_like_ros2_bag_record_pairs_as_the_designer_does(
        tmp_path, capsys, storage, seed):
    streams = simulated_streams(seed, steps=500, swap=0.08, lag=0.02, duplicate=0.01)
    path = tmp_path / 'recorded'
    record_like_ros2_bag(path, streams, storage)
    data, report = dataset_from_bag(path)
    (X, U, X_next, stamps), counters = streamed(streams, complete=True)
    np.testing.assert_array_equal(data['X'], X)
    np.testing.assert_array_equal(data['U'], U)
    np.testing.assert_array_equal(data['X_next'], X_next)
    np.testing.assert_array_equal(data['stamps'], stamps)
    assert report.counts == counters
    assert report.storage == ('sqlite3' if storage == StoragePlugin.SQLITE3 else 'mcap')
    assert report.refusals.get('non_finite', 0) > 0 and report.refusals['duplicate'] > 0
    # And designed from: LQR about the origin of the paper's model on these pairs.
    assert design_cli.main([str(path), '--formulation', 'lqr', '--json']) == 0
    assert np.shape(json.loads(capsys.readouterr().out)['K']) == (1, 2)
    if storage == StoragePlugin.SQLITE3:
        database = next(path.glob('*.db3'))
        with pytest.raises(BagError, match='read from its directory'):
            read_bag(database)


def test_design_from_a_bag_is_the_design_from_the_same_data_file(tmp_path, capsys):
    X, U, X_next, stamps = recorded_dataset(seed=3, steps=400)
    rng = np.random.default_rng(0)
    X, X_next = 0.05 * X, 0.05 * X_next  # near the origin, where the paper's model is tame
    U = 0.2 * rng.normal(size=U.shape)
    bag = str(tmp_path / 'bag')
    write_bag(bag, X, U, X_next, stamps, STEP)
    save_dataset(tmp_path / 'data.npz', X, U, X_next, stamps)
    assert design_cli.main([bag, '--formulation', 'robust', '--json']) == 0
    from_bag = json.loads(capsys.readouterr().out)
    assert design_cli.main([str(tmp_path / 'data.npz'), '--formulation', 'robust',
                            '--json']) == 0
    from_file = json.loads(capsys.readouterr().out)
    assert from_bag['K'] == from_file['K'] and from_bag['n_samples'] == len(X)
    assert from_bag['bag']['pairs'] == len(X) and from_bag['bag']['method'] == 'vectorised'
    assert design_cli.main([bag, '--formulation', 'robust']) == 0
    text = capsys.readouterr().out
    assert 'bag %s (mcap)' % bag in text and 'skipped: unpaired' in text


def test_truncated_corrupt_and_foreign_bags_are_refused_clearly(exported, tmp_path, capsys):
    path = exported[0]
    content = open(mcap_file(path), 'rb').read()
    truncated = tmp_path / 'truncated.mcap'
    truncated.write_bytes(content[:len(content) // 2])
    corrupt = bytearray(content)
    for i in range(2000, len(corrupt) - 2000, 499):
        corrupt[i] ^= 0xA5
    broken = tmp_path / 'corrupt.mcap'
    broken.write_bytes(bytes(corrupt))
    for bad in (truncated, broken):
        with pytest.raises(BagError, match='bag %s: cannot read it' % bad):
            read_bag(bad)
        assert design_cli.main([str(bad)]) == design_cli.EXIT_BAD_INPUT
        assert 'design: bad input: bag %s: cannot read it' % bad in capsys.readouterr().err
    with pytest.raises(BagError, match='no topic /robot/state .*topics: /dc/gain, /dc/input, '
                       '/dc/state'):
        read_bag(path, state_topic='/robot/state')
    with pytest.raises(BagError, match='topic /dc/gain has type std_msgs/msg/Float64Multi'):
        read_bag(path, input_topic='/dc/gain')
    with pytest.raises(BagError, match='no such file'):
        read_bag(tmp_path / 'nothing.mcap')
    with pytest.raises(BagError, match='exists already'):
        write_bag(path, *exported[2], STEP)


@pytest.mark.parametrize('storage', [StoragePlugin.SQLITE3, StoragePlugin.MCAP])
def test_reading_in_two_processes_gives_the_same_pairs(tmp_path, monkeypatch, storage):
    streams = simulated_streams(4, steps=800, swap=0.08, lag=0.02)
    path = tmp_path / 'recorded'
    record_like_ros2_bag(path, streams, storage)
    alone, report_alone = dataset_from_bag(path, workers=1)
    monkeypatch.setattr(bags, 'PARALLEL_MIN_MESSAGES', 100)
    split, report_split = dataset_from_bag(path, workers=2)
    for key in ('X', 'U', 'X_next', 'stamps'):
        np.testing.assert_array_equal(split[key], alone[key])
    assert report_split == report_alone and report_split.pairs > 600
    (X, _, _, _), _ = streamed(streams, complete=True)
    np.testing.assert_array_equal(split['X'], X)
