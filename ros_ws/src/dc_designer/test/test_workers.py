"""Worker processes end with their parent (``dc_designer.workers``)."""

import os
import signal
import subprocess
import sys
import textwrap
import time

# A parent that starts one pool worker (spawn, initializer watch_parent), prints the worker's
# pid and then waits; the worker runs a task that would take a minute.
PARENT = textwrap.dedent("""
    import concurrent.futures, multiprocessing, os, sys, time
    from dc_designer.workers import watch_parent

    def task():
        time.sleep(60)

    if __name__ == '__main__':
        context = multiprocessing.get_context('spawn')
        pool = concurrent.futures.ProcessPoolExecutor(
            max_workers=1, mp_context=context, initializer=watch_parent,
            initargs=(os.getpid(),))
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


def test_pool_worker_exits_when_its_parent_is_killed(tmp_path):
    script = tmp_path / 'parent.py'
    script.write_text(PARENT)
    parent = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                              text=True, env=dict(os.environ))
    try:
        workers = [int(pid) for pid in parent.stdout.readline().split()]
        assert workers and all(alive(pid) for pid in workers)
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
