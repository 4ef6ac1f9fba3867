"""The ``executor`` parameter of the loop's nodes (:mod:`dc_plant.executor`)."""

import os
import subprocess
import sys
import threading

from dc_plant.executor import declare_executor_parameter, spin
from dc_plant.ros_env import isolated_ros_env
import pytest
from rclpy.parameter import Parameter


def test_default_is_the_single_threaded_executor(ros_context):
    import rclpy

    node = rclpy.create_node('executor_default', context=ros_context)
    try:
        assert declare_executor_parameter(node) == 'single'
    finally:
        node.destroy_node()


@pytest.mark.parametrize('value', ['bogus', 3])
def test_bad_value_exits_with_status_2(ros_context, value):
    import rclpy

    node = rclpy.create_node('executor_bad', context=ros_context, parameter_overrides=[
        Parameter('executor', value=value)])
    try:
        with pytest.raises(SystemExit) as raised:
            declare_executor_parameter(node)
        assert raised.value.code == 2
    finally:
        node.destroy_node()


@pytest.mark.parametrize('kind', ['single', 'events'])
def test_spin_runs_callbacks_and_returns_on_shutdown(ros_context, kind):
    import rclpy

    node = rclpy.create_node('executor_spin_%s' % kind, context=ros_context)
    ticks = []
    ticked = threading.Event()

    def tick():
        ticks.append(1)
        if len(ticks) >= 3:
            ticked.set()

    node.create_timer(0.01, tick)
    spinner = threading.Thread(target=spin, args=(node, kind), daemon=True)
    spinner.start()
    try:
        assert ticked.wait(10.0), 'the %s executor ran no timer callback' % kind
    finally:
        ros_context.try_shutdown()
        spinner.join(10.0)
        assert not spinner.is_alive(), 'spin did not return after the shutdown'
        node.destroy_node()


def test_plant_executable_refuses_a_bad_executor_naming_it(domain_id):
    env = isolated_ros_env(dict(os.environ, ROS_DOMAIN_ID=str(domain_id)))
    completed = subprocess.run(
        [sys.executable, '-m', 'dc_plant.plant_node', '--ros-args', '-p', 'executor:=fast'],
        env=env, capture_output=True, text=True, timeout=60)
    assert completed.returncode == 2, completed.stderr
    output = completed.stdout + completed.stderr
    assert 'executor' in output and "'events'" in output
    assert 'Traceback' not in output
