"""
Where the Dask scheduler is, and the error when it cannot be reached (no Dask import).

Both back ends of :func:`dc_designer.experiments.parallel.run_tasks` and every tool that
takes ``--scheduler`` read these; the Dask back end itself
(:mod:`dc_designer.experiments.cluster`) is loaded only for a cluster run.
"""

import os

SCHEDULER_ENV = 'DC_DASK_SCHEDULER'
# How long a client waits for the scheduler before it says it cannot reach it.
CONNECT_TIMEOUT_S = 10.0


class SchedulerError(RuntimeError):
    """The Dask scheduler could not be reached; the message says where and what to check."""


def scheduler_address(option=None):
    """Return the Dask scheduler to use: ``option``, else ``$DC_DASK_SCHEDULER``, else None."""
    return option or os.environ.get(SCHEDULER_ENV) or None
