"""
Stopping the loop the ways a user does: every node exits 0 and prints no traceback.

* ``kill -INT <pid>``: one SIGINT to the node's process only (what
  :func:`~dc_designer.harness.processes.stop_all` sends).
* Ctrl-C at a terminal running one node: SIGINT to its whole process group, the designer's
  solver process included (each node runs in a session of its own here, as a foreground
  job would).
* Ctrl-C under ``ros2 launch``: the terminal's SIGINT to the group, then launch's own
  SIGINT to each node while it is shutting down.

The solver process leaves shutdown to its parent: it must end with the designer, silently.
"""

import os
import signal
import time

from dc_designer.harness.processes import descendants
from probes import alive, counter, K_START, LINEAR, LINEAR_W
import pytest

EXIT_WAIT_S = 15.0
# The plant reports once a second; a test process starved beside a full-speed lockstep loop
# once took more than 5 s to receive a report.
DIAGNOSTICS_WAIT_S = 30.0
CHILDREN_WAIT_S = 5.0
# name -> (signal the process group, seconds before one more SIGINT to each node or None)
WAYS = {
    'kill_pid': (False, None),
    'terminal_ctrl_c': (True, None),
    'launch_ctrl_c': (True, 0.05),
    'launch_ctrl_c_late': (True, 0.5),
}


def interrupt(processes, group, second_after_s):
    """Send SIGINT the way ``WAYS`` says to every process (group first, if asked)."""
    for process in processes:
        if group:
            os.killpg(process.pid, signal.SIGINT)
        else:
            process.signal(signal.SIGINT)
    if second_after_s is not None:
        time.sleep(second_after_s)
        for process in processes:
            if process.poll() is None:
                process.signal(signal.SIGINT)


@pytest.fixture(scope='class')
def stops(start_loop):
    """Run a loop at full speed and stop it each way of ``WAYS``; keep codes and logs."""
    runs = {}
    for index, (name, (group, second_after_s)) in enumerate(WAYS.items()):
        loop = start_loop(
            name,
            plant=dict(LINEAR, model='linear', W=LINEAR_W, mode='lockstep', seed=60 + index),
            controller={'K': K_START, 'seed': 70 + index},
            designer=dict(LINEAR, model='linear', W=LINEAR_W, V=[0.05], persist_every=0))
        first = counter(loop.diagnostics('dc_plant', DIAGNOSTICS_WAIT_S), 'step')
        loop.wait_for(lambda: counter(loop.diagnostics('dc_plant', DIAGNOSTICS_WAIT_S), 'step')
                      > first + 500, 60.0, 'the loop to run')
        children = {process.role: descendants(process.pid) for process in loop.processes}
        interrupt(loop.processes, group, second_after_s)
        codes = {process.role: process.wait(EXIT_WAIT_S) for process in loop.processes}
        # The designer's children (the solver and multiprocessing's resource tracker) end
        # once it has gone: the tracker on the end of its pipe, within moments.
        deadline = time.monotonic() + CHILDREN_WAIT_S
        while any(alive(pid) for pids in children.values() for pid in pids) and \
                time.monotonic() < deadline:
            time.sleep(0.05)
        left = [pid for pids in children.values() for pid in pids if alive(pid)]
        logs = {process.role: process.log_text() for process in loop.processes}
        loop.stop()  # whatever still runs (a failure) is stopped and reported
        runs[name] = {'codes': codes, 'children': children, 'left': left, 'logs': logs}
    return runs


@pytest.mark.parametrize('way', sorted(WAYS))
class TestSigintStop:
    """Every way of SIGINT in the middle of a lockstep loop: exit 0, no traceback."""

    def test_every_node_exits_0(self, stops, way):
        assert stops[way]['codes'] == {'plant': 0, 'controller': 0, 'designer': 0}

    def test_no_traceback_in_any_log(self, stops, way):
        for role, text in stops[way]['logs'].items():
            for mark in ('Traceback', 'KeyboardInterrupt'):
                assert mark not in text, (role, text[-3000:])

    def test_solver_process_ends_with_the_designer(self, stops, way):
        assert stops[way]['children']['designer'], 'the designer had no solver process'
        assert stops[way]['left'] == []
