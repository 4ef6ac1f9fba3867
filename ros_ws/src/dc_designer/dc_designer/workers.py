"""
Worker processes tied to their parent's lifetime.

A ``ProcessPoolExecutor`` worker outlives a parent killed by SIGKILL or by the default SIGTERM
handler (no clean-up runs), and goes on computing for nobody. :func:`watch_parent`, called in
a worker's initializer, ends the worker within a second of its parent's death. Used by the
designer node's solver process and by the worker pools of ``iterate`` and ``reproduce``.
"""

import os
import threading
import time

POLL_S = 1.0


def _watch(parent_pid, poll_s):
    while True:
        time.sleep(poll_s)
        if os.getppid() != parent_pid:
            os._exit(0)


def watch_parent(parent_pid, poll_s=POLL_S):
    """
    Exit this process (``os._exit(0)``) once ``parent_pid`` is no longer its parent.

    Parameters
    ----------
    parent_pid : int
        The pid of the process that started this one (``os.getpid()`` there).
    poll_s : float
        How often the parent is checked.

    """
    threading.Thread(target=_watch, args=(int(parent_pid), float(poll_s)), daemon=True,
                     name='watch_parent').start()
