"""The local pool when a worker process dies: the lost tasks run again, or a clear stop."""

import os
import signal

from dc_designer.experiments.parallel import MAX_POOL_RESTARTS, run_tasks, WorkerLostError
import pytest


def _die_once(marker_dir, value):
    """Kill this worker the first time ``value`` runs (a marker file remembers)."""
    marker = os.path.join(marker_dir, 'ran_%d' % value)
    if value == 3 and not os.path.exists(marker):
        open(marker, 'w').close()
        os.kill(os.getpid(), signal.SIGKILL)
    return value * value


def _die_always(value):
    if value == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    return value


def test_tasks_of_a_dead_worker_run_again_with_the_same_results(tmp_path, capfd):
    tasks = [(str(tmp_path), value) for value in range(8)]
    assert run_tasks(_die_once, tasks, workers=2) == [value * value for value in range(8)]
    assert 'a worker process died' in capfd.readouterr().err
    assert os.listdir(tmp_path) == ['ran_3']


def test_a_task_that_always_kills_its_worker_stops_the_run_naming_it():
    with pytest.raises(WorkerLostError, match=r'died %d times.*tasks \[.*2.*\] were not '
                       r'completed' % (MAX_POOL_RESTARTS + 1)):
        run_tasks(_die_always, [(value,) for value in range(4)], workers=2)
