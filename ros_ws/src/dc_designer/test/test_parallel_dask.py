"""
The Dask back end of :func:`dc_designer.experiments.parallel.run_tasks` on a LocalCluster.

The cluster is confined: scheduler and workers on 127.0.0.1, no dashboard, one thread per
worker. The same trials run here, in the local process pool and on the cluster must give
bit-identical outcomes.
"""

import dataclasses

from dc_designer.experiments import protocol as paper_protocol
from dc_designer.experiments import sweep
from dc_designer.experiments.parallel import run_tasks
from dc_designer.experiments.reproduce import run_trials
from dc_designer.experiments.scheduler import scheduler_address, SchedulerError
import distributed
import numpy as np
import psutil
import pytest

TRIALS = 6


@pytest.fixture(scope='module')
def cluster():
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  host='127.0.0.1', dashboard_address='127.0.0.1:0',
                                  silence_logs=40) as local:
        yield local


def canonical(value):
    """
    Return ``value`` as nested tuples of exact bits (floats by ``float.hex``).

    Fields a dataclass does not compare (wall times) are left out.
    """
    if dataclasses.is_dataclass(value):
        return (type(value).__name__,) + tuple(
            (field.name, canonical(getattr(value, field.name)))
            for field in dataclasses.fields(value) if field.compare)
    if isinstance(value, np.ndarray):
        return ('array', str(value.dtype), value.shape, value.tobytes())
    if isinstance(value, (float, np.floating)):
        return float(value).hex()
    if isinstance(value, dict):
        return tuple(sorted(((repr(k), canonical(v)) for k, v in value.items()),
                            key=lambda item: item[0]))
    if isinstance(value, (list, tuple)):
        return tuple(canonical(item) for item in value)
    return value


def _square(value):
    return value * value


def test_results_in_task_order_with_progress_units(cluster):
    class Counter:
        total = 0

        def update(self, count):
            self.total += count
    counter = Counter()
    tasks = [(value,) for value in range(20)]
    assert run_tasks(_square, tasks, scheduler=cluster.scheduler_address, progress=counter,
                     units=[2] * 20) == [value * value for value in range(20)]
    assert counter.total == 40


def _fail_on_three(value):
    if value == 3:
        raise ValueError('task 3 refused its input')
    return value


def test_a_task_exception_on_the_cluster_is_raised_to_the_caller(cluster):
    with pytest.raises(ValueError, match='task 3 refused its input'):
        run_tasks(_fail_on_three, [(value,) for value in range(6)],
                  scheduler=cluster.scheduler_address)


def test_trials_are_bit_identical_on_every_back_end(cluster):
    protocol = paper_protocol.prepare_protocol('strict', 3, [10.0])
    here = run_trials(protocol, TRIALS, 1, None)
    pool = run_trials(protocol, TRIALS, 2, None)
    dask = run_trials(protocol, TRIALS, 2, None, scheduler=cluster.scheduler_address)
    assert canonical(here) == canonical(pool) == canonical(dask)
    assert len(dask) == TRIALS
    # The comparison sees the numbers: another seed's trials differ.
    other = run_trials(paper_protocol.prepare_protocol('strict', 4, [10.0]), TRIALS, 1, None)
    assert canonical(other) != canonical(here)


def test_a_sweep_on_the_cluster_gives_the_local_table(cluster, tmp_path):
    options = ['--models', 'paper_example', '--gammas', '10', '--relaxations', 'soft',
               '--vertices', 'jacobians', '--formulations', 'robust,dc', '--trials', '4',
               '--chunk', '1', '--quiet']
    assert sweep.main(['--out', str(tmp_path / 'here')] + options) == 0
    assert sweep.main(['--out', str(tmp_path / 'dask'), '--scheduler',
                       cluster.scheduler_address] + options) == 0
    arrived = [sweep.read_rows(tmp_path / name / 'trials.csv') for name in ('here', 'dask')]
    settled = [[{key: value for key, value in row.items() if key not in sweep.TIMING_COLUMNS}
                for row in rows] for rows in arrived]
    assert len(settled[0]) == 8 and settled[0] == settled[1]


def test_the_yardstick_search_on_the_cluster_gives_the_local_one(cluster):
    from dc_designer.experiments.yardstick import find_yardstick_multistart
    from dc_plant.model.models import make_model
    model = make_model('paper_example')
    settings = {'starts': 2, 'screen_trials': 20, 'screen_evaluations': 30, 'refine': 1,
                'refine_evaluations': 30, 'trials': 20, 'seed': 2}
    here = find_yardstick_multistart(model, [[-0.1, -1.8]], **settings)
    dask = find_yardstick_multistart(model, [[-0.1, -1.8]],
                                     scheduler=cluster.scheduler_address, **settings)
    assert dask.K.tobytes() == here.K.tobytes() and dask.cost == here.cost
    assert dask.grid == here.grid and dask.evaluations == here.evaluations


def test_iterate_seeds_on_the_cluster_are_the_local_ones(cluster):
    from dc_designer.experiments.iterate import IterateSettings, run_seeds
    settings = IterateSettings(seeds=2, redesigns=2, steps=200, relax='none',
                               k0=[[0.0, 0.0]])
    here = run_seeds(settings)
    dask = run_seeds(settings, scheduler=cluster.scheduler_address)
    assert canonical(dask) == canonical(here) and len(dask) == 2


def test_every_listening_socket_of_the_cluster_is_on_localhost(cluster):
    client = distributed.Client(cluster.scheduler_address, set_as_default=False)
    try:
        pids = set(client.run(lambda: __import__('os').getpid()).values())
    finally:
        client.close()
    assert cluster.scheduler_address.startswith('tcp://127.0.0.1:')
    assert len(pids) == 2
    listening = [connection for connection in psutil.net_connections(kind='inet')
                 if connection.status == psutil.CONN_LISTEN and connection.pid in pids]
    assert listening, 'the workers listen somewhere'
    assert {connection.laddr.ip for connection in listening} == {'127.0.0.1'}, listening


def test_unreachable_scheduler_is_a_clear_error_not_a_hang():
    with pytest.raises(SchedulerError, match=r'cannot reach the Dask scheduler at '
                       r'tcp://127\.0\.0\.1:9 within 1 s.*DC_DASK_SCHEDULER'):
        run_tasks(_square, [(1,)], scheduler='tcp://127.0.0.1:9', connect_timeout_s=1.0)


def test_a_tls_address_without_tls_settings_is_a_clear_error(monkeypatch):
    for name in ('CA_FILE', 'CLIENT__CERT', 'CLIENT__KEY'):
        monkeypatch.delenv('DASK_DISTRIBUTED__COMM__TLS__' + name, raising=False)
    with pytest.raises(SchedulerError, match=r'cannot connect to the Dask scheduler at '
                       r'tls://127\.0\.0\.1:9 .*TLS settings'):
        run_tasks(_square, [(1,)], scheduler='tls://127.0.0.1:9', connect_timeout_s=1.0)


def test_scheduler_address_comes_from_the_option_or_the_environment(monkeypatch):
    monkeypatch.delenv('DC_DASK_SCHEDULER', raising=False)
    assert scheduler_address(None) is None
    monkeypatch.setenv('DC_DASK_SCHEDULER', 'tcp://127.0.0.1:8786')
    assert scheduler_address(None) == 'tcp://127.0.0.1:8786'
    assert scheduler_address('tcp://127.0.0.1:1') == 'tcp://127.0.0.1:1'
