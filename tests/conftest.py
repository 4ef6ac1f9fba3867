"""
Fixtures of the system tests: the loop's nodes as real processes over real DDS.

The environment is confined before any test initialises rclpy: discovery on this machine only
and a ROS domain id held by this test process. Every loop a test starts gets a fresh domain in
which no other node runs (:func:`dc_designer.harness.observer.observe_quiet_domain`), its
nodes start in the loop's one start-up order (:func:`dc_designer.harness.processes.start_loop`),
its node logs go to a temporary directory, and the logs of every loop of the failing test's
scope are attached to the failure report. Every wait is bounded.
"""

import importlib.util
import os
import signal
import time

from dc_common.contract import CONTROLLER_NODE, PLANT_NODE
from dc_common.ros_env import isolate_this_process
from dc_designer.harness.observer import observe_quiet_domain
from dc_designer.harness.processes import (find_install_root, LoopStartError, start_node,
                                           stop_all)
from dc_designer.harness.processes import start_loop as start_processes
import pytest

isolate_this_process()

STARTUP_TIMEOUT_S = 60.0
LOG_TAIL_CHARS = 6000

# Loops started and not yet reported, for the failure report (see pytest_runtest_makereport).
_LOOPS = []


class LiveLoop:
    """
    Designer, controller and plant as three processes, and an observer node in this one.

    Parameters
    ----------
    log_dir : str
        Directory for the parameter files, node logs and the designer's output.
    plant, controller, designer : dict
        Node parameters; the designer's ``output_dir`` defaults to ``log_dir/designer``.
    probe : callable, optional
        ``probe(domain_id, dt)`` returns a helper in the loop's domain (an object with
        ``close()`` and ``ready()``), made before any node starts; kept as :attr:`probe`
        and closed by :meth:`stop`.
    bridge : dict, optional
        Parameters of a ``dc_bridge`` started with the controller: the plant is then a
        ros2_control robot (``interface: ros2_control``) behind it.
    designer_last : bool
        Start the controller, then the plant, then (once ``probe.ready()`` holds, e.g. its
        reader matched the plant's writer) the designer, which the plant waits for
        (``wait_for_designer``): then the plant's first step waits for the probe too, for
        a test that must see every state from step 0.

    """

    def __init__(self, log_dir, plant, controller, designer, probe=None, designer_last=False,
                 bridge=None):
        self.log_dir = str(log_dir)
        self.install_root = find_install_root()
        self.env = None
        self.domain_id = None
        self.params = {'plant': dict(plant), 'controller': dict(controller),
                       'designer': dict(designer)}
        if bridge is not None:
            self.params['bridge'] = dict(bridge)
        self.params['designer'].setdefault('output_dir', os.path.join(self.log_dir,
                                                                      'designer'))
        self.processes = []
        self.replaced = []  # processes killed or stopped and started again (for the logs)
        self.stop_reports = None
        self.observer = None
        self._make_probe = probe
        self.probe = None
        self.designer_last = designer_last

    def start(self):
        """Start the observer (and the probe), then the nodes in the loop's start-up order."""
        _LOOPS.append(self)
        dt = float(self.params['plant'].get('dt', 0.1))
        # A fresh domain (held by this process) in which no other node is running.
        self.env, self.observer = observe_quiet_domain(self.install_root,
                                                       node_name='dc_system_test', dt=dt)
        self.env['ROS_LOG_DIR'] = os.path.join(self.log_dir, 'ros_log')
        # A node started without an output_dir must not touch the user's ~/.ros.
        self.env['ROS_HOME'] = os.path.join(self.log_dir, 'ros_home')
        self.domain_id = int(self.env['ROS_DOMAIN_ID'])
        if self._make_probe is not None:
            self.probe = self._make_probe(self.domain_id, dt)
        observer = self.observer
        if self.designer_last:
            ready = (lambda: observer.diagnostics_count(CONTROLLER_NODE)
                     and observer.diagnostics_count(PLANT_NODE))
        else:
            ready = observer.peers_ready
        started = {}
        try:
            start_processes(self.params, self.env, self.log_dir, self.install_root, ready,
                            timeout_s=STARTUP_TIMEOUT_S, started=started,
                            designer_last=self.probe.ready if self.designer_last else None)
        except LoopStartError as error:
            pytest.fail(str(error))
        finally:
            self.processes = list(started.values())
        return self

    def process(self, role):
        """Return the :class:`~dc_designer.harness.processes.NodeProcess` of ``role``."""
        return next(p for p in self.processes if p.role == role)

    def kill(self, role, timeout_s=10.0):
        """SIGKILL the process of ``role``, wait (bounded) for its end; return its exit code."""
        process = self.process(role)
        process.signal(signal.SIGKILL)
        code = process.wait(timeout_s)
        if code is None:
            pytest.fail('the %s process (pid %d) outlived SIGKILL for %g s'
                        % (role, process.pid, timeout_s))
        return code

    def restart(self, role, tag, params=None):
        """
        Start ``role`` again (after :meth:`kill`), logging to ``log_dir/tag/<role>.log``.

        ``params`` default to the role's parameters of the first start (so the designer
        keeps its ``output_dir``); the previous process is kept for the failure report.
        """
        old = self.process(role)
        if old.poll() is None:
            pytest.fail('restart(%r): the old process (pid %d) still runs' % (role, old.pid))
        self.processes.remove(old)
        self.replaced.append(old)
        process = start_node(role, self.params[role] if params is None else params, self.env,
                             os.path.join(self.log_dir, tag), self.install_root)
        self.processes.append(process)
        return process

    def check_alive(self):
        """Fail the test if a node process has exited."""
        for process in self.processes:
            code = process.poll()
            if code is not None:
                pytest.fail('the %s process exited with code %d' % (process.role, code))

    def wait_for(self, predicate, timeout_s, what):
        """Wait until ``predicate()`` holds (checking the processes); fail after timeout."""
        deadline = time.monotonic() + timeout_s
        while not predicate():
            self.check_alive()
            if time.monotonic() > deadline:
                pytest.fail('timed out after %g s waiting for %s' % (timeout_s, what))
            time.sleep(0.02)

    def diagnostics(self, name, timeout_s=5.0):
        """Return a diagnostics message of ``name`` that arrived after this call."""
        values = self.observer.fresh_diagnostics(name, timeout_s)
        if values is None:
            self.check_alive()
            pytest.fail('no diagnostics from %s within %g s' % (name, timeout_s))
        return values

    def stop(self):
        """Stop the processes (SIGINT, SIGTERM, SIGKILL; bounded) and the observer."""
        if self.stop_reports is None:
            self.stop_reports = stop_all(self.processes, timeout_s=10.0)
        if self.probe is not None:
            self.probe.close()
            self.probe = None
        if self.observer is not None:
            self.observer.close()
            self.observer = None
        return self.stop_reports

    def logs(self):
        """Return the tails of the node logs, one section per process."""
        parts = []
        for process in self.replaced + self.processes:
            parts.append('----- %s (pid %d, exit %s): %s -----\n%s'
                         % (process.role, process.pid, process.poll(), process.log_path,
                            process.log_text(max_chars=LOG_TAIL_CHARS)))
        return '\n'.join(parts) or '(no process started)'


