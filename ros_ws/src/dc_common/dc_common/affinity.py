"""
CPU pinning of a node's process: the ``cpu_affinity`` parameter of the loop's nodes.

On a machine with few cores the control loop (plant and controller, which take turns in
lockstep) shares them with the designer's recording and its solver. Pinning the loop to one
CPU and everything else to the others keeps the solver from preempting a step
(``bench`` measures both; ``docs/results/speed.md``).

Linux only (``os.sched_setaffinity``). The affinity of a thread is its own: pinning the
calling thread alone would leave the middleware's threads, already started by the time a
node reads its parameters, where they were. :func:`pin_process` therefore sets every
thread of the process (``/proc/self/task``); threads and processes started later inherit
it from the thread that starts them. Pure: no rclpy.
"""

import os

PARAMETER = 'cpu_affinity'


def allowed_cpus():
    """Return the CPUs this process runs on now (its current affinity), as a sorted list."""
    return sorted(os.sched_getaffinity(0))


def machine_cpus():
    """
    Return the CPUs a ``cpu_affinity`` may name: the machine's, ``0 .. os.cpu_count() - 1``.

    Not the current affinity, which a process inherits from its parent (a pinned parent
    would otherwise forbid its children every other CPU); a CPU the process's cgroup does
    not allow is refused by :func:`pin_process` instead.
    """
    return list(range(os.cpu_count() or 1))


def parse_cpu_set(values, allowed=None):
    """
    Check a ``cpu_affinity`` value and return it as a set, or ``None`` for "no pinning".

    Parameters
    ----------
    values : sequence of int or None
        CPU indices; ``None`` or empty means leave the affinity alone.
    allowed : sequence of int, optional
        The CPUs that may be named (default: :func:`machine_cpus`).

    Raises
    ------
    ValueError
        Naming ``cpu_affinity`` and what was expected, for a non-integer, a repeated or an
        unavailable CPU.

    """
    if values is None or len(values) == 0:
        return None
    allowed = machine_cpus() if allowed is None else sorted(allowed)
    cpus = []
    for value in values:
        if isinstance(value, bool) or int(value) != value:
            raise ValueError('%s: expected CPU indices (integers) but found %r'
                             % (PARAMETER, value))
        cpus.append(int(value))
    if len(set(cpus)) != len(cpus):
        raise ValueError('%s: expected distinct CPU indices but found %s' % (PARAMETER, cpus))
    unavailable = sorted(set(cpus) - set(allowed))
    if unavailable:
        raise ValueError('%s: expected CPUs among the %d of this machine (%s) but found '
                         '%s' % (PARAMETER, len(allowed), ', '.join(map(str, allowed)),
                                 ', '.join(map(str, unavailable))))
    return set(cpus)


def pin_process(cpus):
    """
    Restrict every thread of this process to ``cpus``.

    Parameters
    ----------
    cpus : set of int
        Checked by :func:`parse_cpu_set`.

    Returns
    -------
    int
        The number of threads pinned (threads that ended meanwhile are skipped).

    Raises
    ------
    ValueError
        Naming ``cpu_affinity``, when the system refuses the set (e.g. CPUs outside the
        process's cgroup).

    """
    pinned = 0
    try:
        threads = [int(name) for name in os.listdir('/proc/self/task')]
    except OSError:
        threads = [0]
    for thread in threads:
        try:
            os.sched_setaffinity(thread, cpus)
            pinned += 1
        except ProcessLookupError:
            continue  # the thread ended between the listing and the call
        except OSError as error:
            raise ValueError('%s: the system refused CPUs %s (%s)'
                             % (PARAMETER, sorted(cpus), error)) from None
    return pinned
