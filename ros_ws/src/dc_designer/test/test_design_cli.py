"""The ``design`` CLI as a user runs it: installed executable, exit codes, JSON."""

import json
import os
import shutil
import subprocess
import sys

from dc_designer.experiments.design_cli import main
from dc_designer.recording.datafiles import save_dataset
from dc_designer.recording.provenance import Provenance, PROVENANCE_KEY
import numpy as np
import pytest


def design_executable():
    """Return the installed ``design`` script when the workspace is built, else ``None``."""
    prefix = os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
    for root in prefix:
        path = os.path.join(root, 'lib', 'dc_designer', 'design')
        if os.path.isfile(path):
            return path
    return shutil.which('design')


def write_foreign_npz(path, X, U):
    """Write a data file with plain numpy (not our writer), as another tool would."""
    np.savez(path, X=X, U=U, note=np.array('written by a third party'))


@pytest.fixture
def linear_data(tmp_path):
    rng = np.random.default_rng(0)
    path = tmp_path / 'linear.npz'
    write_foreign_npz(path, rng.normal(size=(60, 2)), rng.normal(size=(60, 1)))
    return path


@pytest.fixture
def paper_protocol_data(tmp_path):
    rng = np.random.default_rng(1)
    path = tmp_path / 'grid.npz'
    write_foreign_npz(path, rng.normal(size=(500, 2)) * np.sqrt(0.5),
                      rng.normal(size=(500, 1)) * np.sqrt(0.5))
    return path


LINEAR = ['--model', 'linear', '--A', '1.1,0.2,0,0.9', '--B', '0,1', '--W', '0.05,0,0,0.05']


def test_gain_exit_zero_and_json(linear_data, capsys):
    assert main([str(linear_data), '--formulation', 'robust', '--json'] + LINEAR) == 0
    payload = json.loads(capsys.readouterr().out)
    assert payload['status'] == 'optimal' and payload['certified']
    assert np.shape(payload['K']) == (1, 2) and payload['n_samples'] == 60


def test_no_gain_exit_two_with_reason(paper_protocol_data, capsys):
    assert main([str(paper_protocol_data), '--formulation', 'robust']) == 2
    out = capsys.readouterr().out
    assert 'NO GAIN' in out and 'infeasible' in out


@pytest.mark.parametrize('extra, message', [
    (['--Q', '1,2,3'], 'Q: expected shape'),
    (['--R', 'abc'], '--R: expected comma-separated numbers'),
    (['--model', 'linear'], '--A and --B'),
])
def test_bad_input_exit_one(linear_data, capsys, extra, message):
    assert main([str(linear_data)] + extra) == 1
    assert message in capsys.readouterr().err


def test_bad_files_exit_one(tmp_path, capsys):
    assert main([str(tmp_path / 'missing.npz')]) == 1
    np.savez(tmp_path / 'nox.npz', U=np.zeros((3, 1)))
    assert main([str(tmp_path / 'nox.npz')]) == 1
    assert "expected an array 'X'" in capsys.readouterr().err
    np.savez(tmp_path / 'nan.npz', X=np.full((30, 2), np.nan), U=np.zeros((30, 1)))
    assert main([str(tmp_path / 'nan.npz')]) == 1


@pytest.mark.skipif(design_executable() is None, reason='workspace not built/sourced')
def test_installed_executable_round_trip(linear_data, paper_protocol_data):
    exe = design_executable()
    done = subprocess.run([sys.executable, exe, str(linear_data), '--json'] + LINEAR,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert json.loads(done.stdout)['certified'] is True
    done = subprocess.run([sys.executable, exe, str(paper_protocol_data), '--json'],
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and json.loads(done.stdout)['K'] is None


@pytest.mark.parametrize('arguments', [['--gamma', 'abc'], ['--gamma', '-1'], ['--seed', '-2'],
                                       ['--formulation', 'best'], []])
def test_a_bad_command_line_exits_1_not_the_no_gain_status(paper_protocol_data, arguments):
    data = [] if not arguments else [str(paper_protocol_data)]
    with pytest.raises(SystemExit) as raised:
        main(data + arguments)
    assert raised.value.code == 1


def test_a_designer_data_file_names_its_recording_runs(tmp_path, capsys):
    record = Provenance(identity={'model': 'linear'})
    record.start_run('t1', {})
    record.note_pairs(0, 100, 30)
    record.start_run('t2', {})
    record.note_pairs(200, 500, 30)
    rng = np.random.default_rng(0)
    path = tmp_path / 'dataset.npz'
    save_dataset(path, rng.normal(size=(60, 2)), rng.normal(size=(60, 1)),
                 **{PROVENANCE_KEY: record.to_json()})
    assert main([str(path), '--formulation', 'robust', '--json'] + LINEAR) == 0
    assert json.loads(capsys.readouterr().out)['data_runs'] == [1, 2]
    write_foreign_npz(path, rng.normal(size=(60, 2)), rng.normal(size=(60, 1)))
    assert main([str(path), '--formulation', 'robust', '--json'] + LINEAR) == 0
    assert json.loads(capsys.readouterr().out)['data_runs'] is None
