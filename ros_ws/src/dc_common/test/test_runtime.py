"""The node runtime (:mod:`dc_common.runtime`): common parameters, spinning, stopping."""

import os
import signal
import subprocess
import sys
import threading
import time

from dc_common.parameters import check_values, flag, integer, ParameterError
from dc_common.ros_env import isolated_ros_env
from dc_common.runtime import (ActiveNode, check_declared, declare_common_parameters,
                               declare_unchecked, spin, StopRequest)
import pytest
import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.lifecycle import LifecyclePublisher
from rclpy.parameter import Parameter
from std_msgs.msg import String


def test_default_is_the_single_threaded_executor_and_no_pinning(ros_context):
    node = rclpy.create_node('runtime_default', context=ros_context)
    try:
        assert declare_common_parameters(node) == ('single', None)
    finally:
        node.destroy_node()


@pytest.mark.parametrize('name, value, words', [
    ('executor', 'bogus', "executor: expected one of 'single', 'events' but found 'bogus'"),
    ('executor', 3, "executor: expected one of 'single', 'events' but found 3"),
    ('cpu_affinity', [0, 0], 'cpu_affinity: expected distinct CPU indices'),
    ('cpu_affinity', [4096], 'cpu_affinity: expected CPUs among the'),
])
def test_a_bad_common_parameter_is_a_parameter_error_naming_it(
        ros_context, name, value, words):
    node = rclpy.create_node('runtime_bad', context=ros_context,
                             parameter_overrides=[Parameter(name, value=value)])
    try:
        with pytest.raises(ParameterError) as raised:
            declare_common_parameters(node)
        assert raised.value.name == name
        assert words in str(raised.value)
    finally:
        node.destroy_node()


def test_declared_unchecked_any_value_stands_until_the_check_then_the_descriptors_do(
        ros_context):
    schema = (integer('count', 3, 'a count', minimum=1),
              flag('wait', True, 'a flag', read_only=True))
    node = rclpy.create_node('runtime_unchecked', context=ros_context,
                             parameter_overrides=[Parameter('count', value=0)])
    try:
        assert declare_unchecked(node, schema) == ('single', None)
        with pytest.raises(ParameterError) as raised:
            check_declared(node, schema, lambda values: check_values(schema, values))
        assert raised.value.name == 'count'
        # Before a check passes nothing is read-only and no range holds: fix, check again.
        assert all(result.successful for result in node.set_parameters(
            [Parameter('count', value=2), Parameter('wait', value=False)]))
        checked = check_declared(node, schema, lambda values: check_values(schema, values))
        assert checked == {'count': 2, 'wait': False}
        assert not node.set_parameters([Parameter('wait', value=True)])[0].successful
        assert not node.set_parameters([Parameter('count', value=0)])[0].successful
        # Checked once more (a managed node configured again after a cleanup).
        assert check_declared(node, schema, lambda values: check_values(schema, values)) == \
            checked
    finally:
        node.destroy_node()


def test_an_active_node_publishes_on_its_lifecycle_publishers_from_their_creation(
        ros_context):
    node = ActiveNode('runtime_active', context=ros_context)
    received = []
    node.create_subscription(String, 'runtime_active', received.append, 10)
    publisher = node.create_lifecycle_publisher(String, 'runtime_active', 10)
    executor = SingleThreadedExecutor(context=ros_context)
    executor.add_node(node)
    try:
        assert isinstance(publisher, LifecyclePublisher) and publisher.is_activated
        deadline = time.monotonic() + 10.0
        while not received and time.monotonic() < deadline:
            publisher.publish(String(data='sent'))
            executor.spin_once(timeout_sec=0.05)
        assert [message.data for message in received[:1]] == ['sent']
    finally:
        executor.shutdown()
        node.destroy_node()