@pytest.fixture(scope='session')
def golden_tool():
    """Return ``tools/golden.py`` as a module: the goldens' comparison and tolerances."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    spec = importlib.util.spec_from_file_location('golden_tool',
                                                  os.path.join(root, 'tools', 'golden.py'))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope='class')
def start_loop(tmp_path_factory):
    """
    Return ``start(name, plant=..., controller=..., designer=...)`` starting a :class:`LiveLoop`.

    ``probe=`` and ``designer_last=`` are passed on to :class:`LiveLoop`. Every loop started
    is stopped at the end of the test class.
    """
    loops = []

    def start(name, plant, controller, designer, probe=None, designer_last=False, bridge=None):
        loop = LiveLoop(tmp_path_factory.mktemp(name), plant, controller, designer,
                        probe=probe, designer_last=designer_last, bridge=bridge)
        loops.append(loop)
        return loop.start()

    yield start
    for loop in loops:
        loop.stop()
        if loop in _LOOPS:
            _LOOPS.remove(loop)


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    """Attach the node logs of the loops alive in this test's scope to a failure."""
    outcome = yield
    report = outcome.get_result()
    if report.failed and _LOOPS:
        for index, loop in enumerate(_LOOPS):
            report.sections.append(('node logs, loop %d (domain %s, %s)'
                                    % (index + 1, loop.domain_id, loop.log_dir), loop.logs()))
