"""
The Dask back end of :func:`dc_designer.experiments.parallel.run_tasks` (loaded on demand).

Tasks go to the cluster as they are (``client.map`` of ``function(*task)``, ``pure=False``):
each seeds itself, so the results are those of any other back end, bit for bit.
"""

import functools
import importlib
import sys

from dc_designer.experiments.scheduler import CONNECT_TIMEOUT_S, SCHEDULER_ENV, SchedulerError
import distributed


def _star(function, task):
    """Return ``function(*task)`` (what a cluster task runs)."""
    return function(*task)


def _importable(function):
    """
    Return ``function`` as a worker can import it.

    A tool run as ``python -m MODULE`` has its functions in ``__main__``; cloudpickle would
    send those by value, with references to ``__main__`` a worker cannot resolve. The same
    function of ``MODULE`` (imported here under its name) goes by reference instead.
    """
    if getattr(function, '__module__', None) != '__main__':
        return function
    spec = getattr(sys.modules['__main__'], '__spec__', None)
    if spec is None or not spec.name or spec.name == '__main__':
        return function
    return getattr(importlib.import_module(spec.name), function.__qualname__)


def _client(address, connect_timeout_s):
    """Return a client of ``address``, or raise :class:`SchedulerError` saying what to check."""
    try:
        return distributed.Client(address, timeout=connect_timeout_s, set_as_default=False)
    except (OSError, TimeoutError) as error:
        raise SchedulerError(
            'cannot reach the Dask scheduler at %s within %g s (%s): check that `dask '
            'scheduler` runs there and listens on that address, that the port is open from '
            'this host, and the address given (--scheduler or %s)'
            % (address, connect_timeout_s, error, SCHEDULER_ENV)) from None
    except (TypeError, ValueError, RuntimeError) as error:
        # Dask's refusals of a connection it cannot make: a tls:// address without TLS
        # settings, a tcp:// one when encryption is required, an unknown scheme.
        raise SchedulerError(
            'cannot connect to the Dask scheduler at %s (%s: %s): check the address '
            "(--scheduler or %s) and, for tls://, Dask's TLS settings "
            '(DASK_DISTRIBUTED__COMM__TLS__CA_FILE, ..._CLIENT__CERT, ..._CLIENT__KEY; '
            'docs/interfaces.md section 9)'
            % (address, type(error).__name__, error, SCHEDULER_ENV)) from None


def worker_threads(address, connect_timeout_s=CONNECT_TIMEOUT_S):
    """Return the number of worker threads of the cluster at ``address`` (at least 1)."""
    client = _client(address, connect_timeout_s)
    try:
        return max(1, sum(client.nthreads().values()))
    finally:
        client.close()


def run_on_dask(function, tasks, address, progress=None, units=None,
                connect_timeout_s=CONNECT_TIMEOUT_S, on_result=None):
    """
    Run ``function(*task)`` for every task on the Dask cluster at ``address``.

    Returns the results in task order; ``progress`` gets ``units[i]`` (default 1) when task
    ``i`` finishes, and ``on_result(i, result)`` is called then. A task's exception is
    raised (the others are cancelled); a worker that dies has its tasks rescheduled by Dask.

    Raises
    ------
    SchedulerError
        No answer from ``address`` within ``connect_timeout_s``.

    """
    client = _client(address, connect_timeout_s)
    futures = []
    try:
        # One map: the tasks go to the scheduler in one message, not one round trip each.
        # pure=False: every task runs, even two with equal arguments.
        futures = client.map(functools.partial(_star, _importable(function)), list(tasks),
                             pure=False)
        positions = {future.key: index for index, future in enumerate(futures)}
        results = [None] * len(futures)
        # with_results: the results come in batches, not one round trip per future; a
        # task's exception is raised here.
        for future, result in distributed.as_completed(futures, loop=client.loop,
                                                       with_results=True):
            index = positions[future.key]
            results[index] = result
            if on_result:
                on_result(index, results[index])
            if progress:
                progress.update(1 if units is None else units[index])
        return results
    except BaseException:
        client.cancel(futures)
        raise
    finally:
        client.close()