@pytest.mark.parametrize('kind', ['single', 'events'])
def test_spin_runs_callbacks_and_returns_when_the_stop_is_requested(ros_context, kind):
    node = rclpy.create_node('runtime_spin_%s' % kind, context=ros_context)
    ticks, ticked, stop = [], threading.Event(), threading.Event()

    def tick():
        ticks.append(1)
        if len(ticks) >= 3:
            ticked.set()

    node.create_timer(0.01, tick)
    spinner = threading.Thread(target=spin, args=(node, kind, stop), daemon=True)
    spinner.start()
    try:
        assert ticked.wait(10.0), 'the %s executor ran no timer callback' % kind
        stop.set()
        spinner.join(5.0)
        assert not spinner.is_alive(), 'spin did not return after the stop request'
        assert ros_context.ok(), 'a stop request leaves the context to its owner'
    finally:
        stop.set()
        node.destroy_node()


def test_any_number_of_signals_is_one_stop_request():
    previous = {signum: signal.getsignal(signum) for signum in StopRequest.SIGNALS}
    try:
        stop = StopRequest()
        for signum in (signal.SIGINT, signal.SIGINT, signal.SIGTERM):
            os.kill(os.getpid(), signum)  # handled in this (main) thread, no exception
        assert stop.is_set()
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


SIGNAL_TARGET = """
import time
from dc_common.runtime import StopRequest

stop = StopRequest()
print('ready', flush=True)
end = time.monotonic() + 2.0
while time.monotonic() < end:  # bytecode, so handlers run between instructions
    pass
print('stop requested' if stop.is_set() else 'no stop', flush=True)
"""


def test_a_burst_of_signals_never_deadlocks_the_handler():
    # 5000 SIGINTs as fast as os.kill goes: many land while the previous handler runs, so
    # the next one runs inside it. A handler that took a lock (threading.Event.set) hung
    # here in 3 of 5 runs.
    for _ in range(3):
        target = subprocess.Popen([sys.executable, '-c', SIGNAL_TARGET],
                                  stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            assert target.stdout.readline().strip() == 'ready'
            for _ in range(5000):
                os.kill(target.pid, signal.SIGINT)
            output, _ = target.communicate(timeout=30)
        finally:
            if target.poll() is None:
                target.kill()
        assert target.returncode == 0, output
        assert output.strip() == 'stop requested', output


PROBE = """
import sys
from dc_common.runtime import declare_parameters, run_node
from rclpy.node import Node


class Probe(Node):
    NODE_NAME = 'runtime_probe'

    def __init__(self):
        super().__init__('runtime_probe')
        _, self.executor_kind, _ = declare_parameters(self, (), lambda values: None)
        self.create_timer(0.01, lambda: None)
        print('ready', flush=True)


run_node(Probe, sys.argv)
"""


def run_probe(domain_id, *arguments):
    """Start a node of ``run_node`` in a process of its own; return the Popen."""
    env = isolated_ros_env(dict(os.environ, ROS_DOMAIN_ID=str(domain_id)))
    return subprocess.Popen([sys.executable, '-c', PROBE, '--ros-args'] + list(arguments),
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def test_a_bad_common_parameter_ends_run_node_with_status_2_naming_it(domain_id):
    probe = run_probe(domain_id, '-p', 'executor:=fast')
    output, _ = probe.communicate(timeout=60)
    assert probe.returncode == 2, output
    assert "invalid parameter executor: expected one of 'single', 'events'" in output
    assert 'Traceback' not in output


@pytest.mark.parametrize('executor', ['single', 'events'])
@pytest.mark.parametrize('delay_s', [0.0, 0.02, 0.1, 0.3])
def test_a_second_sigint_during_the_stop_still_exits_0_quietly(domain_id, executor, delay_s):
    # The terminal's Ctrl-C, then the SIGINT ros2 launch forwards: at once, while the node
    # is torn down, or while the interpreter finalises.
    probe = run_probe(domain_id, '-p', 'executor:=%s' % executor)
    try:
        assert probe.stdout.readline().strip() == 'ready'
        probe.send_signal(signal.SIGINT)
        time.sleep(delay_s)
        if probe.poll() is None:
            probe.send_signal(signal.SIGINT)
        output, _ = probe.communicate(timeout=30)
    finally:
        if probe.poll() is None:
            probe.kill()
    assert probe.returncode == 0, output
    assert 'Traceback' not in output and 'KeyboardInterrupt' not in output, output
