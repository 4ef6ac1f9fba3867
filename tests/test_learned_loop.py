"""
System test of the learned loop (``vertices: learned``) over real DDS.

Plant, controller and designer as processes from the colcon install. The designer is given
a model class that cannot be imported: with learned vertices it is never loaded, and the
sizes come from the data. The paper example runs from ``K0 = 0`` with a low divergence bound
and ``on_divergence: reset``, so the plant resets often (skipping one step number and
sending its first state after a reset without ``effort``). Checked: the redesign answers
with a model learned from the recorded transitions; no transition spans a reset (every pair's
successor is the next pair's state, or, before a stamp gap, none or the one state between
them: the plant's one step from the pair, never the state the plant restarted from); a
published gain reaches the controller.
"""

import json
import os

from dc_designer.recording.datafiles import load_dataset
from dc_plant.model.models import make_model
import numpy as np
from probes import controller_gain
import pytest

# |x|_inf >= 4 counts as diverged: the open loop from K0 = 0 resets every few hundred steps.
DIVERGENCE_BOUND = 4.0
PAIRS = 1500
PAPER_Q, PAPER_R, PAPER_V = [1.0, 0.0, 0.0, 0.5], [1.0], [0.05]


@pytest.fixture(scope='class')
def learned_run(start_loop):
    """Run the paper example from K0 = 0; one learned redesign with the acceptance test."""
    loop = start_loop(
        'learned',
        plant={'model': 'paper_example', 'mode': 'lockstep', 'seed': 11,
               'on_divergence': 'reset', 'divergence_bound': DIVERGENCE_BOUND},
        controller={'K': [0.0, 0.0], 'seed': 12},
        designer={'vertices': 'learned', 'model': 'no_such_package.models:Arm',
                  'Q': PAPER_Q, 'R': PAPER_R, 'V': PAPER_V, 'formulation': 'dc',
                  'gamma': 10.0, 'relax': 'soft', 'accept': 'simulate',
                  'accept_rollouts': 300, 'accept_horizon': 1000, 'min_samples': 50,
                  'persist_every': 0})
    observer = loop.observer

    def samples():
        return int((observer.diagnostics('dc_designer') or {}).get('samples', 0))

    loop.wait_for(lambda: samples() >= PAIRS, 120.0, '%d pairs recorded' % PAIRS)
    run = {'loop': loop, 'controller_before': loop.diagnostics('dc_controller')}
    run['success'], run['body'] = observer.redesign(timeout_s=240.0)
    if run['success']:
        before = controller_gain(run['controller_before'])[0]
        loop.wait_for(lambda: controller_gain(observer.diagnostics('dc_controller'))[0]
                      > before, 10.0, 'the controller to report the new gain')
    run['controller_after'] = loop.diagnostics('dc_controller')
    run['plant'] = loop.diagnostics('dc_plant')
    run['dataset'] = load_dataset(os.path.join(loop.params['designer']['output_dir'],
                                               'dataset.npz'))
    return run


class TestLearnedRedesign:
    """A designer with no model learns one from the loop's transitions."""

    def test_the_design_is_learned_from_the_transitions(self, learned_run):
        body = learned_run['body']
        assert body['vertices'] == 'learned', body
        fit = body['learned_model']
        assert fit is not None and fit['degree'] in (1, 2, 3), body
        assert 0 < fit['n_transitions'] < body['n_samples'], fit
        assert 'residual covariance' in fit['W']
        # The plant's W = diag(.2, .1), as the residuals estimate it.
        np.testing.assert_allclose(np.diag(fit['residual_covariance']), [0.2, 0.1], rtol=0.3)

    def test_the_plant_reset_and_no_transition_spans_a_reset(self, learned_run):
        assert int(learned_run['plant']['divergences']) >= 2, learned_run['plant']
        data = learned_run['dataset']
        stamps, X, X_next = data['stamps'], data['X'], data['X_next']
        step = int(np.median(np.diff(stamps)))
        gaps = np.flatnonzero(np.diff(stamps) != step)
        assert len(gaps) >= 2, 'no reset in the recorded pairs'
        linked = np.setdiff1d(np.arange(len(stamps) - 1), gaps)
        np.testing.assert_array_equal(X_next[linked], X[linked + 1])
        # Before a gap, the successor is known when the state one step on arrived but made
        # no pair: the input applied to it is read from the next state's effort, and the
        # plant restarted instead of publishing that one. It is then the plant's step from
        # the pair (noise within 6 sigma of W), not the state after the gap.
        known = gaps[~np.isnan(X_next[gaps, 0])]
        assert not np.any(np.all(X_next[known] == X[known + 1], axis=1)), \
            'a transition spans a reset'
        plant = make_model('paper_example')
        residuals = X_next[known] - plant.drift(X[known], data['U'][known])
        assert np.all(np.abs(residuals) < 6.0 * np.sqrt(np.diag(plant.W))), residuals

    def test_a_published_gain_reaches_the_controller(self, learned_run):
        body = learned_run['body']
        if not learned_run['success']:
            # The acceptance test may refuse: then it says why and K0 stays in force.
            assert body['published'] is False and (body.get('not_published') or body['reason'])
            version, gain = controller_gain(learned_run['controller_after'])
            np.testing.assert_array_equal(gain, [[0.0, 0.0]])
            return
        assert body['publish_basis'] in ('certificate', 'validation'), body
        assert 'learned model' in json.dumps(body['publish_validation'] or {}) or \
            body['publish_basis'] == 'certificate'
        _, gain = controller_gain(learned_run['controller_after'])
        np.testing.assert_allclose(gain, body['K_published'], rtol=1e-12)
