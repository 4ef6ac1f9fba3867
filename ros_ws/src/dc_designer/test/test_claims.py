"""
What a gain may claim (issue "say only what is proven"), on the paper example's closed loop.

The data: 4 closed loops of 500 steps from ``x0 = 0`` under the best linear gain found for
the paper example (``K = [-0.1026, -1.7815]``, stable in every one of 1000 trials), with the
model's ``W`` and ``V``. Two gains that diverge in every closed loop, ``[0, 3]`` and
``[2, 2]``, must get no certificate, no Lyapunov coverage and no passing validation, through
``design --gain`` and through the core functions the node, ``reproduce`` and ``iterate`` use;
the best gain is validated but, on this plant, not certifiable: a Lyapunov matrix found from
one point up covers only a few per cent of its own closed-loop Jacobians.
"""

import json

from dc_designer.core.acceptance import AcceptanceConfig, validate_gain
from dc_designer.core.certificate import certify
from dc_designer.core.config import DesignConfig
from dc_designer.core.design import judged_on_points
from dc_designer.core.judgement import judge_gain
from dc_designer.core.results import failed_design
from dc_designer.core.scope import certify_gain_scope
from dc_designer.experiments.design_cli import main
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest

BEST = [[-0.1026, -1.7815]]
DIVERGING = {'[0, 3]': [[0.0, 3.0]], '[2, 2]': [[2.0, 2.0]]}


@pytest.fixture(scope='module')
def closed_loop():
    model = make_model('paper_example')
    run = simulate_closed_loop(model, np.array(BEST), 500, np.random.default_rng(1),
                               x0=np.zeros(2), trials=4, bound=100.0)
    assert np.all(run.stable)
    return model, run.X[:, :-1].reshape(-1, 2), run.U.reshape(-1, 1)


@pytest.fixture
def data_file(closed_loop, tmp_path):
    _, X, U = closed_loop
    path = tmp_path / 'closed_loop.npz'
    np.savez(path, X=X, U=U)
    return path


@pytest.mark.parametrize('name', sorted(DIVERGING))
def test_a_diverging_gain_gets_nothing_from_the_core(closed_loop, name):
    model, X, U = closed_loop
    K = np.array(DIVERGING[name])
    config = DesignConfig()
    weights = config.weights(model)
    A, B = model.jacobians(X, U)
    # The coverage search of soft, fixedpoint and design --gain: no matrix for half.
    assert certify_gain_scope(K, A, B, weights, config) is None
    # Judged as a relaxation judges its gain, with any Lyapunov matrix it could have.
    scope = certify_gain_scope(K, A, B, weights, DesignConfig(coverage_min=0.0))
    base = failed_design(config, 'optimal', None)
    judged = judged_on_points(base, K, scope.Sigma, A, B, weights, config)
    assert not judged.certified and judged.lyapunov_scope is None
    assert judged.basis == 'none'
    # The validation of the acceptance test and fixedpoint: every rollout diverges.
    validation = validate_gain(model, K, X, AcceptanceConfig(), seed=0)
    assert validation.diverged == validation.rollouts == 300
    assert validation.divergence_upper == 1.0 and not validation.passes(0.02)


@pytest.mark.parametrize('name', sorted(DIVERGING))
def test_a_diverging_gain_gets_nothing_from_design_gain(data_file, capsys, name):
    gain = ','.join(str(value) for value in np.ravel(DIVERGING[name]))
    assert main([str(data_file), '--gain', gain, '--json']) == 2
    payload = json.loads(capsys.readouterr().out)
    assert payload['basis'] == 'none' and payload['certified'] is False
    assert payload['lyapunov_scope'] is None
    assert payload['validation']['diverged'] == payload['validation']['rollouts']


def test_the_best_gain_is_validated_not_certified(closed_loop, data_file, capsys):
    model, X, U = closed_loop
    judgement = judge_gain(BEST, X, U, model, DesignConfig(), seed=0)
    assert judgement.basis == 'validation' and not judgement.certified
    assert judgement.validation.diverged == 0
    assert judgement.validation.divergence_upper < 0.01
    assert main([str(data_file), '--gain', '-0.1026,-1.7815']) == 0
    out = capsys.readouterr().out
    assert 'basis validation' in out and 'validated: 0 of 300 rollouts' in out


def test_no_lyapunov_matrix_covers_much_of_the_closed_loop(closed_loop):
    # From one point up, a Lyapunov matrix of each gain covers a few per cent of the 2000
    # closed-loop Jacobians at most: the diverging gains as well as the best one. A
    # one-point search cannot tell them apart; the coverage minimum (half) keeps all three
    # from being shown.
    model, X, U = closed_loop
    config = DesignConfig(coverage_min=0.0)
    weights = config.weights(model)
    A, B = model.jacobians(X, U)
    for K in [BEST] + list(DIVERGING.values()):
        scope = certify_gain_scope(np.array(K), A, B, weights, config)
        covered = certify(np.array(K), scope.Sigma, A, B, weights[2], weights[3]).passed
        assert 0 < covered.sum() < 0.05 * len(A), (K, covered.sum())
