"""The ``cpu_affinity`` parameter's pure part (``dc_common.affinity``), on this process."""

import os
import threading

from dc_common.affinity import allowed_cpus, parse_cpu_set, pin_process
import pytest


def test_empty_or_missing_means_no_pinning():
    assert parse_cpu_set(None) is None
    assert parse_cpu_set([]) is None


@pytest.mark.parametrize('values, message', [([0, 0], 'distinct'), ([0.5], 'integers'),
                                             ([True], 'integers'),
                                             ([10 ** 6], 'of this machine')])
def test_bad_values_name_the_parameter(values, message):
    with pytest.raises(ValueError, match='cpu_affinity.*%s' % message):
        parse_cpu_set(values, allowed=[0, 1])


def test_unavailable_cpus_are_named():
    with pytest.raises(ValueError, match='of this machine .0, 1. but found 3'):
        parse_cpu_set([1, 3], allowed=[0, 1])
    assert parse_cpu_set([1], allowed=[0, 1]) == {1}


def test_every_thread_is_pinned_and_new_threads_inherit():
    before = set(allowed_cpus())
    target = {min(before)}
    started = threading.Event()
    release = threading.Event()
    seen = {}

    def early():
        started.set()
        release.wait(5.0)
        seen['early'] = os.sched_getaffinity(0)

    thread = threading.Thread(target=early)
    thread.start()
    started.wait(5.0)
    try:
        assert pin_process(target) >= 2  # this thread and the one already running
        release.set()
        thread.join(5.0)
        late = threading.Thread(target=lambda: seen.update(late=os.sched_getaffinity(0)))
        late.start()
        late.join(5.0)
        assert seen == {'early': target, 'late': target}
        assert os.sched_getaffinity(0) == target
    finally:
        release.set()
        pin_process(before)
    assert set(allowed_cpus()) == before


def test_a_pinned_parent_does_not_narrow_what_may_be_named():
    # A process inherits its parent's affinity; the CPUs it may name are the machine's.
    before = set(allowed_cpus())
    try:
        pin_process({min(before)})
        assert parse_cpu_set([max(before)]) == {max(before)}
    finally:
        pin_process(before)
