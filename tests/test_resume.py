"""
Data provenance and the ``resume`` rule, with real processes (docs/interfaces.md §7).

One linear loop; the designer is stopped (SIGINT: it persists on the way out) and started
again three times on the same ``output_dir``:

1. with the same parameters: a restart after a crash resumes its recording (run 2), and a
   redesign names the runs its data came from;
2. with another ``W``: a new experiment; ``resume: auto`` sets the old data set aside (moved,
   not deleted) and records afresh (run 1 of a new record);
3. with ``resume: never``: set aside again, whatever the provenance.
"""

import glob
import os
import signal

from dc_designer.recording.datafiles import load_dataset
from dc_designer.recording.provenance import Provenance
from probes import counter, K_START, LINEAR, LINEAR_W, persisted_samples, Probe, wait_log
import pytest

PERSIST_EVERY = 100
PAIRS_PER_RUN = 300
OTHER_W = [0.05, 0.0, 0.0, 0.05]


def stop_designer(loop):
    """SIGINT the designer and wait for it (it persists its data set on the way out)."""
    process = loop.process('designer')
    process.signal(signal.SIGINT)
    code = process.wait(30.0)
    assert code == 0, 'the designer exited with %r' % code


def samples(loop):
    # A message that arrives after the call: the observer's newest one may be that of the
    # designer stopped before a restart.
    return counter(loop.diagnostics('dc_designer'), 'samples')


def record(loop, at_least):
    loop.wait_for(lambda: samples(loop) >= at_least, 90.0, '%d pairs recorded' % at_least)


def stored_record(output_dir):
    return Provenance.from_dataset(load_dataset(os.path.join(output_dir, 'dataset.npz')))


@pytest.fixture(scope='class')
def resume_run(start_loop):
    designer = dict(LINEAR, model='linear', W=LINEAR_W, formulation='dc', gamma=0.1,
                    min_samples=20, persist_every=PERSIST_EVERY)
    # Every restart below passes loop.params['designer'], which holds the loop's output_dir.
    loop = start_loop(
        'resume',
        plant=dict(LINEAR, model='linear', W=LINEAR_W, mode='lockstep', seed=31,
                   input_timeout_s=10.0),
        controller={'K': K_START, 'seed': 32}, designer=designer, probe=Probe)
    output_dir = loop.params['designer']['output_dir']
    run = {'loop': loop, 'output_dir': output_dir}
    record(loop, PAIRS_PER_RUN)
    stop_designer(loop)
    run['persisted1'] = persisted_samples(output_dir)[0]
    run['record1'] = stored_record(output_dir)
    # 1. The same experiment: resumed.
    process = loop.restart('designer', 'same')
    run['restored'] = int(wait_log(process, r'restored (\d+) pairs', 60.0).group(1))
    run['run_line'] = wait_log(process, r'recording run (\d+)', 10.0).group(1)
    record(loop, run['persisted1'] + PAIRS_PER_RUN)
    run['success'], run['body'] = loop.probe.redesign(timeout_s=60.0)
    stop_designer(loop)
    run['record2'] = stored_record(output_dir)
    # 2. Another W: a new experiment, set aside (the same output_dir, the loop's).
    other = dict(loop.params['designer'], W=OTHER_W)
    process = loop.restart('designer', 'other', params=other)
    run['aside2'] = wait_log(process, r'not resuming .* \((.*)\): set aside as (\S+);', 60.0)
    run['run_line2'] = wait_log(process, r'recording run (\d+)', 10.0).group(1)
    record(loop, 50)
    stop_designer(loop)
    run['record3'] = stored_record(output_dir)
    run['dataset3'] = load_dataset(os.path.join(output_dir, 'dataset.npz'))
    # 3. resume: never, with the parameters of the data set on disk: set aside anyway.
    process = loop.restart('designer', 'never', params=dict(other, resume='never'))
    run['aside3'] = wait_log(process, r'not resuming .* \((.*)\): set aside as (\S+);', 60.0)
    run['set_aside'] = sorted(glob.glob(os.path.join(output_dir, 'dataset.set-aside-*.npz')))
    return run


class TestResume:
    """A restart resumes its own recording; a new experiment does not, and loses nothing."""

    def test_the_record_names_the_model_weights_and_the_run(self, resume_run):
        record = resume_run['record1']
        assert record.identity['model'] == 'linear'
        assert record.identity['model_parameters']['A'] == [[1.02, 0.1], [0.0, 0.95]]
        assert record.identity['weights']['W'] == [[0.02, 0.0], [0.0, 0.02]]
        assert [run['run'] for run in record.runs] == [1]
        first = record.runs[0]
        assert first['pairs'] == resume_run['persisted1'] > 0
        assert first['first_stamp'] < first['last_stamp']
        assert record.configuration['formulation'] == 'dc'

    def test_a_restart_of_the_same_experiment_resumes(self, resume_run):
        assert resume_run['restored'] == resume_run['persisted1']
        assert resume_run['run_line'] == '2'
        record = resume_run['record2']
        assert [run['run'] for run in record.runs] == [1, 2]
        assert record.runs[1]['first_stamp'] > record.runs[0]['last_stamp']
        assert resume_run['body']['data_runs'] == [1, 2], resume_run['body']

    def test_published_gains_are_in_the_record(self, resume_run):
        if resume_run['success']:
            gains = resume_run['record2'].gains
            assert len(gains) == 1 and gains[0]['run'] == 2
            assert gains[0]['K'] == resume_run['body']['K']
            assert gains[0]['basis'] == resume_run['body']['publish_basis'] == 'certificate'

    def test_a_new_experiment_is_set_aside_not_resumed(self, resume_run):
        why, aside = resume_run['aside2'].group(1), resume_run['aside2'].group(2)
        assert why == 'it was recorded with another weights'
        assert resume_run['run_line2'] == '1'
        # Recorded afresh: nothing from before the restart (the count of pairs that arrive
        # before a read races with the loop; the stamps do not).
        data, before = resume_run['dataset3'], resume_run['record2'].runs[-1]
        assert int(data['stamps'][0]) > before['last_stamp']
        assert int(data['counter_samples']) == data['X'].shape[0] == \
            resume_run['record3'].runs[0]['pairs']
        assert [run['run'] for run in resume_run['record3'].runs] == [1]
        assert resume_run['record3'].identity['weights']['W'] == [[0.05, 0.0], [0.0, 0.05]]
        assert aside in resume_run['set_aside']

    def test_resume_never_sets_aside_and_nothing_is_deleted(self, resume_run):
        assert resume_run['aside3'].group(1) == 'resume is never'
        # Both earlier data sets are kept, under their own names.
        assert len(resume_run['set_aside']) == 2
        totals = [persisted for persisted, _ in map(_samples_of, resume_run['set_aside'])]
        assert max(totals) >= resume_run['persisted1'] + 1


def _samples_of(path):
    data = load_dataset(path)
    return int(data['counter_samples']), int(data['X'].shape[0])
