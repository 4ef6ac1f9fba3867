"""The project's process pool (``dc_designer.experiments.parallel``)."""

import os
import signal
import subprocess
import sys
import textwrap
import time

from dc_designer.experiments.parallel import report_progress, run_tasks
from dc_designer.experiments.progress import Progress
import numpy as np
import pytest

# A parent that starts one pool worker (spawn_pool), prints the worker's pid and then
# waits; the worker runs a task that would take a minute.
PARENT = textwrap.dedent("""
    import time
    from dc_designer.worker_pool import spawn_pool

    def task():
        time.sleep(60)

    if __name__ == '__main__':
        pool = spawn_pool(1)
        pool.submit(task)
        time.sleep(3.0)
        print(' '.join(str(pid) for pid in pool._processes), flush=True)
        time.sleep(60)
""")


def alive(pid):
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:
        with open('/proc/%d/stat' % pid) as handle:
            return handle.read().split()[2] != 'Z'
    except FileNotFoundError:
        return False


def start_parent(tmp_path):
    script = tmp_path / 'parent.py'
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                              text=True, env=dict(os.environ))
    workers = [int(pid) for pid in parent.stdout.readline().split()]
    assert workers and all(alive(pid) for pid in workers)
    return parent, workers


def test_pool_worker_exits_when_its_parent_is_killed(tmp_path):
    parent, workers = start_parent(tmp_path)
    try:
        parent.send_signal(signal.SIGKILL)
        parent.wait(10)
        deadline = time.monotonic() + 10.0
        while any(alive(pid) for pid in workers) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(pid) for pid in workers), 'a worker outlived its parent'
    finally:
        if parent.poll() is None:
            parent.kill()
            parent.wait(10)


def test_pool_workers_leave_sigint_to_their_parent(tmp_path):
    # A terminal's Ctrl-C reaches the whole process group: the worker must not die of it
    # (nor print a traceback); the parent decides.
    parent, workers = start_parent(tmp_path)
    try:
        for pid in workers:
            os.kill(pid, signal.SIGINT)
        time.sleep(1.0)
        assert all(alive(pid) for pid in workers), 'a worker died of SIGINT'
    finally:
        parent.kill()
        parent.wait(10)


def square_with_progress(value, units):
    """Report ``units`` of progress; return ``value`` squared and this pid."""
    for _ in range(units):
        report_progress(1)
    return value * value, os.getpid()


def failing(value):
    """Return ``value``, raising for 3."""
    if value == 3:
        raise ValueError('three')
    return value


class Recorder(Progress):
    """A progress bar that writes nothing."""

    def __init__(self, total):
        super().__init__(total, enabled=False)


@pytest.mark.parametrize('workers', [1, 2])
def test_results_come_in_task_order_and_progress_arrives(workers):
    tasks = [(value, value % 3) for value in range(12)]
    progress = Recorder(sum(units for _, units in tasks))
    results = run_tasks(square_with_progress, tasks, workers, progress)
    assert [square for square, _ in results] == [value * value for value, _ in tasks]
    assert progress.done == progress.total
    pids = {pid for _, pid in results}
    assert (pids == {os.getpid()}) == (workers == 1)


@pytest.mark.parametrize('workers', [1, 2])
def test_a_failing_task_raises_its_exception(workers):
    with pytest.raises(ValueError, match='three'):
        run_tasks(failing, [(value,) for value in range(6)], workers)


def test_random_results_do_not_depend_on_the_number_of_workers():
    tasks = [(np.random.SeedSequence([0, index]),) for index in range(6)]
    one, two = (run_tasks(draw, tasks, workers) for workers in (1, 2))
    np.testing.assert_array_equal(one, two)


def draw(seed_sequence):
    """Return three normals drawn from ``seed_sequence``."""
    return np.random.default_rng(seed_sequence).normal(size=3)
