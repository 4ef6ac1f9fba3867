"""
``reproduce`` on a real Dask cluster: ``dask scheduler`` and two ``dask worker`` processes.

Everything on 127.0.0.1 (the HTTP server of the scheduler, which runs its health and metrics
routes even with ``--no-dashboard``, too: ``--dashboard-address 127.0.0.1:0``), one thread per
worker, no nanny (a killed worker stays dead). The numbers must be the ones the same command
computes in one process:

* the trials sent to the cluster give the report of ``--workers 1``, field for field;
* a worker SIGKILLed in the middle of a run loses and duplicates nothing: Dask reschedules
  its tasks on the other worker and the report is again the undisturbed one;
* every socket the cluster listens on is on 127.0.0.1;
* a ``sweep`` sent to the cluster, interrupted (SIGINT) once some of its tasks are saved (one
  worker held stopped meanwhile, so some are not) and run again, computes only the missing
  tasks and gives the one-process table;
* an unreachable scheduler ends ``reproduce`` with status 1 and what to check, not a hang.
"""

import json
import os
import signal
import subprocess
import sys
import time

from dc_designer.harness.processes import find_install_root, loop_environment
import distributed
import psutil
import pytest

BIN = os.path.dirname(sys.executable)
# What a report may differ in between back ends: the wall time, the worker count and the
# scheduler's address.
RUN_FIELDS_IGNORED = ('elapsed_s', 'workers', 'scheduler')


def reproduce(env, *options, timeout=300):
    """Run ``reproduce`` with ``options``; return the completed process."""
    env = dict(env)
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    return subprocess.run([sys.executable, '-m', 'dc_designer.experiments.reproduce',
                           '--no-progress'] + list(options), env=env, capture_output=True,
                          text=True, timeout=timeout)


def sweep_rows(path):
    """Return a sweep table's rows without the wall-time columns."""
    from dc_designer.experiments.sweep import read_rows, TIMING_COLUMNS
    return [{key: value for key, value in row.items() if key not in TIMING_COLUMNS}
            for row in read_rows(path)]


def report(path):
    with open(path) as handle:
        data = json.load(handle)
    return {key: value for key, value in data.items() if key not in RUN_FIELDS_IGNORED}


@pytest.fixture(scope='module')
def cluster(tmp_path_factory):
    directory = tmp_path_factory.mktemp('dask')
    env = loop_environment(find_install_root())
    env.update(OMP_NUM_THREADS='1', OPENBLAS_NUM_THREADS='1', MKL_NUM_THREADS='1')
    scheduler_file = str(directory / 'scheduler.json')
    processes = [subprocess.Popen(
        [os.path.join(BIN, 'dask'), 'scheduler', '--host', '127.0.0.1', '--port', '0',
         '--no-dashboard', '--dashboard-address', '127.0.0.1:0',
         '--scheduler-file', scheduler_file],
        env=env, stdout=subprocess.DEVNULL, stderr=open(directory / 'scheduler.log', 'w'))]
    deadline = time.monotonic() + 60.0
    while not os.path.exists(scheduler_file):
        assert time.monotonic() < deadline, 'the scheduler wrote no scheduler file'
        time.sleep(0.1)
    time.sleep(0.5)  # the file is written before it is complete
    with open(scheduler_file) as handle:
        address = json.load(handle)['address']
    for index in range(2):
        processes.append(subprocess.Popen(
            [os.path.join(BIN, 'dask'), 'worker', address, '--nthreads', '1', '--no-nanny',
             '--host', '127.0.0.1', '--no-dashboard', '--dashboard-address', '127.0.0.1:0',
             '--name', 'worker%d' % index],
            env=env, stdout=subprocess.DEVNULL,
            stderr=open(directory / ('worker%d.log' % index), 'w')))
    client = distributed.Client(address, set_as_default=False, timeout=30)
    try:
        client.wait_for_workers(2, timeout=60)
    finally:
        client.close()
    yield {'address': address, 'env': env, 'dir': directory, 'processes': processes}
    for process in processes:
        process.send_signal(signal.SIGTERM)
    for process in processes:
        try:
            process.wait(timeout=3)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=5)


# The strict protocol's trials: a report computed once in one process, then on the cluster,
# undisturbed and with a worker killed.
STRICT = ('--mode', 'strict', '--trials', '8')


@pytest.fixture(scope='module')
def one_process_report(cluster):
    """Return the path of ``reproduce``'s :data:`STRICT` report computed in one process."""
    here = str(cluster['dir'] / 'here.json')
    done = reproduce(cluster['env'], *STRICT, '--json', here)
    assert done.returncode == 0, done.stderr
    return here


def test_the_cluster_gives_the_one_process_report(cluster, one_process_report):
    there = str(cluster['dir'] / 'there.json')
    done = reproduce(cluster['env'], *STRICT, '--scheduler', cluster['address'],
                     '--json', there)
    assert done.returncode == 0, done.stderr
    assert report(there) == report(one_process_report)
    assert report(there)['trials'] == 8
    with open(there) as handle:
        run = json.load(handle)
    # The trials were split for the cluster's two worker threads, and the report says where.
    assert (run['workers'], run['scheduler']) == (2, cluster['address'])


