"""
Independent tasks in worker processes, with progress: the one way the project runs them.

:func:`run_tasks` runs ``function(*task)`` for every task, in this process (``workers=1``),
in spawned worker processes, or on a Dask cluster (``scheduler='tcp://HOST:PORT'``, or the
environment variable ``DC_DASK_SCHEDULER``: :mod:`dc_designer.experiments.scheduler`), and
returns the results in task order; a task reports its progress with :func:`report_progress`,
which reaches the caller's ``progress`` from this process and the local pool; on Dask the
progress counts finished tasks (their ``units``). Results depend only on the tasks (each
seeds itself), never on the back end or the number of workers. Dask reschedules the tasks of
a worker that died; the local pool runs them again in new processes (at most
:data:`MAX_POOL_RESTARTS` times, then it stops naming them).

Every worker process is one of :func:`dc_designer.worker_pool.spawn_pool` (ended with its
parent, SIGINT ignored); this module adds the progress queue to it.
"""

import concurrent.futures
from concurrent.futures.process import BrokenProcessPool
import importlib
import multiprocessing
import queue
import sys

from dc_designer.experiments.scheduler import CONNECT_TIMEOUT_S
from dc_designer.worker_pool import sigint_ignored, spawn_pool

# New pools a run may start for the tasks of workers that died before it stops.
MAX_POOL_RESTARTS = 2
_DRAIN_S = 0.5
_reporter = None
# The index of the task a pool worker runs, sent with its progress counts.
_task_index = None


def _init_reporter(report_queue):
    """Send a pool worker's progress to ``report_queue``."""
    global _reporter
    _reporter = report_queue.put


def report_progress(count=1):
    """Report ``count`` finished units of work to the caller of :func:`run_tasks`."""
    if _reporter is None:
        return
    if _task_index is None:
        _reporter(count)
    else:
        _reporter((_task_index, count))


def _run_indexed(index, function, task):
    """Run ``function(*task)`` in a pool worker, its progress counted as task ``index``'s."""
    global _task_index
    _task_index = index
    try:
        return function(*task)
    finally:
        _task_index = None


class _Tally:
    """
    Progress counted once per task.

    A task run again (its worker died) counts only past what its earlier attempts
    reported, so the total never exceeds the work.
    """

    def __init__(self, update):
        self.update = update
        self.credited = {}
        self.attempt = {}

    def restart(self, indices):
        """Start new attempts of the tasks ``indices``."""
        for index in indices:
            self.attempt[index] = 0

    def add(self, index, count):
        """Record ``count`` units of task ``index``'s current attempt."""
        self.attempt[index] = self.attempt.get(index, 0) + count
        new = self.attempt[index] - self.credited.get(index, 0)
        if new > 0:
            self.credited[index] = self.attempt[index]
            if self.update:
                self.update(new)


def _drain(report_queue, tally):
    """Pass every queued ``(task, count)`` to ``tally``."""
    while True:
        try:
            index, count = report_queue.get_nowait()
        except queue.Empty:
            return
        tally.add(index, count)


class WorkerLostError(RuntimeError):
    """Worker processes died again and again; the message names the tasks not completed."""


def _cluster():
    """Return the Dask back end, :mod:`dc_designer.experiments.cluster`."""
    # Loaded only for a cluster run: importing distributed costs half a second, which the
    # designer node and its solver process (they use this module) need not pay.
    return importlib.import_module('dc_designer.experiments.cluster')


def parallelism(workers=1, scheduler=None, connect_timeout_s=CONNECT_TIMEOUT_S):
    """
    Return how many tasks can run at once: ``workers``, or the cluster's worker threads.

    Callers split their work by it (results never depend on the split).

    Raises
    ------
    SchedulerError
        The scheduler did not answer within ``connect_timeout_s``.

    """
    if scheduler is None:
        return max(1, int(workers))
    return _cluster().worker_threads(scheduler, connect_timeout_s)


