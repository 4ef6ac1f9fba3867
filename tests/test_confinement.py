"""
DDS never leaves this machine: every path that starts rclpy or a process confines discovery.

The static tests read the project's Python files (AST): every ``rclpy.init`` follows a
statement that confines discovery to LOCALHOST, in its function or at import, and every
process start passes an environment confined the same way. The traced test runs a short
loop under ``strace`` in an environment that does *not* set the discovery range, so that
the nodes' own confinement is what keeps every UDP datagram on 127.0.0.1.
"""

import ast
import glob
import os
import re
import shutil
import signal
import subprocess
import sys

from dc_designer.harness.processes import (executable_path, find_install_root,
                                           loop_environment, NodeProcess, NODES,
                                           params_file_text, stop_all)
from probes import K_START, LINEAR, wait_log
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CONFINING_CALLS = ('confine_to_localhost', 'isolate_this_process', 'isolated_ros_env',
                   'loop_environment')
SPAWNING_CALLS = ('Popen', 'run', 'execve', 'execv', 'call', 'check_call', 'check_output')
NODE_MODULES = ('ros_ws/src/dc_plant/dc_plant/plant_node.py',
                'ros_ws/src/dc_controller/dc_controller/controller_node.py',
                'ros_ws/src/dc_designer/dc_designer/node/designer_node.py')


def _python_files():
    """Return the project's Python files that may start processes or rclpy."""
    patterns = ['ros_ws/src/*/dc_*/**/*.py', 'ros_ws/src/*/launch/*.py', 'tools/*.py',
                'tests/*.py']
    return sorted({path for pattern in patterns
                   for path in glob.glob(os.path.join(ROOT, pattern), recursive=True)})


def _call_name(node):
    func = node.func
    return func.attr if isinstance(func, ast.Attribute) else getattr(func, 'id', '')


def _confines(node):
    """Tell whether an AST node confines discovery to LOCALHOST."""
    if isinstance(node, ast.Call):
        if _call_name(node) in CONFINING_CALLS:
            return True
        if _call_name(node) in ('setdefault', 'SetEnvironmentVariable') and len(node.args) >= 2:
            name, value = node.args[0], node.args[1]
            return (isinstance(name, ast.Constant) and name.value ==
                    'ROS_AUTOMATIC_DISCOVERY_RANGE' and 'LOCALHOST' in ast.dump(value))
    if isinstance(node, ast.Assign):
        return any(isinstance(target, ast.Subscript) and isinstance(target.slice, ast.Constant)
                   and target.slice.value == 'ROS_AUTOMATIC_DISCOVERY_RANGE'
                   for target in node.targets) and 'LOCALHOST' in ast.dump(node.value)
    return False


def _scope_lines(tree):
    """
    Return ``{scope: lines of its confining statements}``.

    The scopes are the module (its top-level statements outside functions and classes,
    run at import) and every function.
    """
    scopes = {tree: [n.lineno for stmt in tree.body
                     if not isinstance(stmt, (ast.FunctionDef, ast.ClassDef))
                     for n in ast.walk(stmt) if _confines(n)]}
    for function in ast.walk(tree):
        if isinstance(function, (ast.FunctionDef, ast.AsyncFunctionDef)):
            scopes[function] = [n.lineno for n in ast.walk(function) if _confines(n)]
    return scopes


def _enclosing_functions(tree, node):
    return [scope for scope in ast.walk(tree)
            if isinstance(scope, (ast.FunctionDef, ast.AsyncFunctionDef))
            and scope.lineno <= node.lineno <= scope.end_lineno]


def _relative(path):
    return os.path.relpath(path, ROOT)