# Runs the module named by its first argument as ``python -m`` does, SIGINT's handler first
# set to Python's default (KeyboardInterrupt).
DEFAULT_SIGINT_SHIM = ('import runpy, signal, sys; '
                       'signal.signal(signal.SIGINT, signal.default_int_handler); '
                       'module = sys.argv.pop(1); '
                       "runpy.run_module(module, run_name='__main__', alter_sys=True)")
# One trial per task (--chunk 1).
SWEEP_TASKS = 6


def test_an_interrupted_sweep_on_the_cluster_resumes_to_the_local_table(cluster):
    directory = cluster['dir']
    # Learned vertices and the soft relaxation: about a second per trial, one per task.
    options = ['--models', 'paper_example', '--gammas', '1,10', '--relaxations', 'soft',
               '--vertices', 'learned', '--trials', '%d' % SWEEP_TASKS, '--chunk', '1',
               '--quiet']
    env = dict(cluster['env'])
    env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    # SIGINT at its default: a run started in the background of a non-interactive shell
    # (nohup, `make test &`) inherits SIGINT ignored, and Python then leaves it ignored.
    command = [sys.executable, '-c', DEFAULT_SIGINT_SHIM, 'dc_designer.experiments.sweep'] \
        + options
    done = subprocess.run(command + ['--out', str(directory / 'sweep_here')], env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    there = directory / 'sweep_there'
    # One worker is stopped (SIGSTOP) for the interrupted run: the tasks the scheduler gave
    # it stay unfinished, so the interrupt always leaves some to resume, however fast the
    # other worker runs and in whatever batches the results reach the client.
    stopped = cluster['processes'][2]
    stopped.send_signal(signal.SIGSTOP)
    try:
        run = subprocess.Popen(command + ['--out', str(there), '--scheduler',
                                          cluster['address']],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                               text=True)
        deadline = time.monotonic() + 120.0
        while not (there / 'parts').is_dir() or not os.listdir(there / 'parts'):
            assert run.poll() is None, 'the sweep ended before any part: %s' % (
                run.communicate(),)
            assert time.monotonic() < deadline, 'no task saved within 120 s'
            time.sleep(0.05)
        run.send_signal(signal.SIGINT)
        # The interrupted client cancels its tasks and closes; should that wait on the
        # stopped worker (seen once under heavy load), the worker goes on after 10 s: the
        # client stopped collecting results when it took the interrupt.
        deadline = time.monotonic() + 10.0
        while run.poll() is None and time.monotonic() < deadline:
            time.sleep(0.05)
    finally:
        stopped.send_signal(signal.SIGCONT)
    try:
        out, err = run.communicate(timeout=60)
    finally:
        if run.poll() is None:  # a failure: leave no client behind
            run.kill()
            run.wait(timeout=10)
    assert run.returncode == 130, err
    saved = len(os.listdir(there / 'parts'))
    assert 1 <= saved < SWEEP_TASKS, 'the interrupt left no task to resume: %d' % saved
    assert 'the same command resumes' in err
    done = subprocess.run(command + ['--out', str(there), '--scheduler', cluster['address']],
                          env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert '%d already in %s, computing %d' % (saved, there, SWEEP_TASKS - saved) in done.stderr
    assert sweep_rows(there / 'trials.csv') == sweep_rows(directory / 'sweep_here' /
                                                          'trials.csv')


def test_every_listening_socket_is_on_localhost(cluster):
    pids = {process.pid for process in cluster['processes'] if process.poll() is None}
    assert len(pids) == 3
    listening = [connection for connection in psutil.net_connections(kind='inet')
                 if connection.status == psutil.CONN_LISTEN and connection.pid in pids]
    assert {connection.pid for connection in listening} == pids, listening
    assert {connection.laddr.ip for connection in listening} == {'127.0.0.1'}, listening


def test_a_killed_worker_loses_and_duplicates_nothing(cluster, one_process_report):
    there = str(cluster['dir'] / 'killed.json')
    victim = cluster['processes'][1]
    client = distributed.Client(cluster['address'], set_as_default=False, timeout=30)
    try:
        address = next(address for address, worker in client.scheduler_info()['workers'].items()
                       if worker['name'] == 'worker0')
        env = dict(cluster['env'])
        env.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        run = subprocess.Popen([sys.executable, '-m', 'dc_designer.experiments.reproduce',
                                '--no-progress', *STRICT, '--scheduler', cluster['address'],
                                '--json', there], env=env,
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        # SIGKILL the worker as soon as the scheduler has given it a task of the run.
        deadline = time.monotonic() + 120.0
        while not client.processing(workers=[address]).get(address):
            assert run.poll() is None, 'the run ended before the worker had a task: %s' % (
                run.communicate(),)
            assert time.monotonic() < deadline, 'the worker got no task within 120 s'
            time.sleep(0.02)
        victim.send_signal(signal.SIGKILL)
        victim.wait(timeout=10)
        assert run.poll() is None, 'the run ended before the kill: %s' % (run.communicate(),)
    finally:
        client.close()
    out, err = run.communicate(timeout=300)
    assert run.returncode == 0, err
    assert report(there) == report(one_process_report)


def test_unreachable_scheduler_is_an_error_not_a_hang(cluster):
    started = time.monotonic()
    done = reproduce(cluster['env'], '--mode', 'strict', '--trials', '2', '--scheduler',
                     'tcp://127.0.0.1:9', timeout=60)
    assert done.returncode == 1
    assert 'cannot reach the Dask scheduler at tcp://127.0.0.1:9' in done.stderr
    assert time.monotonic() - started < 40.0