def run_tasks(function, tasks, workers=1, progress=None, scheduler=None, units=None,
              connect_timeout_s=CONNECT_TIMEOUT_S, on_result=None):
    """
    Return ``[function(*task) for task in tasks]``, run in ``workers`` processes or on Dask.

    Parameters
    ----------
    function : callable
        A module-level function (it is pickled to the workers).
    tasks : list of tuple
        The arguments of each call.
    workers : int
        1: in this process; more: spawned processes (:func:`spawn_pool`).
    progress : dc_designer.experiments.progress.Progress, optional
        Receives what the tasks report with :func:`report_progress` (on Dask: ``units``
        of each finished task).
    scheduler : str, optional
        A Dask scheduler's address (``tcp://HOST:PORT``): the tasks run on its workers,
        ``workers`` is not used.
    units : list of int, optional
        The progress units of each task on Dask (default 1 each).
    connect_timeout_s : float
        How long to wait for the scheduler.
    on_result : callable, optional
        ``on_result(index, result)``, called in this process as each task's result arrives
        (in completion order), e.g. to save it at once; what it raises stops the run.

    Raises
    ------
    SchedulerError
        The scheduler did not answer within ``connect_timeout_s``.
    WorkerLostError
        Local worker processes died more than :data:`MAX_POOL_RESTARTS` times: the tasks of
        a dead worker run again in a new pool (their results are the same) until then.
    Exception
        The first exception a task raised (the other tasks are cancelled).

    """
    global _reporter
    if scheduler is not None:
        return _cluster().run_on_dask(function, tasks, scheduler, progress, units,
                                      connect_timeout_s, on_result)
    update = progress.update if progress else None
    if workers == 1:
        _reporter, previous = update, _reporter
        try:
            results = []
            for index, task in enumerate(tasks):
                results.append(function(*task))
                if on_result:
                    on_result(index, results[-1])
            return results
        finally:
            _reporter = previous
    report_queue = multiprocessing.get_context('spawn').Queue()
    tally = _Tally(update)
    results = [None] * len(tasks)
    remaining = list(range(len(tasks)))
    restarts = 0
    while remaining:
        tally.restart(remaining)
        lost = _run_in_pool(function, tasks, remaining, workers, report_queue, tally,
                            results, on_result)
        if not lost:
            break
        restarts += 1
        if restarts > MAX_POOL_RESTARTS:
            raise WorkerLostError(
                'a worker process died %d times (killed, or out of memory); tasks %s were '
                'not completed (their results would be missing, so there are none)'
                % (restarts, lost))
        print('run_tasks: a worker process died; running tasks %s again in new processes '
              '(the tasks seed themselves: same results)' % (lost,), file=sys.stderr)
        remaining = lost
    return results


def _run_in_pool(function, tasks, indices, workers, report_queue, tally, results, on_result):
    """Run ``tasks[i]`` for ``i`` in ``indices`` in a new pool; return the indices lost."""
    pool = spawn_pool(min(workers, len(indices)), initializer=_init_reporter,
                      initargs=(report_queue,))
    lost = []
    try:
        with sigint_ignored():
            futures = {pool.submit(_run_indexed, index, function, tasks[index]): index
                       for index in indices}
        pending = set(futures)
        while pending:
            done, pending = concurrent.futures.wait(pending, timeout=_DRAIN_S)
            for future in done:
                index = futures[future]
                try:
                    results[index] = future.result()  # a task's exception too
                except BrokenProcessPool:
                    lost.append(index)
                    continue
                if on_result:
                    on_result(index, results[index])
            _drain(report_queue, tally)
    except BaseException:
        pool.shutdown(wait=False, cancel_futures=True)
        raise
    pool.shutdown(wait=True)
    # A worker's counts go through its queue's feeder thread, which can still hold the last
    # ones when its result is in; it flushes them as the worker exits, so drain after that.
    _drain(report_queue, tally)
    return sorted(lost)
