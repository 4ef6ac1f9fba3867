"""The local pool when a worker process dies: the lost tasks run again, or a clear stop."""

import os
import signal
import time

from dc_designer.experiments.parallel import (MAX_POOL_RESTARTS, report_progress, run_tasks,
                                              WorkerLostError)
import pytest


def _die_once(marker_dir, value):
    """Kill this worker the first time ``value`` runs (a marker file remembers)."""
    marker = os.path.join(marker_dir, 'ran_%d' % value)
    if value == 3 and not os.path.exists(marker):
        open(marker, 'w').close()
        os.kill(os.getpid(), signal.SIGKILL)
    return value * value


def _report_then_die_once(marker_dir, value):
    """Report two of three units, then (the first time, for value 1) die before the third."""
    report_progress(2)
    marker = os.path.join(marker_dir, 'ran_%d' % value)
    if value == 1 and not os.path.exists(marker):
        open(marker, 'w').close()
        time.sleep(1.0)  # the counts reach the parent before the worker dies
        os.kill(os.getpid(), signal.SIGKILL)
    report_progress(1)
    return value


class _Counter:
    def __init__(self):
        self.counts = []

    def update(self, count):
        self.counts.append(count)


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


def test_progress_of_a_task_run_again_is_counted_once(tmp_path):
    counter = _Counter()
    tasks = [(str(tmp_path), value) for value in range(4)]
    assert run_tasks(_report_then_die_once, tasks, workers=2, progress=counter) == [0, 1, 2, 3]
    # Each task has 3 units; the task that died had reported 2 of them before it ran again.
    assert sum(counter.counts) == 3 * len(tasks)
    assert all(count > 0 for count in counter.counts)


def test_results_reach_on_result_as_they_arrive_once_each(tmp_path):
    arrived = []
    tasks = [(str(tmp_path), value) for value in range(4)]
    results = run_tasks(_report_then_die_once, tasks, workers=2,
                        on_result=lambda index, result: arrived.append((index, result)))
    assert sorted(arrived) == [(index, index) for index in range(4)] and results == [0, 1, 2, 3]
