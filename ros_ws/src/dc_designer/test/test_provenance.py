"""Where a data set came from, and the ``resume`` rule (``dc_designer.recording.provenance``)."""

import os

from dc_designer.core.config import DesignConfig
from dc_designer.recording.datafiles import load_dataset, save_dataset, set_aside
from dc_designer.recording.provenance import (identity, Provenance, PROVENANCE_KEY,
                                              resume_decision)
from dc_plant.model.models import make_model
import numpy as np
import pytest


def linear_identity(W=0.01):
    model = make_model('linear', A=[[1.0, 0.1], [0.0, 0.9]], B=[[0.0], [1.0]])
    return identity('linear', model, DesignConfig(W=[W, 0.0, 0.0, W]).weights(model))


def test_the_identity_holds_the_model_its_parameters_and_the_weights():
    ident = linear_identity()
    assert ident['model'] == 'linear' and ident['n_x'] == 2 and ident['n_u'] == 1
    assert ident['model_parameters'] == {'A': [[1.0, 0.1], [0.0, 0.9]], 'B': [[0.0], [1.0]]}
    assert ident['weights']['W'] == [[0.01, 0.0], [0.0, 0.01]]
    paper = make_model('paper_example')
    assert identity('paper_example', paper, DesignConfig().weights(paper))[
        'model_parameters'] == {}


def test_auto_resumes_only_the_same_experiment():
    stored = Provenance(identity=linear_identity())
    assert resume_decision('auto', stored, linear_identity()) == (
        True, 'same model, parameters, dimensions and weights')
    resume, why = resume_decision('auto', stored, linear_identity(W=0.02))
    assert not resume and why == 'it was recorded with another weights'
    resume, why = resume_decision('auto', None, linear_identity())
    assert not resume and 'no provenance' in why
    assert resume_decision('always', None, linear_identity())[0]
    assert not resume_decision('never', stored, linear_identity())[0]
    with pytest.raises(ValueError, match='resume: expected one of'):
        resume_decision('sometimes', stored, linear_identity())


def test_runs_gains_and_the_runs_a_design_used():
    record = Provenance(identity=linear_identity())
    assert record.start_run('t1', {'gamma': 1.0}) == 1
    record.note_pairs(100, 4000, 40)
    record.note_gain([[-0.1, -0.2]], 'certificate', at_pair=40, stamp=4000,
                     published_utc='2026-12-20T17:00:00+00:00')
    assert record.start_run('t2', {'gamma': 2.0}) == 2
    record.note_pairs(5000, 5900, 10)
    assert record.runs_of_newest(10) == [2]
    assert record.runs_of_newest(11) == [1, 2]
    record.note_gain([[-0.3, -0.4]], 'validation', at_pair=50, stamp=5900, u_bar=[0.25])
    assert record.gains == [{'published': 1, 'K': [[-0.1, -0.2]], 'u_bar': None,
                             'basis': 'certificate', 'run': 1, 'at_pair': 40, 'stamp': 4000,
                             'published_utc': '2026-12-20T17:00:00+00:00'},
                            {'published': 2, 'K': [[-0.3, -0.4]], 'u_bar': [0.25],
                             'basis': 'validation', 'run': 2, 'at_pair': 50, 'stamp': 5900,
                             'published_utc': None}]
    assert record.configuration == {'gamma': 2.0}


def test_pairs_of_unknown_origin_are_a_run_0():
    record = Provenance(identity=linear_identity())
    assert record.start_run('t', {}, unknown_pairs=25) == 1
    assert record.runs[0]['run'] == 0 and record.runs[0]['pairs'] == 25
    assert record.runs_of_newest(30) == [0]


def test_the_record_round_trips_through_the_data_file(tmp_path):
    record = Provenance(identity=linear_identity())
    record.start_run('2026-12-15T00:00:00+00:00', {'relax': 'none'})
    record.note_pairs(0, 900, 10)
    path = tmp_path / 'dataset.npz'
    save_dataset(path, np.zeros((10, 2)), np.zeros((10, 1)),
                 **{PROVENANCE_KEY: record.to_json()})
    again = Provenance.from_dataset(load_dataset(path))
    assert again == record
    assert Provenance.from_dataset({'X': np.zeros((1, 2))}) is None
    with pytest.raises(ValueError, match='provenance: expected the JSON record'):
        Provenance.from_dataset({PROVENANCE_KEY: np.array('{"runs": 3}')})


def test_set_aside_moves_the_file_and_keeps_it(tmp_path):
    path = tmp_path / 'dataset.npz'
    save_dataset(path, np.ones((3, 2)), np.ones((3, 1)))
    first = set_aside(path)
    save_dataset(path, np.ones((4, 2)), np.ones((4, 1)))
    second = set_aside(path)
    assert not path.exists() and first != second
    assert os.path.basename(first).startswith('dataset.set-aside-')
    assert first.endswith('.npz') and len(load_dataset(first)['X']) == 3
    assert len(load_dataset(second)['X']) == 4