class TestNetworkConfinement:
    """DDS never leaves this machine: every entry point confines discovery to LOCALHOST."""

    def test_makefile_exports_localhost(self):
        text = open(os.path.join(ROOT, 'Makefile')).read()
        assert re.search(r'^export ROS_AUTOMATIC_DISCOVERY_RANGE \?= LOCALHOST$', text, re.M)

    def test_every_rclpy_init_is_confined(self):
        conftest = ast.parse(open(os.path.join(ROOT, 'tests', 'conftest.py')).read())
        assert _scope_lines(conftest)[conftest], 'tests/conftest.py must confine at import'
        checked = []
        for path in _python_files():
            tree = ast.parse(open(path).read(), path)
            scopes = _scope_lines(tree)
            in_tests = os.path.dirname(path) == os.path.join(ROOT, 'tests')
            for node in ast.walk(tree):
                if not (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
                        and node.func.attr == 'init'
                        and getattr(node.func.value, 'id', '') == 'rclpy'):
                    continue
                confined = in_tests or any(line < node.lineno for line in scopes[tree]) or any(
                    any(line < node.lineno for line in scopes[function])
                    for function in _enclosing_functions(tree, node))
                assert confined, '%s:%d: rclpy.init without confining discovery first' % (
                    _relative(path), node.lineno)
                checked.append(_relative(path))
        # The nodes, the probes, the live demo and the soak monitor start rclpy through
        # dc_common.runtime; the benchmark's timing node starts its own context.
        assert sorted(set(checked)) == ['ros_ws/src/dc_common/dc_common/runtime.py',
                                        'ros_ws/src/dc_designer/dc_designer/harness/bench.py']

    def test_every_process_start_passes_a_confined_environment(self):
        spawners = []
        for path in _python_files():
            tree = ast.parse(open(path).read(), path)
            scopes = _scope_lines(tree)
            for node in ast.walk(tree):
                if not (isinstance(node, ast.Call) and _call_name(node) in SPAWNING_CALLS
                        and isinstance(node.func, ast.Attribute)
                        and getattr(node.func.value, 'id', '') in ('subprocess', 'os')):
                    continue
                where = '%s:%d' % (_relative(path), node.lineno)
                spawners.append(where)
                env = [kw.value for kw in node.keywords if kw.arg == 'env']
                if _call_name(node) == 'execve':
                    env = node.args[2:3]
                assert env, '%s starts a process without an explicit environment' % where
                # Confined in the enclosing function, at import, or a loop environment
                # (NodeProcess gets it from loop_environment, which confines).
                confined = bool(scopes[tree]) or any(
                    scopes[function] for function in _enclosing_functions(tree, node)) or \
                    ast.unparse(env[0]) == 'self.env'
                assert confined, '%s: the environment is not confined to LOCALHOST' % where
        assert any('harness/processes.py' in where for where in spawners)
        assert any('run_demo.py' in where for where in spawners)

    def test_loop_environment_and_launch_file_confine(self):
        env = loop_environment(find_install_root(), base={})
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
        env = loop_environment(find_install_root(),
                               base={'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET'})
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET', 'an explicit opt-in stays'
        launch = ast.parse(open(os.path.join(
            ROOT, 'ros_ws/src/dc_designer/launch/live_loop.launch.py')).read())
        assert any(_confines(n) for n in ast.walk(launch))

    @pytest.mark.skipif(shutil.which('strace') is None, reason='strace is not installed')
    def test_nodes_confine_themselves_and_send_udp_to_localhost_only(self, tmp_path):
        strace = shutil.which('strace')
        root = find_install_root()
        env = loop_environment(root)
        probe = subprocess.run([strace, '-f', '-e', 'trace=sendto', 'true'], env=env,
                               capture_output=True, timeout=30)
        if probe.returncode != 0:
            pytest.skip('strace cannot trace here: %s' % probe.stderr[-300:])
        # Unset, so that each node's own confine_to_localhost is what is tested.
        del env['ROS_AUTOMATIC_DISCOVERY_RANGE']
        params = {
            'designer': dict(LINEAR, model='linear', persist_every=0,
                             output_dir=str(tmp_path / 'designer')),
            'controller': {'K': K_START},
            'plant': dict(LINEAR, model='linear', mode='lockstep', max_steps=200),
        }
        processes = []
        try:
            for role in ('designer', 'controller', 'plant'):
                path = tmp_path / ('%s.yaml' % role)
                path.write_text(params_file_text(NODES[role][2], params[role]))
                argv = [strace, '-f', '-qq', '-e', 'trace=sendto,sendmsg,connect',
                        '-e', 'signal=none', '-o', str(tmp_path / ('%s.strace' % role)),
                        sys.executable, executable_path(role, root), '--ros-args',
                        '--params-file', str(path)]
                processes.append(NodeProcess(role, argv, env,
                                             str(tmp_path / ('%s.log' % role))).start())
            wait_log(processes[-1], r'max_steps=200 reached', 120.0)
        finally:
            for process in processes:  # strace and its tracee share the process group
                if process.poll() is None:
                    os.killpg(process.pid, signal.SIGINT)
            stop_all(processes, timeout_s=10.0)
        destinations = []
        for role in NODES:
            text = (tmp_path / ('%s.strace' % role)).read_text()
            ipv4 = re.findall(r'sin_addr=inet_addr\("([^"]+)"\)', text)
            ipv6 = re.findall(r'inet_pton\(AF_INET6, "([^"]+)"', text)
            # Every IP address in the trace was parsed, and each node sent some (DDS
            # discovery is UDP), so the check below can fail.
            assert len(ipv4) == text.count('sa_family=AF_INET,'), role
            assert len(ipv6) == text.count('sa_family=AF_INET6,'), role
            assert ipv4 or ipv6, 'no IP traffic traced from the %s' % role
            destinations += ipv4 + ipv6
        assert set(destinations) <= {'127.0.0.1', '::1'}, sorted(set(destinations))
