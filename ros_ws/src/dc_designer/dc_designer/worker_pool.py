"""
Spawned worker processes tied to their parent: the one process pool of the package.

Every worker process (:func:`spawn_pool`: the experiments' pool, the bag reader's second
process, the designer node's solver process):

- ends within a second of its parent's death (:func:`watch_parent`): a worker of a parent
  killed by SIGKILL, or by the default SIGTERM handler, would otherwise go on computing for
  nobody;
- ignores SIGINT: a terminal's Ctrl-C reaches the whole foreground process group, and the
  parent decides how to stop (otherwise every worker would print a ``KeyboardInterrupt``
  traceback from ``multiprocessing``). SIGINT is ignored before the spawn, so the new
  interpreter starts with it ignored and there is no window before its initializer runs.

It imports nothing of the package, so every part (recording, experiments, node) may use it.
"""

import concurrent.futures
import contextlib
import multiprocessing
import os
import signal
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


def _init_worker(parent_pid, initializer, initargs):
    """Set up a worker: SIGINT ignored, tied to its parent, then ``initializer``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    watch_parent(parent_pid)
    if initializer is not None:
        initializer(*initargs)


@contextlib.contextmanager
def sigint_ignored():
    """Ignore SIGINT in this (main) thread for the block; a no-op in other threads."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def spawn_pool(workers, initializer=None, initargs=(), warm_up=None):
    """
    Return a ``ProcessPoolExecutor`` of ``workers`` spawned processes set up as above.

    ``warm_up``, if given, is submitted at once, so the processes start (with SIGINT
    ignored) before this returns.
    """
    context = multiprocessing.get_context('spawn')
    pool = concurrent.futures.ProcessPoolExecutor(
        max_workers=workers, mp_context=context, initializer=_init_worker,
        initargs=(os.getpid(), initializer, initargs))
    with sigint_ignored():
        # ProcessPoolExecutor spawns its processes on submission, in this thread.
        for _ in range(workers if warm_up is not None else 0):
            pool.submit(warm_up)
    return pool
