"""
The Dask back end of :func:`dc_designer.experiments.parallel.run_tasks` (loaded on demand).

Tasks go to the cluster as they are (``client.submit(function, *task, pure=False)``): each
seeds itself, so the results are those of any other back end, bit for bit.
"""

import time

from dc_designer.experiments.parallel import (CONNECT_TIMEOUT_S, SCHEDULER_ENV,
                                              SchedulerError)
import distributed

POLL_S = 0.1


def run_on_dask(function, tasks, address, progress=None, units=None,
                connect_timeout_s=CONNECT_TIMEOUT_S):
    """
    Run ``function(*task)`` for every task on the Dask cluster at ``address``.

    Returns the results in task order; ``progress`` gets ``units[i]`` (default 1) when task
    ``i`` finishes. A task's exception is raised (the others are cancelled); a worker that
    dies has its tasks rescheduled by Dask.

    Raises
    ------
    SchedulerError
        No answer from ``address`` within ``connect_timeout_s``.

    """
    try:
        client = distributed.Client(address, timeout=connect_timeout_s, set_as_default=False)
    except (OSError, TimeoutError) as error:
        raise SchedulerError(
            'cannot reach the Dask scheduler at %s within %g s (%s): check that `dask '
            'scheduler` runs there and listens on that address, that the port is open from '
            'this host, and the address given (--scheduler or %s)'
            % (address, connect_timeout_s, error, SCHEDULER_ENV)) from None
    futures = []
    try:
        # pure=False: every task runs, even two with equal arguments.
        futures = [client.submit(function, *task, pure=False) for task in tasks]
        waiting = dict(enumerate(futures))
        while waiting:
            for index in [index for index, future in waiting.items() if future.done()]:
                waiting.pop(index).result()  # a task's exception surfaces here
                if progress:
                    progress.update(1 if units is None else units[index])
            time.sleep(POLL_S if waiting else 0.0)
        return client.gather(futures)
    except BaseException:
        for future in futures:
            future.cancel()
        raise
    finally:
        client.close()
